//! Masked template NCC (`shaders/template.wgsl`), the workhorse of weight-free retrieval:
//! a structural descriptor of the query, warped by a rotation/scale hypothesis, scored at every
//! cell of the search area's descriptor. CPU reference in [`crate::cpu::template`].

use bytemuck::{Pod, Zeroable};

use super::check::shape_err;
use super::{DType, GpuContext, GpuResult, Kernel, Tensor};

/// Channels the shader accumulates in registers (two 9-bin CFOG scales).
pub const MAX_CHANNELS: usize = 18;
/// Workgroup edge (8 × 8 invocations).
const WG: usize = 8;

/// Uniform of `template.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, Debug)]
pub struct TemplateParams {
    /// Map width, cells.
    pub map_w: u32,
    /// Map height, cells.
    pub map_h: u32,
    /// Template width, cells.
    pub t_w: u32,
    /// Template height, cells.
    pub t_h: u32,
    /// Channels.
    pub channels: u32,
    /// Template cell on the scored map cell, x.
    pub cx: i32,
    /// Template cell on the scored map cell, y.
    pub cy: i32,
    /// Least effective weight for a score.
    pub min_weight: f32,
}

/// NCC of `tmpl` (`[C, th, tw]`, weights `mask` `[th, tw]`) centred at every cell of `map`
/// (`[C, H, W]`, validity `valid` `[H, W]`), written into `out` (`[H, W]`). The template's
/// centre cell is `(tw/2, th/2)`. Scores are in [−1, 1]; −1 where the overlap weight is below
/// `min_weight` or a side is flat.
pub fn template_ncc_into(ctx: &GpuContext, map: &Tensor, valid: &Tensor, tmpl: &Tensor, mask: &Tensor, min_weight: f32, out: &Tensor) -> GpuResult<()> {
    let op = "template_ncc";
    let (ms, ts) = (map.shape(), tmpl.shape());
    if ms.len() != 3 || ts.len() != 3 || ms[0] != ts[0] {
        return Err(shape_err(op, format!("map {ms:?} and template {ts:?} must be [C,H,W] with equal C")));
    }
    let (c, h, w, th, tw) = (ms[0], ms[1], ms[2], ts[1], ts[2]);
    if c > MAX_CHANNELS || c == 0 {
        return Err(shape_err(op, format!("{c} channels; 1..={MAX_CHANNELS} supported")));
    }
    if valid.numel() != h * w || mask.numel() != th * tw || out.numel() != h * w {
        return Err(shape_err(
            op,
            format!("valid {:?} / mask {:?} / out {:?} do not fit map {ms:?}, template {ts:?}", valid.shape(), mask.shape(), out.shape()),
        ));
    }
    for t in [map, valid, tmpl, mask, out] {
        if t.dtype() != DType::F32 {
            return Err(shape_err(op, "all tensors must be f32".into()));
        }
    }
    let p = TemplateParams {
        map_w: w as u32,
        map_h: h as u32,
        t_w: tw as u32,
        t_h: th as u32,
        channels: c as u32,
        cx: (tw / 2) as i32,
        cy: (th / 2) as i32,
        min_weight,
    };
    let groups = [w.div_ceil(WG) as u32, h.div_ceil(WG) as u32, 1];
    ctx.dispatch(&Kernel::new("template", "ncc"), bytemuck::bytes_of(&p), &[map.buffer(), valid.buffer(), tmpl.buffer(), mask.buffer(), out.buffer()], groups)
}

/// As [`template_ncc_into`], allocating the output.
pub fn template_ncc(ctx: &GpuContext, map: &Tensor, valid: &Tensor, tmpl: &Tensor, mask: &Tensor, min_weight: f32) -> GpuResult<Tensor> {
    let s = map.shape();
    let (h, w) = if s.len() == 3 { (s[1], s[2]) } else { (0, 0) };
    let out = Tensor::empty(ctx, "template ncc", &[h.max(1), w.max(1)], DType::F32)?;
    template_ncc_into(ctx, map, valid, tmpl, mask, min_weight, &out)?;
    Ok(out)
}
