//! Pose stage on synthetic scenes with known truth: DSM lifting, P3P-RANSAC, the constrained
//! refinement, the uncertainty and the hard gates.

mod common;

use scc_loc::geometry::synthetic::{scene, MatchKind, SceneParams};
use scc_loc::pose::{estimate_pose, lift_matches, Correspondence, ElevationModel, PoseError, PoseParams};

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

fn lifted(p: &SceneParams) -> (scc_loc::geometry::synthetic::Scene, Vec<Correspondence>, Vec<MatchKind>) {
    let s = scene(p);
    let l = lift_matches(&s.matches, 1.0, |px| px, &s.dsm);
    let kinds = l.source.iter().map(|&i| s.kinds[i]).collect();
    (s, l.correspondences, kinds)
}

#[test]
fn lifting_is_bilinear_and_masks_nodata() {
    let s = scene(&SceneParams { n_matches: 50, ..Default::default() });
    // Cell centres reproduce the stored heights; half-way points their mean.
    let d = &s.dsm;
    let h = |r: usize, c: usize| d.heights[r * d.width + c] as f64;
    let px_of_cell = |r: f64, c: f64| [(c + 0.5) * d.dsm_res / d.map_res, (r + 0.5) * d.dsm_res / d.map_res];
    let w = d.world_at(px_of_cell(10.0, 20.0)).unwrap();
    assert!((w[2] - h(10, 20)).abs() < 1e-9);
    let w = d.world_at(px_of_cell(10.5, 20.0)).unwrap();
    assert!((w[2] - 0.5 * (h(10, 20) + h(11, 20))).abs() < 1e-9);
    // Georeference: E = X0 + x·res, N = Y0 − y·res.
    let w = d.world_at([100.0, 60.0]).unwrap();
    assert!((w[0] - (d.x0 + 50.0)).abs() < 1e-9 && (w[1] - (d.y0 - 30.0)).abs() < 1e-9);
    // Outside and no-data.
    assert!(d.world_at([-5.0, 10.0]).is_none());
    assert!(d.world_at([1e9, 10.0]).is_none());
    let mut holey = d.clone();
    holey.heights[10 * d.width + 20] = f32::NAN;
    assert!(holey.world_at(px_of_cell(10.2, 20.3)).is_none());
    let l = lift_matches(&s.matches, 1.0, |px| px, &holey);
    assert!(l.correspondences.len() <= s.matches.len());
    assert!(l.correspondences.iter().all(|c| c.world.iter().all(|v| v.is_finite())));
}

#[test]
fn noise_free_pose_within_a_centimetre() {
    let mut rng = common::rng("noise_free_pose_within_a_centimetre");
    for trial in 0..4 {
        let p = SceneParams {
            n_matches: 300,
            outlier_ratio: [0.3, 0.5, 0.7, 0.8][trial],
            noise_px: 0.0,
            pitch_deg: rng.uniform(-90.0, -65.0),
            yaw_deg: rng.uniform(-180.0, 180.0),
            seed: rng.next_u64(),
            ..Default::default()
        };
        let (s, corr, kinds) = lifted(&p);
        // An outlier that the true pose itself reprojects within the RANSAC threshold is a
        // consistent match no estimator can reject (its px-level error then moves the pose by
        // centimetres: about 3 % of seeds at 80 % outliers); keep only the rejectable ones.
        let params = PoseParams { seed: 3, ..Default::default() };
        let true_error = |c: &Correspondence| {
            let x = s.truth.transform(&nalgebra::Vector3::from(c.world));
            (s.k.fx * x.x / x.z + s.k.cx - c.query[0]).hypot(s.k.fy * x.y / x.z + s.k.cy - c.query[1])
        };
        let (corr, kinds): (Vec<Correspondence>, Vec<MatchKind>) = corr
            .into_iter()
            .zip(kinds)
            .filter(|(c, k)| *k == MatchKind::Inlier || true_error(c).is_nan() || true_error(c) > params.ransac_threshold_px)
            .unzip();
        let est = estimate_pose(&corr, &s.k, Some(p.pitch_deg), &params).expect("pose");
        let e = dist(est.centre, s.centre);
        let truth_inl = kinds.iter().filter(|&&k| k == MatchKind::Inlier).count();
        let tp = est.inliers.iter().zip(&kinds).filter(|(a, k)| **a && **k == MatchKind::Inlier).count();
        eprintln!(
            "outliers {:.1}, pitch {:.1}, yaw {:.1}: centre error {e:.2e} m, inliers {}/{} (true {truth_inl}), U {:.2e} m, E_err {:.2e} px",
            p.outlier_ratio,
            p.pitch_deg,
            p.yaw_deg,
            est.num_inliers,
            corr.len(),
            est.uncertainty_m,
            est.reprojection_error_px
        );
        assert!(e < 0.01, "centre error {e} m");
        assert!(tp == truth_inl, "found {tp} of {truth_inl} true inliers");
        let att = est.attitude;
        assert!((att.pitch - p.pitch_deg).abs() < 1e-3, "pitch {} vs {}", att.pitch, p.pitch_deg);
        let dyaw = (att.yaw - p.yaw_deg + 540.0).rem_euclid(360.0) - 180.0;
        assert!(dyaw.abs() < 1e-3, "yaw {} vs {}", att.yaw, p.yaw_deg);
        assert!(att.roll.abs() < 1e-3);
    }
}

#[test]
fn noisy_pose_and_uncertainty_are_consistent() {
    let mut rng = common::rng("noisy_pose_and_uncertainty_are_consistent");
    let mut errs = Vec::new();
    let mut uncs = Vec::new();
    for _ in 0..6 {
        let p = SceneParams {
            n_matches: 400,
            outlier_ratio: 0.5,
            noise_px: 1.0,
            pitch_deg: rng.uniform(-88.0, -70.0),
            yaw_deg: rng.uniform(-180.0, 180.0),
            seed: rng.next_u64(),
            ..Default::default()
        };
        let (s, corr, _) = lifted(&p);
        let est = estimate_pose(&corr, &s.k, Some(p.pitch_deg), &PoseParams::default()).expect("pose");
        let e = dist(est.centre, s.centre);
        eprintln!("noise 1 px: centre error {e:.3} m, U {:.3} m, E_err {:.3} px", est.uncertainty_m, est.reprojection_error_px);
        // 1 px noise at f = 800 px, ~150 m range, ~200 inliers: decimetres at most.
        assert!(e < 0.5, "centre error {e} m");
        // Mean residual norm of a 2D Gaussian with σ = 1 px is √(π/2) ≈ 1.25 px.
        assert!((0.9..1.6).contains(&est.reprojection_error_px), "E_err {}", est.reprojection_error_px);
        errs.push(e);
        uncs.push(est.uncertainty_m);
    }
    // U is a standard deviation of the same order as the errors it predicts.
    let rms_err = (errs.iter().map(|e| e * e).sum::<f64>() / errs.len() as f64).sqrt();
    let mean_u = uncs.iter().sum::<f64>() / uncs.len() as f64;
    eprintln!("rms error {rms_err:.3} m, mean U {mean_u:.3} m");
    assert!(mean_u > rms_err / 5.0 && mean_u < rms_err * 5.0, "U {mean_u} vs rms error {rms_err}");
}

#[test]
fn priors_hold_roll_and_pitch() {
    // Few, noisy, clustered correspondences leave the attitude weakly determined; the roll and
    // pitch priors keep it at the telemetry.
    let p = SceneParams { n_matches: 60, outlier_ratio: 0.2, noise_px: 3.0, pitch_deg: -85.0, seed: 77, ..Default::default() };
    let (s, corr, _) = lifted(&p);
    let with = estimate_pose(&corr, &s.k, Some(p.pitch_deg), &PoseParams::default()).unwrap();
    let without = estimate_pose(&corr, &s.k, Some(p.pitch_deg), &PoseParams { constrained_refinement: false, ..Default::default() }).unwrap();
    eprintln!(
        "with priors: pitch {:.3} roll {:.4} err {:.3} m; without: pitch {:.3} roll {:.4} err {:.3} m",
        with.attitude.pitch,
        with.attitude.roll,
        dist(with.centre, s.centre),
        without.attitude.pitch,
        without.attitude.roll,
        dist(without.centre, s.centre)
    );
    assert!((with.attitude.pitch - p.pitch_deg).abs() <= (without.attitude.pitch - p.pitch_deg).abs() + 1e-9);
    assert!(with.attitude.roll.abs() <= without.attitude.roll.abs() + 1e-9);
    // λ_roll = 1000 per unit of (R_wc e1)_z weighs 0.1° of roll like one 1.7 px residual, so
    // the prior pulls the roll in without clamping it: at least halved here.
    assert!(with.attitude.roll.abs() < 0.5 * without.attitude.roll.abs());
}

#[test]
fn degenerate_inputs_are_typed_errors() {
    let (s, corr, _) = lifted(&SceneParams { n_matches: 100, outlier_ratio: 0.0, ..Default::default() });
    let pp = PoseParams::default();
    assert!(matches!(estimate_pose(&corr[..3], &s.k, None, &pp), Err(PoseError::TooFewCorrespondences { found: 3, .. })));
    // Collinear world points.
    let line: Vec<Correspondence> =
        (0..30).map(|i| Correspondence { query: [10.0 + i as f64, 20.0 + 3.0 * i as f64], world: [500000.0 + i as f64, 3e6 + 2.0 * i as f64, 50.0] }).collect();
    assert!(matches!(estimate_pose(&line, &s.k, None, &pp), Err(PoseError::Degenerate { .. })));
    // Duplicates: one correspondence repeated.
    let dup = vec![corr[0]; 20];
    assert!(matches!(estimate_pose(&dup, &s.k, None, &pp), Err(PoseError::Degenerate { .. })));
    // NaN.
    let mut nan = corr.clone();
    nan[5].world[2] = f64::NAN;
    assert!(matches!(estimate_pose(&nan, &s.k, None, &pp), Err(PoseError::NonFinite { index: 5, .. })));
    // Bad intrinsics.
    let mut k = s.k;
    k.fx = 0.0;
    assert!(matches!(estimate_pose(&corr, &k, None, &pp), Err(PoseError::InvalidIntrinsics { field: "fx", .. })));
    // All outliers: no pose passes the gates.
    let (s2, out, _) = lifted(&SceneParams { n_matches: 200, outlier_ratio: 1.0, seed: 9, ..Default::default() });
    match estimate_pose(&out, &s2.k, Some(-80.0), &pp) {
        Err(PoseError::Ransac(_)) | Err(PoseError::TooFewInliers { .. }) => {}
        Err(e) => panic!("unexpected error {e}"),
        Ok(e) => {
            // A chance hypothesis may collect a handful of inliers; it must then be far off and
            // small, which CD-RAPS scores down. Here require it to be a tiny set.
            assert!(e.num_inliers < 12, "all-outlier input gave {} inliers", e.num_inliers);
        }
    }
}

#[test]
fn full_candidate_csatsf_then_pose() {
    // One candidate end to end on the 3D scene: 3000 matches (50 % outliers, 10 % repetitive
    // decoys, 1 px noise) → C-SATSF → DSM lifting → PnP + refinement.
    use scc_loc::filter::{csatsf, CsatsfParams, SigmaMap, TextureMaps};
    let mut rng = common::rng("full_candidate_csatsf_then_pose");
    let p = SceneParams {
        n_matches: 3000,
        outlier_ratio: 0.5,
        decoy_ratio: 0.1,
        noise_px: 1.0,
        pitch_deg: rng.uniform(-90.0, -75.0),
        yaw_deg: rng.uniform(-180.0, 180.0),
        seed: rng.next_u64(),
        ..Default::default()
    };
    let s = scene(&p);
    let q = SigmaMap::new(640, 512, (0..640 * 512).map(|_| rng.uniform_f32(0.4, 1.0)).collect()).unwrap();
    let side = (scc_loc::geometry::synthetic::SCENE_SIDE_M / scc_loc::geometry::synthetic::SCENE_MAP_RES) as usize;
    let m = SigmaMap::new(side, side, (0..side * side).map(|_| rng.uniform_f32(0.4, 1.0)).collect()).unwrap();
    let out = csatsf(&s.matches, [640, 512], Some(&TextureMaps { query: &q, map: &m }), &CsatsfParams::default()).unwrap();
    let l = lift_matches(&out.matches, 1.0, |px| px, &s.dsm);
    let est = estimate_pose(&l.correspondences, &s.k, Some(p.pitch_deg), &PoseParams::default()).expect("pose");
    let e = dist(est.centre, s.centre);
    eprintln!(
        "{:?}; pose from {} correspondences, {} inliers: centre error {e:.3} m, U {:.3} m",
        out.counts,
        l.correspondences.len(),
        est.num_inliers,
        est.uncertainty_m
    );
    assert!(e < 1.0, "centre error {e} m");
}
