//! RoMa's decoder loop over scales (romatch matcher.py `Decoder.forward`), apart from the global
//! matcher it calls at stride 16 ([`GlobalMatcher`]).
//!
//! For every scale s, coarse to fine: project both images' features with `decoder.proj.{s}`;
//! at 16 (coarse pass only) the global matcher gives the flow and certainty; the refiner at s
//! gives `(Δx, Δy, Δc)` and `flow += s · (Δx / (4·w1), Δy / (4·h1))` (w1 × h1 the stride-1 size,
//! `refine_init = 4`), `certainty += Δc`; then both are resized bilinearly (align_corners =
//! false) to the next scale's size. The coarse pass runs 16, 8, 4, 2, 1; the fine (upsample)
//! pass runs 8, 4, 2, 1 from a given flow and certainty, resized to stride 8 first.

use std::collections::BTreeMap;

use safetensors::SafeTensors;

use super::refiner::{ConvRefiner, Projection, REFINER_BAND_BYTES, REFINER_OUT};
use super::weights::{WeightError, WeightStorage};
use super::{GlobalMatcher, Pyramid};
use crate::gpu::concat::{slice_batch, write_batch};
use crate::gpu::resample::bilinear;
use crate::gpu::roma_refine::refine_update;
use crate::gpu::{DType, GpuContext, GpuError, GpuResult, Tensor};

/// `[x[1]; x[0]]` of a batch of two f32 (or f16, items of an even element count) tensors (a
/// copy).
fn swap_halves(ctx: &GpuContext, x: &Tensor) -> GpuResult<Tensor> {
    let half = (x.numel() / 2 * x.dtype().size()) as u64;
    if x.shape().first() != Some(&2) || !half.is_multiple_of(4) {
        return Err(GpuError::Shape {
            op: "roma::Decoder::forward",
            message: format!("symmetric features must be a batch of 2 with whole words per item, got {:?} {:?}", x.dtype(), x.shape()),
        });
    }
    let out = Tensor::empty(ctx, "symmetric B features", x.shape(), x.dtype())?;
    let mut batch = ctx.batch();
    batch.copy(x.buffer(), half, out.buffer(), 0, half);
    batch.copy(x.buffer(), 0, out.buffer(), half, half);
    batch.submit();
    Ok(out)
}

/// The decoder's input: raw pyramids (projected inside, per scale) or projected ones (owned,
/// each level released after its scale). The second pyramid is `None` in symmetric mode.
enum Features<'a> {
    Raw(&'a Pyramid, Option<&'a Pyramid>),
    Projected(Pyramid, Option<Pyramid>),
    /// Symmetric, from the projected pyramids of A and B (batch 1 each): the refiners run one
    /// image at a time on (A, B) and (B, A), so neither `[A; B]` nor `[B; A]` is built.
    PerImage(Pyramid, Pyramid),
}

/// `[x; y]` of two one-image f32 tensors of one shape.
fn stack(ctx: &GpuContext, x: &Tensor, y: &Tensor) -> GpuResult<Tensor> {
    let mut shape = x.shape().to_vec();
    shape[0] = 2;
    let out = Tensor::empty(ctx, "symmetric stride-16 batch", &shape, DType::F32)?;
    write_batch(ctx, x, &out, 0)?;
    write_batch(ctx, y, &out, 1)?;
    Ok(out)
}

/// Removes the level at `stride` from `p`.
fn take(p: &mut Pyramid, stride: usize) -> GpuResult<Tensor> {
    p.levels.remove(&stride).ok_or_else(|| GpuError::Shape { op: "roma::Decoder::forward", message: format!("no projected features at stride {stride}") })
}

/// Strides of the coarse pass (roma_models.py `scales=["16", "8", "4", "2", "1"]`).
pub const COARSE_SCALES: [usize; 5] = [16, 8, 4, 2, 1];
/// Strides of the fine (upsample) pass (matcher.py: `["8", "4", "2", "1"]` when `upsample`).
pub const FINE_SCALES: [usize; 4] = [8, 4, 2, 1];
/// Stride of the global matcher (TransformerDecoder `_scales = [16]`).
pub const GLOBAL_SCALE: usize = 16;
/// matcher.py `Decoder.refine_init`: the refiner's Δ is in units of `refine_init` cells of the
/// stride-1 map per stride.
pub const REFINE_INIT: f32 = 4.0;

/// How the decoder loop starts.
pub enum DecoderInit<'a> {
    /// Coarse pass: the global matcher gives flow and certainty at stride 16 from the projected
    /// stride-16 features; scales 16, 8, 4, 2, 1.
    Global(&'a dyn GlobalMatcher),
    /// Fine pass: an earlier pass's flow `[B, 2, h, w]` and certainty logits `[B, 1, h, w]` (any
    /// size; resized to stride 8); scales 8, 4, 2, 1. The pyramids need no stride 16.
    Upsample {
        /// Initial flow, normalised coordinates.
        flow: &'a Tensor,
        /// Initial certainty logits.
        certainty: &'a Tensor,
    },
}

/// The decoder's result at one scale (romatch `corresps[s]["flow"]`, `["certainty"]`).
pub struct ScaleOutput {
    /// `[B, 2, h, w]`: for every cell of A, where it lands in B, normalised coordinates in
    /// [−1, 1] (x first; −1 and 1 are the outer edges, align_corners = false).
    pub flow: Tensor,
    /// `[B, 1, h, w]` certainty logits.
    pub certainty: Tensor,
}

/// Options of [`Decoder::forward`]. `Default`: the adapter's limits.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DecoderOptions {
    /// Largest tensor (bytes) a refiner may build per batch chunk; the batch is split so its
    /// concatenated input fits. `None`: the adapter's `max_storage_buffer_binding_size` (a
    /// smaller value tests the splitting).
    pub max_binding_bytes: Option<u64>,
    /// Row-band budget of the refiners (bytes of one band's concatenated input, halos
    /// included; [`ConvRefiner::forward_with`]). `None`: [`REFINER_BAND_BYTES`]; `Some(u64::MAX)`
    /// runs every refiner on the whole map (the same bits, more memory).
    pub refiner_band_bytes: Option<u64>,
}

/// The projections and refiners of RoMa's decoder, on the device.
pub struct Decoder {
    proj: BTreeMap<usize, Projection>,
    refiners: BTreeMap<usize, ConvRefiner>,
    /// Batch splitting; see [`DecoderOptions`].
    pub options: DecoderOptions,
}

impl Decoder {
    /// Loads `decoder.proj.{s}.0.*` and `decoder.conv_refiner.{s}.*` for s in 16, 8, 4, 2, 1
    /// (converted by `weights-tools/convert_roma.py`, BatchNorms folded); each refiner's feature
    /// width is its projection's output.
    pub fn load(ctx: &GpuContext, st: &SafeTensors<'_>) -> Result<Self, WeightError> {
        Self::load_as(ctx, st, WeightStorage::F32)
    }

    /// [`Decoder::load`] with the conv weights kept as `storage` says (biases f32).
    pub fn load_as(ctx: &GpuContext, st: &SafeTensors<'_>, storage: WeightStorage) -> Result<Self, WeightError> {
        let mut proj = BTreeMap::new();
        let mut refiners = BTreeMap::new();
        for s in COARSE_SCALES {
            let p = Projection::load_as(ctx, st, s, None, storage)?;
            refiners.insert(s, ConvRefiner::load_as(ctx, st, s, p.out_channels(), storage)?);
            proj.insert(s, p);
        }
        Ok(Self { proj, refiners, options: DecoderOptions::default() })
    }

    /// The projection at `stride`.
    pub fn projection(&self, stride: usize) -> Option<&Projection> {
        self.proj.get(&stride)
    }

    /// The refiner at `stride`.
    pub fn refiner(&self, stride: usize) -> Option<&ConvRefiner> {
        self.refiners.get(&stride)
    }

    /// Runs the loop on the pyramids of images A and B (same strides, batch and sizes per
    /// stride; stride 16 needed for [`DecoderInit::Global`] only) with the refiners'
    /// `scale_factor` (1 for the coarse pass; RoMa's fine pass uses √(fine area / coarse area)).
    /// Returns every scale's flow and certainty, keyed by stride.
    pub fn forward(&self, ctx: &GpuContext, a: &Pyramid, b: &Pyramid, init: DecoderInit<'_>, scale_factor: f32) -> GpuResult<BTreeMap<usize, ScaleOutput>> {
        self.run(ctx, Features::Raw(a, Some(b)), init, scale_factor)
    }

    /// [`Decoder::forward`] of romatch's symmetric batch (`forward_symmetric`): `ab` is the
    /// pyramid of the batch `[A; B]` (batch 2), matched against `[B; A]`. B's side is the
    /// projected features of `ab` with the two images swapped: the projection is per image, so
    /// this equals projecting the swapped pyramid, which is never built (at the fine pass's
    /// 864² it would be another 717 MB).
    pub fn forward_symmetric(&self, ctx: &GpuContext, ab: &Pyramid, init: DecoderInit<'_>, scale_factor: f32) -> GpuResult<BTreeMap<usize, ScaleOutput>> {
        self.run(ctx, Features::Raw(ab, None), init, scale_factor)
    }

    /// `decoder.proj.{stride}` applied to `x` `[B, cin, H, W]` (per image, so any batch).
    pub fn project(&self, ctx: &GpuContext, stride: usize, x: &Tensor) -> GpuResult<Tensor> {
        match self.proj.get(&stride) {
            Some(p) => p.forward(ctx, x),
            None => Err(GpuError::Shape { op: "roma::Decoder::project", message: format!("no projection at stride {stride} (have {:?})", self.proj.keys()) }),
        }
    }

    /// [`Decoder::forward`] on features already projected by [`Decoder::project`] (`a`, `b`:
    /// stride → `[B, F, h, w]` after `decoder.proj.{s}`). The reference reads the raw pyramid
    /// only through the projections, so the result is the same as projecting inside; the
    /// pyramids are consumed and each level is released once its scale has run.
    pub fn forward_projected(
        &self,
        ctx: &GpuContext,
        a: Pyramid,
        b: Pyramid,
        init: DecoderInit<'_>,
        scale_factor: f32,
    ) -> GpuResult<BTreeMap<usize, ScaleOutput>> {
        self.run(ctx, Features::Projected(a, Some(b)), init, scale_factor)
    }

    /// [`Decoder::forward_symmetric`] on the projected features of the batch `[A; B]` (see
    /// [`Decoder::forward_projected`]); B's side is `[B; A]`, swapped one scale at a time.
    pub fn forward_projected_symmetric(
        &self,
        ctx: &GpuContext,
        ab: Pyramid,
        init: DecoderInit<'_>,
        scale_factor: f32,
    ) -> GpuResult<BTreeMap<usize, ScaleOutput>> {
        self.run(ctx, Features::Projected(ab, None), init, scale_factor)
    }

    /// [`Decoder::forward_projected_symmetric`] from the projected pyramids of A alone and B
    /// alone (batch 1 each, stride → `[1, F, h, w]`): the result is romatch's symmetric batch
    /// (`[A; B]` matched against `[B; A]`, outputs of batch 2), but every refiner runs one image
    /// at a time on (A, B), then (B, A), reading the two pyramids in place, so the batch
    /// features are never built (the global matcher's small stride-16 batch excepted). Same
    /// kernels per image as the batch, so the same result.
    pub fn forward_projected_symmetric_per_image(
        &self,
        ctx: &GpuContext,
        a: Pyramid,
        b: Pyramid,
        init: DecoderInit<'_>,
        scale_factor: f32,
    ) -> GpuResult<BTreeMap<usize, ScaleOutput>> {
        self.run(ctx, Features::PerImage(a, b), init, scale_factor)
    }

    /// `b = None`: symmetric, B's projected features are A's with the batch halves swapped.
    fn run(&self, ctx: &GpuContext, feats: Features<'_>, init: DecoderInit<'_>, scale_factor: f32) -> GpuResult<BTreeMap<usize, ScaleOutput>> {
        const OP: &str = "roma::Decoder::forward";
        let bad = |m: String| GpuError::Shape { op: OP, message: m };
        let (a, b_pyr) = match &feats {
            Features::Raw(a, b) => (*a, *b),
            Features::Projected(a, b) => (a, b.as_ref()),
            Features::PerImage(a, b) => (a, Some(b)),
        };
        let b = b_pyr.unwrap_or(a);
        let per_image = matches!(feats, Features::PerImage(..));
        let symmetric = b_pyr.is_none();
        let scales: &[usize] = match init {
            DecoderInit::Global(_) => &COARSE_SCALES,
            DecoderInit::Upsample { .. } => &FINE_SCALES,
        };
        let mut sizes = BTreeMap::new();
        let mut batch = None;
        for &s in scales {
            let (fa, fb) = match (a.at(s), b.at(s)) {
                (Some(fa), Some(fb)) => (fa, fb),
                _ => return Err(bad(format!("both pyramids need stride {s} (A has {:?}, B has {:?})", a.levels.keys(), b.levels.keys()))),
            };
            let (n, hw) = match *fa.shape() {
                [n, _, h, w] => (n, (h, w)),
                _ => return Err(bad(format!("A's stride-{s} features must be [B, C, H, W], got {:?}", fa.shape()))),
            };
            if fb.shape() != fa.shape() {
                return Err(bad(format!("B's stride-{s} features {:?} must match A's {:?}", fb.shape(), fa.shape())));
            }
            if *batch.get_or_insert(n) != n {
                return Err(bad(format!("stride {s} has batch {n}, stride {} has {batch:?}", scales[0])));
            }
            sizes.insert(s, hw);
        }
        if symmetric && batch != Some(2) {
            return Err(bad(format!("the symmetric decoder needs the batch [A; B] of 2 images, got {batch:?}")));
        }
        if per_image && batch != Some(1) {
            return Err(bad(format!("the per-image symmetric decoder needs pyramids of one image each, got batch {batch:?}")));
        }
        // Batch of the flow and certainty: [A; B] when per image.
        let batch = if per_image { Some(2) } else { batch };
        let (h1, w1) = sizes[&1];
        let div = (REFINE_INIT * w1 as f32, REFINE_INIT * h1 as f32);
        let max_binding = self.options.max_binding_bytes.unwrap_or(u64::MAX).min(ctx.limits().max_storage_buffer_binding_size);
        let band_bytes = self.options.refiner_band_bytes.unwrap_or(REFINER_BAND_BYTES);

        let (mut flow, mut certainty) = match init {
            DecoderInit::Global(_) => (None, None),
            DecoderInit::Upsample { flow, certainty } => {
                let (h8, w8) = sizes[&scales[0]];
                (Some(bilinear(ctx, flow, h8, w8)?), Some(bilinear(ctx, certainty, h8, w8)?))
            }
        };
        let mut feats = feats;
        let mut out = BTreeMap::new();
        for (i, &s) in scales.iter().enumerate() {
            let refiner = self.refiners.get(&s).ok_or_else(|| bad(format!("no refiner at stride {s}")))?;
            let (fa, fb) = match &mut feats {
                Features::Raw(a, b) => {
                    let proj = self.proj.get(&s).ok_or_else(|| bad(format!("no projection at stride {s}")))?;
                    let fa = proj.forward(ctx, &a.levels[&s])?;
                    (fa, b.map(|b| proj.forward(ctx, &b.levels[&s])).transpose()?)
                }
                // Taken out of the pyramids: released when this scale is done.
                Features::Projected(a, b) => (take(a, s)?, b.as_mut().map(|b| take(b, s)).transpose()?),
                Features::PerImage(a, b) => (take(a, s)?, Some(take(b, s)?)),
            };
            let fb = match fb {
                Some(fb) => fb,
                None => swap_halves(ctx, &fa)?,
            };
            if let (DecoderInit::Global(gm), GLOBAL_SCALE) = (&init, s) {
                let (f, c) = if per_image { gm.global_match(ctx, &stack(ctx, &fa, &fb)?, &stack(ctx, &fb, &fa)?)? } else { gm.global_match(ctx, &fa, &fb)? };
                let (n, (h, w)) = (batch.unwrap_or(0), sizes[&s]);
                if f.shape() != [n, 2, h, w] || c.shape() != [n, 1, h, w] {
                    return Err(bad(format!(
                        "global matcher returned flow {:?} and certainty {:?}, expected [{n}, 2, {h}, {w}] and [{n}, 1, {h}, {w}]",
                        f.shape(),
                        c.shape()
                    )));
                }
                flow = Some(f);
                certainty = Some(c);
            }
            let (f, c) = match (flow.take(), certainty.take()) {
                (Some(f), Some(c)) => (f, c),
                _ => return Err(bad(format!("no flow at stride {s} (the coarse pass starts at stride {GLOBAL_SCALE})"))),
            };
            let delta = if per_image {
                // Item 0 is A against B, item 1 is B against A.
                let (n, (h, w)) = (2, sizes[&s]);
                let delta = Tensor::empty(ctx, "refiner out", &[n, REFINER_OUT, h, w], DType::F32)?;
                for (i, (x, y)) in [(&fa, &fb), (&fb, &fa)].into_iter().enumerate() {
                    let fi = slice_batch(ctx, &f, i, 1)?;
                    write_batch(ctx, &refiner.forward_with(ctx, x, y, &fi, scale_factor, max_binding, band_bytes)?, &delta, i)?;
                }
                delta
            } else {
                refiner.forward_with(ctx, &fa, &fb, &f, scale_factor, max_binding, band_bytes)?
            };
            drop((fa, fb));
            let (f, c) = refine_update(ctx, &f, &c, &delta, s as f32, div)?;
            if let Some(&next) = scales.get(i + 1) {
                let (h, w) = sizes[&next];
                flow = Some(bilinear(ctx, &f, h, w)?);
                certainty = Some(bilinear(ctx, &c, h, w)?);
            }
            out.insert(s, ScaleOutput { flow: f, certainty: c });
        }
        Ok(out)
    }
}
