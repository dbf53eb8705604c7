//! SwiGLU gate of the ViT-g/14 feed-forward (`shaders/swiglu.wgsl`); CPU reference in
//! [`crate::cpu::swiglu`].

use bytemuck::{Pod, Zeroable};

use super::check::{self, shape_err};
use super::{groups_2d, groups_for, DType, GpuContext, GpuResult, Kernel, Tensor};

const WG: usize = 256;

/// Uniform of `swiglu.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, Debug)]
pub struct SwigluParams {
    /// Rows.
    pub rows: u32,
    /// Hidden width (half the input's last axis).
    pub hidden: u32,
    /// Padding to 16 bytes.
    pub _pad0: u32,
    /// Padding.
    pub _pad1: u32,
}

/// `x12 [.., 2H]` → `[.., H]`: `silu(x1) * x2` with `x1, x2 = x12.chunk(2, -1)`, as DINOv2's
/// `SwiGLUFFN` between `w12` and `w3`.
pub fn swiglu(ctx: &GpuContext, x12: &Tensor) -> GpuResult<Tensor> {
    let mut shape = x12.shape().to_vec();
    let last = shape.last().copied().unwrap_or(0);
    if last == 0 || last % 2 != 0 {
        return Err(shape_err("swiglu", format!("x12 {:?}: last axis must be even and non-zero", x12.shape())));
    }
    *shape.last_mut().unwrap_or(&mut 0) = last / 2;
    let out = Tensor::empty(ctx, "swiglu", &shape, DType::F32)?;
    swiglu_into(ctx, x12, &out)?;
    Ok(out)
}

/// [`swiglu`] into an existing f32 tensor of half `x12`'s element count.
pub fn swiglu_into(ctx: &GpuContext, x12: &Tensor, out: &Tensor) -> GpuResult<()> {
    const OP: &str = "swiglu";
    check::f32(OP, "x12", x12)?;
    let last = x12.shape().last().copied().unwrap_or(0);
    if last == 0 || last % 2 != 0 {
        return Err(shape_err(OP, format!("x12 {:?}: last axis must be even and non-zero", x12.shape())));
    }
    let hidden = last / 2;
    let rows = x12.numel() / last;
    check::out_numel(OP, out, rows * hidden)?;
    let p = SwigluParams { rows: rows as u32, hidden: hidden as u32, _pad0: 0, _pad1: 0 };
    let groups = groups_2d(groups_for(rows * hidden, WG), ctx.limits().max_compute_workgroups_per_dimension);
    ctx.dispatch(&Kernel::new("swiglu", "swiglu"), bytemuck::bytes_of(&p), &[x12.buffer(), out.buffer()], groups)
}
