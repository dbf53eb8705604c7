//! Gaussian kernel density estimate (`shaders/kde.wgsl`), the balancing weight of RoMa's
//! match sampling ([`crate::matching::roma::sampling`]). CPU reference in [`crate::cpu::kde`].
//! The reference (romatch/utils/kde.py) computes it in f16; this is f32.

use bytemuck::{Pod, Zeroable};

use super::check::{self, shape_err};
use super::{groups_2d, groups_for, DType, GpuContext, GpuResult, Kernel, Tensor};

/// Workgroup size of `kde_gauss` (points per tile).
const WG: usize = 128;
/// Largest point dimension the shader holds (one `vec4` per point; RoMa's matches are 4-d).
pub const KDE_MAX_DIM: usize = 4;

/// Uniform of `kde.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, Debug)]
pub struct KdeParams {
    /// Number of points.
    pub n: u32,
    /// Point dimension (1..=4).
    pub d: u32,
    /// `1 / (2 std²)`, in inverse squared units of the points.
    pub inv_two_var: f32,
    /// First point j summed by this pass.
    pub j_begin: u32,
    /// One past the last point j of this pass.
    pub j_end: u32,
    /// 1 on the first pass (the output is written), 0 after (added to).
    pub first: u32,
    /// Padding to 32 bytes.
    pub _pad0: u32,
    /// Padding.
    pub _pad1: u32,
}

/// Loop iterations one invocation may run on lavapipe: Mesa 22.3's gallivm counts every loop
/// back-edge of an invocation against 65535 and silently leaves the loops after that (as in
/// [`super::attention`]); half of it per pass leaves room for the setup loops.
const LOOP_BUDGET: usize = 32768;

/// Points j one pass sums within lavapipe's loop budget (32768 iterations): per tile of `WG`
/// points, `WG` pair iterations, the tile loop and the ≤ 4-iteration row load.
pub const POINTS_PER_PASS: usize = (LOOP_BUDGET / (WG + 1 + KDE_MAX_DIM)) * WG;

/// `(n, d)` of the points `x` `[n, d]` (f32, `d ≤ 4`), checked with the kernel `std`.
fn points(op: &'static str, x: &Tensor, std: f32) -> GpuResult<(usize, usize)> {
    let (n, d) = match x.shape() {
        [n, d] if x.dtype() == DType::F32 => (*n, *d),
        s => return Err(shape_err(op, format!("points must be an f32 [n, d] tensor, got {s:?} {:?}", x.dtype()))),
    };
    if d == 0 || d > KDE_MAX_DIM {
        return Err(shape_err(op, format!("point dimension {d} is outside 1..={KDE_MAX_DIM}")));
    }
    if !(std.is_finite() && std > 0.0) {
        return Err(shape_err(op, format!("kernel std must be finite and > 0, got {std}")));
    }
    Ok((n, d))
}

/// Density of the points `x` (`[n, d]`, f32, `d ≤ 4`) at each of its points with a Gaussian
/// kernel of standard deviation `std` (same units as the points): `[n]`,
/// `Σ_j exp(−|x_i − x_j|² / (2 std²))` including `j = i`. Unnormalised, as the reference.
pub fn kde(ctx: &GpuContext, x: &Tensor, std: f32) -> GpuResult<Tensor> {
    let (n, _) = points("kde", x, std)?;
    let out = Tensor::empty(ctx, "kde density", &[n], DType::F32)?;
    kde_into(ctx, x, std, &out)?;
    Ok(out)
}

/// [`kde`] into an existing `[n]` f32 tensor.
pub fn kde_into(ctx: &GpuContext, x: &Tensor, std: f32, out: &Tensor) -> GpuResult<()> {
    kde_into_passes(ctx, x, std, out, POINTS_PER_PASS)
}

/// [`kde_into`] with the sum over the points split into passes of `pass_points` (rounded up
/// to the tile size; at most [`POINTS_PER_PASS`] on lavapipe), recorded in one submit.
pub fn kde_into_passes(ctx: &GpuContext, x: &Tensor, std: f32, out: &Tensor, pass_points: usize) -> GpuResult<()> {
    let (n, d) = points("kde", x, std)?;
    check::out("kde", out, &[n])?;
    if n == 0 {
        return Ok(());
    }
    let groups = groups_2d(groups_for(n, WG), ctx.limits().max_compute_workgroups_per_dimension);
    ctx.check_groups("kde", groups)?;
    let step = pass_points.max(1).div_ceil(WG) * WG;
    let kernel = Kernel::new("kde", "kde_gauss");
    let mut batch = ctx.batch();
    for j0 in (0..n).step_by(step) {
        let p = KdeParams {
            n: n as u32,
            d: d as u32,
            inv_two_var: 1.0 / (2.0 * std * std),
            j_begin: j0 as u32,
            j_end: (j0 + step).min(n) as u32,
            first: (j0 == 0) as u32,
            _pad0: 0,
            _pad1: 0,
        };
        batch.dispatch(&kernel, bytemuck::bytes_of(&p), &[x.buffer(), out.buffer()], groups)?;
    }
    batch.submit();
    Ok(())
}
