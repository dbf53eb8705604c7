//! Batched complex FFT (`shaders/fft.wgsl`): power-of-two transforms along the rows or the
//! columns of planes of interleaved complex f32, one workgroup per line in workgroup memory.
//! CPU reference in [`crate::cpu::fft`] (same sign and scaling conventions: forward
//! `e^{−2πi kn/N}`, inverse conjugate with 1/N).
//!
//! Data are f32 tensors `[planes, rows, cols, 2]` (`re, im`). A 2-D transform is a row pass and
//! a column pass; a pass may cover only some lines (a contiguous run, wrapping modulo the
//! plane's lines), which prunes rows known to be zero or not needed.

use bytemuck::{Pod, Zeroable};

use super::{Batch, DType, GpuContext, GpuError, GpuResult, Kernel, Tensor};

/// Longest transform (`MAX_N` in the shader: two halves of 1024 complex f32 fill the 16 KiB of
/// workgroup memory every adapter offers).
pub const MAX_FFT_LEN: usize = 1024;

/// Uniform of `fft.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, Debug, Default)]
pub struct FftParams {
    /// Points per line (power of two; also the pipeline constant `N`).
    pub n: u32,
    /// log2 of `n` (also the pipeline constant `LOG2N`).
    pub log2n: u32,
    /// Elements (complex values) between consecutive points of a line.
    pub point_stride: u32,
    /// Elements between consecutive lines.
    pub line_stride: u32,
    /// Elements per plane.
    pub plane_stride: u32,
    /// Lines per plane (line indices wrap modulo it).
    pub lines: u32,
    /// Line transformed by workgroup x = 0.
    pub first_line: u32,
    /// 1 for the inverse transform.
    pub inverse: u32,
}

/// Which lines of a plane a pass transforms.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FftAxis {
    /// Every row (a line of `cols` points).
    Rows,
    /// Every column (a line of `rows` points).
    Cols,
}

/// `(planes, rows, cols)` of a complex tensor `[planes, rows, cols, 2]` f32 with power-of-two
/// sides up to [`MAX_FFT_LEN`].
pub fn complex_planes(op: &'static str, t: &Tensor) -> GpuResult<(usize, usize, usize)> {
    let (planes, rows, cols) = match t.shape() {
        [p, r, c, 2] if t.dtype() == DType::F32 => (*p, *r, *c),
        s => return Err(GpuError::Shape { op, message: format!("expected an f32 complex tensor [planes, rows, cols, 2], got {s:?} {:?}", t.dtype()) }),
    };
    for (what, n) in [("rows", rows), ("cols", cols)] {
        if !n.is_power_of_two() || n > MAX_FFT_LEN {
            return Err(GpuError::Shape { op, message: format!("{what} = {n} must be a power of two up to {MAX_FFT_LEN}") });
        }
    }
    Ok((planes, rows, cols))
}

/// The twiddle table of an `n`-point transform: `e^{−2πi k/n}` for `k < n/2` (at least one
/// entry), `[max(n/2, 1), 2]` f32, rounded once from f64.
pub fn twiddles(ctx: &GpuContext, n: usize) -> GpuResult<Tensor> {
    let m = (n / 2).max(1);
    let w: Vec<f32> = (0..m)
        .flat_map(|k| {
            let (s, c) = (-2.0 * std::f64::consts::PI * k as f64 / n as f64).sin_cos();
            [c as f32, s as f32]
        })
        .collect();
    Tensor::from_f32(ctx, "fft twiddles", &[m, 2], &w)
}

/// Records one pass into `b`: the 1-D transform of `count` lines along `axis`, starting at line
/// `first_line` (wrapping modulo the plane's lines), of every plane of `data`, in place.
/// `twiddles` is [`twiddles`] of the line length.
pub fn fft_pass(b: &mut Batch, data: &Tensor, twiddles: &Tensor, axis: FftAxis, first_line: usize, count: usize, inverse: bool) -> GpuResult<()> {
    let op = "fft_pass";
    let (planes, rows, cols) = complex_planes(op, data)?;
    let (n, lines, point_stride, line_stride) = match axis {
        FftAxis::Rows => (cols, rows, 1, cols),
        FftAxis::Cols => (rows, cols, cols, 1),
    };
    if twiddles.dtype() != DType::F32 || twiddles.shape() != [(n / 2).max(1), 2] {
        return Err(GpuError::Shape { op, message: format!("twiddles must be f32 [{}, 2] for {n} points, got {:?}", (n / 2).max(1), twiddles.shape()) });
    }
    if count > lines {
        return Err(GpuError::Shape { op, message: format!("{count} lines asked of a plane with {lines}") });
    }
    let p = FftParams {
        n: n as u32,
        log2n: n.trailing_zeros(),
        point_stride: point_stride as u32,
        line_stride: line_stride as u32,
        plane_stride: (rows * cols) as u32,
        lines: lines as u32,
        first_line: (first_line % lines) as u32,
        inverse: inverse as u32,
    };
    let kernel = Kernel::new("fft", "fft_lines").with("N", n as f64).with("LOG2N", p.log2n as f64);
    b.dispatch(&kernel, bytemuck::bytes_of(&p), &[data.buffer(), twiddles.buffer()], [count as u32, planes as u32, 1])
}

/// The 2-D transform of every plane of `data` (`[planes, rows, cols, 2]`), in place: rows,
/// then columns; one submission.
pub fn fft2(ctx: &GpuContext, data: &Tensor, inverse: bool) -> GpuResult<()> {
    let (_, rows, cols) = complex_planes("fft2", data)?;
    let (tr, tc) = (twiddles(ctx, cols)?, twiddles(ctx, rows)?);
    let mut b = ctx.batch();
    fft_pass(&mut b, data, &tr, FftAxis::Rows, 0, rows, inverse)?;
    fft_pass(&mut b, data, &tc, FftAxis::Cols, 0, cols, inverse)?;
    b.submit();
    Ok(())
}
