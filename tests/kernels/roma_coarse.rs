//! Parity of `roma_coarse.wgsl` (row norms, RoMa's cosine kernel, cls_to_flow_refine) with its
//! f64 CPU reference on fresh random inputs, outputs poisoned, sizes off the workgroup (256).

use scc_loc::cpu::roma_coarse as cref;
use scc_loc::gpu::matmul::{matmul, MatmulOpts};
use scc_loc::gpu::{roma_coarse, DType, Tensor};

use crate::common::{assert_close, ctx, rng, POISON};

/// f32 sums of ≤ 300 squares against f64.
const NORM_BOUND: f32 = 1e-6;
/// The kernel's exponent (c − 1)/T amplifies the cosine's f32 error (~1e-6 after the Gram
/// matmul over 300 products) by 1/T = 5; K ≤ 1 + σ.
const KERNEL_BOUND: f32 = 1e-5;
/// exp of f32 logit differences and a 5-term mean of coordinates in [−1, 1].
const FLOW_BOUND: f32 = 1e-6;

#[test]
fn row_norms_match_cpu() {
    let ctx = ctx();
    let mut r = rng("row_norms");
    let (rows, d) = (301, 299);
    let x = r.vec_f32(rows * d, -1.0, 1.0);
    let got = Tensor::empty(ctx, "norms", &[rows], DType::F32).unwrap();
    got.fill_u32(ctx, POISON);
    roma_coarse::row_norms_into(ctx, &Tensor::from_f32(ctx, "x", &[rows, d], &x).unwrap(), &got).unwrap();
    let want = cref::row_norms(&x, d);
    let scale = want.iter().fold(0f32, |m, &v| m.max(v));
    let got: Vec<f32> = got.to_f32(ctx).unwrap().iter().map(|v| v / scale).collect();
    let want: Vec<f32> = want.iter().map(|v| v / scale).collect();
    assert_close("row_norms", &got, &want, NORM_BOUND);
}

#[test]
fn cos_kernel_matches_cpu_with_and_without_diagonal() {
    let ctx = ctx();
    let mut r = rng("cos_kernel");
    let (b, n, m, d) = (2, 37, 263, 300);
    // Correlated rows (a shared component), so cosines spread over (−1, 1) and K is not ~0.
    let common = r.vec_f32(d, -1.0, 1.0);
    let mut mk = |rows: usize| -> Vec<f32> { (0..rows * d).map(|i| common[i % d] + 0.7 * r.uniform_f32(-1.0, 1.0)).collect() };
    let (x, y) = (mk(b * n), mk(b * m));
    let tx = Tensor::from_f32(ctx, "x", &[b, n, d], &x).unwrap();
    let ty = Tensor::from_f32(ctx, "y", &[b, m, d], &y).unwrap();
    let (nx, ny) = (roma_coarse::row_norms(ctx, &tx).unwrap(), roma_coarse::row_norms(ctx, &ty).unwrap());
    for (name, diag) in [("K_xy", 0.0), ("K with diagonal", 0.1)] {
        let g = matmul(ctx, &tx, &ty, None, &MatmulOpts { trans_b: true, gelu: false }).unwrap();
        roma_coarse::cos_kernel_in_place(ctx, &g, &nx, &ny, 0.2, 1e-6, diag).unwrap();
        let want = cref::cos_kernel(&x, &y, b, n, m, d, 0.2, 1e-6, diag);
        assert_close(&format!("cos_kernel {name}"), &g.to_f32(ctx).unwrap(), &want, KERNEL_BOUND);
    }
    let e = roma_coarse::cos_kernel_in_place(ctx, &Tensor::empty(ctx, "g", &[b, n, m], DType::F32).unwrap(), &ny, &nx, 0.2, 1e-6, 0.0).unwrap_err().to_string();
    assert!(e.contains("norms"), "{e}");
}

#[test]
fn cls_to_flow_matches_cpu_including_edge_anchors() {
    let ctx = ctx();
    let mut r = rng("cls_to_flow");
    let (b, h, w, res) = (2, 9, 13, 11);
    let stride = res * res + 1;
    let mut logits = r.vec_f32(b * h * w * stride, -2.0, 2.0);
    // Peaks on the first, last and edge anchors exercise the clamp and the row wrap.
    for (t, k) in [(0usize, 0usize), (1, res * res - 1), (2, res - 1), (3, res), (4, res * (res - 1))] {
        logits[t * stride + k] = 6.0;
    }
    let tl = Tensor::from_f32(ctx, "logits", &[b, h * w, stride], &logits).unwrap();
    let got = Tensor::empty(ctx, "flow", &[b, 2, h, w], DType::F32).unwrap();
    got.fill_u32(ctx, POISON);
    roma_coarse::cls_to_flow_tokens_into(ctx, &tl, res, &got).unwrap();
    let (want, _) = cref::cls_to_flow(&logits, b, h * w, stride, res);
    assert_close("cls_to_flow", &got.to_f32(ctx).unwrap(), &want, FLOW_BOUND);
    let e = roma_coarse::cls_to_flow_tokens(ctx, &tl, res + 1, h, w).unwrap_err().to_string();
    assert!(e.contains("classes"), "{e}");
}
