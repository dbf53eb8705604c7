//! What a localization reports: the query handed in, every candidate as the stages saw it, the
//! selected estimate and per-stage times, and the data for pictures.

use std::collections::BTreeMap;

use crate::filter::CsatsfCounts;
use crate::geo::query::QueryMeta;
use crate::geo::search::{RotatedArea, Viewport};
use crate::geo::GeoPoint;
use crate::imaging::{GrayImage, ImageF32};
use crate::matching::Match;
use crate::retrieval::{DatabaseUse, Heatmap};

/// One query to localize: its image, telemetry and position prior.
#[derive(Clone, Debug)]
pub struct QueryInput {
    /// Name (reports and errors).
    pub name: String,
    /// The frame (any channel count; grey is used for matching).
    pub image: ImageF32,
    /// Telemetry and camera metadata (yaw, pitch, heights, sensor or calibration); `lat`/`lon`
    /// are not used.
    pub meta: QueryMeta,
    /// Position prior (E, N), metres, in the region's metric frame (UTM for a UTM map;
    /// `Region::from_wgs84` converts a GPS position).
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
    /// Uncertainty U_unc, metres (posterior, the telemetry priors included).
    pub uncertainty_m: Option<f64>,
    /// Posterior standard deviation of the refined pitch, degrees.
    #[serde(default)]
    pub pitch_sigma_deg: Option<f64>,
    /// Posterior standard deviation of the refined heading, degrees.
    #[serde(default)]
    pub yaw_sigma_deg: Option<f64>,
    /// The matches' pixel noise (MAD of the RANSAC residuals) the prior weights used, pixels.
    #[serde(default)]
    pub pixel_noise_px: Option<f64>,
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
            pitch_sigma_deg: None,
            yaw_sigma_deg: None,
            pixel_noise_px: None,
            attitude_deg: None,
            height_above_ground_m: None,
            reliability: None,
            failure: None,
        }
    }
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
    /// Posterior standard deviation of the heading, degrees (the selected pose's, the telemetry
    /// priors included).
    pub yaw_sigma_deg: Option<f64>,
    /// Posterior standard deviation of the pitch, degrees.
    pub pitch_sigma_deg: Option<f64>,
    /// The selected pose's positional uncertainty U_unc = √tr Σ_C, metres (posterior).
    pub uncertainty_m: Option<f64>,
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
    /// The class of [`Localization::error`], for counting failures by reason.
    pub failure: Option<super::FailureReason>,
    /// The tile database's part (`None` when none is configured).
    pub database: Option<DatabaseUse>,
    /// The telemetry's height above the view-centre ground the stages used, metres (the
    /// `rel_height` given, or from the DSM under `telemetry.height_reference`); `None` when the
    /// telemetry was refused before.
    pub height_above_ground_m: Option<f64>,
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
    pub heat: Option<Heatmap>,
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
