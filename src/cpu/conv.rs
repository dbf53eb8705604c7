//! CPU reference of `shaders/conv.wgsl`: direct NCHW convolutions (f64 accumulation) and 2×2
//! max-pool, the PyTorch semantics of `nn.Conv2d(k, stride=1, padding=k//2[, groups=C])`
//! followed by an optional ReLU, and `nn.MaxPool2d(2, 2)`.

/// Dense convolution: `x` `[b, cin, h, w]`, `weight` `[cout, cin, k, k]`, `bias` `[cout]`;
/// stride 1, zero padding `k/2`; returns `[b, cout, h, w]`, ReLU after the bias when `relu`.
#[allow(clippy::too_many_arguments)]
pub fn conv2d(x: &[f32], b: usize, cin: usize, h: usize, w: usize, weight: &[f32], bias: &[f32], cout: usize, k: usize, relu: bool) -> Vec<f32> {
    let pad = (k / 2) as i64;
    let mut out = vec![0f32; b * cout * h * w];
    for bi in 0..b {
        for co in 0..cout {
            for y in 0..h {
                for xo in 0..w {
                    let mut acc = bias[co] as f64;
                    for ci in 0..cin {
                        for ky in 0..k {
                            let iy = y as i64 + ky as i64 - pad;
                            if iy < 0 || iy >= h as i64 {
                                continue;
                            }
                            for kx in 0..k {
                                let ix = xo as i64 + kx as i64 - pad;
                                if ix < 0 || ix >= w as i64 {
                                    continue;
                                }
                                let v = x[((bi * cin + ci) * h + iy as usize) * w + ix as usize] as f64;
                                acc += v * weight[((co * cin + ci) * k + ky) * k + kx] as f64;
                            }
                        }
                    }
                    out[((bi * cout + co) * h + y) * w + xo] = if relu { acc.max(0.0) } else { acc } as f32;
                }
            }
        }
    }
    out
}

/// Depthwise convolution: `x` `[b, c, h, w]`, `weight` `[c, 1, k, k]`, `bias` `[c]`; stride 1,
/// zero padding `k/2`; returns `[b, c, h, w]`, ReLU after the bias when `relu`.
#[allow(clippy::too_many_arguments)]
pub fn depthwise_conv2d(x: &[f32], b: usize, c: usize, h: usize, w: usize, weight: &[f32], bias: &[f32], k: usize, relu: bool) -> Vec<f32> {
    let pad = (k / 2) as i64;
    let mut out = vec![0f32; b * c * h * w];
    for plane in 0..b * c {
        let ch = plane % c;
        for y in 0..h {
            for xo in 0..w {
                let mut acc = bias[ch] as f64;
                for ky in 0..k {
                    let iy = y as i64 + ky as i64 - pad;
                    if iy < 0 || iy >= h as i64 {
                        continue;
                    }
                    for kx in 0..k {
                        let ix = xo as i64 + kx as i64 - pad;
                        if ix < 0 || ix >= w as i64 {
                            continue;
                        }
                        acc += x[(plane * h + iy as usize) * w + ix as usize] as f64 * weight[(ch * k + ky) * k + kx] as f64;
                    }
                }
                out[(plane * h + y) * w + xo] = if relu { acc.max(0.0) } else { acc } as f32;
            }
        }
    }
    out
}

/// 2×2 max-pool, stride 2, floor output size: `x` `[planes, h, w]` → `[planes, h/2, w/2]`.
pub fn max_pool2x2(x: &[f32], planes: usize, h: usize, w: usize) -> Vec<f32> {
    let (oh, ow) = (h / 2, w / 2);
    let mut out = vec![0f32; planes * oh * ow];
    for p in 0..planes {
        for oy in 0..oh {
            for ox in 0..ow {
                let at = |dy: usize, dx: usize| x[(p * h + 2 * oy + dy) * w + 2 * ox + dx];
                out[(p * oh + oy) * ow + ox] = at(0, 0).max(at(0, 1)).max(at(1, 0)).max(at(1, 1));
            }
        }
    }
    out
}
