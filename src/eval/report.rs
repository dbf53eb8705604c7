//! Files of `sccloc eval`: results.csv, results.jsonl, summary.json, trajectory.geojson.

use std::io::Write;
use std::path::{Path, PathBuf};

use thiserror::Error;

use super::{QueryRecord, Summary};

/// Writing an evaluation output failed.
#[derive(Debug, Error)]
pub enum ReportError {
    /// An output file could not be written.
    #[error("cannot write {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// Serialisation failed.
    #[error("cannot serialise {what}: {message}")]
    Serialize {
        /// What was being written.
        what: &'static str,
        /// The cause.
        message: String,
    },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ReportError + '_ {
    move |source| ReportError::Io { path: path.to_path_buf(), source }
}

fn opt(v: Option<f64>) -> String {
    v.map(|x| format!("{x:.6}")).unwrap_or_default()
}

fn csv_escape(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// Writes the four files into `dir` (created if needed). Each file is written whole or the
/// error names it; records already written stay on disk.
pub fn write_outputs(dir: &Path, records: &[QueryRecord], summary: &Summary) -> Result<(), ReportError> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    // results.csv
    let path = dir.join("results.csv");
    let mut f = std::io::BufWriter::new(std::fs::File::create(&path).map_err(io(&path))?);
    let stages: Vec<String> = summary.stage_time_s.keys().cloned().collect();
    let mut header = vec![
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
        "time_s",
    ]
    .into_iter()
    .map(String::from)
    .collect::<Vec<_>>();
    header.extend(stages.iter().map(|s| format!("t_{s}")));
    header.push("error".into());
    writeln!(f, "{}", header.join(",")).map_err(io(&path))?;
    for r in records {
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
            format!("{:.6}", r.time_s),
        ];
        row.extend(stages.iter().map(|s| opt(r.stage_time_s.get(s).copied())));
        row.push(csv_escape(r.error.as_deref().unwrap_or("")));
        writeln!(f, "{}", row.join(",")).map_err(io(&path))?;
    }
    f.flush().map_err(io(&path))?;
    // results.jsonl
    let path = dir.join("results.jsonl");
    let mut f = std::io::BufWriter::new(std::fs::File::create(&path).map_err(io(&path))?);
    for r in records {
        let mut v = serde_json::to_value(r).map_err(|e| ReportError::Serialize { what: "record", message: e.to_string() })?;
        v["retrieval_hit"] = serde_json::Value::Bool(r.retrieval_hit(5));
        v["best_pde"] = serde_json::json!(r.best_pde());
        writeln!(f, "{v}").map_err(io(&path))?;
    }
    f.flush().map_err(io(&path))?;
    // summary.json
    let path = dir.join("summary.json");
    let s = serde_json::to_string_pretty(summary).map_err(|e| ReportError::Serialize { what: "summary", message: e.to_string() })?;
    std::fs::write(&path, s).map_err(io(&path))?;
    // trajectory.geojson: points for predicted and true positions, and one line each.
    let path = dir.join("trajectory.geojson");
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
    let gj = serde_json::json!({"type": "FeatureCollection", "features": features});
    std::fs::write(&path, gj.to_string()).map_err(io(&path))?;
    Ok(())
}
