use scc_loc::cpu::fft::{fft2 as cpu_fft2, fft_line, to_c64, to_f32};
use scc_loc::gpu::fft::{self, fft_pass, twiddles, FftAxis};
use scc_loc::gpu::{DType, Tensor};

use crate::common::{assert_close, ctx, rng};

#[test]
fn fft2_matches_cpu_and_inverts() {
    let ctx = ctx();
    let mut r = rng("fft2");
    for &(planes, rows, cols) in
        &[(3usize, 16usize, 64usize), (2, 128, 8), (1, 1, 4), (2, 256, 256), (2, 96, 72), (1, 6, 144), (1, 9, 3), (1, 576, 24), (1, 48, 768)]
    {
        let x = r.vec_f32(planes * rows * cols * 2, -1.0, 1.0);
        let mut want = to_c64(&x);
        for p in want.chunks_mut(rows * cols) {
            assert!(cpu_fft2(p, rows, cols, false));
        }
        let want = to_f32(&want);
        let t = Tensor::from_f32(ctx, "planes", &[planes, rows, cols, 2], &x).unwrap();
        fft::fft2(ctx, &t, false).unwrap();
        let got = t.to_f32(ctx).unwrap();
        // Forward values grow to ~√(rows·cols); the bound is relative to the largest.
        assert_close(&format!("fft2 {planes}x{rows}x{cols}"), &got, &want, 2e-6);
        fft::fft2(ctx, &t, true).unwrap();
        assert_close(&format!("fft2 inverse {planes}x{rows}x{cols}"), &t.to_f32(ctx).unwrap(), &x, 2e-6);
    }
}

#[test]
fn fft_pass_covers_a_wrapped_run_of_lines_only() {
    let ctx = ctx();
    let mut r = rng("fft_pass wrapped");
    for (rows, cols) in [(8usize, 32usize), (9, 96)] {
        let x = r.vec_f32(rows * cols * 2, -1.0, 1.0);
        let t = Tensor::from_f32(ctx, "plane", &[1, rows, cols, 2], &x).unwrap();
        let tw = twiddles(ctx, cols).unwrap();
        let mut b = ctx.batch();
        // The last two rows and the first (wrapped), inverse.
        fft_pass(&mut b, &t, &tw, FftAxis::Rows, rows - 2, 3, true).unwrap();
        b.submit();
        let got = t.to_f32(ctx).unwrap();
        let mut want = to_c64(&x);
        for row in [rows - 2, rows - 1, 0] {
            fft_line(&mut want[row * cols..(row + 1) * cols], true);
        }
        assert_close(&format!("fft_pass {rows}x{cols}, rows {}..=0", rows - 2), &got, &to_f32(&want), 2e-6);
    }
}

#[test]
fn fft_rejects_sides_it_cannot_plan() {
    let ctx = ctx();
    for bad in [10usize, 27, 2048] {
        let t = Tensor::empty(ctx, "planes", &[1, bad, 16, 2], DType::F32).unwrap();
        let e = fft::fft2(ctx, &t, false).unwrap_err().to_string();
        assert!(e.contains(&format!("rows = {bad}")) && e.contains("2^a·3^b"), "{e}");
    }
    let u = Tensor::empty(ctx, "real", &[4, 16], DType::F32).unwrap();
    assert!(fft::fft2(ctx, &u, false).is_err());
}
