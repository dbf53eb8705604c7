//! CPU reference of `shaders/roma_refine.wgsl`: the elementwise steps of RoMa's ConvRefiner and
//! Decoder (romatch matcher.py), in f32 as the reference computes them.

/// `k · (flow − cell centre)` for `flow` `[b, 2, h, w]` (x plane, then y plane; normalised
/// coordinates), with the cell centres `xs` (`w` values) and `ys` (`h` values): the input of
/// the displacement embedding (`k = 40/32 · scale_factor`).
pub fn displacement(flow: &[f32], b: usize, h: usize, w: usize, xs: &[f32], ys: &[f32], k: f32) -> Vec<f32> {
    let hw = h * w;
    let mut out = vec![0f32; b * 2 * hw];
    for bi in 0..b {
        for pix in 0..hw {
            let x = (bi * 2) * hw + pix;
            out[x] = k * (flow[x] - xs[pix % w]);
            out[x + hw] = k * (flow[x + hw] - ys[pix / w]);
        }
    }
    out
}

/// The decoder's update after a refiner at `stride` with `delta` `[b, 3, h, w]` (Δx, Δy,
/// Δcertainty) and the stride-1 size `(h1, w1)`: `flow_x += stride · Δx / (refine_init · w1)`,
/// `flow_y += stride · Δy / (refine_init · h1)`, `certainty += Δcertainty`. Returns `(flow,
/// certainty)` `[b, 2, h, w]`, `[b, 1, h, w]`.
#[allow(clippy::too_many_arguments)]
pub fn update(flow: &[f32], cert: &[f32], delta: &[f32], b: usize, h: usize, w: usize, stride: f32, div_x: f32, div_y: f32) -> (Vec<f32>, Vec<f32>) {
    let hw = h * w;
    let mut f = flow.to_vec();
    let mut c = cert.to_vec();
    for bi in 0..b {
        for pix in 0..hw {
            let x = bi * 2 * hw + pix;
            let d = bi * 3 * hw + pix;
            f[x] = flow[x] + stride * (delta[d] / div_x);
            f[x + hw] = flow[x + hw] + stride * (delta[d + hw] / div_y);
            c[bi * hw + pix] = cert[bi * hw + pix] + delta[d + 2 * hw];
        }
    }
    (f, c)
}

/// `x[b, c, p] + bias[c]` for `x` `[b, c, hw]`.
pub fn bias_channels(x: &[f32], b: usize, c: usize, hw: usize, bias: &[f32]) -> Vec<f32> {
    (0..b * c * hw).map(|i| x[i] + bias[(i / hw) % c]).collect()
}
