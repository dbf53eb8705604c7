use scc_loc::cpu;
use scc_loc::gpu::{norm, DType, Tensor};

use crate::common::{assert_close, ctx, rng, POISON};

fn run(rows: (usize, usize), dim: usize, offset: f32, eps: f32, name: &str) {
    let ctx = ctx();
    let mut r = rng(name);
    let n = rows.0 * rows.1 * dim;
    let x: Vec<f32> = r.vec_f32(n, -3.0, 3.0).into_iter().map(|v| v + offset).collect();
    let w = r.vec_f32(dim, -2.0, 2.0);
    let b = r.vec_f32(dim, -1.0, 1.0);
    let tx = Tensor::from_f32(ctx, "x", &[rows.0, rows.1, dim], &x).unwrap();
    let tw = Tensor::from_f32(ctx, "w", &[dim], &w).unwrap();
    let tb = Tensor::from_f32(ctx, "b", &[dim], &b).unwrap();
    let out = Tensor::empty(ctx, "out", &[rows.0, rows.1, dim], DType::F32).unwrap();
    out.fill_u32(ctx, POISON);
    norm::layernorm_into(ctx, &tx, &tw, &tb, eps, &out).unwrap();
    // f32 row sums of a few hundred terms after centring: a few ulps of the O(1..6) outputs.
    assert_close(name, &out.to_f32(ctx).unwrap(), &cpu::norm::layernorm(&x, dim, &w, &b, eps), 2e-5);
}

#[test]
fn layernorm_matches_cpu() {
    // 3*67 rows of 389 (not a multiple of the 64-lane workgroup); the +20 offset checks the
    // two-pass variance.
    run((3, 67), 389, 20.0, norm::DINOV2_LN_EPS, "layernorm");
    // A row shorter than the workgroup: most lanes idle.
    run((1, 5), 16, 0.0, 1e-5, "layernorm_short");
}

#[test]
fn layernorm_shape_errors_name_the_input() {
    let ctx = ctx();
    let dim = 16;
    let tx = Tensor::from_f32(ctx, "x", &[5, dim], &[0.5; 5 * 16]).unwrap();
    let tw = Tensor::from_f32(ctx, "w", &[dim - 1], &[1.0; 15]).unwrap();
    let tb = Tensor::from_f32(ctx, "b", &[dim], &[0.0; 16]).unwrap();
    let e = norm::layernorm(ctx, &tx, &tw, &tb, 1e-5).unwrap_err().to_string();
    assert!(e.contains("weight") && e.contains("[15]"), "{e}");
}
