//! The dense correlation matcher: all-pairs correlation of coarse feature maps on the GPU,
//! mutual nearest neighbours with a confidence, sub-pixel refinement by local correlation on
//! finer features, and spatially balanced sampling of a configurable number of matches
//! (RoMa-like output). Any [`MatchInput`] feeds it: structural features or DINOv2 patch tokens.

use nalgebra::Matrix3;

use crate::gpu::correlation::{self, Along, PackedMap, TemplateFrame};
use crate::gpu::{GpuContext, GpuError, GpuResult};

use super::features::{FeatureMap, MatchInput};
use super::sampling::balanced_sample;
use crate::matching::Match;

/// Errors of a matcher.
#[derive(Debug, thiserror::Error)]
pub enum MatchError {
    /// A GPU operation failed.
    #[error(transparent)]
    Gpu(#[from] GpuError),
    /// The two inputs cannot be matched together.
    #[error("matcher input mismatch: {0}")]
    Input(String),
}

/// How a mutual nearest neighbour's confidence is computed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Confidence {
    /// Product of the row and column softmax probabilities of the pair (temperature `tau`).
    Softmax,
    /// `1 − second/best` of the row and the column (Lowe-style margin), the smaller of the two;
    /// the second best is taken outside the best's 3×3 cell neighbourhood.
    Margin,
}

/// Parameters of [`DenseCorrelationMatcher`].
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct DenseParams {
    /// Confidence measure.
    pub confidence: Confidence,
    /// Softmax temperature on correlations of unit descriptors (RoMa/LoFTR-style dual softmax
    /// uses 0.1 on normalised features).
    pub tau: f32,
    /// Exclusion radius (cells) around the best when looking for the second best.
    pub exclusion: usize,
    /// Matches whose confidence is below this are dropped.
    pub min_confidence: f32,
    /// Matches whose coarse correlation is below this are dropped.
    pub min_score: f32,
    /// Extra search radius of each refinement level, cells of that level, beyond half the
    /// previous level's stride (the position uncertainty it hands down).
    pub refine_margin: usize,
    /// Half-size of the refinement template, image pixels (CFOG registration matches
    /// templates of tens of pixels: single cells are not distinctive across modalities).
    pub template_px: f32,
    /// Template taps from the centre to the edge along each axis (tap spacing adapts to the
    /// level's stride so every level covers the same image area).
    pub template_taps: usize,
    /// Each coarse match seeds `densify²` query points spread over its query cell, all
    /// refined independently (more, and better spread, matches than coarse cells).
    pub densify: usize,
    /// Number of matches returned (RoMa samples 3000 in SCC-Loc's code; docs/architecture.md §7). Not a
    /// config field: the pipeline sets it from `matching.num_matches`.
    #[serde(skip)]
    pub count: usize,
    /// Grid for spatially balanced sampling, cells per side over the query image.
    pub balance_grid: usize,
}

impl Default for DenseParams {
    fn default() -> Self {
        Self {
            confidence: Confidence::Margin,
            tau: 0.1,
            exclusion: 1,
            min_confidence: 0.0,
            min_score: 0.0,
            refine_margin: 2,
            template_px: 24.0,
            template_taps: 4,
            densify: 1,
            count: 3000,
            balance_grid: 8,
        }
    }
}

/// The dense correlation matcher (see the module docs).
#[derive(Clone, Debug, Default)]
pub struct DenseCorrelationMatcher {
    /// Parameters.
    pub params: DenseParams,
}

/// Sub-pixel offset of a peak from its two neighbours by a parabola through the three values,
/// clamped to ±0.5 (the peak cell stays the peak).
pub fn parabolic_offset(left: f32, centre: f32, right: f32) -> f32 {
    let d = left - 2.0 * centre + right;
    if d < 0.0 {
        (0.5 * (left - right) / d).clamp(-0.5, 0.5)
    } else {
        0.0
    }
}

/// Refines every match's map position through all refinement levels of the two inputs,
/// coarse to fine; `uncertainty_px` is how far (image pixels) the given map positions may be
/// off. Returns the template ZNCC at the final peak of each match (−1…1).
pub fn refine(
    ctx: &GpuContext,
    query: &MatchInput,
    map: &MatchInput,
    matches: &mut [Match],
    uncertainty_px: f32,
    p: &DenseParams,
) -> Result<Vec<f32>, MatchError> {
    if query.refine.len() != map.refine.len() {
        return Err(MatchError::Input(format!("refinement levels differ: query {}, map {}", query.refine.len(), map.refine.len())));
    }
    let mut peaks = vec![0.0f32; matches.len()];
    let mut unc = uncertainty_px;
    for (qf, mf) in query.refine.iter().zip(&map.refine) {
        if matches.is_empty() {
            break;
        }
        let stride = mf.stride[0].max(mf.stride[1]);
        let r = (unc / stride).ceil() as usize + p.refine_margin;
        let cells = (p.template_px / stride).round().max(1.0) as usize;
        let step = cells.div_ceil(p.template_taps.max(1)).max(1);
        peaks = refine_level(ctx, qf, mf, r, cells / step, step, matches)?;
        unc = 0.5 * stride;
    }
    Ok(peaks)
}

/// Moves every match's map position to the sub-pixel peak of the template ZNCC between the
/// query features around its query position and the map features in a (2r+1)² window;
/// returns the peak values.
fn refine_level(
    ctx: &GpuContext,
    qf: &FeatureMap,
    mf: &FeatureMap,
    r: usize,
    patch: usize,
    step: usize,
    matches: &mut [Match],
) -> Result<Vec<f32>, MatchError> {
    let pts: Vec<[f32; 4]> =
        matches.iter().map(|m| [m.query[0] / qf.stride[0], m.query[1] / qf.stride[1], m.map[0] / mf.stride[0], m.map[1] / mf.stride[1]]).collect();
    let lc = correlation::corr_patch(ctx, &qf.features, &mf.features, &pts, r, patch, step)?.to_f32(ctx)?;
    Ok(peaks_of(&lc, r, &pts, mf.stride, matches))
}

/// An image's refinement levels packed once ([`correlation::pack_map`]) for any number of
/// [`refine_through`] calls (every hypothesis and guided pass of a registration searches the
/// same fixed image with templates from the same moving image).
pub struct PackedRefine<'a> {
    levels: Vec<(PackedMap<'a>, [f32; 2])>,
}

impl<'a> PackedRefine<'a> {
    /// Packs every refinement level of `map`.
    pub fn new(ctx: &'a GpuContext, map: &MatchInput) -> GpuResult<Self> {
        Ok(Self { levels: map.refine.iter().map(|f| Ok((correlation::pack_map(ctx, &f.features)?, f.stride))).collect::<GpuResult<_>>()? })
    }
}

/// Where the templates of [`refine_through`] come from: the query's own feature maps, read
/// through `to_query` (template-frame pixels → query pixels, a homography). With `bins` ≥ 2
/// the channels are orientation bins (groups of `bins` over 0–180°), rotated by the frame's
/// rotation so a template sees its edges at the orientations the template frame has.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct QueryFrame {
    /// Template-frame pixels → query pixels (column vectors, pixel centres at +0.5).
    pub to_query: Matrix3<f64>,
    /// Orientation bins per channel group (0: channels are not orientations).
    pub bins: usize,
}

/// Rotation (radians, image axes) of the linear part of `h` at pixel `at`: the angle of the
/// nearest rotation to its Jacobian there.
fn rotation_at(h: &Matrix3<f64>, at: [f64; 2]) -> f64 {
    let w = h[(2, 0)] * at[0] + h[(2, 1)] * at[1] + h[(2, 2)];
    let u = h[(0, 0)] * at[0] + h[(0, 1)] * at[1] + h[(0, 2)];
    let v = h[(1, 0)] * at[0] + h[(1, 1)] * at[1] + h[(1, 2)];
    // d(u/w)/dx = (h00 w - u h20) / w², and so on.
    let j = |r: usize, c: usize, num: f64| (h[(r, c)] * w - num * h[(2, c)]) / (w * w);
    let (a, b, c, d) = (j(0, 0, u), j(0, 1, u), j(1, 0, v), j(1, 1, v));
    (c - b).atan2(a + d)
}

/// [`refine`] with the templates read from the query's own features through `frame` (see
/// [`QueryFrame`]) instead of from features of a warped query: every match's `query` position
/// is a template-frame pixel (the template's centre), its `map` position a pixel of the packed
/// map, moved to the peak of each of the first `levels` levels in turn (coarsest first).
/// `uncertainty_px` as in [`refine`].
#[allow(clippy::too_many_arguments)]
pub fn refine_through(
    ctx: &GpuContext,
    query: &PackedRefine<'_>,
    map: &PackedRefine<'_>,
    frame: &QueryFrame,
    matches: &mut [Match],
    uncertainty_px: f32,
    levels: usize,
    p: &DenseParams,
) -> Result<Vec<f32>, MatchError> {
    if query.levels.len() != map.levels.len() {
        return Err(MatchError::Input(format!("refinement levels differ: query {}, map {}", query.levels.len(), map.levels.len())));
    }
    let mut peaks = vec![0.0f32; matches.len()];
    if matches.is_empty() {
        return Ok(peaks);
    }
    // The frame's rotation at the matches' centroid turns the orientation channels.
    let n = matches.len() as f64;
    let centroid = matches.iter().fold([0.0f64; 2], |c, m| [c[0] + m.query[0] as f64 / n, c[1] + m.query[1] as f64 / n]);
    let bin_shift = if frame.bins >= 2 { (rotation_at(&frame.to_query, centroid) * frame.bins as f64 / std::f64::consts::PI) as f32 } else { 0.0 };
    let mut unc = uncertainty_px;
    for ((qf, qs), (mf, ms)) in query.levels.iter().zip(&map.levels).take(levels) {
        let stride = ms[0].max(ms[1]);
        let r = (unc / stride).ceil() as usize + p.refine_margin;
        let cells = (p.template_px / stride).round().max(1.0) as usize;
        let step = cells.div_ceil(p.template_taps.max(1)).max(1);
        // Template-frame cells (at the map level's stride) → query-level cells.
        let to_cells = Matrix3::new(1.0 / qs[0] as f64, 0.0, 0.0, 0.0, 1.0 / qs[1] as f64, 0.0, 0.0, 0.0, 1.0)
            * frame.to_query
            * Matrix3::new(ms[0] as f64, 0.0, 0.0, 0.0, ms[1] as f64, 0.0, 0.0, 0.0, 1.0);
        let g = to_cells / to_cells[(2, 2)];
        let tf = TemplateFrame { homography: std::array::from_fn(|i| g[(i / 3, i % 3)] as f32), bins: frame.bins, bin_shift };
        let pts: Vec<[f32; 4]> = matches.iter().map(|m| [m.query[0] / ms[0], m.query[1] / ms[1], m.map[0] / ms[0], m.map[1] / ms[1]]).collect();
        let lc = correlation::corr_patch_packed(ctx, qf, mf, &tf, &pts, r, cells / step, step)?.to_f32(ctx)?;
        peaks = peaks_of(&lc, r, &pts, *ms, matches);
        unc = 0.5 * stride;
    }
    Ok(peaks)
}

/// Moves every match's map position to the sub-pixel peak of its (2r+1)² window of `lc`
/// (`pts` as handed to corr_patch, map level stride `stride`); returns the peak values.
fn peaks_of(lc: &[f32], r: usize, pts: &[[f32; 4]], stride: [f32; 2], matches: &mut [Match]) -> Vec<f32> {
    let k = 2 * r + 1;
    let mut peaks = Vec::with_capacity(matches.len());
    for (n, m) in matches.iter_mut().enumerate() {
        let win = &lc[n * k * k..(n + 1) * k * k];
        let (arg, peak) = win.iter().enumerate().fold((0, f32::MIN), |b, (o, &v)| if v > b.1 { (o, v) } else { b });
        let (ax, ay) = (arg % k, arg / k);
        let at = |x: usize, y: usize| win[y * k + x];
        let ox = if ax > 0 && ax + 1 < k { parabolic_offset(at(ax - 1, ay), at(ax, ay), at(ax + 1, ay)) } else { 0.0 };
        let oy = if ay > 0 && ay + 1 < k { parabolic_offset(at(ax, ay - 1), at(ax, ay), at(ax, ay + 1)) } else { 0.0 };
        let dx = ax as f32 - r as f32 + ox;
        let dy = ay as f32 - r as f32 + oy;
        // corr_patch searches around the centre of the cell containing the prediction.
        m.map = [(pts[n][2].floor() + 0.5 + dx) * stride[0], (pts[n][3].floor() + 0.5 + dy) * stride[1]];
        peaks.push(peak);
    }
    peaks
}

impl DenseCorrelationMatcher {
    /// Matches two images' features: `query` positions of each [`Match`] are pixels of the
    /// first input's image, `map` positions of the second's (continuous, pixel centres at +0.5).
    pub fn match_pair(&self, ctx: &GpuContext, query: &MatchInput, map: &MatchInput) -> Result<Vec<Match>, MatchError> {
        let p = &self.params;
        let mut matches = coarse_matches(ctx, &query.coarse, &map.coarse, p)?;
        // A coarse match may be off by half a coarse cell.
        refine(ctx, query, map, &mut matches, 0.5 * map.coarse.stride[0].max(map.coarse.stride[1]), p)?;
        Ok(balanced_sample(&matches, query.image_size, p.balance_grid, p.count))
    }
}

/// The coarse stage of [`DenseCorrelationMatcher::match_pair`]: mutual nearest neighbours of
/// the all-pairs correlation of two coarse maps with their confidence, each seeding `densify²`
/// matches at the cell centres (query positions in `qc`'s image pixels, map positions in
/// `mc`'s), not yet refined.
pub fn coarse_matches(ctx: &GpuContext, qc: &FeatureMap, mc: &FeatureMap, p: &DenseParams) -> Result<Vec<Match>, MatchError> {
    {
        if qc.features.shape()[0] != mc.features.shape()[0] {
            return Err(MatchError::Input(format!("coarse channels differ: query {:?}, map {:?}", qc.features.shape(), mc.features.shape())));
        }
        let (qw, _) = qc.grid();
        let (mw, _) = mc.grid();
        let s = correlation::corr_all(ctx, &qc.features, &mc.features)?;
        let rows = correlation::best_along(ctx, &s, Along::Rows, mw, p.exclusion, p.tau)?.to_f32(ctx)?;
        let cols = correlation::best_along(ctx, &s, Along::Cols, qw, p.exclusion, p.tau)?.to_f32(ctx)?;
        drop(s);
        let nq = rows.len() / 4;
        let mut coarse: Vec<(usize, usize, f32)> = Vec::new();
        for i in 0..nq {
            let j = rows[4 * i] as usize;
            let best = rows[4 * i + 1];
            if cols[4 * j] as usize != i || best < p.min_score || best <= 0.0 {
                continue;
            }
            let conf = match p.confidence {
                Confidence::Softmax => (1.0 / rows[4 * i + 3]) * (1.0 / cols[4 * j + 3]),
                Confidence::Margin => {
                    let mr = 1.0 - rows[4 * i + 2].max(0.0) / best;
                    let mcol = 1.0 - cols[4 * j + 2].max(0.0) / best;
                    mr.min(mcol).max(0.0)
                }
            };
            if conf >= p.min_confidence {
                coarse.push((i, j, conf));
            }
        }
        let d = p.densify.max(1);
        let mut matches: Vec<Match> = Vec::with_capacity(coarse.len() * d * d);
        for &(i, j, conf) in &coarse {
            let (q, m) = (qc.cell_centre(i), mc.cell_centre(j));
            for a in 0..d * d {
                let ox = ((a % d) as f32 + 0.5) / d as f32 - 0.5;
                let oy = ((a / d) as f32 + 0.5) / d as f32 - 0.5;
                let (dx, dy) = (ox * qc.stride[0], oy * qc.stride[1]);
                matches.push(Match { query: [q[0] + dx, q[1] + dy], map: [m[0] + dx, m[1] + dy], confidence: conf });
            }
        }
        Ok(matches)
    }
}
