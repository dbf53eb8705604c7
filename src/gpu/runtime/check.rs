//! Input checks shared by the kernel wrappers. Each failure is a [`GpuError::Shape`] naming the
//! operation and, in its message, the tensor, what was expected and what was found. Checks
//! particular to one kernel family (a filter's shape, a grid layout) stay in its wrapper and
//! build their errors with [`shape_err`].

use super::{DType, GpuError, GpuResult, Tensor};

/// A [`GpuError::Shape`] of `op`.
pub(crate) fn shape_err(op: &'static str, message: String) -> GpuError {
    GpuError::Shape { op, message }
}

/// The dtype as messages write an expected one: `f32`, `f16`, `u32`.
fn name(dtype: DType) -> &'static str {
    match dtype {
        DType::F32 => "f32",
        DType::F16 => "f16",
        DType::U32 => "u32",
    }
}

/// `t` (called `what` in the message) is f32, of any shape.
pub(crate) fn f32(op: &'static str, what: &str, t: &Tensor) -> GpuResult<()> {
    if t.dtype() != DType::F32 {
        return Err(shape_err(op, format!("{what} must be f32, got {:?}", t.dtype())));
    }
    Ok(())
}

/// `t` is f32 with at least one element.
pub(crate) fn nonempty_f32(op: &'static str, what: &str, t: &Tensor) -> GpuResult<()> {
    if t.dtype() != DType::F32 || t.numel() == 0 {
        return Err(shape_err(op, format!("{what} must be a non-empty f32 tensor, got {:?} {:?}", t.dtype(), t.shape())));
    }
    Ok(())
}

/// `t` is `dtype` with shape `want`.
pub(crate) fn exact(op: &'static str, what: &str, t: &Tensor, dtype: DType, want: &[usize]) -> GpuResult<()> {
    if t.dtype() != dtype || t.shape() != want {
        return Err(shape_err(op, format!("{what} must be {} {want:?}, got {:?} {:?}", name(dtype), t.dtype(), t.shape())));
    }
    Ok(())
}

/// The output `out` is f32 with shape `want`.
pub(crate) fn out(op: &'static str, out: &Tensor, want: &[usize]) -> GpuResult<()> {
    exact(op, "output", out, DType::F32, want)
}

/// The output `out` is f32 with `numel` elements, of any shape.
pub(crate) fn out_numel(op: &'static str, out: &Tensor, numel: usize) -> GpuResult<()> {
    if out.dtype() != DType::F32 || out.numel() != numel {
        return Err(shape_err(op, format!("output must be f32 with {numel} elements, got {:?} {:?}", out.dtype(), out.shape())));
    }
    Ok(())
}

/// `[B, C, H, W]` of a non-empty f32 tensor.
pub(crate) fn nchw(op: &'static str, what: &str, t: &Tensor) -> GpuResult<[usize; 4]> {
    match *t.shape() {
        [b, c, h, w] if t.dtype() == DType::F32 && b * c * h * w > 0 => Ok([b, c, h, w]),
        _ => Err(shape_err(op, format!("{what} must be a non-empty f32 [B, C, H, W], got {:?} {:?}", t.dtype(), t.shape()))),
    }
}

/// `[B, C, H, W]` of a 4-d tensor of `dtype` (possibly empty).
pub(crate) fn nchw_of(op: &'static str, what: &str, t: &Tensor, dtype: DType) -> GpuResult<[usize; 4]> {
    match *t.shape() {
        [b, c, h, w] if t.dtype() == dtype => Ok([b, c, h, w]),
        _ => Err(shape_err(op, format!("{what} must be {} [B, C, H, W], got {:?} {:?}", name(dtype), t.dtype(), t.shape()))),
    }
}

/// `[C, H, W]` of an f32 tensor (possibly empty).
pub(crate) fn chw(op: &'static str, t: &Tensor) -> GpuResult<[usize; 3]> {
    match *t.shape() {
        [c, h, w] if t.dtype() == DType::F32 => Ok([c, h, w]),
        _ => Err(shape_err(op, format!("expected an f32 [C, H, W] tensor, got {:?} {:?}", t.shape(), t.dtype()))),
    }
}
