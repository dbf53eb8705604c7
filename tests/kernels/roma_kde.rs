//! `shaders/kde.wgsl` (RoMa's match-sampling density) against `cpu::kde` (f64 accumulation).

use scc_loc::cpu;
use scc_loc::gpu::{kde, DType, Tensor};

use crate::common::{assert_close, ctx, rng, POISON};

/// Every density is ≥ 1 (the self term), so the error is stated relative to each value: f32
/// exp and a sequential f32 sum over n terms; measured ≤ 3.1e-6 (n = 3001, all points within ±0.05) on lavapipe, bound
/// with margin for other adapters' exp.
const KDE_REL_BOUND: f32 = 2e-5;

#[test]
fn kde_matches_cpu() {
    let ctx = ctx();
    let mut r = rng("kde");
    // (n, d, half-width of the point cloud): sizes off the 128-point tile, one point, d < 4,
    // and a tight cluster where every density is close to n (the longest sums).
    for &(n, d, spread) in &[(1usize, 4usize, 1.0f32), (129, 4, 1.0), (1000, 4, 0.5), (333, 2, 0.3), (257, 3, 1.0), (3001, 4, 0.05)] {
        let x = r.vec_f32(n * d, -spread, spread);
        let tx = Tensor::from_f32(ctx, "x", &[n, d], &x).unwrap();
        let out = Tensor::empty(ctx, "density", &[n], DType::F32).unwrap();
        out.fill_u32(ctx, POISON);
        kde::kde_into(ctx, &tx, 0.1, &out).unwrap();
        let got = out.to_f32(ctx).unwrap();
        let want = cpu::kde::kde(&x, d, 0.1);
        assert!(want.iter().all(|&w| w >= 1.0));
        let ratio: Vec<f32> = got.iter().zip(&want).map(|(g, w)| g / w).collect();
        assert_close(&format!("kde n={n} d={d} spread={spread}"), &ratio, &vec![1.0; n], KDE_REL_BOUND);
    }
}

/// The sum split over passes (lavapipe's loop cap, see `gpu::kde::POINTS_PER_PASS`): forced
/// small passes, one not a multiple of the tile, give the single-pass result.
#[test]
fn kde_in_passes_matches_cpu() {
    let ctx = ctx();
    let mut r = rng("kde_passes");
    let (n, d) = (1037usize, 4usize);
    let x = r.vec_f32(n * d, -0.4, 0.4);
    let tx = Tensor::from_f32(ctx, "x", &[n, d], &x).unwrap();
    let want = cpu::kde::kde(&x, d, 0.1);
    for pass in [128usize, 300, 1037] {
        let out = Tensor::empty(ctx, "density", &[n], DType::F32).unwrap();
        out.fill_u32(ctx, POISON);
        kde::kde_into_passes(ctx, &tx, 0.1, &out, pass).unwrap();
        let got = out.to_f32(ctx).unwrap();
        let ratio: Vec<f32> = got.iter().zip(&want).map(|(g, w)| g / w).collect();
        assert_close(&format!("kde n={n} passes of {pass}"), &ratio, &vec![1.0; n], KDE_REL_BOUND);
    }
    const { assert!(kde::POINTS_PER_PASS >= 4 * 3000, "SCC-Loc's 12000 candidates fit one pass") }
}

#[test]
fn kde_rejects_bad_shapes() {
    let ctx = ctx();
    let x = Tensor::from_f32(ctx, "x", &[3, 5], &[0.0; 15]).unwrap();
    assert!(kde::kde(ctx, &x, 0.1).is_err(), "d = 5 is beyond the vec4 kernel");
    let x = Tensor::from_f32(ctx, "x", &[3, 4], &[0.0; 12]).unwrap();
    assert!(kde::kde(ctx, &x, 0.0).is_err(), "std 0");
    let out = Tensor::empty(ctx, "o", &[2], DType::F32).unwrap();
    assert!(kde::kde_into(ctx, &x, 0.1, &out).is_err(), "output length");
}
