//! Evaluation: per-query records, the summary metrics of docs/architecture.md §8 (Recall@N,
//! Acc@R, mean/SD/median error with failures at 1000 m) and the files `sccloc eval` writes:
//! streamed as each query finishes ([`store`]), resumable, split into shards and merged.

mod metrics;
pub mod plots;
mod report;
pub mod run;
pub mod store;

pub use metrics::{place_of, summarize, ErrorStats, EvalParams, PlaceSummary, Summary, FAILURE_ERROR_M, PDE_HIT, RECALL_NS};
pub use report::{csv_header, csv_row, trajectory_geojson, ReportError, CSV_STAGES};
pub use store::{merge, read_output, OpenMode, ResultsStore, RunInfo, RunSpec, Shard};

use std::collections::BTreeMap;

use crate::geo::GeoPoint;
pub use crate::pipeline::FailureReason;

/// Everything recorded for one query, success or failure.
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
pub struct QueryRecord {
    /// Query image name (the metadata's `name`; `#I` for entry I when it has none).
    pub name: String,
    /// Position of the query in the split's metadata (0-based, this region's entries only):
    /// orders the records of shards merged back into one run.
    #[serde(default)]
    pub index: Option<usize>,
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
    /// Posterior standard deviation of the estimated yaw, degrees (telemetry priors included).
    #[serde(default)]
    pub yaw_sigma_deg: Option<f64>,
    /// Posterior standard deviation of the estimated pitch, degrees.
    #[serde(default)]
    pub pitch_sigma_deg: Option<f64>,
    /// Positional uncertainty of the estimate U_unc = √tr Σ_C, metres (posterior).
    #[serde(default)]
    pub uncertainty_m: Option<f64>,
    /// True yaw, degrees clockwise from north: the simulator's ground truth
    /// (`GroundTruth/SPLIT_REGION.json`) where the dataset has it, else the metadata's recorded
    /// heading before any injected noise (the dataset's reference attitude).
    #[serde(default)]
    pub truth_yaw_deg: Option<f64>,
    /// True gimbal pitch, degrees (−90 = nadir), as [`QueryRecord::truth_yaw_deg`].
    #[serde(default)]
    pub truth_pitch_deg: Option<f64>,
    /// Yaw error, estimate − truth wrapped to (−180, 180], degrees; `None` without both.
    #[serde(default)]
    pub yaw_error_deg: Option<f64>,
    /// Pitch error, estimate − truth, degrees; `None` without both.
    #[serde(default)]
    pub pitch_error_deg: Option<f64>,
    /// Altitude error, estimated − true camera altitude (`GeoPoint::alt`: the ground truth's
    /// `abs_height` where the dataset has one, else the metadata's), metres; `None` without both.
    #[serde(default)]
    pub alt_error_m: Option<f64>,
    /// Seconds per stage.
    pub stage_time_s: BTreeMap<String, f64>,
    /// Wall time of the query, seconds (excludes loading the map and the image).
    pub time_s: f64,
    /// Why the query failed, if it did.
    pub error: Option<String>,
    /// The class of the failure (`None`: localized; records written before reasons existed
    /// read as `None` too, see [`QueryRecord::reason`]).
    #[serde(default)]
    pub failure_reason: Option<FailureReason>,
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
    /// Peak device memory of the process when this query finished, bytes (the run's peak is
    /// the largest over its records, which survives resumed and sharded runs).
    #[serde(default)]
    pub peak_device_bytes: u64,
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

/// `a − b` for headings, degrees, wrapped to (−180, 180].
pub fn heading_difference_deg(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(360.0);
    if d > 180.0 {
        d - 360.0
    } else {
        d
    }
}

impl QueryRecord {
    /// The record of query `name` from its localization `l` and the telemetry it ran with: what
    /// the localization says (position, rank, reliability, attitude, stage times, error,
    /// candidates, database) and why it failed. Truth, errors and the pose errors are left for the evaluation.
    pub fn from_localization(name: String, l: &crate::pipeline::Localization, telemetry: Telemetry) -> Self {
        Self {
            name,
            predicted: l.position,
            selected_rank: l.selected_rank,
            reliability: l.reliability,
            yaw_deg: l.yaw_deg,
            pitch_deg: l.pitch_deg,
            yaw_sigma_deg: l.yaw_sigma_deg,
            pitch_sigma_deg: l.pitch_sigma_deg,
            uncertainty_m: l.uncertainty_m,
            stage_time_s: l.stage_time_s.clone(),
            time_s: l.time_s,
            error: l.error.clone(),
            failure_reason: match (&l.position, l.failure) {
                (Some(_), _) => None,
                (None, Some(r)) => Some(r),
                (None, None) => Some(FailureReason::NoEstimate),
            },
            candidates: l.candidates.clone(),
            database: l.database.clone(),
            telemetry: Some(telemetry),
            ..Default::default()
        }
    }

    /// Whether the query counts as failed: it has an error, or (`retrieval_only` false) no
    /// position. A retrieval-only run asks for no position, so there only an error fails.
    pub fn failed(&self, retrieval_only: bool) -> bool {
        self.error.is_some() || (!retrieval_only && self.predicted.is_none())
    }
    /// Why the query has no position (`None` when it has one): the recorded reason, else, for
    /// records without one, [`FailureReason::Other`] with an error and
    /// [`FailureReason::NoEstimate`] without.
    pub fn reason(&self) -> Option<FailureReason> {
        if self.predicted.is_some() {
            return None;
        }
        Some(self.failure_reason.unwrap_or(if self.error.is_some() { FailureReason::Other } else { FailureReason::NoEstimate }))
    }
    /// Fills the attitude and altitude errors from the estimate and the truth.
    pub fn set_pose_errors(&mut self) {
        self.yaw_error_deg = self.yaw_deg.zip(self.truth_yaw_deg).map(|(e, t)| heading_difference_deg(e, t));
        self.pitch_error_deg = self.pitch_deg.zip(self.truth_pitch_deg).map(|(e, t)| e - t);
        self.alt_error_m = self.predicted.zip(self.truth).map(|(p, t)| p.alt - t.alt);
    }

    /// Whether some top-`n` candidate is a retrieval hit (PDE < [`PDE_HIT`]).
    pub fn retrieval_hit(&self, n: usize) -> bool {
        self.pde_ranked.iter().take(n).any(|&p| p < PDE_HIT)
    }
    /// Best (smallest) PDE over all candidates.
    pub fn best_pde(&self) -> Option<f64> {
        self.pde_ranked.iter().copied().fold(None, |m, p| Some(m.map_or(p, |m: f64| m.min(p))))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_errors_wrap_the_heading_and_need_both_sides() {
        assert_eq!(heading_difference_deg(350.0, 10.0), -20.0);
        assert_eq!(heading_difference_deg(10.0, 350.0), 20.0);
        assert_eq!(heading_difference_deg(190.0, 10.0), 180.0);
        let p = GeoPoint { e: 0.0, n: 0.0, lat: 0.0, lon: 0.0, alt: 100.0, map: None };
        let mut r = QueryRecord { yaw_deg: Some(359.0), truth_yaw_deg: Some(2.0), pitch_deg: Some(-80.0), truth: Some(p), ..Default::default() };
        r.set_pose_errors();
        assert_eq!(r.yaw_error_deg, Some(-3.0));
        // No true pitch, no prediction: no pitch or altitude error.
        assert_eq!((r.pitch_error_deg, r.alt_error_m), (None, None));
        assert!(r.failed(false) && !r.failed(true));
    }
}
