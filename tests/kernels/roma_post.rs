//! Parity of `shaders/roma_post.wgsl` (RoMa pre/post-processing) with `cpu::roma_post`.

use scc_loc::cpu;
use scc_loc::gpu::{roma_post, DType, Tensor};

use crate::common::{assert_close, ctx, rng, POISON};

fn poisoned(shape: &[usize]) -> Tensor {
    let t = Tensor::empty(ctx(), "out", shape, DType::F32).unwrap();
    t.fill_u32(ctx(), POISON);
    t
}

#[test]
fn quantize_u8_matches_cpu_and_is_exact_on_levels() {
    let ctx = ctx();
    let mut r = rng("roma_post quantize");
    let n = 3 * 37 * 53;
    let mut x = r.vec_f32(n, -0.1, 1.1);
    // Exact 8-bit levels must come back unchanged.
    for (i, v) in x.iter_mut().take(256).enumerate() {
        *v = i as f32 / 255.0;
    }
    let t = Tensor::from_f32(ctx, "x", &[3, 37, 53], &x).unwrap();
    let out = poisoned(&[3, 37, 53]);
    roma_post::quantize_u8_into(ctx, &t, &out).unwrap();
    let got = out.to_f32(ctx).unwrap();
    // Same f32 formula on both sides: identical.
    assert_close("quantize_u8", &got, &cpu::roma_post::quantize_u8(&x), 0.0);
    for (i, g) in got.iter().take(256).enumerate() {
        assert_eq!(*g, i as f32 / 255.0, "level {i}");
    }
}

#[test]
fn finalize_matches_cpu_both_layouts() {
    let ctx = ctx();
    let mut r = rng("roma_post finalize");
    for (b, h, w, att) in [(2usize, 13usize, 29usize, true), (1, 7, 11, false), (2, 5, 3, false)] {
        // Flows partly outside [-1, 1], logits both signs.
        let flow = r.vec_f32(b * 2 * h * w, -1.3, 1.3);
        let cert = r.vec_f32(b * h * w, -8.0, 8.0);
        let a = r.vec_f32(b * h * w, -6.0, 6.0);
        let tf = Tensor::from_f32(ctx, "flow", &[b, 2, h, w], &flow).unwrap();
        let tc = Tensor::from_f32(ctx, "cert", &[b, 1, h, w], &cert).unwrap();
        let ta = Tensor::from_f32(ctx, "att", &[b, 1, h, w], &a).unwrap();
        let warp = poisoned(&[h, b * w, 4]);
        let c = poisoned(&[h, b * w]);
        roma_post::finalize_into(ctx, &tf, &tc, att.then_some(&ta), &warp, &c).unwrap();
        let (ww, wc) = cpu::roma_post::finalize(&flow, &cert, att.then_some(a.as_slice()), b, h, w);
        // Grid coordinates and clamps are exact; exp differs by a few ulp between the shader and
        // libm: 1e-6 on probabilities in [0, 1].
        assert_close(&format!("finalize warp b{b} att {att}"), &warp.to_f32(ctx).unwrap(), &ww, 1e-6);
        assert_close(&format!("finalize certainty b{b} att {att}"), &c.to_f32(ctx).unwrap(), &wc, 1e-6);
        assert!(wc.contains(&0.0) && wc.iter().any(|&v| v > 0.5), "both masked and confident cells");
    }
}

#[test]
fn finalize_rejects_mismatched_shapes() {
    let ctx = ctx();
    let f = Tensor::from_f32(ctx, "flow", &[2, 2, 3, 4], &[0.0; 48]).unwrap();
    let c = Tensor::from_f32(ctx, "cert", &[2, 1, 3, 5], &[0.0; 30]).unwrap();
    let e = roma_post::finalize(ctx, &f, &c, None).unwrap_err().to_string();
    assert!(e.contains("certainty must be [2, 1, 3, 4]"), "{e}");
    let f3 = Tensor::from_f32(ctx, "flow", &[3, 2, 1, 1], &[0.0; 6]).unwrap();
    let e = roma_post::finalize(ctx, &f3, &c, None).unwrap_err().to_string();
    assert!(e.contains("B = 1 or 2"), "{e}");
}
