//! CPU reference of `shaders/grid_sample.wgsl`: PyTorch `grid_sample` (bilinear, zero padding,
//! align_corners False) and RoMa's local correlation as its definition states it (sample the
//! whole window, then the channel dot product), in f64 after the f32 coordinate arithmetic the
//! reference does.

/// Bilinear sample of one `[h, w]` plane at normalised `(gx, gy)` (zero outside), PyTorch's
/// unnormalisation `((g + 1)·n − 1) / 2` done in f32 as the reference does.
pub fn bilinear_at(plane: &[f32], h: usize, w: usize, gx: f32, gy: f32) -> f64 {
    let ix = ((gx + 1.0) * w as f32 - 1.0) / 2.0;
    let iy = ((gy + 1.0) * h as f32 - 1.0) / 2.0;
    if !ix.is_finite() || !iy.is_finite() {
        return 0.0;
    }
    let (fx, fy) = (ix.floor() as f64, iy.floor() as f64);
    let (ix, iy) = (ix as f64, iy as f64);
    let mut acc = 0.0;
    for (dy, wy) in [(0i64, fy + 1.0 - iy), (1, iy - fy)] {
        for (dx, wx) in [(0i64, fx + 1.0 - ix), (1, ix - fx)] {
            let (x, y) = (fx as i64 + dx, fy as i64 + dy);
            if x >= 0 && x < w as i64 && y >= 0 && y < h as i64 {
                acc += plane[y as usize * w + x as usize] as f64 * wx * wy;
            }
        }
    }
    acc
}

/// `grid_sample(x, grid)`: `x` `[b, c, h, w]`, `grid` `[b, oh, ow, 2]` (normalised x, y);
/// returns `[b, c, oh, ow]`.
#[allow(clippy::too_many_arguments)]
pub fn grid_sample(x: &[f32], b: usize, c: usize, h: usize, w: usize, grid: &[f32], oh: usize, ow: usize) -> Vec<f32> {
    let mut out = vec![0f32; b * c * oh * ow];
    for bi in 0..b {
        for ch in 0..c {
            let plane = &x[(bi * c + ch) * h * w..(bi * c + ch + 1) * h * w];
            for pix in 0..oh * ow {
                let g = (bi * oh * ow + pix) * 2;
                out[(bi * c + ch) * oh * ow + pix] = bilinear_at(plane, h, w, grid[g], grid[g + 1]) as f32;
            }
        }
    }
    out
}

/// RoMa's local correlation: `f0` `[b, c, h, w]`, `f1` `[b, c, h1, w1]`, `flow` `[b, 2, h, w]`
/// (normalised x plane, y plane), window offsets `(ox, oy)` of `2r+1` values each
/// ([`crate::gpu::grid_sample::local_window`]); returns `[b, (2r+1)², h, w]` with tap
/// `k = ky·(2r+1) + kx`: `Σ_c f0 / sqrt(c) · f1(flow + (ox[kx], oy[ky]))`.
#[allow(clippy::too_many_arguments)]
pub fn local_correlation(
    f0: &[f32],
    f1: &[f32],
    b: usize,
    c: usize,
    h: usize,
    w: usize,
    h1: usize,
    w1: usize,
    flow: &[f32],
    ox: &[f32],
    oy: &[f32],
) -> Vec<f32> {
    let taps = ox.len();
    let kk = taps * taps;
    let hw = h * w;
    let sqrt_c = (c as f64).sqrt();
    let mut out = vec![0f32; b * kk * hw];
    let mut window = vec![0f64; c];
    for bi in 0..b {
        for pix in 0..hw {
            let (fx, fy) = (flow[(bi * 2) * hw + pix], flow[(bi * 2 + 1) * hw + pix]);
            for k in 0..kk {
                let (gx, gy) = (fx + ox[k % taps], fy + oy[k / taps]);
                for (ch, v) in window.iter_mut().enumerate() {
                    let plane = &f1[(bi * c + ch) * h1 * w1..(bi * c + ch + 1) * h1 * w1];
                    *v = bilinear_at(plane, h1, w1, gx, gy);
                }
                let dot: f64 = window.iter().enumerate().map(|(ch, v)| f0[(bi * c + ch) * hw + pix] as f64 / sqrt_c * v).sum();
                out[(bi * kk + k) * hw + pix] = dot as f32;
            }
        }
    }
    out
}
