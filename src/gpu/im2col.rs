//! im2col patch extraction for a strided-convolution patch embedding (`shaders/im2col.wgsl`);
//! CPU reference in [`crate::cpu::im2col`].

use bytemuck::{Pod, Zeroable};

use super::check::{self, shape_err};
use super::{groups_2d, groups_for, DType, GpuContext, GpuResult, Kernel, Tensor};

const WG: usize = 256;

/// Uniform of `im2col.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, Debug)]
pub struct Im2colParams {
    /// Batch.
    pub b: u32,
    /// Channels.
    pub c: u32,
    /// Input height, pixels.
    pub h: u32,
    /// Input width, pixels.
    pub w: u32,
    /// Patch side (= kernel = stride), pixels.
    pub patch: u32,
    /// Patch rows, `h / patch`.
    pub gh: u32,
    /// Patch columns, `w / patch`.
    pub gw: u32,
    /// Padding to 32 bytes.
    pub _pad: u32,
}

/// Patches of `x [B, C, H, W]` as rows: `[B, (H/p)*(W/p), C*p*p]`, patches row-major over the
/// grid, columns in `(c, ky, kx)` order, so that a Conv2d(kernel = stride = p) with weight
/// `[D, C, p, p]` is `matmul(im2col(x), W.reshape(D, C*p*p)^T) + bias`. Pixels beyond the last
/// whole patch are dropped, as Conv2d does.
pub fn im2col(ctx: &GpuContext, x: &Tensor, patch: usize) -> GpuResult<Tensor> {
    let shape = im2col_shape(x.shape(), patch)?;
    let out = Tensor::empty(ctx, "im2col", &shape, DType::F32)?;
    im2col_into(ctx, x, patch, &out)?;
    Ok(out)
}

/// Shape `[B, (H/p)*(W/p), C*p*p]` of [`im2col`] for an input of shape `[B, C, H, W]`.
pub fn im2col_shape(x: &[usize], patch: usize) -> GpuResult<[usize; 3]> {
    const OP: &str = "im2col";
    let &[b, c, h, w] = x else {
        return Err(shape_err(OP, format!("x must be [B, C, H, W], got {x:?}")));
    };
    if patch == 0 || h < patch || w < patch {
        return Err(shape_err(OP, format!("patch {patch} does not fit x {x:?}")));
    }
    Ok([b, (h / patch) * (w / patch), c * patch * patch])
}

/// [`im2col`] into an existing f32 tensor `out` of [`im2col_shape`]'s element count.
pub fn im2col_into(ctx: &GpuContext, x: &Tensor, patch: usize, out: &Tensor) -> GpuResult<()> {
    const OP: &str = "im2col";
    let shape = im2col_shape(x.shape(), patch)?;
    check::out_numel(OP, out, shape.iter().product())?;
    check::f32(OP, "x", x)?;
    let (b, c, h, w) = (x.shape()[0], x.shape()[1], x.shape()[2], x.shape()[3]); // 4 axes: checked above
    let (gh, gw) = (h / patch, w / patch);
    let p = Im2colParams { b: b as u32, c: c as u32, h: h as u32, w: w as u32, patch: patch as u32, gh: gh as u32, gw: gw as u32, _pad: 0 };
    let groups = groups_2d(groups_for(out.numel(), WG), ctx.limits().max_compute_workgroups_per_dimension);
    ctx.dispatch(&Kernel::new("im2col", "im2col"), bytemuck::bytes_of(&p), &[x.buffer(), out.buffer()], groups)
}
