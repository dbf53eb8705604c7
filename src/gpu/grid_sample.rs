//! Bilinear sampling at normalised coordinates (`shaders/grid_sample.wgsl`): PyTorch
//! `F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=False)` and
//! RoMa's `local_correlation` fused with it. CPU reference in [`crate::cpu::grid_sample`].
//!
//! Coordinates are normalised: `x = -1` / `1` are the left / right edges of the map (not the
//! border pixel centres), pixel column `((x + 1)·W − 1) / 2` (centres at +0.5,
//! docs/architecture.md §5); samples outside read zeros. Bilinear resizing of flow and certainty maps
//! (`F.interpolate(mode="bilinear", align_corners=False)`) is [`super::resample::bilinear`].

use bytemuck::{Pod, Zeroable};

use super::check::{self, shape_err};
use super::{groups_2d, groups_for, DType, GpuContext, GpuResult, Kernel, Tensor};

/// Workgroup size of `grid_sample.wgsl` (`WG`).
const WG: usize = 64;

/// Uniform of `grid_sample.wgsl` (see the WGSL `Params`).
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, Debug, Default)]
pub struct GridSampleParams {
    /// Batch size.
    pub batch: u32,
    /// Channels.
    pub c: u32,
    /// Height of the sampled map, pixels.
    pub h: u32,
    /// Width of the sampled map, pixels.
    pub w: u32,
    /// Grid (output) height.
    pub out_h: u32,
    /// Grid (output) width.
    pub out_w: u32,
    /// Elements between the x and y components of a grid point.
    pub grid_cstride: u32,
    /// Elements between consecutive grid points.
    pub grid_pstride: u32,
    /// Elements between batches of the grid.
    pub grid_bstride: u32,
    /// Local correlation: window side `2r + 1`.
    pub taps: u32,
    /// Local correlation: `sqrt(C)`, the divisor of the query features (as the reference's
    /// `feature0 / c**0.5`).
    pub sqrt_c: f32,
    /// Padding.
    pub _pad: u32,
}

/// Memory layout of a grid of normalised `(x, y)` points.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GridLayout {
    /// `[B, Ho, Wo, 2]`: PyTorch's `grid` argument.
    PointsLast,
    /// `[B, 2, Ho, Wo]`: RoMa's flow tensors (x plane, then y plane).
    Planes,
}

impl GridLayout {
    /// `(batch, out_h, out_w)` of `grid` in this layout, if it has one.
    fn dims(self, shape: &[usize]) -> Option<(usize, usize, usize)> {
        match (self, shape) {
            (GridLayout::PointsLast, &[b, h, w, 2]) => Some((b, h, w)),
            (GridLayout::Planes, &[b, 2, h, w]) => Some((b, h, w)),
            _ => None,
        }
    }

    /// `(component, point, batch)` strides for a grid of `out_h × out_w` points.
    pub fn strides(self, out_h: usize, out_w: usize) -> (usize, usize, usize) {
        match self {
            GridLayout::PointsLast => (1, 2, 2 * out_h * out_w),
            GridLayout::Planes => (out_h * out_w, 1, 2 * out_h * out_w),
        }
    }
}

fn grid_dims(op: &'static str, grid: &Tensor, layout: GridLayout, batch: usize) -> GpuResult<(usize, usize)> {
    let want = match layout {
        GridLayout::PointsLast => "[B, Ho, Wo, 2]",
        GridLayout::Planes => "[B, 2, Ho, Wo]",
    };
    match layout.dims(grid.shape()) {
        Some((b, h, w)) if b == batch && grid.dtype() == DType::F32 && h * w > 0 => Ok((h, w)),
        _ => Err(shape_err(op, format!("grid must be f32 {want} with B = {batch}, got {:?} {:?}", grid.dtype(), grid.shape()))),
    }
}

/// `F.grid_sample(x, grid, "bilinear", "zeros", align_corners=False)`: `x` `[B, C, H, W]`,
/// `grid` of normalised `(x, y)` in `layout`, output `[B, C, Ho, Wo]`.
pub fn grid_sample(ctx: &GpuContext, x: &Tensor, grid: &Tensor, layout: GridLayout) -> GpuResult<Tensor> {
    const OP: &str = "grid_sample::grid_sample";
    let [b, c, _, _] = check::nchw(OP, "x", x)?;
    let (oh, ow) = grid_dims(OP, grid, layout, b)?;
    let out = Tensor::empty(ctx, "grid_sample out", &[b, c, oh, ow], DType::F32)?;
    grid_sample_into(ctx, x, grid, layout, &out)?;
    Ok(out)
}

/// [`grid_sample`] into an existing f32 `[B, C, Ho, Wo]` tensor.
pub fn grid_sample_into(ctx: &GpuContext, x: &Tensor, grid: &Tensor, layout: GridLayout, out: &Tensor) -> GpuResult<()> {
    const OP: &str = "grid_sample::grid_sample";
    let [b, c, h, w] = check::nchw(OP, "x", x)?;
    let (oh, ow) = grid_dims(OP, grid, layout, b)?;
    check::out(OP, out, &[b, c, oh, ow])?;
    let (cs, ps, bs) = layout.strides(oh, ow);
    let p = GridSampleParams {
        batch: b as u32,
        c: c as u32,
        h: h as u32,
        w: w as u32,
        out_h: oh as u32,
        out_w: ow as u32,
        grid_cstride: cs as u32,
        grid_pstride: ps as u32,
        grid_bstride: bs as u32,
        taps: 0,
        sqrt_c: 1.0,
        _pad: 0,
    };
    let groups = groups_2d(groups_for(b * c * oh * ow, WG), ctx.limits().max_compute_workgroups_per_dimension);
    ctx.dispatch(&Kernel::new("grid_sample", "grid_sample"), bytemuck::bytes_of(&p), &[x.buffer(), grid.buffer(), out.buffer()], groups)
}

/// `torch.linspace(start, end, steps)` in f32 as PyTorch computes it: `step = (end − start) /
/// (steps − 1)`, the first half counted up from `start`, the second half down from `end`.
pub fn linspace_f32(start: f32, end: f32, steps: usize) -> Vec<f32> {
    if steps == 1 {
        return vec![start];
    }
    let step = (end - start) / (steps - 1) as f32;
    let half = steps / 2;
    (0..steps).map(|i| if i < half { start + step * i as f32 } else { end - step * (steps - 1 - i) as f32 }).collect()
}

/// RoMa's local window in normalised coordinates for a `h × w` map: `(x offsets, y offsets)`,
/// each `linspace(−2r/n, 2r/n, 2r+1)` (one pixel = 2/n), in f32 as the reference builds them.
/// Tap `k` of the window is `(x[k % (2r+1)], y[k / (2r+1)])` (y slow, x fast).
pub fn local_window(radius: usize, h: usize, w: usize) -> (Vec<f32>, Vec<f32>) {
    let n = 2 * radius + 1;
    let half = |side: usize| (2.0 * radius as f64 / side as f64) as f32;
    (linspace_f32(-half(w), half(w), n), linspace_f32(-half(h), half(h), n))
}

/// RoMa's `local_correlation(f0, f1, r, flow)`: for every pixel `(i, j)` of `f0` `[B, C, H, W]`
/// and every tap `k = ky·(2r+1) + kx` of the `(2r+1)²` window ([`local_window`], pixel steps
/// of `f0`'s size), `out[b, k, i, j] = Σ_c f0[b, c, i, j] / sqrt(C) · f1[b, c](warp[b, i, j] +
/// offset_k)` with `f1` `[B, C, H1, W1]` sampled as [`grid_sample`] (bilinear, zero padding).
/// `warp` holds normalised `(x, y)` per pixel of `f0` in `layout` (RoMa passes its flow
/// `[B, 2, H, W]`, [`GridLayout::Planes`]). Output `[B, (2r+1)², H, W]`; the window samples are
/// never stored.
pub fn local_correlation(ctx: &GpuContext, f0: &Tensor, f1: &Tensor, warp: &Tensor, layout: GridLayout, radius: usize) -> GpuResult<Tensor> {
    let [b, _, h, w] = check::nchw("grid_sample::local_correlation", "f0", f0)?;
    let k = (2 * radius + 1) * (2 * radius + 1);
    let out = Tensor::empty(ctx, "local_corr out", &[b, k, h, w], DType::F32)?;
    local_correlation_into(ctx, f0, f1, warp, layout, radius, &out)?;
    Ok(out)
}

/// [`local_correlation`] into an existing f32 `[B, (2r+1)², H, W]` tensor.
pub fn local_correlation_into(ctx: &GpuContext, f0: &Tensor, f1: &Tensor, warp: &Tensor, layout: GridLayout, radius: usize, out: &Tensor) -> GpuResult<()> {
    let [_, _, h, w] = check::nchw("grid_sample::local_correlation", "f0", f0)?;
    local_correlation_window_into(ctx, f0, f1, warp, layout, radius, (h, w), out)
}

/// [`local_correlation_into`] with the window's pixel steps those of a `window_hw` = `(H, W)`
/// map instead of `f0`'s own size: for a row band of `f0` (and its rows of `warp`), whose
/// window is that of the whole map (the cells' arithmetic is then the whole map's).
#[allow(clippy::too_many_arguments)]
pub fn local_correlation_window_into(
    ctx: &GpuContext,
    f0: &Tensor,
    f1: &Tensor,
    warp: &Tensor,
    layout: GridLayout,
    radius: usize,
    window_hw: (usize, usize),
    out: &Tensor,
) -> GpuResult<()> {
    const OP: &str = "grid_sample::local_correlation";
    let [b, c, h, w] = check::nchw(OP, "f0", f0)?;
    if window_hw.0 == 0 || window_hw.1 == 0 {
        return Err(shape_err(OP, format!("window size {window_hw:?} must be positive")));
    }
    let [b1, c1, h1, w1] = check::nchw(OP, "f1", f1)?;
    if (b1, c1) != (b, c) {
        return Err(shape_err(OP, format!("f1 {:?} must have the batch and channels of f0 {:?}", f1.shape(), f0.shape())));
    }
    let (gh, gw) = grid_dims(OP, warp, layout, b)?;
    if (gh, gw) != (h, w) {
        return Err(shape_err(OP, format!("warp {:?} must have one point per pixel of f0 {:?}", warp.shape(), f0.shape())));
    }
    if radius > u16::MAX as usize {
        return Err(shape_err(OP, format!("radius {radius} is too large")));
    }
    let taps = 2 * radius + 1;
    check::out(OP, out, &[b, taps * taps, h, w])?;
    let (ox, oy) = local_window(radius, window_hw.0, window_hw.1);
    let offsets = Tensor::from_f32(ctx, "local window", &[2 * taps], &[ox, oy].concat())?;
    let (cs, ps, bs) = layout.strides(h, w);
    let p = GridSampleParams {
        batch: b as u32,
        c: c as u32,
        h: h1 as u32,
        w: w1 as u32,
        out_h: h as u32,
        out_w: w as u32,
        grid_cstride: cs as u32,
        grid_pstride: ps as u32,
        grid_bstride: bs as u32,
        taps: taps as u32,
        sqrt_c: (c as f64).sqrt() as f32,
        _pad: 0,
    };
    let groups = groups_2d(groups_for(b * h * w * taps * taps, WG), ctx.limits().max_compute_workgroups_per_dimension);
    ctx.dispatch(
        &Kernel::new("grid_sample", "local_corr"),
        bytemuck::bytes_of(&p),
        &[f1.buffer(), warp.buffer(), out.buffer(), f0.buffer(), offsets.buffer()],
        groups,
    )
}
