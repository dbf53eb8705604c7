use scc_loc::cpu;
use scc_loc::gpu::{swiglu, DType, Tensor};

use crate::common::{assert_close, ctx, rng, POISON};

#[test]
fn swiglu_matches_cpu() {
    let ctx = ctx();
    let mut r = rng("swiglu");
    let (rows, hidden) = (37, 129);
    let x = r.vec_f32(rows * 2 * hidden, -6.0, 6.0);
    let tx = Tensor::from_f32(ctx, "x12", &[rows, 2 * hidden], &x).unwrap();
    let out = Tensor::empty(ctx, "out", &[rows, hidden], DType::F32).unwrap();
    out.fill_u32(ctx, POISON);
    swiglu::swiglu_into(ctx, &tx, &out).unwrap();
    // One exp and a division per element: a few ulps of outputs up to ~36.
    assert_close("swiglu", &out.to_f32(ctx).unwrap(), &cpu::swiglu::swiglu(&x, hidden), 1e-6);
}
