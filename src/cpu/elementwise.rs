//! CPU reference of `shaders/elementwise.wgsl` and `shaders/binary.wgsl`.

/// erf with f64 precision (Abramowitz & Stegun 7.1.26 is what the shader uses; the reference
/// uses a more exact series/continued fraction so the parity test measures the shader's error).
pub fn erf(x: f64) -> f64 {
    // W. J. Cody's rational approximations are overkill here; a Taylor series for |x| < 3 and
    // the asymptotic complement beyond is exact to ~1e-15 in f64 for the range that matters.
    let ax = x.abs();
    let r = if ax < 3.0 {
        let mut sum = ax;
        let mut term = ax;
        let x2 = ax * ax;
        let mut k = 0.0;
        loop {
            k += 1.0;
            term *= -x2 / k;
            let add = term / (2.0 * k + 1.0);
            sum += add;
            if add.abs() < 1e-17 * sum.abs() {
                break;
            }
        }
        sum * 2.0 / std::f64::consts::PI.sqrt()
    } else {
        // Continued fraction for erfc (Lentz), converges fast for x >= 3.
        let mut f = ax;
        for n in (1..60).rev() {
            f = ax + (n as f64 / 2.0) / f;
        }
        1.0 - (-ax * ax).exp() / (f * std::f64::consts::PI.sqrt())
    };
    r.copysign(x)
}

/// Exact GELU `0.5 x (1 + erf(x / sqrt 2))`.
pub fn gelu(x: f32) -> f32 {
    let x = x as f64;
    (0.5 * x * (1.0 + erf(x / std::f64::consts::SQRT_2))) as f32
}

/// `alpha * x + beta`.
pub fn scale(x: &[f32], alpha: f32, beta: f32) -> Vec<f32> {
    x.iter().map(|&v| alpha * v + beta).collect()
}

/// `a + alpha * b[i % b.len()]`.
pub fn add(a: &[f32], b: &[f32], alpha: f32) -> Vec<f32> {
    a.iter().enumerate().map(|(i, &v)| v + alpha * b[i % b.len()]).collect()
}

/// `a * b[i % b.len()]`.
pub fn mul(a: &[f32], b: &[f32]) -> Vec<f32> {
    a.iter().enumerate().map(|(i, &v)| v * b[i % b.len()]).collect()
}

#[cfg(test)]
mod tests {
    #[test]
    fn erf_known_values() {
        // Reference values from tables of erf.
        assert!((super::erf(0.5) - 0.520_499_877_813_046_5).abs() < 1e-13);
        assert!((super::erf(1.0) - 0.842_700_792_949_714_9).abs() < 1e-13);
        assert!((super::erf(2.0) - 0.995_322_265_018_952_7).abs() < 1e-13);
        assert!((super::erf(3.5) - 0.999_999_256_901_627_7).abs() < 1e-12);
        assert!((super::erf(-1.0) + 0.842_700_792_949_714_9).abs() < 1e-13);
    }
}
