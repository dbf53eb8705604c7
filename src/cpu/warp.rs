//! CPU reference of `shaders/warp.wgsl`: the projective resample (crop + rotate + scale, or a
//! plane's perspective), bilinear between pixel centres, zero outside. Written with the shader's
//! f32 operations in the same order so the parity test measures the device, not a different
//! formula.

/// Affine map from output continuous pixel coordinates to source continuous pixel coordinates:
/// `x = m[0][0]·u + m[0][1]·v + m[0][2]`, `y = m[1][0]·u + m[1][1]·v + m[1][2]`.
pub type AffineF32 = [[f32; 3]; 2];

/// Projective map (homography) from output to source continuous pixel coordinates:
/// `(x, y) = (m[0]·q, m[1]·q) / (m[2]·q)` with `q = (u, v, 1)`; where `m[2]·q ≤ 0` the position
/// is behind the source plane and reads zero.
pub type ProjectiveF32 = [[f32; 3]; 3];

/// The affine map as a projective one (third row `(0, 0, 1)`).
pub fn affine_to_projective(m: &AffineF32) -> ProjectiveF32 {
    [m[0], m[1], [0.0, 0.0, 1.0]]
}

/// The 4 taps of output pixel (ox, oy): source indices (None = outside) and weights.
fn taps(m: &ProjectiveF32, in_w: usize, in_h: usize, ox: usize, oy: usize) -> ([Option<usize>; 4], [f32; 4]) {
    let (qx, qy) = (ox as f32 + 0.5, oy as f32 + 0.5);
    let wq = m[2][0] * qx + m[2][1] * qy + m[2][2];
    if wq.is_nan() || wq <= 0.0 {
        return ([None; 4], [0.0; 4]);
    }
    let x = (m[0][0] * qx + m[0][1] * qy + m[0][2]) / wq;
    let y = (m[1][0] * qx + m[1][1] * qy + m[1][2]) / wq;
    let (u, v) = (x - 0.5, y - 0.5);
    let (fc, fr) = (u.floor(), v.floor());
    let (fu, fv) = (u - fc, v - fr);
    let w = [(1.0 - fu) * (1.0 - fv), fu * (1.0 - fv), (1.0 - fu) * fv, fu * fv];
    let mut idx = [None; 4];
    if fc.abs() < 1.0e8 && fr.abs() < 1.0e8 {
        let (c, r) = (fc as i64, fr as i64);
        for (k, (dc, dr)) in [(0, 0), (1, 0), (0, 1), (1, 1)].into_iter().enumerate() {
            let (cc, rr) = (c + dc, r + dr);
            if cc >= 0 && rr >= 0 && (cc as usize) < in_w && (rr as usize) < in_h {
                idx[k] = Some(rr as usize * in_w + cc as usize);
            }
        }
    }
    (idx, w)
}

/// Resamples `channels` planar f32 planes of `in_w × in_h` into `out_w × out_h`.
pub fn warp_f32(src: &[f32], in_w: usize, in_h: usize, channels: usize, m: &AffineF32, out_w: usize, out_h: usize) -> Vec<f32> {
    warp_f32_projective(src, in_w, in_h, channels, &affine_to_projective(m), out_w, out_h)
}

/// [`warp_f32`] through a projective map.
pub fn warp_f32_projective(src: &[f32], in_w: usize, in_h: usize, channels: usize, m: &ProjectiveF32, out_w: usize, out_h: usize) -> Vec<f32> {
    let (pi, po) = (in_w * in_h, out_w * out_h);
    let mut out = vec![0.0f32; channels * po];
    for oy in 0..out_h {
        for ox in 0..out_w {
            let (idx, w) = taps(m, in_w, in_h, ox, oy);
            for ch in 0..channels {
                let mut acc = 0.0f32;
                for k in 0..4 {
                    if let Some(i) = idx[k] {
                        acc += w[k] * src[ch * pi + i];
                    }
                }
                out[ch * po + oy * out_w + ox] = acc;
            }
        }
    }
    out
}

/// Resamples packed RGBA8 words (R in the low byte); each byte bilinear, rounded half up.
pub fn warp_rgba8(src: &[u32], in_w: usize, in_h: usize, m: &AffineF32, out_w: usize, out_h: usize) -> Vec<u32> {
    let m = &affine_to_projective(m);
    let mut out = vec![0u32; out_w * out_h];
    for oy in 0..out_h {
        for ox in 0..out_w {
            let (idx, w) = taps(m, in_w, in_h, ox, oy);
            let mut acc = [0.0f32; 4];
            for k in 0..4 {
                if let Some(i) = idx[k] {
                    for (b, a) in acc.iter_mut().enumerate() {
                        *a += w[k] * ((src[i] >> (8 * b)) & 0xff) as f32;
                    }
                }
            }
            let mut word = 0u32;
            for (b, a) in acc.iter().enumerate() {
                word |= ((a.clamp(0.0, 255.0) + 0.5).floor() as u32) << (8 * b);
            }
            out[oy * out_w + ox] = word;
        }
    }
    out
}
