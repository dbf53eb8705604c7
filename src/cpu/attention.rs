//! CPU reference of `shaders/attention.wgsl`.

/// Multi-head scaled-dot-product attention from the qkv Linear output, in f64 with the full
/// score row materialised (the plain definition the tiled kernel must reproduce).
///
/// `qkv` is `[b, n, 3, heads, dh]` row-major; the result is `[b, n, heads*dh]` with
/// `out[b, i, h*dh + d] = sum_j softmax_j(scale * q_i . k_j) v_j[d]`.
/// `rows` limits the query rows computed per (batch, head) to those listed (all when `None`);
/// the rows not listed stay 0.
pub fn attention_qkv(qkv: &[f32], b: usize, n: usize, heads: usize, dh: usize, scale: f32, rows: Option<&[usize]>) -> Vec<f32> {
    let hd = heads * dh;
    let all: Vec<usize> = (0..n).collect();
    let rows = rows.unwrap_or(&all);
    let at = |bi: usize, tok: usize, t: usize, h: usize, d: usize| qkv[((bi * n + tok) * 3 + t) * hd + h * dh + d] as f64;
    let mut out = vec![0.0f32; b * n * hd];
    let mut sc = vec![0.0f64; n];
    for bi in 0..b {
        for h in 0..heads {
            for &i in rows {
                for (j, s) in sc.iter_mut().enumerate() {
                    *s = (0..dh).map(|d| at(bi, i, 0, h, d) * at(bi, j, 1, h, d)).sum::<f64>() * scale as f64;
                }
                let m = sc.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
                let mut z = 0.0;
                for s in sc.iter_mut() {
                    *s = (*s - m).exp();
                    z += *s;
                }
                for d in 0..dh {
                    let v: f64 = sc.iter().enumerate().map(|(j, &e)| e * at(bi, j, 2, h, d)).sum();
                    out[(bi * n + i) * hd + h * dh + d] = (v / z) as f32;
                }
            }
        }
    }
    out
}
