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
    let max_buf = ctx.limits().max_buffer_size;
    let e = Tensor::empty(ctx, "huge", &[(max_buf / 4 + 1) as usize], scc_loc::gpu::DType::F32).unwrap_err();
    let s = e.to_string();
    assert!(s.contains("huge") && s.contains("max_buffer_size"), "{s}");
}

/// A tensor past one binding may exist (kernels that split bind parts of it), but a kernel that
/// binds it whole is refused with the limit named, before anything is dispatched.
#[test]
fn binding_past_the_limit_names_the_limit() {
    let ctx = ctx();
    let lim = ctx.limits().max_storage_buffer_binding_size;
    if lim >= ctx.limits().max_buffer_size {
        return; // every buffer fits one binding on this adapter
    }
    let big = Tensor::empty(ctx, "big", &[(lim / 4 + 1) as usize], scc_loc::gpu::DType::F32).unwrap();
    let e = elementwise::scale(ctx, &big, 2.0, 0.0).unwrap_err().to_string();
    assert!(e.contains("max_storage_buffer_binding_size") && e.contains("elementwise"), "{e}");
}
