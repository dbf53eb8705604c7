//! CPU reference of `shaders/fft.wgsl`: the discrete Fourier transform of complex lines and
//! planes, in f64 (an iterative in-place Cooley–Tukey, independent of the shader's Stockham
//! formulation). Complex values are interleaved `[re, im]` pairs; planes are row-major
//! `[rows, cols]`.
//!
//! Conventions (as the shader): the forward transform is `X[k] = Σ_n x[n] e^{−2πi kn/N}`, the
//! inverse `x[n] = (1/N) Σ_k X[k] e^{+2πi kn/N}`, so inverse(forward(x)) = x.

/// A complex number in f64.
pub type C64 = [f64; 2];

/// `true` when `n` is a power of two (1 included), the lengths the transforms take.
pub fn is_power_of_two(n: usize) -> bool {
    n != 0 && n & (n - 1) == 0
}

/// In-place DFT of one line of power-of-two length (see the module conventions for the signs
/// and the inverse's 1/N). Lines of other lengths are left unchanged and `false` is returned.
pub fn fft_line(x: &mut [C64], inverse: bool) -> bool {
    let n = x.len();
    if !is_power_of_two(n) {
        return false;
    }
    // Bit-reversal permutation.
    let mut j = 0usize;
    for i in 1..n {
        let mut bit = n >> 1;
        while j & bit != 0 {
            j ^= bit;
            bit >>= 1;
        }
        j |= bit;
        if i < j {
            x.swap(i, j);
        }
    }
    let sign = if inverse { 1.0 } else { -1.0 };
    let mut len = 2;
    while len <= n {
        let ang = sign * 2.0 * std::f64::consts::PI / len as f64;
        for start in (0..n).step_by(len) {
            for k in 0..len / 2 {
                let (s, c) = (ang * k as f64).sin_cos();
                let [ur, ui] = x[start + k];
                let [vr, vi] = x[start + k + len / 2];
                let (tr, ti) = (vr * c - vi * s, vr * s + vi * c);
                x[start + k] = [ur + tr, ui + ti];
                x[start + k + len / 2] = [ur - tr, ui - ti];
            }
        }
        len <<= 1;
    }
    if inverse {
        let inv = 1.0 / n as f64;
        for v in x.iter_mut() {
            *v = [v[0] * inv, v[1] * inv];
        }
    }
    true
}

/// 2-D DFT of a `[rows, cols]` plane in place: every row, then every column. Returns `false`
/// (plane unchanged) unless both sides are powers of two and the plane has `rows · cols` values.
pub fn fft2(plane: &mut [C64], rows: usize, cols: usize, inverse: bool) -> bool {
    if !(is_power_of_two(rows) && is_power_of_two(cols)) || plane.len() != rows * cols {
        return false;
    }
    for r in plane.chunks_mut(cols) {
        fft_line(r, inverse);
    }
    let mut col = vec![[0.0; 2]; rows];
    for c in 0..cols {
        for r in 0..rows {
            col[r] = plane[r * cols + c];
        }
        fft_line(&mut col, inverse);
        for r in 0..rows {
            plane[r * cols + c] = col[r];
        }
    }
    true
}

/// Interleaved f32 `[re, im, re, im, …]` to complex f64 values.
pub fn to_c64(x: &[f32]) -> Vec<C64> {
    x.chunks_exact(2).map(|p| [p[0] as f64, p[1] as f64]).collect()
}

/// Complex f64 values to interleaved f32.
pub fn to_f32(x: &[C64]) -> Vec<f32> {
    x.iter().flat_map(|v| [v[0] as f32, v[1] as f32]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(x: &[C64], inverse: bool) -> Vec<C64> {
        let n = x.len();
        let sign = if inverse { 1.0 } else { -1.0 };
        (0..n)
            .map(|k| {
                let mut s = [0.0; 2];
                for (j, v) in x.iter().enumerate() {
                    let (sn, cs) = (sign * 2.0 * std::f64::consts::PI * (k * j) as f64 / n as f64).sin_cos();
                    s[0] += v[0] * cs - v[1] * sn;
                    s[1] += v[0] * sn + v[1] * cs;
                }
                if inverse {
                    [s[0] / n as f64, s[1] / n as f64]
                } else {
                    s
                }
            })
            .collect()
    }

    #[test]
    fn line_transform_matches_the_definition_and_inverts() {
        for n in [1usize, 2, 4, 8, 32] {
            let x: Vec<C64> = (0..n).map(|i| [(i as f64 * 0.37).sin(), (i as f64 * 1.3).cos() - 0.2]).collect();
            let mut y = x.clone();
            assert!(fft_line(&mut y, false));
            for (a, b) in y.iter().zip(naive(&x, false)) {
                assert!((a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9, "n={n}");
            }
            assert!(fft_line(&mut y, true));
            for (a, b) in y.iter().zip(&x) {
                assert!((a[0] - b[0]).abs() < 1e-12 && (a[1] - b[1]).abs() < 1e-12, "n={n}");
            }
        }
        let mut odd = vec![[1.0, 0.0]; 6];
        assert!(!fft_line(&mut odd, false));
        assert_eq!(odd, vec![[1.0, 0.0]; 6]);
    }
}
