//! CPU reference of `shaders/softmax.wgsl`.

/// Softmax along the last axis of a row-major `[rows, n]` array (max-subtracted, in f64).
pub fn softmax_rows(x: &[f32], n: usize) -> Vec<f32> {
    let mut out = vec![0.0f32; x.len()];
    for (row, o) in x.chunks(n).zip(out.chunks_mut(n)) {
        let m = row.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b)) as f64;
        let s: f64 = row.iter().map(|&v| (v as f64 - m).exp()).sum();
        for (oi, &v) in o.iter_mut().zip(row) {
            *oi = ((v as f64 - m).exp() / s) as f32;
        }
    }
    out
}
