//! Dtype conversion (`shaders/cast.wgsl`) between f32 and packed f16 on the device, of whole
//! tensors or of row ranges of NCHW maps. CPU reference in [`crate::cpu::cast`].

use bytemuck::{Pod, Zeroable};

use super::check::{self, shape_err};
use super::{groups_2d, groups_for, DType, GpuContext, GpuResult, Kernel, Tensor};

/// Workgroup size of `cast.wgsl`.
const WG: usize = 256;

/// Uniform of `cast.wgsl`: output item `i` is item `i % plane` of plane `i / plane` (items are
/// elements when widening, words of two f16 when narrowing); see the shader.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, Debug, Default)]
pub struct CastParams {
    /// Output items in all.
    pub n: u32,
    /// Output items per plane.
    pub plane: u32,
    /// Source elements per plane.
    pub src_plane: u32,
    /// First source element of every plane.
    pub src_off: u32,
    /// Output items per plane of the output tensor.
    pub dst_plane: u32,
    /// First output item of every plane.
    pub dst_off: u32,
    /// Padding to 32 bytes.
    pub _pad: [u32; 2],
}

fn run(ctx: &GpuContext, entry: &'static str, p: CastParams, src: &Tensor, out: &Tensor) -> GpuResult<()> {
    if p.n == 0 {
        return Ok(());
    }
    let groups = groups_2d(groups_for(p.n as usize, WG), ctx.limits().max_compute_workgroups_per_dimension);
    ctx.dispatch(&Kernel::new("cast", entry), bytemuck::bytes_of(&p), &[src.buffer(), out.buffer()], groups)
}

fn whole(n: usize) -> CastParams {
    CastParams { n: n as u32, plane: n.max(1) as u32, src_plane: n as u32, src_off: 0, dst_plane: n as u32, dst_off: 0, _pad: [0; 2] }
}

/// Widens the f16 tensor `src` into the f32 tensor `out` (same element count, any shapes):
/// exact (every f16 is an f32).
pub fn f16_to_f32_into(ctx: &GpuContext, src: &Tensor, out: &Tensor) -> GpuResult<()> {
    if src.dtype() != DType::F16 || out.dtype() != DType::F32 || src.numel() != out.numel() {
        return Err(shape_err(
            "cast::f16_to_f32",
            format!("src must be f16 and out f32 with the same element count, got {:?} {:?} and {:?} {:?}", src.dtype(), src.shape(), out.dtype(), out.shape()),
        ));
    }
    run(ctx, "f16_to_f32", whole(src.numel()), src, out)
}

/// `t` as an f32 tensor: `t` itself when it is f32, else a widened copy of its f16 values
/// (same shape). Errors for u32 tensors.
pub fn to_f32(ctx: &GpuContext, t: &Tensor) -> GpuResult<Tensor> {
    match t.dtype() {
        DType::F32 => Ok(t.clone()),
        DType::F16 => {
            let out = Tensor::empty(ctx, "f16 widened", t.shape(), DType::F32)?;
            f16_to_f32_into(ctx, t, &out)?;
            Ok(out)
        }
        DType::U32 => Err(shape_err("cast::to_f32", format!("tensor {:?} is u32", t.shape()))),
    }
}

/// Rows `r0 .. r1` of `x` `[B, C, H, W]` (f32 or f16) as a new f32 tensor `[B, C, r1 − r0, W]`:
/// buffer copies for f32, the exact widening for f16.
pub fn rows_f32(ctx: &GpuContext, x: &Tensor, r0: usize, r1: usize) -> GpuResult<Tensor> {
    const OP: &str = "cast::rows_f32";
    let [b, c, h, w] = match x.dtype() {
        DType::U32 => return Err(shape_err(OP, format!("x {:?} is u32", x.shape()))),
        d => check::nchw_of(OP, "x", x, d)?,
    };
    if r0 >= r1 || r1 > h {
        return Err(shape_err(OP, format!("rows {r0}..{r1} of x {:?}", x.shape())));
    }
    let rows = r1 - r0;
    let out = Tensor::empty(ctx, "rows f32", &[b, c, rows, w], DType::F32)?;
    if x.dtype() == DType::F32 {
        // One buffer copy per plane (an empty tensor has nothing to copy).
        if out.numel() > 0 {
            super::concat::copy_rows(ctx, x, r0, r1, &out, 0)?;
        }
    } else {
        let (plane, src_plane) = (rows * w, h * w);
        let p = CastParams {
            n: (b * c * plane) as u32,
            plane: plane.max(1) as u32,
            src_plane: src_plane as u32,
            src_off: (r0 * w) as u32,
            dst_plane: plane as u32,
            dst_off: 0,
            _pad: [0; 2],
        };
        run(ctx, "f16_to_f32", p, x, &out)?;
    }
    Ok(out)
}

/// Narrows rows `s0 .. s1` of the f32 map `src` `[B, C, hs, W]` into rows `d0 .. d0 + (s1 −
/// s0)` of the f16 map `dst` `[B, C, H, W]` (same B, C, W): each value becomes one of its two
/// nearest f16 values (WGSL `pack2x16float`; round to nearest even on the adapters we know),
/// values past the f16 range (±65504) are indeterminate. f16 packs two values per word, so
/// `W·(s1 − s0)`, `W·s0` (the source offset may be odd), `W·d0` and `H·W` must be even: true
/// whenever `W` is even.
pub fn narrow_rows_into(ctx: &GpuContext, src: &Tensor, s0: usize, s1: usize, dst: &Tensor, d0: usize) -> GpuResult<()> {
    const OP: &str = "cast::narrow_rows_into";
    let [b, c, hs, w] = check::nchw_of(OP, "src", src, DType::F32)?;
    let [db, dc, h, dw] = check::nchw_of(OP, "dst", dst, DType::F16)?;
    if (db, dc, dw) != (b, c, w) || s0 >= s1 || s1 > hs || d0 + (s1 - s0) > h {
        return Err(shape_err(OP, format!("rows {s0}..{s1} of src {:?} into row {d0} of dst {:?}", src.shape(), dst.shape())));
    }
    let rows = s1 - s0;
    if (w * rows) % 2 == 1 || (w * d0) % 2 == 1 || (h * w) % 2 == 1 {
        return Err(shape_err(OP, format!("f16 rows must pack into whole words: W {w}, {rows} rows at row {d0} of H {h}")));
    }
    let plane = w * rows / 2;
    let p = CastParams {
        n: (b * c * plane) as u32,
        plane: plane.max(1) as u32,
        src_plane: (hs * w) as u32,
        src_off: (s0 * w) as u32,
        dst_plane: (h * w / 2) as u32,
        dst_off: (d0 * w / 2) as u32,
        _pad: [0; 2],
    };
    run(ctx, "f32_to_f16", p, src, dst)
}

/// `x` `[B, C, H, W]` f32 narrowed to a new f16 tensor (see [`narrow_rows_into`]; `H·W` even).
pub fn to_f16(ctx: &GpuContext, x: &Tensor) -> GpuResult<Tensor> {
    let [_, _, h, _] = check::nchw_of("cast::to_f16", "x", x, DType::F32)?;
    let out = Tensor::empty(ctx, "f16 narrowed", x.shape(), DType::F16)?;
    narrow_rows_into(ctx, x, 0, h, &out, 0)?;
    Ok(out)
}
