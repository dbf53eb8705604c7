//! CD-RAPS reliability scoring, consensus and selection.

mod common;

use scc_loc::geometry::synthetic::{scene, SceneParams};
use scc_loc::pose::{estimate_pose, lift_matches, Attitude, CameraPose, PoseError, PoseEstimate, PoseParams};
use scc_loc::select::{cd_raps, most_inliers, reliability_scores, select, Candidate, CdRapsParams};

/// A candidate with the given cues at (E, N).
fn cand(tile: usize, e: f64, n: f64, a_ret: f64, n_in: usize, e_err: f64, u: f64) -> Candidate {
    let pose = CameraPose { r: nalgebra::Matrix3::identity(), t: nalgebra::Vector3::zeros() };
    Candidate {
        tile,
        retrieval_score: a_ret,
        outcome: Ok(PoseEstimate {
            pose,
            origin: [0.0; 3],
            centre: [e, n, 150.0],
            attitude: Attitude { yaw: 0.0, pitch: -90.0, roll: 0.0 },
            inliers: vec![true; n_in],
            num_inliers: n_in,
            reprojection_error_px: e_err,
            uncertainty_m: u,
            centre_covariance: [[0.0; 3]; 3],
            pitch_sigma_deg: None,
            yaw_sigma_deg: None,
            pixel_noise_px: 1.0,
            inlier_ground_elevation_m: 0.0,
            cost: 0.0,
            iterations: 1,
        }),
    }
}

#[test]
fn consensus_beats_an_isolated_decoy_with_more_inliers() {
    // Three mutually consistent candidates near (1000, 2000) and one decoy 300 m away with the
    // most inliers and the best retrieval score, whose base reliability is the highest.
    let cands = vec![
        cand(0, 300_000.0 + 1300.0, 2000.0, 0.80, 400, 1.13, 0.48), // decoy
        cand(1, 300_000.0 + 1000.0, 2000.0, 0.75, 150, 1.10, 0.45),
        cand(2, 300_000.0 + 1004.0, 2003.0, 0.70, 130, 1.12, 0.46),
        cand(3, 300_000.0 + 998.0, 1996.0, 0.60, 100, 1.30, 0.60),
        Candidate { tile: 4, retrieval_score: 0.9, outcome: Err(PoseError::TooFewInliers { needed: 5, found: 2 }) },
    ];
    let p = CdRapsParams::default();
    let scores = reliability_scores(&cands, &p);
    let base: Vec<f64> = scores.iter().map(|s| s.base.unwrap_or(-1.0)).collect();
    eprintln!("base {base:?}");
    eprintln!("total {:?}", scores.iter().map(|s| s.total).collect::<Vec<_>>());
    // The decoy has the best base score of the valid candidates, the most inliers ...
    let best_base = (0..4).max_by(|&a, &b| base[a].total_cmp(&base[b])).unwrap();
    assert_eq!(best_base, 0, "the decoy should lead on base reliability");
    assert_eq!(most_inliers(&cands).unwrap().best, 0);
    // ... and no voters, while the cluster members vote for each other.
    assert_eq!(scores[0].voters, 0);
    // Candidate 3 (the worst on every cue, R_base 0 < τ) gets votes but casts none.
    assert!(scores[1].voters == 1 && scores[2].voters == 1 && scores[3].voters == 2);
    // The failed candidate is not scored.
    assert!(scores[4].base.is_none() && scores[4].total.is_none());
    let sel = cd_raps(&cands, &p).unwrap();
    assert!((1..=3).contains(&sel.best), "CD-RAPS chose {}", sel.best);
    assert_eq!(sel.position, cands[sel.best].position().unwrap());
    // The switch.
    assert_eq!(select(&cands, &CdRapsParams { enabled: false, ..p }).unwrap().best, 0);
}

#[test]
fn scoring_formula_and_edge_cases() {
    let p = CdRapsParams::default();
    // Two valid candidates 10 m apart: normalised cues are 0/1, errors inverted.
    let cands = vec![cand(0, 0.0, 0.0, 0.5, 10, 2.0, 1.0), cand(1, 10.0, 0.0, 0.7, 20, 1.0, 2.0)];
    let s = reliability_scores(&cands, &p);
    assert_eq!(s[0].normalised.unwrap(), [0.0, 0.0, 0.0, 1.0]);
    assert_eq!(s[1].normalised.unwrap(), [1.0, 1.0, 1.0, 0.0]);
    let (b0, b1) = (0.35, 0.1 + 0.2 + 0.35);
    assert!((s[0].base.unwrap() - b0).abs() < 1e-12 && (s[1].base.unwrap() - b1).abs() < 1e-12);
    // Both ≥ τ, so each votes for the other with weight 1 − 10/20.
    assert!((s[0].consensus - b1 * 0.5).abs() < 1e-12);
    let t0 = b0 + (0.2 * b1 * 0.5f64).min(0.5 * b0);
    assert!((s[0].total.unwrap() - t0).abs() < 1e-12);
    // All equal: every cue scores 1, base 1, and the first candidate wins the tie.
    let eq = vec![cand(0, 0.0, 0.0, 0.5, 10, 1.0, 1.0), cand(1, 500.0, 0.0, 0.5, 10, 1.0, 1.0)];
    let s = reliability_scores(&eq, &p);
    assert_eq!(s[0].normalised.unwrap(), [1.0; 4]);
    assert_eq!(cd_raps(&eq, &p).unwrap().best, 0);
    // A voter below τ does not count; at most 5 voters.
    let many: Vec<Candidate> = (0..8).map(|i| cand(i, i as f64, 0.0, 0.5, 10 + i, 1.0, 1.0)).collect();
    let s = reliability_scores(&many, &p);
    assert!(s.iter().all(|x| x.voters <= 5));
    // None valid.
    let none = vec![Candidate { tile: 0, retrieval_score: 0.5, outcome: Err(PoseError::NonFiniteHessian) }];
    assert!(cd_raps(&none, &p).is_none() && most_inliers(&none).is_none());
    assert!(cd_raps(&[], &p).is_none());
    // Non-finite cues make a candidate invalid, not a panic.
    let nan = vec![cand(0, 0.0, 0.0, f64::NAN, 10, 1.0, 1.0), cand(1, 0.0, 0.0, 0.5, 10, 1.0, 1.0)];
    assert_eq!(cd_raps(&nan, &p).unwrap().best, 1);
}

#[test]
fn end_to_end_true_cluster_over_repetitive_decoy() {
    // Real pose estimates: three candidates of the true scene, and a decoy built from
    // repetitive structure only (all its matches one building period off), with more inliers.
    let mut rng = common::rng("end_to_end_true_cluster_over_repetitive_decoy");
    let base = SceneParams {
        n_matches: 150,
        outlier_ratio: 0.4,
        noise_px: 1.0,
        pitch_deg: -80.0,
        yaw_deg: rng.uniform(-180.0, 180.0),
        seed: rng.next_u64(),
        ..Default::default()
    };
    let mut cands = Vec::new();
    let mut truth = [0.0; 3];
    for t in 0..3 {
        let s = scene(&SceneParams { seed: base.seed, ..base });
        truth = s.centre;
        let mut m = s.matches.clone();
        // Each tile sees a different random subset.
        m.retain(|_| rng.next_f64() < 0.7);
        let l = lift_matches(&m, 1.0, |px| px, &s.dsm);
        let e = estimate_pose(&l.correspondences, &s.k, Some(base.pitch_deg), &PoseParams { seed: t, ..Default::default() });
        cands.push(Candidate { tile: t as usize, retrieval_score: 0.6, outcome: e });
    }
    let ds = scene(&SceneParams { n_matches: 400, outlier_ratio: 0.3, decoy_ratio: 0.7, noise_px: 2.5, seed: base.seed ^ 1, ..base });
    let l = lift_matches(&ds.matches, 1.0, |px| px, &ds.dsm);
    let e = estimate_pose(&l.correspondences, &ds.k, Some(base.pitch_deg), &PoseParams::default());
    cands.push(Candidate { tile: 3, retrieval_score: 0.62, outcome: e });
    for c in &cands {
        match &c.outcome {
            Ok(e) => eprintln!("tile {}: N_in {}, E_err {:.2}, U {:.3}, at {:.1?}", c.tile, e.num_inliers, e.reprojection_error_px, e.uncertainty_m, e.centre),
            Err(e) => eprintln!("tile {}: {e}", c.tile),
        }
    }
    let mi = most_inliers(&cands).unwrap();
    assert_eq!(mi.best, 3, "the decoy should have the most inliers");
    let sel = cd_raps(&cands, &CdRapsParams::default()).unwrap();
    let err = (sel.position[0] - truth[0]).hypot(sel.position[1] - truth[1]);
    eprintln!("CD-RAPS picks tile {} ({err:.2} m from truth); most-inliers picks the decoy", sel.best);
    assert!(sel.best < 3 && err < 1.0);
}
