//! Parity of `grid_sample.wgsl` (PyTorch grid_sample bilinear / zeros / align_corners False, and
//! RoMa's fused local correlation) with the CPU reference on fresh random inputs: grids reaching
//! past [-1, 1] (zero padding), both grid layouts, odd sizes, outputs poisoned.

use scc_loc::cpu::grid_sample as cref;
use scc_loc::gpu::grid_sample::{self as gs, GridLayout};
use scc_loc::gpu::{DType, Tensor};
use scc_loc::util::rng::Rng;

use crate::common::{assert_close, ctx, rng, POISON};

/// Bilinear weights from f32 coordinates: the GPU may fuse the unnormalisation into an FMA
/// (one ulp of a coordinate ≤ 16 px is 1e-6 px), values ≤ 1 with neighbour differences ≤ 2.
const SAMPLE_BOUND: f32 = 1e-5;
/// Correlation: the sample error above times Σ|f0|/sqrt(C) (≈ sqrt(C)/2), plus f32 summation
/// of C ≤ 16 terms.
const CORR_BOUND: f32 = 2e-5;

fn poisoned(shape: &[usize]) -> Tensor {
    let t = Tensor::empty(ctx(), "out", shape, DType::F32).unwrap();
    t.fill_u32(ctx(), POISON);
    t
}

/// `[b, 2, h, w]` planes of a `[b, h, w, 2]` grid.
fn to_planes(g: &[f32], b: usize, h: usize, w: usize) -> Vec<f32> {
    let mut out = vec![0f32; g.len()];
    for bi in 0..b {
        for pix in 0..h * w {
            for c in 0..2 {
                out[(bi * 2 + c) * h * w + pix] = g[(bi * h * w + pix) * 2 + c];
            }
        }
    }
    out
}

fn random_grid(r: &mut Rng, b: usize, h: usize, w: usize, reach: f32) -> Vec<f32> {
    r.vec_f32(b * h * w * 2, -reach, reach)
}

#[test]
fn grid_sample_matches_cpu_both_layouts() {
    let ctx = ctx();
    let mut r = rng("roma_grid_sample");
    for &(b, c, h, w, oh, ow) in &[(2usize, 3usize, 9usize, 14usize, 11usize, 7usize), (1, 5, 16, 13, 1, 29)] {
        let x = r.vec_f32(b * c * h * w, -1.0, 1.0);
        let g = random_grid(&mut r, b, oh, ow, 1.3);
        let want = cref::grid_sample(&x, b, c, h, w, &g, oh, ow);
        assert!(want.contains(&0.0), "zero padding not exercised");
        let tx = Tensor::from_f32(ctx, "x", &[b, c, h, w], &x).unwrap();
        let out = poisoned(&[b, c, oh, ow]);
        gs::grid_sample_into(ctx, &tx, &Tensor::from_f32(ctx, "g", &[b, oh, ow, 2], &g).unwrap(), GridLayout::PointsLast, &out).unwrap();
        assert_close(&format!("grid_sample points-last {b}x{c}x{h}x{w} -> {oh}x{ow}"), &out.to_f32(ctx).unwrap(), &want, SAMPLE_BOUND);
        let out = poisoned(&[b, c, oh, ow]);
        let gp = to_planes(&g, b, oh, ow);
        gs::grid_sample_into(ctx, &tx, &Tensor::from_f32(ctx, "g", &[b, 2, oh, ow], &gp).unwrap(), GridLayout::Planes, &out).unwrap();
        assert_close(&format!("grid_sample planes {b}x{c}x{h}x{w} -> {oh}x{ow}"), &out.to_f32(ctx).unwrap(), &want, SAMPLE_BOUND);
    }
}

/// Pixel centres `x = (2j + 1)/W − 1` reproduce the map (align_corners=False): checks the
/// convention itself, not just GPU = CPU.
#[test]
fn grid_sample_at_pixel_centres_is_identity() {
    let ctx = ctx();
    let mut r = rng("roma_grid_sample_identity");
    let (c, h, w) = (2usize, 7usize, 10usize);
    let x = r.vec_f32(c * h * w, -1.0, 1.0);
    let xs = gs::linspace_f32(-1.0 + 1.0 / w as f32, 1.0 - 1.0 / w as f32, w);
    let ys = gs::linspace_f32(-1.0 + 1.0 / h as f32, 1.0 - 1.0 / h as f32, h);
    let g: Vec<f32> = (0..h * w).flat_map(|p| [xs[p % w], ys[p / w]]).collect();
    let out = gs::grid_sample(
        ctx,
        &Tensor::from_f32(ctx, "x", &[1, c, h, w], &x).unwrap(),
        &Tensor::from_f32(ctx, "g", &[1, h, w, 2], &g).unwrap(),
        GridLayout::PointsLast,
    )
    .unwrap()
    .to_f32(ctx)
    .unwrap();
    assert_close("grid_sample identity", &out, &x, 1e-5);
}

#[test]
fn local_window_is_one_pixel_per_tap() {
    let (ox, oy) = gs::local_window(3, 9, 16);
    assert_eq!(ox.len(), 7);
    assert_eq!(ox[3], 0.0);
    assert_eq!((ox[0], ox[6]), (-6.0 / 16.0, 6.0 / 16.0));
    for k in 0..6 {
        assert!(((ox[k + 1] - ox[k]) - 2.0 / 16.0).abs() < 1e-6 && ((oy[k + 1] - oy[k]) - 2.0 / 9.0).abs() < 1e-6);
    }
}

#[test]
fn local_correlation_matches_cpu() {
    let ctx = ctx();
    let mut r = rng("roma_local_correlation");
    // (b, c, h, w, h1, w1, radius): equal sizes as in RoMa, and f1 of another size.
    for &(b, c, h, w, h1, w1, radius) in &[(2usize, 7usize, 9usize, 11usize, 9usize, 11usize, 2usize), (1, 16, 6, 13, 8, 5, 3), (1, 3, 5, 4, 5, 4, 7)] {
        let f0 = r.vec_f32(b * c * h * w, -1.0, 1.0);
        let f1 = r.vec_f32(b * c * h1 * w1, -1.0, 1.0);
        let flow = r.vec_f32(b * 2 * h * w, -1.1, 1.1);
        let (ox, oy) = gs::local_window(radius, h, w);
        let want = cref::local_correlation(&f0, &f1, b, c, h, w, h1, w1, &flow, &ox, &oy);
        let k = (2 * radius + 1) * (2 * radius + 1);
        let out = poisoned(&[b, k, h, w]);
        let (t0, t1) = (Tensor::from_f32(ctx, "f0", &[b, c, h, w], &f0).unwrap(), Tensor::from_f32(ctx, "f1", &[b, c, h1, w1], &f1).unwrap());
        let tf = Tensor::from_f32(ctx, "flow", &[b, 2, h, w], &flow).unwrap();
        gs::local_correlation_into(ctx, &t0, &t1, &tf, GridLayout::Planes, radius, &out).unwrap();
        assert_close(&format!("local_correlation b{b} c{c} {h}x{w} f1 {h1}x{w1} r{radius}"), &out.to_f32(ctx).unwrap(), &want, CORR_BOUND);
    }
}

/// With f1 = f0 and the identity warp (pixel centres), the centre tap is Σ_c f0² / sqrt(C) and
/// the tap one pixel right is Σ_c f0(x)·f0(x+1) / sqrt(C): the window order and scale of RoMa.
#[test]
fn local_correlation_identity_taps() {
    let ctx = ctx();
    let mut r = rng("roma_local_correlation_identity");
    let (c, h, w, radius) = (5usize, 6usize, 8usize, 1usize);
    let f = r.vec_f32(c * h * w, -1.0, 1.0);
    let xs = gs::linspace_f32(-1.0 + 1.0 / w as f32, 1.0 - 1.0 / w as f32, w);
    let ys = gs::linspace_f32(-1.0 + 1.0 / h as f32, 1.0 - 1.0 / h as f32, h);
    let g: Vec<f32> = (0..h * w).flat_map(|p| [xs[p % w], ys[p / w]]).collect();
    let tf = Tensor::from_f32(ctx, "f", &[1, c, h, w], &f).unwrap();
    let tg = Tensor::from_f32(ctx, "g", &[1, h, w, 2], &g).unwrap();
    let out = gs::local_correlation(ctx, &tf, &tf, &tg, GridLayout::PointsLast, radius).unwrap().to_f32(ctx).unwrap();
    let hw = h * w;
    let sc = (c as f32).sqrt();
    let (mut centre, mut right, mut got_c, mut got_r) = (vec![], vec![], vec![], vec![]);
    for y in 0..h {
        for x in 0..w {
            let p = y * w + x;
            centre.push((0..c).map(|ch| f[ch * hw + p] * f[ch * hw + p]).sum::<f32>() / sc);
            // Tap k = ky·3 + kx with (kx, ky) = (2, 1): one pixel to the right (zero past the edge).
            right.push(if x + 1 < w { (0..c).map(|ch| f[ch * hw + p] * f[ch * hw + p + 1]).sum::<f32>() / sc } else { 0.0 });
            got_c.push(out[4 * hw + p]);
            got_r.push(out[5 * hw + p]);
        }
    }
    assert_close("local_correlation centre tap", &got_c, &centre, 1e-5);
    assert_close("local_correlation right tap", &got_r, &right, 1e-5);
}
