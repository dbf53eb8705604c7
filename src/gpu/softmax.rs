//! Row softmax (`shaders/softmax.wgsl`); CPU reference in [`crate::cpu::softmax`].

use bytemuck::{Pod, Zeroable};

use super::check::{self, shape_err};
use super::{groups_2d, DType, GpuContext, GpuResult, Kernel, Tensor};

/// Uniform of `softmax.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, Debug)]
pub struct SoftmaxParams {
    /// Number of rows.
    pub rows: u32,
    /// Row length (last axis).
    pub n: u32,
    /// Padding to 16 bytes.
    pub _pad0: u32,
    /// Padding to 16 bytes.
    pub _pad1: u32,
}

/// Numerically stable softmax along the last axis of `x` (max subtracted first).
pub fn softmax_rows(ctx: &GpuContext, x: &Tensor) -> GpuResult<Tensor> {
    let out = Tensor::empty(ctx, "softmax_rows", x.shape(), DType::F32)?;
    softmax_rows_into(ctx, x, &out)?;
    Ok(out)
}

/// [`softmax_rows`] into an existing f32 tensor `out` with `x`'s element count.
pub fn softmax_rows_into(ctx: &GpuContext, x: &Tensor, out: &Tensor) -> GpuResult<()> {
    const OP: &str = "softmax_rows";
    check::out_numel(OP, out, x.numel())?;
    check::f32(OP, "x", x)?;
    let n = *x.shape().last().ok_or(shape_err(OP, "x has no axes".into()))?;
    if n == 0 {
        return Err(shape_err(OP, format!("x {:?} has an empty last axis", x.shape())));
    }
    let rows = x.numel() / n;
    let p = SoftmaxParams { rows: rows as u32, n: n as u32, _pad0: 0, _pad1: 0 };
    let groups = groups_2d(rows as u32, ctx.limits().max_compute_workgroups_per_dimension);
    ctx.dispatch(&Kernel::new("softmax", "softmax_rows"), bytemuck::bytes_of(&p), &[x.buffer(), out.buffer()], groups)
}
