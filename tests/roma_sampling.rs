//! RoMa's match sampling (src/matching/roma/sampling.rs, the reference's "threshold_balanced"
//! `RegressionMatcher.sample`): counts, the threshold, that balancing flattens the density of a
//! clustered certainty map, determinism, small inputs and degenerate certainty maps.

#[path = "common/mod.rs"]
mod common;

use scc_loc::matching::roma::sampling::{
    sample, sample_cpu, to_pixel_coordinates, weighted_sample_without_replacement, SampleError, SampleParams, SAMPLE_THRESH,
};
use scc_loc::util::rng::Rng;

use common::{ctx, rng};

/// An identity warp over an `h × w` grid (cell centres in normalised align_corners = false
/// coordinates, B = A) and its certainty from `cert(row, col)`.
fn grid(h: usize, w: usize, cert: impl Fn(usize, usize) -> f32) -> (Vec<f32>, Vec<f32>) {
    let mut warp = Vec::with_capacity(h * w * 4);
    let mut c = Vec::with_capacity(h * w);
    for r in 0..h {
        for col in 0..w {
            let x = (2 * col + 1) as f32 / w as f32 - 1.0;
            let y = (2 * r + 1) as f32 / h as f32 - 1.0;
            warp.extend_from_slice(&[x, y, x, y]);
            c.push(cert(r, col));
        }
    }
    (warp, c)
}

fn distinct(idx: &[usize]) -> bool {
    let mut s = idx.to_vec();
    s.sort_unstable();
    s.dedup();
    s.len() == idx.len()
}

#[test]
fn counts_and_distinct_rows() {
    let ctx = ctx();
    let mut r = rng("roma_sampling_counts");
    let (warp, cert) = grid(61, 83, |_, _| 0.0);
    let cert: Vec<f32> = cert.iter().map(|_| r.uniform_f32(0.0, 1.0)).collect();
    for num in [1usize, 77, 500] {
        let p = SampleParams { num, ..Default::default() };
        let s = sample(ctx, &warp, &cert, &p, &mut r).unwrap();
        assert_eq!(s.len(), num);
        assert_eq!(s.certainty.len(), num);
        assert!(distinct(&s.index), "num {num}: repeated matches (sampling must be without replacement)");
        for (k, &i) in s.index.iter().enumerate() {
            assert_eq!(s.matches[k], [warp[4 * i], warp[4 * i + 1], warp[4 * i + 2], warp[4 * i + 3]]);
        }
    }
}

#[test]
fn threshold_sets_confident_matches_to_one() {
    let mut r = rng("roma_sampling_threshold");
    let (warp, _) = grid(100, 200, |_, _| 0.0);
    // Half the cells below the threshold, half above.
    let cert: Vec<f32> = (0..20000).map(|i| if i % 2 == 0 { r.uniform_f32(0.001, SAMPLE_THRESH) } else { r.uniform_f32(0.06, 0.99) }).collect();
    let p = SampleParams { num: 300, ..Default::default() };
    let s = sample_cpu(&warp, &cert, &p, &mut r).unwrap();
    let mut low = 0;
    for (&c, &i) in s.certainty.iter().zip(&s.index) {
        if cert[i] > SAMPLE_THRESH {
            assert_eq!(c, 1.0, "certainty {} above the threshold must come back as 1", cert[i]);
        } else {
            assert_eq!(c, cert[i]);
            low += 1;
        }
    }
    // Above-threshold cells weigh 1, the others 0.025 on average: ~29 of the 1200 candidates
    // are below the threshold (~7 of the 300 after balancing, which reweights by density only).
    assert!(low < 30, "{low} of 300 below-threshold matches: the threshold did not favour the confident ones");
    let none = SampleParams { num: 300, threshold: None, balanced: false, ..Default::default() };
    let s = sample_cpu(&warp, &cert, &none, &mut r).unwrap();
    for (&c, &i) in s.certainty.iter().zip(&s.index) {
        assert_eq!(c, cert[i], "without a threshold the certainty is returned unchanged");
    }
}

/// Left half of the map: every cell certain; right half: one cell in four certain, the others
/// 0. The first (certainty) draw therefore has 4x the density on the left. Balancing weighs
/// candidates by 1/(density+1), so the right half's share of the result must rise from ~1/5
/// (unbalanced) to close to 1/2. 3000 matches from a 224² map, the reference's sizes.
#[test]
fn balancing_flattens_a_clustered_certainty_map() {
    let ctx = ctx();
    let mut r = rng("roma_sampling_balance");
    let n = 224;
    let (warp, cert) = grid(n, n, |row, col| if col < n / 2 || (row % 2 == 0 && col % 2 == 0) { 0.9 } else { 0.0 });
    let right_share = |s: &scc_loc::matching::roma::sampling::SampledMatches| s.matches.iter().filter(|m| m[0] > 0.0).count() as f64 / s.len() as f64;
    let unbalanced = sample(ctx, &warp, &cert, &SampleParams { balanced: false, ..Default::default() }, &mut r).unwrap();
    let balanced = sample(ctx, &warp, &cert, &SampleParams::default(), &mut r).unwrap();
    assert_eq!((unbalanced.len(), balanced.len()), (3000, 3000));
    let (u, b) = (right_share(&unbalanced), right_share(&balanced));
    eprintln!("right-half share: unbalanced {u:.3}, balanced {b:.3}");
    // Unbalanced: 6272 of 31360 certain cells are on the right, 0.2 ± 0.007 (binomial sd).
    assert!((u - 0.2).abs() < 0.04, "unbalanced share {u}");
    // Balanced: densities ~150 (left) and ~38 (right) among the 12000 candidates; drawing a
    // quarter of them without replacement depletes the right half's heavier weights: ~0.41
    // measured (sd ~0.01). The bound sits halfway between, > 10 sd from the unbalanced share.
    assert!(b > 0.33, "balanced share {b}: balancing did not flatten the density");
}

#[test]
fn same_seed_same_matches() {
    let ctx = ctx();
    let (warp, cert) = grid(37, 53, |r, c| ((r * 7 + c * 3) % 11) as f32 / 10.0);
    let p = SampleParams { num: 400, ..Default::default() };
    let a = sample(ctx, &warp, &cert, &p, &mut Rng::new(42)).unwrap();
    let b = sample(ctx, &warp, &cert, &p, &mut Rng::new(42)).unwrap();
    let c = sample(ctx, &warp, &cert, &p, &mut Rng::new(43)).unwrap();
    assert_eq!(a, b);
    assert_ne!(a.index, c.index);
    // GPU (f32) and CPU (f64) densities agree to ~1e-6, so the draws coincide except where a
    // key lands within that of the k-th: count, do not require equality.
    let d = sample_cpu(&warp, &cert, &p, &mut Rng::new(42)).unwrap();
    let same = a.index.iter().zip(&d.index).filter(|(x, y)| x == y).count();
    assert!(same >= 396, "GPU and CPU density paths agree on {same} of 400 draws");
}

#[test]
fn fewer_matches_than_requested() {
    let ctx = ctx();
    let mut r = rng("roma_sampling_small");
    // n = 50 < num: every match once (4·num and num both clamp to n).
    let (warp, cert) = grid(5, 10, |_, _| 0.5);
    let s = sample(ctx, &warp, &cert, &SampleParams::default(), &mut r).unwrap();
    assert_eq!(s.len(), 50);
    assert!(distinct(&s.index));
    // num < n < 4·num: all n become candidates, num come back.
    let (warp, cert) = grid(20, 30, |_, _| 0.5);
    let s = sample(ctx, &warp, &cert, &SampleParams { num: 200, ..Default::default() }, &mut r).unwrap();
    assert_eq!(s.len(), 200);
    assert!(distinct(&s.index));
    // Fewer positive certainties than candidates: the positives all come first, then zeros.
    let (warp, cert) = grid(10, 10, |r, c| if r == 0 && c < 7 { 0.3 } else { 0.0 });
    let s = sample(ctx, &warp, &cert, &SampleParams { num: 20, balanced: false, ..Default::default() }, &mut r).unwrap();
    assert_eq!(s.len(), 20);
    let mut first: Vec<usize> = s.index[..7].to_vec();
    first.sort_unstable();
    assert_eq!(first, (0..7).collect::<Vec<_>>());
    assert!(s.certainty[7..].iter().all(|&c| c == 0.0));
    // num = 0: nothing.
    let s = sample(ctx, &warp, &cert, &SampleParams { num: 0, ..Default::default() }, &mut r).unwrap();
    assert!(s.is_empty());
}

#[test]
fn degenerate_maps_are_errors_not_panics() {
    let mut r = Rng::new(1);
    let (warp, cert) = grid(8, 9, |_, _| 0.0);
    assert!(matches!(sample_cpu(&warp, &cert, &SampleParams::default(), &mut r), Err(SampleError::NoCertainty { n: 72 })));
    assert!(matches!(sample_cpu(&[], &[], &SampleParams::default(), &mut r), Err(SampleError::Empty)));
    assert!(matches!(sample_cpu(&warp[..20], &cert, &SampleParams::default(), &mut r), Err(SampleError::Shape { .. })));
    let mut bad = vec![0.5f32; 72];
    bad[13] = f32::NAN;
    assert!(matches!(sample_cpu(&warp, &bad, &SampleParams::default(), &mut r), Err(SampleError::InvalidCertainty { index: 13, .. })));
    bad[13] = -0.1;
    assert!(matches!(sample_cpu(&warp, &bad, &SampleParams::default(), &mut r), Err(SampleError::InvalidCertainty { index: 13, .. })));
    let mut w = warp.clone();
    w[4 * 5 + 2] = f32::INFINITY;
    assert!(matches!(sample_cpu(&w, &[0.5; 72], &SampleParams::default(), &mut r), Err(SampleError::InvalidMatch { index: 5, coord: 2, .. })));
    let p = SampleParams { kde_std: 0.0, ..Default::default() };
    assert!(matches!(sample_cpu(&warp, &[0.5; 72], &p, &mut r), Err(SampleError::Params { field: "kde_std", .. })));
}

/// Each draw of the Efraimidis–Spirakis keys is proportional to the remaining weights: the
/// first index of weights [1, 2, 3, 4] is i with probability (i+1)/10, and the second, given
/// the first is 3, is i with probability (i+1)/6.
#[test]
fn weighted_draws_follow_the_weights() {
    let mut r = rng("roma_sampling_es");
    let w = [1.0, 2.0, 3.0, 4.0];
    let trials = 40000;
    let mut first = [0usize; 4];
    let mut second_after_3 = [0usize; 4];
    let mut after_3 = 0;
    for _ in 0..trials {
        let s = weighted_sample_without_replacement(&w, 2, &mut r);
        assert_eq!(s.len(), 2);
        assert_ne!(s[0], s[1]);
        first[s[0]] += 1;
        if s[0] == 3 {
            after_3 += 1;
            second_after_3[s[1]] += 1;
        }
    }
    for (i, &count) in first.iter().enumerate() {
        let f = count as f64 / trials as f64;
        // binomial sd at 40000 trials is ≤ 0.0025; 5 sd
        assert!((f - (i as f64 + 1.0) / 10.0).abs() < 0.0125, "first draw {i}: frequency {f}");
    }
    for (i, &count) in second_after_3.iter().enumerate().take(3) {
        let f = count as f64 / after_3 as f64;
        assert!((f - (i as f64 + 1.0) / 6.0).abs() < 0.02, "second draw {i} after 3: frequency {f}");
    }
    assert_eq!(second_after_3[3], 0);
    assert_eq!(weighted_sample_without_replacement(&w, 10, &mut r).len(), 4);
    assert!(weighted_sample_without_replacement(&[], 3, &mut r).is_empty());
}

#[test]
fn pixel_coordinates_follow_the_reference() {
    // W/2·(x+1), H/2·(y+1), each image with its own size.
    let p = to_pixel_coordinates([-1.0, -1.0, 1.0, 1.0], [640, 512], [1000, 800]);
    assert_eq!(p, [0.0, 0.0, 1000.0, 800.0]);
    let p = to_pixel_coordinates([0.0, 0.5, -0.5, 0.0], [640, 512], [1000, 800]);
    assert_eq!(p, [320.0, 384.0, 250.0, 400.0]);
    // Cell centre of column 3 of a 10-wide grid, (2·3+1)/10 − 1, lands on pixel centre 3.5.
    let x = (2.0 * 3.0 + 1.0) / 10.0 - 1.0;
    assert!((to_pixel_coordinates([x, 0.0, 0.0, 0.0], [10, 4], [1, 1])[0] - 3.5).abs() < 1e-6);
}
