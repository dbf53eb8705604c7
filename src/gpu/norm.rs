//! LayerNorm over the last axis (`shaders/norm.wgsl`); CPU reference in [`crate::cpu::norm`].

use bytemuck::{Pod, Zeroable};

use super::check::{self, shape_err};
use super::{groups_2d, DType, GpuContext, GpuResult, Kernel, Tensor};

/// LayerNorm epsilon of DINOv2 (`partial(nn.LayerNorm, eps=1e-6)` in the official
/// `vision_transformer.py`).
pub const DINOV2_LN_EPS: f32 = 1e-6;

/// Uniform of `norm.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, Debug)]
pub struct NormParams {
    /// Number of rows (product of all axes but the last).
    pub rows: u32,
    /// Length of the last axis.
    pub dim: u32,
    /// Added to the variance.
    pub eps: f32,
    /// Padding to 16 bytes.
    pub _pad: u32,
}

/// LayerNorm of `x` over its last axis (length D) with affine `weight` and `bias` (both `[D]`):
/// `(x - mean) / sqrt(var + eps) * weight + bias`, biased variance, as `torch.nn.LayerNorm`.
/// Returns a new tensor of `x`'s shape.
pub fn layernorm(ctx: &GpuContext, x: &Tensor, weight: &Tensor, bias: &Tensor, eps: f32) -> GpuResult<Tensor> {
    let out = Tensor::empty(ctx, "layernorm", x.shape(), DType::F32)?;
    layernorm_into(ctx, x, weight, bias, eps, &out)?;
    Ok(out)
}

/// [`layernorm`] into an existing f32 tensor `out` with `x`'s element count.
pub fn layernorm_into(ctx: &GpuContext, x: &Tensor, weight: &Tensor, bias: &Tensor, eps: f32, out: &Tensor) -> GpuResult<()> {
    const OP: &str = "layernorm";
    check::out_numel(OP, out, x.numel())?;
    check::f32(OP, "x", x)?;
    check::f32(OP, "weight", weight)?;
    check::f32(OP, "bias", bias)?;
    let dim = *x.shape().last().ok_or(shape_err(OP, "x has no axes".into()))?;
    if weight.numel() != dim || bias.numel() != dim {
        return Err(shape_err(OP, format!("x {:?}: weight {:?} and bias {:?} must have {dim} elements", x.shape(), weight.shape(), bias.shape())));
    }
    let rows = x.numel() / dim.max(1);
    let p = NormParams { rows: rows as u32, dim: dim as u32, eps, _pad: 0 };
    let groups = groups_2d(rows as u32, ctx.limits().max_compute_workgroups_per_dimension);
    ctx.dispatch(&Kernel::new("norm", "layernorm"), bytemuck::bytes_of(&p), &[x.buffer(), weight.buffer(), bias.buffer(), out.buffer()], groups)
}
