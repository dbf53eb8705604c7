//! Weight-free retrieval on synthetic cross-modal queries: a depth-rendering pair of the mmim
//! database (Jiang et al. 2021) with heading ±10°, pitch ±3° and height ±5 % prior errors.

#[path = "common/mod.rs"]
mod common;

use scc_loc::imaging::GrayImage;
use scc_loc::matching::mmim;
use scc_loc::retrieval::structural::{describe_canvas, retrieve, upload_standardised, StructuralRetrievalParams};
use scc_loc::retrieval::synthetic::{make_query, PriorErrors};

/// Queries per run. Over 297 queries (seeds 8000–8099) the truth was retrieval's first candidate
/// on 282 (95 %) and its second on the other 15, so one query per run with a top-1 assertion
/// failed about 1 run in 20; three queries of which at least one is top-1 fails about 1 in 8000.
const QUERIES: usize = 3;

#[test]
fn cross_modal_query_is_found_under_heading_and_scale_errors() {
    let ctx = common::ctx();
    let mut r = common::rng("retrieval");
    let pair = mmim::read_pair(&common::mmim_pair("DepthOptical/DO4"), "DepthOptical").unwrap();
    let f = GrayImage::load(&pair.fixed).unwrap();
    let m = GrayImage::load(&pair.moving).unwrap();
    let h = mmim::from_gt_convention(&pair.gt.homography_moving_to_fixed);
    let p = StructuralRetrievalParams::default();
    let (fg, fv) = upload_standardised(ctx, "fixed", f.w, f.h, &f.data, None).unwrap();
    let desc = describe_canvas(ctx, &fg, &fv, &p).unwrap();
    let mut top1 = 0;
    for k in 0..QUERIES {
        let q = make_query(&m, [f.w, f.h], &h, 160, &PriorErrors::default(), &mut r).expect("a query footprint inside the pair");
        let (qg, _) = upload_standardised(ctx, "query", q.image.w, q.image.h, &q.image.data, None).unwrap();
        // The synthetic query is already at the map's (prior) GSD: scale 1.
        let res = retrieve(ctx, &desc, &qg, None, 1.0, q.image.w as f64, 5, &p).unwrap();
        let d: Vec<f64> = res.candidates.iter().map(|c| (c.centre[0] - q.truth[0] as f64).hypot(c.centre[1] - q.truth[1] as f64)).collect();
        eprintln!(
            "query {k}: heading error {:+.1}°, scale {:.3}: candidates {:?}, distances {d:?}",
            q.heading_error_deg,
            q.scale_error,
            res.candidates.iter().map(|c| (c.centre, c.score, c.heading_offset_deg, c.scale)).collect::<Vec<_>>()
        );
        assert!(!res.candidates.is_empty() && res.candidates.len() <= 5);
        assert_eq!(res.heat.len(), res.cells_w * res.cells_h);
        for c in &res.candidates {
            assert_eq!(c.heatmap.len(), c.heat_w * c.heat_h);
        }
        // 20 m at 0.5 m/px: the truth must be among the Top-5 (the paper's N), and that
        // candidate's heading within one grid step of the prior's error.
        let hit = d.iter().position(|&x| x <= 40.0);
        let hit = hit.unwrap_or_else(|| panic!("query {k}: no candidate within 40 px of the truth: {d:?}"));
        let c = &res.candidates[hit];
        assert!((c.heading_offset_deg - q.heading_error_deg as f64).abs() <= 7.5, "query {k}: heading {c:?} vs error {}", q.heading_error_deg);
        top1 += usize::from(hit == 0);
    }
    // A ranking that never puts the truth first would pass the Top-5 check above.
    assert!(top1 >= 1, "truth ranked first on none of {QUERIES} queries");
}

#[test]
fn non_finite_size_exponent_is_a_clear_error() {
    let ctx = common::ctx();
    let mut r = common::rng("retrieval size exponent");
    let (w, h) = (64, 48);
    let canvas: Vec<f32> = (0..w * h).map(|_| r.uniform(0.0, 1.0) as f32).collect();
    let query: Vec<f32> = (0..24 * 16).map(|_| r.uniform(0.0, 1.0) as f32).collect();
    let mut p = StructuralRetrievalParams::default();
    let (fg, fv) = upload_standardised(ctx, "fixed", w, h, &canvas, None).unwrap();
    let desc = describe_canvas(ctx, &fg, &fv, &p).unwrap();
    let (qg, _) = upload_standardised(ctx, "query", 24, 16, &query, None).unwrap();
    p.size_exponent = f64::NAN;
    let e = retrieve(ctx, &desc, &qg, None, 1.0, 24.0, 5, &p).unwrap_err().to_string();
    assert!(e.contains("size_exponent") && e.contains("NaN"), "{e}");
}
