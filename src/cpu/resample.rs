//! CPU reference of `shaders/resample.wgsl`, written from the formulas (f64 arithmetic).
//!
//! All functions take planar images: `planes` consecutive `[in_h, in_w]` row-major planes
//! (a `[B, C, H, W]` tensor is `B*C` planes) and return the resized planes.
//! Pixel (c, r) covers [c, c+1) × [r, r+1); centres are at +0.5 (align_corners = false).

/// Cubic-convolution parameter of PyTorch's bicubic upsampling (`A = -0.75` in
/// aten/src/ATen/native/UpSample.h).
pub const TORCH_CUBIC_A: f64 = -0.75;

/// Cubic-convolution parameter of PIL's BICUBIC filter (`a = -0.5` in libImaging/Resample.c).
pub const PIL_CUBIC_A: f64 = -0.5;

/// PyTorch's source-per-destination ratio for one axis: `1/scale_factor` when a positive
/// scale factor was given (the `recompute_scale_factor=None` path), else `in/out`.
/// PyTorch computes this in double and stores it in the tensor's float type.
pub fn torch_ratio(input: usize, output: usize, scale_factor: Option<f64>) -> f32 {
    match scale_factor {
        Some(s) if s > 0.0 => (1.0 / s) as f32,
        _ => (input as f64 / output as f64) as f32,
    }
}

/// PyTorch's output size for a scale factor: `floor(input * scale_factor)`.
pub fn torch_output_size(input: usize, scale_factor: f64) -> usize {
    (input as f64 * scale_factor).floor() as usize
}

fn cubic1(x: f64, a: f64) -> f64 {
    ((a + 2.0) * x - (a + 3.0)) * x * x + 1.0
}

fn cubic2(x: f64, a: f64) -> f64 {
    ((a * x - 5.0 * a) * x + 8.0 * a) * x - 4.0 * a
}

/// The four PyTorch bicubic tap weights at fractional offset `t` in [0, 1).
pub fn torch_cubic_weights(t: f64) -> [f64; 4] {
    let a = TORCH_CUBIC_A;
    [cubic2(t + 1.0, a), cubic1(t, a), cubic1(1.0 - t, a), cubic2(2.0 - t, a)]
}

/// Tap base index and fractional offset of PyTorch's bicubic for one output index
/// (`area_pixel_compute_source_index(cubic=true)` then `guard_index_and_lambda`).
fn torch_cubic_src(ratio: f32, o: usize, n_in: usize) -> (i64, f64) {
    // PyTorch evaluates the source coordinate in the tensor's float type.
    let real = ratio * (o as f32 + 0.5) - 0.5;
    let idx = (real.floor() as i64).min(n_in as i64 - 1);
    let t = ((real - idx as f32) as f64).clamp(0.0, 1.0);
    (idx, t)
}

fn clamp_idx(i: i64, n: usize) -> usize {
    i.clamp(0, n as i64 - 1) as usize
}

/// PyTorch `F.interpolate(mode="bicubic", align_corners=False, antialias=False)`.
/// `ratio_h`/`ratio_w` come from [`torch_ratio`].
// The arguments mirror the shader's uniform one to one.
#[allow(clippy::too_many_arguments)]
pub fn bicubic(x: &[f32], planes: usize, in_h: usize, in_w: usize, out_h: usize, out_w: usize, ratio_h: f32, ratio_w: f32) -> Vec<f32> {
    let mut out = vec![0f32; planes * out_h * out_w];
    for p in 0..planes {
        let src = &x[p * in_h * in_w..(p + 1) * in_h * in_w];
        for oy in 0..out_h {
            let (iy, ty) = torch_cubic_src(ratio_h, oy, in_h);
            let wy = torch_cubic_weights(ty);
            for ox in 0..out_w {
                let (ix, tx) = torch_cubic_src(ratio_w, ox, in_w);
                let wx = torch_cubic_weights(tx);
                let mut acc = 0.0f64;
                for (ky, wyk) in wy.iter().enumerate() {
                    let r = clamp_idx(iy - 1 + ky as i64, in_h);
                    for (kx, wxk) in wx.iter().enumerate() {
                        let c = clamp_idx(ix - 1 + kx as i64, in_w);
                        acc += wyk * wxk * src[r * in_w + c] as f64;
                    }
                }
                out[(p * out_h + oy) * out_w + ox] = acc as f32;
            }
        }
    }
    out
}

/// PyTorch `F.interpolate(mode="bilinear", align_corners=False, antialias=False)` with an
/// output size (ratio = in/out).
pub fn bilinear(x: &[f32], planes: usize, in_h: usize, in_w: usize, out_h: usize, out_w: usize) -> Vec<f32> {
    let axis = |o: usize, n_in: usize, n_out: usize| -> (usize, usize, f64) {
        let ratio = (n_in as f64 / n_out as f64) as f32;
        let real = (ratio * (o as f32 + 0.5) - 0.5).max(0.0);
        let i0 = (real as usize).min(n_in - 1);
        let i1 = (i0 + 1).min(n_in - 1);
        (i0, i1, (real - i0 as f32) as f64)
    };
    let mut out = vec![0f32; planes * out_h * out_w];
    for p in 0..planes {
        let src = &x[p * in_h * in_w..(p + 1) * in_h * in_w];
        for oy in 0..out_h {
            let (y0, y1, ly) = axis(oy, in_h, out_h);
            for ox in 0..out_w {
                let (x0, x1, lx) = axis(ox, in_w, out_w);
                let v = |r: usize, c: usize| src[r * in_w + c] as f64;
                let top = (1.0 - lx) * v(y0, x0) + lx * v(y0, x1);
                let bot = (1.0 - lx) * v(y1, x0) + lx * v(y1, x1);
                out[(p * out_h + oy) * out_w + ox] = ((1.0 - ly) * top + ly * bot) as f32;
            }
        }
    }
    out
}

/// PIL's BICUBIC filter kernel (a = -0.5, support 2).
pub fn pil_cubic(x: f64) -> f64 {
    let a = PIL_CUBIC_A;
    let x = x.abs();
    if x < 1.0 {
        ((a + 2.0) * x - (a + 3.0)) * x * x + 1.0
    } else if x < 2.0 {
        (((x - 5.0) * x + 8.0) * x - 4.0) * a
    } else {
        0.0
    }
}

/// PIL's `precompute_coeffs` for one axis: for every output index, the first input tap and
/// the normalised weights of the taps that follow it.
pub fn pil_coeffs(n_in: usize, n_out: usize) -> Vec<(usize, Vec<f64>)> {
    let scale = n_in as f64 / n_out as f64;
    let filterscale = scale.max(1.0);
    let support = 2.0 * filterscale;
    (0..n_out)
        .map(|o| {
            let center = (o as f64 + 0.5) * scale;
            let xmin = ((center - support + 0.5).max(0.0)) as usize;
            let xmax = (((center + support + 0.5).max(0.0)) as usize).min(n_in);
            let mut w: Vec<f64> = (xmin..xmax).map(|x| pil_cubic((x as f64 - center + 0.5) / filterscale)).collect();
            let sum: f64 = w.iter().sum();
            if sum != 0.0 {
                w.iter_mut().for_each(|v| *v /= sum);
            }
            (xmin, w)
        })
        .collect()
}

/// PIL `Image.resize((out_w, out_h), BICUBIC)` on float planes (PIL mode "F" arithmetic:
/// horizontal pass, then vertical, no rounding or clipping between them).
pub fn resize_antialias_bicubic(x: &[f32], planes: usize, in_h: usize, in_w: usize, out_h: usize, out_w: usize) -> Vec<f32> {
    let cw = pil_coeffs(in_w, out_w);
    let ch = pil_coeffs(in_h, out_h);
    let mut tmp = vec![0f64; planes * in_h * out_w];
    for r in 0..planes * in_h {
        let row = &x[r * in_w..(r + 1) * in_w];
        for (ox, (x0, w)) in cw.iter().enumerate() {
            tmp[r * out_w + ox] = w.iter().enumerate().map(|(k, wk)| wk * row[x0 + k] as f64).sum();
        }
    }
    let mut out = vec![0f32; planes * out_h * out_w];
    for p in 0..planes {
        for (oy, (y0, w)) in ch.iter().enumerate() {
            for ox in 0..out_w {
                let v: f64 = w.iter().enumerate().map(|(k, wk)| wk * tmp[(p * in_h + y0 + k) * out_w + ox]).sum();
                out[(p * out_h + oy) * out_w + ox] = v as f32;
            }
        }
    }
    out
}

/// Per-channel normalisation: `(clamp(x, lo, hi) - mean[c]) / std[c]` with
/// `c = plane % channels` over planes of `plane_size` elements.
pub fn normalize(x: &[f32], plane_size: usize, mean: &[f32], std: &[f32], lo: f32, hi: f32) -> Vec<f32> {
    let c = mean.len();
    x.iter()
        .enumerate()
        .map(|(i, &v)| {
            let ch = (i / plane_size) % c;
            (v.clamp(lo, hi) - mean[ch]) / std[ch]
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn torch_weights_sum_to_one_and_interpolate() {
        for t in [0.0, 0.25, 0.5, 0.9] {
            let w = torch_cubic_weights(t);
            assert!((w.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        }
        assert_eq!(torch_cubic_weights(0.0), [0.0, 1.0, 0.0, 0.0]);
    }

    #[test]
    fn same_size_is_identity() {
        let x: Vec<f32> = (0..35).map(|i| (i * 7 % 11) as f32).collect();
        assert_eq!(bicubic(&x, 1, 5, 7, 5, 7, 1.0, 1.0), x);
        assert_eq!(bilinear(&x, 1, 5, 7, 5, 7), x);
        let y = resize_antialias_bicubic(&x, 1, 5, 7, 5, 7);
        for (a, b) in y.iter().zip(&x) {
            assert!((a - b).abs() < 1e-5);
        }
    }

    #[test]
    fn resizing_a_constant_keeps_it() {
        let x = vec![0.375f32; 9 * 13];
        for out in [bicubic(&x, 1, 9, 13, 4, 29, 9.0 / 4.0, 13.0 / 29.0), bilinear(&x, 1, 9, 13, 4, 29), resize_antialias_bicubic(&x, 1, 9, 13, 4, 29)] {
            assert!(out.iter().all(|v| (v - 0.375).abs() < 1e-6));
        }
    }

    #[test]
    fn pil_downscale_support_widens() {
        // Downscaling by 4 stretches the support to 8 input pixels each side.
        let c = pil_coeffs(64, 16);
        assert_eq!(c[8].1.len(), 16);
        assert!((c[8].1.iter().sum::<f64>() - 1.0).abs() < 1e-12);
    }
}
