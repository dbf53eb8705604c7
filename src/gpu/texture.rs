//! Local texture statistics (`shaders/texture.wgsl`); CPU reference in [`crate::cpu::texture`].
//!
//! [`local_mean_std`] is the texture-variance map of C-SATSF: the authors compute it with
//! `cv2.boxFilter(img, -1, (15, 15), normalize=True)` on the image and its square, so the
//! semantics here are OpenCV's: window `[x − k/2, x − k/2 + k − 1]` in each axis,
//! border `BORDER_REFLECT_101` (`gfedcb|abcdefgh|gfedcba`), `std = sqrt(|E\[x²\] − E\[x\]²|)`.
//! The min-max normalisation of σ that follows in the authors' code belongs to the filter stage.

use bytemuck::{Pod, Zeroable};

use super::check::{self, shape_err};
use super::{groups_2d, groups_for, DType, GpuContext, GpuResult, Kernel, Tensor};

/// Box window side used by the authors for the texture gate (`compute_local_saliency_map`,
/// `w_size=15`).
pub const TEXTURE_WINDOW: usize = 15;

/// Workgroup size of `texture.wgsl`.
const WG: usize = 256;
/// Outputs per running-sum segment (`SEG` in the shader).
const SEG: usize = 32;

/// Uniform of `texture.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, Debug)]
pub struct TextureParams {
    /// Independent planes.
    pub planes: u32,
    /// Height, pixels.
    pub h: u32,
    /// Width, pixels.
    pub w: u32,
    /// Window side k.
    pub k: u32,
    /// Offset of the first tap, `-(k/2)`.
    pub lo: i32,
    /// Segments per line of the pass.
    pub segs: u32,
    /// Padding.
    pub _pad: [u32; 2],
}

/// `(mean, std)` over a `k×k` box window around every pixel of `img` (`[H, W]`, `[B, H, W]`
/// or any `[.., H, W]`; leading axes are independent planes), both of `img`'s shape, with
/// `cv2.blur` semantics (see the module docs). Any `k >= 1`; windows wider than the image
/// reflect repeatedly, as OpenCV does.
///
/// Precision: running sums in f32 restart every 32 outputs; σ comes from E\[x²\] − E\[x\]², so for
/// values of order 1 its absolute error near σ = 0 is about sqrt(f32 eps) ≈ 3e-4, the same
/// floor the authors' float32 OpenCV/numpy computation has.
pub fn local_mean_std(ctx: &GpuContext, img: &Tensor, k: usize) -> GpuResult<(Tensor, Tensor)> {
    let mean = Tensor::empty(ctx, "local mean", img.shape(), DType::F32)?;
    let std = Tensor::empty(ctx, "local std", img.shape(), DType::F32)?;
    local_mean_std_into(ctx, img, k, &mean, &std)?;
    Ok((mean, std))
}

/// [`local_mean_std`] into existing f32 tensors of `img`'s shape.
pub fn local_mean_std_into(ctx: &GpuContext, img: &Tensor, k: usize, mean: &Tensor, std: &Tensor) -> GpuResult<()> {
    const OP: &str = "texture::local_mean_std";
    let s = img.shape();
    if img.dtype() != DType::F32 || s.len() < 2 || img.numel() == 0 {
        return Err(shape_err(OP, format!("img must be a non-empty f32 [.., H, W], got {:?} {s:?}", img.dtype())));
    }
    if k == 0 || k > u16::MAX as usize {
        return Err(shape_err(OP, format!("window k = {k} must be in 1..=65535")));
    }
    for (name, t) in [("mean", mean), ("std", std)] {
        check::exact(OP, name, t, DType::F32, s)?;
    }
    let (h, w) = (s[s.len() - 2], s[s.len() - 1]);
    let planes = img.numel() / (h * w);
    let hs = Tensor::empty(ctx, "box sums", &[planes, h, w, 2], DType::F32)?;
    let lim = ctx.limits().max_compute_workgroups_per_dimension;
    let base = TextureParams { planes: planes as u32, h: h as u32, w: w as u32, k: k as u32, lo: -((k / 2) as i32), segs: 0, _pad: [0; 2] };
    let ph = TextureParams { segs: w.div_ceil(SEG) as u32, ..base };
    let pv = TextureParams { segs: h.div_ceil(SEG) as u32, ..base };
    let mut b = ctx.batch();
    b.dispatch(
        &Kernel::new("texture", "box_h"),
        bytemuck::bytes_of(&ph),
        &[img.buffer(), hs.buffer()],
        groups_2d(groups_for(planes * h * w.div_ceil(SEG), WG), lim),
    )?;
    b.dispatch(
        &Kernel::new("texture", "box_v"),
        bytemuck::bytes_of(&pv),
        &[hs.buffer(), mean.buffer(), std.buffer()],
        groups_2d(groups_for(planes * h.div_ceil(SEG) * w, WG), lim),
    )?;
    b.submit();
    Ok(())
}
