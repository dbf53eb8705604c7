//! CPU geometry benchmarks: the C-SATSF cascade on 3000 matches, PnP + refinement +
//! uncertainty on 500 correspondences, the robust homography, and one whole candidate
//! (3000 matches in: C-SATSF → lifting → pose).
//!
//! `cargo bench --bench geometry`

use criterion::{black_box, criterion_group, criterion_main, Criterion};

use scc_loc::filter::{csatsf, CsatsfParams, SigmaMap, TextureMaps};
use scc_loc::geometry::synthetic::{homography_pairs, scene, SceneParams, SCENE_MAP_RES, SCENE_SIDE_M};
use scc_loc::geometry::{estimate_homography_points, HomographyParams};
use scc_loc::pose::{estimate_pose, lift_matches, PoseParams};
use scc_loc::util::rng::Rng;

fn sigma_maps(rng: &mut Rng) -> (SigmaMap, SigmaMap) {
    let side = (SCENE_SIDE_M / SCENE_MAP_RES) as usize;
    (
        SigmaMap::new(640, 512, (0..640 * 512).map(|_| rng.uniform_f32(0.2, 1.0)).collect()).unwrap(),
        SigmaMap::new(side, side, (0..side * side).map(|_| rng.uniform_f32(0.2, 1.0)).collect()).unwrap(),
    )
}

fn bench(c: &mut Criterion) {
    let mut rng = Rng::new(7);
    let (qmap, mmap) = sigma_maps(&mut rng);
    let maps = TextureMaps { query: &qmap, map: &mmap };
    let params = CsatsfParams::default();
    let pp = PoseParams::default();

    for &ratio in &[0.5, 0.8] {
        let s = scene(&SceneParams { n_matches: 3000, outlier_ratio: ratio, decoy_ratio: 0.05, noise_px: 1.0, seed: 11, ..Default::default() });
        c.bench_function(&format!("csatsf_3000_matches_{:.0}pct_outliers", ratio * 100.0), |b| {
            b.iter(|| csatsf(black_box(&s.matches), [640, 512], Some(&maps), &params).unwrap())
        });
        c.bench_function(&format!("candidate_3000_matches_{:.0}pct_outliers", ratio * 100.0), |b| {
            b.iter(|| {
                let out = csatsf(black_box(&s.matches), [640, 512], Some(&maps), &params).unwrap();
                let l = lift_matches(&out.matches, 1.0, |px| px, &s.dsm);
                estimate_pose(&l.correspondences, &s.k, Some(-80.0), &pp).unwrap()
            })
        });
    }
    for &ratio in &[0.3, 0.5, 0.8] {
        let s = scene(&SceneParams { n_matches: 500, outlier_ratio: ratio, noise_px: 1.0, seed: 12, ..Default::default() });
        let l = lift_matches(&s.matches, 1.0, |px| px, &s.dsm);
        c.bench_function(&format!("pose_500_corr_{:.0}pct_outliers", ratio * 100.0), |b| {
            b.iter(|| estimate_pose(black_box(&l.correspondences), &s.k, Some(-80.0), &pp).unwrap())
        });
    }
    for &(n, ratio) in &[(1000usize, 0.5), (3000, 0.5), (3000, 0.8)] {
        let (src, dst, _, _) = homography_pairs(13, n, ratio, 1.0);
        let hp = HomographyParams::default();
        c.bench_function(&format!("homography_{n}_pairs_{:.0}pct_outliers", ratio * 100.0), |b| {
            b.iter(|| estimate_homography_points(black_box(&src), &dst, &hp).unwrap())
        });
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20).warm_up_time(std::time::Duration::from_millis(500)).measurement_time(std::time::Duration::from_secs(2));
    targets = bench
}
criterion_main!(benches);
