//! The projective resample kernel (`shaders/warp.wgsl`): crop + rotate + scale an image region in
//! one pass (affine), or a plane seen in perspective (homography), bilinear, zero outside,
//! multi-channel f32 or packed RGBA8. Used for the search area's rotation by yaw and the query's
//! ground-plane rectification for retrieval. CPU reference in [`crate::cpu::warp`].

use bytemuck::{Pod, Zeroable};

use super::check::{self, shape_err};
use super::{DType, GpuContext, GpuResult, Kernel, Tensor};
use crate::cpu::warp::{affine_to_projective, AffineF32, ProjectiveF32};

/// Workgroup edge of both entry points (16 × 16 invocations).
const WG: u32 = 16;

/// Uniform of `warp.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, Debug)]
pub struct WarpParams {
    /// Source width, pixels.
    pub in_w: u32,
    /// Source height, pixels.
    pub in_h: u32,
    /// Output width, pixels.
    pub out_w: u32,
    /// Output height, pixels.
    pub out_h: u32,
    /// Planes (f32 entry only).
    pub channels: u32,
    /// Padding.
    pub _pad: [u32; 3],
    /// First matrix row (a00, a01, a02, unused).
    pub row0: [f32; 4],
    /// Second matrix row (a10, a11, a12, unused).
    pub row1: [f32; 4],
    /// Third matrix row (a20, a21, a22, unused); (0, 0, 1) for an affine map.
    pub row2: [f32; 4],
}

fn params(in_w: usize, in_h: usize, channels: usize, m: &ProjectiveF32, out_w: usize, out_h: usize) -> WarpParams {
    WarpParams {
        in_w: in_w as u32,
        in_h: in_h as u32,
        out_w: out_w as u32,
        out_h: out_h as u32,
        channels: channels as u32,
        _pad: [0; 3],
        row0: [m[0][0], m[0][1], m[0][2], 0.0],
        row1: [m[1][0], m[1][1], m[1][2], 0.0],
        row2: [m[2][0], m[2][1], m[2][2], 0.0],
    }
}

/// Resamples `src` (f32, shape `[channels, in_h, in_w]`) into a new `[channels, out_h, out_w]`
/// tensor: output pixel centre (u+0.5, v+0.5) samples the source at `m · (u+0.5, v+0.5, 1)`.
pub fn warp_f32(ctx: &GpuContext, src: &Tensor, m: &AffineF32, out_w: usize, out_h: usize) -> GpuResult<Tensor> {
    warp_f32_projective(ctx, src, &affine_to_projective(m), out_w, out_h)
}

/// [`warp_f32`] into an existing `[channels, out_h, out_w]` f32 tensor (every element written).
pub fn warp_f32_into(ctx: &GpuContext, src: &Tensor, m: &AffineF32, out: &Tensor) -> GpuResult<()> {
    warp_f32_projective_into(ctx, src, &affine_to_projective(m), out)
}

/// [`warp_f32`] through a projective map `m` (output pixel → source pixel, continuous
/// coordinates): output pixel centre q samples the source at `(m0·q, m1·q) / (m2·q)`, zero where
/// `m2·q ≤ 0`.
pub fn warp_f32_projective(ctx: &GpuContext, src: &Tensor, m: &ProjectiveF32, out_w: usize, out_h: usize) -> GpuResult<Tensor> {
    let c = src.shape().first().copied().unwrap_or(0);
    let out = Tensor::empty(ctx, "warp_f32 out", &[c, out_h, out_w], DType::F32)?;
    warp_f32_projective_into(ctx, src, m, &out)?;
    Ok(out)
}

/// [`warp_f32_projective`] into an existing `[channels, out_h, out_w]` f32 tensor.
pub fn warp_f32_projective_into(ctx: &GpuContext, src: &Tensor, m: &ProjectiveF32, out: &Tensor) -> GpuResult<()> {
    let s = src.shape();
    if s.len() != 3 {
        return Err(shape_err("warp_f32", format!("expected [channels, h, w], got {s:?}")));
    }
    let (c, h, w) = (s[0], s[1], s[2]);
    check::f32("warp_f32", "src", src)?;
    let o = out.shape();
    if o.len() != 3 || o[0] != c {
        return Err(shape_err("warp_f32", format!("output must be [{c}, out_h, out_w], got {o:?}")));
    }
    check::f32("warp_f32", "output", out)?;
    let (out_h, out_w) = (o[1], o[2]);
    let p = params(w, h, c, m, out_w, out_h);
    let groups = [(out_w as u32).div_ceil(WG), (out_h as u32).div_ceil(WG), 1];
    ctx.dispatch(&Kernel::new("warp", "warp_f32"), bytemuck::bytes_of(&p), &[src.buffer(), out.buffer()], groups)
}

/// Resamples packed RGBA8 words (u32 tensor `[in_h, in_w]`, R in the low byte) into a new
/// `[out_h, out_w]` u32 tensor, each byte bilinear and rounded half up.
pub fn warp_rgba8(ctx: &GpuContext, src: &Tensor, m: &AffineF32, out_w: usize, out_h: usize) -> GpuResult<Tensor> {
    let out = Tensor::empty(ctx, "warp_rgba8 out", &[out_h, out_w], DType::U32)?;
    warp_rgba8_into(ctx, src, m, &out)?;
    Ok(out)
}

/// [`warp_rgba8`] into an existing `[out_h, out_w]` u32 tensor (every element written).
pub fn warp_rgba8_into(ctx: &GpuContext, src: &Tensor, m: &AffineF32, out: &Tensor) -> GpuResult<()> {
    let s = src.shape();
    if s.len() != 2 {
        return Err(shape_err("warp_rgba8", format!("expected [h, w], got {s:?}")));
    }
    let (h, w) = (s[0], s[1]);
    check::exact("warp_rgba8", "src", src, DType::U32, s)?;
    let o = out.shape();
    if o.len() != 2 {
        return Err(shape_err("warp_rgba8", format!("output must be [out_h, out_w], got {o:?}")));
    }
    check::exact("warp_rgba8", "output", out, DType::U32, o)?;
    let (out_h, out_w) = (o[0], o[1]);
    let p = params(w, h, 4, &affine_to_projective(m), out_w, out_h);
    let groups = [(out_w as u32).div_ceil(WG), (out_h as u32).div_ceil(WG), 1];
    ctx.dispatch(&Kernel::new("warp", "warp_rgba8"), bytemuck::bytes_of(&p), &[src.buffer(), out.buffer()], groups)
}
