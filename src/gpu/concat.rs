//! Channel concatenation and batch slicing of NCHW f32 tensors (batch slices also of f16 ones
//! whose items are whole words) by buffer copies (no kernel):
//! one copy per batch item and part, all offsets multiples of 4 bytes.

use super::check::{self, shape_err};
use super::{DType, GpuContext, GpuResult, Tensor};

/// `torch.cat(parts, dim=1)`: every part `[B, C_i, H, W]` f32 with the same B, H, W; output
/// `[B, Σ C_i, H, W]`.
pub fn concat_channels(ctx: &GpuContext, parts: &[&Tensor]) -> GpuResult<Tensor> {
    const OP: &str = "concat::concat_channels";
    let first = parts.first().ok_or_else(|| shape_err(OP, "no parts".into()))?;
    let [b, _, h, w] = check::nchw(OP, "part", first)?;
    let mut c = 0;
    for p in parts {
        let [pb, pc, ph, pw] = check::nchw(OP, "part", p)?;
        if (pb, ph, pw) != (b, h, w) {
            return Err(shape_err(OP, format!("part {:?} does not match the batch and size of {:?}", p.shape(), first.shape())));
        }
        c += pc;
    }
    let out = Tensor::empty(ctx, "concat", &[b, c, h, w], DType::F32)?;
    let hw = (h * w * 4) as u64;
    let mut batch = ctx.batch();
    let mut off = 0u64;
    for p in parts {
        let pc = p.shape()[1] as u64;
        for bi in 0..b as u64 {
            batch.copy(p.buffer(), bi * pc * hw, out.buffer(), (bi * c as u64) * hw + off, pc * hw);
        }
        off += pc * hw;
    }
    batch.submit();
    Ok(out)
}

/// Items `start .. start + count` of `x` `[B, ...]` (f32, or f16 whose items hold an even
/// element count: buffer copies start on whole 4-byte words) as a new tensor `[count, ...]` of
/// the same dtype.
pub fn slice_batch(ctx: &GpuContext, x: &Tensor, start: usize, count: usize) -> GpuResult<Tensor> {
    const OP: &str = "concat::slice_batch";
    let s = x.shape();
    let per = if s.is_empty() { 0 } else { x.numel() / s[0].max(1) };
    let packs = match x.dtype() {
        DType::F32 => true,
        DType::F16 => per % 2 == 0,
        DType::U32 => false,
    };
    if s.is_empty() || start + count > s[0] || count == 0 || !packs {
        return Err(shape_err(OP, format!("items {start}..{} of {:?} {:?} (f32, or f16 items of whole words)", start + count, x.dtype(), s)));
    }
    let item = (per * x.dtype().size()) as u64;
    let mut shape = s.to_vec();
    shape[0] = count;
    let out = Tensor::empty(ctx, "batch slice", &shape, x.dtype())?;
    let mut b = ctx.batch();
    b.copy(x.buffer(), start as u64 * item, out.buffer(), 0, count as u64 * item);
    b.submit();
    Ok(out)
}

/// Writes `part` `[n, ...]` into items `start .. start + n` of `out` `[B, ...]` (same trailing
/// shape, f32).
pub fn write_batch(ctx: &GpuContext, part: &Tensor, out: &Tensor, start: usize) -> GpuResult<()> {
    const OP: &str = "concat::write_batch";
    let (s, o) = (part.shape(), out.shape());
    if s.is_empty() || o.is_empty() || s[1..] != o[1..] || start + s[0] > o[0] || part.dtype() != DType::F32 || out.dtype() != DType::F32 {
        return Err(shape_err(OP, format!("part {:?} {:?} at item {start} of {:?} {:?}", part.dtype(), s, out.dtype(), o)));
    }
    let item = (part.numel() / s[0].max(1) * 4) as u64;
    let mut b = ctx.batch();
    b.copy(part.buffer(), 0, out.buffer(), start as u64 * item, s[0] as u64 * item);
    b.submit();
    Ok(())
}

/// Copies rows `s0 .. s1` of every plane of `src` `[B, C, hs, W]` into rows `d0 .. d0 + (s1 −
/// s0)` of `dst` `[B, C, H, W]` (f32, same B, C, W): one buffer copy per plane.
pub fn copy_rows(ctx: &GpuContext, src: &Tensor, s0: usize, s1: usize, dst: &Tensor, d0: usize) -> GpuResult<()> {
    const OP: &str = "concat::copy_rows";
    let [b, c, hs, w] = check::nchw(OP, "src", src)?;
    let [db, dc, h, dw] = check::nchw(OP, "dst", dst)?;
    if (db, dc, dw) != (b, c, w) || s0 >= s1 || s1 > hs || d0 + (s1 - s0) > h {
        return Err(shape_err(OP, format!("rows {s0}..{s1} of {:?} into row {d0} of {:?}", src.shape(), dst.shape())));
    }
    let f = 4u64;
    let (row, n) = (w as u64 * f, (s1 - s0) as u64);
    let mut batch = ctx.batch();
    for q in 0..(b * c) as u64 {
        batch.copy(src.buffer(), (q * hs as u64 + s0 as u64) * row, dst.buffer(), (q * h as u64 + d0 as u64) * row, n * row);
    }
    batch.submit();
    Ok(())
}
