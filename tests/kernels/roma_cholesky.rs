//! Parity of `cholesky.wgsl` (blocked Cholesky and SPD solve, RoMa's GP) with the f64 CPU
//! reference, on matrices built like RoMa's `K_yy + σ_noise·I` (cosine kernel, T = 0.2,
//! σ_noise = 0.1) from fresh random features, sizes not multiples of the 32 block.

use scc_loc::cpu::cholesky as cref;
use scc_loc::gpu::{cholesky, Tensor};
use scc_loc::util::rng::Rng;

use crate::common::{assert_close, ctx, rng, POISON};

/// RoMa `CosKernel` temperature of the GP at stride 16 (roma_models.py `gp_T = 0.2`).
const GP_T: f64 = 0.2;
/// RoMa `GP.sigma_noise` default.
const SIGMA_NOISE: f64 = 0.1;
/// Feature width of the random GP inputs (any width gives a PSD kernel).
const FEAT: usize = 12;

/// Backward error of the f32 factor, max |A − L·Lᵀ| / max |A|: Cholesky is backward stable with
/// |ΔA| ≤ γ_{n+1}·|L|·|Lᵀ| (Higham, Thm 10.3), i.e. about n·u = n·6e-8 in the worst case;
/// in practice rounding errors add like a random walk. Bound 2e-6 at n ≤ 300 (the measured
/// values are printed).
const FACTOR_BACKWARD_BOUND: f64 = 2e-6;
/// Residual of the solve, max |A·X − B| / (max |A|·max |X|·n).
const SOLVE_RESIDUAL_BOUND: f64 = 1e-7;

fn gp_matrix(r: &mut Rng, n: usize) -> Vec<f32> {
    let x: Vec<Vec<f64>> = (0..n).map(|_| (0..FEAT).map(|_| r.normal()).collect()).collect();
    let norm: Vec<f64> = x.iter().map(|v| v.iter().map(|a| a * a).sum::<f64>().sqrt()).collect();
    let mut a = vec![0f32; n * n];
    for i in 0..n {
        for j in 0..n {
            let c = x[i].iter().zip(&x[j]).map(|(p, q)| p * q).sum::<f64>() / (norm[i] * norm[j] + 1e-6);
            a[i * n + j] = (((c - 1.0) / GP_T).exp() + if i == j { SIGMA_NOISE } else { 0.0 }) as f32;
        }
    }
    a
}

fn max_abs(v: impl Iterator<Item = f64>) -> f64 {
    v.fold(0.0, |m, x| m.max(x.abs()))
}

#[test]
fn cholesky_and_solve_match_cpu() {
    let ctx = ctx();
    let mut r = rng("roma_cholesky");
    for &(n, m) in &[(97usize, 5usize), (300, 67)] {
        let a = gp_matrix(&mut r, n);
        let ta = Tensor::from_f32(ctx, "a", &[n, n], &a).unwrap();
        let l = cholesky::cholesky(ctx, &ta).unwrap();
        let gl = l.to_f32(ctx).unwrap();
        let wl = cref::cholesky(&a, n).expect("GP matrix is SPD");
        // Forward error of L: backward error times the conditioning of the factor (L's entries
        // are ≤ sqrt(1.1) here, the diagonal ≥ sqrt(0.1)); measured ~2e-7.
        assert_close(&format!("cholesky n={n} (vs f64)"), &gl, &wl.iter().map(|&v| v as f32).collect::<Vec<_>>(), 1e-5);
        // Backward error of the GPU factor, in f64.
        let amax = max_abs(a.iter().map(|&v| v as f64));
        let mut worst = 0f64;
        for i in 0..n {
            for j in 0..n {
                assert!(j <= i || gl[i * n + j] == 0.0, "upper triangle not zero at ({i}, {j})");
                let llt: f64 = (0..=i.min(j)).map(|k| gl[i * n + k] as f64 * gl[j * n + k] as f64).sum();
                worst = worst.max((llt - a[i * n + j] as f64).abs());
            }
        }
        let backward = worst / amax;
        eprintln!("cholesky n={n}: backward error max|A - LL^T|/max|A| = {backward:.3e} (bound {FACTOR_BACKWARD_BOUND:.1e})");
        assert!(backward <= FACTOR_BACKWARD_BOUND);

        let b = r.vec_f32(n * m, -1.0, 1.0);
        let tb = Tensor::from_f32(ctx, "b", &[n, m], &b).unwrap();
        let x = Tensor::empty(ctx, "x", &[n, m], scc_loc::gpu::DType::F32).unwrap();
        x.fill_u32(ctx, POISON);
        // Poisoned output, then the solve writes X over a copy of B.
        let mut batch = ctx.batch();
        batch.copy(tb.buffer(), 0, x.buffer(), 0, (n * m * 4) as u64);
        batch.submit();
        cholesky::cholesky_solve_in_place(ctx, &l, &x).unwrap();
        let gx = x.to_f32(ctx).unwrap();
        let wx = cref::cholesky_solve(&wl, n, &b, m);
        let xmax = max_abs(wx.iter().copied());
        let mut res = 0f64;
        for i in 0..n {
            for c in 0..m {
                let ax: f64 = (0..n).map(|k| a[i * n + k] as f64 * gx[k * m + c] as f64).sum();
                res = res.max((ax - b[i * m + c] as f64).abs());
            }
        }
        let residual = res / (amax * xmax * n as f64);
        eprintln!("spd solve n={n} m={m}: residual max|AX - B|/(max|A| max|X| n) = {residual:.3e} (bound {SOLVE_RESIDUAL_BOUND:.1e})");
        assert!(residual <= SOLVE_RESIDUAL_BOUND);
        // Forward error against the f64 solution, relative to max |X|: the condition number of
        // K + 0.1·I is at most 1 + n/0.1, so this is looser than the residual (measured ~6e-7
        // for these matrices; the bound allows ~100× for unlucky draws).
        let fwd = gx.iter().zip(&wx).fold(0f64, |m, (&g, &w)| m.max((g as f64 - w).abs())) / xmax;
        eprintln!("spd solve n={n}: forward error {fwd:.3e}");
        assert!(fwd <= 1e-4, "forward error {fwd:.3e}");
        let via = cholesky::spd_solve(ctx, &ta, &tb).unwrap().to_f32(ctx).unwrap();
        assert_eq!(via, gx, "spd_solve differs from cholesky + cholesky_solve");
    }
}

#[test]
fn cholesky_rejects_a_matrix_that_is_not_spd() {
    let ctx = ctx();
    let n = 40;
    let mut a = vec![0f32; n * n];
    for i in 0..n {
        a[i * n + i] = if i == 35 { -1.0 } else { 2.0 };
    }
    let e = cholesky::cholesky(ctx, &Tensor::from_f32(ctx, "a", &[n, n], &a).unwrap()).unwrap_err().to_string();
    assert!(e.contains("not positive definite") && e.contains("column 35"), "{e}");
}
