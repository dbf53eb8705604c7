//! The pipeline's configuration: every threshold of every stage, in one struct settable from a
//! TOML/YAML file and `--set key.path=value`. Defaults: the paper's hyperparameter table; where
//! it is silent, the authors' code (docs/architecture.md §7).

use std::path::PathBuf;

use super::error::ConfigRangeError;
use crate::filter::CsatsfParams;
use crate::geo::camera::{CameraCalibration, Distortion, MAX_DISTORTION_COEFFICIENT};
use crate::geo::query::MAX_ABS_HEIGHT_M;
use crate::geo::search::{self, TileParams};
use crate::matching::structural::register::RegisterParams;
use crate::pose::{PoseParams, PriorSigmas};
use crate::retrieval::database::DEFAULT_SIDE_TOLERANCE;
use crate::retrieval::sgva::SgvaParams;
use crate::retrieval::structural::StructuralRetrievalParams;
use crate::retrieval::DINOV2_RETRIEVAL_SIZE;
use crate::select::CdRapsParams;

/// Retrieval top-N (the paper's main setting, Top-5).
pub const TOP_N: usize = 5;
/// Shorter query side the matcher works at, pixels (see [`MatchingConfig::min_side`]). 160
/// (10 cells of the stride-16 coarse level). 320 → 200 took 0.37× the CPU time at the same
/// accuracy (640×512 suite scenes, seeds 0–2; docs/benchmarks.md, "Seed-stable fits"); 200 →
/// 160, seeds 0–2: 0.71× the CPU time on 96 suite queries (within 5/10/20 m, mean of seeds,
/// 41.7/49.7/56.3 against 40.0/47.7/53.3) and 0.87× on 96 dev queries (64.0/76.7/85.7 against
/// 65.3/78.0/86.3), every scene within one query of 200 (docs/benchmarks.md, "Cheaper
/// settings, measured").
pub const MATCH_MIN_SIDE: usize = 160;
/// Longer side the localizer's matcher resizes each image down to, pixels
/// (`matching.register.max_side`; [`RegisterParams`]'s own default, 640, serves the pair
/// registration of `sccloc match`). It binds only on maps finer than the frame needs (the query
/// at map scale, or its map crop, longer than 400 px): on the dev scenes and the suite every
/// answer was identical at 400 and 640; on 0.3 m/px maps with 640 × 512 frames at 250–350 m it
/// took the matching stage from 2.6 to 1.1 s per query at the same accuracy
/// (docs/benchmarks.md, "Fine maps").
pub const MATCH_MAX_SIDE: usize = 400;
/// Global (rotation°, scale) hypotheses of the matcher after retrieval's alignment, beyond the
/// identity: none. Retrieval already put the heading within half a step of its grid (2.5°) and
/// the scale is the telemetry's (±5 % height errors measured), which the stride-16 coarse cells
/// and the guided templates absorb; the residual
/// grid (±2.5°, ×0.95/1.05) moved at most one of 96 dev queries at Acc@5/10/20 under RANSAC seeds
/// 0 and 1 and took a quarter of the evaluation's time (docs/benchmarks.md, session 12).
pub const RESIDUAL_HYPOTHESES: [(f32, f32); 0] = [];

/// The scale the query is matched at: the telemetry's, not the retrieval hypothesis's.
/// Retrieval's raw NCC favours the smaller template (scale 0.9 won on 12 of 36 true tiles of
/// the exact-telemetry held-out queries, where the truth is 1.0), and the matcher's guided
/// templates then start 10 % off; on the 12 held-out pairs (192 queries, seeds 0–2) within
/// 10 / 20 m rose from 97.3 / 106.3 to 101.0 / 112.3 (docs/benchmarks.md, "One
/// scale"), while taking the hypothesis's scale only for the prior start lost on the suite.
pub const QUERY_SCALE: QueryScale = QueryScale::Telemetry;

/// Seed of RoMa's match sampling (the reference draws with torch's global generator; any fixed
/// seed makes a run reproducible).
pub const ROMA_SAMPLE_SEED: u64 = 0;

/// Which dense matcher runs between the query and each candidate crop.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum MatcherKind {
    /// Weight-free structural (CFOG) registration (no checkpoint needed).
    #[default]
    Structural,
    /// MINIMA-RoMa (the paper's matcher; needs `--roma-weights` and the DINOv2 `--weights`):
    /// dense warp, then the reference's threshold-balanced sample of `num_matches`.
    Roma,
}

/// Where the matcher takes a candidate's scale from (`matching.query_scale`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum QueryScale {
    /// The candidate's retrieval hypothesis (0.9, 1.0 or 1.1 times the prior's scale).
    Retrieval,
    /// The telemetry's: the prior's query → map scale (height and pitch priors, the camera's
    /// intrinsics, the map's GSD). Only where the matcher takes retrieval's placement as a
    /// start of its own search ([`crate::matching::PairMatcher::uses_prior`]); the others keep
    /// the hypothesis's scale.
    #[default]
    Telemetry,
}

/// Which retrieval backend runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum RetrievalBackend {
    /// Weight-free structural (CFOG) rotation/scale search (no checkpoint needed).
    #[default]
    Structural,
    /// DINOv2 tiles + GeM (needs `--weights`).
    Dinov2,
}

/// Search-area settings (paper: 600 × 600 m).
#[derive(Clone, Copy, Debug, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct SearchConfig {
    /// Side of the square search area, metres.
    pub side_m: f64,
}

impl Default for SearchConfig {
    fn default() -> Self {
        Self { side_m: search::SEARCH_SIDE_M }
    }
}

/// Tiling settings (docs/architecture.md §7).
#[derive(Clone, Copy, Debug, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct TileConfig {
    /// s_gsd: tile side over the query footprint.
    pub s_gsd: f64,
    /// Overlap, percent.
    pub cover_percent: f64,
    /// Smallest tile side, pixels.
    pub min_block: usize,
    /// Share of valid pixels a DINOv2 tile needs.
    pub min_valid: f64,
}

impl Default for TileConfig {
    fn default() -> Self {
        let t = TileParams::default();
        Self { s_gsd: t.s_gsd, cover_percent: t.cover_percent, min_block: t.min_block, min_valid: t.min_valid }
    }
}

impl TileConfig {
    /// The tiling parameters of [`crate::geo::search`].
    pub fn params(&self) -> TileParams {
        TileParams { s_gsd: self.s_gsd, cover_percent: self.cover_percent, min_block: self.min_block, min_valid: self.min_valid }
    }
}

/// Retrieval settings.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct RetrievalConfig {
    /// Backend.
    pub backend: RetrievalBackend,
    /// Candidates kept (Top-N).
    pub top_n: usize,
    /// Weight-free search settings.
    pub structural: StructuralRetrievalParams,
    /// DINOv2 input side, pixels (multiple of 14).
    pub dinov2_size: usize,
    /// Tile database of `sccloc build-db` (DINOv2 backend only): when its fingerprint matches
    /// the inputs, its map-fixed tiles shortlist the top-N instead of describing every tile of
    /// the rotated search area live (see [`crate::retrieval::database`]).
    pub database: Option<PathBuf>,
    /// Largest relative difference between the tile side a query needs and the database's
    /// nearest side for the database to be used (otherwise: live retrieval).
    pub database_side_tolerance: f64,
}

impl Default for RetrievalConfig {
    fn default() -> Self {
        Self {
            backend: RetrievalBackend::Structural,
            top_n: TOP_N,
            structural: StructuralRetrievalParams::default(),
            dinov2_size: DINOV2_RETRIEVAL_SIZE,
            database: None,
            database_side_tolerance: DEFAULT_SIDE_TOLERANCE,
        }
    }
}

/// SGVA settings with its switch.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct SgvaConfig {
    /// Run SGVA (off: the ablation without it; the crop is the tile).
    pub enabled: bool,
    /// Its parameters.
    #[serde(flatten)]
    pub params: SgvaParams,
}

impl Default for SgvaConfig {
    fn default() -> Self {
        Self { enabled: true, params: SgvaParams::default() }
    }
}

/// Dense-matching settings.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct MatchingConfig {
    /// Matches sampled per candidate (authors: 3000).
    pub num_matches: usize,
    /// Both images are upsampled together until the query's shorter side reaches this many
    /// pixels: at map GSD a small footprint leaves the matcher's stride-16 coarse level only a
    /// handful of cells.
    pub min_side: usize,
    /// The weight-free (structural) matcher: features, dense matching, global hypotheses and
    /// guided stage (`matching::register`). Its `hypotheses` default to none beyond the identity
    /// ([`RESIDUAL_HYPOTHESES`]: retrieval already aligned the heading); its match count is
    /// `num_matches`; its `max_side` is [`MATCH_MAX_SIDE`].
    pub register: RegisterParams,
    /// The dense matcher: `structural` or `roma`.
    pub matcher: MatcherKind,
    /// Which scale the query is matched at: `telemetry` (the prior's, default) or `retrieval`
    /// (the candidate's hypothesis; see [`QUERY_SCALE`]).
    pub query_scale: QueryScale,
    /// Seed of RoMa's match sampling.
    pub roma_seed: u64,
    /// RoMa's coarse resolution (h, w), pixels, multiples of 56 (reference: 560²).
    pub roma_coarse: [usize; 2],
    /// RoMa's fine resolution (h, w), pixels, multiples of 8 (reference: 864²); `None` skips
    /// the fine pass.
    pub roma_fine: Option<[usize; 2]>,
}

impl Default for MatchingConfig {
    fn default() -> Self {
        Self {
            num_matches: RegisterParams::default().dense.count,
            min_side: MATCH_MIN_SIDE,
            register: RegisterParams { hypotheses: RESIDUAL_HYPOTHESES.to_vec(), max_side: MATCH_MAX_SIDE, ..RegisterParams::default() },
            matcher: MatcherKind::Structural,
            query_scale: QUERY_SCALE,
            roma_seed: ROMA_SAMPLE_SEED,
            roma_coarse: crate::matching::roma::model::DEFAULT_COARSE,
            roma_fine: Some(crate::matching::roma::model::DEFAULT_FINE),
        }
    }
}

/// A calibrated camera for every query that carries none of its own (`camera.*`): intrinsics
/// in pixels of the metadata's full frame (`width` × `height`), all four or none, and OpenCV's
/// Brown–Conrady coefficients (`k1, k2, p1, p2, k3`, dimensionless). Unset: the pinhole from the
/// sensor diagonal and focal length (the authors' model). A query's own calibration (metadata
/// keys, `localize --camera`) wins over this one as a whole.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct CameraConfig {
    /// Focal length along x, pixels.
    pub fx: Option<f64>,
    /// Focal length along y, pixels.
    pub fy: Option<f64>,
    /// Principal point x, pixels (continuous convention: the frame's centre is width/2).
    pub cx: Option<f64>,
    /// Principal point y, pixels.
    pub cy: Option<f64>,
    /// Radial coefficient of r².
    pub k1: f64,
    /// Radial coefficient of r⁴.
    pub k2: f64,
    /// Tangential coefficient p1.
    pub p1: f64,
    /// Tangential coefficient p2.
    pub p2: f64,
    /// Radial coefficient of r⁶.
    pub k3: f64,
}

impl CameraConfig {
    /// The calibration these settings give: `Some` when fx, fy, cx and cy are all set, `None`
    /// when none is (partial settings are refused by [`LocalizerConfig::validate`]).
    pub fn calibration(&self) -> Option<CameraCalibration> {
        let (Some(fx), Some(fy), Some(cx), Some(cy)) = (self.fx, self.fy, self.cx, self.cy) else { return None };
        Some(CameraCalibration { fx, fy, cx, cy, distortion: Distortion { k1: self.k1, k2: self.k2, p1: self.p1, p2: self.p2, k3: self.k3 } })
    }
}

/// What the telemetry's height is measured from (`telemetry.height_reference`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum HeightReference {
    /// `rel_height` is the height above the image-centre ground point, used as it is: the
    /// authors' formulas (GSD `rel_height / (fx·sin(−pitch))`, `view_center`) read it so.
    #[default]
    Ground,
    /// `rel_height` is above the take-off point (DJI's RelativeAltitude): the camera's height is
    /// the take-off ground height (`telemetry.take_off_ground_m`, else the DSM under the
    /// position prior) plus `rel_height`, and the height above the view-centre ground comes from
    /// the DSM ([`crate::geo::height::height_above_view_centre`]).
    TakeOff,
    /// `abs_height` is the camera's height in the DSM's height system; the height above the
    /// view-centre ground comes from the DSM.
    Absolute,
}

/// How the telemetry's height is read and how far it is trusted (`telemetry.*`).
///
/// The σs make the pose refinement a MAP estimate: each prior's weight is σ_px / σ, σ_px the
/// matches' pixel noise estimated from the residuals ([`crate::pose::TelemetryPrior`]). The
/// defaults give the paper's λ_roll = 1000 and λ_pitch = 15/° at 1 px of pixel noise and no
/// heading or height prior; a query's metadata entry may carry its own (`sigma_yaw_deg`,
/// `sigma_pitch_deg`, `sigma_roll_deg`, `sigma_height_frac`), which replace these for it.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct TelemetryConfig {
    /// What the height is measured from.
    pub height_reference: HeightReference,
    /// Ground height of the take-off point in the DSM's height system, metres
    /// (`height_reference = "take_off"`); unset: the DSM under the position prior, right when the
    /// ground under the prior lies at the take-off height (flat sites, frames near the take-off).
    pub take_off_ground_m: Option<f64>,
    /// σ of the heading (yaw), degrees; unset: no heading prior (the paper).
    pub sigma_yaw_deg: Option<f64>,
    /// σ of the gimbal pitch, degrees (default 1/15°: the paper's λ_pitch at 1 px).
    pub sigma_pitch_deg: f64,
    /// σ of the roll (the camera's x axis out of level), degrees (default ≈ 0.0573°: the paper's
    /// λ_roll at 1 px).
    pub sigma_roll_deg: f64,
    /// σ of the height above the ground as a share of it (0.05: 5 %); unset: no height prior.
    pub sigma_height_frac: Option<f64>,
}

impl Default for TelemetryConfig {
    fn default() -> Self {
        let s = PriorSigmas::default();
        Self {
            height_reference: HeightReference::default(),
            take_off_ground_m: None,
            sigma_yaw_deg: s.yaw_deg,
            sigma_pitch_deg: s.pitch_deg,
            sigma_roll_deg: s.roll_deg,
            sigma_height_frac: s.height_frac,
        }
    }
}

impl TelemetryConfig {
    /// The σs of these settings.
    pub fn sigmas(&self) -> PriorSigmas {
        PriorSigmas { roll_deg: self.sigma_roll_deg, pitch_deg: self.sigma_pitch_deg, yaw_deg: self.sigma_yaw_deg, height_frac: self.sigma_height_frac }
    }
}

/// The whole pipeline's configuration. Defaults: the paper's hyperparameter table; where it is
/// silent, the authors' code.
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct LocalizerConfig {
    /// Search area.
    pub search: SearchConfig,
    /// Tiles.
    pub tiles: TileConfig,
    /// Retrieval.
    pub retrieval: RetrievalConfig,
    /// SGVA.
    pub sgva: SgvaConfig,
    /// Dense matching.
    pub matching: MatchingConfig,
    /// C-SATSF.
    pub csatsf: CsatsfParams,
    /// PnP and constrained refinement.
    pub pose: PoseParams,
    /// CD-RAPS.
    pub cd_raps: CdRapsParams,
    /// The camera's calibration for queries without their own.
    pub camera: CameraConfig,
    /// How the telemetry's height is read.
    pub telemetry: TelemetryConfig,
    /// Seed of every random choice of a run: the RANSAC samplers of the matcher's global and
    /// guided stages, C-SATSF's pre- and post-filter and PnP, and RoMa's match sampling. Each of
    /// them draws from its own stream ([`LocalizerConfig::seeded`]), so no two stages retrace one
    /// sampling path (C-SATSF's pre-filter re-runs the guided stage's 3 px RANSAC on its own
    /// matches: with one seed the two drew the same samples). Default 0.
    pub seed: u64,
}

/// Stream tags of [`LocalizerConfig::seeded`], one per seeded stage.
const SEED_STREAMS: [u64; 6] = [1, 2, 3, 4, 5, 6];

/// SplitMix64's finaliser (Steele, Lea & Flood 2014): a bijection of u64 whose nearby inputs give
/// unrelated outputs.
fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Largest search-area side accepted, metres (bounds the rasters read per query).
pub const MAX_SEARCH_SIDE_M: f64 = 20_000.0;
/// Largest Top-N accepted (every candidate is matched and posed).
pub const MAX_TOP_N: usize = 100;
/// Largest matcher working side accepted, pixels.
pub const MAX_MATCH_SIDE: usize = 4096;

impl LocalizerConfig {
    /// The configuration the stages run with: each seeded stage's own `seed` mixed with the
    /// stream of [`LocalizerConfig::seed`] for that stage (a stage seed set by hand still moves
    /// that stage alone). The same `seed` gives the same run.
    pub fn seeded(&self) -> LocalizerConfig {
        let mut c = self.clone();
        let stream = |tag: u64, own: u64| own ^ splitmix64(self.seed ^ splitmix64(tag));
        let [g, f, pre, post, pose, roma] = SEED_STREAMS;
        c.matching.register.global_ransac.seed = stream(g, self.matching.register.global_ransac.seed);
        c.matching.register.final_ransac.seed = stream(f, self.matching.register.final_ransac.seed);
        c.csatsf.prefilter_params.seed = stream(pre, self.csatsf.prefilter_params.seed);
        c.csatsf.postfilter_params.seed = stream(post, self.csatsf.postfilter_params.seed);
        c.pose.seed = stream(pose, self.pose.seed);
        c.matching.roma_seed = stream(roma, self.matching.roma_seed);
        c
    }

    /// Checks every numeric setting the stages size work from against its valid range, naming
    /// the key as `--set` does; [`super::Localizer::new`] calls it, so a bad value fails before
    /// any work.
    pub fn validate(&self) -> Result<(), ConfigRangeError> {
        let check = |key: &'static str, value: String, ok: bool, why: &'static str| if ok { Ok(()) } else { Err(ConfigRangeError { key, value, why }) };
        let finite_pos = |x: f64| x.is_finite() && x > 0.0;
        check(
            "search.side_m",
            self.search.side_m.to_string(),
            finite_pos(self.search.side_m) && self.search.side_m <= MAX_SEARCH_SIDE_M,
            "must be in (0, 20000] m",
        )?;
        check("tiles.s_gsd", self.tiles.s_gsd.to_string(), finite_pos(self.tiles.s_gsd) && self.tiles.s_gsd <= 100.0, "must be in (0, 100]")?;
        check("tiles.cover_percent", self.tiles.cover_percent.to_string(), (0.0..100.0).contains(&self.tiles.cover_percent), "must be in [0, 100)")?;
        check("tiles.min_valid", self.tiles.min_valid.to_string(), (0.0..=1.0).contains(&self.tiles.min_valid), "must be in [0, 1]")?;
        check("tiles.min_block", self.tiles.min_block.to_string(), self.tiles.min_block >= 2, "must be at least 2 px")?;
        check("retrieval.top_n", self.retrieval.top_n.to_string(), (1..=MAX_TOP_N).contains(&self.retrieval.top_n), "must be in [1, 100]")?;
        check(
            "retrieval.dinov2_size",
            self.retrieval.dinov2_size.to_string(),
            self.retrieval.dinov2_size >= 14 && self.retrieval.dinov2_size.is_multiple_of(14) && self.retrieval.dinov2_size <= 2016,
            "must be a multiple of 14 in [14, 2016]",
        )?;
        let st = &self.retrieval.structural;
        check("retrieval.structural.stride", st.stride.to_string(), (1..=64).contains(&st.stride), "must be in [1, 64] px")?;
        check(
            "retrieval.structural.max_footprint_px",
            st.max_footprint_px.to_string(),
            st.max_footprint_px.is_finite() && st.max_footprint_px >= 4.0 * st.stride as f64,
            "must be finite and at least 4 × retrieval.structural.stride px",
        )?;
        check(
            "retrieval.structural.min_footprint_px",
            st.min_footprint_px.to_string(),
            st.min_footprint_px.is_finite() && st.min_footprint_px >= 0.0,
            "must be finite and at least 0 px",
        )?;
        check(
            "retrieval.structural.base_stride",
            st.base_stride.to_string(),
            st.base_stride >= 1 && st.stride.is_multiple_of(st.base_stride.max(1)),
            "must be at least 1 and divide retrieval.structural.stride",
        )?;
        check(
            "retrieval.structural.scales",
            format!("{:?}", st.scales),
            !st.scales.is_empty() && st.scales.iter().all(|&x| finite_pos(x) && x <= 10.0),
            "must be a non-empty list of factors in (0, 10]",
        )?;
        check(
            "retrieval.structural.heading_offsets_deg",
            format!("{:?}", st.heading_offsets_deg),
            !st.heading_offsets_deg.is_empty() && st.heading_offsets_deg.iter().all(|x| x.is_finite() && x.abs() <= 180.0),
            "must be a non-empty list of degrees in [-180, 180]",
        )?;
        check(
            "sgva.alpha",
            self.sgva.params.alpha.to_string(),
            self.sgva.params.alpha.is_finite() && self.sgva.params.alpha > -1.0,
            "must be finite and > -1",
        )?;
        check("sgva.beta", self.sgva.params.beta.to_string(), self.sgva.params.beta.is_finite(), "must be finite")?;
        check(
            "matching.num_matches",
            self.matching.num_matches.to_string(),
            (4..=1_000_000).contains(&self.matching.num_matches),
            "must be in [4, 1000000] (PnP needs 4)",
        )?;
        check("matching.min_side", self.matching.min_side.to_string(), (8..=MAX_MATCH_SIDE).contains(&self.matching.min_side), "must be in [8, 4096] px")?;
        check(
            "matching.register.max_side",
            self.matching.register.max_side.to_string(),
            (16..=MAX_MATCH_SIDE).contains(&self.matching.register.max_side),
            "must be in [16, 4096] px",
        )?;
        let p = &self.pose;
        check("pose.ransac_threshold_px", p.ransac_threshold_px.to_string(), finite_pos(p.ransac_threshold_px), "must be finite and > 0 px")?;
        check("pose.ransac_iterations", p.ransac_iterations.to_string(), (1..=10_000_000).contains(&p.ransac_iterations), "must be in [1, 10000000]")?;
        check("pose.min_inliers", p.min_inliers.to_string(), p.min_inliers >= 4, "must be at least 4")?;
        check(
            "pose.pixel_noise_px",
            format!("{:?}", p.pixel_noise_px),
            p.pixel_noise_px.is_none_or(finite_pos),
            "must be finite and > 0 px (or unset: estimated)",
        )?;
        let c = &self.cd_raps;
        check("cd_raps.d_max_m", c.d_max_m.to_string(), finite_pos(c.d_max_m), "must be finite and > 0 m")?;
        check("cd_raps.weights", format!("{:?}", c.weights), c.weights.iter().all(|w| w.is_finite() && *w >= 0.0), "must be finite and >= 0")?;
        check(
            "cd_raps.weights_structural",
            format!("{:?}", c.weights_structural),
            c.weights_structural.iter().all(|w| w.is_finite() && *w >= 0.0),
            "must be finite and >= 0",
        )?;
        let cam = &self.camera;
        let set = [cam.fx, cam.fy, cam.cx, cam.cy].iter().filter(|v| v.is_some()).count();
        check("camera", format!("{cam:?}"), set == 0 || set == 4, "camera.fx, fy, cx and cy must be set together (or none)")?;
        for (key, v) in [("camera.fx", cam.fx), ("camera.fy", cam.fy)] {
            check(key, format!("{v:?}"), v.is_none_or(finite_pos), "must be finite and > 0 px")?;
        }
        for (key, v) in [("camera.cx", cam.cx), ("camera.cy", cam.cy)] {
            check(key, format!("{v:?}"), v.is_none_or(|x| x.is_finite() && x >= 0.0), "must be finite and >= 0 px")?;
        }
        for (key, v) in [("camera.k1", cam.k1), ("camera.k2", cam.k2), ("camera.p1", cam.p1), ("camera.p2", cam.p2), ("camera.k3", cam.k3)] {
            check(key, v.to_string(), v.is_finite() && v.abs() <= MAX_DISTORTION_COEFFICIENT, "must be finite, within ±100")?;
            check(key, v.to_string(), v == 0.0 || set == 4, "distortion needs the calibration's intrinsics camera.fx, fy, cx, cy")?;
        }
        let t = self.telemetry.take_off_ground_m;
        check(
            "telemetry.take_off_ground_m",
            format!("{t:?}"),
            t.is_none_or(|h| h.is_finite() && h.abs() <= MAX_ABS_HEIGHT_M),
            "must be finite, within ±20000 m",
        )?;
        let tl = &self.telemetry;
        for (key, v, unit) in [
            ("telemetry.sigma_yaw_deg", tl.sigma_yaw_deg, "must be finite and > 0 degrees"),
            ("telemetry.sigma_pitch_deg", Some(tl.sigma_pitch_deg), "must be finite and > 0 degrees"),
            ("telemetry.sigma_roll_deg", Some(tl.sigma_roll_deg), "must be finite and > 0 degrees"),
            ("telemetry.sigma_height_frac", tl.sigma_height_frac, "must be finite and > 0 (a share of the height: 0.05 = 5 %)"),
        ] {
            check(key, format!("{v:?}"), v.is_none_or(finite_pos), unit)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod config_tests {
    use super::*;
    use crate::config::apply_overrides;

    #[test]
    fn the_structural_matcher_is_configurable_and_its_count_comes_from_num_matches() {
        let d = LocalizerConfig::default();
        assert_eq!(d.matching.register.hypotheses, RESIDUAL_HYPOTHESES.to_vec());
        let c = apply_overrides(
            &d,
            &["matching.register.dense.template_px=32".into(), "matching.register.structural.sigmas=[2,4]".into(), "matching.register.max_side=512".into()],
        )
        .unwrap();
        assert_eq!(c.matching.register.dense.template_px, 32.0);
        assert_eq!(c.matching.register.structural.sigmas, vec![2.0, 4.0]);
        assert_eq!(c.matching.register.max_side, 512);
        // The untouched fields keep their defaults.
        assert_eq!(c.matching.register.dense.template_taps, d.matching.register.dense.template_taps);
        // One way to set the match count: `matching.num_matches`.
        assert!(apply_overrides(&d, &["matching.register.dense.count=10".into()]).is_err());
    }

    #[test]
    fn the_run_seed_gives_every_stage_its_own_stream() {
        let seeds = |c: &LocalizerConfig| {
            let s = c.seeded();
            [
                s.matching.register.global_ransac.seed,
                s.matching.register.final_ransac.seed,
                s.csatsf.prefilter_params.seed,
                s.csatsf.postfilter_params.seed,
                s.pose.seed,
                s.matching.roma_seed,
            ]
        };
        let mut c = LocalizerConfig::default();
        let s0 = seeds(&c);
        // Distinct per stage (the pre-filter no longer retraces the guided stage's samples).
        for i in 0..s0.len() {
            for j in 0..i {
                assert_ne!(s0[i], s0[j], "stages {i} and {j} share a seed");
            }
        }
        assert_eq!(seeds(&c), s0, "the same seed gives the same streams");
        c.seed = 1;
        let s1 = seeds(&c);
        assert!(s0.iter().zip(&s1).all(|(a, b)| a != b), "another run seed moves every stage: {s0:?} {s1:?}");
        // A stage seed set by hand moves that stage alone.
        c.csatsf.prefilter_params.seed = 7;
        let s2 = seeds(&c);
        assert_ne!(s2[2], s1[2]);
        assert_eq!([s2[0], s2[1], s2[3], s2[4], s2[5]], [s1[0], s1[1], s1[3], s1[4], s1[5]]);
    }

    #[test]
    fn the_defaults_validate_and_out_of_range_settings_are_named() {
        LocalizerConfig::default().validate().unwrap();
        for (set, key) in [
            ("retrieval.top_n=0", "retrieval.top_n"),
            ("search.side_m=-5", "search.side_m"),
            ("tiles.cover_percent=100", "tiles.cover_percent"),
            ("retrieval.structural.scales=[]", "retrieval.structural.scales"),
            ("matching.num_matches=2", "matching.num_matches"),
            ("telemetry.sigma_pitch_deg=0", "telemetry.sigma_pitch_deg"),
            ("pose.pixel_noise_px=0", "pose.pixel_noise_px"),
            ("telemetry.sigma_roll_deg=-1", "telemetry.sigma_roll_deg"),
            ("telemetry.sigma_yaw_deg=0", "telemetry.sigma_yaw_deg"),
            ("telemetry.sigma_height_frac=-0.05", "telemetry.sigma_height_frac"),
            ("cd_raps.d_max_m=0", "cd_raps.d_max_m"),
            ("retrieval.dinov2_size=300", "retrieval.dinov2_size"),
        ] {
            let c = apply_overrides(&LocalizerConfig::default(), &[set.into()]).unwrap();
            let e = c.validate().unwrap_err();
            assert_eq!(e.key, key, "{set}");
            assert!(e.to_string().contains(key), "{e}");
        }
    }
}
