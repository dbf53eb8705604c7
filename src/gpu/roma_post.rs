//! Pre- and post-processing kernels of the RoMa matcher (`shaders/roma_post.wgsl`); CPU
//! reference in [`crate::cpu::roma_post`].
//!
//! - [`quantize_u8`]: round to the nearest of the 256 levels `k/255` (half up) and saturate,
//!   as PIL's 8-bit resampling does after each pass.
//! - [`finalize`]: the tail of romatch's `RegressionMatcher.match` (attenuated certainty,
//!   sigmoid, out-of-image warps get certainty 0, clamp, symmetric layout).

use bytemuck::{Pod, Zeroable};

use super::check::{self, shape_err};
use super::{groups_2d, groups_for, DType, GpuContext, GpuResult, Kernel, Tensor};

/// Workgroup size of every entry point of `roma_post.wgsl`.
const WG: usize = 256;

/// Uniform of `roma_post.wgsl` (see the WGSL `Params`).
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, Debug, Default)]
pub struct RomaPostParams {
    /// Element count (quantize) or batch (finalize).
    pub n: u32,
    /// Height h (finalize).
    pub m: u32,
    /// Width w (finalize).
    pub k: u32,
    /// 1 when finalize subtracts the attenuation.
    pub att_on: u32,
}

fn groups(ctx: &GpuContext, n: usize) -> [u32; 3] {
    groups_2d(groups_for(n, WG), ctx.limits().max_compute_workgroups_per_dimension)
}

/// `clamp(floor(x·255 + 0.5), 0, 255) / 255` elementwise: `x` in [0, 1] becomes the nearest
/// 8-bit level (ties up, PIL's fixed-point rounding), values outside saturate. Any shape.
pub fn quantize_u8(ctx: &GpuContext, x: &Tensor) -> GpuResult<Tensor> {
    const OP: &str = "roma_post::quantize_u8";
    check::nonempty_f32(OP, "x", x)?;
    let out = Tensor::empty(ctx, "quantize_u8", x.shape(), DType::F32)?;
    quantize_u8_into(ctx, x, &out)?;
    Ok(out)
}

/// [`quantize_u8`] into an existing f32 tensor of `x`'s shape.
pub fn quantize_u8_into(ctx: &GpuContext, x: &Tensor, out: &Tensor) -> GpuResult<()> {
    const OP: &str = "roma_post::quantize_u8";
    check::nonempty_f32(OP, "x", x)?;
    check::out(OP, out, x.shape())?;
    let p = RomaPostParams { n: x.numel() as u32, ..Default::default() };
    ctx.dispatch(&Kernel::new("roma_post", "quantize_u8"), bytemuck::bytes_of(&p), &[x.buffer(), out.buffer()], groups(ctx, x.numel()))
}

/// The final warp and certainty of romatch's `RegressionMatcher.match` from the finest flow
/// `[B, 2, h, w]` (normalised, x first), its certainty logits `[B, 1, h, w]` and, when
/// `attenuation` is given, the coarse stride-16 certainty logits already upsampled to
/// `[B, 1, h, w]`: `c = sigmoid(logit − 0.5·a·(a < 0))`, `c = 0` where `|flow_x| > 1` or
/// `|flow_y| > 1`, flow clamped to [−1, 1].
///
/// Returns `(warp [h, B·w, 4], certainty [h, B·w])`: batch k fills columns `k·w .. (k+1)·w`;
/// batch 0 is `(xA, yA, xB, yB) = (grid, flow)`, batch 1 (the symmetric B→A pass) is
/// `(flow, grid)`, the grid being pixel centres `(−1 + (2c+1)/w, −1 + (2r+1)/h)`. B is 1 or 2.
pub fn finalize(ctx: &GpuContext, flow: &Tensor, certainty: &Tensor, attenuation: Option<&Tensor>) -> GpuResult<(Tensor, Tensor)> {
    let (b, h, w) = finalize_dims(flow)?;
    let warp = Tensor::empty(ctx, "roma warp", &[h, b * w, 4], DType::F32)?;
    let cert = Tensor::empty(ctx, "roma certainty", &[h, b * w], DType::F32)?;
    finalize_into(ctx, flow, certainty, attenuation, &warp, &cert)?;
    Ok((warp, cert))
}

fn finalize_dims(flow: &Tensor) -> GpuResult<(usize, usize, usize)> {
    const OP: &str = "roma_post::finalize";
    check::nonempty_f32(OP, "flow", flow)?;
    let &[b, two, h, w] = flow.shape() else {
        return Err(shape_err(OP, format!("flow must be [B, 2, h, w], got {:?}", flow.shape())));
    };
    if two != 2 || !(b == 1 || b == 2) {
        return Err(shape_err(OP, format!("flow must be [B, 2, h, w] with B = 1 or 2, got {:?}", flow.shape())));
    }
    Ok((b, h, w))
}

/// [`finalize`] into existing f32 tensors `warp` `[h, B·w, 4]` and `cert` `[h, B·w]`.
pub fn finalize_into(ctx: &GpuContext, flow: &Tensor, certainty: &Tensor, attenuation: Option<&Tensor>, warp: &Tensor, cert: &Tensor) -> GpuResult<()> {
    const OP: &str = "roma_post::finalize";
    let (b, h, w) = finalize_dims(flow)?;
    check::nonempty_f32(OP, "certainty", certainty)?;
    if certainty.shape() != [b, 1, h, w] {
        return Err(shape_err(OP, format!("certainty must be {:?}, got {:?}", [b, 1, h, w], certainty.shape())));
    }
    if let Some(a) = attenuation {
        check::nonempty_f32(OP, "attenuation", a)?;
        if a.shape() != [b, 1, h, w] {
            return Err(shape_err(OP, format!("attenuation must be {:?}, got {:?}", [b, 1, h, w], a.shape())));
        }
    }
    check::out(OP, warp, &[h, b * w, 4])?;
    check::out(OP, cert, &[h, b * w])?;
    let p = RomaPostParams { n: b as u32, m: h as u32, k: w as u32, att_on: attenuation.is_some() as u32 };
    // Without attenuation the binding is still declared: bind the certainty again (read only).
    let att = attenuation.unwrap_or(certainty);
    ctx.dispatch(
        &Kernel::new("roma_post", "finalize"),
        bytemuck::bytes_of(&p),
        &[flow.buffer(), certainty.buffer(), att.buffer(), warp.buffer(), cert.buffer()],
        groups(ctx, b * h * w),
    )
}
