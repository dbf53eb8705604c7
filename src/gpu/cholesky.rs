//! Cholesky factorisation and SPD solves on the GPU (`shaders/cholesky.wgsl`), for the
//! Gaussian-process matcher of RoMa, which solves `(K_yy + σ_noise·I)·X = F` with
//! `n = h·w` coarse cells (1600 at the default 560² coarse resolution) and `F` the Fourier
//! basis embedding. The reference inverts (`torch.linalg.inv`) and multiplies; a Cholesky
//! solve computes the same `X` with half the work and better rounding. CPU reference in
//! [`crate::cpu::cholesky`].
//!
//! Blocked right-looking algorithm with block side [`CHOLESKY_BLOCK`]: three dispatches per
//! block column (diagonal factor in one workgroup, panel triangular solve, trailing update),
//! four per block row for the two triangular solves, all recorded into one submission.

use bytemuck::{Pod, Zeroable};

use super::check::shape_err;
use super::{groups_2d, groups_for, DType, GpuContext, GpuResult, Kernel, Tensor};

/// Block side of the factorisation and solves (`NB` in the shader; the diagonal block is
/// factorised in 32×32 f32 of workgroup memory, 4 KiB).
pub const CHOLESKY_BLOCK: usize = 32;
/// Workgroup size of the element-parallel kernels (`WG`).
const WG: usize = 64;

/// Uniform of `cholesky.wgsl` (see the WGSL `Params`).
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, Debug, Default)]
pub struct CholeskyParams {
    /// Matrix side.
    pub n: u32,
    /// Right-hand-side columns.
    pub m: u32,
    /// First row/column of the current block.
    pub j0: u32,
    /// Size of the current block.
    pub nb: u32,
}

const OP: &str = "cholesky";

fn square(what: &str, a: &Tensor) -> GpuResult<usize> {
    match *a.shape() {
        [n, m] if n == m && n > 0 && a.dtype() == DType::F32 => Ok(n),
        _ => Err(shape_err(OP, format!("{what} must be a non-empty square f32 [n, n], got {:?} {:?}", a.dtype(), a.shape()))),
    }
}

fn groups(ctx: &GpuContext, n: usize) -> [u32; 3] {
    groups_2d(groups_for(n, WG), ctx.limits().max_compute_workgroups_per_dimension)
}

/// Block starts and sizes covering `0..n`.
fn blocks(n: usize) -> impl DoubleEndedIterator<Item = (usize, usize)> {
    (0..n.div_ceil(CHOLESKY_BLOCK)).map(move |b| (b * CHOLESKY_BLOCK, CHOLESKY_BLOCK.min(n - b * CHOLESKY_BLOCK)))
}

/// Lower Cholesky factor `L` (`A = L·Lᵀ`, strict upper triangle zero) of the symmetric
/// positive-definite f32 `a` `[n, n]` (only its lower triangle is read), as a new tensor.
/// A non-positive pivot (not SPD at f32 precision) is an error naming the column.
pub fn cholesky(ctx: &GpuContext, a: &Tensor) -> GpuResult<Tensor> {
    let n = square("a", a)?;
    let l = Tensor::empty(ctx, "cholesky L", &[n, n], DType::F32)?;
    let mut b = ctx.batch();
    b.copy(a.buffer(), 0, l.buffer(), 0, (n * n * 4) as u64);
    b.submit();
    cholesky_in_place(ctx, &l)?;
    Ok(l)
}

/// Factorises `a` `[n, n]` in place into its lower Cholesky factor (see [`cholesky`]).
pub fn cholesky_in_place(ctx: &GpuContext, a: &Tensor) -> GpuResult<()> {
    let n = square("a", a)?;
    let status = Tensor::from_f32(ctx, "cholesky status", &[1], &[0.0])?;
    let mut b = ctx.batch();
    for (j0, nb) in blocks(n) {
        let p = CholeskyParams { n: n as u32, m: 0, j0: j0 as u32, nb: nb as u32 };
        let bufs = [a.buffer(), status.buffer()];
        b.dispatch(&Kernel::new("cholesky", "potrf_diag"), bytemuck::bytes_of(&p), &bufs, [1, 1, 1])?;
        let rest = n - j0 - nb;
        if rest > 0 {
            b.dispatch(&Kernel::new("cholesky", "trsm_panel"), bytemuck::bytes_of(&p), &bufs[..1], groups(ctx, rest))?;
            b.dispatch(&Kernel::new("cholesky", "syrk_update"), bytemuck::bytes_of(&p), &bufs[..1], groups(ctx, rest * rest))?;
        }
    }
    let p = CholeskyParams { n: n as u32, m: 0, j0: 0, nb: 0 };
    b.dispatch(&Kernel::new("cholesky", "tril"), bytemuck::bytes_of(&p), &[a.buffer()], groups(ctx, n * n))?;
    b.submit();
    let col = status.to_f32(ctx)?[0];
    if col != 0.0 {
        return Err(shape_err(OP, format!("a [{n}, {n}] is not positive definite: pivot of column {} is not > 0", col as usize - 1)));
    }
    Ok(())
}

/// Solves `L·Lᵀ·X = B` for `X` given the lower factor `l` `[n, n]` ([`cholesky`]) and `b`
/// `[n, m]`; returns `X` `[n, m]`.
pub fn cholesky_solve(ctx: &GpuContext, l: &Tensor, b: &Tensor) -> GpuResult<Tensor> {
    let x = Tensor::empty(ctx, "cholesky X", b.shape(), DType::F32)?;
    let mut batch = ctx.batch();
    batch.copy(b.buffer(), 0, x.buffer(), 0, (b.numel() * 4) as u64);
    batch.submit();
    cholesky_solve_in_place(ctx, l, &x)?;
    Ok(x)
}

/// [`cholesky_solve`] overwriting `b` `[n, m]` with `X`.
pub fn cholesky_solve_in_place(ctx: &GpuContext, l: &Tensor, b: &Tensor) -> GpuResult<()> {
    let n = square("l", l)?;
    let m = match *b.shape() {
        [r, m] if r == n && m > 0 && b.dtype() == DType::F32 => m,
        _ => return Err(shape_err(OP, format!("b must be f32 [{n}, m] for l [{n}, {n}], got {:?} {:?}", b.dtype(), b.shape()))),
    };
    let bufs = [l.buffer(), b.buffer()];
    let mut batch = ctx.batch();
    for (j0, nb) in blocks(n) {
        let p = CholeskyParams { n: n as u32, m: m as u32, j0: j0 as u32, nb: nb as u32 };
        if j0 > 0 {
            batch.dispatch(&Kernel::new("cholesky", "fwd_update"), bytemuck::bytes_of(&p), &bufs, groups(ctx, nb * m))?;
        }
        batch.dispatch(&Kernel::new("cholesky", "fwd_block"), bytemuck::bytes_of(&p), &bufs, groups(ctx, m))?;
    }
    for (j0, nb) in blocks(n).rev() {
        let p = CholeskyParams { n: n as u32, m: m as u32, j0: j0 as u32, nb: nb as u32 };
        if j0 + nb < n {
            batch.dispatch(&Kernel::new("cholesky", "bwd_update"), bytemuck::bytes_of(&p), &bufs, groups(ctx, nb * m))?;
        }
        batch.dispatch(&Kernel::new("cholesky", "bwd_block"), bytemuck::bytes_of(&p), &bufs, groups(ctx, m))?;
    }
    batch.submit();
    Ok(())
}

/// `X = A⁻¹·B` for SPD `a` `[n, n]` and `b` `[n, m]` through [`cholesky`] and
/// [`cholesky_solve`].
pub fn spd_solve(ctx: &GpuContext, a: &Tensor, b: &Tensor) -> GpuResult<Tensor> {
    let l = cholesky(ctx, a)?;
    cholesky_solve(ctx, &l, b)
}
