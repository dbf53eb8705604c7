//! Dense feature maps that [`super::dense::DenseCorrelationMatcher`] consumes, and the weight-free extractors:
//! structural (CFOG-style oriented-gradient channels) and plain intensity (the NCC baseline).

use crate::gpu::{structural, GpuContext, GpuResult, Tensor};

use crate::imaging::GrayImage;

/// One dense feature map on the GPU: `features` is `[C, H, W]`; cell (col j, row i) covers
/// the image area around `((j + 0.5)·stride[0], (i + 0.5)·stride[1])` image pixels.
#[derive(Clone, Debug)]
pub struct FeatureMap {
    /// `[C, H, W]` f32 features, unit L2 norm per cell for the correlation matcher.
    pub features: Tensor,
    /// Image pixels per feature cell along x and y.
    pub stride: [f32; 2],
}

impl FeatureMap {
    /// (width, height) of the map in cells.
    pub fn grid(&self) -> (usize, usize) {
        let s = self.features.shape();
        (s[2], s[1])
    }
    /// Image pixel position of the centre of cell index `k` (row-major).
    pub fn cell_centre(&self, k: usize) -> [f32; 2] {
        let (w, _) = self.grid();
        [((k % w) as f32 + 0.5) * self.stride[0], ((k / w) as f32 + 0.5) * self.stride[1]]
    }
}

/// What a matcher receives for one image: a coarse map for all-pairs correlation, finer maps
/// for hierarchical local-correlation refinement (coarse to fine), and the image size.
#[derive(Clone, Debug)]
pub struct MatchInput {
    /// Coarse features (e.g. stride 16 structural descriptors, or DINOv2 patch tokens).
    pub coarse: FeatureMap,
    /// Finer features, decreasing stride; empty keeps coarse cell centres.
    pub refine: Vec<FeatureMap>,
    /// Image (width, height), pixels.
    pub image_size: [usize; 2],
}

/// The coarse (all-pairs) level: channels pooled to `pool` image pixels per cell, neighbours
/// stacked with radius `stack_radius` and dilation `stack_dilation` (cells), then zero-mean
/// and L2-normalised per cell, which makes the correlation of two cells the Pearson
/// correlation of their oriented-gradient patterns over the stacked neighbourhood.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LevelParams {
    /// Pooling factor (image pixels per cell); a multiple of the base stride.
    pub pool: usize,
    /// Neighbour-stack radius (cells); 0 keeps one cell.
    pub stack_radius: usize,
    /// Neighbour-stack dilation (cells).
    pub stack_dilation: usize,
}

/// Parameters of the structural (CFOG-family) extractor.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct StructuralParams {
    /// Orientation bins over 0–180° (docs/architecture.md §11 prototype: 9).
    pub bins: usize,
    /// The orientation channels are pooled to this stride (image pixels) before smoothing:
    /// the finest level, and 4× fewer pixels for every later kernel.
    pub base_stride: usize,
    /// Gaussian σ of the spatial channel smoothing, image pixels, one CFOG scale per entry;
    /// the scales' channels are concatenated (multi-scale descriptor).
    pub sigmas: Vec<f32>,
    /// \[1,2,1\]/4 smoothing across orientation (CFOG's third-dimension smoothing).
    pub smooth_orientation: bool,
    /// Per-pixel normalisation floor (gradient units of the standardised image): cells with a
    /// channel norm well below it (flat areas) are muted rather than amplified to unit norm.
    pub eps: f32,
    /// Coarse level (all-pairs correlation).
    pub coarse: LevelParams,
    /// Strides (image pixels, multiples of `base_stride`, decreasing) of the refinement
    /// levels: the per-pixel-normalised channels pooled, matched by template ZNCC.
    pub refine_strides: Vec<usize>,
}

impl Default for StructuralParams {
    fn default() -> Self {
        Self {
            bins: 9,
            base_stride: 2,
            sigmas: vec![2.0],
            smooth_orientation: true,
            eps: 0.05,
            coarse: LevelParams { pool: 16, stack_radius: 1, stack_dilation: 1 },
            refine_strides: vec![4, 2],
        }
    }
}

/// Floor of the final per-cell normalisation (descriptor units); only guards 0/0.
const DESCRIPTOR_EPS: f32 = 1e-6;

fn pooled(ctx: &GpuContext, chans: &Tensor, factor: usize) -> GpuResult<Tensor> {
    if factor > 1 {
        structural::pool(ctx, chans, factor)
    } else {
        Ok(chans.clone())
    }
}

fn concat_channels(ctx: &GpuContext, parts: &[Tensor]) -> GpuResult<Tensor> {
    if parts.len() == 1 {
        return Ok(parts[0].clone());
    }
    let (h, w) = (parts[0].shape()[1], parts[0].shape()[2]);
    let c: usize = parts.iter().map(|p| p.shape()[0]).sum();
    let out = Tensor::empty(ctx, "concat", &[c, h, w], crate::gpu::DType::F32)?;
    let mut b = ctx.batch();
    let mut off = 0u64;
    for p in parts {
        let bytes = (p.numel() * 4) as u64;
        b.copy(p.buffer(), 0, out.buffer(), off, bytes);
        off += bytes;
    }
    b.submit();
    Ok(out)
}

fn check_level(what: &str, stride: usize, base: usize) -> GpuResult<usize> {
    if base == 0 || stride == 0 || !stride.is_multiple_of(base) {
        return Err(crate::gpu::GpuError::Shape {
            op: "structural levels",
            message: format!("{what} stride {stride} is not a multiple of the base stride {base}"),
        });
    }
    Ok(stride / base)
}

/// Builds the coarse and refinement levels from base-stride channels `[C, H/b, W/b]`.
fn levels(ctx: &GpuContext, chans: &Tensor, p: &StructuralParams, size: [usize; 2]) -> GpuResult<MatchInput> {
    let b = p.base_stride;
    let cp = pooled(ctx, chans, check_level("coarse", p.coarse.pool, b)?)?;
    let cs = if p.coarse.stack_radius > 0 { structural::stack(ctx, &cp, p.coarse.stack_radius, p.coarse.stack_dilation)? } else { cp };
    let coarse = FeatureMap { features: structural::l2norm(ctx, &cs, true, DESCRIPTOR_EPS)?, stride: [p.coarse.pool as f32; 2] };
    let mut refine = Vec::with_capacity(p.refine_strides.len());
    for &s in &p.refine_strides {
        let f = pooled(ctx, chans, check_level("refinement", s, b)?)?;
        refine.push(FeatureMap { features: f, stride: [s as f32; 2] });
    }
    Ok(MatchInput { coarse, refine, image_size: size })
}

/// Structural features of a gray image already on the GPU (`[H, W]`, standardised):
/// Sobel orientation channels at full resolution, pooled to the base stride, smoothed at
/// each σ, orientation-smoothed and per-pixel normalised (CFOG), then the levels.
pub fn structural_input(ctx: &GpuContext, img: &Tensor, p: &StructuralParams) -> GpuResult<MatchInput> {
    let (h, w) = (img.shape()[0], img.shape()[1]);
    if p.sigmas.is_empty() {
        return Err(crate::gpu::GpuError::Shape { op: "structural features", message: "no smoothing sigma (structural.sigmas is empty)".into() });
    }
    let scales = if p.base_stride == 1 || p.bins <= structural::MAX_POOLED_BINS {
        // The fused chain at the base stride, the gradient channels once for every σ (the
        // full-resolution channels are only ever pooled; rows padded to whole vec4s where the
        // four-column passes apply).
        structural::cfog_scales_pooled_base(ctx, img, p.bins, &p.sigmas, p.smooth_orientation, p.eps, p.base_stride, p.base_stride)?
    } else {
        let base = pooled(ctx, &structural::gradient_bins(ctx, img, p.bins)?, p.base_stride)?;
        let mut scales = Vec::with_capacity(p.sigmas.len());
        for &s in &p.sigmas {
            let blurred = structural::blur(ctx, &base, s / p.base_stride as f32)?;
            scales.push(structural::orient_norm(ctx, &blurred, p.smooth_orientation, p.eps)?);
        }
        scales
    };
    let chans = concat_channels(ctx, &scales)?;
    levels(ctx, &chans, p, [w, h])
}

/// The plain-intensity baseline: the same levels on the standardised intensity itself, so
/// correlating two cells is the NCC of their intensity patches.
pub fn intensity_input(ctx: &GpuContext, img: &Tensor, p: &StructuralParams) -> GpuResult<MatchInput> {
    let (h, w) = (img.shape()[0], img.shape()[1]);
    let chans = pooled(ctx, &img.reshape(&[1, h, w])?, p.base_stride)?;
    levels(ctx, &chans, p, [w, h])
}

/// Uploads a host image as a `[H, W]` tensor.
pub fn upload(ctx: &GpuContext, img: &GrayImage) -> GpuResult<Tensor> {
    Tensor::from_f32(ctx, "gray image", &[img.h, img.w], &img.data)
}
