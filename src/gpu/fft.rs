//! Batched complex FFT (`shaders/fft.wgsl`): transforms of length `2^a · 3^b` (`3^b ≤ 9`,
//! [`crate::cpu::fft::is_fft_length`]) along the rows or the columns of planes of interleaved
//! complex f32, a few lines per workgroup, each through up to four Stockham stages of radix 16,
//! 12, 8, 4, 3 or 2 with workgroup memory between them.
//! CPU reference in [`crate::cpu::fft`] (same sign and scaling conventions: forward
//! `e^{−2πi kn/N}`, inverse conjugate with 1/N).
//!
//! Data are f32 tensors `[planes, rows, cols, 2]` (`re, im`). A 2-D transform is a row pass and
//! a column pass; a pass may cover only some lines (a contiguous run, wrapping modulo the
//! plane's lines), which prunes rows known to be zero or not needed.

use bytemuck::{Pod, Zeroable};

use super::check::{self, shape_err};
use super::{Batch, DType, GpuContext, GpuResult, Kernel, Tensor};
use crate::cpu::fft::{is_fft_length, MAX_POWER_OF_THREE};

/// Longest transform (`MAX_N` in the shader: two halves of 1024 complex f32 fill the 16 KiB of
/// workgroup memory every adapter offers).
pub const MAX_FFT_LEN: usize = 1024;

/// Uniform of `fft.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, Debug, Default)]
pub struct FftParams {
    /// Points per line (an FFT length; also the pipeline constant `N`).
    pub n: u32,
    /// Elements (complex values) between consecutive points of a line.
    pub point_stride: u32,
    /// Elements between consecutive lines.
    pub line_stride: u32,
    /// Elements per plane.
    pub plane_stride: u32,
    /// Lines per plane (line indices wrap modulo it).
    pub lines: u32,
    /// First line transformed (the others count on from it, modulo `lines`).
    pub first_line: u32,
    /// Lines transformed per plane.
    pub count: u32,
    /// 1 for the inverse transform.
    pub inverse: u32,
    /// Padding to 16-byte multiples.
    pub _pad: [u32; 4],
}

/// Invocations per workgroup (`WG` in the shader).
const WG: usize = 64;

/// Radices the shader's butterflies take (16 = 4 × 4 and 12 = 4 × 3 in registers).
const RADICES: [usize; 6] = [16, 12, 8, 4, 3, 2];

/// The Stockham stages of an `n`-point transform ([`is_fft_length`]) and the invocations per
/// line `T`. Stages: the fewest radices of [`RADICES`] whose product is `n` (every stage is a
/// round trip through workgroup memory, and every memory access costs lane by lane on a CPU
/// adapter), ties to the largest smallest radix; unused stages 1. `T`: the power of two, with
/// the workgroup's `64 / T` lines fitting one half of workgroup memory, that leaves the fewest
/// invocations idle over the stages (ties: the larger).
fn plan(n: usize) -> ([usize; 4], usize) {
    fn search(rest: usize, max_r: usize, depth: usize, cur: &mut Vec<usize>, best: &mut Option<Vec<usize>>) {
        if rest == 1 {
            let better = match best {
                None => true,
                Some(b) => cur.len() < b.len() || (cur.len() == b.len() && cur.iter().min() > b.iter().min()),
            };
            if better {
                *best = Some(cur.clone());
            }
            return;
        }
        if depth == 4 {
            return;
        }
        for &r in RADICES.iter().filter(|&&r| r <= max_r && rest.is_multiple_of(r)) {
            cur.push(r);
            search(rest / r, r, depth + 1, cur, best);
            cur.pop();
        }
    }
    let mut best = None;
    search(n.max(1), usize::MAX, 0, &mut Vec::new(), &mut best);
    // A 1-point transform (no stage) is never dispatched.
    let stages = best.unwrap_or_default();
    let mut radices = [1usize; 4];
    radices[..stages.len()].copy_from_slice(&stages);
    // One half of workgroup memory ([`MAX_FFT_LEN`] values) holds the workgroup's `WG / T`
    // lines: T ≥ n / 16.
    let least = n.div_ceil(MAX_FFT_LEN / WG).next_power_of_two().clamp(1, WG);
    let slots = |t: usize| -> usize { radices.iter().filter(|&&r| r > 1).map(|&r| (n / r).div_ceil(t) * t).sum() };
    let t = std::iter::successors(Some(least), |&t| (t < WG).then_some(t * 2)).min_by_key(|&t| (slots(t), usize::MAX - t)).unwrap_or(WG);
    (radices, t)
}

/// Which lines of a plane a pass transforms.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FftAxis {
    /// Every row (a line of `cols` points).
    Rows,
    /// Every column (a line of `rows` points).
    Cols,
}

/// `(planes, rows, cols)` of a complex tensor `[planes, rows, cols, 2]` f32 whose sides are FFT
/// lengths ([`is_fft_length`]: `2^a · 3^b`, `3^b ≤ 9`) up to [`MAX_FFT_LEN`].
pub fn complex_planes(op: &'static str, t: &Tensor) -> GpuResult<(usize, usize, usize)> {
    let (planes, rows, cols) = match *t.shape() {
        [p, r, c, 2] if t.dtype() == DType::F32 => (p, r, c),
        ref s => return Err(shape_err(op, format!("expected an f32 complex tensor [planes, rows, cols, 2], got {s:?} {:?}", t.dtype()))),
    };
    for (what, n) in [("rows", rows), ("cols", cols)] {
        if !is_fft_length(n) || n > MAX_FFT_LEN {
            return Err(shape_err(op, format!("{what} = {n} must be 2^a·3^b (3^b ≤ {MAX_POWER_OF_THREE}) up to {MAX_FFT_LEN}")));
        }
    }
    Ok((planes, rows, cols))
}

/// The twiddle table of an `n`-point transform: `e^{−2πi k/n}` for `k < n` (at least one
/// entry), `[max(n, 1), 2]` f32, rounded once from f64.
pub fn twiddles(ctx: &GpuContext, n: usize) -> GpuResult<Tensor> {
    let m = n.max(1);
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
    check::exact(op, "twiddles", twiddles, DType::F32, &[n.max(1), 2])?;
    if count > lines {
        return Err(shape_err(op, format!("{count} lines asked of a plane with {lines}")));
    }
    // A 1-point transform is the identity.
    if n == 1 || count == 0 || planes == 0 {
        return Ok(());
    }
    let p = FftParams {
        n: n as u32,
        point_stride: point_stride as u32,
        line_stride: line_stride as u32,
        plane_stride: (rows * cols) as u32,
        lines: lines as u32,
        first_line: (first_line % lines) as u32,
        count: count as u32,
        inverse: inverse as u32,
        _pad: [0; 4],
    };
    let (r, t) = plan(n);
    let kernel = Kernel::new("fft", "fft_lines")
        .with("N", n as f64)
        .with("R0", r[0] as f64)
        .with("R1", r[1] as f64)
        .with("R2", r[2] as f64)
        .with("R3", r[3] as f64)
        .with("T", t as f64);
    let groups = [count.div_ceil(WG / t) as u32, planes as u32, 1];
    b.dispatch(&kernel, bytemuck::bytes_of(&p), &[data.buffer(), twiddles.buffer()], groups)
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

#[cfg(test)]
mod tests {
    use super::plan;

    #[test]
    fn plans_multiply_to_the_length_and_fit_workgroup_memory() {
        for n in (1..=1024).filter(|&n| crate::cpu::fft::is_fft_length(n)) {
            let (r, t) = plan(n);
            assert_eq!(r.iter().product::<usize>(), n, "{n}: {r:?}");
            assert!(r.iter().all(|&x| x == 1 || super::RADICES.contains(&x)), "{n}: {r:?}");
            // T divides the workgroup; one half of the shader's workgroup memory holds the
            // workgroup's lines.
            assert!(t.is_power_of_two() && t <= 64, "{n}: T={t}");
            assert!((64 / t) * n <= 1024, "{n}: {r:?} T={t}");
        }
        assert_eq!(plan(128), ([16, 8, 1, 1], 8));
        assert_eq!(plan(256), ([16, 16, 1, 1], 16));
        assert_eq!(plan(96), ([12, 8, 1, 1], 8));
        assert_eq!(plan(1024), ([16, 8, 8, 1], 64));
        assert_eq!(plan(2), ([2, 1, 1, 1], 1));
    }
}
