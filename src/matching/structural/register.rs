//! Pairwise registration with the weight-free features, coarse to fine:
//! 1. global: the moving image is warped by a few rotation/scale hypotheses (identity first),
//!    its coarse cells are matched against the fixed image's (all-pairs correlation, mutual
//!    nearest neighbours), refined by template matching, and a robust homography
//!    (`geometry::homography`, LO-RANSAC) scores each; the best gives H₀;
//! 2. guided: a grid of template matches (ZNCC on the structural channels, coarse to fine) is
//!    searched around H₀'s prediction; the robust homography of those matches is the result.
//!
//! The moving image's features are computed once, in its own frame ([`MovingSide`], shared by
//! every fixed image it is registered against: the pipeline's query against each candidate
//! crop), and so are the hypotheses' coarse features. Templates are read from the moving
//! features through the current homography ([`refine_through`]: taps mapped into the moving
//! image, orientation channels turned with the homography's rotation) instead of from features
//! of a re-warped moving image, so no stage re-extracts features per hypothesis or pass.
//!
//! With an upstream alignment ([`AlignmentPrior`], e.g. where weight-free retrieval put the
//! query footprint in the crop) the guided stage also starts from that prior, with the prior's
//! own search radius, and the start that ends with more inliers wins. Cross-modal pairs whose
//! coarse cells do not correlate (night lights, map renderings) still integrate over the whole
//! footprint in retrieval, so its placement is often right where the global stage's is not.

use std::sync::{Arc, Mutex};

use nalgebra::Matrix3;

use crate::geometry::homography::{estimate_homography, estimate_homography_from, Homography, HomographyError, HomographyFit, HomographyParams};
use crate::gpu::{structural, DType, GpuContext, GpuError, Tensor};

use super::dense::{coarse_matches, refine_through, DenseParams, MatchError, PackedRefine, QueryFrame};
use super::features::{intensity_input, structural_input, FeatureMap, MatchInput, StructuralParams};
use super::sampling::balanced_sample;
use crate::imaging::GrayImage;
use crate::matching::{AlignmentPrior, Match};

/// Global hypotheses the guided stage may start from (best first): the identity-near best and
/// one alternative; measured on the remote-sensing scenes (docs/benchmarks.md), more attempts
/// only cost time.
pub const GUIDED_ATTEMPTS: usize = 2;
/// Inliers the global-stage fallback needs: twice the 8 of the final RANSAC's minimum, so a
/// chance fit of the coarse matches is not passed on.
pub const FALLBACK_MIN_INLIERS: usize = 16;
/// A guided attempt from a global start that ends with at least this many inliers is taken
/// without also starting from the prior (a stop when an attempt is clearly good enough; the
/// prior's start is two passes, one of them wide). Measured on the 90 registrations of the demo
/// and the simulated DN1 and OO2 scenes (docs/benchmarks.md, issue 20), every global attempt
/// with 214 inliers or more either ended within 2.4 px of the prior's (at the moving image's
/// corners) or had 10× the inliers of a prior start that had failed; between 100 and 200 the
/// two often disagree and either can win.
pub const CLEAR_GLOBAL_INLIERS: usize = 300;
/// Refinement levels (coarsest first) the global stage refines its coarse matches through: the
/// stride-4 level already places them to about a pixel against the global fit's 8 px threshold,
/// and the guided stage searches again from the global fit.
pub const GLOBAL_REFINE_LEVELS: usize = 1;

/// Where the guided stage of a [`Registration`] started.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GuidedStart {
    /// The global fit of this rank (0 = most inliers).
    Global(usize),
    /// The [`AlignmentPrior`].
    Prior,
    /// Every guided attempt failed; the best global fit's own inliers are the result.
    GlobalFallback,
}

/// The prior's wide first guided pass uses a grid this many times coarser (a quarter of the
/// templates for its larger search windows); a pass at the normal grid and radius follows. Cost,
/// not accuracy: the demo's matching time per query rose 46 % with the wide pass at the normal grid.
pub const PRIOR_GRID_FACTOR: f32 = 2.0;

/// Which features feed the matcher.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Features {
    /// CFOG-family oriented-gradient channels (the weight-free backend).
    Structural,
    /// Standardised intensity patches (NCC): the baseline.
    Intensity,
}

/// Parameters of [`register`].
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct RegisterParams {
    /// Feature family.
    pub features: Features,
    /// Feature parameters (the intensity baseline uses its levels too).
    pub structural: StructuralParams,
    /// Matcher parameters.
    pub dense: DenseParams,
    /// Images whose longer side exceeds this are resized (bilinear, box pre-filter) first,
    /// pixels; bounds the all-pairs matrix (≈ (side/16)⁴ entries).
    pub max_side: usize,
    /// Rotation (degrees, clockwise in the image) and scale hypotheses of the global stage,
    /// tried in order after the identity until one is accepted.
    pub hypotheses: Vec<(f32, f32)>,
    /// A global hypothesis is accepted at once with at least this many RANSAC inliers.
    pub accept_inliers: usize,
    /// Robust homography of the global stage (looser: coarse cells are 16 px).
    pub global_ransac: HomographyParams,
    /// Grid spacing of the guided template matches, pixels of the fixed image.
    pub guided_grid_px: f32,
    /// How far the global homography may be off, pixels (search radius of the guided stage).
    pub guided_uncertainty_px: f32,
    /// Guided matches whose template ZNCC is below this are dropped.
    pub guided_min_zncc: f32,
    /// Guided passes (each re-warps with the latest homography).
    pub guided_passes: usize,
    /// Robust homography of the guided stage (the result).
    pub final_ransac: HomographyParams,
    /// Global hypotheses (best first) the guided stage starts from before giving up.
    pub guided_attempts: usize,
    /// When every guided attempt fails, the best global fit's inliers are the result if their
    /// refit keeps at least this many inliers.
    pub fallback_min_inliers: usize,
    /// A global start's guided result with at least this many inliers is taken without the
    /// prior's start ([`CLEAR_GLOBAL_INLIERS`]; `usize::MAX` always tries the prior too).
    pub clear_global_inliers: usize,
    /// Refinement levels the global stage refines its coarse matches through
    /// ([`GLOBAL_REFINE_LEVELS`]; more than there are: all of them).
    pub global_refine_levels: usize,
}

impl Default for RegisterParams {
    fn default() -> Self {
        Self {
            features: Features::Structural,
            structural: StructuralParams::default(),
            dense: DenseParams::default(),
            max_side: 640,
            // ±20° covers the rotations of the remote-sensing pairs; ×0.8/×1.25 their scales.
            hypotheses: vec![(-15.0, 1.0), (15.0, 1.0), (0.0, 0.8), (0.0, 1.25), (-30.0, 1.0), (30.0, 1.0)],
            accept_inliers: 40,
            global_ransac: HomographyParams { threshold_px: 8.0, ..HomographyParams::prefilter() },
            guided_grid_px: 10.0,
            guided_uncertainty_px: 8.0,
            guided_min_zncc: 0.2,
            guided_passes: 1,
            final_ransac: HomographyParams::postfilter(),
            guided_attempts: GUIDED_ATTEMPTS,
            fallback_min_inliers: FALLBACK_MIN_INLIERS,
            clear_global_inliers: CLEAR_GLOBAL_INLIERS,
            global_refine_levels: GLOBAL_REFINE_LEVELS,
        }
    }
}

/// Errors of [`register`].
#[derive(Debug, thiserror::Error)]
pub enum RegisterError {
    /// Matching failed on the GPU or with the inputs.
    #[error(transparent)]
    Match(#[from] MatchError),
    /// No homography could be estimated from the matches.
    #[error("{stage}: no homography from {matches} matches: {source}")]
    Homography {
        /// Which stage.
        stage: &'static str,
        /// How many matches it had.
        matches: usize,
        /// The estimator's error.
        source: HomographyError,
    },
}

impl From<GpuError> for RegisterError {
    fn from(e: GpuError) -> Self {
        RegisterError::Match(MatchError::Gpu(e))
    }
}

/// Result of [`register`]. Pixel coordinates of the original images, centres at +0.5.
#[derive(Clone, Debug)]
pub struct Registration {
    /// Moving → fixed homography (column vectors, pixel centres at +0.5; convert with
    /// [`crate::matching::mmim::to_gt_convention`] for 0-based centres).
    pub homography: [[f64; 3]; 3],
    /// Final matches (query = moving, map = fixed).
    pub matches: Vec<Match>,
    /// Inlier flag per match.
    pub inliers: Vec<bool>,
    /// Number of inliers.
    pub num_inliers: usize,
    /// Accepted global hypothesis: (rotation degrees, scale).
    pub hypothesis: (f32, f32),
    /// Inliers of the global stage (0 when the guided stage started from the prior).
    pub global_inliers: usize,
    /// Where the guided stage started.
    pub start: GuidedStart,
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

fn features(ctx: &GpuContext, img: &Tensor, p: &RegisterParams) -> Result<MatchInput, GpuError> {
    match p.features {
        Features::Structural => structural_input(ctx, img, &p.structural),
        Features::Intensity => intensity_input(ctx, img, &p.structural),
    }
}

/// Orientation bins per channel group of the features (0: the channels are not orientations).
fn orientation_bins(p: &RegisterParams) -> usize {
    match p.features {
        Features::Structural => p.structural.bins,
        Features::Intensity => 0,
    }
}

fn rows(m: &Matrix3<f64>) -> [[f64; 3]; 3] {
    [[m[(0, 0)], m[(0, 1)], m[(0, 2)]], [m[(1, 0)], m[(1, 1)], m[(1, 2)]], [m[(2, 0)], m[(2, 1)], m[(2, 2)]]]
}

fn f32x9(m: &Matrix3<f64>) -> [f32; 9] {
    let r = rows(m);
    let mut o = [0.0f32; 9];
    for i in 0..9 {
        o[i] = r[i / 3][i % 3] as f32;
    }
    o
}

fn apply(m: &Matrix3<f64>, p: [f32; 2]) -> Option<[f32; 2]> {
    Homography(*m).apply([p[0] as f64, p[1] as f64]).map(|q| [q[0] as f32, q[1] as f32])
}

/// Axis scaling by (`sx`, `sy`).
fn scaling(sx: f64, sy: f64) -> Matrix3<f64> {
    Matrix3::new(sx, 0.0, 0.0, 0.0, sy, 0.0, 0.0, 0.0, 1.0)
}

/// Rotation `deg` (clockwise in image coordinates, y down) and scale `s` about the image
/// centres: moving pixel → fixed-frame pixel.
fn similarity(deg: f32, s: f32, cm: [f64; 2], cf: [f64; 2]) -> Matrix3<f64> {
    let (sn, cs) = (deg as f64).to_radians().sin_cos();
    let s = s as f64;
    let a = Matrix3::new(s * cs, -s * sn, 0.0, s * sn, s * cs, 0.0, 0.0, 0.0, 1.0);
    let t1 = Matrix3::new(1.0, 0.0, -cm[0], 0.0, 1.0, -cm[1], 0.0, 0.0, 1.0);
    let t2 = Matrix3::new(1.0, 0.0, cf[0], 0.0, 1.0, cf[1], 0.0, 0.0, 1.0);
    t2 * a * t1
}

/// The inverse of `h`, or the identity when it has none.
fn inverse(h: &Matrix3<f64>) -> Matrix3<f64> {
    h.try_inverse().unwrap_or_else(Matrix3::identity)
}

/// One global hypothesis's view of the moving image: the moving image warped by the
/// hypothesis's similarity about its centre into a frame that holds all of it, and that
/// frame's coarse features.
struct Hypothesis {
    /// Moving pixels → hypothesis-frame pixels.
    to_frame: Matrix3<f64>,
    /// Coarse features of the warped image.
    coarse: FeatureMap,
    /// Frame (width, height), pixels.
    size: [usize; 2],
}

/// Hypotheses computed so far, by (rotation degrees, scale).
type HypothesisCache = Mutex<Vec<((f32, f32), Arc<Hypothesis>)>>;

/// The moving image's side of a registration, computed once and shared by every fixed image
/// it is registered against with the same feature parameters (the pipeline registers one
/// query against each of its candidate crops): the prepared (resized, standardised) image, its
/// features in its own frame, and the global hypotheses' coarse features, each computed when
/// first needed.
pub struct MovingSide {
    image: GrayImage,
    /// Original moving pixels per prepared pixel (x, y).
    scale: [f32; 2],
    tensor: Tensor,
    features: MatchInput,
    /// What the features depend on: the feature family, its parameters and `max_side`.
    made_with: (Features, StructuralParams, usize),
    hypotheses: HypothesisCache,
}

impl std::fmt::Debug for MovingSide {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MovingSide").field("size", &[self.image.w, self.image.h]).field("scale", &self.scale).finish_non_exhaustive()
    }
}

impl MovingSide {
    /// Prepares `moving` (resized to `p.max_side`, standardised) and computes its features.
    pub fn new(ctx: &GpuContext, moving: &GrayImage, p: &RegisterParams) -> Result<Self, RegisterError> {
        if moving.w == 0 || moving.h == 0 || moving.data.len() != moving.w * moving.h {
            return Err(RegisterError::Match(MatchError::Input(format!("moving image is {}x{} with {} pixels", moving.w, moving.h, moving.data.len()))));
        }
        let (image, scale) = prepare(moving, p.max_side);
        let tensor = Tensor::from_f32(ctx, "moving", &[image.h, image.w], &image.data)?;
        let features = features(ctx, &tensor, p)?;
        Ok(Self { image, scale, tensor, features, made_with: (p.features, p.structural.clone(), p.max_side), hypotheses: Mutex::new(Vec::new()) })
    }

    /// Whether this side was made with `p`'s feature settings.
    pub fn fits(&self, p: &RegisterParams) -> bool {
        self.made_with.0 == p.features && self.made_with.1 == p.structural && self.made_with.2 == p.max_side
    }

    /// The coarse features of hypothesis (`deg`, `s`), computed on first use.
    fn hypothesis(&self, ctx: &GpuContext, deg: f32, s: f32, p: &RegisterParams) -> Result<Arc<Hypothesis>, RegisterError> {
        let mut cache = self.hypotheses.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((_, h)) = cache.iter().find(|(k, _)| *k == (deg, s)) {
            return Ok(h.clone());
        }
        let (w, h) = (self.image.w, self.image.h);
        let cm = [w as f64 / 2.0, h as f64 / 2.0];
        let hyp = if deg == 0.0 && s == 1.0 {
            Hypothesis { to_frame: Matrix3::identity(), coarse: self.features.coarse.clone(), size: [w, h] }
        } else {
            // The frame: the bounding box of the transformed image, about its centre.
            let a = similarity(deg, s, cm, [0.0, 0.0]);
            let (mut hx, mut hy) = (0.0f64, 0.0f64);
            for (x, y) in [(0.0, 0.0), (w as f64, 0.0), (0.0, h as f64), (w as f64, h as f64)] {
                let q = Homography(a).apply([x, y]).unwrap_or([0.0, 0.0]);
                hx = hx.max(q[0].abs());
                hy = hy.max(q[1].abs());
            }
            let (fw, fh) = (((2.0 * hx).ceil() as usize).max(1), ((2.0 * hy).ceil() as usize).max(1));
            let to_frame = similarity(deg, s, cm, [fw as f64 / 2.0, fh as f64 / 2.0]);
            // The warp kernel samples the source at (frame → moving) and treats w <= 0 as
            // outside; plane 0 holds the values, 0 (the standardised mean) outside the image.
            let warped = structural::warp(ctx, &self.tensor, &f32x9(&inverse(&to_frame)), fw, fh)?;
            let plane = Tensor::empty(ctx, "hypothesis image", &[fh, fw], DType::F32)?;
            let mut b = ctx.batch();
            b.copy(warped.buffer(), 0, plane.buffer(), 0, (fw * fh * 4) as u64);
            b.submit();
            Hypothesis { to_frame, coarse: features(ctx, &plane, p)?.coarse, size: [fw, fh] }
        };
        let hyp = Arc::new(hyp);
        cache.push(((deg, s), hyp.clone()));
        Ok(hyp)
    }
}

/// The guided stage (see the module docs) from the moving → fixed homography `h_start`:
/// matches in the moving image's pixels (query) and the fixed image's (map), with their fit.
/// `wide` starts with a pass at [`PRIOR_GRID_FACTOR`]× the grid spacing and the given
/// `uncertainty_px`, then makes at least one pass at the normal grid and radius.
#[allow(clippy::too_many_arguments)]
fn guided(
    ctx: &GpuContext,
    ms: &MovingSide,
    moving: &PackedRefine<'_>,
    fixed: &PackedRefine<'_>,
    fsize: [usize; 2],
    h_start: Matrix3<f64>,
    uncertainty_px: f32,
    wide: bool,
    p: &RegisterParams,
) -> Result<(Vec<Match>, HomographyFit), RegisterError> {
    let mp = &ms.image;
    let mut h0 = h_start;
    let mut result = None;
    let mut unc = uncertainty_px;
    let passes = if wide { p.guided_passes.max(1) + 1 } else { p.guided_passes.max(1) };
    for pass in 0..passes {
        let inv = inverse(&h0);
        let margin = p.dense.template_px;
        let mut seeds = Vec::new();
        let g = p.guided_grid_px.max(1.0) * if wide && pass == 0 { PRIOR_GRID_FACTOR } else { 1.0 };
        let mut y = margin;
        while y < fsize[1] as f32 - margin {
            let mut x = margin;
            while x < fsize[0] as f32 - margin {
                // Keep points whose template lies inside the moving image.
                let inside = [(-margin, -margin), (margin, -margin), (-margin, margin), (margin, margin)]
                    .iter()
                    .all(|&(dx, dy)| apply(&inv, [x + dx, y + dy]).is_some_and(|q| q[0] >= 0.0 && q[1] >= 0.0 && q[0] <= mp.w as f32 && q[1] <= mp.h as f32));
                if inside {
                    seeds.push(Match { query: [x, y], map: [x, y], confidence: 0.0 });
                }
                x += g;
            }
            y += g;
        }
        // Templates centred on the fixed-frame grid, read from the moving features through H₀⁻¹.
        let frame = QueryFrame { to_query: inv, bins: orientation_bins(p) };
        let peaks = refine_through(ctx, moving, fixed, &frame, &mut seeds, unc, usize::MAX, &p.dense)?;
        // Later passes start from this pass's fit.
        unc = p.guided_uncertainty_px;
        let mut matches: Vec<Match> = Vec::with_capacity(seeds.len());
        for (m, &z) in seeds.iter().zip(&peaks) {
            if z >= p.guided_min_zncc {
                if let Some(q) = apply(&inv, m.query) {
                    matches.push(Match { query: q, map: m.map, confidence: z.clamp(0.0, 1.0) });
                }
            }
        }
        // The homography the templates were placed through is a start of the fit: the
        // guided matches were searched around it.
        let fit = estimate_homography_from(&matches, &p.final_ransac, &[Homography(h0)]).map_err(|e| RegisterError::Homography {
            stage: "guided",
            matches: matches.len(),
            source: e,
        })?;
        h0 = fit.homography.0;
        result = Some((matches, fit));
    }
    result.ok_or(RegisterError::Homography { stage: "guided", matches: 0, source: HomographyError::TooFewPoints { needed: 4, found: 0 } })
}

/// Registers `moving` onto `fixed` (see the module docs).
pub fn register(ctx: &GpuContext, fixed: &GrayImage, moving: &GrayImage, p: &RegisterParams) -> Result<Registration, RegisterError> {
    register_with_prior(ctx, fixed, moving, p, None)
}

/// [`register`] with an optional upstream alignment (see the module docs).
pub fn register_with_prior(
    ctx: &GpuContext,
    fixed: &GrayImage,
    moving: &GrayImage,
    p: &RegisterParams,
    prior: Option<&AlignmentPrior>,
) -> Result<Registration, RegisterError> {
    let side = MovingSide::new(ctx, moving, p)?;
    register_side(ctx, fixed, &side, p, prior)
}

/// [`register_with_prior`] with the moving image's side computed beforehand
/// ([`MovingSide::new`] with the same feature settings: `Input` error otherwise), so one
/// moving image can be registered against many fixed ones at the cost of one feature
/// extraction.
pub fn register_side(
    ctx: &GpuContext,
    fixed: &GrayImage,
    ms: &MovingSide,
    p: &RegisterParams,
    prior: Option<&AlignmentPrior>,
) -> Result<Registration, RegisterError> {
    if !ms.fits(p) {
        return Err(RegisterError::Match(MatchError::Input("the moving side was prepared with other feature settings".into())));
    }
    if fixed.w == 0 || fixed.h == 0 || fixed.data.len() != fixed.w * fixed.h {
        return Err(RegisterError::Match(MatchError::Input(format!("fixed image is {}x{} with {} pixels", fixed.w, fixed.h, fixed.data.len()))));
    }
    let (fp, fb) = prepare(fixed, p.max_side);
    let mb = ms.scale;
    let ft = Tensor::from_f32(ctx, "fixed", &[fp.h, fp.w], &fp.data)?;
    let fi = features(ctx, &ft, p)?;
    let packed = PackedRefine::new(ctx, &fi)?;
    let mpacked = PackedRefine::new(ctx, &ms.features)?;
    let bins = orientation_bins(p);

    // 1. Global stage: every hypothesis's robust fit, best first.
    let mut fits: Vec<(usize, Matrix3<f64>, (f32, f32), Vec<Match>)> = Vec::new();
    let hyps = std::iter::once((0.0f32, 1.0f32)).chain(p.hypotheses.iter().copied());
    for (deg, s) in hyps {
        let hyp = ms.hypothesis(ctx, deg, s, p)?;
        let mut coarse = coarse_matches(ctx, &hyp.coarse, &fi.coarse, &p.dense)?;
        // Refined with templates read from the moving features through the hypothesis; a
        // coarse match may be off by half a coarse cell.
        let frame = QueryFrame { to_query: inverse(&hyp.to_frame), bins };
        refine_through(ctx, &mpacked, &packed, &frame, &mut coarse, 0.5 * fi.coarse.stride[0].max(fi.coarse.stride[1]), p.global_refine_levels, &p.dense)?;
        let matches = balanced_sample(&coarse, hyp.size, p.dense.balance_grid, p.dense.count);
        if let Ok(fit) = estimate_homography(&matches, &p.global_ransac) {
            let accepted = fit.num_inliers >= p.accept_inliers;
            // The global inliers in the moving image's own pixels (the fallback result).
            let back = inverse(&hyp.to_frame);
            let inl: Vec<Match> =
                matches.iter().zip(&fit.inliers).filter(|(_, &k)| k).filter_map(|(m, _)| apply(&back, m.query).map(|q| Match { query: q, ..*m })).collect();
            fits.push((fit.num_inliers, fit.homography.0 * hyp.to_frame, (deg, s), inl));
            if accepted {
                break;
            }
        }
    }
    fits.sort_by_key(|f| std::cmp::Reverse(f.0));
    let no_global = || RegisterError::Homography { stage: "global", matches: 0, source: HomographyError::TooFewPoints { needed: 4, found: 0 } };
    if fits.is_empty() && prior.is_none() {
        return Err(no_global());
    }
    let fsize = [fp.w, fp.h];

    // 2. Guided stage from the best global hypotheses in turn: a wrong global homography can
    // leave no template above the ZNCC floor, and the next hypothesis may be the right one.
    let mut last_err = None;
    let mut result = None;
    for (rank, (global_inliers, h_start, hypothesis, _)) in fits.iter().enumerate().take(p.guided_attempts.max(1)) {
        match guided(ctx, ms, &mpacked, &packed, fsize, *h_start, p.guided_uncertainty_px, false, p) {
            Ok((m, fit)) => {
                result = Some((m, fit, *global_inliers, *hypothesis, GuidedStart::Global(rank)));
                break;
            }
            Err(e) => last_err = Some(e),
        }
    }
    // The prior's start, even when the global start lands near the prior: that can still be a
    // wrong local fit which the prior's wide first pass escapes (three of the 60 end-to-end
    // queries, docs/benchmarks.md). The start with more final inliers wins. Not after a global
    // start that is clearly good ([`CLEAR_GLOBAL_INLIERS`]).
    let clear = result.as_ref().is_some_and(|(_, fit, ..)| fit.num_inliers >= p.clear_global_inliers);
    if let Some(pr) = prior.filter(|_| !clear) {
        // Original pixels → the prepared (resized) images' pixels.
        let hp = scaling(1.0 / fb[0] as f64, 1.0 / fb[1] as f64) * Matrix3::from_row_slice(&pr.homography.concat()) * scaling(mb[0] as f64, mb[1] as f64);
        let unc = (pr.uncertainty_px / fb[0].min(fb[1])).max(p.guided_uncertainty_px);
        if hp.iter().all(|v| v.is_finite()) {
            match guided(ctx, ms, &mpacked, &packed, fsize, hp, unc, true, p) {
                Ok((m, fit)) if result.as_ref().is_none_or(|(_, best, ..)| fit.num_inliers > best.num_inliers) => {
                    result = Some((m, fit, 0, (0.0, 1.0), GuidedStart::Prior));
                }
                Ok(_) => {}
                Err(e) => last_err = last_err.or(Some(e)),
            }
        }
    }
    let (mut matches, fit, global_inliers, hypothesis, start) = match result {
        Some(r) => r,
        // Every guided attempt failed: the best global fit's own inliers, when there are enough
        // for a homography, are still a registration (coarser: 16 px cells, refined at 4 px).
        None => {
            let Some((gi, _, hyp, inl)) = fits.first() else { return Err(last_err.unwrap_or_else(no_global)) };
            match estimate_homography(inl, &p.final_ransac) {
                Ok(fit) if fit.num_inliers >= p.fallback_min_inliers => (inl.clone(), fit, *gi, *hyp, GuidedStart::GlobalFallback),
                _ => {
                    return Err(last_err.unwrap_or(RegisterError::Homography {
                        stage: "guided",
                        matches: 0,
                        source: HomographyError::TooFewPoints { needed: 4, found: 0 },
                    }))
                }
            }
        }
    };

    // Back to the original images' pixels.
    let h = scaling(fb[0] as f64, fb[1] as f64) * fit.homography.0 * scaling(1.0 / mb[0] as f64, 1.0 / mb[1] as f64);
    for m in &mut matches {
        m.query = [m.query[0] * mb[0], m.query[1] * mb[1]];
        m.map = [m.map[0] * fb[0], m.map[1] * fb[1]];
    }
    let h = h / h[(2, 2)];
    Ok(Registration { homography: rows(&h), matches, inliers: fit.inliers, num_inliers: fit.num_inliers, hypothesis, global_inliers, start })
}
