//! CPU reference of `shaders/fft.wgsl`: the discrete Fourier transform of complex lines and
//! planes, in f64 (a recursive mixed-radix Cooley–Tukey, independent of the shader's Stockham
//! formulation). Complex values are interleaved `[re, im]` pairs; planes are row-major
//! `[rows, cols]`.
//!
//! Conventions (as the shader): the forward transform is `X[k] = Σ_n x[n] e^{−2πi kn/N}`, the
//! inverse `x[n] = (1/N) Σ_k X[k] e^{+2πi kn/N}`, so inverse(forward(x)) = x.

/// A complex number in f64.
pub type C64 = [f64; 2];

/// Largest power of three in a transform length ([`is_fft_length`]): with it every length up
/// to the GPU's longest (1024) plans into at most four Stockham stages (`crate::gpu::fft`, the
/// shader's stage count). Lengths with 27 (108, 216) measured no faster on lavapipe
/// (docs/benchmarks.md, "the retrieval FFT's lengths and butterflies").
pub const MAX_POWER_OF_THREE: usize = 9;

/// `true` when `n` is a length the transforms take: `2^a · 3^b` with `3^b ≤`
/// [`MAX_POWER_OF_THREE`] (1 included). The factors of 3 let a grid sit closer to what it must
/// hold than the next power of two (96 for 93 points instead of 128).
pub fn is_fft_length(n: usize) -> bool {
    if n == 0 {
        return false;
    }
    let mut m = n >> n.trailing_zeros();
    let mut threes = 1;
    while m.is_multiple_of(3) {
        m /= 3;
        threes *= 3;
    }
    m == 1 && threes <= MAX_POWER_OF_THREE
}

/// The smallest transform length ([`is_fft_length`]) of at least `n` points (1 for 0).
pub fn fft_length(n: usize) -> usize {
    (n.max(1)..).find(|&m| is_fft_length(m)).unwrap_or(usize::MAX)
}

/// The DFT of `x` (any length; the module conventions, without the inverse's 1/N), by
/// recursive decimation in time over the factors 2 and 3 and the direct sum for any other
/// factor: `X[k + s·N/r] = Σ_j e^{∓2πi j (k + s N/r)/N} X_j[k]`, `X_j` the transforms of the
/// `r` sub-sequences `x[j], x[j + r], …`.
fn dft(x: &[C64], sign: f64) -> Vec<C64> {
    let n = x.len();
    let r = if n.is_multiple_of(2) {
        2
    } else if n.is_multiple_of(3) {
        3
    } else {
        n
    };
    let turn = |num: usize, den: usize| -> C64 {
        let (s, c) = (sign * 2.0 * std::f64::consts::PI * num as f64 / den as f64).sin_cos();
        [c, s]
    };
    let mul = |a: C64, b: C64| -> C64 { [a[0] * b[0] - a[1] * b[1], a[0] * b[1] + a[1] * b[0]] };
    if r == n {
        // Direct sum (also the 1-point identity).
        return (0..n)
            .map(|k| {
                x.iter().enumerate().fold([0.0; 2], |acc, (j, &v)| {
                    let t = mul(v, turn((k * j) % n, n));
                    [acc[0] + t[0], acc[1] + t[1]]
                })
            })
            .collect();
    }
    let m = n / r;
    let subs: Vec<Vec<C64>> = (0..r).map(|j| dft(&x.iter().skip(j).step_by(r).copied().collect::<Vec<_>>(), sign)).collect();
    (0..n)
        .map(|k| {
            subs.iter().enumerate().fold([0.0; 2], |acc, (j, sub)| {
                let t = mul(sub[k % m], turn((j * k) % n, n));
                [acc[0] + t[0], acc[1] + t[1]]
            })
        })
        .collect()
}

/// In-place DFT of one line of any length (see the module conventions for the signs and the
/// inverse's 1/N); lengths with factors other than 2 and 3 take the direct sum there.
pub fn fft_line(x: &mut [C64], inverse: bool) {
    if x.is_empty() {
        return;
    }
    let sign = if inverse { 1.0 } else { -1.0 };
    let y = dft(x, sign);
    let scale = if inverse { 1.0 / x.len() as f64 } else { 1.0 };
    for (v, w) in x.iter_mut().zip(y) {
        *v = [w[0] * scale, w[1] * scale];
    }
}

/// 2-D DFT of a `[rows, cols]` plane in place: every row, then every column. Returns `false`
/// (plane unchanged) unless the plane has `rows · cols` values.
pub fn fft2(plane: &mut [C64], rows: usize, cols: usize, inverse: bool) -> bool {
    if plane.len() != rows * cols {
        return false;
    }
    for r in plane.chunks_mut(cols.max(1)) {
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
        for n in [1usize, 2, 3, 4, 6, 8, 9, 12, 18, 32, 36, 96, 5, 7, 10] {
            let x: Vec<C64> = (0..n).map(|i| [(i as f64 * 0.37).sin(), (i as f64 * 1.3).cos() - 0.2]).collect();
            let mut y = x.clone();
            fft_line(&mut y, false);
            for (a, b) in y.iter().zip(naive(&x, false)) {
                assert!((a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9, "n={n}");
            }
            fft_line(&mut y, true);
            for (a, b) in y.iter().zip(&x) {
                assert!((a[0] - b[0]).abs() < 1e-12 && (a[1] - b[1]).abs() < 1e-12, "n={n}");
            }
        }
    }

    #[test]
    fn lengths_are_two_three_smooth_with_at_most_nine() {
        let lengths: Vec<usize> = (1..=100).filter(|&n| is_fft_length(n)).collect();
        assert_eq!(lengths, [1, 2, 3, 4, 6, 8, 9, 12, 16, 18, 24, 32, 36, 48, 64, 72, 96]);
        assert!(!is_fft_length(0) && !is_fft_length(27) && !is_fft_length(216) && is_fft_length(576));
        assert_eq!(fft_length(0), 1);
        assert_eq!(fft_length(93), 96);
        assert_eq!(fft_length(97), 128);
        assert_eq!(fft_length(130), 144);
        assert_eq!(fft_length(600), 768);
    }
}
