//! CPU reference of `shaders/cholesky.wgsl`: unblocked Cholesky (column by column, f64) and the
//! two triangular solves.

/// Lower Cholesky factor of the SPD `a` `[n, n]` (lower triangle read), strict upper triangle
/// zero, in f64; `None` when a pivot is not positive.
pub fn cholesky(a: &[f32], n: usize) -> Option<Vec<f64>> {
    let mut l = vec![0f64; n * n];
    for j in 0..n {
        let mut d = a[j * n + j] as f64;
        for k in 0..j {
            d -= l[j * n + k] * l[j * n + k];
        }
        if d <= 0.0 || d.is_nan() {
            return None;
        }
        let d = d.sqrt();
        l[j * n + j] = d;
        for i in j + 1..n {
            let mut s = a[i * n + j] as f64;
            for k in 0..j {
                s -= l[i * n + k] * l[j * n + k];
            }
            l[i * n + j] = s / d;
        }
    }
    Some(l)
}

/// Solves `L·Lᵀ·X = B` (`l` `[n, n]` lower, `b` `[n, m]`), f64.
pub fn cholesky_solve(l: &[f64], n: usize, b: &[f32], m: usize) -> Vec<f64> {
    let mut x: Vec<f64> = b.iter().map(|&v| v as f64).collect();
    for col in 0..m {
        for i in 0..n {
            let mut s = x[i * m + col];
            for k in 0..i {
                s -= l[i * n + k] * x[k * m + col];
            }
            x[i * m + col] = s / l[i * n + i];
        }
        for i in (0..n).rev() {
            let mut s = x[i * m + col];
            for k in i + 1..n {
                s -= l[k * n + i] * x[k * m + col];
            }
            x[i * m + col] = s / l[i * n + i];
        }
    }
    x
}
