//! Image resampling (`shaders/resample.wgsl`); CPU reference in [`crate::cpu::resample`].
//!
//! Inputs are f32 tensors whose last two axes are (H, W) in pixels: `[H, W]`, `[C, H, W]` or
//! `[B, C, H, W]`; every leading axis is treated as an independent plane. Pixel (c, r) covers
//! [c, c+1) × [r, r+1) (align_corners = false).
//!
//! - [`bicubic`]: PyTorch `F.interpolate(mode="bicubic", align_corners=False)` (a = −0.75,
//!   border-clamped taps), with the scale-factor path DINOv2 uses for positional embeddings.
//! - [`bilinear`]: PyTorch `F.interpolate(mode="bilinear", align_corners=False)`, no antialias
//!   (also OpenCV's `cv2.resize(INTER_LINEAR)` on float data: same half-pixel mapping).
//! - [`resize_antialias_bicubic`]: PIL `Image.resize(BICUBIC)` (a = −0.5, support widened by
//!   the downscale factor, normalised weights), in float arithmetic.
//! - [`normalize_channels`]: clamp then per-channel `(x − mean) / std`.

use bytemuck::{Pod, Zeroable};

use super::check::{self, shape_err};
use super::{groups_2d, groups_for, DType, GpuContext, GpuResult, Kernel, Tensor};
use crate::cpu::resample::{torch_output_size, torch_ratio};

/// Workgroup size of every entry point in `resample.wgsl`.
const WG: usize = 256;

/// Uniform of the resampling entry points of `resample.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, Debug)]
pub struct ResampleParams {
    /// Number of independent planes (product of the leading axes).
    pub planes: u32,
    /// Input height, pixels.
    pub in_h: u32,
    /// Input width, pixels (the row width of the intermediate in the vertical PIL pass).
    pub in_w: u32,
    /// Output height, pixels.
    pub out_h: u32,
    /// Output width, pixels.
    pub out_w: u32,
    /// Padding.
    pub _pad0: u32,
    /// Source pixels per output pixel, vertical.
    pub ratio_h: f32,
    /// Source pixels per output pixel, horizontal.
    pub ratio_w: f32,
}

/// Uniform of `resample.wgsl::normalize`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, Debug)]
pub struct NormalizeParams {
    /// Element count.
    pub n: u32,
    /// Elements per plane (H·W).
    pub plane_size: u32,
    /// Channels: plane `i` has channel `i % channels` (at most 4).
    pub channels: u32,
    /// Padding.
    pub _pad0: u32,
    /// Lower clamp applied before normalising.
    pub lo: f32,
    /// Upper clamp applied before normalising.
    pub hi: f32,
    /// Padding.
    pub _pad1: [u32; 2],
    /// Per-channel mean.
    pub mean: [f32; 4],
    /// Per-channel 1/std.
    pub inv_std: [f32; 4],
}

/// (planes, H, W) of an image tensor, checking dtype and rank.
fn planes_hw(op: &'static str, x: &Tensor) -> GpuResult<(usize, usize, usize)> {
    check::f32(op, "x", x)?;
    let s = x.shape();
    if s.len() < 2 {
        return Err(shape_err(op, format!("expected [.., H, W], got shape {s:?}")));
    }
    let (h, w) = (s[s.len() - 2], s[s.len() - 1]);
    if h == 0 || w == 0 {
        return Err(shape_err(op, format!("empty image, shape {s:?}")));
    }
    Ok((s[..s.len() - 2].iter().product(), h, w))
}

fn out_shape(x: &Tensor, out_h: usize, out_w: usize) -> Vec<usize> {
    let s = x.shape();
    let mut o = s[..s.len() - 2].to_vec();
    o.extend([out_h, out_w]);
    o
}

fn check_size(op: &'static str, out_h: usize, out_w: usize) -> GpuResult<()> {
    if out_h == 0 || out_w == 0 {
        return Err(shape_err(op, format!("output size {out_h}x{out_w} is empty")));
    }
    Ok(())
}

fn run(ctx: &GpuContext, entry: &'static str, p: ResampleParams, n: usize, x: &Tensor, out: &Tensor) -> GpuResult<()> {
    let groups = groups_2d(groups_for(n, WG), ctx.limits().max_compute_workgroups_per_dimension);
    ctx.dispatch(&Kernel::new("resample", entry), bytemuck::bytes_of(&p), &[x.buffer(), out.buffer()], groups)
}

/// Output size of [`bicubic`]: `size` itself, or PyTorch's `floor(in · scale)` per axis when a
/// scale factor `(scale_h, scale_w)` is given.
pub fn bicubic_output_size(in_h: usize, in_w: usize, scale: (f64, f64)) -> (usize, usize) {
    (torch_output_size(in_h, scale.0), torch_output_size(in_w, scale.1))
}

/// PyTorch bicubic resize (`align_corners=False`, `antialias=False`, a = −0.75, border-clamped
/// taps) of `x` `[.., H, W]` to `[.., out_h, out_w]`.
///
/// With `scale = Some((scale_h, scale_w))` (PyTorch's `scale_factor`, `recompute_scale_factor=None`)
/// the source coordinate uses `1/scale` instead of `in/out`; the output size must then be
/// `floor(in · scale)` ([`bicubic_output_size`]), as PyTorch computes it. DINOv2 interpolates an
/// `M×M` positional-embedding grid with `scale = ((h/14 + 0.1)/M, (w/14 + 0.1)/M)`.
pub fn bicubic(ctx: &GpuContext, x: &Tensor, out_h: usize, out_w: usize, scale: Option<(f64, f64)>) -> GpuResult<Tensor> {
    let out = Tensor::empty(ctx, "bicubic", &out_shape(x, out_h.max(1), out_w.max(1)), DType::F32)?;
    bicubic_into(ctx, x, out_h, out_w, scale, &out)?;
    Ok(out)
}

/// [`bicubic`] into an existing `[.., out_h, out_w]` f32 tensor.
pub fn bicubic_into(ctx: &GpuContext, x: &Tensor, out_h: usize, out_w: usize, scale: Option<(f64, f64)>, out: &Tensor) -> GpuResult<()> {
    const OP: &str = "resample::bicubic";
    let (planes, in_h, in_w) = planes_hw(OP, x)?;
    check_size(OP, out_h, out_w)?;
    if let Some((sh, sw)) = scale {
        let (eh, ew) = bicubic_output_size(in_h, in_w, (sh, sw));
        if !(sh > 0.0 && sw > 0.0) || (eh, ew) != (out_h, out_w) {
            return Err(shape_err(OP, format!("scale factor ({sh}, {sw}) on {in_h}x{in_w} gives {eh}x{ew}, but {out_h}x{out_w} was asked")));
        }
    }
    check::out(OP, out, &out_shape(x, out_h, out_w))?;
    let p = ResampleParams {
        planes: planes as u32,
        in_h: in_h as u32,
        in_w: in_w as u32,
        out_h: out_h as u32,
        out_w: out_w as u32,
        _pad0: 0,
        ratio_h: torch_ratio(in_h, out_h, scale.map(|s| s.0)),
        ratio_w: torch_ratio(in_w, out_w, scale.map(|s| s.1)),
    };
    run(ctx, "bicubic", p, planes * out_h * out_w, x, out)
}

/// PyTorch bilinear resize (`align_corners=False`, no antialias) of `x` `[.., H, W]` to
/// `[.., out_h, out_w]`, ratio in/out. Used for map tiles.
pub fn bilinear(ctx: &GpuContext, x: &Tensor, out_h: usize, out_w: usize) -> GpuResult<Tensor> {
    let out = Tensor::empty(ctx, "bilinear", &out_shape(x, out_h.max(1), out_w.max(1)), DType::F32)?;
    bilinear_into(ctx, x, out_h, out_w, &out)?;
    Ok(out)
}

/// [`bilinear`] into an existing `[.., out_h, out_w]` f32 tensor.
pub fn bilinear_into(ctx: &GpuContext, x: &Tensor, out_h: usize, out_w: usize, out: &Tensor) -> GpuResult<()> {
    const OP: &str = "resample::bilinear";
    let (planes, in_h, in_w) = planes_hw(OP, x)?;
    check_size(OP, out_h, out_w)?;
    check::out(OP, out, &out_shape(x, out_h, out_w))?;
    let p = ResampleParams {
        planes: planes as u32,
        in_h: in_h as u32,
        in_w: in_w as u32,
        out_h: out_h as u32,
        out_w: out_w as u32,
        _pad0: 0,
        ratio_h: torch_ratio(in_h, out_h, None),
        ratio_w: torch_ratio(in_w, out_w, None),
    };
    run(ctx, "bilinear", p, planes * out_h * out_w, x, out)
}

/// PIL-style antialiased bicubic resize (`Image.resize(size, Image.BICUBIC)`): a = −0.5 kernel
/// stretched by the downscale factor, weights normalised per output pixel; horizontal pass into
/// a `[.., H, out_w]` intermediate, then vertical. Float arithmetic (PIL mode "F"); PIL's 8-bit
/// modes additionally round to 8 bits after each pass and clip to [0, 255].
pub fn resize_antialias_bicubic(ctx: &GpuContext, x: &Tensor, out_h: usize, out_w: usize) -> GpuResult<Tensor> {
    let out = Tensor::empty(ctx, "resize_aa_bicubic", &out_shape(x, out_h.max(1), out_w.max(1)), DType::F32)?;
    resize_antialias_bicubic_into(ctx, x, out_h, out_w, &out)?;
    Ok(out)
}

/// [`resize_antialias_bicubic`] into an existing `[.., out_h, out_w]` f32 tensor.
pub fn resize_antialias_bicubic_into(ctx: &GpuContext, x: &Tensor, out_h: usize, out_w: usize, out: &Tensor) -> GpuResult<()> {
    const OP: &str = "resample::resize_antialias_bicubic";
    let (planes, in_h, in_w) = planes_hw(OP, x)?;
    check_size(OP, out_h, out_w)?;
    check::out(OP, out, &out_shape(x, out_h, out_w))?;
    let tmp = Tensor::empty(ctx, "resize_aa_bicubic tmp", &[planes, in_h, out_w], DType::F32)?;
    let lim = ctx.limits().max_compute_workgroups_per_dimension;
    let ph = ResampleParams {
        planes: planes as u32,
        in_h: in_h as u32,
        in_w: in_w as u32,
        out_h: in_h as u32,
        out_w: out_w as u32,
        _pad0: 0,
        ratio_h: 1.0,
        ratio_w: (in_w as f64 / out_w as f64) as f32,
    };
    // The vertical pass reads rows of width out_w.
    let pv = ResampleParams { in_w: out_w as u32, out_h: out_h as u32, ratio_h: (in_h as f64 / out_h as f64) as f32, ratio_w: 1.0, ..ph };
    let mut b = ctx.batch();
    b.dispatch(&Kernel::new("resample", "aa_h"), bytemuck::bytes_of(&ph), &[x.buffer(), tmp.buffer()], groups_2d(groups_for(planes * in_h * out_w, WG), lim))?;
    b.dispatch(
        &Kernel::new("resample", "aa_v"),
        bytemuck::bytes_of(&pv),
        &[tmp.buffer(), out.buffer()],
        groups_2d(groups_for(planes * out_h * out_w, WG), lim),
    )?;
    b.submit();
    Ok(())
}

/// Per-channel normalisation of `x` `[.., C, H, W]` (C = `mean.len()` ≤ 4): every value is first
/// clamped to `[lo, hi]`, then mapped to `(v − mean[c]) / std[c]`. With `lo = -inf, hi = inf`
/// this is torchvision's `Normalize`.
pub fn normalize_channels(ctx: &GpuContext, x: &Tensor, mean: &[f32], std: &[f32], lo: f32, hi: f32) -> GpuResult<Tensor> {
    const OP: &str = "resample::normalize_channels";
    let (planes, h, w) = planes_hw(OP, x)?;
    let c = mean.len();
    let s = x.shape();
    if c == 0 || c > 4 || std.len() != c || s.len() < 3 || s[s.len() - 3] != c {
        return Err(shape_err(
            OP,
            format!("{} means and {} stds (1..=4, equal) for a tensor of shape {s:?} whose channel axis (third from last) must match", c, std.len()),
        ));
    }
    if let Some(bad) = std.iter().find(|v| !(v.is_finite() && **v != 0.0)) {
        return Err(shape_err(OP, format!("std {bad} must be finite and non-zero")));
    }
    let mut m = [0f32; 4];
    let mut inv = [0f32; 4];
    m[..c].copy_from_slice(mean);
    for (d, v) in inv.iter_mut().zip(std) {
        *d = 1.0 / v;
    }
    let n = planes * h * w;
    let p = NormalizeParams { n: n as u32, plane_size: (h * w) as u32, channels: c as u32, _pad0: 0, lo, hi, _pad1: [0; 2], mean: m, inv_std: inv };
    let out = Tensor::empty(ctx, "normalize_channels", s, DType::F32)?;
    let groups = groups_2d(groups_for(n, WG), ctx.limits().max_compute_workgroups_per_dimension);
    ctx.dispatch(&Kernel::new("resample", "normalize"), bytemuck::bytes_of(&p), &[x.buffer(), out.buffer()], groups)?;
    Ok(out)
}
