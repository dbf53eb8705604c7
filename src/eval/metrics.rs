//! Summary metrics (docs/architecture.md §8).

use std::collections::BTreeMap;

use super::QueryRecord;

/// Error charged to a failed query in the mean, SD and median, metres (docs/architecture.md §8).
pub const FAILURE_ERROR_M: f64 = 1000.0;
/// A retrieved tile is a hit when its PDE is below this (docs/architecture.md §8).
pub const PDE_HIT: f64 = 0.5;
/// The N of Recall@N in the summary.
pub const RECALL_NS: [usize; 4] = [1, 3, 5, 10];

/// Evaluation parameters.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct EvalParams {
    /// Acc@R radii, metres.
    pub acc_radii_m: Vec<f64>,
}

impl Default for EvalParams {
    fn default() -> Self {
        Self { acc_radii_m: vec![5.0, 10.0, 20.0] }
    }
}

/// `summary.json`: exactly the keys issue 7 specifies.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct Summary {
    /// Queries evaluated.
    pub n_queries: usize,
    /// Queries without a position.
    pub failures: usize,
    /// Recall@N in percent, keys "1","3","5","10".
    pub recall_at: BTreeMap<String, f64>,
    /// Percent of all queries with error <= 5 m.
    pub acc_at_5: f64,
    /// Percent of all queries with error <= 10 m.
    pub acc_at_10: f64,
    /// Percent of all queries with error <= 20 m.
    pub acc_at_20: f64,
    /// Mean horizontal error, metres, failures at 1000 m.
    pub mean_error_m: f64,
    /// Standard deviation of the error, metres, failures at 1000 m.
    pub sd_error_m: f64,
    /// Median error, metres, failures at 1000 m.
    pub median_error_m: f64,
    /// Mean wall time per query, seconds (excluding map and image loading).
    pub time_per_query_s: f64,
    /// Mean seconds per stage.
    pub stage_time_s: BTreeMap<String, f64>,
    /// Peak device memory over the run, bytes.
    pub peak_device_bytes: u64,
    /// Adapter the run used.
    pub adapter: String,
}

fn pct(k: usize, n: usize) -> f64 {
    if n == 0 {
        0.0
    } else {
        100.0 * k as f64 / n as f64
    }
}

/// The per-query error with failures charged [`FAILURE_ERROR_M`]; queries without truth are
/// skipped in accuracy figures.
fn charged_errors(records: &[QueryRecord]) -> Vec<f64> {
    records.iter().filter(|r| r.truth.is_some()).map(|r| r.error_m.filter(|e| e.is_finite()).unwrap_or(FAILURE_ERROR_M).min(FAILURE_ERROR_M)).collect()
}

/// Computes the summary over `records`.
pub fn summarize(records: &[QueryRecord], peak_device_bytes: u64, adapter: &str) -> Summary {
    let n = records.len();
    let failures = records.iter().filter(|r| r.predicted.is_none()).count();
    let errs = charged_errors(records);
    let m = errs.len();
    let acc = |r: f64| pct(errs.iter().filter(|&&e| e <= r).count(), m);
    let mean = if m == 0 { 0.0 } else { errs.iter().sum::<f64>() / m as f64 };
    let sd = if m == 0 { 0.0 } else { (errs.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / m as f64).sqrt() };
    let median = if m == 0 {
        0.0
    } else {
        let mut s = errs.clone();
        s.sort_by(|a, b| a.total_cmp(b));
        if m % 2 == 1 {
            s[m / 2]
        } else {
            0.5 * (s[m / 2 - 1] + s[m / 2])
        }
    };
    let with_truth: Vec<&QueryRecord> = records.iter().filter(|r| r.truth.is_some()).collect();
    let recall_at = RECALL_NS.iter().map(|&k| (k.to_string(), pct(with_truth.iter().filter(|r| r.retrieval_hit(k)).count(), with_truth.len()))).collect();
    let mut stage_sum: BTreeMap<String, f64> = BTreeMap::new();
    for r in records {
        for (k, v) in &r.stage_time_s {
            *stage_sum.entry(k.clone()).or_default() += v;
        }
    }
    let stage_time_s = stage_sum.into_iter().map(|(k, v)| (k, if n == 0 { 0.0 } else { v / n as f64 })).collect();
    Summary {
        n_queries: n,
        failures,
        recall_at,
        acc_at_5: acc(5.0),
        acc_at_10: acc(10.0),
        acc_at_20: acc(20.0),
        mean_error_m: mean,
        sd_error_m: sd,
        median_error_m: median,
        time_per_query_s: if n == 0 { 0.0 } else { records.iter().map(|r| r.time_s).sum::<f64>() / n as f64 },
        stage_time_s,
        peak_device_bytes,
        adapter: adapter.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geo::GeoPoint;

    fn rec(err: Option<f64>, pdes: &[f64]) -> QueryRecord {
        let p = GeoPoint { e: 0.0, n: 0.0, lat: 0.0, lon: 0.0, alt: 0.0 };
        QueryRecord { name: "q".into(), truth: Some(p), predicted: err.map(|_| p), error_m: err, pde_ranked: pdes.to_vec(), time_s: 1.0, ..Default::default() }
    }

    #[test]
    fn summary_counts_failures_at_1000m() {
        let r = vec![rec(Some(2.0), &[0.1]), rec(Some(8.0), &[0.9, 0.3]), rec(None, &[0.9]), rec(Some(30.0), &[0.7, 0.8, 0.9, 0.2])];
        let s = summarize(&r, 42, "test");
        assert_eq!(s.n_queries, 4);
        assert_eq!(s.failures, 1);
        assert_eq!(s.acc_at_5, 25.0);
        assert_eq!(s.acc_at_10, 50.0);
        assert_eq!(s.acc_at_20, 50.0);
        assert!((s.mean_error_m - (2.0 + 8.0 + 1000.0 + 30.0) / 4.0).abs() < 1e-9);
        assert!((s.median_error_m - 19.0).abs() < 1e-9);
        assert_eq!(s.recall_at["1"], 25.0);
        assert_eq!(s.recall_at["3"], 50.0);
        assert_eq!(s.recall_at["5"], 75.0);
        assert_eq!(s.peak_device_bytes, 42);
    }
}
