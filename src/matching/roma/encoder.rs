//! RoMa's fine CNN encoder: VGG19-BN (`torchvision vgg19_bn().features[:40]`, romatch
//! `encoders.VGG19`), feature maps at strides 1, 2, 4, 8, each taken just before its max-pool
//! (after the stage's last conv + ReLU). BatchNorms are folded into the 3×3 convs by
//! `weights-tools/convert_roma.py`, so each layer is one [`crate::gpu::conv::conv2d`] with fused ReLU.

use safetensors::SafeTensors;

use super::refiner::Projection;
use super::weights::{self, WeightError, WeightStorage};
use crate::gpu::cast;
use crate::gpu::conv::{conv2d_into_with, max_pool2x2_into_with, ConvOpts, ConvTuning};
use crate::gpu::{DType, GpuContext, GpuError, GpuResult, Tensor};

/// Indices of the 3×3 convs in `encoder.cnn.layers` (torchvision vgg19_bn features; each is
/// followed by BatchNorm at +1 and ReLU at +2), grouped by stage; a 2×2 max-pool ends each
/// stage (indices 6, 13, 26, 39; the last is never needed).
pub const VGG_STAGES: [&[usize]; 4] = [&[0, 3], &[7, 10], &[14, 17, 20, 23], &[27, 30, 33, 36]];
/// Weight-name prefix of the VGG layers in the RoMa checkpoint.
pub const VGG_PREFIX: &str = "encoder.cnn.layers";
/// Channels of the image input (RGB, ImageNet-normalised by the caller).
pub const IMAGE_CHANNELS: usize = 3;
/// Default of [`VggEncoder::forward_projected`]'s `stream_band_bytes`: a stage whose output map
/// exceeds it runs in row bands whose widest tensor holds about this much (memory, not a
/// binding limit: at 864² the stride-1 map of one image, 191 MB, becomes six bands of ~33 MB).
pub const STREAM_BAND_BYTES: u64 = 32 << 20;

/// The folded VGG19-BN convs on the device.
pub struct VggEncoder {
    /// `(weight [cout, cin, 3, 3], bias [cout])` per stage, in layer order.
    stages: Vec<Vec<(Tensor, Tensor)>>,
}

/// Feature maps of one [`VggEncoder::forward`], NCHW f32, at strides 1, 2, 4, 8 (sizes floor-
/// halved per stage, as `nn.MaxPool2d(2, 2)`).
pub struct VggPyramid {
    /// `[(stride, features)]` for strides 1, 2, 4, 8.
    pub levels: Vec<(usize, Tensor)>,
}

impl VggPyramid {
    /// The features at `stride` (1, 2, 4 or 8).
    pub fn at(&self, stride: usize) -> Option<&Tensor> {
        self.levels.iter().find(|(s, _)| *s == stride).map(|(_, t)| t)
    }
}

impl VggEncoder {
    /// Loads `encoder.cnn.layers.{c}.weight` / `.bias` for every conv of [`VGG_STAGES`]; widths
    /// are read from the file (full RoMa: 64, 64, 128, 128, 256 × 4, 512 × 4; reduced-width
    /// fixtures work the same) and chained: each conv's input channels must be the previous
    /// conv's output channels (3 for the first).
    pub fn from_safetensors(ctx: &GpuContext, st: &SafeTensors<'_>) -> Result<Self, WeightError> {
        Self::from_safetensors_as(ctx, st, WeightStorage::F32)
    }

    /// [`VggEncoder::from_safetensors`] with the conv weights kept as `storage` says (biases
    /// f32).
    pub fn from_safetensors_as(ctx: &GpuContext, st: &SafeTensors<'_>, storage: WeightStorage) -> Result<Self, WeightError> {
        let mut cin = IMAGE_CHANNELS;
        let mut stages = Vec::new();
        for convs in VGG_STAGES {
            let mut stage = Vec::new();
            for &c in convs {
                let wname = format!("{VGG_PREFIX}.{c}.weight");
                let cout = weights::read_f32(st, &wname)?.0.first().copied().unwrap_or(0);
                let w = weights::upload_weight(ctx, st, &wname, storage, |s| (s != [cout, cin, 3, 3]).then(|| vec![cout, cin, 3, 3]))?;
                let b = weights::upload(ctx, st, &format!("{VGG_PREFIX}.{c}.bias"), |s| (s != [cout]).then(|| vec![cout]))?;
                stage.push((w, b));
                cin = cout;
            }
            stages.push(stage);
        }
        Ok(Self { stages })
    }

    /// Output channels at strides 1, 2, 4, 8.
    pub fn channels(&self) -> [usize; 4] {
        let mut out = [0; 4];
        for (o, stage) in out.iter_mut().zip(&self.stages) {
            *o = stage.last().map(|(w, _)| w.shape()[0]).unwrap_or(0);
        }
        out
    }

    /// Runs the pyramid on `image` `[B, 3, H, W]` (H, W ≥ 8 so the stride-8 map is not empty);
    /// shape errors name the layer's tensors.
    pub fn forward(&self, ctx: &GpuContext, image: &Tensor) -> GpuResult<VggPyramid> {
        self.forward_with(ctx, image, &ConvTuning::default())
    }

    /// [`VggEncoder::forward`] with the convs' and pools' binding limit overridable (maps past
    /// it run in row bands, bit-identical; see [`crate::gpu::conv`]).
    pub fn forward_with(&self, ctx: &GpuContext, image: &Tensor, tuning: &ConvTuning) -> GpuResult<VggPyramid> {
        let mut levels = Vec::new();
        self.forward_each(ctx, image, tuning, |s, x| {
            levels.push((s, x.clone()));
            Ok(())
        })?;
        Ok(VggPyramid { levels })
    }

    /// Runs the pyramid and hands each level's projection `projections[i]` (strides 1, 2, 4, 8:
    /// RoMa's `decoder.proj.{s}`) to `on_level(stride, projected)`; the raw levels are never
    /// returned. A stage whose output map exceeds `stream_band_bytes` is streamed: row bands of
    /// its input (with one halo row per conv, rounded up to even so the pool stays aligned) go
    /// through the stage's convs, and only the band's valid rows of the projection and of the
    /// next stage's max-pool are kept, so the stage's full-resolution maps never exist. Each
    /// kept cell is computed by the same kernels from the same values as unbanded (the
    /// projection takes the whole map's path, [`Projection::forward_band`]), so the result is
    /// bit-identical to projecting [`VggEncoder::forward_each`]'s levels. `None`: no streaming.
    /// With `f16_levels`, every projected level whose width is even (f16 packs two values per
    /// word, and a band's rows must fill whole words) is handed over as f16, narrowed as it is
    /// made (a streamed stage band by band, so its f32 projection never exists whole): the
    /// f32 values rounded to the nearest f16 ([`cast::narrow_rows_into`]), as PyTorch's fp16
    /// autocast stores conv outputs; odd-width levels stay f32.
    #[allow(clippy::too_many_arguments)]
    pub fn forward_projected(
        &self,
        ctx: &GpuContext,
        image: &Tensor,
        tuning: &ConvTuning,
        projections: [&Projection; 4],
        stream_band_bytes: Option<u64>,
        f16_levels: bool,
        mut on_level: impl FnMut(usize, Tensor) -> GpuResult<()>,
    ) -> GpuResult<()> {
        if image.dtype() != DType::F32 || image.shape().len() != 4 {
            return Err(GpuError::Shape {
                op: "roma::VggEncoder::forward",
                message: format!("image must be f32 [B, 3, H, W], got {:?} {:?}", image.dtype(), image.shape()),
            });
        }
        let relu = ConvOpts { relu: true };
        let mut x = image.clone();
        let mut pooled = false;
        for (i, stage) in self.stages.iter().enumerate() {
            if i > 0 && !pooled {
                let s = x.shape();
                let out = Tensor::empty(ctx, "maxpool out", &[s[0], s[1], (s[2] / 2).max(1), (s[3] / 2).max(1)], DType::F32)?;
                max_pool2x2_into_with(ctx, &x, &out, tuning)?;
                x = out;
            }
            let (b, h, w) = (x.shape()[0], x.shape()[2], x.shape()[3]);
            let cout = stage.last().map(|(wt, _)| wt.shape()[0]).unwrap_or(0);
            let map_bytes = (b * cout * h * w * DType::F32.size()) as u64;
            let pool_next = i + 1 < self.stages.len();
            let f16 = f16_levels && w % 2 == 0;
            match stream_band_bytes {
                Some(lim) if map_bytes > lim && h >= 4 => {
                    let (p, next) = self.stream_stage(ctx, &x, stage, projections[i], pool_next, lim, tuning, f16)?;
                    if let Some(next) = next {
                        x = next;
                    }
                    pooled = true;
                    on_level(1 << i, p)?;
                }
                _ => {
                    for (wt, bias) in stage {
                        let s = x.shape();
                        let out = Tensor::empty(ctx, "vgg conv out", &[s[0], wt.shape()[0], s[2], s[3]], DType::F32)?;
                        conv2d_into_with(ctx, &x, wt, bias, &relu, &out, tuning)?;
                        x = out;
                    }
                    pooled = false;
                    let p = projections[i].forward(ctx, &x)?;
                    on_level(1 << i, if f16 { cast::to_f16(ctx, &p)? } else { p })?;
                }
            }
        }
        Ok(())
    }

    /// One stage of [`VggEncoder::forward_projected`] in row bands: returns the projection of
    /// its output (f16 with `f16`, each band's rows narrowed into it; the width must be even)
    /// and, with `pool`, the max-pool of its output (the next stage's input).
    #[allow(clippy::too_many_arguments)]
    fn stream_stage(
        &self,
        ctx: &GpuContext,
        x: &Tensor,
        stage: &[(Tensor, Tensor)],
        proj: &Projection,
        pool: bool,
        lim: u64,
        tuning: &ConvTuning,
        f16: bool,
    ) -> GpuResult<(Tensor, Option<Tensor>)> {
        let relu = ConvOpts { relu: true };
        let (b, cin, h, w) = (x.shape()[0], x.shape()[1], x.shape()[2], x.shape()[3]);
        let cout = stage.last().map(|(wt, _)| wt.shape()[0]).unwrap_or(0);
        let cmax = stage.iter().map(|(wt, _)| wt.shape()[0]).max().unwrap_or(1).max(cin);
        // Each 3×3 conv narrows the valid rows by one at an inner band edge; an even halo keeps
        // band starts even, so the band's pooled rows are the image's.
        let halo = stage.len().div_ceil(2) * 2;
        let row_bytes = (b * cmax * w * DType::F32.size()) as u64;
        let most = ((lim / row_bytes.max(1)) as usize).saturating_sub(2 * halo).max(2) / 2 * 2;
        let bands = h.div_ceil(most);
        let rows = (h.div_ceil(bands).div_ceil(2) * 2).max(2);
        let f = DType::F32.size() as u64;
        let pout = proj.out_channels();
        let projected = Tensor::empty(ctx, "vgg projected level", &[b, pout, h, w], if f16 { DType::F16 } else { DType::F32 })?;
        let (ph, pw) = (h / 2, w / 2);
        let next = if pool { Some(Tensor::empty(ctx, "maxpool out", &[b, cout, ph, pw], DType::F32)?) } else { None };
        // Rows [r0, r1) of `src` `[b, c, sh, sw]` into rows from `d0` of `dst` `[b, c, dh, sw]`.
        let copy_rows = |src: &Tensor, r0: usize, r1: usize, dst: &Tensor, d0: usize| {
            let (c, sh, sw, dh) = (src.shape()[1], src.shape()[2] as u64, src.shape()[3] as u64, dst.shape()[2] as u64);
            let mut batch = ctx.batch();
            for bc in 0..(b * c) as u64 {
                batch.copy(src.buffer(), (bc * sh + r0 as u64) * sw * f, dst.buffer(), (bc * dh + d0 as u64) * sw * f, (r1 - r0) as u64 * sw * f);
            }
            batch.submit();
        };
        let mut r0 = 0;
        while r0 < h {
            let r1 = (r0 + rows).min(h);
            let (i0, i1) = (r0.saturating_sub(halo), (r1 + halo).min(h));
            let band = Tensor::empty(ctx, "vgg stream input band", &[b, cin, i1 - i0, w], DType::F32)?;
            copy_rows(x, i0, i1, &band, 0);
            let mut y = band;
            for (wt, bias) in stage {
                let out = Tensor::empty(ctx, "vgg stream conv band", &[b, wt.shape()[0], i1 - i0, w], DType::F32)?;
                conv2d_into_with(ctx, &y, wt, bias, &relu, &out, tuning)?;
                y = out;
            }
            let pb = proj.forward_band(ctx, &y, h)?;
            if f16 {
                cast::narrow_rows_into(ctx, &pb, r0 - i0, r1 - i0, &projected, r0)?;
            } else {
                copy_rows(&pb, r0 - i0, r1 - i0, &projected, r0);
            }
            drop(pb);
            if let Some(next) = &next {
                let (q0, q1) = (r0 / 2, (r1 / 2).min(ph));
                if q1 > q0 {
                    let pl = Tensor::empty(ctx, "vgg stream pool band", &[b, cout, (i1 - i0) / 2, pw], DType::F32)?;
                    max_pool2x2_into_with(ctx, &y, &pl, tuning)?;
                    copy_rows(&pl, q0 - i0 / 2, q1 - i0 / 2, next, q0);
                }
            }
            r0 = r1;
        }
        Ok((projected, next))
    }

    /// Runs the pyramid and hands each level to `on_level(stride, features)` as soon as its
    /// stage ends (strides 1, 2, 4, 8 in order), without keeping it: the encoder itself drops a
    /// level once the next stage's max-pool has read it, so a caller that keeps only a
    /// projection of each level (RoMa's decoder reads nothing else) never holds the raw
    /// pyramid. The same kernels in the same order as [`VggEncoder::forward_with`].
    pub fn forward_each(
        &self,
        ctx: &GpuContext,
        image: &Tensor,
        tuning: &ConvTuning,
        mut on_level: impl FnMut(usize, &Tensor) -> GpuResult<()>,
    ) -> GpuResult<()> {
        if image.dtype() != DType::F32 || image.shape().len() != 4 {
            return Err(GpuError::Shape {
                op: "roma::VggEncoder::forward",
                message: format!("image must be f32 [B, 3, H, W], got {:?} {:?}", image.dtype(), image.shape()),
            });
        }
        let relu = ConvOpts { relu: true };
        let mut x = image.clone();
        for (i, stage) in self.stages.iter().enumerate() {
            if i > 0 {
                let s = x.shape();
                let out = Tensor::empty(ctx, "maxpool out", &[s[0], s[1], (s[2] / 2).max(1), (s[3] / 2).max(1)], DType::F32)?;
                max_pool2x2_into_with(ctx, &x, &out, tuning)?;
                x = out;
            }
            for (w, b) in stage {
                let s = x.shape();
                let out = Tensor::empty(ctx, "vgg conv out", &[s[0], w.shape()[0], s[2], s[3]], DType::F32)?;
                conv2d_into_with(ctx, &x, w, b, &relu, &out, tuning)?;
                // The layer's input is released here, before the next layer allocates.
                x = out;
            }
            on_level(1 << i, &x)?;
        }
        Ok(())
    }
}
