//! Dtype conversion (`shaders/cast.wgsl`): packed f16 widened to f32 on the device. CPU
//! reference in [`crate::cpu::cast`].

use bytemuck::{Pod, Zeroable};

use super::{groups_2d, groups_for, DType, GpuContext, GpuError, GpuResult, Kernel, Tensor};

/// Workgroup size of `cast.wgsl`.
const WG: usize = 256;

/// Uniform of `cast.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, Debug, Default)]
pub struct CastParams {
    /// Element count.
    pub n: u32,
    /// Padding to 16 bytes.
    pub _pad: [u32; 3],
}

/// Widens the f16 tensor `src` into the f32 tensor `out` (same element count, any shapes):
/// exact (every f16 is an f32).
pub fn f16_to_f32_into(ctx: &GpuContext, src: &Tensor, out: &Tensor) -> GpuResult<()> {
    if src.dtype() != DType::F16 || out.dtype() != DType::F32 || src.numel() != out.numel() {
        return Err(GpuError::Shape {
            op: "cast::f16_to_f32",
            message: format!("src must be f16 and out f32 with the same element count, got {:?} {:?} and {:?} {:?}", src.dtype(), src.shape(), out.dtype(), out.shape()),
        });
    }
    let n = src.numel();
    let p = CastParams { n: n as u32, _pad: [0; 3] };
    let groups = groups_2d(groups_for(n, WG), ctx.limits().max_compute_workgroups_per_dimension);
    ctx.dispatch(&Kernel::new("cast", "f16_to_f32"), bytemuck::bytes_of(&p), &[src.buffer(), out.buffer()], groups)
}

/// `t` as an f32 tensor: `t` itself when it is f32, else a widened copy of its f16 values
/// (same shape). Errors for u32 tensors.
pub fn to_f32(ctx: &GpuContext, t: &Tensor) -> GpuResult<Tensor> {
    match t.dtype() {
        DType::F32 => Ok(t.clone()),
        DType::F16 => {
            let out = Tensor::empty(ctx, "f16 widened", t.shape(), DType::F32)?;
            f16_to_f32_into(ctx, t, &out)?;
            Ok(out)
        }
        DType::U32 => Err(GpuError::Shape { op: "cast::to_f32", message: format!("tensor {:?} is u32", t.shape()) }),
    }
}
