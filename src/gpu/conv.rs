//! 2-D convolutions and max-pool over NCHW f32 tensors (`shaders/conv.wgsl`), the CNN layers of
//! the RoMa matcher; CPU reference in [`crate::cpu::conv`].
//!
//! - [`conv2d`]: dense `k×k` convolution, stride 1, zero padding `k/2` on every side (PyTorch
//!   `nn.Conv2d(cin, cout, k, padding=k//2)`), with bias and an optional fused ReLU: RoMa's
//!   VGG19-BN 3×3 convs (BatchNorm folded into weight and bias by
//!   `weights-tools/convert_roma.py`, then ReLU), the 1×1 projections and refiner convs.
//! - [`depthwise_conv2d`]: `groups = channels`, one `k×k` filter per channel (RoMa's refiner
//!   blocks: depthwise 5×5, folded BatchNorm, ReLU).
//! - [`max_pool2x2`]: `nn.MaxPool2d(2, 2)` (floor output size).
//!
//! The 3×3 conv is a direct kernel, not im2col + [`super::matmul::matmul`]: im2col would
//! materialise `9·cin·H·W` values (at RoMa's fine pass, 864² pixels × 64 channels × 9 × 4 B ≈
//! 1.7 GB per image, past both the binding limit and the paper's 1174.7 MB peak), and with
//! `matmul`'s layout the per-output-channel bias would not be the per-column bias it fuses.

use bytemuck::{Pod, Zeroable};

use super::{groups_2d, groups_for, DType, GpuContext, GpuError, GpuResult, Kernel, Tensor};

/// Workgroup size of `conv.wgsl` (`WG`).
const WG: usize = 64;
/// Output channels per invocation of `conv2d` (`CO_BLOCK` in the shader).
const CO_BLOCK: usize = 8;

/// Uniform of `conv.wgsl` (see the WGSL `Params`).
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, Debug, Default)]
pub struct ConvParams {
    /// Batch size.
    pub batch: u32,
    /// Input channels.
    pub cin: u32,
    /// Output channels.
    pub cout: u32,
    /// Input height, pixels.
    pub h: u32,
    /// Input width, pixels.
    pub w: u32,
    /// `ceil(cout / 8)` (dense conv only).
    pub co_groups: u32,
    /// Output height, pixels.
    pub out_h: u32,
    /// Output width, pixels.
    pub out_w: u32,
}

/// Options of [`conv2d`] and [`depthwise_conv2d`]. `Default`: no activation.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ConvOpts {
    /// Apply ReLU after the bias (the ReLU after a folded BatchNorm).
    pub relu: bool,
}

fn err(op: &'static str, message: String) -> GpuError {
    GpuError::Shape { op, message }
}

/// `[B, C, H, W]` of an f32 tensor, or an error naming `what`.
fn nchw(op: &'static str, what: &str, t: &Tensor) -> GpuResult<[usize; 4]> {
    match *t.shape() {
        [b, c, h, w] if t.dtype() == DType::F32 && b * c * h * w > 0 => Ok([b, c, h, w]),
        _ => Err(err(op, format!("{what} must be a non-empty f32 [B, C, H, W], got {:?} {:?}", t.dtype(), t.shape()))),
    }
}

fn check_out(op: &'static str, out: &Tensor, want: &[usize]) -> GpuResult<()> {
    if out.dtype() != DType::F32 || out.shape() != want {
        return Err(err(op, format!("output must be f32 {want:?}, got {:?} {:?}", out.dtype(), out.shape())));
    }
    Ok(())
}

/// Checks `weight` `[cout, cin_per_group, k, k]` (k odd) and `bias` `[cout]`; returns `(cout, k)`.
fn check_filter(op: &'static str, weight: &Tensor, bias: &Tensor, cin_per_group: usize) -> GpuResult<(usize, usize)> {
    let (cout, k) = match *weight.shape() {
        [co, ci, kh, kw] if weight.dtype() == DType::F32 && ci == cin_per_group && kh == kw && kh % 2 == 1 && co > 0 => (co, kh),
        _ => {
            return Err(err(
                op,
                format!("weight must be f32 [cout, {cin_per_group}, k, k] with k odd, got {:?} {:?}", weight.dtype(), weight.shape()),
            ))
        }
    };
    if bias.dtype() != DType::F32 || bias.shape() != [cout] {
        return Err(err(op, format!("bias must be f32 [{cout}], got {:?} {:?}", bias.dtype(), bias.shape())));
    }
    Ok((cout, k))
}

fn groups(ctx: &GpuContext, n: usize) -> [u32; 3] {
    groups_2d(groups_for(n, WG), ctx.limits().max_compute_workgroups_per_dimension)
}

/// Dense convolution of `x` `[B, cin, H, W]` with `weight` `[cout, cin, k, k]` (k odd) and
/// `bias` `[cout]`: stride 1, zero padding `k/2`, output `[B, cout, H, W]` f32 (accumulated in
/// f32), ReLU applied after the bias when `opts.relu`.
pub fn conv2d(ctx: &GpuContext, x: &Tensor, weight: &Tensor, bias: &Tensor, opts: &ConvOpts) -> GpuResult<Tensor> {
    let [b, _, h, w] = nchw("conv::conv2d", "x", x)?;
    let cout = weight.shape().first().copied().unwrap_or(0);
    let out = Tensor::empty(ctx, "conv2d out", &[b, cout.max(1), h, w], DType::F32)?;
    conv2d_into(ctx, x, weight, bias, opts, &out)?;
    Ok(out)
}

/// [`conv2d`] into an existing f32 `[B, cout, H, W]` tensor.
pub fn conv2d_into(ctx: &GpuContext, x: &Tensor, weight: &Tensor, bias: &Tensor, opts: &ConvOpts, out: &Tensor) -> GpuResult<()> {
    const OP: &str = "conv::conv2d";
    let [b, cin, h, w] = nchw(OP, "x", x)?;
    let (cout, k) = check_filter(OP, weight, bias, cin)?;
    check_out(OP, out, &[b, cout, h, w])?;
    let co_groups = cout.div_ceil(CO_BLOCK);
    let p = ConvParams {
        batch: b as u32,
        cin: cin as u32,
        cout: cout as u32,
        h: h as u32,
        w: w as u32,
        co_groups: co_groups as u32,
        out_h: h as u32,
        out_w: w as u32,
    };
    let kernel = Kernel::new("conv", "conv2d").with("KSIZE", k as f64).with("RELU", opts.relu as u8 as f64);
    ctx.dispatch(&kernel, bytemuck::bytes_of(&p), &[x.buffer(), out.buffer(), weight.buffer(), bias.buffer()], groups(ctx, b * co_groups * h * w))
}

/// Depthwise convolution (`groups = C`, channel multiplier 1) of `x` `[B, C, H, W]` with
/// `weight` `[C, 1, k, k]` (k odd) and `bias` `[C]`: stride 1, zero padding `k/2`, output
/// `[B, C, H, W]`, ReLU after the bias when `opts.relu`.
pub fn depthwise_conv2d(ctx: &GpuContext, x: &Tensor, weight: &Tensor, bias: &Tensor, opts: &ConvOpts) -> GpuResult<Tensor> {
    let s = nchw("conv::depthwise_conv2d", "x", x)?;
    let out = Tensor::empty(ctx, "depthwise out", &s, DType::F32)?;
    depthwise_conv2d_into(ctx, x, weight, bias, opts, &out)?;
    Ok(out)
}

/// [`depthwise_conv2d`] into an existing f32 tensor of `x`'s shape.
pub fn depthwise_conv2d_into(ctx: &GpuContext, x: &Tensor, weight: &Tensor, bias: &Tensor, opts: &ConvOpts, out: &Tensor) -> GpuResult<()> {
    const OP: &str = "conv::depthwise_conv2d";
    let [b, c, h, w] = nchw(OP, "x", x)?;
    let (cout, k) = check_filter(OP, weight, bias, 1)?;
    if cout != c {
        return Err(err(OP, format!("weight {:?} must have one filter per channel of x {:?} (C = {c})", weight.shape(), x.shape())));
    }
    check_out(OP, out, &[b, c, h, w])?;
    let p = ConvParams { batch: b as u32, cin: c as u32, cout: c as u32, h: h as u32, w: w as u32, co_groups: 0, out_h: h as u32, out_w: w as u32 };
    let kernel = Kernel::new("conv", "conv_depthwise").with("KSIZE", k as f64).with("RELU", opts.relu as u8 as f64);
    ctx.dispatch(&kernel, bytemuck::bytes_of(&p), &[x.buffer(), out.buffer(), weight.buffer(), bias.buffer()], groups(ctx, b * c * h * w))
}

/// 2×2 max-pool with stride 2 of `x` `[B, C, H, W]` (H, W ≥ 2) to `[B, C, H/2, W/2]` (floor:
/// a trailing odd row/column is dropped, as `nn.MaxPool2d(2, 2)`).
pub fn max_pool2x2(ctx: &GpuContext, x: &Tensor) -> GpuResult<Tensor> {
    let [b, c, h, w] = nchw("conv::max_pool2x2", "x", x)?;
    let out = Tensor::empty(ctx, "maxpool out", &[b, c, (h / 2).max(1), (w / 2).max(1)], DType::F32)?;
    max_pool2x2_into(ctx, x, &out)?;
    Ok(out)
}

/// [`max_pool2x2`] into an existing f32 `[B, C, H/2, W/2]` tensor.
pub fn max_pool2x2_into(ctx: &GpuContext, x: &Tensor, out: &Tensor) -> GpuResult<()> {
    const OP: &str = "conv::max_pool2x2";
    let [b, c, h, w] = nchw(OP, "x", x)?;
    if h < 2 || w < 2 {
        return Err(err(OP, format!("x {:?} must be at least 2×2 per plane", x.shape())));
    }
    let (oh, ow) = (h / 2, w / 2);
    check_out(OP, out, &[b, c, oh, ow])?;
    let p = ConvParams { batch: b as u32, cin: c as u32, cout: c as u32, h: h as u32, w: w as u32, co_groups: 0, out_h: oh as u32, out_w: ow as u32 };
    ctx.dispatch(&Kernel::new("conv", "maxpool2x2"), bytemuck::bytes_of(&p), &[x.buffer(), out.buffer()], groups(ctx, b * c * oh * ow))
}
