//! CPU reference of `shaders/swiglu.wgsl`.

/// SwiGLU gate: `x12` is `[rows, 2*hidden]`; returns `[rows, hidden]` with
/// `silu(x12[r, j]) * x12[r, hidden + j]`, `silu(a) = a / (1 + e^-a)` (in f64).
pub fn swiglu(x12: &[f32], hidden: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(x12.len() / 2);
    for row in x12.chunks(2 * hidden) {
        for j in 0..hidden {
            let a = row[j] as f64;
            out.push((a / (1.0 + (-a).exp()) * row[hidden + j] as f64) as f32);
        }
    }
    out
}
