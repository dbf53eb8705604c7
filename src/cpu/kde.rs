//! CPU reference of `shaders/kde.wgsl`: Gaussian kernel density of a point set at its own
//! points, accumulated in f64.

/// `density[i] = Σ_j exp(−|x_i − x_j|² / (2 std²))` over the rows of `x` (`n × d`, row-major),
/// the `j = i` term included (so every density is ≥ 1), as romatch/utils/kde.py `kde(x, std)`
/// with `down = None`. Distances are computed directly from the differences; the reference
/// goes through `torch.cdist` in f16. Returns one value per row; `d = 0` gives `n` for all.
pub fn kde(x: &[f32], d: usize, std: f32) -> Vec<f32> {
    if d == 0 {
        return Vec::new();
    }
    let n = x.len() / d;
    let inv_two_var = 1.0 / (2.0 * std as f64 * std as f64);
    (0..n)
        .map(|i| {
            let xi = &x[i * d..(i + 1) * d];
            let mut acc = 0.0f64;
            for j in 0..n {
                let xj = &x[j * d..(j + 1) * d];
                let s: f64 = xi.iter().zip(xj).map(|(&a, &b)| (a as f64 - b as f64).powi(2)).sum();
                acc += (-s * inv_two_var).exp();
            }
            acc as f32
        })
        .collect()
}
