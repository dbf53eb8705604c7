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
//! Weights may be f32 or packed f16 ([`DType::F16`], RoMa's f16 checkpoints): the kernel
//! widens each weight as it reads it and accumulates in f32; biases and activations are f32.
//!
//! Maps whose input or output buffer exceeds `max_storage_buffer_binding_size` (RoMa's fine
//! pass: VGG stride-1 features at 864² are 64 × 864² × 4 B = 191 MB per image, lavapipe binds
//! 128 MiB) are computed in row bands: the band's input rows plus the `k/2` halo rows that lie
//! inside the image are copied into a scratch tensor, the same kernel runs on the band, and its
//! output rows are copied back. Every output element is computed by the same arithmetic in the
//! same order as unsplit, so the result is bit-identical.
//!
//! The 3×3 conv is a direct kernel, not im2col + [`super::matmul::matmul`]: im2col would
//! materialise `9·cin·H·W` values (at RoMa's fine pass, 864² pixels × 64 channels × 9 × 4 B ≈
//! 1.7 GB per image, past both the binding limit and the paper's 1174.7 MB peak), and with
//! `matmul`'s layout the per-output-channel bias would not be the per-column bias it fuses.

use bytemuck::{Pod, Zeroable};

use super::check::{self, shape_err};
use super::{groups_2d, groups_for, DType, GpuContext, GpuError, GpuResult, Kernel, Tensor, TrackedBuffer};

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
    /// Row of the bound input band that output row 0 of the band is centred on (0 unsplit).
    pub row0: u32,
    /// Padding to 48 bytes.
    pub _pad: [u32; 3],
}

/// Overrides for tests. `Default`: the adapter's limits.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ConvTuning {
    /// Pretend bindings may hold at most this many bytes (below the adapter's
    /// `max_storage_buffer_binding_size`), to exercise the row-band split on small maps.
    pub max_binding_bytes: Option<u64>,
}

/// Options of [`conv2d`] and [`depthwise_conv2d`]. `Default`: no activation.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ConvOpts {
    /// Apply ReLU after the bias (the ReLU after a folded BatchNorm).
    pub relu: bool,
}

/// Checks `weight` `[cout, cin_per_group, k, k]` (k odd, f32 or f16) and `bias` `[cout]`
/// (f32); returns `(cout, k)`.
fn check_filter(op: &'static str, weight: &Tensor, bias: &Tensor, cin_per_group: usize) -> GpuResult<(usize, usize)> {
    let wdt = matches!(weight.dtype(), DType::F32 | DType::F16);
    let (cout, k) = match *weight.shape() {
        [co, ci, kh, kw] if wdt && ci == cin_per_group && kh == kw && kh % 2 == 1 && co > 0 => (co, kh),
        _ => {
            return Err(shape_err(
                op,
                format!("weight must be f32 or f16 [cout, {cin_per_group}, k, k] with k odd, got {:?} {:?}", weight.dtype(), weight.shape()),
            ))
        }
    };
    check::exact(op, "bias", bias, DType::F32, &[cout])?;
    Ok((cout, k))
}

fn groups(ctx: &GpuContext, n: usize) -> [u32; 3] {
    groups_2d(groups_for(n, WG), ctx.limits().max_compute_workgroups_per_dimension)
}

/// The `conv.wgsl` kernel for `entry` with the weight dtype and activation specialised.
fn kernel(entry: &'static str, k: usize, relu: bool, weight: Option<&Tensor>) -> Kernel {
    let f16 = weight.is_some_and(|w| w.dtype() == DType::F16);
    Kernel::new("conv", entry).with("KSIZE", k as f64).with("RELU", relu as u8 as f64).with("W_F16", f16 as u8 as f64)
}

/// One layer of `conv.wgsl` over `x` `[batch, cin, h, w]` into `out` `[batch, cout, out_h,
/// out_w]`: which rows of the input an output band needs, and how many invocations a pixel
/// takes.
struct Layer {
    op: &'static str,
    batch: usize,
    cin: usize,
    cout: usize,
    h: usize,
    w: usize,
    out_h: usize,
    out_w: usize,
    /// `ceil(cout / CO_BLOCK)` for the dense conv, 0 otherwise.
    co_groups: usize,
    /// Invocations per output pixel and image (co_groups, or cout).
    per_pixel: usize,
    /// Halo rows above and below a band (`k/2`), for the convs.
    halo: usize,
    /// 2×2 max-pool: output row r reads input rows 2r and 2r + 1.
    pool: bool,
}

impl Layer {
    /// Input rows `[i0, i1)` that output rows `[r0, r1)` read.
    fn input_rows(&self, r0: usize, r1: usize) -> (usize, usize) {
        if self.pool {
            (2 * r0, 2 * r1)
        } else {
            (r0.saturating_sub(self.halo), (r1 + self.halo).min(self.h))
        }
    }

    /// Most input rows a band of `n` output rows reads.
    fn input_rows_for(&self, n: usize) -> usize {
        if self.pool {
            2 * n
        } else {
            (n + 2 * self.halo).min(self.h)
        }
    }

    fn params(&self, batch: usize, h: usize, out_h: usize, row0: usize) -> ConvParams {
        ConvParams {
            batch: batch as u32,
            cin: self.cin as u32,
            cout: self.cout as u32,
            h: h as u32,
            w: self.w as u32,
            co_groups: self.co_groups as u32,
            out_h: out_h as u32,
            out_w: self.out_w as u32,
            row0: row0 as u32,
            _pad: [0; 3],
        }
    }

    /// Bytes of the input and output bands of `nb` images and `n` output rows.
    fn band_bytes(&self, nb: usize, n: usize) -> (u64, u64) {
        let f = DType::F32.size();
        ((nb * self.cin * self.input_rows_for(n) * self.w * f) as u64, (nb * self.cout * n * self.out_w * f) as u64)
    }

    /// Most output rows per band (≤ out_h) whose bands of `nb` images fit `lim`, 0 if none.
    fn rows_per_band(&self, nb: usize, lim: u64) -> usize {
        let fits = |n: usize| {
            let (i, o) = self.band_bytes(nb, n);
            i <= lim && o <= lim
        };
        // Band bytes grow with n: bisect the largest n that fits.
        let (mut lo, mut hi) = (0usize, self.out_h);
        while lo < hi {
            let mid = (lo + hi).div_ceil(2);
            if fits(mid) {
                lo = mid;
            } else {
                hi = mid - 1;
            }
        }
        lo
    }
}

/// How [`conv2d`], [`depthwise_conv2d`] and [`max_pool2x2`] run a layer under a binding limit
/// (see [`conv_plan`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConvPlan {
    /// Input and output each fit one binding: one dispatch.
    Whole,
    /// Row bands of `rows` output rows over `images` images at a time (the whole batch or
    /// one image); the scratch bands bind `input_bytes` and `output_bytes` at most.
    Bands {
        /// Images per band.
        images: usize,
        /// Output rows per band (bands of equal height, as few as the limit allows; the last may
        /// be shorter).
        rows: usize,
        /// Largest input band (with its halo rows), bytes.
        input_bytes: u64,
        /// Largest output band, bytes.
        output_bytes: u64,
    },
}

/// The plan of one layer over an f32 input `[B, cin, H, W]` and output `[B, cout, out_h,
/// out_w]` (a `k×k` conv: out = H × W and `halo = k/2`; the max-pool: `pool`) under `limit`
/// bytes per binding: `None` when not even a one-row band of one image fits.
fn plan(l: &Layer, limit: u64) -> Option<ConvPlan> {
    let f = DType::F32.size() as u64;
    let (xb, ob) = ((l.batch * l.cin * l.h * l.w) as u64 * f, (l.batch * l.cout * l.out_h * l.out_w) as u64 * f);
    if xb <= limit && ob <= limit {
        return Some(ConvPlan::Whole);
    }
    let images = if l.rows_per_band(l.batch, limit) > 0 { l.batch } else { 1 };
    let most = l.rows_per_band(images, limit);
    if most == 0 {
        return None;
    }
    // As few bands as the limit allows, of equal height: the scratch bands then hold ~out_h /
    // bands rows, not `most` (a 191 MB map under 128 MiB: two ~96 MB bands, not 134 + 57).
    let rows = l.out_h.div_ceil(l.out_h.div_ceil(most));
    let (input_bytes, output_bytes) = l.band_bytes(images, rows);
    Some(ConvPlan::Bands { images, rows, input_bytes, output_bytes })
}

/// The plan [`conv2d`] (`depthwise = false`, `cout` outputs) or [`depthwise_conv2d`]
/// (`depthwise = true`, `cout = cin`) follows for an input of `shape` `[B, cin, H, W]` and a
/// `k×k` filter under `limit` bytes per binding (the adapter's
/// `max_storage_buffer_binding_size`, or less); `None` when no band fits. For memory planning
/// (e.g. RoMa's fine pass at full widths) without a device.
pub fn conv_plan(shape: [usize; 4], cout: usize, k: usize, depthwise: bool, limit: u64) -> Option<ConvPlan> {
    let [b, cin, h, w] = shape;
    let co_groups = if depthwise { 0 } else { cout.div_ceil(CO_BLOCK) };
    let per_pixel = if depthwise { cin } else { co_groups };
    plan(&Layer { op: "conv", batch: b, cin, cout, h, w, out_h: h, out_w: w, co_groups, per_pixel, halo: k / 2, pool: false }, limit)
}

/// The plan [`max_pool2x2`] follows for an input of `shape` `[B, C, H, W]` under `limit`.
pub fn max_pool2x2_plan(shape: [usize; 4], limit: u64) -> Option<ConvPlan> {
    let [b, c, h, w] = shape;
    plan(&Layer { op: "maxpool", batch: b, cin: c, cout: c, h, w, out_h: h / 2, out_w: w / 2, co_groups: 0, per_pixel: c, halo: 0, pool: true }, limit)
}

/// The binding limit `tuning` asks for, at most the adapter's.
fn binding_limit(ctx: &GpuContext, tuning: &ConvTuning) -> u64 {
    tuning.max_binding_bytes.unwrap_or(u64::MAX).min(ctx.limits().max_storage_buffer_binding_size)
}

/// Runs `kern` on the whole of `x` and `out` when both fit one binding of `lim` bytes, else in
/// row bands (see the module docs); `extra` are the weight and bias bindings.
fn run_layer(ctx: &GpuContext, kern: &Kernel, l: &Layer, x: &Tensor, out: &Tensor, extra: &[&TrackedBuffer], lim: u64) -> GpuResult<()> {
    // Whole batch per band when one row of it fits, else one image at a time.
    let (nb, rows) = match plan(l, lim) {
        Some(ConvPlan::Whole) if x.buffer().size() <= lim && out.buffer().size() <= lim => {
            let p = l.params(l.batch, l.h, l.out_h, 0);
            let mut bufs = vec![x.buffer(), out.buffer()];
            bufs.extend_from_slice(extra);
            return ctx.dispatch(kern, bytemuck::bytes_of(&p), &bufs, groups(ctx, l.batch * l.per_pixel * l.out_h * l.out_w));
        }
        Some(ConvPlan::Bands { images, rows, .. }) => (images, rows),
        // Buffers rounded up past the limit by a few bytes: one band of everything.
        Some(ConvPlan::Whole) => (l.batch, l.out_h),
        None => {
            let (i, o) = l.band_bytes(1, 1);
            return Err(GpuError::LimitExceeded {
                what: format!("{}: a one-row band of x {:?} / out {:?}", l.op, x.shape(), out.shape()),
                requested: i.max(o),
                limit: lim,
                limit_name: "max_storage_buffer_binding_size",
            });
        }
    };
    let tin = Tensor::empty(ctx, "conv input band", &[nb, l.cin, l.input_rows_for(rows), l.w], DType::F32)?;
    let tout = Tensor::empty(ctx, "conv output band", &[nb, l.cout, rows, l.out_w], DType::F32)?;
    let f = DType::F32.size() as u64;
    let (w, ow) = (l.w as u64, l.out_w as u64);
    let mut b0 = 0;
    while b0 < l.batch {
        let n_img = nb.min(l.batch - b0);
        let mut r0 = 0;
        while r0 < l.out_h {
            let r1 = (r0 + rows).min(l.out_h);
            let (i0, i1) = l.input_rows(r0, r1);
            let (hin, hout) = ((i1 - i0) as u64, (r1 - r0) as u64);
            let mut batch = ctx.batch();
            for bi in 0..n_img {
                for c in 0..l.cin {
                    let src = (((b0 + bi) * l.cin + c) * l.h + i0) as u64 * w * f;
                    let dst = ((bi * l.cin + c) as u64 * hin) * w * f;
                    batch.copy(x.buffer(), src, tin.buffer(), dst, hin * w * f);
                }
            }
            // The max-pool maps output row r to band rows 2r, 2r + 1 by itself.
            let row0 = if l.pool { 0 } else { r0 - i0 };
            let p = l.params(n_img, hin as usize, hout as usize, row0);
            let mut bufs = vec![tin.buffer(), tout.buffer()];
            bufs.extend_from_slice(extra);
            batch.dispatch(kern, bytemuck::bytes_of(&p), &bufs, groups(ctx, n_img * l.per_pixel * hout as usize * l.out_w))?;
            for bi in 0..n_img {
                for c in 0..l.cout {
                    let src = ((bi * l.cout + c) as u64 * hout) * ow * f;
                    let dst = ((((b0 + bi) * l.cout + c) * l.out_h + r0) as u64) * ow * f;
                    batch.copy(tout.buffer(), src, out.buffer(), dst, hout * ow * f);
                }
            }
            batch.submit();
            r0 = r1;
        }
        b0 += n_img;
    }
    Ok(())
}

/// Dense convolution of `x` `[B, cin, H, W]` with `weight` `[cout, cin, k, k]` (k odd; f32 or
/// f16) and `bias` `[cout]` (f32): stride 1, zero padding `k/2`, output `[B, cout, H, W]` f32
/// (accumulated in f32), ReLU applied after the bias when `opts.relu`. Maps past one binding
/// run in row bands.
pub fn conv2d(ctx: &GpuContext, x: &Tensor, weight: &Tensor, bias: &Tensor, opts: &ConvOpts) -> GpuResult<Tensor> {
    let [b, _, h, w] = check::nchw("conv::conv2d", "x", x)?;
    let cout = weight.shape().first().copied().unwrap_or(0);
    let out = Tensor::empty(ctx, "conv2d out", &[b, cout.max(1), h, w], DType::F32)?;
    conv2d_into(ctx, x, weight, bias, opts, &out)?;
    Ok(out)
}

/// [`conv2d`] into an existing f32 `[B, cout, H, W]` tensor.
pub fn conv2d_into(ctx: &GpuContext, x: &Tensor, weight: &Tensor, bias: &Tensor, opts: &ConvOpts, out: &Tensor) -> GpuResult<()> {
    conv2d_into_with(ctx, x, weight, bias, opts, out, &ConvTuning::default())
}

/// [`conv2d_into`] with the binding limit overridable (see [`ConvTuning`]).
pub fn conv2d_into_with(ctx: &GpuContext, x: &Tensor, weight: &Tensor, bias: &Tensor, opts: &ConvOpts, out: &Tensor, tuning: &ConvTuning) -> GpuResult<()> {
    const OP: &str = "conv::conv2d";
    let [b, cin, h, w] = check::nchw(OP, "x", x)?;
    let (cout, k) = check_filter(OP, weight, bias, cin)?;
    check::out(OP, out, &[b, cout, h, w])?;
    let co_groups = cout.div_ceil(CO_BLOCK);
    let l = Layer { op: OP, batch: b, cin, cout, h, w, out_h: h, out_w: w, co_groups, per_pixel: co_groups, halo: k / 2, pool: false };
    run_layer(ctx, &kernel("conv2d", k, opts.relu, Some(weight)), &l, x, out, &[weight.buffer(), bias.buffer()], binding_limit(ctx, tuning))
}

/// Depthwise convolution (`groups = C`, channel multiplier 1) of `x` `[B, C, H, W]` with
/// `weight` `[C, 1, k, k]` (k odd; f32 or f16) and `bias` `[C]` (f32): stride 1, zero padding
/// `k/2`, output `[B, C, H, W]`, ReLU after the bias when `opts.relu`.
pub fn depthwise_conv2d(ctx: &GpuContext, x: &Tensor, weight: &Tensor, bias: &Tensor, opts: &ConvOpts) -> GpuResult<Tensor> {
    let s = check::nchw("conv::depthwise_conv2d", "x", x)?;
    let out = Tensor::empty(ctx, "depthwise out", &s, DType::F32)?;
    depthwise_conv2d_into(ctx, x, weight, bias, opts, &out)?;
    Ok(out)
}

/// [`depthwise_conv2d`] into an existing f32 tensor of `x`'s shape.
pub fn depthwise_conv2d_into(ctx: &GpuContext, x: &Tensor, weight: &Tensor, bias: &Tensor, opts: &ConvOpts, out: &Tensor) -> GpuResult<()> {
    depthwise_conv2d_into_with(ctx, x, weight, bias, opts, out, &ConvTuning::default())
}

/// [`depthwise_conv2d_into`] with the binding limit overridable (see [`ConvTuning`]).
pub fn depthwise_conv2d_into_with(
    ctx: &GpuContext,
    x: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
    opts: &ConvOpts,
    out: &Tensor,
    tuning: &ConvTuning,
) -> GpuResult<()> {
    const OP: &str = "conv::depthwise_conv2d";
    let [b, c, h, w] = check::nchw(OP, "x", x)?;
    let (cout, k) = check_filter(OP, weight, bias, 1)?;
    if cout != c {
        return Err(shape_err(OP, format!("weight {:?} must have one filter per channel of x {:?} (C = {c})", weight.shape(), x.shape())));
    }
    check::out(OP, out, &[b, c, h, w])?;
    let l = Layer { op: OP, batch: b, cin: c, cout: c, h, w, out_h: h, out_w: w, co_groups: 0, per_pixel: c, halo: k / 2, pool: false };
    run_layer(ctx, &kernel("conv_depthwise", k, opts.relu, Some(weight)), &l, x, out, &[weight.buffer(), bias.buffer()], binding_limit(ctx, tuning))
}

/// 2×2 max-pool with stride 2 of `x` `[B, C, H, W]` (H, W ≥ 2) to `[B, C, H/2, W/2]` (floor:
/// a trailing odd row/column is dropped, as `nn.MaxPool2d(2, 2)`).
pub fn max_pool2x2(ctx: &GpuContext, x: &Tensor) -> GpuResult<Tensor> {
    let [b, c, h, w] = check::nchw("conv::max_pool2x2", "x", x)?;
    let out = Tensor::empty(ctx, "maxpool out", &[b, c, (h / 2).max(1), (w / 2).max(1)], DType::F32)?;
    max_pool2x2_into(ctx, x, &out)?;
    Ok(out)
}

/// [`max_pool2x2`] into an existing f32 `[B, C, H/2, W/2]` tensor.
pub fn max_pool2x2_into(ctx: &GpuContext, x: &Tensor, out: &Tensor) -> GpuResult<()> {
    max_pool2x2_into_with(ctx, x, out, &ConvTuning::default())
}

/// [`max_pool2x2_into`] with the binding limit overridable (see [`ConvTuning`]).
pub fn max_pool2x2_into_with(ctx: &GpuContext, x: &Tensor, out: &Tensor, tuning: &ConvTuning) -> GpuResult<()> {
    const OP: &str = "conv::max_pool2x2";
    let [b, c, h, w] = check::nchw(OP, "x", x)?;
    if h < 2 || w < 2 {
        return Err(shape_err(OP, format!("x {:?} must be at least 2×2 per plane", x.shape())));
    }
    let (oh, ow) = (h / 2, w / 2);
    check::out(OP, out, &[b, c, oh, ow])?;
    let l = Layer { op: OP, batch: b, cin: c, cout: c, h, w, out_h: oh, out_w: ow, co_groups: 0, per_pixel: c, halo: 0, pool: true };
    run_layer(ctx, &Kernel::new("conv", "maxpool2x2"), &l, x, out, &[], binding_limit(ctx, tuning))
}
