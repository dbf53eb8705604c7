//! Elementwise kernels (`shaders/elementwise.wgsl`, `shaders/binary.wgsl`); CPU reference in
//! [`crate::cpu::elementwise`].

use bytemuck::{Pod, Zeroable};

use super::check::{self, shape_err};
use super::{groups_2d, groups_for, DType, GpuContext, GpuResult, Kernel, Tensor};

/// Workgroup size of both shaders.
const WG: usize = 256;

/// Uniform of `elementwise.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, Debug)]
pub struct UnaryParams {
    /// Element count.
    pub n: u32,
    /// Multiplier.
    pub alpha: f32,
    /// Offset.
    pub beta: f32,
    /// Padding to 16 bytes.
    pub _pad: u32,
}

/// Uniform of `binary.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, Debug)]
pub struct BinaryParams {
    /// Element count of `a` and the output.
    pub n: u32,
    /// Element count of `b` (broadcast by `i % b_len`).
    pub b_len: u32,
    /// Multiplier of `b` in `add`.
    pub alpha: f32,
    /// Padding to 16 bytes.
    pub _pad: u32,
}

fn unary(ctx: &GpuContext, entry: &'static str, x: &Tensor, alpha: f32, beta: f32) -> GpuResult<Tensor> {
    check::f32(entry, "x", x)?;
    let out = Tensor::empty(ctx, entry, x.shape(), DType::F32)?;
    let p = UnaryParams { n: x.numel() as u32, alpha, beta, _pad: 0 };
    let groups = groups_2d(groups_for(x.numel(), WG), ctx.limits().max_compute_workgroups_per_dimension);
    ctx.dispatch(&Kernel::new("elementwise", entry), bytemuck::bytes_of(&p), &[x.buffer(), out.buffer()], groups)?;
    Ok(out)
}

/// `alpha * x + beta`, elementwise.
pub fn scale(ctx: &GpuContext, x: &Tensor, alpha: f32, beta: f32) -> GpuResult<Tensor> {
    unary(ctx, "scale", x, alpha, beta)
}

/// Exact (erf) GELU, elementwise, as `torch.nn.GELU()` with `approximate='none'`.
pub fn gelu(ctx: &GpuContext, x: &Tensor) -> GpuResult<Tensor> {
    unary(ctx, "gelu_erf", x, 1.0, 0.0)
}

fn binary(ctx: &GpuContext, entry: &'static str, a: &Tensor, b: &Tensor, alpha: f32) -> GpuResult<Tensor> {
    check::f32(entry, "a", a)?;
    check::f32(entry, "b", b)?;
    if b.numel() == 0 || !a.numel().is_multiple_of(b.numel()) {
        return Err(shape_err(entry, format!("b {:?} does not broadcast over a {:?}", b.shape(), a.shape())));
    }
    let out = Tensor::empty(ctx, entry, a.shape(), DType::F32)?;
    let p = BinaryParams { n: a.numel() as u32, b_len: b.numel() as u32, alpha, _pad: 0 };
    let groups = groups_2d(groups_for(a.numel(), WG), ctx.limits().max_compute_workgroups_per_dimension);
    ctx.dispatch(&Kernel::new("binary", entry), bytemuck::bytes_of(&p), &[a.buffer(), b.buffer(), out.buffer()], groups)?;
    Ok(out)
}

/// `a + alpha * b`, with `b` broadcast cyclically when shorter (a row vector over rows).
pub fn add(ctx: &GpuContext, a: &Tensor, b: &Tensor, alpha: f32) -> GpuResult<Tensor> {
    binary(ctx, "add", a, b, alpha)
}

/// `a * b`, with `b` broadcast cyclically when shorter.
pub fn mul(ctx: &GpuContext, a: &Tensor, b: &Tensor) -> GpuResult<Tensor> {
    binary(ctx, "mul", a, b, 1.0)
}
