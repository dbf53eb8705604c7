//! Why a localization failed: [`PipelineError`], which names the query once, at the top, around
//! the failing stage's [`StageError`].

use thiserror::Error;

use crate::geo::GeoError;
use crate::gpu::GpuError;
use crate::retrieval::dinov2::Dinov2RetrievalError;

/// Why a localizer could not be built, or a query could not be localized.
#[derive(Debug, Error)]
pub enum PipelineError {
    /// The DINOv2 backend was asked for without weights.
    #[error("retrieval backend dinov2 needs weights (--weights W.safetensors)")]
    NoBackbone,
    /// The RoMa matcher was asked for without its weights or without the DINOv2 backbone.
    #[error("matching.matcher = roma needs the RoMa weights (--roma-weights R.safetensors) and the DINOv2 backbone (--weights D.safetensors): {missing}")]
    NoRoma {
        /// Which of the two is missing.
        missing: &'static str,
    },
    /// A setting is outside its valid range.
    #[error(transparent)]
    Config(#[from] ConfigRangeError),
    /// One query failed in one stage.
    #[error("query {query}: {source}")]
    Query {
        /// Query name.
        query: String,
        /// The stage's error.
        source: StageError,
    },
}

/// A setting of [`super::LocalizerConfig`] outside its valid range.
#[derive(Debug, Error)]
#[error("config {key} = {value}: {why}")]
pub struct ConfigRangeError {
    /// The setting's key path (as for `--set`).
    pub key: &'static str,
    /// Its value, as text.
    pub value: String,
    /// The valid range.
    pub why: &'static str,
}

/// What went wrong in a stage of one query's localization.
#[derive(Debug, Error)]
pub enum StageError {
    /// Geodata (search area, rasters, DSM).
    #[error("{0}")]
    Geo(#[from] GeoError),
    /// GPU work failed.
    #[error("GPU: {0}")]
    Gpu(#[from] GpuError),
    /// DINOv2 retrieval failed.
    #[error(transparent)]
    Dinov2(#[from] Dinov2RetrievalError),
    /// The height above the view-centre ground could not be found on the DSM.
    #[error("telemetry height: {0}")]
    Height(#[from] crate::geo::height::HeightError),
    /// Telemetry unusable for the pipeline.
    #[error("telemetry {field} = {value}: {why}")]
    Telemetry {
        /// Field.
        field: &'static str,
        /// Value.
        value: f64,
        /// What is wrong.
        why: String,
    },
    /// The decoded frame does not fit the metadata's frame size.
    #[error("frame is {image_w}×{image_h} px but the metadata says {meta_w}×{meta_h} px (a frame may be smaller with the same aspect ratio, not larger or of another shape)")]
    FrameSize {
        /// Decoded width, pixels.
        image_w: usize,
        /// Decoded height, pixels.
        image_h: usize,
        /// Metadata width, pixels.
        meta_w: u32,
        /// Metadata height, pixels.
        meta_h: u32,
    },
    /// The frame has no texture to match ([`super::MIN_FRAME_GREY_SIGMA`]).
    #[error(
        "frame has no texture: its grey levels vary by σ {sigma_levels:.2} of 255, below {min_levels} (a blank, uniform or saturated frame cannot be matched)"
    )]
    FeaturelessFrame {
        /// The frame's grey-level standard deviation, levels of 255.
        sigma_levels: f64,
        /// The least σ accepted, levels of 255.
        min_levels: f64,
    },
    /// Retrieval found no candidate.
    #[error("retrieval found no candidate in the search area")]
    NoCandidates,
    /// Every candidate failed matching, filtering or a pose gate.
    #[error("no candidate yielded a valid pose ({reasons})")]
    NoValidPose {
        /// Each candidate's reason, `rank: reason`.
        reasons: String,
    },
}

impl StageError {
    /// This error as the named query's.
    pub fn of(self, query: &str) -> PipelineError {
        PipelineError::Query { query: query.to_string(), source: self }
    }
}

/// Why a query has no position, as a small stable set for counting (summary.json's
/// `failures_by_reason`, the printed table). Written in snake case (`no_valid_pose`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FailureReason {
    /// The metadata entry did not load or its telemetry is unusable (a field missing, out of
    /// range, or contradicting the frame).
    BadTelemetry,
    /// The frame is missing, empty or does not decode.
    ImageUnreadable,
    /// The frame decodes but has no texture to match (blank, uniform, saturated).
    FeaturelessFrame,
    /// The prior or its search area lies off the map.
    OutsideMap,
    /// The DSM has no height under the search area (no overlap, all no-data).
    NoDsmHeight,
    /// Retrieval returned no candidate.
    NoCandidate,
    /// Every candidate failed matching, filtering or a pose gate.
    NoValidPose,
    /// The DINOv2 retrieval backend failed.
    Retrieval,
    /// A GPU step failed.
    Gpu,
    /// The localizer's setup (weights, configuration) does not allow the run.
    Setup,
    /// The pipeline gave neither a position nor an error.
    NoEstimate,
    /// A retrieval-only run (no position asked for).
    RetrievalOnly,
    /// Anything else (a raster unreadable mid-run, ...); the record's `error` says what.
    Other,
}

impl FailureReason {
    /// The stable name (as in summary.json).
    pub fn as_str(self) -> &'static str {
        match self {
            Self::BadTelemetry => "bad_telemetry",
            Self::ImageUnreadable => "image_unreadable",
            Self::FeaturelessFrame => "featureless_frame",
            Self::OutsideMap => "outside_map",
            Self::NoDsmHeight => "no_dsm_height",
            Self::NoCandidate => "no_candidate",
            Self::NoValidPose => "no_valid_pose",
            Self::Retrieval => "retrieval",
            Self::Gpu => "gpu",
            Self::Setup => "setup",
            Self::NoEstimate => "no_estimate",
            Self::RetrievalOnly => "retrieval_only",
            Self::Other => "other",
        }
    }

    /// The reason of a geodata error: a query entry that did not load (its image not found is
    /// [`FailureReason::ImageUnreadable`], any other field [`FailureReason::BadTelemetry`]), a
    /// prior off the map, a DSM without height.
    pub fn of_geo(e: &GeoError) -> Self {
        match e {
            GeoError::Query { field, message, .. } if field == "name" && message.starts_with("image not found") => Self::ImageUnreadable,
            GeoError::Query { .. } => Self::BadTelemetry,
            GeoError::OutsideMap { .. } => Self::OutsideMap,
            GeoError::NoHeight { .. } => Self::NoDsmHeight,
            GeoError::Gpu(_) => Self::Gpu,
            _ => Self::Other,
        }
    }
}

impl std::fmt::Display for FailureReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl PipelineError {
    /// Which [`FailureReason`] this is.
    pub fn reason(&self) -> FailureReason {
        match self {
            PipelineError::NoBackbone | PipelineError::NoRoma { .. } | PipelineError::Config(_) => FailureReason::Setup,
            PipelineError::Query { source, .. } => match source {
                StageError::Geo(g) => FailureReason::of_geo(g),
                StageError::Gpu(_) => FailureReason::Gpu,
                StageError::Dinov2(_) => FailureReason::Retrieval,
                StageError::Telemetry { .. } | StageError::FrameSize { .. } => FailureReason::BadTelemetry,
                StageError::FeaturelessFrame { .. } => FailureReason::FeaturelessFrame,
                StageError::NoCandidates => FailureReason::NoCandidate,
                StageError::NoValidPose { .. } => FailureReason::NoValidPose,
                // The height reference needs the DSM under the view centre; a camera below it or
                // a view-centre height that does not settle is telemetry the terrain contradicts.
                StageError::Height(crate::geo::height::HeightError::NoData { .. }) => FailureReason::NoDsmHeight,
                StageError::Height(_) => FailureReason::BadTelemetry,
            },
        }
    }
}
