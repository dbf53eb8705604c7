//! Parity of `transpose.wgsl` (NCHW ↔ tokens at a channel offset) with its CPU reference on
//! fresh random inputs; sizes are not multiples of the workgroup (256). Pure data movement, so
//! the results must be exact.

use scc_loc::cpu::transpose as cref;
use scc_loc::gpu::{transpose, DType, Tensor};

use crate::common::{assert_close, ctx, rng, POISON};

#[test]
fn nchw_to_tokens_at_offset_keeps_other_columns() {
    let ctx = ctx();
    let mut r = rng("nchw_to_tokens");
    let (b, c, h, w, ctot, c0) = (3, 5, 7, 11, 13, 6);
    let x = r.vec_f32(b * c * h * w, -2.0, 2.0);
    let base = r.vec_f32(b * h * w * ctot, -1.0, 1.0);
    let tx = Tensor::from_f32(ctx, "x", &[b, c, h, w], &x).unwrap();
    let out = Tensor::from_f32(ctx, "tokens", &[b, h * w, ctot], &base).unwrap();
    transpose::nchw_to_tokens_into(ctx, &tx, &out, c0).unwrap();
    let mut want = base.clone();
    cref::nchw_to_tokens(&x, b, c, h * w, &mut want, ctot, c0);
    assert_close("nchw_to_tokens offset", &out.to_f32(ctx).unwrap(), &want, 0.0);
    let full = transpose::nchw_to_tokens(ctx, &tx).unwrap();
    let mut want = vec![0.0; b * h * w * c];
    cref::nchw_to_tokens(&x, b, c, h * w, &mut want, c, 0);
    assert_close("nchw_to_tokens", &full.to_f32(ctx).unwrap(), &want, 0.0);
    let e = transpose::nchw_to_tokens_into(ctx, &tx, &out, ctot - c + 1).unwrap_err().to_string();
    assert!(e.contains("channel offset"), "{e}");
}

#[test]
fn tokens_to_nchw_slice_matches_cpu() {
    let ctx = ctx();
    let mut r = rng("tokens_to_nchw");
    let (b, h, w, ctot, c0, c) = (2, 9, 5, 67, 60, 7);
    let t = r.vec_f32(b * h * w * ctot, -3.0, 3.0);
    let tt = Tensor::from_f32(ctx, "tokens", &[b, h * w, ctot], &t).unwrap();
    let out = Tensor::empty(ctx, "out", &[b, c, h, w], DType::F32).unwrap();
    out.fill_u32(ctx, POISON);
    transpose::tokens_to_nchw_into(ctx, &tt, c0, &out).unwrap();
    assert_close("tokens_to_nchw", &out.to_f32(ctx).unwrap(), &cref::tokens_to_nchw(&t, b, h * w, ctot, c0, c), 0.0);
}
