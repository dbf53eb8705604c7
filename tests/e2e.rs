//! End to end: the shipped demo scene (simulated from a real cross-modal pair, heading ±8°,
//! pitch ±2°, height ±5 m telemetry errors) through the weight-free pipeline and the
//! evaluation protocol, asserting the accuracy it reaches.

#[path = "common/mod.rs"]
mod common;

use std::path::PathBuf;

use scc_loc::pipeline::{Localizer, LocalizerConfig};

/// `sccloc eval` on the shipped demo scene with `extra` arguments, into a fresh temporary folder
/// named after `tag`; the folder and the exit status.
fn eval_demo(tag: &str, extra: &[&str]) -> (PathBuf, std::process::ExitStatus) {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("demo/scene");
    let out = std::env::temp_dir().join(format!("{tag}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_sccloc"))
        .args(["eval", "--root"])
        .arg(&root)
        .args(["--region", "demo"])
        .args(extra)
        .arg("--out")
        .arg(&out)
        .status()
        .expect("run sccloc eval");
    // Exit 1: the run is complete and some query has no position (its record says why).
    assert!(matches!(status.code(), Some(0 | 1)), "sccloc eval failed: {status}");
    (out, status)
}

#[test]
fn demo_scene_localizes_within_metres() {
    // Through the binary users run: `sccloc eval` on the shipped scene, then its files.
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("demo/scene");
    let (out, status) = eval_demo("sccloc_e2e", &[]);
    for f in ["results.csv", "results.jsonl", "summary.json", "trajectory.geojson", "run.json"] {
        assert!(out.join(f).is_file(), "missing {f}");
    }
    let s: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    eprintln!("{}", serde_json::to_string_pretty(&s).unwrap());
    // The keys issue 7 lists, then completeness, Acc@R per radius, attitude and altitude errors
    // and the run's description (issue 23).
    let mut keys: Vec<&str> = s.as_object().unwrap().keys().map(|k| k.as_str()).collect();
    keys.sort();
    let mut want = vec![
        "n_queries",
        "failures",
        "failures_by_reason",
        "recall_at",
        "acc_at_5",
        "acc_at_10",
        "acc_at_20",
        "mean_error_m",
        "sd_error_m",
        "median_error_m",
        "time_per_query_s",
        "stage_time_s",
        "peak_device_bytes",
        "adapter",
        "n_expected",
        "complete",
        "acc_at",
        "yaw_error_deg",
        "pitch_error_deg",
        "alt_error_m",
        "run",
        "finished",
        "per_place",
    ];
    want.sort();
    assert_eq!(keys, want);
    let f = |k: &str| s[k].as_f64().unwrap();
    assert_eq!(s["n_queries"].as_u64(), Some(6));
    assert_eq!(s["complete"], true);
    assert_eq!(s["run"]["version"], env!("CARGO_PKG_VERSION"));
    assert_eq!(s["run"]["spec"]["region"], "demo");
    // Measured on this scene: Recall@5 100 %, Acc@5/10/20 83/100/100 %, median 1.70 m, every
    // query posed (SIM_0006, 0.66 m off, had no position while retrieval also searched scales
    // 0.9 and 1.1 and the query was matched at the winning one).
    assert!(s["failures"].as_u64().is_some_and(|n| n <= 1), "failures {}", s["failures"]);
    assert_eq!(status.success(), s["failures"].as_u64() == Some(0), "exit status {status} against {} failures", s["failures"]);
    assert!(s["recall_at"]["5"].as_f64().unwrap() >= 99.0, "Recall@5 {}", s["recall_at"]["5"]);
    assert!(f("acc_at_10") >= 80.0, "Acc@10 {}", f("acc_at_10"));
    assert!(f("median_error_m") <= 5.0, "median {}", f("median_error_m"));
    assert!(f("peak_device_bytes") > 0.0);
    // Every record carries its candidates and stage times.
    let jsonl = std::fs::read_to_string(out.join("results.jsonl")).unwrap();
    let rows: Vec<serde_json::Value> = jsonl.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(rows.len(), 6);
    for r in &rows {
        assert!(!r["candidates"].as_array().unwrap().is_empty(), "{}: no candidates", r["name"]);
        assert!(r["stage_time_s"].get("retrieval").is_some() && r["stage_time_s"].get("matching").is_some());
    }
    let csv = std::fs::read_to_string(out.join("results.csv")).unwrap();
    assert_eq!(csv.lines().count(), 7, "header + 6 rows");
    let geo: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("trajectory.geojson")).unwrap()).unwrap();
    assert_eq!(geo["type"], "FeatureCollection");
    // Every candidate that reached the pose stage carries its refined attitude and height.
    for r in &rows {
        for c in r["candidates"].as_array().unwrap().iter().filter(|c| !c["position"].is_null()) {
            assert_eq!(c["attitude_deg"].as_array().map(|a| a.len()), Some(3), "{}", r["name"]);
            assert!(c["height_above_ground_m"].as_f64().is_some_and(|h| h > 0.0), "{}", r["name"]);
        }
        assert!(r["telemetry"]["rel_height_m"].as_f64().is_some_and(|h| h > 0.0));
    }

    // `--retrieval-only` ranks the same tiles as the full run, with no position.
    let ro = out.join("retrieval_only");
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_sccloc"))
        .args(["eval", "--retrieval-only", "--quiet", "--root"])
        .arg(&root)
        .args(["--region", "demo", "--out"])
        .arg(&ro)
        .status()
        .expect("run sccloc eval --retrieval-only");
    assert!(status.success(), "sccloc eval --retrieval-only failed: {status}");
    let jsonl = std::fs::read_to_string(ro.join("results.jsonl")).unwrap();
    let only: Vec<serde_json::Value> = jsonl.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(only.len(), rows.len());
    for (a, b) in rows.iter().zip(&only) {
        assert_eq!(a["name"], b["name"]);
        assert_eq!(a["pde_ranked"], b["pde_ranked"], "{}: retrieval-only ranked other tiles", a["name"]);
        assert!(b["predicted"].is_null() && b["error"].is_null());
        let heading = |r: &serde_json::Value| r["candidates"].as_array().unwrap().iter().map(|c| c["heading_offset_deg"].as_f64()).collect::<Vec<_>>();
        assert_eq!(heading(a), heading(b));
    }
    let s: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(ro.join("summary.json")).unwrap()).unwrap();
    assert!(s["recall_at"]["5"].as_f64().unwrap() >= 99.0);
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn prior_off_the_map_is_a_clear_failure_not_a_panic() {
    let ctx = common::ctx();
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("demo/scene");
    let region = scc_loc::geo::region::Region::load(&root, "demo").unwrap();
    let q = scc_loc::geo::query::load_queries(&root, "test", "demo").unwrap().remove(0).unwrap();
    let image = scc_loc::imaging::load_image(&q.image_path).unwrap();
    let loc = Localizer::new(ctx, LocalizerConfig::default(), None).unwrap();
    let (e, n) = region.map_pixel_to_utm(-5000.0, -5000.0);
    let l = loc.localize(&region, &scc_loc::pipeline::QueryInput { name: "far".into(), image: image.clone(), meta: q.meta.clone(), prior: (e, n) }, false);
    assert!(l.position.is_none());
    let err = l.error.unwrap();
    assert!(err.contains("far") && err.contains("prior"), "{err}");
    let mut bad = q.meta.clone();
    bad.pitch = f64::NAN;
    let l = loc.localize(&region, &scc_loc::pipeline::QueryInput { name: "nan".into(), image, meta: bad, prior: (e, n) }, false);
    assert!(l.error.unwrap().contains("pitch"));
}

/// The demo evaluated with `sets` (`--set` overrides) still finds and localizes its frames:
/// Recall@5 ≥ 99 %, Acc@10 ≥ 80 %, median ≤ 5 m.
fn demo_still_localizes_with(tag: &str, sets: &[&str]) {
    let mut args = vec!["--quiet"];
    sets.iter().for_each(|s| args.extend(["--set", s]));
    let (out, _) = eval_demo(tag, &args);
    let set = sets.join(" ");
    let s: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert!(s["recall_at"]["5"].as_f64().unwrap() >= 99.0, "{set}: Recall@5 {}", s["recall_at"]["5"]);
    assert!(s["acc_at_10"].as_f64().unwrap() >= 80.0, "{set}: Acc@10 {}", s["acc_at_10"]);
    assert!(s["median_error_m"].as_f64().unwrap() <= 5.0, "{set}: median {}", s["median_error_m"]);
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn coarse_map_footprints_are_searched_on_an_enlarged_canvas() {
    // The demo's footprints span 111–143 canvas px; a least side of 160 px resamples the canvas
    // up by 1.1–1.4 (as a map coarser than its frames would be), so candidates found on the
    // finer canvas must map back to the canvas's own pixels to be matched at all. Measured:
    // Recall@5 100 %, Acc@5/10/20 100 %, median 1.69 m.
    demo_still_localizes_with("sccloc_e2e_coarse", &["retrieval.structural.min_footprint_px=160"]);
}

#[test]
fn scale_hypotheses_and_matching_at_their_scale_still_localize() {
    // The previous defaults: retrieval also searching scales 0.9 and 1.1, the query matched at
    // the winning candidate's. Measured: Recall@5 100 %, Acc@5/10/20 67/83/83 %, median 2.72 m
    // (SIM_0006 without a position).
    demo_still_localizes_with("sccloc_e2e_hyp_scale", &["retrieval.structural.scales=[0.9,1.0,1.1]", "matching.query_scale=retrieval"]);
}

#[test]
fn fine_map_footprints_are_searched_on_a_resampled_canvas() {
    // The demo's footprints span 121–143 canvas px; a cap of 64 px resamples the canvas by about
    // 0.5 (as a map twice finer than its frames need would be), so candidates found on the
    // coarser canvas must map back to the canvas's own pixels to be matched at all. Measured:
    // Recall@5 100 %, Acc@10 83 %, median 2.70 m, as at the full resolution.
    demo_still_localizes_with("sccloc_e2e_fine", &["retrieval.structural.max_footprint_px=64"]);
}
