//! Parity of `texture.wgsl` (box mean / std, cv2.blur semantics) with the direct k² CPU
//! reference on fresh random odd-sized images, k = 1, 3, 15 and a window wider than the image.

use scc_loc::cpu::texture as cref;
use scc_loc::gpu::{texture, DType, Tensor};

use crate::common::{assert_close, ctx, rng, POISON};

/// Mean: f32 running sums over ≤ 32 steps of windows of ≤ 225 values in [0, 1].
const MEAN_BOUND: f32 = 2e-6;
/// Variance σ² = E[x²] − E[x]²: a few f32 ulps of E[x²] ≤ 1.
const VAR_BOUND: f32 = 2e-6;
/// σ itself: sqrt amplifies the variance error where σ → 0 (k = 1, flat regions), so the
/// bound is the f32 floor sqrt(VAR_BOUND) ≈ 1.4e-3 (the authors' float32 code shares it).
const STD_BOUND: f32 = 1.5e-3;

fn squares(v: &[f32]) -> Vec<f32> {
    v.iter().map(|x| x * x).collect()
}

fn poisoned(shape: &[usize]) -> Tensor {
    let t = Tensor::empty(ctx(), "out", shape, DType::F32).unwrap();
    t.fill_u32(ctx(), POISON);
    t
}

#[test]
fn local_mean_std_matches_direct_reference() {
    let ctx = ctx();
    let mut r = rng("local_mean_std");
    for (shape, k) in [(vec![37usize, 53usize], 1usize), (vec![2, 45, 71], 3), (vec![2, 67, 39], 15), (vec![1, 7, 5], 15)] {
        let (h, w) = (shape[shape.len() - 2], shape[shape.len() - 1]);
        let planes = shape.iter().product::<usize>() / (h * w);
        let img = r.vec_f32(planes * h * w, 0.0, 1.0);
        let ti = Tensor::from_f32(ctx, "img", &shape, &img).unwrap();
        let (m, s) = (poisoned(&shape), poisoned(&shape));
        texture::local_mean_std_into(ctx, &ti, k, &m, &s).unwrap();
        let (wm, ws) = cref::local_mean_std(&img, planes, h, w, k);
        assert_close(&format!("local mean {shape:?} k={k}"), &m.to_f32(ctx).unwrap(), &wm, MEAN_BOUND);
        let gs = s.to_f32(ctx).unwrap();
        assert_close(&format!("local var {shape:?} k={k}"), &squares(&gs), &squares(&ws), VAR_BOUND);
        assert_close(&format!("local std {shape:?} k={k}"), &gs, &ws, STD_BOUND);
    }
}

#[test]
fn flat_regions_give_near_zero_std() {
    let ctx = ctx();
    let mut r = rng("local_mean_std flat");
    let (h, w) = (41, 97);
    // Left half constant (no texture), right half random.
    let c = r.uniform_f32(0.2, 0.8);
    let img: Vec<f32> = (0..h * w).map(|i| if i % w < w / 2 { c } else { r.uniform_f32(0.0, 1.0) }).collect();
    let ti = Tensor::from_f32(ctx, "img", &[h, w], &img).unwrap();
    let (m, s) = texture::local_mean_std(ctx, &ti, texture::TEXTURE_WINDOW).unwrap();
    let (wm, ws) = cref::local_mean_std(&img, 1, h, w, texture::TEXTURE_WINDOW);
    assert_close("local mean half-flat", &m.to_f32(ctx).unwrap(), &wm, MEAN_BOUND);
    let gs = s.to_f32(ctx).unwrap();
    assert_close("local var half-flat", &squares(&gs), &squares(&ws), VAR_BOUND);
    assert_close("local std half-flat", &gs, &ws, STD_BOUND);
    // Deep inside the flat half σ is 0 up to the f32 floor, far below the textured half's.
    let (flat, textured) = (gs[20 * w + 10], gs[20 * w + w - 10]);
    assert!(ws[20 * w + 10] < 1e-6 && flat < STD_BOUND && textured > 0.1, "flat {flat}, textured {textured}");
}

#[test]
fn bad_window_is_an_error() {
    let ctx = ctx();
    let ti = Tensor::from_f32(ctx, "img", &[3, 3], &[0.0; 9]).unwrap();
    let e = texture::local_mean_std(ctx, &ti, 0).unwrap_err().to_string();
    assert!(e.contains("k = 0"), "{e}");
}
