//! CPU reference of `shaders/norm.wgsl`.

/// LayerNorm over the last axis of a row-major `[rows, dim]` array, in f64:
/// `(x - mean) / sqrt(var + eps) * weight + bias` with the biased variance (torch.nn.LayerNorm).
pub fn layernorm(x: &[f32], dim: usize, weight: &[f32], bias: &[f32], eps: f32) -> Vec<f32> {
    let mut out = vec![0.0f32; x.len()];
    for (row, o) in x.chunks(dim).zip(out.chunks_mut(dim)) {
        let mean = row.iter().map(|&v| v as f64).sum::<f64>() / dim as f64;
        let var = row.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / dim as f64;
        let inv = 1.0 / (var + eps as f64).sqrt();
        for i in 0..dim {
            o[i] = ((row[i] as f64 - mean) * inv * weight[i] as f64 + bias[i] as f64) as f32;
        }
    }
    out
}
