//! Evaluation: per-query records, the summary metrics of docs/architecture.md §8 (Recall@N,
//! Acc@R, mean/SD/median error with failures at 1000 m) and the files `sccloc eval` writes.

mod metrics;
mod report;
pub mod run;

pub use metrics::{summarize, EvalParams, Summary, FAILURE_ERROR_M, PDE_HIT, RECALL_NS};
pub use report::{write_outputs, ReportError};

use std::collections::BTreeMap;

use crate::geo::GeoPoint;

/// Everything recorded for one query, success or failure.
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct QueryRecord {
    /// Query image name.
    pub name: String,
    /// Ground truth position, if known.
    pub truth: Option<GeoPoint>,
    /// Predicted position; `None` when the query failed.
    pub predicted: Option<GeoPoint>,
    /// Horizontal error (UTM distance), metres; `None` when failed or truth unknown.
    pub error_m: Option<f64>,
    /// PDE (distance from the true view centre to the tile centre over the tile side) of each
    /// retrieved candidate, in rank order.
    pub pde_ranked: Vec<f64>,
    /// Rank (0-based) of the candidate CD-RAPS selected.
    pub selected_rank: Option<usize>,
    /// Reliability score of the selected candidate (R_total).
    pub reliability: Option<f64>,
    /// Estimated yaw, degrees clockwise from north.
    pub yaw_deg: Option<f64>,
    /// Estimated gimbal pitch, degrees (-90 = nadir).
    pub pitch_deg: Option<f64>,
    /// Seconds per stage.
    pub stage_time_s: BTreeMap<String, f64>,
    /// Wall time of the query, seconds (excludes loading the map and the image).
    pub time_s: f64,
    /// Why the query failed, if it did.
    pub error: Option<String>,
    /// Every candidate as the pipeline saw it (retrieval, SGVA viewport, match counts per
    /// C-SATSF stage, pose cues or the gate it failed).
    #[serde(default)]
    pub candidates: Vec<crate::pipeline::CandidateReport>,
    /// Whether the tile database served retrieval (`None`: none configured).
    #[serde(default)]
    pub database: Option<crate::retrieval::DatabaseUse>,
    /// The telemetry the localizer was given (after any injected noise).
    #[serde(default)]
    pub telemetry: Option<Telemetry>,
}

/// Telemetry prior of one query as given to the localizer.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Telemetry {
    /// Heading of the image's up direction, degrees clockwise from north.
    pub yaw_deg: f64,
    /// Gimbal pitch, degrees (−90 = nadir).
    pub pitch_deg: f64,
    /// Height above the image-centre ground point, metres.
    pub rel_height_m: f64,
}

impl QueryRecord {
    /// Whether some top-`n` candidate is a retrieval hit (PDE < [`PDE_HIT`]).
    pub fn retrieval_hit(&self, n: usize) -> bool {
        self.pde_ranked.iter().take(n).any(|&p| p < PDE_HIT)
    }
    /// Best (smallest) PDE over all candidates.
    pub fn best_pde(&self) -> Option<f64> {
        self.pde_ranked.iter().copied().fold(None, |m, p| Some(m.map_or(p, |m: f64| m.min(p))))
    }
}
