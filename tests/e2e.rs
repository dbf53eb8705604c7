//! End to end: the shipped demo scene (simulated from a real cross-modal pair, heading ±8°,
//! pitch ±2°, height ±5 m telemetry errors) through the weight-free pipeline and the
//! evaluation protocol, asserting the accuracy it reaches.

#[path = "common/mod.rs"]
mod common;

use std::path::PathBuf;

use scc_loc::eval::run::{evaluate, EvalOptions};
use scc_loc::eval::summarize;
use scc_loc::pipeline::{Localizer, LocalizerConfig};

#[test]
fn demo_scene_localizes_within_metres() {
    let ctx = common::ctx();
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("demo/scene");
    let loc = Localizer::new(ctx, LocalizerConfig::default(), None).unwrap();
    ctx.alloc().reset_peak();
    let evs = evaluate(&loc, &root, "demo", "test", &EvalOptions::default(), |i, n, r| {
        eprintln!("[{}/{n}] {} error {:?} {:?}", i + 1, r.name, r.error_m, r.error);
    })
    .unwrap();
    let records: Vec<_> = evs.iter().map(|e| e.record.clone()).collect();
    let s = summarize(&records, ctx.alloc().peak_bytes(), &ctx.adapter_label());
    eprintln!("{}", serde_json::to_string_pretty(&s).unwrap());
    assert_eq!(s.n_queries, 6);
    // Measured on this scene: Recall@5 100 %, Acc@10 100 %, median 2.8 m, no failures.
    assert!(s.recall_at["5"] >= 99.0, "Recall@5 {}", s.recall_at["5"]);
    assert!(s.acc_at_10 >= 80.0, "Acc@10 {}", s.acc_at_10);
    assert!(s.median_error_m <= 5.0, "median {}", s.median_error_m);
    assert!(s.peak_device_bytes > 0);
    // Every record carries its candidates and stage times.
    for r in &records {
        assert!(!r.candidates.is_empty(), "{}: no candidates", r.name);
        assert!(r.stage_time_s.contains_key("retrieval") && r.stage_time_s.contains_key("matching"));
    }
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
