//! CPU reference of `shaders/structural.wgsl`: oriented-gradient channel features (CFOG/HOPC
//! family). Arrays are channel-major `[C, H, W]`, images `[H, W]`, pixel centres at +0.5.

use std::f32::consts::PI;

fn px(img: &[f32], w: usize, h: usize, x: i64, y: i64) -> f32 {
    let xc = x.clamp(0, w as i64 - 1) as usize;
    let yc = y.clamp(0, h as i64 - 1) as usize;
    img[yc * w + xc]
}

/// Sobel gradient (divided by 8, border replicated), orientation folded to [0°, 180°), the
/// magnitude split linearly between the two nearest of `bins` bin centres (bin k centred at
/// (k + 0.5)·180°/bins). Returns `[bins, h, w]`.
pub fn gradient_bins(img: &[f32], w: usize, h: usize, bins: usize) -> Vec<f32> {
    let n = w * h;
    let mut out = vec![0.0f32; bins * n];
    for y in 0..h as i64 {
        for x in 0..w as i64 {
            let p = |dx: i64, dy: i64| px(img, w, h, x + dx, y + dy);
            let gx = ((p(1, -1) + 2.0 * p(1, 0) + p(1, 1)) - (p(-1, -1) + 2.0 * p(-1, 0) + p(-1, 1))) * 0.125;
            let gy = ((p(-1, 1) + 2.0 * p(0, 1) + p(1, 1)) - (p(-1, -1) + 2.0 * p(0, -1) + p(1, -1))) * 0.125;
            let m = (gx * gx + gy * gy).sqrt();
            let mut theta = gy.atan2(gx);
            if theta < 0.0 {
                theta += PI;
            }
            if theta >= PI {
                theta -= PI;
            }
            let t = theta * bins as f32 / PI - 0.5;
            let tf = t.floor();
            let frac = t - tf;
            let k0 = ((tf as i64 + bins as i64) % bins as i64) as usize;
            let k1 = (k0 + 1) % bins;
            let i = y as usize * w + x as usize;
            out[k0 * n + i] += m * (1.0 - frac);
            out[k1 * n + i] += m * frac;
        }
    }
    out
}

/// Normalised 1-D Gaussian of standard deviation `sigma` (pixels), radius ⌈3σ⌉ (at least 1).
pub fn gaussian_weights(sigma: f32) -> Vec<f32> {
    let r = ((3.0 * sigma).ceil() as usize).max(1);
    let mut w: Vec<f32> = (0..=2 * r)
        .map(|i| {
            let d = i as f32 - r as f32;
            (-0.5 * d * d / (sigma * sigma)).exp()
        })
        .collect();
    let s: f32 = w.iter().sum();
    w.iter_mut().for_each(|v| *v /= s);
    w
}

/// Separable smoothing of every channel of `[c, h, w]` with `weights` (odd length, centre
/// tap in the middle), border replicated; x pass then y pass.
pub fn blur(x: &[f32], c: usize, h: usize, w: usize, weights: &[f32]) -> Vec<f32> {
    let r = (weights.len() / 2) as i64;
    let n = w * h;
    let mut tmp = vec![0.0f32; c * n];
    for pl in 0..c {
        for y in 0..h {
            for xx in 0..w {
                let mut acc = 0.0;
                for d in -r..=r {
                    let xc = (xx as i64 + d).clamp(0, w as i64 - 1) as usize;
                    acc += weights[(d + r) as usize] * x[pl * n + y * w + xc];
                }
                tmp[pl * n + y * w + xx] = acc;
            }
        }
    }
    let mut out = vec![0.0f32; c * n];
    for pl in 0..c {
        for y in 0..h {
            for xx in 0..w {
                let mut acc = 0.0;
                for d in -r..=r {
                    let yc = (y as i64 + d).clamp(0, h as i64 - 1) as usize;
                    acc += weights[(d + r) as usize] * tmp[pl * n + yc * w + xx];
                }
                out[pl * n + y * w + xx] = acc;
            }
        }
    }
    out
}

/// Optional \[1,2,1\]/4 smoothing across the circular orientation axis, then per-pixel L2
/// normalisation `v / sqrt(|v|² + eps²)` (eps mutes flat areas).
pub fn orient_norm(x: &[f32], bins: usize, h: usize, w: usize, smooth: bool, eps: f32) -> Vec<f32> {
    let n = w * h;
    let mut out = vec![0.0f32; bins * n];
    for i in 0..n {
        let mut ss = 0.0;
        for k in 0..bins {
            let mut v = x[k * n + i];
            if smooth {
                v = 0.25 * x[((k + bins - 1) % bins) * n + i] + 0.5 * v + 0.25 * x[((k + 1) % bins) * n + i];
            }
            out[k * n + i] = v;
            ss += v * v;
        }
        let inv = 1.0 / (ss + eps * eps).sqrt();
        for k in 0..bins {
            out[k * n + i] *= inv;
        }
    }
    out
}

/// Average pooling of `[c, h, w]` by `s` (output `[c, h/s, w/s]`, floor; remainder dropped).
pub fn pool(x: &[f32], c: usize, h: usize, w: usize, s: usize) -> Vec<f32> {
    let (ow, oh) = (w / s, h / s);
    let mut out = vec![0.0f32; c * ow * oh];
    for pl in 0..c {
        for oy in 0..oh {
            for ox in 0..ow {
                let mut acc = 0.0;
                for dy in 0..s {
                    for dx in 0..s {
                        acc += x[pl * w * h + (oy * s + dy) * w + ox * s + dx];
                    }
                }
                out[pl * ow * oh + oy * ow + ox] = acc / (s * s) as f32;
            }
        }
    }
    out
}

/// Neighbour stacking: output channel `c·k² + j` (k = 2r+1, j = row-major offset index) at
/// (x, y) is input channel c at (x + (jx − r)·d, y + (jy − r)·d), zero outside.
pub fn stack(x: &[f32], c: usize, h: usize, w: usize, r: usize, d: usize) -> Vec<f32> {
    let n = w * h;
    let k = 2 * r + 1;
    let mut out = vec![0.0f32; c * k * k * n];
    for ch in 0..c {
        for j in 0..k * k {
            let ox = (j % k) as i64 - r as i64;
            let oy = (j / k) as i64 - r as i64;
            for y in 0..h as i64 {
                for xx in 0..w as i64 {
                    let sx = xx + ox * d as i64;
                    let sy = y + oy * d as i64;
                    if sx >= 0 && sy >= 0 && sx < w as i64 && sy < h as i64 {
                        out[(ch * k * k + j) * n + y as usize * w + xx as usize] = x[ch * n + sy as usize * w + sx as usize];
                    }
                }
            }
        }
    }
    out
}

/// Per-position normalisation over channels: optionally subtract the channel mean, then
/// divide by `sqrt(|v|² + eps²)`.
pub fn l2norm(x: &[f32], c: usize, h: usize, w: usize, zero_mean: bool, eps: f32) -> Vec<f32> {
    let n = w * h;
    let mut out = vec![0.0f32; c * n];
    for i in 0..n {
        let mean = if zero_mean { (0..c).map(|ch| x[ch * n + i]).sum::<f32>() / c as f32 } else { 0.0 };
        let ss: f32 = (0..c).map(|ch| (x[ch * n + i] - mean).powi(2)).sum();
        let inv = 1.0 / (ss + eps * eps).sqrt();
        for ch in 0..c {
            out[ch * n + i] = (x[ch * n + i] - mean) * inv;
        }
    }
    out
}

/// Bilinear resample of a gray image under a homography: output pixel centre (u, v) samples
/// the source at the dehomogenised `H·(u, v, 1)` (H row-major 3×3, pixel centres at +0.5),
/// taps outside the image dropped and the rest renormalised; outside the source area (or
/// behind the camera, w ≤ 0) the value is 0. Returns `(values, mask)`.
pub fn warp(img: &[f32], sw: usize, sh: usize, hm: &[f32; 9], ow: usize, oh: usize) -> (Vec<f32>, Vec<f32>) {
    let mut val = vec![0.0f32; ow * oh];
    let mut mask = vec![0.0f32; ow * oh];
    for j in 0..oh {
        for i in 0..ow {
            let u = i as f32 + 0.5;
            let v = j as f32 + 0.5;
            let hz = hm[6] * u + hm[7] * v + hm[8];
            if hz <= 0.0 {
                continue;
            }
            let sx = (hm[0] * u + hm[1] * v + hm[2]) / hz;
            let sy = (hm[3] * u + hm[4] * v + hm[5]) / hz;
            if !(sx >= 0.0 && sy >= 0.0 && sx <= sw as f32 && sy <= sh as f32) {
                continue;
            }
            let (fx, fy) = (sx - 0.5, sy - 0.5);
            let (x0, y0) = (fx.floor(), fy.floor());
            let (ax, ay) = (fx - x0, fy - y0);
            let mut acc = 0.0;
            let mut ws = 0.0;
            for dj in 0..2 {
                for di in 0..2 {
                    let xi = x0 as i64 + di;
                    let yi = y0 as i64 + dj;
                    let wgt = if di == 1 { ax } else { 1.0 - ax } * if dj == 1 { ay } else { 1.0 - ay };
                    if xi >= 0 && yi >= 0 && xi < sw as i64 && yi < sh as i64 {
                        acc += wgt * img[yi as usize * sw + xi as usize];
                        ws += wgt;
                    }
                }
            }
            if ws > 0.0 {
                val[j * ow + i] = acc / ws;
                mask[j * ow + i] = 1.0;
            }
        }
    }
    (val, mask)
}

/// CFOG at base stride `base`, pooled to `s` (a multiple of `base`): the orientation channels
/// pooled by `base` first, blurred with σ / `base`, orientation-smoothed and normalised, then
/// pooled by `s / base`. `[bins, (H/base)/(s/base), (W/base)/(s/base)]`.
#[allow(clippy::too_many_arguments)]
pub fn cfog_pooled_base(img: &[f32], w: usize, h: usize, bins: usize, sigma: f32, smooth_orient: bool, eps: f32, base: usize, s: usize) -> Vec<f32> {
    let g = pool(&gradient_bins(img, w, h, bins), bins, h, w, base);
    let (bw, bh) = (w / base, h / base);
    let b = blur(&g, bins, bh, bw, &gaussian_weights(sigma / base as f32));
    pool(&orient_norm(&b, bins, bh, bw, smooth_orient, eps), bins, bh, bw, s / base)
}

/// The whole CFOG chain at one scale: gradient bins, Gaussian σ, optional orientation
/// smoothing, per-pixel normalisation. Returns `[bins, h, w]`.
pub fn cfog(img: &[f32], w: usize, h: usize, bins: usize, sigma: f32, smooth_orient: bool, eps: f32) -> Vec<f32> {
    let g = gradient_bins(img, w, h, bins);
    let b = blur(&g, bins, h, w, &gaussian_weights(sigma));
    orient_norm(&b, bins, h, w, smooth_orient, eps)
}
