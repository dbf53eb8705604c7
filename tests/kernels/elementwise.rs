use scc_loc::cpu;
use scc_loc::gpu::{elementwise, Tensor};

use crate::common::{assert_close, ctx, rng};

#[test]
fn scale_gelu_add_mul_match_cpu() {
    let ctx = ctx();
    let mut r = rng("elementwise");
    let n = 70_001; // not a multiple of the workgroup
    let a = r.vec_f32(n, -6.0, 6.0);
    let b = r.vec_f32(n, -2.0, 2.0);
    let row = r.vec_f32(97, -1.0, 1.0);
    let ta = Tensor::from_f32(ctx, "a", &[n], &a).unwrap();
    let tb = Tensor::from_f32(ctx, "b", &[n], &b).unwrap();
    let trow = Tensor::from_f32(ctx, "row", &[97], &row).unwrap();

    let got = elementwise::scale(ctx, &ta, 1.5, -0.25).unwrap().to_f32(ctx).unwrap();
    assert_close("scale", &got, &cpu::elementwise::scale(&a, 1.5, -0.25), 1e-6);

    let got = elementwise::gelu(ctx, &ta).unwrap().to_f32(ctx).unwrap();
    let want: Vec<f32> = a.iter().map(|&x| cpu::elementwise::gelu(x)).collect();
    assert_close("gelu_erf", &got, &want, 2e-6);

    let got = elementwise::add(ctx, &ta, &tb, 0.5).unwrap().to_f32(ctx).unwrap();
    assert_close("add", &got, &cpu::elementwise::add(&a, &b, 0.5), 1e-6);

    let m = 97 * 700;
    let tm = Tensor::from_f32(ctx, "m", &[700, 97], &a[..m]).unwrap();
    let got = elementwise::mul(ctx, &tm, &trow).unwrap().to_f32(ctx).unwrap();
    assert_close("mul broadcast", &got, &cpu::elementwise::mul(&a[..m], &row), 1e-6);
}

#[test]
fn broadcast_mismatch_is_an_error() {
    let ctx = ctx();
    let a = Tensor::from_f32(ctx, "a", &[10], &[0.0; 10]).unwrap();
    let b = Tensor::from_f32(ctx, "b", &[3], &[0.0; 3]).unwrap();
    let e = elementwise::add(ctx, &a, &b, 1.0).unwrap_err();
    assert!(e.to_string().contains("does not broadcast"), "{e}");
}

#[test]
fn oversized_tensor_names_the_limit() {
    let ctx = ctx();
    let lim = ctx.limits().max_storage_buffer_binding_size as usize;
    let e = Tensor::empty(ctx, "huge", &[lim / 4 + 1], scc_loc::gpu::DType::F32).unwrap_err();
    let s = e.to_string();
    assert!(s.contains("huge") && s.contains("max_storage_buffer_binding_size"), "{s}");
}
