//! Multi-head scaled-dot-product attention with a tiled online softmax
//! (`shaders/attention.wgsl`); CPU reference in [`crate::cpu::attention`].

use bytemuck::{Pod, Zeroable};

use super::norm::{expect_f32, expect_out};
use super::{DType, GpuContext, GpuError, GpuResult, Kernel, Tensor};

/// Queries per workgroup (`WQ` in the shader).
const WQ: usize = 64;
/// Largest head dimension the shader's private arrays hold (`DH_MAX` in the shader).
pub const MAX_HEAD_DIM: usize = 128;

/// Uniform of `attention.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, Debug)]
pub struct AttentionParams {
    /// Batch.
    pub b: u32,
    /// Tokens.
    pub n: u32,
    /// Heads.
    pub heads: u32,
    /// Head dimension.
    pub dh: u32,
    /// Score scale (usually `dh^-0.5`).
    pub scale: f32,
    /// First key of this pass.
    pub k_begin: u32,
    /// One past the last key of this pass.
    pub k_end: u32,
    /// Bit 0: first pass (state starts empty, else read from `out` and `ml`);
    /// bit 1: last pass (the output is normalised).
    pub flags: u32,
}

/// Loop iterations one invocation may run on lavapipe: Mesa 22.3's gallivm counts every loop
/// back-edge of an invocation against 65535 and silently exits the loops after that. Half of
/// it, as the per-pass budget, leaves room for the setup loops.
const LOOP_BUDGET: usize = 32768;
/// Keys per workgroup-memory tile (`TK` in the shader).
const TK: usize = 16;

/// Keys one pass may cover within [`LOOP_BUDGET`]: per key the dot product and the value update
/// (`Dh/4` iterations each) and two key loops; per tile the rescale and the cooperative load.
pub fn keys_per_pass(dh: usize) -> usize {
    let dh4 = dh / 4;
    let per_tile = TK * (2 * dh4 + 2) + dh4 + (TK * dh4).div_ceil(WQ) + 1;
    ((LOOP_BUDGET / per_tile) * TK).max(TK)
}

/// Self-attention straight from a qkv Linear output.
///
/// `qkv` is `[B, N, 3*heads*Dh]` (or any shape with that element order, i.e.
/// `[B, N, 3, heads, Dh]` as DINOv2's `attn.qkv` produces); the result is `[B, N, heads*Dh]`,
/// the heads concatenated, ready for the output projection. `scale` defaults to `Dh^-0.5`.
/// Dh must be a multiple of 4 and at most [`MAX_HEAD_DIM`]. The N×N scores are never stored:
/// device memory is the input, the output and a running (max, sum) pair per query and head.
pub fn attention_qkv(ctx: &GpuContext, qkv: &Tensor, heads: usize, scale: Option<f32>) -> GpuResult<Tensor> {
    let (b, n, dh) = attention_dims(qkv, heads)?;
    let out = Tensor::empty(ctx, "attention_qkv", &[b, n, heads * dh], DType::F32)?;
    attention_qkv_into(ctx, qkv, heads, scale, &out)?;
    Ok(out)
}

/// `(B, N, Dh)` of a qkv tensor, checked.
fn attention_dims(qkv: &Tensor, heads: usize) -> GpuResult<(usize, usize, usize)> {
    const OP: &str = "attention_qkv";
    expect_f32(OP, "qkv", qkv)?;
    let s = qkv.shape();
    let (b, n, width) = match s.len() {
        3 => (s[0], s[1], s[2]),
        5 if s[2] == 3 && s[3] == heads => (s[0], s[1], 3 * s[3] * s[4]),
        _ => return Err(GpuError::Shape { op: OP, message: format!("qkv must be [B, N, 3*H*Dh] or [B, N, 3, H={heads}, Dh], got {s:?}") }),
    };
    if heads == 0 || width % (3 * heads) != 0 {
        return Err(GpuError::Shape { op: OP, message: format!("qkv width {width} is not 3 * heads ({heads}) * Dh") });
    }
    let dh = width / (3 * heads);
    if dh == 0 || dh > MAX_HEAD_DIM || dh % 4 != 0 {
        return Err(GpuError::Shape { op: OP, message: format!("head dimension {dh} must be a multiple of 4 in 4..={MAX_HEAD_DIM}") });
    }
    if n == 0 {
        return Err(GpuError::Shape { op: OP, message: format!("qkv {s:?} has no tokens") });
    }
    Ok((b, n, dh))
}

/// [`attention_qkv`] into an existing f32 tensor `out` with `B*N*heads*Dh` elements.
pub fn attention_qkv_into(ctx: &GpuContext, qkv: &Tensor, heads: usize, scale: Option<f32>, out: &Tensor) -> GpuResult<()> {
    const OP: &str = "attention_qkv";
    let (b, n, dh) = attention_dims(qkv, heads)?;
    expect_out(OP, out, b * n * heads * dh)?;
    let ml = Tensor::empty(ctx, "attention m,l", &[b, n, heads, 2], DType::F32)?;
    let mut p = AttentionParams {
        b: b as u32,
        n: n as u32,
        heads: heads as u32,
        dh: dh as u32,
        scale: scale.unwrap_or(1.0 / (dh as f32).sqrt()),
        k_begin: 0,
        k_end: 0,
        flags: 0,
    };
    let groups = [n.div_ceil(WQ) as u32, heads as u32, b as u32];
    let step = keys_per_pass(dh);
    let mut batch = ctx.batch();
    let pass = Kernel::new("attention", "attention_pass");
    for k0 in (0..n).step_by(step) {
        p.k_begin = k0 as u32;
        p.k_end = (k0 + step).min(n) as u32;
        p.flags = (k0 == 0) as u32 | (((k0 + step >= n) as u32) << 1);
        batch.dispatch(&pass, bytemuck::bytes_of(&p), &[qkv.buffer(), out.buffer(), ml.buffer()], groups)?;
    }
    batch.submit();
    Ok(())
}
