//! matmul parity: both kernel families (forced per call) against the f64 CPU reference, on
//! fresh random inputs with the output poisoned (NaN) before the dispatch, at sizes that are not
//! multiples of any tile (GPU 64×64, CPU subgroup 32×32, CPU fallback 8×16), batched, transposed, f16 B, bias + GELU, and the
//! chunked path (an artificially small binding limit).

use scc_loc::cpu::matmul::{self as cpu_mm, MatmulDims};
use scc_loc::gpu::matmul::{matmul, matmul_into_with, MatmulOpts, MatmulTuning};
use scc_loc::gpu::{DType, GpuError, KernelVariant, Tensor};
use scc_loc::util::rng::Rng;

use crate::common::{assert_close, ctx, rng, POISON};

/// f32 accumulation over K ≤ 1536 terms of size ≤ 1: the worst relative error (max abs diff /
/// max(1, max |ref|)) stays near sqrt(K)·2⁻²⁴·max|ref| ≈ 1e-6; 1e-5 leaves room for GELU's
/// erf approximation (≤ 1.5e-7) and FMA-vs-separate rounding.
const F32_BOUND: f32 = 1e-5;

/// (family, plain CPU fallback): the GPU tiling, the CPU-adapter subgroup kernel (lavapipe has
/// 8-lane subgroups), and the CPU-adapter kernel used without subgroups.
const VARIANTS: [(KernelVariant, bool); 3] = [(KernelVariant::Gpu, false), (KernelVariant::Cpu, false), (KernelVariant::Cpu, true)];

#[derive(Clone, Copy, Debug)]
struct Case {
    /// 0 = plain 2-D a; otherwise a is [batch, m, k].
    batch: usize,
    m: usize,
    k: usize,
    n: usize,
    /// b has one matrix per batch.
    b_batched: bool,
    trans_b: bool,
    f16: bool,
    bias: bool,
    gelu: bool,
}

impl Case {
    fn plain(m: usize, k: usize, n: usize) -> Self {
        Self { batch: 0, m, k, n, b_batched: false, trans_b: false, f16: false, bias: false, gelu: false }
    }
}

/// Runs `case` on both variants (with `tuning`'s binding limit) and checks against the reference.
fn check(r: &mut Rng, case: Case, tuning: MatmulTuning) {
    let ctx = ctx();
    let Case { batch, m, k, n, b_batched, trans_b, f16, bias, gelu } = case;
    let bt = batch.max(1);
    let a = r.vec_f32(bt * m * k, -1.0, 1.0);
    let nb = if b_batched { bt } else { 1 };
    let b = r.vec_f32(nb * k * n, -1.0, 1.0);
    let bias_v = r.vec_f32(n, -1.0, 1.0);
    let a_shape: Vec<usize> = if batch == 0 { vec![m, k] } else { vec![batch, m, k] };
    let mut b_shape: Vec<usize> = if trans_b { vec![n, k] } else { vec![k, n] };
    if b_batched {
        b_shape.insert(0, batch);
    }
    let ta = Tensor::from_f32(ctx, "a", &a_shape, &a).unwrap();
    let tb = if f16 { Tensor::from_f32_as_f16(ctx, "b", &b_shape, &b).unwrap() } else { Tensor::from_f32(ctx, "b", &b_shape, &b).unwrap() };
    let tbias = Tensor::from_f32(ctx, "bias", &[n], &bias_v).unwrap();
    // The reference sees exactly the values the kernel reads.
    let b_ref = if f16 { cpu_mm::round_f16(&b) } else { b.clone() };
    let dims = MatmulDims { batch: bt, m, k, n, b_batched };
    let want = cpu_mm::matmul(&a, &b_ref, bias.then_some(&bias_v[..]), dims, trans_b, gelu);
    let out_shape: Vec<usize> = if batch == 0 { vec![m, n] } else { vec![batch, m, n] };
    let opts = MatmulOpts { trans_b, gelu };
    for (v, fallback) in VARIANTS {
        let out = Tensor::empty(ctx, "out", &out_shape, DType::F32).unwrap();
        out.fill_u32(ctx, POISON);
        let t = MatmulTuning { variant: Some(v), cpu_fallback: fallback, ..tuning };
        matmul_into_with(ctx, &ta, &tb, bias.then_some(&tbias), &opts, &out, &t).unwrap();
        let got = out.to_f32(ctx).unwrap();
        let name = format!("matmul {v:?}{} {case:?} {tuning:?}", if fallback { " (fallback)" } else { "" });
        assert_close(&name, &got, &want, F32_BOUND);
    }
}

#[test]
fn matmul_small_and_odd_shapes() {
    let mut r = rng("matmul_small_and_odd_shapes");
    check(&mut r, Case::plain(1, 1, 1), MatmulTuning::default());
    // K = 0: the output is the bias (then GELU).
    check(&mut r, Case { bias: true, gelu: true, ..Case::plain(5, 0, 7) }, MatmulTuning::default());
    check(&mut r, Case::plain(7, 13, 5), MatmulTuning::default());
    check(&mut r, Case { trans_b: true, ..Case::plain(7, 13, 5) }, MatmulTuning::default());
    check(&mut r, Case { trans_b: true, bias: true, gelu: true, ..Case::plain(65, 129, 33) }, MatmulTuning::default());
    check(&mut r, Case { bias: true, ..Case::plain(130, 96, 200) }, MatmulTuning::default());
}

#[test]
fn matmul_vit_like_linear() {
    // A ViT-S MLP-like shape (257 tokens, 384 → 1536 would be slow on the f64 reference in a
    // debug build; N is cut to 131, still not a multiple of a tile), Linear layout, bias + GELU.
    let mut r = rng("matmul_vit_like_linear");
    check(&mut r, Case { trans_b: true, bias: true, gelu: true, ..Case::plain(257, 384, 131) }, MatmulTuning::default());
}

#[test]
fn matmul_batched() {
    let mut r = rng("matmul_batched");
    let base = Case { batch: 3, ..Case::plain(37, 45, 29) };
    check(&mut r, Case { b_batched: true, ..base }, MatmulTuning::default());
    check(&mut r, Case { b_batched: true, trans_b: true, ..base }, MatmulTuning::default());
    // Shared 2-D b over a batched a (folded into one product).
    check(&mut r, Case { bias: true, ..base }, MatmulTuning::default());
}

#[test]
fn matmul_f16_b() {
    let mut r = rng("matmul_f16_b");
    // b [33, 129] has an odd element count (padded word at the end).
    check(&mut r, Case { f16: true, ..Case::plain(65, 33, 129) }, MatmulTuning::default());
    check(&mut r, Case { f16: true, trans_b: true, bias: true, gelu: true, ..Case::plain(65, 129, 33) }, MatmulTuning::default());
    // Odd per-batch element count (5·7): batches start mid-word.
    check(&mut r, Case { batch: 3, f16: true, b_batched: true, ..Case::plain(9, 5, 7) }, MatmulTuning::default());
}

#[test]
fn matmul_chunked_bindings() {
    // A 2 KiB binding limit forces row chunks (one row of a is 160 B here, b is 1600 B) and, for
    // batched operands, batch chunks or row chunks within a batch; binding starts then fall
    // mid-row and mid-word (f16), which the element offsets in the uniform absorb.
    let mut r = rng("matmul_chunked_bindings");
    let small = MatmulTuning { max_binding_bytes: Some(2048), ..Default::default() };
    check(&mut r, Case { bias: true, gelu: true, ..Case::plain(100, 40, 10) }, small);
    check(&mut r, Case { batch: 8, b_batched: true, trans_b: true, f16: true, ..Case::plain(11, 7, 9) }, small);
    check(&mut r, Case { batch: 2, b_batched: true, ..Case::plain(30, 12, 10) }, small);
    check(&mut r, Case { batch: 2, b_batched: true, bias: true, ..Case::plain(60, 12, 10) }, small);
    // The subgroup kernel keeps its operands in textures: a 64-row limit splits batches (one
    // 37-row batch padded to 64 rows per piece) and rows (100 rows in pieces of 64).
    let short = MatmulTuning { max_texture_rows: Some(64), ..Default::default() };
    check(&mut r, Case { batch: 3, b_batched: true, trans_b: true, ..Case::plain(37, 20, 11) }, short);
    check(&mut r, Case { bias: true, ..Case::plain(100, 9, 30) }, short);
}

#[test]
fn matmul_shape_errors_name_both_shapes() {
    let ctx = ctx();
    let a = Tensor::from_f32(ctx, "a", &[4, 5], &[0.0; 20]).unwrap();
    let b = Tensor::from_f32(ctx, "b", &[6, 3], &[0.0; 18]).unwrap();
    let e = matmul(ctx, &a, &b, None, &MatmulOpts::default()).unwrap_err();
    let s = e.to_string();
    assert!(matches!(e, GpuError::Shape { .. }) && s.contains("[4, 5]") && s.contains("[6, 3]"), "{s}");
    // trans_b: b [3, 6] read as [6, 3]ᵀ still mismatches K = 5.
    let e = matmul(ctx, &a, &b, None, &MatmulOpts { trans_b: true, gelu: false }).unwrap_err();
    assert!(e.to_string().contains("K = 5"), "{e}");
    let b = Tensor::from_f32(ctx, "b", &[5, 3], &[0.0; 15]).unwrap();
    let bias = Tensor::from_f32(ctx, "bias", &[4], &[0.0; 4]).unwrap();
    let e = matmul(ctx, &a, &b, Some(&bias), &MatmulOpts::default()).unwrap_err();
    assert!(e.to_string().contains("bias [4]"), "{e}");
    let bb = Tensor::from_f32(ctx, "bb", &[2, 5, 3], &[0.0; 30]).unwrap();
    let e = matmul(ctx, &a, &bb, None, &MatmulOpts::default()).unwrap_err();
    assert!(e.to_string().contains("[2, 5, 3]"), "{e}");
}
