use scc_loc::cpu;
use scc_loc::gpu::{softmax, DType, Tensor};

use crate::common::{assert_close, ctx, rng, POISON};

#[test]
fn softmax_rows_matches_cpu() {
    let ctx = ctx();
    let mut r = rng("softmax");
    for &(rows, n, spread) in &[(37usize, 1601usize, 30.0f32), (70, 13, 5.0)] {
        // Large spread: without max subtraction exp would overflow at +/-30*... only for
        // spread > 88, so shift the inputs by +200 too (exp(200) overflows f32).
        let x: Vec<f32> = r.vec_f32(rows * n, -spread, spread).into_iter().map(|v| v + 200.0).collect();
        let tx = Tensor::from_f32(ctx, "x", &[rows, n], &x).unwrap();
        let out = Tensor::empty(ctx, "out", &[rows, n], DType::F32).unwrap();
        out.fill_u32(ctx, POISON);
        softmax::softmax_rows_into(ctx, &tx, &out).unwrap();
        let got = out.to_f32(ctx).unwrap();
        let want = cpu::softmax::softmax_rows(&x, n);
        // Relative to the largest probability per row: exp and the f32 row sum, a few ulps.
        let peak = want.iter().fold(0.0f32, |m, &v| m.max(v));
        let scaled_g: Vec<f32> = got.iter().map(|v| v / peak).collect();
        let scaled_w: Vec<f32> = want.iter().map(|v| v / peak).collect();
        assert_close(&format!("softmax {rows}x{n}"), &scaled_g, &scaled_w, 1e-5);
        for row in got.chunks(n) {
            let s: f32 = row.iter().sum();
            assert!((s - 1.0).abs() < 1e-4, "row sums to {s}");
        }
    }
}
