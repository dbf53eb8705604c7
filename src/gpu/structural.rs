//! Structural (oriented-gradient channel) features on the GPU (`shaders/structural.wgsl`):
//! the CFOG/HOPC family for multimodal registration. CPU reference in
//! [`crate::cpu::structural`]. Feature maps are `[C, H, W]` f32 tensors.

use bytemuck::{Pod, Zeroable};

use super::check::{self, shape_err};
use super::{groups_exact, groups_for, DType, GpuContext, GpuResult, Kernel, Tensor};
use crate::cpu::structural::gaussian_weights;

/// Workgroup size (columns of one row) of every entry point.
const WG: usize = 64;

/// Uniform of `structural.wgsl` (field meaning per entry point is documented in the shader).
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, Debug, Default)]
pub struct StructuralParams {
    /// Input width, pixels.
    pub w: u32,
    /// Input height, pixels.
    pub h: u32,
    /// Channels.
    pub c: u32,
    /// Blur or stack radius.
    pub radius: u32,
    /// Pool factor, stack dilation, or warp output width.
    pub step: u32,
    /// Entry-specific switch (orientation smoothing, zero-mean), or warp output height.
    pub flag: u32,
    /// Normalisation floor.
    pub eps: f32,
    /// Elements per row where the rows are padded (`gradient_bins_pooled`'s output, `pool`'s
    /// input, every `structural_vec4.wgsl` pass: a multiple of 4); 0: the width.
    pub pitch: u32,
}

/// Dispatches `entry` over `[cols, rows, planes]` outputs: workgroups of [`WG`] columns of one
/// row of one plane (the shader reads the row and plane from its workgroup id). Rows or planes
/// past `max_compute_workgroups_per_dimension` are refused with `LimitExceeded`.
fn run(ctx: &GpuContext, entry: &'static str, p: StructuralParams, bufs: &[&Tensor], grid: [usize; 3]) -> GpuResult<()> {
    run_kernel(ctx, Kernel::new("structural", entry), p, bufs, grid)
}

fn run_kernel(ctx: &GpuContext, kernel: Kernel, p: StructuralParams, bufs: &[&Tensor], [cols, rows, planes]: [usize; 3]) -> GpuResult<()> {
    let groups = [groups_for(cols, WG), groups_exact(rows), groups_exact(planes)];
    let b: Vec<_> = bufs.iter().map(|t| t.buffer()).collect();
    ctx.dispatch(&kernel, bytemuck::bytes_of(&p), &b, groups)
}

/// Sobel orientation channels of a gray image `[H, W]`: `[bins, H, W]` (see
/// [`crate::cpu::structural::gradient_bins`]).
pub fn gradient_bins(ctx: &GpuContext, img: &Tensor, bins: usize) -> GpuResult<Tensor> {
    let (h, w) = match img.shape() {
        [h, w] => (*h, *w),
        s => return Err(shape_err("gradient_bins", format!("expected a gray image [H, W], got {s:?}"))),
    };
    check::f32("gradient_bins", "img", img)?;
    if bins < 2 {
        return Err(shape_err("gradient_bins", format!("bins must be >= 2, got {bins}")));
    }
    let out = Tensor::empty(ctx, "gradient_bins", &[bins, h, w], DType::F32)?;
    gradient_bins_into(ctx, img, &out)?;
    Ok(out)
}

/// [`gradient_bins`] into a caller's `[bins, H, W]` tensor (bins taken from its shape).
pub fn gradient_bins_into(ctx: &GpuContext, img: &Tensor, out: &Tensor) -> GpuResult<()> {
    let [bins, h, w] = check::chw("gradient_bins", out)?;
    check::exact("gradient_bins", "img", img, DType::F32, &[h, w])?;
    let p = StructuralParams { w: w as u32, h: h as u32, c: bins as u32, ..Default::default() };
    run_kernel(ctx, Kernel::new("structural", "gradient_bins").with("BINS", p.c as f64), p, &[img, out], [w, h, 1])
}

/// Most orientation bins [`gradient_bins_pooled`] takes (`MAX_POOLED_BINS` in the shader: its
/// per-cell accumulators are a fixed-size array).
pub const MAX_POOLED_BINS: usize = 32;

/// [`gradient_bins`] then [`pool`] by `s` in one pass, without the full-resolution channels:
/// `[bins, H/s, W/s]`, the same values as the two steps.
pub fn gradient_bins_pooled(ctx: &GpuContext, img: &Tensor, bins: usize, s: usize) -> GpuResult<Tensor> {
    let (h, w) = match img.shape() {
        [h, w] => (*h, *w),
        sh => return Err(shape_err("gradient_bins_pooled", format!("expected a gray image [H, W], got {sh:?}"))),
    };
    check::f32("gradient_bins_pooled", "img", img)?;
    if !(2..=MAX_POOLED_BINS).contains(&bins) {
        return Err(shape_err("gradient_bins_pooled", format!("bins must be in 2..={MAX_POOLED_BINS}, got {bins}")));
    }
    if s == 0 || h / s == 0 || w / s == 0 {
        return Err(shape_err("gradient_bins_pooled", format!("factor {s} does not fit a {w}x{h} image")));
    }
    let out = Tensor::empty(ctx, "gradient_bins_pooled", &[bins, h / s, w / s], DType::F32)?;
    let p = StructuralParams { w: w as u32, h: h as u32, c: bins as u32, step: s as u32, ..Default::default() };
    let kernel = Kernel::new("structural", "gradient_bins_pooled").with("BINS", bins as f64).with("POOL_S", s as f64);
    run_kernel(ctx, kernel, p, &[img, &out], [w / s, h / s, 1])?;
    Ok(out)
}

/// Separable Gaussian smoothing (σ in pixels, radius ⌈3σ⌉) of every channel, border replicated.
pub fn blur(ctx: &GpuContext, x: &Tensor, sigma: f32) -> GpuResult<Tensor> {
    let [c, h, w] = check::chw("blur", x)?;
    let out = Tensor::empty(ctx, "blur", &[c, h, w], DType::F32)?;
    blur_into(ctx, x, sigma, &out)?;
    Ok(out)
}

/// [`blur`] into a caller's tensor of the input's shape.
pub fn blur_into(ctx: &GpuContext, x: &Tensor, sigma: f32, out: &Tensor) -> GpuResult<()> {
    let [c, h, w] = check::chw("blur", x)?;
    check::out("blur", out, &[c, h, w])?;
    if sigma.is_nan() || sigma <= 0.0 {
        return Err(shape_err("blur", format!("sigma must be > 0, got {sigma}")));
    }
    let weights = gaussian_weights(sigma);
    let wt = Tensor::from_f32(ctx, "blur weights", &[weights.len()], &weights)?;
    let tmp = Tensor::empty(ctx, "blur tmp", &[c, h, w], DType::F32)?;
    let p = StructuralParams { w: w as u32, h: h as u32, c: c as u32, radius: (weights.len() / 2) as u32, ..Default::default() };
    let mut b = ctx.batch();
    record_blur(&mut b, &p, &weights, x, &tmp, out, &wt)?;
    b.submit();
    Ok(())
}

/// Records the separable blur of `src` (`[p.c, p.h, p.w]`) into `dst` through `tmp` with
/// `weights` (also uploaded as `wt`): `blur_x_const` when the taps fit the pipeline constants,
/// `blur_x` otherwise, then `blur_y_run`. Every variant sums the same taps in the same order as
/// `blur_x` / `blur_y` (the CPU reference's values).
fn record_blur(b: &mut crate::gpu::Batch<'_>, p: &StructuralParams, weights: &[f32], src: &Tensor, tmp: &Tensor, dst: &Tensor, wt: &Tensor) -> GpuResult<()> {
    let blur_kernel = |entry| Kernel::new("structural", entry).with("BLUR_R", p.radius as f64);
    let (w, h, c) = (p.w as usize, p.h as usize, p.c as usize);
    let rows = [groups_for(w, WG), groups_exact(h), groups_exact(c)];
    if weights.len() <= MAX_CONST_TAPS {
        // The weights as pipeline constants (`blur_x_const`).
        let kernel = with_blur_weights(blur_kernel("blur_x_const"), weights);
        b.dispatch(&kernel, bytemuck::bytes_of(p), &[src.buffer(), tmp.buffer()], [rows[0], groups_exact(h.div_ceil(FAT_ROWS)), rows[2]])?;
    } else {
        b.dispatch(&blur_kernel("blur_x"), bytemuck::bytes_of(p), &[src.buffer(), tmp.buffer(), wt.buffer()], rows)?;
    }
    b.dispatch(
        &blur_kernel("blur_y_run"),
        bytemuck::bytes_of(p),
        &[tmp.buffer(), dst.buffer(), wt.buffer()],
        [rows[0], groups_exact(h.div_ceil(BLUR_RUN)), rows[2]],
    )
}

/// Most blur taps `blur_x_const` takes as pipeline constants (`BW0..BW24`: radius 12, σ = 4).
const MAX_CONST_TAPS: usize = 25;

/// Rows per workgroup of `blur_x_const`, `orient_norm_regs` and `gradient_bins_pooled` (`ROWS`
/// in the shader).
const FAT_ROWS: usize = 4;

/// Outputs per invocation of `blur_y_run` (`RUN` in the shader).
const BLUR_RUN: usize = 8;

/// [`cfog`] then [`pool`] by `s` (`[bins, H/s, W/s]`, the same values as the two steps) in one
/// submission, the vertical blur computing runs of outputs per invocation from one window of
/// loads (`blur_y_run`): [`cfog_pooled_base`] at base stride 1.
pub fn cfog_pooled(ctx: &GpuContext, img: &Tensor, bins: usize, sigma: f32, smooth_orient: bool, eps: f32, s: usize) -> GpuResult<Tensor> {
    cfog_pooled_base(ctx, img, bins, sigma, smooth_orient, eps, 1, s)
}

/// CFOG computed at a base stride `base` and pooled to `s` (a multiple of `base`):
/// `pool(orient_norm(blur_{σ/base}(pool_base(gradient_bins(img)))), s / base)`,
/// `[bins, H/s, W/s]` (see [`crate::cpu::structural::cfog_pooled_base`]), in one submission. The
/// orientation channels are pooled before the smoothing, so the blur (σ in image pixels,
/// `sigma / base` at the base stride) and the normalisation run on `base²` times fewer pixels
/// with a `base` times shorter kernel; `base = 1` is [`cfog`] then [`pool`]. The matcher's
/// features are made the same way (`StructuralParams::base_stride`); weight-free retrieval's
/// descriptor is this at base 2.
#[allow(clippy::too_many_arguments)]
pub fn cfog_pooled_base(ctx: &GpuContext, img: &Tensor, bins: usize, sigma: f32, smooth_orient: bool, eps: f32, base: usize, s: usize) -> GpuResult<Tensor> {
    let mut out = cfog_scales_pooled_base(ctx, img, bins, &[sigma], smooth_orient, eps, base, s)?;
    Ok(out.remove(0))
}

/// [`cfog_pooled_base`] at each of `sigmas` (image pixels), one `[bins, H/s, W/s]` tensor per σ
/// in order: the pooled gradient channels computed once for all of them, one submission.
#[allow(clippy::too_many_arguments)]
pub fn cfog_scales_pooled_base(
    ctx: &GpuContext,
    img: &Tensor,
    bins: usize,
    sigmas: &[f32],
    smooth_orient: bool,
    eps: f32,
    base: usize,
    s: usize,
) -> GpuResult<Vec<Tensor>> {
    let op = "cfog_pooled";
    let (h, w) = match *img.shape() {
        [h, w] => (h, w),
        ref sh => return Err(shape_err(op, format!("expected a gray image [H, W], got {sh:?}"))),
    };
    check::f32(op, "img", img)?;
    let base = base.max(1);
    // The fused pooled gradient and the register normalisation hold the bins in fixed arrays.
    let max_bins = if base > 1 { MAX_POOLED_BINS } else { usize::MAX };
    if !(2..=max_bins).contains(&bins) {
        return Err(shape_err(op, format!("bins must be in 2..={max_bins} at base stride {base}, got {bins}")));
    }
    if s == 0 || !s.is_multiple_of(base) || h / s == 0 || w / s == 0 {
        return Err(shape_err(op, format!("factor {s} (base {base}) does not fit a {w}x{h} image or is not a multiple of the base")));
    }
    if sigmas.is_empty() {
        return Err(shape_err(op, "no sigma".into()));
    }
    if let Some(sigma) = sigmas.iter().find(|&&sg| !(sg > 0.0)) {
        return Err(shape_err(op, format!("sigma must be > 0, got {sigma}")));
    }
    let (bw, bh, rest) = (w / base, h / base, s / base);
    let weights: Vec<Vec<f32>> = sigmas.iter().map(|&sg| gaussian_weights(sg / base as f32)).collect();
    // Rows padded to whole vec4s for the four-column passes (`structural_vec4.wgsl`), where
    // their window (the vec4 on either side) holds every blur and the bins fit their registers.
    let vec4 = base > 1 && weights.iter().all(|wv| wv.len() <= 2 * MAX_VEC4_RADIUS + 1) && bins <= MAX_POOLED_BINS;
    let pitch = if vec4 { bw.next_multiple_of(4) } else { bw };
    let g = Tensor::empty(ctx, "cfog bins", &[bins, bh, pitch], DType::F32)?;
    let tmp = Tensor::empty(ctx, "cfog blur x", &[bins, bh, pitch], DType::F32)?;
    let blurred = Tensor::empty(ctx, "cfog blur", &[bins, bh, pitch], DType::F32)?;
    let normed = Tensor::empty(ctx, "cfog", &[bins, bh, pitch], DType::F32)?;
    let outs = (0..sigmas.len()).map(|_| Tensor::empty(ctx, "cfog pooled", &[bins, bh / rest, bw / rest], DType::F32)).collect::<GpuResult<Vec<_>>>()?;
    // The scalar passes read the weights from a buffer (`blur_y_run` always, `blur_x` past the
    // constants); they live until the batch is submitted.
    let wts = if vec4 { Vec::new() } else { weights.iter().map(|wv| Tensor::from_f32(ctx, "blur weights", &[wv.len()], wv)).collect::<GpuResult<Vec<_>>>()? };
    let pitch_field = if vec4 { pitch as u32 } else { 0 };
    let full = StructuralParams { w: w as u32, h: h as u32, c: bins as u32, step: base as u32, pitch: pitch_field, ..Default::default() };
    let rows = [groups_for(bw, WG), groups_exact(bh), 1];
    let mut b = ctx.batch();
    let gk = if base > 1 {
        Kernel::new("structural", "gradient_bins_pooled").with("BINS", bins as f64).with("POOL_S", base as f64)
    } else {
        Kernel::new("structural", "gradient_bins").with("BINS", bins as f64)
    };
    b.dispatch(&gk, bytemuck::bytes_of(&full), &[img.buffer(), g.buffer()], rows)?;
    for (k, (wv, out)) in weights.iter().zip(&outs).enumerate() {
        let p = StructuralParams {
            w: bw as u32,
            h: bh as u32,
            c: bins as u32,
            radius: (wv.len() / 2) as u32,
            step: rest as u32,
            flag: smooth_orient as u32,
            eps,
            pitch: pitch_field,
        };
        if vec4 {
            let quads = groups_for(bw.div_ceil(4), WG);
            let bx = with_blur_weights(Kernel::new("structural_vec4", "blur_x4").with("BLUR_R", p.radius as f64), wv);
            b.dispatch(&bx, bytemuck::bytes_of(&p), &[g.buffer(), tmp.buffer()], [quads, groups_exact(bh.div_ceil(FAT_ROWS)), groups_exact(bins)])?;
            let by = with_blur_weights(Kernel::new("structural_vec4", "blur_y4").with("BLUR_R", p.radius as f64), wv);
            b.dispatch(&by, bytemuck::bytes_of(&p), &[tmp.buffer(), blurred.buffer()], [quads, groups_exact(bh.div_ceil(BLUR_RUN)), groups_exact(bins)])?;
            let nk = Kernel::new("structural_vec4", "orient_norm4").with("BINS", bins as f64);
            b.dispatch(&nk, bytemuck::bytes_of(&p), &[blurred.buffer(), normed.buffer()], [quads, groups_exact(bh.div_ceil(FAT_ROWS)), 1])?;
        } else {
            record_blur(&mut b, &p, wv, &g, &tmp, &blurred, &wts[k])?;
            let norm_entry = if bins <= MAX_POOLED_BINS { "orient_norm_regs" } else { "orient_norm" };
            b.dispatch(&Kernel::new("structural", norm_entry).with("BINS", bins as f64), bytemuck::bytes_of(&p), &[blurred.buffer(), normed.buffer()], rows)?;
        }
        if rest > 1 || vec4 {
            // Pooling by 1 drops the rows' padding.
            b.dispatch(
                &Kernel::new("structural", "pool").with("POOL_S", rest as f64),
                bytemuck::bytes_of(&p),
                &[normed.buffer(), out.buffer()],
                [groups_for(bw / rest, WG), groups_exact(bh / rest), groups_exact(bins)],
            )?;
        } else {
            b.copy(normed.buffer(), 0, out.buffer(), 0, (bins * bh * bw * 4) as u64);
        }
    }
    b.submit();
    Ok(outs)
}

/// Largest blur radius of the four-column passes (`structural_vec4.wgsl`: the window is the
/// vec4 on either side of the four outputs).
const MAX_VEC4_RADIUS: usize = 4;

/// `kernel` with the blur `weights` as its pipeline constants `BW0..` (`shaders/prelude_blur.wgsl`;
/// at most [`MAX_CONST_TAPS`], unused ones stay 0).
fn with_blur_weights(kernel: Kernel, weights: &[f32]) -> Kernel {
    const NAMES: [&str; MAX_CONST_TAPS] = [
        "BW0", "BW1", "BW2", "BW3", "BW4", "BW5", "BW6", "BW7", "BW8", "BW9", "BW10", "BW11", "BW12", "BW13", "BW14", "BW15", "BW16", "BW17", "BW18", "BW19",
        "BW20", "BW21", "BW22", "BW23", "BW24",
    ];
    weights.iter().zip(NAMES).fold(kernel, |k, (&wv, name)| k.with(name, wv as f64))
}

/// Optional \[1,2,1\]/4 orientation smoothing and per-pixel L2 normalisation with floor `eps`.
pub fn orient_norm(ctx: &GpuContext, x: &Tensor, smooth: bool, eps: f32) -> GpuResult<Tensor> {
    let [c, h, w] = check::chw("orient_norm", x)?;
    let out = Tensor::empty(ctx, "orient_norm", &[c, h, w], DType::F32)?;
    orient_norm_into(ctx, x, smooth, eps, &out)?;
    Ok(out)
}

/// [`orient_norm`] into a caller's tensor of the input's shape.
pub fn orient_norm_into(ctx: &GpuContext, x: &Tensor, smooth: bool, eps: f32, out: &Tensor) -> GpuResult<()> {
    let [c, h, w] = check::chw("orient_norm", x)?;
    check::out("orient_norm", out, &[c, h, w])?;
    let p = StructuralParams { w: w as u32, h: h as u32, c: c as u32, flag: smooth as u32, eps, ..Default::default() };
    // One load and one store per bin where the bins fit its registers (the same arithmetic).
    let entry = if c <= MAX_POOLED_BINS { "orient_norm_regs" } else { "orient_norm" };
    run_kernel(ctx, Kernel::new("structural", entry).with("BINS", p.c as f64), p, &[x, out], [w, h, 1])
}

/// Average pooling by `s`: `[C, H/s, W/s]` (floor).
pub fn pool(ctx: &GpuContext, x: &Tensor, s: usize) -> GpuResult<Tensor> {
    let [c, h, w] = check::chw("pool", x)?;
    if s == 0 || h / s == 0 || w / s == 0 {
        return Err(shape_err("pool", format!("factor {s} does not fit a {w}x{h} map")));
    }
    let out = Tensor::empty(ctx, "pool", &[c, h / s, w / s], DType::F32)?;
    pool_into(ctx, x, s, &out)?;
    Ok(out)
}

/// [`pool`] into a caller's `[C, H/s, W/s]` tensor.
pub fn pool_into(ctx: &GpuContext, x: &Tensor, s: usize, out: &Tensor) -> GpuResult<()> {
    let [c, h, w] = check::chw("pool", x)?;
    if s == 0 || h / s == 0 || w / s == 0 {
        return Err(shape_err("pool", format!("factor {s} does not fit a {w}x{h} map")));
    }
    check::out("pool", out, &[c, h / s, w / s])?;
    let p = StructuralParams { w: w as u32, h: h as u32, c: c as u32, step: s as u32, ..Default::default() };
    run_kernel(ctx, Kernel::new("structural", "pool").with("POOL_S", s as f64), p, &[x, out], [w / s, h / s, c])
}

/// Neighbour stacking with radius `r` and dilation `d`: `[C·(2r+1)², H, W]`.
pub fn stack(ctx: &GpuContext, x: &Tensor, r: usize, d: usize) -> GpuResult<Tensor> {
    let [c, h, w] = check::chw("stack", x)?;
    let k = 2 * r + 1;
    let out = Tensor::empty(ctx, "stack", &[c * k * k, h, w], DType::F32)?;
    stack_into(ctx, x, r, d, &out)?;
    Ok(out)
}

/// [`stack`] into a caller's `[C·(2r+1)², H, W]` tensor.
pub fn stack_into(ctx: &GpuContext, x: &Tensor, r: usize, d: usize, out: &Tensor) -> GpuResult<()> {
    let [c, h, w] = check::chw("stack", x)?;
    let k = 2 * r + 1;
    check::out("stack", out, &[c * k * k, h, w])?;
    let p = StructuralParams { w: w as u32, h: h as u32, c: c as u32, radius: r as u32, step: d as u32, ..Default::default() };
    run(ctx, "stack", p, &[x, out], [w, h, c * k * k])
}

/// Per-position normalisation over channels (optionally zero-mean first), floor `eps`.
pub fn l2norm(ctx: &GpuContext, x: &Tensor, zero_mean: bool, eps: f32) -> GpuResult<Tensor> {
    let [c, h, w] = check::chw("l2norm", x)?;
    let out = Tensor::empty(ctx, "l2norm", &[c, h, w], DType::F32)?;
    l2norm_into(ctx, x, zero_mean, eps, &out)?;
    Ok(out)
}

/// [`l2norm`] into a caller's tensor of the input's shape.
pub fn l2norm_into(ctx: &GpuContext, x: &Tensor, zero_mean: bool, eps: f32, out: &Tensor) -> GpuResult<()> {
    let [c, h, w] = check::chw("l2norm", x)?;
    check::out("l2norm", out, &[c, h, w])?;
    let p = StructuralParams { w: w as u32, h: h as u32, c: c as u32, flag: zero_mean as u32, eps, ..Default::default() };
    run(ctx, "l2norm", p, &[x, out], [w, h, 1])
}

/// Bilinear resample of a gray image `[H, W]` under a homography to `[2, oh, ow]`: plane 0
/// the values, plane 1 the validity mask (1 inside the source). `hm` (row-major 3×3) maps
/// output pixel coordinates to source pixel coordinates (continuous, centres at +0.5).
pub fn warp(ctx: &GpuContext, img: &Tensor, hm: &[f32; 9], ow: usize, oh: usize) -> GpuResult<Tensor> {
    let out = Tensor::empty(ctx, "warp", &[2, oh, ow], DType::F32)?;
    warp_into(ctx, img, hm, &out)?;
    Ok(out)
}

/// [`warp`] into a caller's `[2, oh, ow]` tensor.
pub fn warp_into(ctx: &GpuContext, img: &Tensor, hm: &[f32; 9], out: &Tensor) -> GpuResult<()> {
    let (h, w) = match img.shape() {
        [h, w] => (*h, *w),
        s => return Err(shape_err("warp", format!("expected a gray image [H, W], got {s:?}"))),
    };
    check::f32("warp", "img", img)?;
    let [two, oh, ow] = check::chw("warp", out)?;
    if two != 2 {
        return Err(shape_err("warp", format!("output must be [2, oh, ow], got {:?}", out.shape())));
    }
    let mut aux = hm.to_vec();
    aux.extend_from_slice(&[w as f32, h as f32]);
    let at = Tensor::from_f32(ctx, "warp matrix", &[11], &aux)?;
    let p = StructuralParams { w: w as u32, h: h as u32, step: ow as u32, flag: oh as u32, ..Default::default() };
    run(ctx, "warp", p, &[img, out, &at], [ow, oh, 1])
}

/// The CFOG chain at one scale (gradient bins, Gaussian σ, orientation smoothing, per-pixel
/// L2 with floor eps): `[bins, H, W]`.
pub fn cfog(ctx: &GpuContext, img: &Tensor, bins: usize, sigma: f32, smooth_orient: bool, eps: f32) -> GpuResult<Tensor> {
    let g = gradient_bins(ctx, img, bins)?;
    let b = blur(ctx, &g, sigma)?;
    orient_norm(ctx, &b, smooth_orient, eps)
}
