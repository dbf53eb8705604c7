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
