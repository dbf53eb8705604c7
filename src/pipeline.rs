//! The Localizer: config in, stages in order, result and per-stage times out.
//!
//! ```text
//! search area ─► rotate by yaw (GPU warp) ─► retrieval (weight-free structural search, or
//! DINOv2 tiles + GeM) ─► SGVA ─► dense matching per candidate ─► C-SATSF ─► DSM lifting ─►
//! PnP + constrained refinement ─► CD-RAPS ─► position, attitude, reliability
//! ```
//!
//! Stages are the library's functions, called in this order and nowhere else; each stage's wall
//! time is recorded under its paper name. Frames: *map pixels* are continuous ortho-photo pixels;
//! the *canvas* is the search area rotated so the prior heading points up (map GSD); a candidate's
//! *crop* is the canvas window it matches in, rotated by the candidate's heading offset.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use thiserror::Error;

use crate::eval::GeoPoint;
use crate::filter::texture::{SigmaMap, TextureMaps};
use crate::filter::{csatsf, CsatsfCounts, CsatsfParams, FilterError};
use crate::geo::camera::{ground_rectification, GroundRectification, Intrinsics};
use crate::geo::query::QueryMeta;
use crate::geo::region::Region;
use crate::geo::search::{self, Affine2, RotatedArea, SearchParams, TileParams};
use crate::geo::utm::utm_to_wgs84;
use crate::geo::GeoError;
use crate::gpu::{texture, warp, GpuContext, GpuError, Tensor};
use crate::imaging::{self, ImageF32, ImagingError};
use crate::matching::image::GrayImage;
use crate::matching::register::{register_with_prior, AlignmentPrior, RegisterParams};
use crate::matching::roma::model::RomaMatcher;
use crate::matching::roma::sampling::{sample, SampleParams};
use crate::matching::Match;
use crate::model::{DinoV2, ForwardOptions, ModelError};
use crate::pose::dsm::lift_matches;
use crate::pose::{estimate_pose, PoseParams};
use crate::retrieval::database::{BackboneId, DatabaseFingerprint, TileDatabase, DEFAULT_SIDE_TOLERANCE};
use crate::retrieval::sgva::{self, SgvaParams, Viewport};
use crate::retrieval::structural::{self as wfree, StructuralRetrievalParams};
use crate::select::{select, Candidate, CdRapsParams};

/// Retrieval top-N (the paper's main setting, Top-5).
pub const TOP_N: usize = 5;
/// DINOv2 input side for retrieval (authors: 336² for the RoMa DINOv2).
pub const DINOV2_RETRIEVAL_SIZE: usize = 336;
/// Tiles per DINOv2 forward batch (bounded device memory).
pub const DINOV2_BATCH: usize = 8;
/// Shorter query side the matcher works at, pixels (see [`MatchingConfig::min_side`]).
pub const MATCH_MIN_SIDE: usize = 320;
/// The weight-free retrieval peak (sub-cell parabola on its 8-px descriptor grid) is taken to be
/// within this many descriptor cells of the footprint's true centre: the guided stage's search
/// radius from that placement (two cells: the peak's own cell and its neighbour).
pub const FOOTPRINT_PRIOR_CELLS: f64 = 2.0;
/// Residual (rotation°, scale) hypotheses of the matcher after retrieval's alignment.
pub const RESIDUAL_HYPOTHESES: [(f32, f32); 4] = [(-2.5, 1.0), (2.5, 1.0), (0.0, 0.95), (0.0, 1.05)];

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

/// Tiling settings (design.md section 7).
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
    fn params(&self) -> TileParams {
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
    /// guided stage (`matching::register`). Its `hypotheses` default to the residual of
    /// retrieval's hypothesis grid ([`RESIDUAL_HYPOTHESES`]); its match count is `num_matches`.
    pub register: RegisterParams,
    /// The dense matcher: `structural` or `roma`.
    pub matcher: MatcherKind,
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
        Self { num_matches: RegisterParams::default().dense.count, min_side: MATCH_MIN_SIDE,
            register: RegisterParams { hypotheses: RESIDUAL_HYPOTHESES.to_vec(), ..RegisterParams::default() },
            matcher: MatcherKind::Structural,
            roma_seed: ROMA_SAMPLE_SEED,
            roma_coarse: crate::matching::roma::model::DEFAULT_COARSE,
            roma_fine: Some(crate::matching::roma::model::DEFAULT_FINE),
        }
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
}

/// Why a query could not be localized. Each variant names the query.
#[derive(Debug, Error)]
pub enum PipelineError {
    /// Geodata (search area, rasters, DSM).
    #[error("query {query}: {source}")]
    Geo {
        /// Query name.
        query: String,
        /// Cause.
        source: GeoError,
    },
    /// GPU work failed.
    #[error("query {query}: GPU: {source}")]
    Gpu {
        /// Query name.
        query: String,
        /// Cause.
        source: GpuError,
    },
    /// Image preparation failed.
    #[error("query {query}: image: {source}")]
    Imaging {
        /// Query name.
        query: String,
        /// Cause.
        source: ImagingError,
    },
    /// The backbone failed.
    #[error("query {query}: DINOv2: {source}")]
    Model {
        /// Query name.
        query: String,
        /// Cause.
        source: ModelError,
    },
    /// The DINOv2 backend was asked for without weights.
    #[error("retrieval backend dinov2 needs weights (--weights W.safetensors)")]
    NoBackbone,
    /// The RoMa matcher was asked for without its weights or without the DINOv2 backbone.
    #[error("matching.matcher = roma needs the RoMa weights (--roma-weights R.safetensors) and the DINOv2 backbone (--weights D.safetensors): {missing}")]
    NoRoma {
        /// Which of the two is missing.
        missing: &'static str,
    },
    /// Telemetry unusable for the pipeline.
    #[error("query {query}: telemetry {field} = {value}: {why}")]
    Telemetry {
        /// Query name.
        query: String,
        /// Field.
        field: &'static str,
        /// Value.
        value: f64,
        /// What is wrong.
        why: &'static str,
    },
    /// Retrieval found no candidate.
    #[error("query {query}: retrieval found no candidate in the search area")]
    NoCandidates {
        /// Query name.
        query: String,
    },
    /// Every candidate failed matching, filtering or a pose gate.
    #[error("query {query}: no candidate yielded a valid pose ({reasons})")]
    NoValidPose {
        /// Query name.
        query: String,
        /// Each candidate's reason, `rank: reason`.
        reasons: String,
    },
}

/// One query to localize: its image, telemetry and position prior.
#[derive(Clone, Debug)]
pub struct QueryInput {
    /// Name (reports and errors).
    pub name: String,
    /// The frame (any channel count; grey is used for matching).
    pub image: ImageF32,
    /// Telemetry and camera metadata (yaw, pitch, rel_height, sensor); `lat`/`lon` are not used.
    pub meta: QueryMeta,
    /// Position prior, UTM (E, N) metres.
    pub prior: (f64, f64),
}

/// One candidate as the pipeline saw it.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct CandidateReport {
    /// Retrieval rank (0 = best).
    pub rank: usize,
    /// Retrieval score (A_ret).
    pub score: f64,
    /// Tile centre, UTM (E, N).
    pub tile_centre_utm: (f64, f64),
    /// Tile side, metres.
    pub tile_side_m: f64,
    /// Heading offset of the retrieval hypothesis, degrees.
    pub heading_offset_deg: f64,
    /// Scale of the retrieval hypothesis.
    pub scale: f64,
    /// The viewport matched (after SGVA), canvas pixels.
    pub viewport: Viewport,
    /// Raw matches from the matcher.
    pub raw_matches: usize,
    /// C-SATSF counts.
    pub csatsf: Option<CsatsfCounts>,
    /// Camera centre `[E, N, h]` if the pose passed the gates.
    pub position: Option<[f64; 3]>,
    /// PnP inliers.
    pub inliers: Option<usize>,
    /// Reprojection error, pixels.
    pub reprojection_error_px: Option<f64>,
    /// Uncertainty U_unc, metres.
    pub uncertainty_m: Option<f64>,
    /// Refined attitude `[yaw, pitch, roll]`, degrees (yaw clockwise from north, −90 pitch =
    /// nadir, 0 roll = level), if the pose passed the gates.
    #[serde(default)]
    pub attitude_deg: Option<[f64; 3]>,
    /// Camera height above the median DSM elevation of its PnP inliers' world points, metres:
    /// the pose's counterpart of the telemetry's height above the image-centre ground.
    #[serde(default)]
    pub height_above_ground_m: Option<f64>,
    /// CD-RAPS total reliability.
    pub reliability: Option<f64>,
    /// Why the candidate failed, if it did.
    pub failure: Option<String>,
}

impl CandidateReport {
    /// A retrieved tile before matching: its retrieval fields, no stage results yet.
    pub fn unposed(rank: usize, score: f64, tile_centre_utm: (f64, f64), tile_side_m: f64, heading_offset_deg: f64, scale: f64, viewport: Viewport) -> Self {
        Self {
            rank,
            score,
            tile_centre_utm,
            tile_side_m,
            heading_offset_deg,
            scale,
            viewport,
            raw_matches: 0,
            csatsf: None,
            position: None,
            inliers: None,
            reprojection_error_px: None,
            uncertainty_m: None,
            attitude_deg: None,
            height_above_ground_m: None,
            reliability: None,
            failure: None,
        }
    }
}

/// Whether and how the tile database served retrieval for one query.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DatabaseUse {
    /// The database file configured.
    pub path: String,
    /// Whether its tiles made the shortlist (false: live retrieval, `note` says why).
    pub used: bool,
    /// Why it was not used (stale, missing, side out of tolerance, …).
    pub note: Option<String>,
    /// Heading bin ranked, degrees clockwise from north.
    pub heading_bin_deg: Option<f64>,
    /// Yaw prior minus that bin, degrees.
    pub heading_error_deg: Option<f64>,
    /// Database tile side ranked, metres.
    pub side_m: Option<f64>,
    /// Tile side the live tiling would use, metres.
    pub live_side_m: Option<f64>,
    /// Entries ranked (inside the search area).
    pub ranked: usize,
}

/// What one localization produced (also on failure, through [`Localization::error`]).
#[derive(Clone, Debug, serde::Serialize)]
pub struct Localization {
    /// Query name.
    pub name: String,
    /// The estimate (camera centre; `alt` is the height above the DSM datum).
    pub position: Option<GeoPoint>,
    /// Estimated yaw, degrees clockwise from north.
    pub yaw_deg: Option<f64>,
    /// Estimated pitch, degrees (−90 = nadir).
    pub pitch_deg: Option<f64>,
    /// Rank of the selected candidate.
    pub selected_rank: Option<usize>,
    /// Its reliability R_total.
    pub reliability: Option<f64>,
    /// All candidates, in retrieval order.
    pub candidates: Vec<CandidateReport>,
    /// Seconds per stage.
    pub stage_time_s: BTreeMap<String, f64>,
    /// Wall time, seconds.
    pub time_s: f64,
    /// Failure, if no position came out.
    pub error: Option<String>,
    /// The tile database's part (`None` when none is configured).
    pub database: Option<DatabaseUse>,
    /// Data for pictures (`--viz`), filled when asked.
    #[serde(skip)]
    pub viz: Option<VizData>,
}

/// Intermediate images for the pictures of `--viz`.
#[derive(Clone, Debug)]
pub struct VizData {
    /// The rotated search area (grey, [0, 1]), canvas pixels.
    pub canvas: GrayImage,
    /// The rotation geometry.
    pub rotation: RotatedArea,
    /// Retrieval heat over the canvas (best score per cell) when the backend gives one.
    pub heat: Option<(Vec<f32>, usize, usize)>,
    /// Per candidate: the crop matched and the matches before / after C-SATSF (query px at the
    /// matcher's scale, crop px).
    pub crops: Vec<(GrayImage, Vec<Match>, Vec<Match>)>,
    /// The query at the matcher's scale.
    pub query: GrayImage,
}

/// One retrieved tile as [`Localizer::retrieve`] returns it.
#[derive(Clone, Debug, serde::Serialize)]
pub struct RetrievedTile {
    /// A_ret: the cosine of the tile's GeM with the query's (DINOv2), or the masked NCC of the
    /// structural descriptors (weight-free backend).
    pub score: f64,
    /// Heading offset of the retrieval hypothesis, degrees clockwise (true yaw ≈ prior + offset;
    /// 0 for DINOv2 retrieval, which ranks at the prior heading).
    pub heading_offset_deg: f64,
    /// Scale of the retrieval hypothesis (1 for DINOv2 retrieval).
    pub scale: f64,
    /// Tile centre, UTM (E, N).
    pub tile_centre_utm: (f64, f64),
    /// Tile side, metres.
    pub tile_side_m: f64,
    /// The tile on the rotated canvas, canvas pixels.
    pub viewport: Viewport,
    /// The cached score that shortlisted it (database entry at the nearest heading bin), when
    /// the tile database served the query.
    pub database_score: Option<f64>,
}

/// A candidate between retrieval and matching.
struct Retrieved {
    score: f64,
    tile: Viewport,
    heading_offset_deg: f64,
    scale: f64,
    heatmap: Option<(Vec<f32>, usize, usize)>,
    /// Cached database score, when the database shortlisted it.
    db_score: Option<f64>,
    /// How far (canvas pixels) the query footprint's centre may be from `tile`'s centre, when
    /// retrieval placed the footprint itself (the weight-free backend's template peak); seeds
    /// the structural matcher's guided stage ([`AlignmentPrior`]).
    footprint_uncertainty_px: Option<f64>,
}

/// The telemetry checks every localization starts with, and what they give: the frame's
/// intrinsics and its ground sample distance at the centre (metres per pixel).
fn telemetry_camera(q: &QueryInput) -> Result<(Intrinsics, f64), PipelineError> {
    let m = &q.meta;
    let tel = |field: &'static str, value: f64, ok: bool, why: &'static str| -> Result<(), PipelineError> {
        if ok { Ok(()) } else { Err(PipelineError::Telemetry { query: q.name.clone(), field, value, why }) }
    };
    tel("yaw", m.yaw, m.yaw.is_finite(), "not finite")?;
    tel("pitch", m.pitch, m.pitch.is_finite() && m.pitch < 0.0 && m.pitch >= -90.0, "must be in [-90, 0)")?;
    tel("rel_height", m.rel_height, m.rel_height.is_finite() && m.rel_height > 0.0, "must be positive")?;
    let k = Intrinsics::from_sensor(m.cam_size, m.focal_len, q.image.width as u32, q.image.height as u32);
    let gsd = k.gsd(m.rel_height, m.pitch);
    tel("focal_len", m.focal_len, gsd.is_finite() && gsd > 0.0, "gives no finite ground sample distance")?;
    Ok((k, gsd))
}

/// The rotated search area as grey luma in [0, 1] and validity (1 where the map covers it).
fn canvas_planes(prep: &search::PreparedSearch) -> (Vec<f32>, Vec<f32>) {
    let grey = prep.canvas.iter().map(|&p| rgba_luma(p)).collect();
    let valid = prep.canvas.iter().map(|&p| if (p >> 24) >= search::VALID_ALPHA { 1.0 } else { 0.0 }).collect();
    (grey, valid)
}

/// BT.601 luma in [0, 1] of a packed RGBA8 word (R in the low byte).
fn rgba_luma(p: u32) -> f32 {
    let c = |k: u32| ((p >> (8 * k)) & 0xff) as f32 / 255.0;
    let [r, g, b] = imaging::LUMA_WEIGHTS;
    r * c(0) + g * c(1) + b * c(2)
}

/// Crop pixel → canvas pixel for a viewport (`v`, canvas pixels) rotated clockwise by `deg`
/// about its centre and rasterised at `f` crop pixels per canvas pixel.
pub fn crop_to_canvas(v: &Viewport, deg: f64, f: f64) -> Affine2 {
    let (s, c) = deg.to_radians().sin_cos();
    // canvas = centre + R_cw(δ)·((u, v) / f − (w/2, h/2)), R_cw = [[c, −s], [s, c]] (y down).
    let (hw, hh) = (v.w / 2.0, v.h / 2.0);
    Affine2([[c / f, -s / f, v.cx - (c * hw - s * hh)], [s / f, c / f, v.cy - (s * hw + c * hh)]])
}

fn timed<T>(times: &mut BTreeMap<String, f64>, stage: &str, f: impl FnOnce() -> T) -> T {
    let t = Instant::now();
    let r = f();
    *times.entry(stage.to_string()).or_default() += t.elapsed().as_secs_f64();
    r
}

fn grey_of(img: &ImageF32) -> GrayImage {
    let g = img.to_grey();
    GrayImage { w: g.width, h: g.height, data: g.data }
}

/// The localizer: a GPU context, the configuration and (optionally) a DINOv2 backbone loaded
/// once for retrieval.
pub struct Localizer<'a> {
    ctx: &'a GpuContext,
    /// Configuration.
    pub config: LocalizerConfig,
    backbone: Option<DinoV2>,
    backbone_id: Option<BackboneId>,
    /// The tile database loaded for one (database file, ortho file) pair, or why it is unusable.
    database: Mutex<Option<DbSlot>>,
    /// The RoMa matcher (`matching.matcher = roma`), see [`Localizer::with_roma`].
    roma: Option<RomaMatcher>,
}

type DbSlot = ((PathBuf, PathBuf), Result<Arc<TileDatabase>, String>);

impl<'a> Localizer<'a> {
    /// A localizer; `backbone` is required for [`RetrievalBackend::Dinov2`].
    pub fn new(ctx: &'a GpuContext, config: LocalizerConfig, backbone: Option<DinoV2>) -> Result<Self, PipelineError> {
        if config.retrieval.backend == RetrievalBackend::Dinov2 && backbone.is_none() {
            return Err(PipelineError::NoBackbone);
        }
        if config.matching.matcher == MatcherKind::Roma && backbone.is_none() {
            return Err(PipelineError::NoRoma { missing: "the DINOv2 backbone is missing" });
        }
        Ok(Self { ctx, config, backbone, backbone_id: None, database: Mutex::new(None), roma: None })
    }

    /// Matches with MINIMA-RoMa (sets `matching.matcher` to `roma`); RoMa's stride-16 features
    /// come from this localizer's DINOv2 backbone, the one retrieval uses (as in the paper).
    pub fn with_roma(mut self, roma: RomaMatcher) -> Result<Self, PipelineError> {
        if self.backbone.is_none() {
            return Err(PipelineError::NoRoma { missing: "the DINOv2 backbone is missing" });
        }
        self.config.matching.matcher = MatcherKind::Roma;
        self.roma = Some(roma);
        Ok(self)
    }

    /// Declares the backbone's identity (weights fingerprint and storage), which a tile database
    /// must match to be used. Without it a configured database is never used (live retrieval,
    /// with a note), since its descriptors could come from other weights.
    pub fn with_backbone_id(mut self, id: BackboneId) -> Self {
        self.backbone_id = Some(id);
        self
    }

    /// The configured tile database for `region`, loaded and checked once per (file, ortho).
    fn database_for(&self, region: &Region) -> Option<(PathBuf, Result<Arc<TileDatabase>, String>)> {
        let path = self.config.retrieval.database.clone()?;
        let key = (path.clone(), region.ref_path.clone());
        let mut slot = self.database.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((k, r)) = slot.as_ref() {
            if *k == key {
                return Some((path, r.clone()));
            }
        }
        let r = (|| -> Result<Arc<TileDatabase>, String> {
            let id = self.backbone_id.as_ref().ok_or("the backbone's weights fingerprint is unknown (Localizer::with_backbone_id), so the database cannot be checked")?;
            let db = TileDatabase::load(&path).map_err(|e| e.to_string())?;
            let now = DatabaseFingerprint::current(region, id, self.config.retrieval.dinov2_size, &self.config.tiles.params()).map_err(|e| e.to_string())?;
            db.check(&now).map_err(|e| e.to_string())?;
            Ok(Arc::new(db))
        })();
        *slot = Some((key, r.clone()));
        Some((path, r))
    }

    /// Localizes one query against `region`. Never panics on bad input: every failure is a
    /// [`PipelineError`] (as text in [`Localization::error`]), and a failure after candidates were
    /// computed still returns them in [`Localization::candidates`].
    pub fn localize(&self, region: &Region, q: &QueryInput, want_viz: bool) -> Localization {
        let t0 = Instant::now();
        let mut out = Localization {
            name: q.name.clone(),
            position: None,
            yaw_deg: None,
            pitch_deg: None,
            selected_rank: None,
            reliability: None,
            candidates: Vec::new(),
            stage_time_s: BTreeMap::new(),
            time_s: 0.0,
            error: None,
            database: None,
            viz: None,
        };
        if let Err(e) = self.run(region, q, want_viz, &mut out) {
            out.error = Some(e.to_string());
        }
        out.time_s = t0.elapsed().as_secs_f64();
        out
    }

    fn run(&self, region: &Region, q: &QueryInput, want_viz: bool, out: &mut Localization) -> Result<(), PipelineError> {
        let ctx = self.ctx;
        let cfg = &self.config;
        let name = q.name.clone();
        let geo = |source: GeoError| PipelineError::Geo { query: name.clone(), source };
        let gpu = |source: GpuError| PipelineError::Gpu { query: name.clone(), source };
        let m = &q.meta;
        let (k, gsd) = telemetry_camera(q)?;
        let ortho = &region.ref_transform;
        let res = ortho.res;
        let times = &mut out.stage_time_s;

        // 1. Search area, rotated by the yaw prior (windowed reads, GPU rotation, tiles, DSM).
        let prep = timed(times, "search_area", || {
            search::prepare_search(ctx, region, q.prior, m, &SearchParams { side_m: cfg.search.side_m }, &cfg.tiles.params()).map_err(geo)
        })?;
        let rot = prep.geometry;
        let (cw, ch) = (rot.width, rot.height);
        // Prior query → canvas scale (query GSD over map resolution).
        let q2c = gsd / res;

        // 2. Retrieval.
        let query_grey = grey_of(&q.image);
        let mut heat_canvas = None;
        let retrieved: Vec<Retrieved> = timed(times, "retrieval", || -> Result<_, PipelineError> {
            match cfg.retrieval.backend {
                RetrievalBackend::Structural => {
                    let (r, heat) = self.structural_candidates(q, &query_grey, &k, &prep, q2c, &mut out.database)?;
                    heat_canvas = Some(heat);
                    Ok(r)
                }
                RetrievalBackend::Dinov2 => self.dinov2_candidates(region, q, &prep, &mut out.database),
            }
        })?;
        if retrieved.is_empty() {
            return Err(PipelineError::NoCandidates { query: q.name.clone() });
        }

        // 3..6 per candidate: SGVA, matching, C-SATSF, pose.
        let mut viz_crops = Vec::new();
        let mut cands: Vec<Candidate> = Vec::new();
        let mut query_scaled_for_viz = None;
        for (rank, r) in retrieved.iter().enumerate() {
            let viewport = timed(times, "sgva", || match (&r.heatmap, cfg.sgva.enabled) {
                (Some((h, gh, gw)), true) => sgva::align(h, *gh, *gw, r.tile, &cfg.sgva.params).map(|a| a.viewport).unwrap_or(r.tile),
                _ => r.tile,
            });
            let c_map = rot.to_map.apply(r.tile.cx, r.tile.cy);
            let mut report = CandidateReport::unposed(rank, r.score, ortho.pixel_to_utm(c_map.0, c_map.1), r.tile.w * res, r.heading_offset_deg, r.scale, viewport);
            // Matching: the crop (canvas rotated by the heading offset) against the query at the
            // crop's ground sampling.
            // Query pixels per canvas pixel at the prior scale times the candidate's scale, and
            // the common upsampling `f` that gives the matcher enough cells.
            let s = q2c * r.scale;
            let q_min = (query_grey.w.min(query_grey.h) as f64 * s).max(1.0);
            let f = (cfg.matching.min_side as f64 / q_min).max(1.0);
            let crop_w = (viewport.w * f).round().max(8.0) as usize;
            let crop_h = (viewport.h * f).round().max(8.0) as usize;
            let vp = Viewport { w: crop_w as f64 / f, h: crop_h as f64 / f, ..viewport };
            let c2c = crop_to_canvas(&vp, r.heading_offset_deg, f);
            let matched = timed(times, "matching", || -> Result<_, PipelineError> {
                let crop = warp::warp_rgba8(ctx, &prep.image.tensor, &c2c.to_f32(), crop_w, crop_h).map_err(gpu)?;
                let rgba = crop.to_u32(ctx).map_err(gpu)?;
                let grey: Vec<f32> = rgba.iter().copied().map(rgba_luma).collect();
                let crop_img = GrayImage { w: crop_w, h: crop_h, data: grey };
                let (qw, qh) = (((query_grey.w as f64 * s * f).round() as usize).max(8), ((query_grey.h as f64 * s * f).round() as usize).max(8));
                let q_s = query_grey.resized(qw, qh);
                let reg = match cfg.matching.matcher {
                    MatcherKind::Structural => {
                        // Retrieval already aligned heading and scale to within half a hypothesis
                        // step, so the matcher's global stage tries only that residual around the
                        // identity.
                        let mut rp = cfg.matching.register.clone();
                        rp.dense.count = cfg.matching.num_matches;
                        // Where retrieval put the footprint: its centre in crop pixels.
                        let prior = r.footprint_uncertainty_px.zip(c2c.inverse()).map(|(u, inv)| {
                            let (x, y) = inv.apply(r.tile.cx, r.tile.cy);
                            // A translation: the query's own (unrectified) frame is matched. Giving
                            // it the rectification's perspective as well was measured and lost
                            // (docs/benchmarks.md, session 8).
                            let (tx, ty) = (x - q_s.w as f64 / 2.0, y - q_s.h as f64 / 2.0);
                            AlignmentPrior { homography: [[1.0, 0.0, tx], [0.0, 1.0, ty], [0.0, 0.0, 1.0]], uncertainty_px: (u * f) as f32 }
                        });
                        register_with_prior(ctx, &crop_img, &q_s, &rp, prior.as_ref()).map(|r| r.matches).map_err(|e| e.to_string())
                    }
                    MatcherKind::Roma => self.match_roma(&q_s, &rgba, crop_w, crop_h),
                };
                Ok((crop_img, q_s, reg))
            })?;
            let (crop_img, q_s, reg) = matched;
            let raw = match reg {
                Ok(m) => m,
                Err(e) => {
                    // Reported with its reason; like a C-SATSF refusal it has no pose, so it
                    // neither scores nor votes in CD-RAPS.
                    report.failure = Some(format!("matching: {e}"));
                    out.candidates.push(report);
                    continue;
                }
            };
            report.raw_matches = raw.len();
            // C-SATSF with the texture-variance maps of both images (GPU box filter).
            let filtered = timed(times, "csatsf", || -> Result<Result<_, FilterError>, PipelineError> {
                let sigma = |img: &GrayImage| -> Result<SigmaMap, PipelineError> {
                    let t = Tensor::from_f32(ctx, "texture input", &[img.h, img.w], &img.data).map_err(gpu)?;
                    let (_, sd) = texture::local_mean_std(ctx, &t, texture::TEXTURE_WINDOW).map_err(gpu)?;
                    let v = sd.to_f32(ctx).map_err(gpu)?;
                    SigmaMap::normalised(img.w, img.h, &v).map_err(|e| PipelineError::Gpu { query: q.name.clone(), source: GpuError::Shape { op: "sigma map", message: e.to_string() } })
                };
                let sq = sigma(&q_s)?;
                let sm = sigma(&crop_img)?;
                let maps = TextureMaps { query: &sq, map: &sm };
                Ok(csatsf(&raw, [q_s.w as u32, q_s.h as u32], Some(&maps), &cfg.csatsf))
            })?;
            let filtered = match filtered {
                Ok(f) => f,
                Err(e) => {
                    report.failure = Some(format!("C-SATSF: {e}"));
                    out.candidates.push(report);
                    continue;
                }
            };
            report.csatsf = Some(filtered.counts);
            if want_viz {
                viz_crops.push((crop_img.clone(), raw.clone(), filtered.matches.clone()));
                if query_scaled_for_viz.is_none() {
                    query_scaled_for_viz = Some(q_s.clone());
                }
            }
            // Lifting and pose.
            let outcome = timed(times, "pose", || {
                let to_query = query_grey.w as f64 / q_s.w as f64;
                let lifted = lift_matches(
                    &filtered.matches,
                    to_query,
                    |p| {
                        let (x, y) = c2c.apply(p[0], p[1]);
                        let (mx, my) = rot.to_map.apply(x, y);
                        [mx, my]
                    },
                    &prep.dsm,
                );
                estimate_pose(&lifted.correspondences, &k, Some(m.pitch), &cfg.pose)
            });
            match &outcome {
                Ok(e) => {
                    report.position = Some(e.centre);
                    report.inliers = Some(e.num_inliers);
                    report.reprojection_error_px = Some(e.reprojection_error_px);
                    report.uncertainty_m = Some(e.uncertainty_m);
                    report.attitude_deg = Some([e.attitude.yaw, e.attitude.pitch, e.attitude.roll]);
                    report.height_above_ground_m = Some(e.centre[2] - e.inlier_ground_elevation_m);
                }
                Err(e) => report.failure = Some(format!("pose: {e}")),
            }
            cands.push(Candidate { tile: rank, retrieval_score: r.score, outcome });
            out.candidates.push(report);
        }

        // 7. CD-RAPS (or the most-inliers baseline when switched off).
        // The reliability weights that suit the backend's A_ret (select::WEIGHTS_STRUCTURAL).
        let cd_raps = match cfg.retrieval.backend {
            RetrievalBackend::Structural => CdRapsParams { weights: cfg.cd_raps.weights_structural, ..cfg.cd_raps },
            RetrievalBackend::Dinov2 => cfg.cd_raps,
        };
        let sel = timed(times, "cd_raps", || select(&cands, &cd_raps));
        if want_viz {
            let cg = GrayImage { w: cw, h: ch, data: canvas_planes(&prep).0 };
            out.viz = Some(VizData { canvas: cg, rotation: rot, heat: heat_canvas, crops: viz_crops, query: query_scaled_for_viz.unwrap_or_else(|| query_grey.clone()) });
        }
        let Some(sel) = sel else {
            let reasons: Vec<String> = out.candidates.iter().map(|c| format!("{}: {}", c.rank, c.failure.as_deref().unwrap_or("no pose"))).collect();
            return Err(PipelineError::NoValidPose { query: q.name.clone(), reasons: reasons.join("; ") });
        };
        for (i, s) in sel.scores.iter().enumerate() {
            if let Some(rep) = out.candidates.iter_mut().find(|c| c.rank == cands[i].tile) {
                rep.reliability = s.total;
            }
        }
        let best = &cands[sel.best];
        let est = best.outcome.as_ref().ok();
        let [e, n, h] = sel.position;
        let (lat, lon) = utm_to_wgs84(e, n, region.zone);
        out.position = Some(GeoPoint { e, n, lat, lon, alt: h });
        out.selected_rank = Some(best.tile);
        out.reliability = sel.scores.get(sel.best).and_then(|s| s.total);
        out.yaw_deg = est.map(|e| e.attitude.yaw);
        out.pitch_deg = est.map(|e| e.attitude.pitch);
        Ok(())
    }

    /// MINIMA-RoMa between the scaled query (image A, grey replicated to RGB as PIL's
    /// `convert("RGB")`) and the RGBA crop (image B): dense warp, then the reference's
    /// threshold-balanced sample of `num_matches`, in `q_s` and crop pixels.
    fn match_roma(&self, q_s: &GrayImage, crop_rgba: &[u32], crop_w: usize, crop_h: usize) -> Result<Vec<Match>, String> {
        let (Some(roma), Some(dino)) = (&self.roma, &self.backbone) else {
            return Err(PipelineError::NoRoma { missing: "no RoMa matcher attached (Localizer::with_roma)" }.to_string());
        };
        let a = ImageF32::new(q_s.w, q_s.h, 1, q_s.data.clone()).map_err(|e| e.to_string())?;
        let n = crop_w * crop_h;
        let mut rgb = vec![0f32; 3 * n];
        for (i, &p) in crop_rgba.iter().enumerate() {
            for c in 0..3 {
                rgb[c * n + i] = ((p >> (8 * c)) & 0xff) as f32 / 255.0;
            }
        }
        let b = ImageF32::new(crop_w, crop_h, 3, rgb).map_err(|e| e.to_string())?;
        let warp = roma.match_images(self.ctx, dino, &a, &b).map_err(|e| e.to_string())?;
        let params = SampleParams { num: self.config.matching.num_matches, ..SampleParams::default() };
        let mut rng = crate::util::rng::Rng::new(self.config.matching.roma_seed);
        let s = sample(self.ctx, &warp.warp, &warp.certainty, &params, &mut rng).map_err(|e| e.to_string())?;
        Ok(s.to_matches([q_s.w, q_s.h], [crop_w, crop_h]))
    }

    /// The RoMa matcher's configuration from `matching` (symmetric, attenuated: the reference's).
    pub fn roma_config(m: &MatchingConfig) -> crate::matching::roma::model::RomaConfig {
        crate::matching::roma::model::RomaConfig { coarse: m.roma_coarse, fine: m.roma_fine, ..Default::default() }
    }

    /// Gives the backbone back (to reuse it in another localizer, e.g. across an ablation grid).
    pub fn into_backbone(self) -> Option<DinoV2> {
        self.backbone
    }

    /// The query's ground-plane rectification for the weight-free backend (its pitch and height
    /// priors, flat ground, centre GSD; [`ground_rectification`]), when
    /// `retrieval.structural.rectify` is on and the telemetry allows one.
    fn query_rectification(&self, k: &Intrinsics, m: &QueryMeta) -> Option<GroundRectification> {
        if self.config.retrieval.backend != RetrievalBackend::Structural || !self.config.retrieval.structural.rectify {
            return None;
        }
        ground_rectification(k, m.pitch, m.rel_height, k.gsd(m.rel_height, m.pitch))
    }

    /// Weight-free structural retrieval over the rotated search area: the candidates and the
    /// best-of-hypotheses heat `(cells, cells_w, cells_h)`. `query_grey` is the frame in grey,
    /// `k` its intrinsics, `q2c` the prior's query → canvas scale.
    fn structural_candidates(
        &self,
        q: &QueryInput,
        query_grey: &GrayImage,
        k: &Intrinsics,
        prep: &search::PreparedSearch,
        q2c: f64,
        database: &mut Option<DatabaseUse>,
    ) -> Result<(Vec<Retrieved>, (Vec<f32>, usize, usize)), PipelineError> {
        let ctx = self.ctx;
        let cfg = &self.config;
        let gpu = |source: GpuError| PipelineError::Gpu { query: q.name.clone(), source };
        let (cw, ch) = (prep.geometry.width, prep.geometry.height);
        let (canvas_grey, canvas_valid) = canvas_planes(prep);
        let tile_side = prep.block.0.min(prep.block.1) as f64;
        if let Some(path) = &cfg.retrieval.database {
            *database = Some(DatabaseUse {
                path: path.display().to_string(),
                note: Some("the structural backend has no tile database (it describes the whole rotated canvas per query)".into()),
                ..Default::default()
            });
        }
        let p = &cfg.retrieval.structural;
        let (cg, cv) = wfree::upload_standardised(ctx, "canvas", cw, ch, &canvas_grey, Some(&canvas_valid)).map_err(gpu)?;
        let desc = wfree::describe_canvas(ctx, &cg, &cv, p).map_err(gpu)?;
        let (qg, _) = wfree::upload_standardised(ctx, "query", query_grey.w, query_grey.h, &query_grey.data, None).map_err(gpu)?;
        // The bird's-eye view of the frame (see `query_rectification`): the template's pixels keep
        // the query → canvas scale `q2c`, and its centre stays the view centre, so candidates
        // mean the same as without it.
        let r = match self.query_rectification(k, &q.meta) {
            Some(rect) => {
                let h = rect.homography.map(|row| row.map(|v| v as f32));
                let src = qg.reshape(&[1, query_grey.h, query_grey.w]).map_err(gpu)?;
                let ones = Tensor::from_f32(ctx, "query ones", &[1, query_grey.h, query_grey.w], &vec![1.0; query_grey.w * query_grey.h]).map_err(gpu)?;
                let rq = warp::warp_f32_projective(ctx, &src, &h, rect.width, rect.height).map_err(gpu)?;
                let rv = warp::warp_f32_projective(ctx, &ones, &h, rect.width, rect.height).map_err(gpu)?;
                let rq = rq.reshape(&[rect.height, rect.width]).map_err(gpu)?;
                wfree::retrieve(ctx, &desc, &rq, Some(&rv), q2c, tile_side, cfg.retrieval.top_n, p).map_err(gpu)?
            }
            None => wfree::retrieve(ctx, &desc, &qg, None, q2c, tile_side, cfg.retrieval.top_n, p).map_err(gpu)?,
        };
        let cands = r
            .candidates
            .into_iter()
            .map(|c| Retrieved {
                score: c.score,
                tile: Viewport { cx: c.centre[0], cy: c.centre[1], w: tile_side * c.scale, h: tile_side * c.scale },
                heading_offset_deg: c.heading_offset_deg,
                scale: c.scale,
                heatmap: Some((c.heatmap, c.heat_h, c.heat_w)),
                db_score: None,
                footprint_uncertainty_px: Some(FOOTPRINT_PRIOR_CELLS * p.stride as f64),
            })
            .collect();
        Ok((cands, (r.heat, r.cells_w, r.cells_h)))
    }

    /// DINOv2 retrieval through the tile database when one is configured and serves this query
    /// (`database` records how), live otherwise.
    fn dinov2_candidates(&self, region: &Region, q: &QueryInput, prep: &search::PreparedSearch, database: &mut Option<DatabaseUse>) -> Result<Vec<Retrieved>, PipelineError> {
        let (qgem, qcls) = self.query_descriptors(q)?;
        if let Some((path, db)) = self.database_for(region) {
            let mut u = DatabaseUse { path: path.display().to_string(), ..Default::default() };
            let r = match db {
                Ok(db) => self.retrieve_database(region, q, prep, &db, &qgem, &qcls, &mut u)?,
                Err(e) => {
                    u.note = Some(e);
                    None
                }
            };
            *database = Some(u);
            if let Some(r) = r {
                return Ok(r);
            }
        }
        self.retrieve_dinov2(q, prep, &qgem, &qcls)
    }

    /// Retrieval alone (search area and the configured backend; DINOv2 through the tile database
    /// when one is configured): the top-N tiles, best first, and the database's part. For
    /// measuring and testing retrieval without matching and pose ([`Localization`]'s candidates
    /// carry the same tiles). [`PipelineError::NoBackbone`] for the DINOv2 backend without a
    /// backbone; [`PipelineError::Telemetry`] for unusable telemetry.
    pub fn retrieve(&self, region: &Region, q: &QueryInput) -> Result<(Vec<RetrievedTile>, Option<DatabaseUse>), PipelineError> {
        let (k, gsd) = telemetry_camera(q)?;
        let structural = self.config.retrieval.backend == RetrievalBackend::Structural;
        if !structural && self.backbone.is_none() {
            return Err(PipelineError::NoBackbone);
        }
        let prep = search::prepare_search(self.ctx, region, q.prior, &q.meta, &SearchParams { side_m: self.config.search.side_m }, &self.config.tiles.params())
            .map_err(|source| PipelineError::Geo { query: q.name.clone(), source })?;
        let mut u = None;
        let r = if structural {
            self.structural_candidates(q, &grey_of(&q.image), &k, &prep, gsd / region.ref_transform.res, &mut u)?.0
        } else {
            self.dinov2_candidates(region, q, &prep, &mut u)?
        };
        let res = region.ref_transform.res;
        let tiles = r
            .into_iter()
            .map(|r| {
                let (mx, my) = prep.geometry.to_map.apply(r.tile.cx, r.tile.cy);
                RetrievedTile {
                    score: r.score,
                    heading_offset_deg: r.heading_offset_deg,
                    scale: r.scale,
                    tile_centre_utm: region.ref_transform.pixel_to_utm(mx, my),
                    tile_side_m: r.tile.w.min(r.tile.h) * res,
                    viewport: r.tile,
                    database_score: r.db_score,
                }
            })
            .collect();
        Ok((tiles, u))
    }

    /// The query's unit GeM descriptor (host) and L2-normalised class token (device): the
    /// authors' centre square crop at the retrieval input size.
    fn query_descriptors(&self, q: &QueryInput) -> Result<(Vec<f32>, Tensor), PipelineError> {
        let ctx = self.ctx;
        let gpu = |source: GpuError| PipelineError::Gpu { query: q.name.clone(), source };
        let model_err = |source: ModelError| PipelineError::Model { query: q.name.clone(), source };
        let img_err = |source: ImagingError| PipelineError::Imaging { query: q.name.clone(), source };
        let model = self.backbone.as_ref().ok_or(PipelineError::NoBackbone)?;
        let size = self.config.retrieval.dinov2_size;
        let qimg = q.image.center_square_crop();
        let qt = imaging::prepare_query(ctx, &qimg, size, size).map_err(img_err)?;
        let qo = model.forward(ctx, &qt, &ForwardOptions::default()).map_err(model_err)?;
        let qd = model.descriptors(ctx, &qo).map_err(model_err)?;
        Ok((qd.gem.to_f32(ctx).map_err(gpu)?, qd.cls_l2))
    }

    /// Cuts the canvas rectangles `(x0, y0, w, h)` (canvas pixels), runs DINOv2 on them in
    /// batches and returns per rectangle the cosine of its GeM with `qgem` and the SGVA heatmap
    /// (query class token against its patch tokens) with its grid `(h, w)`.
    fn score_canvas_tiles(&self, q: &QueryInput, prep: &search::PreparedSearch, qgem: &[f32], qcls: &Tensor, rects: &[(usize, usize, usize, usize)]) -> Result<Vec<(f64, Vec<f32>, (usize, usize))>, PipelineError> {
        let ctx = self.ctx;
        let gpu = |source: GpuError| PipelineError::Gpu { query: q.name.clone(), source };
        let model_err = |source: ModelError| PipelineError::Model { query: q.name.clone(), source };
        let img_err = |source: ImagingError| PipelineError::Imaging { query: q.name.clone(), source };
        let model = self.backbone.as_ref().ok_or(PipelineError::NoBackbone)?;
        let size = self.config.retrieval.dinov2_size;
        let cw = prep.geometry.width;
        let mut out = Vec::with_capacity(rects.len());
        for ts in rects.chunks(DINOV2_BATCH) {
            let imgs: Vec<ImageF32> = ts
                .iter()
                .map(|&(x0, y0, w, h)| {
                    let mut px = Vec::with_capacity(w * h);
                    for y in y0..y0 + h {
                        px.extend_from_slice(&prep.canvas[y * cw + x0..y * cw + x0 + w]);
                    }
                    crate::retrieval::database::rgba_to_image(&px, w, h)
                })
                .collect::<Result<_, _>>()
                .map_err(img_err)?;
            let refs: Vec<&ImageF32> = imgs.iter().collect();
            let batch = imaging::prepare_tiles(ctx, &refs, size, size).map_err(img_err)?;
            let o = model.forward(ctx, &batch, &ForwardOptions::default()).map_err(model_err)?;
            let d = model.descriptors(ctx, &o).map_err(model_err)?;
            let gem = d.gem.to_f32(ctx).map_err(gpu)?;
            let heat = crate::gpu::pool::cosine_heatmap(ctx, qcls, &o.x_norm_patchtokens).map_err(gpu)?.to_f32(ctx).map_err(gpu)?;
            let dim = qgem.len();
            let per = o.grid.0 * o.grid.1;
            for j in 0..ts.len() {
                let s: f32 = gem[j * dim..(j + 1) * dim].iter().zip(qgem).map(|(a, b)| a * b).sum();
                out.push((s as f64, heat[j * per..(j + 1) * per].to_vec(), o.grid));
            }
        }
        Ok(out)
    }

    /// DINOv2 retrieval: tiles of the canvas, GeM descriptors, cosine top-N, SGVA heatmaps from
    /// the query's class token against each tile's patch tokens.
    fn retrieve_dinov2(&self, q: &QueryInput, prep: &search::PreparedSearch, qgem: &[f32], qcls: &Tensor) -> Result<Vec<Retrieved>, PipelineError> {
        let tiles = &prep.tiles;
        let rects: Vec<_> = tiles.iter().map(|t| (t.x0, t.y0, t.width, t.height)).collect();
        let scored = self.score_canvas_tiles(q, prep, qgem, qcls, &rects)?;
        let mut order: Vec<usize> = (0..scored.len()).collect();
        order.sort_by(|&a, &b| scored[b].0.total_cmp(&scored[a].0));
        Ok(order
            .into_iter()
            .take(self.config.retrieval.top_n)
            .map(|i| {
                let t = &tiles[i];
                let (s, h, g) = &scored[i];
                Retrieved {
                    score: *s,
                    tile: Viewport { cx: t.centre_rotated.0, cy: t.centre_rotated.1, w: t.width as f64, h: t.height as f64 },
                    heading_offset_deg: 0.0,
                    scale: 1.0,
                    heatmap: Some((h.clone(), g.0, g.1)),
                    db_score: None,
                    footprint_uncertainty_px: None,
                }
            })
            .collect())
    }

    /// Retrieval through the tile database: the entries in the search area at the heading bin
    /// nearest the yaw prior and the side nearest the live tile side are ranked by their cached
    /// GeM; the top-N are then cut from this query's rotated canvas (their centre's canvas
    /// position, the live side, the prior heading) and described live, which gives the SGVA
    /// heatmaps and the exact live scores (the order within the top-N follows them). `None`
    /// (with `u.note` saying why) when the database cannot serve this query.
    #[allow(clippy::too_many_arguments)]
    fn retrieve_database(&self, region: &Region, q: &QueryInput, prep: &search::PreparedSearch, db: &TileDatabase, qgem: &[f32], qcls: &Tensor, u: &mut DatabaseUse) -> Result<Option<Vec<Retrieved>>, PipelineError> {
        let res = region.ref_transform.res;
        let (bw, bh) = prep.block;
        let live_side_m = bw.min(bh) as f64 * res;
        u.live_side_m = Some(live_side_m);
        if db.dim != qgem.len() {
            u.note = Some(format!("database descriptors have {} dimensions, the backbone gives {}", db.dim, qgem.len()));
            return Ok(None);
        }
        let (si, rel) = db.nearest_side(live_side_m);
        let tol = self.config.retrieval.database_side_tolerance;
        if rel.abs() > tol {
            u.note = Some(format!("tile side {live_side_m:.1} m is not within ±{:.0} % of the database's sides {:?} m", tol * 100.0, db.sides_m));
            return Ok(None);
        }
        let a = prep.geometry.area;
        if let Some(b) = db.limit_area {
            let t = &region.ref_transform;
            let corners = [t.pixel_to_utm(a.col as f64, a.row as f64), t.pixel_to_utm((a.col + a.width as i64) as f64, (a.row + a.height as i64) as f64)];
            let inside = |e: f64, n: f64| e >= b[0].min(b[2]) && e <= b[0].max(b[2]) && n >= b[1].min(b[3]) && n <= b[1].max(b[3]);
            if !corners.iter().all(|&(e, n)| inside(e, n)) {
                u.note = Some(format!("the search area is not inside the database's area {b:?}"));
                return Ok(None);
            }
        }
        let (hi, herr) = db.nearest_heading(q.meta.yaw);
        u.heading_bin_deg = Some(db.heading_bins_deg[hi]);
        u.heading_error_deg = Some(herr);
        u.side_m = Some(db.sides_m[si]);
        let window = (a.col, a.row, a.width, a.height);
        let (top, ranked) = db.rank(region, qgem, hi, si, window, self.config.tiles.min_valid, self.config.retrieval.top_n);
        u.ranked = ranked;
        if top.is_empty() {
            u.note = Some("no database tile lies in the search area".into());
            return Ok(None);
        }
        // The shortlisted tiles on this query's canvas, at the live side, clamped inside it.
        let (cw, ch) = (prep.geometry.width, prep.geometry.height);
        let (tw, th) = (bw.min(cw), bh.min(ch));
        let rects: Vec<(usize, usize, usize, usize)> = top
            .iter()
            .map(|&(i, _)| {
                let e = db.entries[i].centre_utm;
                let (mx, my) = region.ref_transform.utm_to_pixel(e.0, e.1);
                let (cx, cy) = prep.geometry.to_rotated.apply(mx, my);
                let x0 = (cx - tw as f64 / 2.0).round().clamp(0.0, (cw - tw) as f64) as usize;
                let y0 = (cy - th as f64 / 2.0).round().clamp(0.0, (ch - th) as f64) as usize;
                (x0, y0, tw, th)
            })
            .collect();
        let scored = self.score_canvas_tiles(q, prep, qgem, qcls, &rects)?;
        let mut order: Vec<usize> = (0..scored.len()).collect();
        order.sort_by(|&a, &b| scored[b].0.total_cmp(&scored[a].0));
        u.used = true;
        Ok(Some(
            order
                .into_iter()
                .map(|i| {
                    let (x0, y0, w, h) = rects[i];
                    let (s, hm, g) = &scored[i];
                    Retrieved {
                        score: *s,
                        tile: Viewport { cx: x0 as f64 + w as f64 / 2.0, cy: y0 as f64 + h as f64 / 2.0, w: w as f64, h: h as f64 },
                        heading_offset_deg: 0.0,
                        scale: 1.0,
                        heatmap: Some((hm.clone(), g.0, g.1)),
                        db_score: Some(top[i].1),
                        footprint_uncertainty_px: None,
                    }
                })
                .collect(),
        ))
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
}
