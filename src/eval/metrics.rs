//! Summary metrics (docs/architecture.md §8).

use std::collections::BTreeMap;

use super::QueryRecord;

/// Error charged to a failed query in the mean, SD and median, metres (docs/architecture.md §8).
pub const FAILURE_ERROR_M: f64 = 1000.0;
/// A retrieved tile is a hit when its PDE is below this (docs/architecture.md §8).
pub const PDE_HIT: f64 = 0.5;
/// The N of Recall@N in the summary.
pub const RECALL_NS: [usize; 4] = [1, 3, 5, 10];

/// Evaluation parameters (reporting only: they change no query's result, so they are not part
/// of a run's fingerprint).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EvalParams {
    /// Acc@R radii, metres: `Summary::acc_at` holds the percent of queries within each.
    pub acc_radii_m: Vec<f64>,
}

impl Default for EvalParams {
    fn default() -> Self {
        Self { acc_radii_m: vec![5.0, 10.0, 20.0] }
    }
}

/// Statistics of one signed per-query error over the queries that have it.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ErrorStats {
    /// Queries with this error (localized, with truth).
    pub n: usize,
    /// Mean of the absolute error (degrees or metres, as the field says).
    pub mean_abs: f64,
    /// Median of the absolute error.
    pub median_abs: f64,
    /// Largest absolute error.
    pub max_abs: f64,
    /// Mean of the signed error (its bias).
    pub mean: f64,
}

/// `summary.json`: the keys issue 7 specifies, the run's completeness, the Acc@R table of
/// [`EvalParams::acc_radii_m`], the attitude and altitude errors, and the run's description.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct Summary {
    /// Queries evaluated (records).
    pub n_queries: usize,
    /// Queries asked for (after `--limit` and `--shard`); equals `n_queries` in a complete run.
    pub n_expected: usize,
    /// Whether every query asked for has a record (false for an interrupted run).
    pub complete: bool,
    /// Queries without a position (failed to load, to localize, or retrieval only).
    pub failures: usize,
    /// `failures` split by reason ([`super::FailureReason`]'s snake-case names, e.g.
    /// `no_valid_pose`); the counts add up to `failures`.
    #[serde(default)]
    pub failures_by_reason: BTreeMap<String, usize>,
    /// Recall@N in percent, keys "1","3","5","10".
    pub recall_at: BTreeMap<String, f64>,
    /// Acc@R in percent per radius of [`EvalParams::acc_radii_m`], keyed by the radius in
    /// metres as written by Rust (`"5"`, `"2.5"`).
    pub acc_at: BTreeMap<String, f64>,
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
    /// Yaw error (estimate − truth, wrapped), degrees; `None` when no query has it.
    pub yaw_error_deg: Option<ErrorStats>,
    /// Pitch error (estimate − truth), degrees.
    pub pitch_error_deg: Option<ErrorStats>,
    /// Camera altitude error (estimate − truth), metres.
    pub alt_error_m: Option<ErrorStats>,
    /// Mean wall time per query, seconds (excluding map and image loading).
    pub time_per_query_s: f64,
    /// Mean seconds per stage.
    pub stage_time_s: BTreeMap<String, f64>,
    /// The main figures per place (the folder above `Thermal/` in the query's name, e.g. `p1`;
    /// `-` for a name without one).
    pub per_place: BTreeMap<String, PlaceSummary>,
    /// Peak device memory over the run, bytes (the largest of the records').
    pub peak_device_bytes: u64,
    /// Adapter the run used (several, comma-separated, for merged shards run on different ones).
    pub adapter: String,
    /// What was run: fingerprint, resolved configuration, overrides, seeds, dataset, version,
    /// git commit, start time (`None` for a summary computed outside `sccloc eval`/`merge`).
    pub run: Option<super::RunInfo>,
    /// When the summary was written, RFC 3339 UTC.
    pub finished: Option<String>,
}

/// The main figures of one place's queries (as the run's, over that place alone).
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct PlaceSummary {
    /// Queries of the place.
    pub n_queries: usize,
    /// Of which without a position.
    pub failures: usize,
    /// Recall@5, percent.
    pub recall_at_5: f64,
    /// Acc@R per radius, percent (keys as [`Summary::acc_at`]).
    pub acc_at: BTreeMap<String, f64>,
    /// Mean horizontal error, metres, failures at 1000 m.
    pub mean_error_m: f64,
    /// Median horizontal error, metres, failures at 1000 m.
    pub median_error_m: f64,
}

/// The place of a query name: the path component before the modality folder (`Thermal`).
pub fn place_of(name: &str) -> String {
    let parts: Vec<&str> = name.split(['/', '\\']).collect();
    match parts.iter().position(|p| *p == crate::geo::query::QUERY_MODALITY) {
        Some(i) if i > 0 => parts[i - 1].to_string(),
        _ => "-".into(),
    }
}

fn pct(k: usize, n: usize) -> f64 {
    if n == 0 {
        0.0
    } else {
        100.0 * k as f64 / n as f64
    }
}

/// The records the accuracy figures count: every query with truth, and every failure (a query
/// whose metadata or image could not be read has no truth but is still a query asked for).
fn scored(records: &[QueryRecord]) -> impl Iterator<Item = &QueryRecord> {
    records.iter().filter(|r| r.truth.is_some() || r.predicted.is_none())
}

/// The per-query error with failures charged [`FAILURE_ERROR_M`], sorted ascending: the sums
/// over a sorted list do not depend on the order the queries ran in, so a merged sharded run
/// gives the same figures, to the bit, as one run.
pub(crate) fn charged_errors(records: &[QueryRecord]) -> Vec<f64> {
    let mut e: Vec<f64> = scored(records).map(|r| r.error_m.filter(|e| e.is_finite()).unwrap_or(FAILURE_ERROR_M).min(FAILURE_ERROR_M)).collect();
    e.sort_by(|a, b| a.total_cmp(b));
    e
}

fn median_sorted(s: &[f64]) -> f64 {
    let m = s.len();
    if m == 0 {
        0.0
    } else if m % 2 == 1 {
        s[m / 2]
    } else {
        0.5 * (s[m / 2 - 1] + s[m / 2])
    }
}

fn error_stats(values: impl Iterator<Item = f64>) -> Option<ErrorStats> {
    let mut v: Vec<f64> = values.filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    // Sorted (by magnitude, then sign) before summing, for the order independence above.
    v.sort_by(|a, b| a.abs().total_cmp(&b.abs()).then(a.total_cmp(b)));
    let n = v.len();
    let abs: Vec<f64> = v.iter().map(|x| x.abs()).collect();
    Some(ErrorStats {
        n,
        mean_abs: abs.iter().sum::<f64>() / n as f64,
        median_abs: median_sorted(&abs),
        max_abs: abs[n - 1],
        mean: v.iter().sum::<f64>() / n as f64,
    })
}

/// Computes the summary over `records` of a run that asked for `n_expected` queries. The
/// summary's `adapter`, `run` and `finished` are left for the caller (empty, `None`).
pub fn summarize(records: &[QueryRecord], n_expected: usize, params: &EvalParams) -> Summary {
    let mut s = summarize_all(records, n_expected, params);
    let mut places: BTreeMap<String, Vec<QueryRecord>> = BTreeMap::new();
    for r in records {
        places.entry(place_of(&r.name)).or_default().push(r.clone());
    }
    for (k, v) in places {
        let p = summarize_all(&v, v.len(), params);
        let place = PlaceSummary {
            n_queries: p.n_queries,
            failures: p.failures,
            recall_at_5: p.recall_at.get("5").copied().unwrap_or(0.0),
            acc_at: p.acc_at,
            mean_error_m: p.mean_error_m,
            median_error_m: p.median_error_m,
        };
        s.per_place.insert(k, place);
    }
    s
}

/// [`summarize`] without the per-place table.
fn summarize_all(records: &[QueryRecord], n_expected: usize, params: &EvalParams) -> Summary {
    let n = records.len();
    let failures = records.iter().filter(|r| r.predicted.is_none()).count();
    let mut failures_by_reason = BTreeMap::new();
    for reason in records.iter().filter_map(|r| r.reason()) {
        *failures_by_reason.entry(reason.as_str().to_string()).or_insert(0) += 1;
    }
    let errs = charged_errors(records);
    let m = errs.len();
    let acc = |r: f64| pct(errs.iter().filter(|&&e| e <= r).count(), m);
    let mean = if m == 0 { 0.0 } else { errs.iter().sum::<f64>() / m as f64 };
    let sd = if m == 0 { 0.0 } else { (errs.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / m as f64).sqrt() };
    let counted: Vec<&QueryRecord> = scored(records).collect();
    let recall_at = RECALL_NS.iter().map(|&k| (k.to_string(), pct(counted.iter().filter(|r| r.retrieval_hit(k)).count(), counted.len()))).collect();
    let acc_at = params.acc_radii_m.iter().map(|&r| (format!("{r}"), acc(r))).collect();
    let mut stage_times: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for r in records {
        for (k, v) in &r.stage_time_s {
            stage_times.entry(k.clone()).or_default().push(*v);
        }
    }
    let sorted_sum = |mut v: Vec<f64>| {
        v.sort_by(|a, b| a.total_cmp(b));
        v.iter().sum::<f64>()
    };
    let per_place = BTreeMap::new();
    let stage_time_s = stage_times.into_iter().map(|(k, v)| (k, if n == 0 { 0.0 } else { sorted_sum(v) / n as f64 })).collect();
    Summary {
        n_queries: n,
        n_expected,
        complete: n >= n_expected,
        failures,
        failures_by_reason,
        recall_at,
        acc_at,
        acc_at_5: acc(5.0),
        acc_at_10: acc(10.0),
        acc_at_20: acc(20.0),
        mean_error_m: mean,
        sd_error_m: sd,
        median_error_m: median_sorted(&errs),
        yaw_error_deg: error_stats(records.iter().filter_map(|r| r.yaw_error_deg)),
        pitch_error_deg: error_stats(records.iter().filter_map(|r| r.pitch_error_deg)),
        alt_error_m: error_stats(records.iter().filter_map(|r| r.alt_error_m)),
        time_per_query_s: if n == 0 { 0.0 } else { sorted_sum(records.iter().map(|r| r.time_s).collect()) / n as f64 },
        stage_time_s,
        per_place,
        peak_device_bytes: records.iter().map(|r| r.peak_device_bytes).max().unwrap_or(0),
        adapter: String::new(),
        run: None,
        finished: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geo::GeoPoint;

    fn rec(err: Option<f64>, pdes: &[f64]) -> QueryRecord {
        let p = GeoPoint { e: 0.0, n: 0.0, lat: 0.0, lon: 0.0, alt: 0.0, map: None };
        QueryRecord {
            name: "q".into(),
            truth: Some(p),
            predicted: err.map(|_| p),
            error_m: err,
            pde_ranked: pdes.to_vec(),
            time_s: 1.0,
            peak_device_bytes: 42,
            ..Default::default()
        }
    }

    #[test]
    fn summary_counts_failures_at_1000m() {
        let r = vec![rec(Some(2.0), &[0.1]), rec(Some(8.0), &[0.9, 0.3]), rec(None, &[0.9]), rec(Some(30.0), &[0.7, 0.8, 0.9, 0.2])];
        let s = summarize(&r, 4, &EvalParams { acc_radii_m: vec![1.0, 2.5, 10.0] });
        assert_eq!(s.n_queries, 4);
        assert!(s.complete);
        assert_eq!(s.acc_at.len(), 3);
        assert_eq!((s.acc_at["1"], s.acc_at["2.5"], s.acc_at["10"]), (0.0, 25.0, 50.0));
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

    #[test]
    fn unreadable_queries_count_as_failures() {
        // A query whose metadata did not parse has no truth; it is still one of the queries
        // asked for, charged 1000 m like any failure, not dropped from the denominators.
        let bad = QueryRecord { name: "#1".into(), error: Some("lat: missing".into()), ..Default::default() };
        let r = vec![rec(Some(2.0), &[0.1]), bad];
        let s = summarize(&r, 3, &EvalParams::default());
        assert_eq!((s.n_queries, s.n_expected, s.complete, s.failures), (2, 3, false, 1));
        // A record without a reason (written before reasons were recorded) with an error.
        assert_eq!(s.failures_by_reason, BTreeMap::from([("other".to_string(), 1)]));
        assert_eq!(s.acc_at_5, 50.0);
        assert_eq!(s.recall_at["1"], 50.0);
        assert!((s.mean_error_m - 501.0).abs() < 1e-9);
    }

    #[test]
    fn failures_are_counted_by_reason() {
        use crate::eval::FailureReason as F;
        let fail = |reason: Option<F>, error: bool| QueryRecord { failure_reason: reason, error: error.then(|| "x".to_string()), ..rec(None, &[0.9]) };
        let r = vec![
            rec(Some(2.0), &[0.1]),
            fail(Some(F::NoValidPose), true),
            fail(Some(F::ImageUnreadable), true),
            fail(Some(F::NoValidPose), true),
            fail(None, false),
        ];
        let s = summarize(&r, 5, &EvalParams::default());
        let want = BTreeMap::from([("image_unreadable".to_string(), 1), ("no_estimate".to_string(), 1), ("no_valid_pose".to_string(), 2)]);
        assert_eq!(s.failures_by_reason, want);
        assert_eq!(s.failures_by_reason.values().sum::<usize>(), s.failures);
        // A position, even with a stray reason, is not a failure.
        assert_eq!(fail(Some(F::Gpu), false).reason(), Some(F::Gpu));
        assert_eq!(QueryRecord { failure_reason: Some(F::Gpu), ..rec(Some(1.0), &[]) }.reason(), None);
        // The names are summary.json's: stable snake case.
        assert_eq!(serde_json::to_string(&F::NoDsmHeight).unwrap(), "\"no_dsm_height\"");
        assert_eq!(F::NoDsmHeight.as_str(), "no_dsm_height");
        assert_eq!(serde_json::to_string(&F::FeaturelessFrame).unwrap(), "\"featureless_frame\"");
        assert_eq!(F::FeaturelessFrame.as_str(), "featureless_frame");
    }

    #[test]
    fn the_summary_does_not_depend_on_record_order() {
        let mut r: Vec<QueryRecord> = (0..9).map(|i| rec(Some(0.1 + i as f64 * 1.37), &[0.2])).collect();
        for (i, x) in r.iter_mut().enumerate() {
            x.yaw_error_deg = Some(i as f64 * 0.3 - 1.0);
            x.time_s = 0.1 * i as f64 + 0.03;
        }
        let a = summarize(&r, 9, &EvalParams::default());
        r.reverse();
        r.swap(1, 5);
        let b = summarize(&r, 9, &EvalParams::default());
        assert_eq!(a, b);
        let y = a.yaw_error_deg.unwrap();
        assert_eq!((y.n, y.max_abs), (9, 1.4));
        assert!(a.pitch_error_deg.is_none());
    }
}
