//! Elementwise steps of RoMa's ConvRefiner and Decoder (`shaders/roma_refine.wgsl`, romatch
//! matcher.py); CPU reference in [`crate::cpu::roma_refine`].
//!
//! - [`displacement`]: `k · (flow − cell centre)` per cell, the input of the refiner's
//!   displacement embedding (`k = 40/32 · scale_factor`).
//! - [`refine_update`]: `flow += stride · (Δx / (4·w1), Δy / (4·h1))`, `certainty += Δc` after
//!   a refiner.
//! - [`bias_channels`]: `x[b, c] += bias[c]` in place (a 1×1 conv done as a matrix product).
//!
//! Flows are `[B, 2, h, w]` normalised coordinates (x plane, then y; −1 and 1 are the outer
//! edges of the map, align_corners = false), certainties `[B, 1, h, w]` logits.

use bytemuck::{Pod, Zeroable};

use super::check::shape_err;
use super::grid_sample::linspace_f32;
use super::{groups_2d, groups_for, DType, GpuContext, GpuResult, Kernel, Tensor};

/// Workgroup size of `roma_refine.wgsl` (`WG`).
const WG: usize = 256;

/// Uniform of `roma_refine.wgsl` (see the WGSL `Params`).
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, Debug, Default)]
pub struct RefineParams {
    /// Batch size.
    pub batch: u32,
    /// Map height, cells.
    pub h: u32,
    /// Map width, cells.
    pub w: u32,
    /// `bias_channels`: channels of the biased map.
    pub channels: u32,
    /// `displacement`: the factor k; `update`: the stride.
    pub scale_x: f32,
    /// Same for the y component.
    pub scale_y: f32,
    /// `update`: divisor of Δx (`refine_init · w1`).
    pub div_x: f32,
    /// `update`: divisor of Δy (`refine_init · h1`).
    pub div_y: f32,
}

/// `(B, h, w)` of an f32 `[B, channels, h, w]` tensor.
fn dims(op: &'static str, what: &str, t: &Tensor, channels: usize) -> GpuResult<(usize, usize, usize)> {
    match *t.shape() {
        [b, c, h, w] if c == channels && t.dtype() == DType::F32 && b * h * w > 0 => Ok((b, h, w)),
        _ => Err(shape_err(op, format!("{what} must be a non-empty f32 [B, {channels}, h, w], got {:?} {:?}", t.dtype(), t.shape()))),
    }
}

/// Cell centres of an `n`-cell axis in normalised coordinates, `torch.linspace(−1 + 1/n, 1 −
/// 1/n, n)` in f32 (romatch's `get_placeholder_flow`, the refiner's `im_A_coords`).
pub fn cell_centres(n: usize) -> Vec<f32> {
    let e = 1.0 / n as f32;
    linspace_f32(-1.0 + e, 1.0 - e, n)
}

/// `k · (flow − cell centre)` of `flow` `[B, 2, h, w]`: x plane minus the column centres, y
/// plane minus the row centres ([`cell_centres`]). Output `[B, 2, h, w]`.
pub fn displacement(ctx: &GpuContext, flow: &Tensor, k: f32) -> GpuResult<Tensor> {
    let h = flow.shape().get(2).copied().unwrap_or(0);
    displacement_rows(ctx, flow, k, 0, h)
}

/// [`displacement`] of a row band: `flow` `[B, 2, h, w]` holds rows `row0 .. row0 + h` of a
/// map of `whole_h` rows, whose row centres ([`cell_centres`] of `whole_h`) it subtracts.
pub fn displacement_rows(ctx: &GpuContext, flow: &Tensor, k: f32, row0: usize, whole_h: usize) -> GpuResult<Tensor> {
    const OP: &str = "roma_refine::displacement";
    let (b, h, w) = dims(OP, "flow", flow, 2)?;
    if row0 + h > whole_h {
        return Err(shape_err(OP, format!("rows {row0}..{} of a map of {whole_h} rows", row0 + h)));
    }
    let ys = cell_centres(whole_h);
    let coords = Tensor::from_f32(ctx, "cell centres", &[w + h], &[cell_centres(w), ys[row0..row0 + h].to_vec()].concat())?;
    let out = Tensor::empty(ctx, "displacement", &[b, 2, h, w], DType::F32)?;
    let p = RefineParams { batch: b as u32, h: h as u32, w: w as u32, channels: 0, scale_x: k, scale_y: k, div_x: 1.0, div_y: 1.0 };
    let groups = groups_2d(groups_for(b * 2 * h * w, WG), ctx.limits().max_compute_workgroups_per_dimension);
    ctx.dispatch(&Kernel::new("roma_refine", "displacement"), bytemuck::bytes_of(&p), &[out.buffer(), flow.buffer(), coords.buffer()], groups)?;
    Ok(out)
}

/// The decoder's update after the refiner at `stride` (pixels per cell): `flow` `[B, 2, h, w]`,
/// `certainty` `[B, 1, h, w]`, `delta` `[B, 3, h, w]` (the refiner's Δx, Δy, Δcertainty);
/// `div = (refine_init · w1, refine_init · h1)` with the stride-1 size `(h1, w1)`. Returns the
/// new `(flow, certainty)`.
pub fn refine_update(ctx: &GpuContext, flow: &Tensor, certainty: &Tensor, delta: &Tensor, stride: f32, div: (f32, f32)) -> GpuResult<(Tensor, Tensor)> {
    const OP: &str = "roma_refine::refine_update";
    let (b, h, w) = dims(OP, "flow", flow, 2)?;
    if dims(OP, "certainty", certainty, 1)? != (b, h, w) || dims(OP, "delta", delta, 3)? != (b, h, w) {
        return Err(shape_err(OP, format!("certainty {:?} and delta {:?} must match flow {:?}", certainty.shape(), delta.shape(), flow.shape())));
    }
    let f = Tensor::empty(ctx, "refined flow", &[b, 2, h, w], DType::F32)?;
    let c = Tensor::empty(ctx, "refined certainty", &[b, 1, h, w], DType::F32)?;
    let p = RefineParams { batch: b as u32, h: h as u32, w: w as u32, channels: 0, scale_x: stride, scale_y: stride, div_x: div.0, div_y: div.1 };
    let groups = groups_2d(groups_for(b * h * w, WG), ctx.limits().max_compute_workgroups_per_dimension);
    ctx.dispatch(
        &Kernel::new("roma_refine", "update"),
        bytemuck::bytes_of(&p),
        &[f.buffer(), flow.buffer(), delta.buffer(), certainty.buffer(), c.buffer()],
        groups,
    )?;
    Ok((f, c))
}

/// Adds `bias[c]` to every element of channel `c` of `x` `[B, C, h, w]` (or `[B, C, h·w]`), in
/// place.
pub fn bias_channels(ctx: &GpuContext, x: &Tensor, bias: &Tensor) -> GpuResult<()> {
    const OP: &str = "roma_refine::bias_channels";
    let s = x.shape();
    let ok = x.dtype() == DType::F32 && (s.len() == 3 || s.len() == 4) && s.iter().product::<usize>() > 0;
    if !ok || bias.dtype() != DType::F32 || bias.shape() != [s[1]] {
        return Err(shape_err(
            OP,
            format!("x {:?} {s:?} must be a non-empty f32 [B, C, ..] and bias {:?} {:?} f32 [C]", x.dtype(), bias.dtype(), bias.shape()),
        ));
    }
    let (b, c) = (s[0], s[1]);
    let hw: usize = s[2..].iter().product();
    let p = RefineParams { batch: b as u32, h: 1, w: hw as u32, channels: c as u32, scale_x: 0.0, scale_y: 0.0, div_x: 1.0, div_y: 1.0 };
    let groups = groups_2d(groups_for(b * c * hw, WG), ctx.limits().max_compute_workgroups_per_dimension);
    ctx.dispatch(&Kernel::new("roma_refine", "bias_channels"), bytemuck::bytes_of(&p), &[x.buffer(), bias.buffer()], groups)
}
