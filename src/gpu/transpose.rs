//! Layout changes between NCHW feature maps and token matrices (`shaders/transpose.wgsl`), with
//! a channel offset on the token side so that concatenating feature maps along channels into
//! one token matrix is free (RoMa's coordinate decoder tokenises `cat(GP posterior, features)`).
//! CPU reference in [`crate::cpu::transpose`].

use bytemuck::{Pod, Zeroable};

use super::check::{self, shape_err};
use super::{groups_2d, groups_for, DType, GpuContext, GpuResult, Kernel, Tensor};

/// Workgroup size of both entry points (`WG` in the shader).
const WG: usize = 256;
const OP: &str = "transpose";

/// Uniform of `transpose.wgsl` (see the WGSL `Params`).
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, Debug, Default)]
pub struct TransposeParams {
    /// Batch.
    pub b: u32,
    /// Channels of the NCHW side.
    pub c: u32,
    /// Spatial cells H·W (tokens per batch item).
    pub hw: u32,
    /// Row length of the token matrix.
    pub ctot: u32,
    /// First token column of the channel slice.
    pub c0: u32,
    /// Padding to 32 bytes.
    pub _pad: [u32; 3],
}

fn tokens(what: &str, t: &Tensor) -> GpuResult<(usize, usize, usize)> {
    match *t.shape() {
        [b, n, c] if t.dtype() == DType::F32 && b * n * c > 0 => Ok((b, n, c)),
        _ => Err(shape_err(OP, format!("{what} must be a non-empty f32 [B, N, C], got {:?} {:?}", t.dtype(), t.shape()))),
    }
}

fn run(ctx: &GpuContext, entry: &'static str, p: TransposeParams, src: &Tensor, dst: &Tensor) -> GpuResult<()> {
    let n = p.b as usize * p.c as usize * p.hw as usize;
    let groups = groups_2d(groups_for(n, WG), ctx.limits().max_compute_workgroups_per_dimension);
    ctx.dispatch(&Kernel::new("transpose", entry), bytemuck::bytes_of(&p), &[src.buffer(), dst.buffer()], groups)
}

/// Writes `x` `[B, C, H, W]` into columns `c0..c0 + C` of the token matrix `out`
/// `[B, H·W, Ctot]` (token `r·W + c` is cell (c, r)); the other columns are left as they are.
pub fn nchw_to_tokens_into(ctx: &GpuContext, x: &Tensor, out: &Tensor, c0: usize) -> GpuResult<()> {
    let [b, c, h, w] = check::nchw(OP, "x", x)?;
    let (ob, on, ctot) = tokens("out", out)?;
    if ob != b || on != h * w || c0 + c > ctot {
        return Err(shape_err(OP, format!("x {:?} does not fit out {:?} at channel offset {c0}", x.shape(), out.shape())));
    }
    let p = TransposeParams { b: b as u32, c: c as u32, hw: (h * w) as u32, ctot: ctot as u32, c0: c0 as u32, _pad: [0; 3] };
    run(ctx, "nchw_to_tokens", p, x, out)
}

/// `x` `[B, C, H, W]` as a new token matrix `[B, H·W, C]`.
pub fn nchw_to_tokens(ctx: &GpuContext, x: &Tensor) -> GpuResult<Tensor> {
    let [b, c, h, w] = check::nchw(OP, "x", x)?;
    let out = Tensor::empty(ctx, "nchw_to_tokens", &[b, h * w, c], DType::F32)?;
    nchw_to_tokens_into(ctx, x, &out, 0)?;
    Ok(out)
}

/// Columns `c0..c0 + C` of the token matrix `t` `[B, H·W, Ctot]` into `out` `[B, C, H, W]`.
pub fn tokens_to_nchw_into(ctx: &GpuContext, t: &Tensor, c0: usize, out: &Tensor) -> GpuResult<()> {
    let (b, n, ctot) = tokens("tokens", t)?;
    let [ob, c, h, w] = check::nchw(OP, "out", out)?;
    if ob != b || n != h * w || c0 + c > ctot {
        return Err(shape_err(OP, format!("out {:?} does not match tokens {:?} at channel offset {c0}", out.shape(), t.shape())));
    }
    let p = TransposeParams { b: b as u32, c: c as u32, hw: n as u32, ctot: ctot as u32, c0: c0 as u32, _pad: [0; 3] };
    run(ctx, "tokens_to_nchw", p, t, out)
}

/// Columns `c0..c0 + c` of the token matrix `t` `[B, h·w, Ctot]` as a new `[B, c, h, w]`.
pub fn tokens_to_nchw(ctx: &GpuContext, t: &Tensor, c0: usize, c: usize, h: usize, w: usize) -> GpuResult<Tensor> {
    let b = tokens("tokens", t)?.0;
    let out = Tensor::empty(ctx, "tokens_to_nchw", &[b, c, h, w], DType::F32)?;
    tokens_to_nchw_into(ctx, t, c0, &out)?;
    Ok(out)
}
