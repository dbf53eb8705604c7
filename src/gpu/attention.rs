//! Multi-head scaled-dot-product attention with a tiled online softmax
//! (`shaders/attention.wgsl`); CPU reference in [`crate::cpu::attention`].

use bytemuck::{Pod, Zeroable};

use super::check::{self, shape_err};
use super::{DType, GpuContext, GpuResult, Kernel, Tensor};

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

/// Keys per chunk of the Dh = 64 kernel (`KC` in the shader).
const KC: usize = 8;

/// Keys one pass may cover within the loop budget of lavapipe (32768 iterations). Generic kernel: per key the dot product and
/// the value update (`Dh/4` iterations each) and two key loops; per tile the rescale and the
/// cooperative load. Dh = 64 kernel (unrolled): per chunk of `KC` keys two key loops and the
/// chunk loop.
pub fn keys_per_pass(dh: usize) -> usize {
    if dh == 64 {
        return (LOOP_BUDGET / (2 * KC + 1)) * KC;
    }
    let dh4 = dh / 4;
    let per_tile = TK * (2 * dh4 + 2) + dh4 + (TK * dh4).div_ceil(WQ) + 1;
    ((LOOP_BUDGET / per_tile) * TK).max(TK)
}

/// Lanes the subgroup kernel (`shaders/attention_sg.wgsl`) broadcasts from.
const SG_LANES: u32 = 8;

/// Whether `attention_sg.wgsl` can run here: subgroups enabled and never narrower than 8 lanes.
pub fn subgroup_kernel_available(ctx: &GpuContext) -> bool {
    ctx.has_subgroups() && ctx.adapter_info().subgroup_min_size >= SG_LANES
}

/// Overrides of the automatic choices of [`attention_qkv`], for tests and benchmarks.
/// `Default` = automatic.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct AttentionTuning {
    /// At most this many keys per pass (rounded down to a multiple of 16, at least 16; never
    /// more than [`keys_per_pass`]), to exercise the state carried between passes.
    pub max_keys_per_pass: Option<usize>,
    /// Use (true) or avoid (false) the subgroup kernel at Dh = 64; `None`: use it where
    /// [`subgroup_kernel_available`]. Asking for it where unavailable is an error.
    pub subgroups: Option<bool>,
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
    check::f32(OP, "qkv", qkv)?;
    let s = qkv.shape();
    let (b, n, width) = match s.len() {
        3 => (s[0], s[1], s[2]),
        5 if s[2] == 3 && s[3] == heads => (s[0], s[1], 3 * s[3] * s[4]),
        _ => return Err(shape_err(OP, format!("qkv must be [B, N, 3*H*Dh] or [B, N, 3, H={heads}, Dh], got {s:?}"))),
    };
    if heads == 0 || width % (3 * heads) != 0 {
        return Err(shape_err(OP, format!("qkv width {width} is not 3 * heads ({heads}) * Dh")));
    }
    let dh = width / (3 * heads);
    if dh == 0 || dh > MAX_HEAD_DIM || !dh.is_multiple_of(4) {
        return Err(shape_err(OP, format!("head dimension {dh} must be a multiple of 4 in 4..={MAX_HEAD_DIM}")));
    }
    if n == 0 {
        return Err(shape_err(OP, format!("qkv {s:?} has no tokens")));
    }
    Ok((b, n, dh))
}

/// [`attention_qkv`] into an existing f32 tensor `out` with `B*N*heads*Dh` elements.
pub fn attention_qkv_into(ctx: &GpuContext, qkv: &Tensor, heads: usize, scale: Option<f32>, out: &Tensor) -> GpuResult<()> {
    attention_qkv_into_with(ctx, qkv, heads, scale, out, &AttentionTuning::default())
}

/// [`attention_qkv_into`] with the kernel choice and pass size overridable ([`AttentionTuning`]).
pub fn attention_qkv_into_with(ctx: &GpuContext, qkv: &Tensor, heads: usize, scale: Option<f32>, out: &Tensor, tuning: &AttentionTuning) -> GpuResult<()> {
    const OP: &str = "attention_qkv";
    let (b, n, dh) = attention_dims(qkv, heads)?;
    check::out_numel(OP, out, b * n * heads * dh)?;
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
    let step = match tuning.max_keys_per_pass {
        Some(k) => (k / TK * TK).max(TK).min(keys_per_pass(dh)),
        None => keys_per_pass(dh),
    };
    let mut batch = ctx.batch();
    // Dh = 64 (every published DINOv2) has unrolled kernels without workgroup memory; with
    // subgroups of at least 8 lanes, K/V rows are shared through subgroupBroadcast.
    let available = subgroup_kernel_available(ctx);
    let sg = tuning.subgroups.unwrap_or(available);
    if sg && !available {
        return Err(shape_err(OP, format!("the subgroup kernel needs subgroups of at least {SG_LANES} lanes (adapter: {})", ctx.adapter_label())));
    }
    let pass = match (dh, sg) {
        (64, true) => Kernel::new("attention_sg", "attention_sg_d64"),
        (64, false) => Kernel::new("attention", "attention_pass_d64"),
        _ => Kernel::new("attention", "attention_pass"),
    };
    for k0 in (0..n).step_by(step) {
        p.k_begin = k0 as u32;
        p.k_end = (k0 + step).min(n) as u32;
        p.flags = (k0 == 0) as u32 | (((k0 + step >= n) as u32) << 1);
        batch.dispatch(&pass, bytemuck::bytes_of(&p), &[qkv.buffer(), out.buffer(), ml.buffer()], groups)?;
    }
    batch.submit();
    Ok(())
}
