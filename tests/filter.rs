//! C-SATSF stages and the robust homography on synthetic matches with injected outliers.

mod common;

use scc_loc::geometry::{estimate_homography_points, HomographyError, HomographyParams};
use scc_loc::util::rng::Rng;

/// A mild perspective homography (query 640×512 → map), like a tilted camera over flat ground.
fn true_h() -> [[f64; 3]; 3] {
    [[0.9, -0.25, 40.0], [0.22, 0.95, 25.0], [1.5e-4, -1.0e-4, 1.0]]
}

fn apply(h: &[[f64; 3]; 3], p: [f64; 2]) -> [f64; 2] {
    let w = h[2][0] * p[0] + h[2][1] * p[1] + h[2][2];
    [
        (h[0][0] * p[0] + h[0][1] * p[1] + h[0][2]) / w,
        (h[1][0] * p[0] + h[1][1] * p[1] + h[1][2]) / w,
    ]
}

/// `n` pairs, a share `outlier_ratio` of them with the map side uniform over the map.
fn pairs(rng: &mut Rng, n: usize, outlier_ratio: f64, noise: f64) -> (Vec<[f64; 2]>, Vec<[f64; 2]>, Vec<bool>) {
    let h = true_h();
    let (mut s, mut d, mut truth) = (vec![], vec![], vec![]);
    for _ in 0..n {
        let q = [rng.uniform(0.0, 640.0), rng.uniform(0.0, 512.0)];
        let out = rng.next_f64() < outlier_ratio;
        let m = if out {
            [rng.uniform(0.0, 800.0), rng.uniform(0.0, 700.0)]
        } else {
            let m = apply(&h, q);
            [m[0] + noise * rng.normal(), m[1] + noise * rng.normal()]
        };
        s.push(q);
        d.push(m);
        truth.push(!out);
    }
    (s, d, truth)
}

#[test]
fn homography_recovers_truth_under_outliers() {
    let mut rng = common::rng("homography_recovers_truth_under_outliers");
    for &ratio in &[0.3, 0.5, 0.8] {
        let (s, d, truth) = pairs(&mut rng, 1000, ratio, 0.5);
        let fit = estimate_homography_points(&s, &d, &HomographyParams::default()).expect("fit");
        // Transfer error of the estimate against the true model over the query image.
        let h = true_h();
        let mut worst: f64 = 0.0;
        for gy in 0..9 {
            for gx in 0..9 {
                let q = [gx as f64 * 80.0, gy as f64 * 64.0];
                let a = fit.homography.apply(q).unwrap();
                let b = apply(&h, q);
                worst = worst.max(((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt());
            }
        }
        let tp = fit.inliers.iter().zip(&truth).filter(|(a, b)| **a && **b).count();
        let recall = tp as f64 / truth.iter().filter(|&&b| b).count() as f64;
        let precision = tp as f64 / fit.num_inliers as f64;
        eprintln!("outliers {ratio}: worst transfer error {worst:.3} px, recall {recall:.3}, precision {precision:.3}, {} iterations", fit.iterations);
        assert!(worst < 0.5, "worst transfer error {worst} px");
        // 0.5 px noise, 3 px threshold: practically every inlier is inside (chi² 2 dof, 6σ).
        assert!(recall > 0.99, "recall {recall}");
        assert!(precision > 0.97, "precision {precision}");
    }
}

#[test]
fn homography_is_deterministic() {
    let mut rng = Rng::new(11);
    let (s, d, _) = pairs(&mut rng, 300, 0.5, 1.0);
    let p = HomographyParams { seed: 5, ..Default::default() };
    let a = estimate_homography_points(&s, &d, &p).unwrap();
    let b = estimate_homography_points(&s, &d, &p).unwrap();
    assert_eq!(a.homography, b.homography);
    assert_eq!(a.inliers, b.inliers);
}

#[test]
fn homography_degenerate_inputs_are_typed_errors() {
    let p = HomographyParams::default();
    let three = vec![[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]];
    assert!(matches!(
        estimate_homography_points(&three, &three, &p),
        Err(HomographyError::TooFewPoints { found: 3, .. })
    ));
    let line: Vec<[f64; 2]> = (0..50).map(|i| [i as f64, 2.0 * i as f64 + 1.0]).collect();
    let other: Vec<[f64; 2]> = (0..50).map(|i| [i as f64, (i * i) as f64]).collect();
    assert!(matches!(
        estimate_homography_points(&line, &other, &p),
        Err(HomographyError::Degenerate { side: "query", .. })
    ));
    let dup = vec![[5.0, 5.0]; 20];
    assert!(matches!(estimate_homography_points(&other[..20], &dup, &p), Err(HomographyError::Degenerate { side: "map", .. })));
    let mut nan = other.clone();
    nan[7][1] = f64::NAN;
    assert!(matches!(
        estimate_homography_points(&nan, &other, &p),
        Err(HomographyError::NonFinite { index: 7, side: "query", .. })
    ));
    assert!(matches!(
        estimate_homography_points(&other, &other[..10], &p),
        Err(HomographyError::LengthMismatch { .. })
    ));
    // All outliers: no model with the required support.
    let mut rng = Rng::new(3);
    let (s, d, _) = pairs(&mut rng, 400, 1.0, 0.0);
    assert!(matches!(estimate_homography_points(&s, &d, &p), Err(HomographyError::Ransac(_))));
}
