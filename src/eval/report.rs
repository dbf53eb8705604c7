//! Rows and files of `sccloc eval`: the results.csv row, the results.jsonl line and
//! trajectory.geojson; where they are written is [`super::store`].

use std::path::PathBuf;

use thiserror::Error;

use super::QueryRecord;

/// The pipeline's timed stages in the order they run (`Localizer::localize`'s `timed` names):
/// the CSV's fixed `t_<stage>` columns, fixed so rows can be appended as queries finish. A stage
/// not listed is in results.jsonl only.
pub const CSV_STAGES: [&str; 7] = ["search_area", "retrieval", "sgva", "matching", "csatsf", "pose", "cd_raps"];

/// Writing or reading an evaluation output failed.
#[derive(Debug, Error)]
pub enum ReportError {
    /// An output file could not be read or written.
    #[error("cannot access {path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A plot could not be written.
    #[error(transparent)]
    Plot(#[from] crate::viz::VizError),
    /// A whole-file write failed.
    #[error(transparent)]
    Write(#[from] crate::util::fs::WriteError),
    /// Serialisation failed.
    #[error("cannot serialise {what}: {message}")]
    Serialize {
        /// What was being written.
        what: &'static str,
        /// The cause.
        message: String,
    },
    /// A line of results.jsonl, or run.json or summary.json, does not parse.
    #[error("{path}: line {line}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line (1 for a whole-file JSON).
        line: usize,
        /// The parser's explanation.
        message: String,
    },
    /// A fresh run was pointed at a folder that already holds files.
    #[error("output folder {dir} is not empty (it holds {example}); pass --resume to continue the run there or --force to start it over")]
    NotEmpty {
        /// The folder.
        dir: PathBuf,
        /// One of its entries.
        example: String,
    },
    /// Records were made under another configuration, dataset or seed.
    #[error("{path} was recorded with run fingerprint {found}, this run's is {expected}: the configuration, overrides, seeds or dataset differ (compare the `run.spec` of {path} with this run's); use another --out, or --force to start over")]
    Fingerprint {
        /// The file holding the other fingerprint.
        path: PathBuf,
        /// Its fingerprint.
        found: String,
        /// This run's.
        expected: String,
    },
    /// `--resume` with another `--shard` than the folder's run.
    #[error("{dir} holds shard {found} of its run, this run is shard {expected}")]
    ShardMismatch {
        /// The folder.
        dir: PathBuf,
        /// Its shard (`I/N`, or `none`).
        found: String,
        /// This run's.
        expected: String,
    },
    /// A folder has results.jsonl but no run.json to say what produced them.
    #[error("{dir} has no run.json: it is not the output of `sccloc eval` (or it was written by an older version); use another --out or --force")]
    MissingRun {
        /// The folder.
        dir: PathBuf,
    },
    /// Two records of one query name.
    #[error("query {name} has two records: in {first} and in {second}")]
    Duplicate {
        /// The query name.
        name: String,
        /// Where the first is.
        first: PathBuf,
        /// Where the second is.
        second: PathBuf,
    },
    /// A shard could not be merged.
    #[error("cannot merge {dir}: {message}")]
    Merge {
        /// The shard's folder.
        dir: PathBuf,
        /// Why.
        message: String,
    },
}

fn opt(v: Option<f64>) -> String {
    v.map(|x| format!("{x:.6}")).unwrap_or_default()
}

fn csv_escape(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// The results.csv header line (no newline).
pub fn csv_header() -> String {
    let mut header: Vec<String> = [
        "name",
        "pred_e",
        "pred_n",
        "pred_lat",
        "pred_lon",
        "pred_alt",
        "true_e",
        "true_n",
        "true_lat",
        "true_lon",
        "true_alt",
        "error_m",
        "retrieval_hit_at_5",
        "best_pde",
        "selected_rank",
        "reliability",
        "yaw_deg",
        "pitch_deg",
        "yaw_error_deg",
        "pitch_error_deg",
        "alt_error_m",
        "time_s",
        "map_epsg",
        "pred_map_x",
        "pred_map_y",
    ]
    .into_iter()
    .map(String::from)
    .collect();
    header.extend(CSV_STAGES.iter().map(|s| format!("t_{s}")));
    header.push("error".into());
    header.join(",")
}

/// One results.csv row (no newline), the columns of [`csv_header`].
pub fn csv_row(r: &QueryRecord) -> String {
    let p = r.predicted;
    let t = r.truth;
    let mut row = vec![
        csv_escape(&r.name),
        opt(p.map(|p| p.e)),
        opt(p.map(|p| p.n)),
        opt(p.map(|p| p.lat)),
        opt(p.map(|p| p.lon)),
        opt(p.map(|p| p.alt)),
        opt(t.map(|p| p.e)),
        opt(t.map(|p| p.n)),
        opt(t.map(|p| p.lat)),
        opt(t.map(|p| p.lon)),
        opt(t.map(|p| p.alt)),
        opt(r.error_m),
        r.retrieval_hit(5).to_string(),
        opt(r.best_pde()),
        r.selected_rank.map(|k| k.to_string()).unwrap_or_default(),
        opt(r.reliability),
        opt(r.yaw_deg),
        opt(r.pitch_deg),
        opt(r.yaw_error_deg),
        opt(r.pitch_error_deg),
        opt(r.alt_error_m),
        format!("{:.6}", r.time_s),
        // The map's own CRS (its grid), for maps not on UTM; empty in records without it.
        p.and_then(|p| p.map).or(t.and_then(|t| t.map)).map(|m| m.epsg.to_string()).unwrap_or_default(),
        opt(p.and_then(|p| p.map).map(|m| m.x)),
        opt(p.and_then(|p| p.map).map(|m| m.y)),
    ];
    row.extend(CSV_STAGES.iter().map(|s| opt(r.stage_time_s.get(*s).copied())));
    row.push(csv_escape(r.error.as_deref().unwrap_or("")));
    row.join(",")
}

/// One results.jsonl line (no newline): the record, its retrieval hit at 5 and best PDE, and
/// the fingerprint of the run that made it.
pub fn jsonl_line(r: &QueryRecord, fingerprint: &str) -> Result<String, ReportError> {
    let mut v = serde_json::to_value(r).map_err(|e| ReportError::Serialize { what: "record", message: e.to_string() })?;
    v["retrieval_hit"] = serde_json::Value::Bool(r.retrieval_hit(5));
    v["best_pde"] = serde_json::json!(r.best_pde());
    v["fingerprint"] = serde_json::Value::String(fingerprint.to_string());
    Ok(v.to_string())
}

/// trajectory.geojson: points for predicted and true positions, and one line each.
pub fn trajectory_geojson(records: &[QueryRecord]) -> serde_json::Value {
    let mut features = Vec::new();
    let mut pred_line = Vec::new();
    let mut true_line = Vec::new();
    for r in records {
        if let Some(p) = r.predicted {
            pred_line.push(serde_json::json!([p.lon, p.lat]));
            features.push(serde_json::json!({
                "type": "Feature",
                "geometry": {"type": "Point", "coordinates": [p.lon, p.lat, p.alt]},
                "properties": {"name": r.name, "kind": "predicted", "error_m": r.error_m, "reliability": r.reliability}
            }));
        }
        if let Some(t) = r.truth {
            true_line.push(serde_json::json!([t.lon, t.lat]));
            features.push(serde_json::json!({
                "type": "Feature",
                "geometry": {"type": "Point", "coordinates": [t.lon, t.lat, t.alt]},
                "properties": {"name": r.name, "kind": "truth"}
            }));
        }
    }
    for (kind, line) in [("predicted", pred_line), ("truth", true_line)] {
        if line.len() >= 2 {
            features.push(serde_json::json!({
                "type": "Feature",
                "geometry": {"type": "LineString", "coordinates": line},
                "properties": {"kind": format!("{kind} trajectory")}
            }));
        }
    }
    serde_json::json!({"type": "FeatureCollection", "features": features})
}
