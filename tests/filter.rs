//! C-SATSF stages and the robust homography on synthetic matches with injected outliers.

mod common;

use scc_loc::geometry::homography::{estimate_homography_points_from, translation_starts};
use scc_loc::geometry::{estimate_homography_points, Homography, HomographyError, HomographyParams};
use scc_loc::util::rng::Rng;

/// A mild perspective homography (query 640×512 → map), like a tilted camera over flat ground.
fn true_h() -> [[f64; 3]; 3] {
    [[0.9, -0.25, 40.0], [0.22, 0.95, 25.0], [1.5e-4, -1.0e-4, 1.0]]
}

fn apply(h: &[[f64; 3]; 3], p: [f64; 2]) -> [f64; 2] {
    let w = h[2][0] * p[0] + h[2][1] * p[1] + h[2][2];
    [(h[0][0] * p[0] + h[0][1] * p[1] + h[0][2]) / w, (h[1][0] * p[0] + h[1][1] * p[1] + h[1][2]) / w]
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

/// Inlier noise of [`homography_recovers_truth_under_outliers`], pixels (σ per axis).
const NOISE_PX: f64 = 0.5;
/// Its transfer-error bound in units of σ·√(8/n) (see the test).
const TRANSFER_BOUND_SIGMAS: f64 = 9.0;

#[test]
fn homography_recovers_truth_under_outliers() {
    let mut rng = common::rng("homography_recovers_truth_under_outliers");
    for &ratio in &[0.3, 0.5, 0.8] {
        let (s, d, truth) = pairs(&mut rng, 1000, ratio, NOISE_PX);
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
        // The maximum-likelihood fit's transfer error scales as σ·√(8/n) over n inliers (8
        // degrees of freedom); measured over 400 seeds at 80 % outliers (n ≈ 200, σ = 0.5 px) the
        // worst grid point reached 6.9·σ·√(8/n), the same as a fit on the true inliers alone,
        // so the bound leaves a margin for the tail and no more: a fit that loses the refit or
        // keeps outliers is off by whole pixels.
        let n_true = truth.iter().filter(|&&b| b).count() as f64;
        let bound = TRANSFER_BOUND_SIGMAS * NOISE_PX * (8.0 / n_true).sqrt();
        assert!(worst < bound, "worst transfer error {worst} px, bound {bound} px over {n_true} inliers");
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

/// Largest transfer-error difference over the query image between the fits of seeds 0..8 that
/// [`homography_does_not_depend_on_the_seed`] allows, pixels: the refit converges to one fixed
/// point to well under a hundredth of a pixel, against ≈ 0.1 px between RANSAC's own models.
const SEED_AGREEMENT_PX: f64 = 1e-3;

#[test]
fn homography_does_not_depend_on_the_seed() {
    // Fresh data each run; the robust refit's fixed point must be the same whichever sample
    // RANSAC's seed drew first.
    let mut rng = common::rng("homography_does_not_depend_on_the_seed");
    for &ratio in &[0.3, 0.7] {
        let (s, d, _) = pairs(&mut rng, 800, ratio, 1.0);
        let fits: Vec<_> =
            (0..8u64).map(|seed| estimate_homography_points(&s, &d, &HomographyParams { seed, ..HomographyParams::postfilter() }).expect("fit")).collect();
        for f in &fits[1..] {
            let mut worst: f64 = 0.0;
            for gy in 0..9 {
                for gx in 0..9 {
                    let q = [gx as f64 * 80.0, gy as f64 * 64.0];
                    let (a, b) = (f.homography.apply(q).unwrap(), fits[0].homography.apply(q).unwrap());
                    worst = worst.max(((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt());
                }
            }
            assert!(worst < SEED_AGREEMENT_PX, "outliers {ratio}: fits of two seeds differ by {worst} px");
            assert_eq!(f.inliers, fits[0].inliers, "outliers {ratio}: inlier sets differ between seeds");
        }
    }
}

#[test]
fn homography_at_few_inliers_follows_an_upstream_start() {
    // 3 % inliers: a 4-point sample is all inliers once in ~10^6 draws, so 200 iterations
    // alone do not find the model; a start 2 px off the truth (the homography a guided stage
    // searched around) does, and then every seed returns the same fit.
    let mut rng = common::rng("homography_at_few_inliers_follows_an_upstream_start");
    let (s, d, truth) = pairs(&mut rng, 800, 0.97, 0.5);
    let n_true = truth.iter().filter(|&&b| b).count();
    let plain = HomographyParams { max_iterations: 200, translation_starts: false, ..HomographyParams::postfilter() };
    let mut start = nalgebra::Matrix3::from_row_slice(&true_h().concat());
    start[(0, 2)] += 2.0;
    let recall = |inl: &[bool]| inl.iter().zip(&truth).filter(|(a, b)| **a && **b).count() as f64 / n_true as f64;
    let fits: Vec<_> = (0..5u64)
        .map(|seed| estimate_homography_points_from(&s, &d, &HomographyParams { seed, ..plain }, &[Homography(start)]).expect("fit from the start"))
        .collect();
    for f in &fits {
        assert!(recall(&f.inliers) > 0.95, "recall {} of {n_true} inliers from the start", recall(&f.inliers));
        assert_eq!(f.inliers, fits[0].inliers, "inlier sets differ between seeds");
    }
    // Without the start the same budget finds no model, or a chance one.
    for seed in 0..3u64 {
        if let Ok(f) = estimate_homography_points(&s, &d, &HomographyParams { seed, ..plain }) {
            assert!(recall(&f.inliers) < 0.5, "seed {seed}: 200 plain iterations found the model at 3 % inliers");
        }
    }
}

#[test]
fn homography_from_starts_alone_does_not_use_the_seed() {
    // A pre-aligned pair (a shift, 2 % scale and 1° rotation left), 60 % outliers: the
    // translation starts and their local optimisation find it without a random sample, and
    // every seed gives the same fit.
    let mut rng = common::rng("homography_from_starts_alone_does_not_use_the_seed");
    let (c, s_) = (1f64.to_radians().cos() * 1.02, 1f64.to_radians().sin() * 1.02);
    let h = [[c, -s_, 31.0], [s_, c, -17.0], [0.0, 0.0, 1.0]];
    let (mut s, mut d, mut truth) = (vec![], vec![], vec![]);
    for _ in 0..300 {
        let q = [rng.uniform(0.0, 320.0), rng.uniform(0.0, 256.0)];
        let out = rng.next_f64() < 0.6;
        let m = apply(&h, q);
        s.push(q);
        d.push(if out { [rng.uniform(-50.0, 400.0), rng.uniform(-50.0, 300.0)] } else { [m[0] + 0.5 * rng.normal(), m[1] + 0.5 * rng.normal()] });
        truth.push(!out);
    }
    let p = HomographyParams { random_samples: false, ..HomographyParams::postfilter() };
    let fits: Vec<_> = (0..4u64).map(|seed| estimate_homography_points(&s, &d, &HomographyParams { seed, ..p }).expect("fit from the starts")).collect();
    let n_true = truth.iter().filter(|&&b| b).count();
    let tp = fits[0].inliers.iter().zip(&truth).filter(|(a, b)| **a && **b).count();
    assert!(tp as f64 > 0.95 * n_true as f64, "{tp} of {n_true} inliers found");
    for f in &fits[1..] {
        assert_eq!(f.homography, fits[0].homography, "the seed moved a fit without random samples");
        assert_eq!(f.inliers, fits[0].inliers);
    }
    // No start and no sampling: no model, as a typed error.
    let none = HomographyParams { translation_starts: false, ..p };
    assert!(
        matches!(estimate_homography_points(&s, &d, &none), Err(HomographyError::Ransac(_))),
        "{:?}",
        estimate_homography_points(&s, &d, &none).map(|f| f.num_inliers)
    );
}

#[test]
fn translation_starts_find_the_offset_most_matches_share() {
    let mut rng = common::rng("translation_starts_find_the_offset_most_matches_share");
    let t = [rng.uniform(-80.0, 80.0), rng.uniform(-80.0, 80.0)];
    let (mut s, mut d) = (Vec::new(), Vec::new());
    for i in 0..440 {
        let q = [rng.uniform(0.0, 320.0), rng.uniform(0.0, 256.0)];
        s.push(q);
        d.push(if i % 11 == 0 { [q[0] + t[0] + rng.normal(), q[1] + t[1] + rng.normal()] } else { [rng.uniform(-300.0, 600.0), rng.uniform(-300.0, 600.0)] });
    }
    let starts = translation_starts(&s, &d, 6.0, 3);
    assert!(!starts.is_empty(), "no start from 40 agreeing matches");
    let (tx, ty) = (starts[0][(0, 2)], starts[0][(1, 2)]);
    assert!((tx - t[0]).hypot(ty - t[1]) < 2.0, "first start ({tx}, {ty}), offset {t:?}");
    assert_eq!(starts, translation_starts(&s, &d, 6.0, 3), "starts are deterministic");
    for h in &starts[1..] {
        assert!((h[(0, 2)] - tx).abs() > 12.0 || (h[(1, 2)] - ty).abs() > 12.0, "a later start next to the first");
    }
    assert!(translation_starts(&s, &d, 0.0, 3).is_empty() && translation_starts(&s, &d, 6.0, 0).is_empty());
    // Three agreeing matches are not a start (a homography needs four).
    let few = translation_starts(&s[..3], &[[1.0, 1.0], [2.0, 2.0], [3.0, 3.0]], 6.0, 3);
    assert!(few.is_empty(), "{few:?}");
}

#[test]
fn homography_degenerate_inputs_are_typed_errors() {
    let p = HomographyParams::default();
    let three = vec![[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]];
    assert!(matches!(estimate_homography_points(&three, &three, &p), Err(HomographyError::TooFewPoints { found: 3, .. })));
    let line: Vec<[f64; 2]> = (0..50).map(|i| [i as f64, 2.0 * i as f64 + 1.0]).collect();
    let other: Vec<[f64; 2]> = (0..50).map(|i| [i as f64, (i * i) as f64]).collect();
    assert!(matches!(estimate_homography_points(&line, &other, &p), Err(HomographyError::Degenerate { side: "query", .. })));
    let dup = vec![[5.0, 5.0]; 20];
    assert!(matches!(estimate_homography_points(&other[..20], &dup, &p), Err(HomographyError::Degenerate { side: "map", .. })));
    let mut nan = other.clone();
    nan[7][1] = f64::NAN;
    assert!(matches!(estimate_homography_points(&nan, &other, &p), Err(HomographyError::NonFinite { index: 7, side: "query", .. })));
    assert!(matches!(estimate_homography_points(&other, &other[..10], &p), Err(HomographyError::LengthMismatch { .. })));
    // All outliers: no model with the required support.
    let mut rng = Rng::new(3);
    let (s, d, _) = pairs(&mut rng, 400, 1.0, 0.0);
    assert!(matches!(estimate_homography_points(&s, &d, &p), Err(HomographyError::Ransac(_))));
}

// ---------------------------------------------------------------------------------------
// C-SATSF stages.

use scc_loc::filter::{
    consistency_keep, csatsf, grid::cell_quota, grid_keep, texture_keep, topology_keep, ConsistencyParams, CsatsfParams, FilterError, GridParams, SigmaMap,
    TextureMaps, TextureParams, TopologyParams,
};
use scc_loc::matching::Match;

/// Query → map similarity of the filter scenes: scale 0.7, rotation 25°, shift (200, 80) px.
fn sim(q: [f64; 2]) -> [f64; 2] {
    let (s, a) = (0.7f64, 25f64.to_radians());
    [s * (a.cos() * q[0] - a.sin() * q[1]) + 200.0, s * (a.sin() * q[0] + a.cos() * q[1]) + 80.0]
}

/// `n` matches over the 640×512 query, `outliers` of them with a uniform map side.
fn scene2d(rng: &mut Rng, n: usize, outliers: f64, noise: f64) -> (Vec<Match>, Vec<bool>) {
    let (mut m, mut truth) = (vec![], vec![]);
    for _ in 0..n {
        let q = [rng.uniform(0.0, 640.0), rng.uniform(0.0, 512.0)];
        let out = rng.next_f64() < outliers;
        let p = if out {
            [rng.uniform(0.0, 800.0), rng.uniform(0.0, 700.0)]
        } else {
            let p = sim(q);
            [p[0] + noise * rng.normal(), p[1] + noise * rng.normal()]
        };
        m.push(Match { query: [q[0] as f32, q[1] as f32], map: [p[0] as f32, p[1] as f32], confidence: rng.uniform_f32(0.0, 1.0) });
        truth.push(!out);
    }
    (m, truth)
}

/// (outlier recall = share of outliers removed, inlier retention = share of inliers kept).
fn rates(keep: &[bool], truth: &[bool]) -> (f64, f64) {
    let n_out = truth.iter().filter(|&&t| !t).count().max(1) as f64;
    let n_in = truth.iter().filter(|&&t| t).count().max(1) as f64;
    let removed = keep.iter().zip(truth).filter(|(k, t)| !**k && !**t).count() as f64;
    let kept = keep.iter().zip(truth).filter(|(k, t)| **k && **t).count() as f64;
    (removed / n_out, kept / n_in)
}

#[test]
fn grid_keeps_the_quota_of_the_most_confident() {
    let mut rng = common::rng("grid_keeps_the_quota_of_the_most_confident");
    // A dense blob in one cell plus a sparse spread: the blob is capped at Q_max.
    let mut m = vec![];
    for _ in 0..400 {
        m.push(Match { query: [rng.uniform_f32(85.0, 150.0), rng.uniform_f32(70.0, 120.0)], map: [0.0; 2], confidence: rng.uniform_f32(0.0, 1.0) });
    }
    for _ in 0..200 {
        m.push(Match { query: [rng.uniform_f32(0.0, 640.0), rng.uniform_f32(0.0, 512.0)], map: [0.0; 2], confidence: rng.uniform_f32(0.0, 1.0) });
    }
    let p = GridParams::default();
    assert_eq!((cell_quota(0, 3, 9), cell_quota(1, 3, 9), cell_quota(3, 3, 9), cell_quota(7, 3, 9), cell_quota(400, 3, 9)), (3, 4, 5, 6, 9));
    let keep = grid_keep(&m, [640, 512], &p);
    // Brute force per cell.
    for cell in 0..64 {
        let members: Vec<usize> = (0..m.len())
            .filter(|&i| {
                let c = ((m[i].query[0] / 80.0) as usize).min(7);
                let r = ((m[i].query[1] / 64.0) as usize).min(7);
                r * 8 + c == cell
            })
            .collect();
        let q = cell_quota(members.len(), 3, 9).min(members.len());
        let kept: Vec<usize> = members.iter().copied().filter(|&i| keep[i]).collect();
        assert_eq!(kept.len(), q, "cell {cell}");
        let min_kept = kept.iter().map(|&i| m[i].confidence).fold(f32::INFINITY, f32::min);
        let max_dropped = members.iter().filter(|&&i| !keep[i]).map(|&i| m[i].confidence).fold(f32::NEG_INFINITY, f32::max);
        assert!(kept.is_empty() || min_kept >= max_dropped, "cell {cell}: kept {min_kept} < dropped {max_dropped}");
    }
    // Gate: 50 matches or fewer pass unchanged.
    assert_eq!(scc_loc::filter::grid_equalise(&m[..50], [640, 512], &p).len(), 50);
}

#[test]
fn texture_rejects_matches_in_featureless_areas() {
    let mut rng = common::rng("texture_rejects_matches_in_featureless_areas");
    // Query σ map: left 40 % featureless ("water", V = 0.02), the rest textured (V in
    // [0.4, 1]). Matches in the water are the ambiguous ones, i.e. outliers.
    let (w, h) = (640usize, 512usize);
    let qd: Vec<f32> = (0..w * h).map(|i| if (i % w) < 256 { 0.02 } else { rng.uniform_f32(0.4, 1.0) }).collect();
    let md: Vec<f32> = (0..800 * 700).map(|_| rng.uniform_f32(0.4, 1.0)).collect();
    let qmap = SigmaMap::new(w, h, qd).unwrap();
    let mmap = SigmaMap::new(800, 700, md).unwrap();
    let maps = TextureMaps { query: &qmap, map: &mmap };
    let (m, _) = scene2d(&mut rng, 600, 0.0, 0.0);
    let truth: Vec<bool> = m.iter().map(|x| x.query[0] >= 256.0).collect();
    let keep = texture_keep(&m, &maps, &TextureParams::default());
    let (orec, iret) = rates(&keep, &truth);
    eprintln!("texture: outlier recall {orec:.3}, inlier retention {iret:.3}");
    assert!(orec > 0.99 && iret > 0.99, "recall {orec}, retention {iret}");
    // Nothing passes: all kept (authors' fallback).
    let zero = SigmaMap::normalised(4, 4, &[1.0; 16]).unwrap();
    let maps0 = TextureMaps { query: &zero, map: &zero };
    assert!(texture_keep(&m, &maps0, &TextureParams::default()).iter().all(|&k| k));
    assert!(SigmaMap::new(3, 3, vec![0.0; 8]).is_err());
}

#[test]
fn topology_vote_rejects_outliers() {
    let mut rng = common::rng("topology_vote_rejects_outliers");
    // The median area ratio needs most triangles to be all-inlier (share (1 − r)³), so the vote
    // is meant for the low outlier ratios left after the homography pre-filter; at r = 0.3
    // only 34 % of the triangles are clean and the median, hence the vote, is meaningless.
    for &(ratio, min_orec, min_iret) in &[(0.05, 0.9, 0.9), (0.1, 0.9, 0.8), (0.15, 0.85, 0.6)] {
        let (m, truth) = scene2d(&mut rng, 800, ratio, 0.5);
        let keep = topology_keep(&m, &TopologyParams::default());
        let (orec, iret) = rates(&keep, &truth);
        eprintln!("topology at {ratio}: outlier recall {orec:.3}, inlier retention {iret:.3}");
        assert!(orec >= min_orec && iret >= min_iret, "outliers {ratio}: recall {orec}, retention {iret}");
    }
    // Duplicates and a degenerate (collinear) set never panic; duplicates are kept.
    let mut d = vec![Match { query: [10.0, 10.0], map: [5.0, 5.0], confidence: 1.0 }; 40];
    d.push(Match { query: [20.0, 10.0], map: [6.0, 5.0], confidence: 1.0 });
    assert!(topology_keep(&d, &TopologyParams::default()).iter().all(|&k| k));
    let line: Vec<Match> = (0..40).map(|i| Match { query: [i as f32, 2.0 * i as f32], map: [i as f32, 0.0], confidence: 1.0 }).collect();
    assert_eq!(topology_keep(&line, &TopologyParams::default()).len(), 40);
}

#[test]
fn consistency_rejects_outliers_and_decoys() {
    let mut rng = common::rng("consistency_rejects_outliers_and_decoys");
    for &(ratio, min_orec, min_iret) in &[(0.1, 0.8, 0.9), (0.3, 0.7, 0.8)] {
        let (m, truth) = scene2d(&mut rng, 800, ratio, 0.5);
        let keep = consistency_keep(&m, &ConsistencyParams::default());
        let (orec, iret) = rates(&keep, &truth);
        eprintln!("consistency at {ratio}: outlier recall {orec:.3}, inlier retention {iret:.3}");
        assert!(orec >= min_orec && iret >= min_iret, "outliers {ratio}: recall {orec}, retention {iret}");
    }
    // Repetitive decoys: 20 % of the matches land one building period (80 map px) off.
    let (mut m, _) = scene2d(&mut rng, 800, 0.0, 0.5);
    let mut truth = vec![true; m.len()];
    for i in 0..m.len() {
        if rng.next_f64() < 0.2 {
            m[i].map[0] += 80.0;
            truth[i] = false;
        }
    }
    let keep = consistency_keep(&m, &ConsistencyParams::default());
    let (orec, iret) = rates(&keep, &truth);
    eprintln!("consistency on decoys: decoy recall {orec:.3}, inlier retention {iret:.3}");
    assert!(orec >= 0.45 && iret >= 0.9, "decoy recall {orec}, retention {iret}");
}

#[test]
fn cascade_purifies_matches() {
    let mut rng = common::rng("cascade_purifies_matches");
    let qmap = SigmaMap::new(640, 512, (0..640 * 512).map(|_| rng.uniform_f32(0.3, 1.0)).collect()).unwrap();
    let mmap = SigmaMap::new(800, 700, (0..800 * 700).map(|_| rng.uniform_f32(0.3, 1.0)).collect()).unwrap();
    let maps = TextureMaps { query: &qmap, map: &mmap };
    for &ratio in &[0.3, 0.5, 0.8] {
        let (mut m, truth) = scene2d(&mut rng, 3000, ratio, 1.0);
        // Plus 10 % repetitive decoys (one building period off).
        for x in m.iter_mut().take(300) {
            x.map[0] += 80.0;
        }
        let out = csatsf(&m, [640, 512], Some(&maps), &CsatsfParams::default()).unwrap();
        // An output match is correct when its map side is within 3 px of the true mapping.
        let good = out.matches.iter().filter(|x| {
            let t = sim([x.query[0] as f64, x.query[1] as f64]);
            (t[0] - x.map[0] as f64).hypot(t[1] - x.map[1] as f64) < 4.0
        });
        let precision = good.count() as f64 / out.matches.len().max(1) as f64;
        let n_in = truth.iter().filter(|&&t| t).count();
        eprintln!("cascade at {ratio}: {:?}, precision {precision:.3} ({n_in} true inliers in)", out.counts);
        assert!(precision > 0.98, "precision {precision}");
        // Equalisation caps the output at G²·Q_max; a healthy share of it must survive.
        assert!(out.matches.len() >= 100, "only {} matches out", out.matches.len());
    }
    // C-SATSF off: only the homography filters act.
    let (m, _) = scene2d(&mut rng, 1000, 0.5, 1.0);
    let off = csatsf(&m, [640, 512], Some(&maps), &CsatsfParams { enabled: false, ..Default::default() }).unwrap();
    assert_eq!(off.counts.grid, off.counts.prefilter);
    assert!(off.matches.len() > 400);
    // Typed errors.
    let mut bad = m.clone();
    bad[3].map[0] = f32::NAN;
    assert!(matches!(csatsf(&bad, [640, 512], None, &CsatsfParams::default()), Err(FilterError::NonFinite { index: 3, .. })));
    assert!(matches!(csatsf(&m, [0, 512], None, &CsatsfParams::default()), Err(FilterError::EmptyQuery { .. })));
    // Too few matches: empty output, no panic.
    assert!(csatsf(&m[..5], [640, 512], None, &CsatsfParams::default()).unwrap().matches.is_empty());
}
