//! CPU reference of `shaders/roma_post.wgsl` ([`crate::gpu::roma_post`]).

/// `clamp(floor(x·255 + 0.5), 0, 255) / 255` per element.
pub fn quantize_u8(x: &[f32]) -> Vec<f32> {
    x.iter().map(|&v| (v * 255.0 + 0.5).floor().clamp(0.0, 255.0) / 255.0).collect()
}

/// See [`crate::gpu::roma_post::finalize`]: `flow` `[b, 2, h, w]`, `cert` and `att` `[b, 1, h, w]`;
/// returns `(warp [h, b·w, 4], certainty [h, b·w])`.
pub fn finalize(flow: &[f32], cert: &[f32], att: Option<&[f32]>, b: usize, h: usize, w: usize) -> (Vec<f32>, Vec<f32>) {
    let hw = h * w;
    let mut warp = vec![0f32; h * b * w * 4];
    let mut out = vec![0f32; h * b * w];
    for bi in 0..b {
        for r in 0..h {
            for c in 0..w {
                let i = r * w + c;
                let (fx, fy) = (flow[bi * 2 * hw + i], flow[(bi * 2 + 1) * hw + i]);
                let mut logit = cert[bi * hw + i];
                if let Some(a) = att {
                    let a = a[bi * hw + i];
                    if a < 0.0 {
                        logit -= 0.5 * a;
                    }
                }
                let mut prob = 1.0 / (1.0 + (-logit).exp());
                if fx.abs() > 1.0 || fy.abs() > 1.0 {
                    prob = 0.0;
                }
                let g = [-1.0 + (2.0 * c as f32 + 1.0) / w as f32, -1.0 + (2.0 * r as f32 + 1.0) / h as f32];
                let f = [fx.clamp(-1.0, 1.0), fy.clamp(-1.0, 1.0)];
                let o = r * b * w + bi * w + c;
                out[o] = prob;
                let v = if bi == 0 { [g[0], g[1], f[0], f[1]] } else { [f[0], f[1], g[0], g[1]] };
                warp[o * 4..o * 4 + 4].copy_from_slice(&v);
            }
        }
    }
    (warp, out)
}
