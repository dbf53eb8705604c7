//! Token pooling and similarity (`shaders/pool.wgsl`); CPU reference in [`crate::cpu::pool`].
//!
//! - [`gem`]: GeM pooling of patch tokens into the retrieval descriptor (SCC-Loc eq. 1,
//!   ψ = [`GEM_P`], ε = [`GEM_EPS`]), L2-normalised as the authors' `F.normalize`.
//! - [`l2_normalize_rows`]: `x / max(|x|, 1e-12)` per row.
//! - [`cosine_heatmap`]: cosine of one vector per batch item with every token (SGVA eq. 2).
//! - [`topk_rows`] / [`argmax_rows`]: largest entries per row, descending.

use bytemuck::{Pod, Zeroable};

use super::check::{self, shape_err};
use super::{groups_2d, groups_for, DType, GpuContext, GpuResult, Kernel, Tensor};

/// GeM exponent ψ (paper, hyperparameter table; authors' `p=4.0`).
pub const GEM_P: f32 = 4.0;
/// GeM clamp ε (paper, hyperparameter table; authors' `clamp(min=1e-6)`).
pub const GEM_EPS: f32 = 1e-6;

/// Workgroup size of every entry point in `pool.wgsl`.
const WG: usize = 256;
/// Largest integer exponent evaluated by repeated multiplication instead of `pow`.
const MAX_INT_POW: f32 = 16.0;

/// Uniform of `pool.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, Debug, Default)]
pub struct PoolParams {
    /// Batch B (gem, cosine) or rows R (l2_rows, topk).
    pub rows: u32,
    /// Tokens N (gem, cosine) or columns C (topk).
    pub n: u32,
    /// Channels D.
    pub d: u32,
    /// topk: K.
    pub k: u32,
    /// GeM exponent.
    pub p: f32,
    /// 1 / GeM exponent.
    pub inv_p: f32,
    /// GeM clamp.
    pub eps: f32,
    /// cosine: rows of `v` (1 broadcasts).
    pub v_rows: u32,
}

/// Flat 1-D workgroup grid for `n` one-per-element invocations.
fn grid(ctx: &GpuContext, n: usize) -> [u32; 3] {
    groups_2d(groups_for(n, WG), ctx.limits().max_compute_workgroups_per_dimension)
}

/// One workgroup per row.
fn row_grid(ctx: &GpuContext, rows: usize) -> [u32; 3] {
    groups_2d(rows as u32, ctx.limits().max_compute_workgroups_per_dimension)
}

fn btd(op: &'static str, tokens: &Tensor) -> GpuResult<(usize, usize, usize)> {
    check::f32(op, "tokens", tokens)?;
    match tokens.shape() {
        &[b, n, d] if b > 0 && n > 0 && d > 0 => Ok((b, n, d)),
        s => Err(shape_err(op, format!("tokens must be [B, N, D] with every axis > 0, got {s:?}"))),
    }
}

/// GeM descriptor of `tokens` `[B, N, D]`: `(mean_n clamp(x, eps)^p)^(1/p)`, then L2-normalised;
/// returns `[B, D]`. Paper values: `p = GEM_P`, `eps = GEM_EPS`.
pub fn gem(ctx: &GpuContext, tokens: &Tensor, p: f32, eps: f32) -> GpuResult<Tensor> {
    let (b, _, d) = btd("pool::gem", tokens)?;
    let out = Tensor::empty(ctx, "gem", &[b, d], DType::F32)?;
    gem_into(ctx, tokens, p, eps, &out)?;
    Ok(out)
}

/// [`gem`] into an existing `[B, D]` f32 tensor.
pub fn gem_into(ctx: &GpuContext, tokens: &Tensor, p: f32, eps: f32, out: &Tensor) -> GpuResult<()> {
    const OP: &str = "pool::gem";
    let (b, n, d) = btd(OP, tokens)?;
    if !(p.is_finite() && p > 0.0) {
        return Err(shape_err(OP, format!("exponent p = {p} must be finite and > 0")));
    }
    if !(eps.is_finite() && eps > 0.0) {
        return Err(shape_err(OP, format!("clamp eps = {eps} must be finite and > 0")));
    }
    check::out(OP, out, &[b, d])?;
    let int_p = if p.fract() == 0.0 && p <= MAX_INT_POW { p as u32 } else { 0 };
    let prm = PoolParams { rows: b as u32, n: n as u32, d: d as u32, k: 0, p, inv_p: 1.0 / p, eps, v_rows: 0 };
    let raw = Tensor::empty(ctx, "gem raw", &[b, d], DType::F32)?;
    let l2 = PoolParams { rows: b as u32, d: d as u32, ..Default::default() };
    let mut batch = ctx.batch();
    batch.dispatch(
        &Kernel::new("pool", "gem").with("GEM_INT_P", int_p as f64),
        bytemuck::bytes_of(&prm),
        &[tokens.buffer(), raw.buffer()],
        grid(ctx, b * d),
    )?;
    batch.dispatch(&Kernel::new("pool", "l2_rows"), bytemuck::bytes_of(&l2), &[raw.buffer(), out.buffer()], row_grid(ctx, b))?;
    batch.submit();
    Ok(())
}

/// Every row (last axis) of `x` divided by `max(|row|, 1e-12)` (`F.normalize(x, dim=-1)`).
pub fn l2_normalize_rows(ctx: &GpuContext, x: &Tensor) -> GpuResult<Tensor> {
    let out = Tensor::empty(ctx, "l2_normalize_rows", x.shape(), DType::F32)?;
    l2_normalize_rows_into(ctx, x, &out)?;
    Ok(out)
}

/// [`l2_normalize_rows`] into an existing f32 tensor of `x`'s shape.
pub fn l2_normalize_rows_into(ctx: &GpuContext, x: &Tensor, out: &Tensor) -> GpuResult<()> {
    const OP: &str = "pool::l2_normalize_rows";
    check::f32(OP, "x", x)?;
    let d = *x.shape().last().unwrap_or(&0);
    if d == 0 || x.numel() == 0 {
        return Err(shape_err(OP, format!("x must be non-empty [.., D], got {:?}", x.shape())));
    }
    check::out(OP, out, x.shape())?;
    let rows = x.numel() / d;
    let prm = PoolParams { rows: rows as u32, d: d as u32, ..Default::default() };
    ctx.dispatch(&Kernel::new("pool", "l2_rows"), bytemuck::bytes_of(&prm), &[x.buffer(), out.buffer()], row_grid(ctx, rows))
}

/// Cosine-similarity heatmap (SGVA eq. 2): for every batch item b and token n,
/// `<v_b/|v_b|, t_bn/|t_bn|>` (norms floored at 1e-12). `v` is `[B, D]`, or `[1, D]` / `[D]`
/// to compare one vector (the query's class token) with every item's tokens `[B, N, D]`.
/// Returns `[B, N]`, in [-1, 1].
pub fn cosine_heatmap(ctx: &GpuContext, v: &Tensor, tokens: &Tensor) -> GpuResult<Tensor> {
    let (b, n, _) = btd("pool::cosine_heatmap", tokens)?;
    let out = Tensor::empty(ctx, "cosine_heatmap", &[b, n], DType::F32)?;
    cosine_heatmap_into(ctx, v, tokens, &out)?;
    Ok(out)
}

/// [`cosine_heatmap`] into an existing `[B, N]` f32 tensor.
pub fn cosine_heatmap_into(ctx: &GpuContext, v: &Tensor, tokens: &Tensor, out: &Tensor) -> GpuResult<()> {
    const OP: &str = "pool::cosine_heatmap";
    let (b, n, d) = btd(OP, tokens)?;
    check::f32(OP, "v", v)?;
    let v_rows = match v.shape() {
        &[dv] if dv == d => 1,
        &[bv, dv] if dv == d && (bv == 1 || bv == b) => bv,
        s => return Err(shape_err(OP, format!("v must be [D], [1, D] or [B, D] with B = {b}, D = {d}; got {s:?}"))),
    };
    check::out(OP, out, &[b, n])?;
    let prm = PoolParams { rows: b as u32, n: n as u32, d: d as u32, v_rows: v_rows as u32, ..Default::default() };
    ctx.dispatch(&Kernel::new("pool", "cosine"), bytemuck::bytes_of(&prm), &[v.buffer(), tokens.buffer(), out.buffer()], grid(ctx, b * n))
}

fn rows_cols(op: &'static str, x: &Tensor) -> GpuResult<(usize, usize)> {
    check::f32(op, "x", x)?;
    match x.shape() {
        &[r, c] if r > 0 && c > 0 => Ok((r, c)),
        s => Err(shape_err(op, format!("x must be [R, C] with R, C > 0, got {s:?}"))),
    }
}

/// The `k` largest entries of every row of `x` `[R, C]`, descending: `(values [R, k] f32,
/// indices [R, k] u32)`. Ties go to the lower column; NaN is never selected, and a row with
/// fewer than `k` non-NaN entries ends in `-inf` / `u32::MAX`. `1 <= k <= C`.
/// Cost: k passes over each row (one workgroup per row), so k is meant to be small (top-N).
pub fn topk_rows(ctx: &GpuContext, x: &Tensor, k: usize) -> GpuResult<(Tensor, Tensor)> {
    let (r, _) = rows_cols("pool::topk_rows", x)?;
    let vals = Tensor::empty(ctx, "topk values", &[r, k.max(1)], DType::F32)?;
    let idx = Tensor::empty(ctx, "topk indices", &[r, k.max(1)], DType::U32)?;
    topk_rows_into(ctx, x, k, &vals, &idx)?;
    Ok((vals, idx))
}

/// [`topk_rows`] into existing `[R, k]` f32 values and u32 indices.
pub fn topk_rows_into(ctx: &GpuContext, x: &Tensor, k: usize, values: &Tensor, indices: &Tensor) -> GpuResult<()> {
    const OP: &str = "pool::topk_rows";
    let (r, c) = rows_cols(OP, x)?;
    if k == 0 || k > c {
        return Err(shape_err(OP, format!("k = {k} must be in 1..={c} (the row length)")));
    }
    check::exact(OP, "values", values, DType::F32, &[r, k])?;
    check::exact(OP, "indices", indices, DType::U32, &[r, k])?;
    let prm = PoolParams { rows: r as u32, n: c as u32, k: k as u32, ..Default::default() };
    ctx.dispatch(&Kernel::new("pool", "topk"), bytemuck::bytes_of(&prm), &[x.buffer(), values.buffer(), indices.buffer()], row_grid(ctx, r))
}

/// Largest entry of every row of `x` `[R, C]`: `(values [R], indices [R] u32)`; first index
/// among ties, NaN ignored (an all-NaN row gives `-inf` / `u32::MAX`).
pub fn argmax_rows(ctx: &GpuContext, x: &Tensor) -> GpuResult<(Tensor, Tensor)> {
    let (r, _) = rows_cols("pool::argmax_rows", x)?;
    let (v, i) = topk_rows(ctx, x, 1)?;
    Ok((v.reshape(&[r])?, i.reshape(&[r])?))
}
