//! Pairwise registration with the weight-free features: moving (query) matched against fixed
//! (map) by the dense correlation matcher; the robust homography comes from `geom`.

use crate::gpu::{GpuContext, GpuResult};

use super::dense::{DenseCorrelationMatcher, DenseParams, MatchError, Matcher};
use super::features::{intensity_input, structural_input, upload, MatchInput, StructuralParams};
use super::image::GrayImage;
use super::Match;

/// Which features feed the matcher.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Features {
    /// CFOG-family oriented-gradient channels (the weight-free backend).
    Structural,
    /// Standardised intensity patches (NCC): the baseline.
    Intensity,
}

/// Parameters of [`match_images`].
#[derive(Clone, Debug, PartialEq)]
pub struct RegisterParams {
    /// Feature family.
    pub features: Features,
    /// Feature parameters (the intensity baseline uses its pooling/stacking levels).
    pub structural: StructuralParams,
    /// Matcher parameters.
    pub dense: DenseParams,
    /// Images whose longer side exceeds this are resized (bilinear, box pre-filter) before
    /// matching, pixels; bounds the all-pairs matrix (≈ (side/8)⁴ cells², 4 bytes each).
    pub max_side: usize,
}

impl Default for RegisterParams {
    fn default() -> Self {
        Self { features: Features::Structural, structural: StructuralParams::default(), dense: DenseParams::default(), max_side: 640 }
    }
}

fn prepare(img: &GrayImage, max_side: usize) -> (GrayImage, [f32; 2]) {
    let side = img.w.max(img.h);
    if side <= max_side {
        return (img.standardized(), [1.0, 1.0]);
    }
    let s = max_side as f32 / side as f32;
    let (w, h) = (((img.w as f32 * s).round() as usize).max(1), ((img.h as f32 * s).round() as usize).max(1));
    (img.resized(w, h).standardized(), [img.w as f32 / w as f32, img.h as f32 / h as f32])
}

/// Features of one image under `p` (after [`RegisterParams::max_side`] resizing); returns the
/// input and the factor from its pixels back to the original image's.
pub fn features_of(ctx: &GpuContext, img: &GrayImage, p: &RegisterParams) -> GpuResult<(MatchInput, [f32; 2])> {
    let (prep, back) = prepare(img, p.max_side);
    let t = upload(ctx, &prep)?;
    let input = match p.features {
        Features::Structural => structural_input(ctx, &t, &p.structural)?,
        Features::Intensity => intensity_input(ctx, &t, &p.structural)?,
    };
    Ok((input, back))
}

/// Matches `moving` (query side of each [`Match`]) against `fixed` (map side); positions are
/// pixels of the original images, centres at +0.5.
pub fn match_images(ctx: &GpuContext, fixed: &GrayImage, moving: &GrayImage, p: &RegisterParams) -> Result<Vec<Match>, MatchError> {
    let (fi, fb) = features_of(ctx, fixed, p)?;
    let (mi, mb) = features_of(ctx, moving, p)?;
    let matcher = DenseCorrelationMatcher { params: p.dense.clone() };
    let mut m = matcher.match_pair(ctx, &mi, &fi)?;
    for x in &mut m {
        x.query = [x.query[0] * mb[0], x.query[1] * mb[1]];
        x.map = [x.map[0] * fb[0], x.map[1] * fb[1]];
    }
    Ok(m)
}
