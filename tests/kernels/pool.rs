//! Parity of `pool.wgsl` (GeM, row L2, cosine heatmap, top-k) with its CPU reference on fresh
//! random inputs; N, D and C are not multiples of the workgroup (256).

use scc_loc::cpu::pool as cref;
use scc_loc::gpu::{pool, DType, Tensor};

use crate::common::{assert_close, ctx, rng, POISON};

/// f32 accumulation over N or D ≤ a few thousand against an f64 reference.
const BOUND: f32 = 1e-5;

fn poisoned(shape: &[usize], dtype: DType) -> Tensor {
    let t = Tensor::empty(ctx(), "out", shape, dtype).unwrap();
    t.fill_u32(ctx(), POISON);
    t
}

#[test]
fn gem_matches_cpu_for_integer_and_fractional_p() {
    let ctx = ctx();
    let mut r = rng("gem");
    let (b, n, d) = (3, 577, 301);
    // Negative values exercise the clamp.
    let x = r.vec_f32(b * n * d, -1.0, 3.0);
    let tx = Tensor::from_f32(ctx, "tokens", &[b, n, d], &x).unwrap();
    for p in [pool::GEM_P, 2.7] {
        let out = poisoned(&[b, d], DType::F32);
        pool::gem_into(ctx, &tx, p, pool::GEM_EPS, &out).unwrap();
        let want = cref::l2_normalize_rows(&cref::gem(&x, b, n, d, p, pool::GEM_EPS), d);
        assert_close(&format!("gem p={p}"), &out.to_f32(ctx).unwrap(), &want, BOUND);
    }
    let e = pool::gem(ctx, &tx, 0.0, 1e-6).unwrap_err().to_string();
    assert!(e.contains("p = 0"), "{e}");
}

#[test]
fn l2_normalize_rows_matches_cpu() {
    let ctx = ctx();
    let mut r = rng("l2_normalize_rows");
    let (rows, d) = (37, 1029);
    let mut x = r.vec_f32(rows * d, -2.0, 2.0);
    // An all-zero row stays zero (norm floored at 1e-12), like F.normalize.
    x[5 * d..6 * d].iter_mut().for_each(|v| *v = 0.0);
    let tx = Tensor::from_f32(ctx, "x", &[rows, d], &x).unwrap();
    let out = poisoned(&[rows, d], DType::F32);
    pool::l2_normalize_rows_into(ctx, &tx, &out).unwrap();
    assert_close("l2_normalize_rows", &out.to_f32(ctx).unwrap(), &cref::l2_normalize_rows(&x, d), BOUND);
}

#[test]
fn cosine_heatmap_matches_cpu_with_and_without_broadcast() {
    let ctx = ctx();
    let mut r = rng("cosine_heatmap");
    let (b, n, d) = (4, 333, 97);
    let t = r.vec_f32(b * n * d, -1.0, 1.0);
    let tt = Tensor::from_f32(ctx, "tokens", &[b, n, d], &t).unwrap();
    let v1 = r.vec_f32(d, -1.0, 1.0);
    let vb = r.vec_f32(b * d, -1.0, 1.0);
    for (name, v, shape, rows) in [("broadcast", &v1, vec![1, d], 1), ("flat", &v1, vec![d], 1), ("batched", &vb, vec![b, d], b)] {
        let tv = Tensor::from_f32(ctx, "v", &shape, v).unwrap();
        let out = poisoned(&[b, n], DType::F32);
        pool::cosine_heatmap_into(ctx, &tv, &tt, &out).unwrap();
        assert_close(&format!("cosine_heatmap {name}"), &out.to_f32(ctx).unwrap(), &cref::cosine_heatmap(v, rows, &t, b, n, d), BOUND);
    }
    let bad = Tensor::from_f32(ctx, "v", &[2, d], &vb[..2 * d]).unwrap();
    let e = pool::cosine_heatmap(ctx, &bad, &tt).unwrap_err().to_string();
    assert!(e.contains("[2, 97]"), "{e}");
}

#[test]
fn topk_and_argmax_match_cpu() {
    let ctx = ctx();
    let mut r = rng("topk_rows");
    // A long row (retrieval over ~100k tiles) and a batch of short rows with ties and NaN.
    for (rows, cols, k) in [(1usize, 100_003usize, 10usize), (19, 1001, 7), (5, 3, 3)] {
        let mut x: Vec<f32> = (0..rows * cols).map(|_| (r.uniform(-1.0, 1.0) * 64.0).round() as f32 / 64.0).collect();
        for _ in 0..rows {
            let i = r.below(rows * cols);
            x[i] = f32::NAN;
        }
        let tx = Tensor::from_f32(ctx, "x", &[rows, cols], &x).unwrap();
        let vals = poisoned(&[rows, k], DType::F32);
        let idx = poisoned(&[rows, k], DType::U32);
        pool::topk_rows_into(ctx, &tx, k, &vals, &idx).unwrap();
        let (wv, wi) = cref::topk_rows(&x, cols, k);
        let gv = vals.to_f32(ctx).unwrap();
        let gi = idx.to_u32(ctx).unwrap();
        assert_eq!(gi, wi, "topk indices {rows}x{cols} k={k}");
        assert_eq!(gv.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), wv.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), "topk values {rows}x{cols} k={k}");

        let (av, ai) = pool::argmax_rows(ctx, &tx).unwrap();
        let (wv, wi) = cref::topk_rows(&x, cols, 1);
        assert_eq!(ai.to_u32(ctx).unwrap(), wi, "argmax {rows}x{cols}");
        assert_eq!(av.to_f32(ctx).unwrap(), wv, "argmax values {rows}x{cols}");
    }
    // Fewer non-NaN values than k: -inf and u32::MAX fill the tail.
    let tx = Tensor::from_f32(ctx, "x", &[1, 4], &[f32::NAN, 2.0, f32::NAN, f32::NEG_INFINITY]).unwrap();
    let (v, i) = pool::topk_rows(ctx, &tx, 4).unwrap();
    assert_eq!(i.to_u32(ctx).unwrap(), vec![1, 3, u32::MAX, u32::MAX]);
    assert_eq!(v.to_f32(ctx).unwrap(), vec![2.0, f32::NEG_INFINITY, f32::NEG_INFINITY, f32::NEG_INFINITY]);
    let e = pool::topk_rows(ctx, &tx, 5).unwrap_err().to_string();
    assert!(e.contains("k = 5"), "{e}");
}
