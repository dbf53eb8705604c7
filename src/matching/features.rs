//! Dense feature maps that the [`super::Matcher`] consumes, and the weight-free extractors:
//! structural (CFOG-style oriented-gradient channels) and plain intensity (the NCC baseline).

use crate::gpu::{structural, GpuContext, GpuResult, Tensor};

use super::image::GrayImage;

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

/// What a matcher receives for one image: a coarse map for all-pairs correlation, an optional
/// finer map for sub-pixel refinement, and the image size in pixels.
#[derive(Clone, Debug)]
pub struct MatchInput {
    /// Coarse features (e.g. stride 8 structural descriptors, or DINOv2 patch tokens).
    pub coarse: FeatureMap,
    /// Finer features for local-correlation refinement; `None` keeps coarse cell centres.
    pub fine: Option<FeatureMap>,
    /// Image (width, height), pixels.
    pub image_size: [usize; 2],
}

/// One level of descriptors: orientation channels pooled by `pool`, neighbours stacked with
/// radius `stack_radius` and dilation `stack_dilation` (in pooled cells), then zero-mean and
/// L2-normalised per cell, which makes the correlation of two cells a Pearson correlation of
/// their oriented-gradient patterns.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LevelParams {
    /// Pooling factor (image pixels per cell).
    pub pool: usize,
    /// Neighbour-stack radius (cells); 0 keeps one cell.
    pub stack_radius: usize,
    /// Neighbour-stack dilation (cells).
    pub stack_dilation: usize,
}

/// Parameters of the structural (CFOG-family) extractor.
#[derive(Clone, Debug, PartialEq)]
pub struct StructuralParams {
    /// Orientation bins over 0–180° (design.md §11 prototype: 9).
    pub bins: usize,
    /// Gaussian σ of the spatial channel smoothing, image pixels, one CFOG scale per entry;
    /// the scales' channels are concatenated (multi-scale descriptor).
    pub sigmas: Vec<f32>,
    /// [1,2,1]/4 smoothing across orientation (CFOG's third-dimension smoothing).
    pub smooth_orientation: bool,
    /// Per-pixel normalisation floor (gradient units of the standardised image): pixels with a
    /// channel norm well below it (flat areas) are muted rather than amplified to unit norm.
    pub eps: f32,
    /// Coarse level (all-pairs correlation).
    pub coarse: LevelParams,
    /// Fine level (refinement by local correlation).
    pub fine: LevelParams,
}

impl Default for StructuralParams {
    fn default() -> Self {
        Self {
            bins: 9,
            sigmas: vec![2.0],
            smooth_orientation: true,
            eps: 0.05,
            coarse: LevelParams { pool: 8, stack_radius: 2, stack_dilation: 1 },
            fine: LevelParams { pool: 2, stack_radius: 2, stack_dilation: 2 },
        }
    }
}

/// Floor of the final per-cell normalisation (descriptor units); only guards 0/0.
const DESCRIPTOR_EPS: f32 = 1e-6;

fn level(ctx: &GpuContext, chans: &Tensor, lp: &LevelParams) -> GpuResult<FeatureMap> {
    let pooled = if lp.pool > 1 { structural::pool(ctx, chans, lp.pool)? } else { chans.clone() };
    let stacked = if lp.stack_radius > 0 { structural::stack(ctx, &pooled, lp.stack_radius, lp.stack_dilation)? } else { pooled };
    let features = structural::l2norm(ctx, &stacked, true, DESCRIPTOR_EPS)?;
    Ok(FeatureMap { features, stride: [lp.pool as f32, lp.pool as f32] })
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

/// Structural features of a gray image already on the GPU (`[H, W]`, standardised).
pub fn structural_input(ctx: &GpuContext, img: &Tensor, p: &StructuralParams) -> GpuResult<MatchInput> {
    let (h, w) = (img.shape()[0], img.shape()[1]);
    let mut scales = Vec::with_capacity(p.sigmas.len());
    for &s in &p.sigmas {
        scales.push(structural::cfog(ctx, img, p.bins, s, p.smooth_orientation, p.eps)?);
    }
    let chans = concat_channels(ctx, &scales)?;
    Ok(MatchInput { coarse: level(ctx, &chans, &p.coarse)?, fine: Some(level(ctx, &chans, &p.fine)?), image_size: [w, h] })
}

/// The plain-intensity baseline: the same pooling/stacking/normalisation on the standardised
/// intensity itself, so correlating two cells is the NCC of their intensity patches.
pub fn intensity_input(ctx: &GpuContext, img: &Tensor, p: &StructuralParams) -> GpuResult<MatchInput> {
    let (h, w) = (img.shape()[0], img.shape()[1]);
    let chans = img.reshape(&[1, h, w])?;
    Ok(MatchInput { coarse: level(ctx, &chans, &p.coarse)?, fine: Some(level(ctx, &chans, &p.fine)?), image_size: [w, h] })
}

/// Uploads a host image as a `[H, W]` tensor.
pub fn upload(ctx: &GpuContext, img: &GrayImage) -> GpuResult<Tensor> {
    Tensor::from_f32(ctx, "gray image", &[img.h, img.w], &img.data)
}
