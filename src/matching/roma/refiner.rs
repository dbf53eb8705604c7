//! RoMa's per-scale projections and ConvRefiners (romatch matcher.py `ConvRefiner`, widths of
//! model_zoo/roma_models.py), BatchNorms folded by `weights-tools/convert_roma.py`.
//!
//! A refiner at stride s takes the projected features `x` (image A) and `y` (image B) and the
//! current flow (`[B, 2, h, w]`, normalised coordinates of B for every cell of A) and returns
//! `[B, 3, h, w]`: the flow correction (Δx, Δy in units the decoder rescales) and the
//! certainty correction. Its input is the channel concat, in this order, of
//! `x`, `x_hat = grid_sample(y, flow)` (bilinear, zero padding, align_corners = false),
//! `disp_emb(40/32 · scale_factor · (flow − cell centres))` and, at strides with one, the local
//! correlation of `x` with `y` in a `(2r+1)²` window around the flow target. Then `block1` and
//! the hidden blocks (each depthwise k×k conv + folded BatchNorm + ReLU, then a 1×1 conv) and
//! a 1×1 `out_conv` to 3 channels. Large maps run in row bands with a halo of
//! `blocks · (k − 1)/2` rows ([`ConvRefiner::forward_with`], bit-identical).

use safetensors::SafeTensors;

use super::weights::{self, WeightError, WeightStorage};
use crate::gpu::cast;
use crate::gpu::concat::{concat_channels, copy_rows, slice_batch, write_batch};
use crate::gpu::conv::{conv2d_into, depthwise_conv2d_into, ConvOpts};
use crate::gpu::grid_sample::{grid_sample, local_correlation_window_into, GridLayout};
use crate::gpu::matmul::{matmul_into, MatmulOpts};
use crate::gpu::roma_refine::{bias_channels, displacement_rows};
use crate::gpu::{DType, GpuContext, GpuError, GpuResult, KernelVariant, Tensor};

/// romatch ConvRefiner: `emb_in_displacement = disp_emb(40/32 · scale_factor · displacement)`.
pub const DISPLACEMENT_EMB_SCALE: f64 = 40.0 / 32.0;
/// Output channels of every refiner: Δx, Δy, Δcertainty (roma_models.py `2 + 1`).
pub const REFINER_OUT: usize = 3;
/// Default of [`ConvRefiner::forward_with`]'s `band_bytes`: a refiner whose concatenated input
/// (one batch chunk) exceeds it runs in row bands whose input holds about this much, halos
/// included (memory, not a binding limit). At 864² the inputs at strides 8, 4, 2, 1 (53, 106,
/// 107 and 72 MB per image, held twice with the hidden map) become 2, 4, 3 and 2 bands of
/// ≤ 45 MB. Chosen
/// from tests/roma_fine_plan.rs's trade-off: the fine pass's computed peak is 295 / 271 MB of
/// activations (lavapipe / GPU, below the 334 MB that keeps one match under the paper's
/// 1174.7 MB with f16 weights) for 1.38× the refiners' 1×1-conv work (halo rows computed
/// twice: 18 per inner edge with RoMa's 9 blocks of 5×5); 32 MiB saves 13 MB on lavapipe for
/// 1.91×, 56 MiB costs 53 MB there for 1.17×.
pub const REFINER_BAND_BYTES: u64 = 48 << 20;

/// Columns the CPU-adapter matmul (`matmul_sg`) pads its `b` operand to; that operand must fit
/// one texture (`max_texture_dimension_2d` rows), see [`pointwise`].
const MATMUL_SG_COLS: usize = 32;

/// Whether [`pointwise`] takes the matmul for a map of `hw` cells whose input and output
/// buffers have these sizes (bytes).
fn pointwise_takes_matmul(ctx: &GpuContext, hw: usize, x_bytes: u64, out_bytes: u64) -> bool {
    let fits = ctx.variant() != KernelVariant::Cpu || hw.div_ceil(MATMUL_SG_COLS) * MATMUL_SG_COLS <= ctx.limits().max_texture_dimension_2d as usize;
    // Maps past one binding take the direct conv's row bands.
    let lim = ctx.limits().max_storage_buffer_binding_size;
    fits && x_bytes <= lim && out_bytes <= lim
}

/// [`pointwise`] with the path given (`matmul`: as a batched matmul where the shapes allow
/// it; else the direct conv).
fn pointwise_into_as(ctx: &GpuContext, x: &Tensor, conv: &(Tensor, Tensor), out: &Tensor, matmul: bool) -> GpuResult<()> {
    let (b, cin, h, w) = match *x.shape() {
        [b, c, h, w] => (b, c, h, w),
        _ => return conv2d_into(ctx, x, &conv.0, &conv.1, &ConvOpts::default(), out),
    };
    let cout = conv.0.shape()[0];
    if !matmul || conv.0.shape() != [cout, cin, 1, 1] || out.shape() != [b, cout, h, w] {
        return conv2d_into(ctx, x, &conv.0, &conv.1, &ConvOpts::default(), out);
    }
    // The weight is the matmul's `a` operand, which is f32: an f16 weight is widened into the
    // per-item copies for the moment of the product (one layer's weight, ≤ 7.6 MB in RoMa).
    let wf = cast::to_f32(ctx, &conv.0)?;
    let a = if b == 1 {
        wf.reshape(&[1, cout, cin])?
    } else {
        let a = Tensor::empty(ctx, "1x1 weight per item", &[b, cout, cin], DType::F32)?;
        let bytes = (cout * cin * DType::F32.size()) as u64;
        let mut batch = ctx.batch();
        for i in 0..b as u64 {
            batch.copy(wf.buffer(), 0, a.buffer(), i * bytes, bytes);
        }
        batch.submit();
        a
    };
    let o = out.reshape(&[b, cout, h * w])?;
    matmul_into(ctx, &a, &x.reshape(&[b, cin, h * w])?, None, &MatmulOpts::default(), &o)?;
    bias_channels(ctx, &o, &conv.1)
}

/// [`pointwise_into_as`] into a new tensor.
fn pointwise_as(ctx: &GpuContext, x: &Tensor, conv: &(Tensor, Tensor), matmul: bool) -> GpuResult<Tensor> {
    let s = x.shape();
    let shape = [s.first().copied().unwrap_or(0), conv.0.shape()[0], s.get(2).copied().unwrap_or(0), s.get(3).copied().unwrap_or(0)];
    let out = Tensor::empty(ctx, "1x1 conv out", &shape, DType::F32)?;
    pointwise_into_as(ctx, x, conv, &out, matmul)?;
    Ok(out)
}

/// 1×1 conv `out[b] = W · x[b] + bias` of `x` `[B, cin, H, W]` with `conv` = (`[cout, cin, 1,
/// 1]`, `[cout]`) into a new `[B, cout, H, W]`. As a batched [`matmul_into`] (W replicated per
/// item, then [`bias_channels`]) where the matmul kernel takes `H·W` columns (always on GPUs;
/// on CPU adapters while they fit one texture), which is ~15× faster on lavapipe than the
/// direct conv kernel for RoMa's wide refiners; else the direct [`conv2d_into`].
fn pointwise(ctx: &GpuContext, x: &Tensor, conv: &(Tensor, Tensor)) -> GpuResult<Tensor> {
    let s = x.shape();
    let hw = s.get(2..4).map(|s| s[0] * s[1]).unwrap_or(0);
    let f = DType::F32.size() as u64;
    let (n, cin) = (s.first().copied().unwrap_or(0), s.get(1).copied().unwrap_or(0));
    let matmul = pointwise_takes_matmul(ctx, hw, (n * cin * hw) as u64 * f, (n * conv.0.shape()[0] * hw) as u64 * f);
    pointwise_as(ctx, x, conv, matmul)
}

/// Rows per band of a map of `h` rows whose rows hold `row_bytes` each, for bands of about
/// `band_bytes` halos included; at least one kept row. `h` (one band) when the whole map fits,
/// or when a band with its two halos would span the whole map anyway (no memory saved, only
/// work repeated).
pub fn refiner_band_rows(h: usize, halo: usize, row_bytes: u64, band_bytes: u64) -> usize {
    if row_bytes.saturating_mul(h as u64) <= band_bytes {
        return h;
    }
    let fit = (band_bytes / row_bytes.max(1)) as usize;
    let most = fit.saturating_sub(2 * halo).max(1);
    if most + 2 * halo >= h {
        return h;
    }
    h.div_ceil(h.div_ceil(most))
}

/// `(weight, bias)` of `{prefix}.weight` `[cout, cin, k, k]` / `{prefix}.bias` `[cout]`, with
/// `cin` and `k` required; `cout` read from the file unless given.
/// The weight is stored per `storage`, the bias f32.
fn load_conv(
    ctx: &GpuContext,
    st: &SafeTensors<'_>,
    prefix: &str,
    cout: Option<usize>,
    cin: usize,
    k: usize,
    storage: WeightStorage,
) -> Result<(Tensor, Tensor), WeightError> {
    let wname = format!("{prefix}.weight");
    let co = match cout {
        Some(c) => c,
        None => weights::read_f32(st, &wname)?.0.first().copied().unwrap_or(0),
    };
    let want = vec![co, cin, k, k];
    let w = weights::upload_weight(ctx, st, &wname, storage, |s| (co == 0 || s != want.as_slice()).then(|| want.clone()))?;
    let b = weights::upload(ctx, st, &format!("{prefix}.bias"), |s| (s != [co]).then(|| vec![co]))?;
    Ok((w, b))
}

/// `decoder.proj.{s}`: 1×1 conv with its BatchNorm folded (`.0.weight` `[cout, cin, 1, 1]`,
/// `.0.bias`), no activation.
pub struct Projection {
    conv: (Tensor, Tensor),
}

impl Projection {
    /// Loads `decoder.proj.{stride}.0.*`; `cin`, when given, is the channel count the features
    /// at this stride have (checked against the weight).
    pub fn load(ctx: &GpuContext, st: &SafeTensors<'_>, stride: usize, cin: Option<usize>) -> Result<Self, WeightError> {
        Self::load_as(ctx, st, stride, cin, WeightStorage::F32)
    }

    /// [`Projection::load`] with the conv weight kept as `storage` says.
    pub fn load_as(ctx: &GpuContext, st: &SafeTensors<'_>, stride: usize, cin: Option<usize>, storage: WeightStorage) -> Result<Self, WeightError> {
        let prefix = format!("decoder.proj.{stride}.0");
        let wname = format!("{prefix}.weight");
        let shape = weights::read_f32(st, &wname)?.0;
        let (cout, ci) = match (shape.as_slice(), cin) {
            (&[co, ci, 1, 1], None) => (co, ci),
            (&[co, ci, 1, 1], Some(c)) if c == ci => (co, ci),
            _ => {
                let (co, ci) = (shape.first().copied().unwrap_or(0), cin.or(shape.get(1).copied()).unwrap_or(0));
                return Err(WeightError::Shape { name: wname, expected: vec![co, ci, 1, 1], found: shape });
            }
        };
        Ok(Self { conv: load_conv(ctx, st, &prefix, Some(cout), ci, 1, storage)? })
    }

    /// Input channels.
    pub fn in_channels(&self) -> usize {
        self.conv.0.shape()[1]
    }

    /// Output channels.
    pub fn out_channels(&self) -> usize {
        self.conv.0.shape()[0]
    }

    /// How the conv weight is stored on the device (f32, or f16 with `WeightStorage::F16`).
    pub fn weight_dtype(&self) -> DType {
        self.conv.0.dtype()
    }

    /// Projects a row band `x` `[B, cin, h, W]` of a map of `whole_h` rows with the kernels the
    /// whole map's [`Projection::forward`] would use (so each cell gets the same arithmetic,
    /// and the same bits): `[B, cout, h, W]`.
    pub fn forward_band(&self, ctx: &GpuContext, x: &Tensor, whole_h: usize) -> GpuResult<Tensor> {
        let (b, c, w) = match *x.shape() {
            [b, c, _, w] if c == self.in_channels() => (b, c, w),
            _ => {
                return Err(GpuError::Shape {
                    op: "roma::Projection::forward_band",
                    message: format!("x must be [B, {}, h, W], got {:?}", self.in_channels(), x.shape()),
                })
            }
        };
        let hw = whole_h * w;
        let f = DType::F32.size() as u64;
        let matmul = pointwise_takes_matmul(ctx, hw, (b * c * hw) as u64 * f, (b * self.out_channels() * hw) as u64 * f);
        let s = x.shape();
        let out = Tensor::empty(ctx, "projected band", &[s[0], self.out_channels(), s[2], s[3]], DType::F32)?;
        pointwise_into_as(ctx, x, &self.conv, &out, matmul)?;
        Ok(out)
    }

    /// Projects `x` `[B, cin, H, W]` to `[B, cout, H, W]`.
    pub fn forward(&self, ctx: &GpuContext, x: &Tensor) -> GpuResult<Tensor> {
        match *x.shape() {
            [_, c, _, _] if c == self.in_channels() => pointwise(ctx, x, &self.conv),
            _ => Err(GpuError::Shape { op: "roma::Projection::forward", message: format!("x must be [B, {}, H, W], got {:?}", self.in_channels(), x.shape()) }),
        }
    }
}

/// One refiner block: depthwise k×k conv (folded BatchNorm) + ReLU, then 1×1 conv.
struct Block {
    dw: (Tensor, Tensor),
    pw: (Tensor, Tensor),
}

/// `decoder.conv_refiner.{s}`: see the module docs. Widths, kernel size, block count and the
/// local-correlation radius are read from the file.
pub struct ConvRefiner {
    stride: usize,
    features: usize,
    emb: (Tensor, Tensor),
    blocks: Vec<Block>,
    out_conv: (Tensor, Tensor),
    radius: Option<usize>,
}

impl ConvRefiner {
    /// Loads `decoder.conv_refiner.{stride}.*` for projected features of `features` channels.
    /// The refiner width `c` is `block1.0.weight`'s first axis (`[c, 1, k, k]`, k odd); the
    /// displacement embedding `disp_emb` `[e, 2, 1, 1]`; then `c − 2·features − e` must be 0
    /// (no local correlation, RoMa's strides 2 and 1) or a `(2r+1)²` window with r ≥ 1
    /// (strides 16, 8, 4: r = 7, 3, 2), as convert_roma.py infers it. Hidden blocks are
    /// `hidden_blocks.{j}` for j = 0, 1, … (8 in RoMa).
    pub fn load(ctx: &GpuContext, st: &SafeTensors<'_>, stride: usize, features: usize) -> Result<Self, WeightError> {
        Self::load_as(ctx, st, stride, features, WeightStorage::F32)
    }

    /// [`ConvRefiner::load`] with the conv weights kept as `storage` says (biases f32).
    pub fn load_as(ctx: &GpuContext, st: &SafeTensors<'_>, stride: usize, features: usize, storage: WeightStorage) -> Result<Self, WeightError> {
        let pre = format!("decoder.conv_refiner.{stride}");
        let b1 = format!("{pre}.block1.0.weight");
        let shape = weights::read_f32(st, &b1)?.0;
        let (c, k) = match shape.as_slice() {
            &[c, 1, kh, kw] if kh == kw && kh % 2 == 1 && c > 0 => (c, kh),
            _ => {
                let c = shape.first().copied().unwrap_or(0);
                return Err(WeightError::Shape { name: b1, expected: vec![c, 1, 5, 5], found: shape });
            }
        };
        let emb = load_conv(ctx, st, &format!("{pre}.disp_emb"), None, 2, 1, storage)?;
        let e = emb.0.shape()[0];
        let rest = c as i64 - 2 * features as i64 - e as i64;
        let radius = if rest == 0 {
            None
        } else {
            let side = (rest.max(0) as f64).sqrt().round() as i64;
            if side < 3 || side % 2 == 0 || side * side != rest {
                // The width the features and the embedding alone would give.
                return Err(WeightError::Shape { name: b1, expected: vec![2 * features + e, 1, k, k], found: shape });
            }
            Some(((side - 1) / 2) as usize)
        };
        let load_block = |name: &str| -> Result<Block, WeightError> {
            Ok(Block {
                dw: load_conv(ctx, st, &format!("{name}.0"), Some(c), 1, k, storage)?,
                pw: load_conv(ctx, st, &format!("{name}.3"), Some(c), c, 1, storage)?,
            })
        };
        let mut blocks = vec![load_block(&format!("{pre}.block1"))?];
        let mut j = 0;
        while st.tensor(&format!("{pre}.hidden_blocks.{j}.0.weight")).is_ok() {
            blocks.push(load_block(&format!("{pre}.hidden_blocks.{j}"))?);
            j += 1;
        }
        let out_conv = load_conv(ctx, st, &format!("{pre}.out_conv"), Some(REFINER_OUT), c, 1, storage)?;
        Ok(Self { stride, features, emb, blocks, out_conv, radius })
    }

    /// Stride (pixels of the network input per cell) this refiner works at.
    pub fn stride(&self) -> usize {
        self.stride
    }

    /// Local-correlation radius, if this refiner has one.
    pub fn local_corr_radius(&self) -> Option<usize> {
        self.radius
    }

    /// Width of the refiner (channels of its concatenated input and of every block).
    pub fn channels(&self) -> usize {
        self.blocks[0].dw.0.shape()[0]
    }

    /// Number of blocks (block1 and the hidden blocks).
    pub fn blocks(&self) -> usize {
        self.blocks.len()
    }

    /// Depthwise kernel size of the blocks (5 in RoMa).
    pub fn kernel_size(&self) -> usize {
        self.blocks[0].dw.0.shape()[2]
    }

    /// Rows of context a row band needs on each inner edge: every block's k×k depthwise conv
    /// reaches (k − 1)/2 rows (the 1×1 convs none), so after all blocks an output row depends on
    /// the input rows within `blocks · (k − 1)/2` (18 in RoMa).
    pub fn band_halo(&self) -> usize {
        self.blocks.len() * (self.kernel_size() / 2)
    }

    /// Refines: `x` `[B, F, h, w]` and `y` `[B, F, hy, wy]` projected features of A and B (f32,
    /// or f16 as the f16-pyramid mode stores them: widened as read, exactly), `flow` `[B, 2, h,
    /// w]` f32; returns `[B, 3, h, w]` (Δx, Δy, Δcertainty). The batch is split into chunks
    /// whose concatenated input `[n, channels, h, w]` fits `max_binding_bytes` (each chunk's
    /// inputs are then copied out first); a single item that does not fit is an allocation
    /// error naming the tensor. Row bands as [`ConvRefiner::forward_with`] with
    /// [`REFINER_BAND_BYTES`].
    pub fn forward(&self, ctx: &GpuContext, x: &Tensor, y: &Tensor, flow: &Tensor, scale_factor: f32, max_binding_bytes: u64) -> GpuResult<Tensor> {
        self.forward_with(ctx, x, y, flow, scale_factor, max_binding_bytes, REFINER_BAND_BYTES)
    }

    /// [`ConvRefiner::forward`] with the row-band budget given: a chunk whose concatenated input
    /// exceeds `band_bytes` runs over bands of output rows, each with [`ConvRefiner::band_halo`]
    /// rows of context on its inner edges. Each band builds its own slice of the concatenated
    /// input (x's rows, `grid_sample` of y at those rows' flow, their displacement embedding
    /// and local correlation; the whole map's cell centres and correlation window) and runs
    /// the blocks on it; only the rows whose receptive field lies inside the band are kept.
    /// True image edges keep their zero padding; every kernel path is the whole map's, so the
    /// result is bit-identical to one band (`u64::MAX`).
    #[allow(clippy::too_many_arguments)]
    pub fn forward_with(
        &self,
        ctx: &GpuContext,
        x: &Tensor,
        y: &Tensor,
        flow: &Tensor,
        scale_factor: f32,
        max_binding_bytes: u64,
        band_bytes: u64,
    ) -> GpuResult<Tensor> {
        const OP: &str = "roma::ConvRefiner::forward";
        let bad = |m: String| GpuError::Shape { op: OP, message: m };
        let float = |t: &Tensor| matches!(t.dtype(), DType::F32 | DType::F16);
        let (b, h, w) = match *x.shape() {
            [b, f, h, w] if f == self.features && float(x) && h * w > 0 => (b, h, w),
            _ => return Err(bad(format!("x (stride {}) must be f32 or f16 [B, {}, h, w], got {:?} {:?}", self.stride, self.features, x.dtype(), x.shape()))),
        };
        if !matches!(*y.shape(), [yb, f, _, _] if yb == b && f == self.features) || !float(y) {
            return Err(bad(format!("y (stride {}) must be f32 or f16 [{b}, {}, h, w], got {:?} {:?}", self.stride, self.features, y.dtype(), y.shape())));
        }
        if flow.shape() != [b, 2, h, w] || flow.dtype() != DType::F32 {
            return Err(bad(format!("flow (stride {}) must be f32 [{b}, 2, {h}, {w}], got {:?} {:?}", self.stride, flow.dtype(), flow.shape())));
        }
        let item = (self.channels() * h * w * DType::F32.size()) as u64;
        let chunk = ((max_binding_bytes / item.max(1)) as usize).clamp(1, b);
        if chunk == b {
            return self.forward_chunk(ctx, x, y, flow, scale_factor, band_bytes);
        }
        let out = Tensor::empty(ctx, "refiner out", &[b, REFINER_OUT, h, w], DType::F32)?;
        let mut start = 0;
        while start < b {
            let n = chunk.min(b - start);
            // f16 pyramid items are widened once sliced (`to_f32` keeps an f32 slice as it is).
            let slice = |t: &Tensor| cast::to_f32(ctx, &slice_batch(ctx, t, start, n)?);
            let (xs, ys, fs) = (slice(x)?, slice(y)?, slice_batch(ctx, flow, start, n)?);
            write_batch(ctx, &self.forward_chunk(ctx, &xs, &ys, &fs, scale_factor, band_bytes)?, &out, start)?;
            start += n;
        }
        Ok(out)
    }

    fn forward_chunk(&self, ctx: &GpuContext, x: &Tensor, y: &Tensor, flow: &Tensor, scale_factor: f32, band_bytes: u64) -> GpuResult<Tensor> {
        let (n, h, w) = (x.shape()[0], x.shape()[2], x.shape()[3]);
        let (c, e, hw) = (self.channels(), self.emb.0.shape()[0], h * w);
        let f = DType::F32.size() as u64;
        // Kernel paths of the whole map, for every band.
        let whole_d = (n * c * hw) as u64 * f;
        let paths = Paths {
            emb: pointwise_takes_matmul(ctx, hw, (n * 2 * hw) as u64 * f, (n * e * hw) as u64 * f),
            blocks: pointwise_takes_matmul(ctx, hw, whole_d, whole_d),
            out: pointwise_takes_matmul(ctx, hw, whole_d, (n * REFINER_OUT * hw) as u64 * f),
        };
        let k = (DISPLACEMENT_EMB_SCALE * scale_factor as f64) as f32;
        // y is sampled anywhere: widened whole for the duration of this call when f16.
        let yf = cast::to_f32(ctx, y)?;
        let halo = self.band_halo();
        let rows = refiner_band_rows(h, halo, (n * c * w) as u64 * f, band_bytes);
        if rows >= h {
            return self.band(ctx, x, &yf, flow, (0, h), (h, w), k, paths);
        }
        let out = Tensor::empty(ctx, "refiner out", &[n, REFINER_OUT, h, w], DType::F32)?;
        let mut r0 = 0;
        while r0 < h {
            let r1 = (r0 + rows).min(h);
            let (i0, i1) = (r0.saturating_sub(halo), (r1 + halo).min(h));
            let o = self.band(ctx, x, &yf, flow, (i0, i1), (h, w), k, paths)?;
            copy_rows(ctx, &o, r0 - i0, r1 - i0, &out, r0)?;
            r0 = r1;
        }
        Ok(out)
    }

    /// The refiner on rows `i0 .. i1` of a map of `(h, w)` cells: `[n, 3, i1 − i0, w]`, exact
    /// in the rows whose receptive field lies inside the band.
    #[allow(clippy::too_many_arguments)]
    fn band(
        &self,
        ctx: &GpuContext,
        x: &Tensor,
        yf: &Tensor,
        flow: &Tensor,
        (i0, i1): (usize, usize),
        (h, w): (usize, usize),
        k: f32,
        paths: Paths,
    ) -> GpuResult<Tensor> {
        let whole = i0 == 0 && i1 == h;
        let xb = if whole { cast::to_f32(ctx, x)? } else { cast::rows_f32(ctx, x, i0, i1)? };
        let fb = if whole { flow.clone() } else { cast::rows_f32(ctx, flow, i0, i1)? };
        let x_hat = grid_sample(ctx, yf, &fb, GridLayout::Planes)?;
        let emb = pointwise_as(ctx, &displacement_rows(ctx, &fb, k, i0, h)?, &self.emb, paths.emb)?;
        let d = match self.radius {
            Some(r) => {
                let taps = (2 * r + 1) * (2 * r + 1);
                let corr = Tensor::empty(ctx, "local_corr out", &[xb.shape()[0], taps, i1 - i0, w], DType::F32)?;
                local_correlation_window_into(ctx, &xb, yf, &fb, GridLayout::Planes, r, (h, w), &corr)?;
                concat_channels(ctx, &[&xb, &x_hat, &emb, &corr])?
            }
            None => concat_channels(ctx, &[&xb, &x_hat, &emb])?,
        };
        drop((xb, fb, x_hat, emb));
        // Two buffers for all blocks: depthwise d -> t, then 1x1 t -> d (queue order makes the
        // overwrite safe), so the widest map is held twice, not three times.
        let relu = ConvOpts { relu: true };
        let t = Tensor::empty(ctx, "refiner hidden", d.shape(), DType::F32)?;
        for blk in &self.blocks {
            depthwise_conv2d_into(ctx, &d, &blk.dw.0, &blk.dw.1, &relu, &t)?;
            pointwise_into_as(ctx, &t, &blk.pw, &d, paths.blocks)?;
        }
        drop(t);
        pointwise_as(ctx, &d, &self.out_conv, paths.out)
    }
}

/// Whether each 1×1 conv of a refiner takes the matmul ([`pointwise_takes_matmul`] of the
/// whole map, so every band runs the whole map's kernels).
#[derive(Clone, Copy)]
struct Paths {
    emb: bool,
    blocks: bool,
    out: bool,
}
