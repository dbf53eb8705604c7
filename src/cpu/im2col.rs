//! CPU reference of `shaders/im2col.wgsl`.

/// im2col of a stride-`patch`, kernel-`patch` convolution without padding:
/// `x [b, c, h, w]` → `[b, gh*gw, c*patch*patch]` with `gh = h / patch`, `gw = w / patch`
/// (floor, as Conv2d), patches row-major over the grid and columns in `(c, ky, kx)` order, the
/// order of a flattened PyTorch Conv2d weight `[out, c, kh, kw]`.
pub fn im2col(x: &[f32], b: usize, c: usize, h: usize, w: usize, patch: usize) -> Vec<f32> {
    let (gh, gw) = (h / patch, w / patch);
    let cols = c * patch * patch;
    let mut out = Vec::with_capacity(b * gh * gw * cols);
    for bi in 0..b {
        for py in 0..gh {
            for px in 0..gw {
                for ci in 0..c {
                    for ky in 0..patch {
                        for kx in 0..patch {
                            out.push(x[((bi * c + ci) * h + py * patch + ky) * w + px * patch + kx]);
                        }
                    }
                }
            }
        }
    }
    out
}
