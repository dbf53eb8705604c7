//! CPU reference of `shaders/roma_coarse.wgsl` (f64 arithmetic): row norms, RoMa's cosine
//! kernel on a Gram matrix, and `cls_to_flow_refine`.

/// Euclidean norm of each row of `x` `[rows, d]`.
pub fn row_norms(x: &[f32], d: usize) -> Vec<f32> {
    x.chunks(d).map(|r| r.iter().map(|&v| v as f64 * v as f64).sum::<f64>().sqrt() as f32).collect()
}

/// RoMa's cosine kernel of `x` `[b, n, d]` against `y` `[b, m, d]`:
/// `exp((x_i·y_j / (|x_i|·|y_j| + eps) − 1) / t)` plus `diag` where `i = j`; `[b, n, m]`.
#[allow(clippy::too_many_arguments)]
pub fn cos_kernel(x: &[f32], y: &[f32], b: usize, n: usize, m: usize, d: usize, t: f32, eps: f32, diag: f32) -> Vec<f32> {
    let norm = |r: &[f32]| r.iter().map(|&v| v as f64 * v as f64).sum::<f64>().sqrt();
    let mut out = vec![0f32; b * n * m];
    for bi in 0..b {
        for i in 0..n {
            let xi = &x[(bi * n + i) * d..][..d];
            for j in 0..m {
                let yj = &y[(bi * m + j) * d..][..d];
                let dot: f64 = xi.iter().zip(yj).map(|(&a, &c)| a as f64 * c as f64).sum();
                let c = dot / (norm(xi) * norm(yj) + eps as f64);
                let mut k = ((c - 1.0) / t as f64).exp();
                if i == j {
                    k += diag as f64;
                }
                out[(bi * n + i) * m + j] = k as f32;
            }
        }
    }
    out
}

/// Anchor coordinate `(x, y)` of class `k` on the `res × res` grid
/// (`linspace(−1 + 1/res, 1 − 1/res, res)`, x from the column).
pub fn anchor(k: usize, res: usize) -> (f64, f64) {
    let r = res as f64;
    (-1.0 + (2.0 * (k % res) as f64 + 1.0) / r, -1.0 + (2.0 * (k / res) as f64 + 1.0) / r)
}

/// `cls_to_flow_refine` of logits in token layout `[b, hw, stride]` (classes in columns
/// `0..res²`); returns `(flow [b, 2, hw], argmax [b·hw])`.
pub fn cls_to_flow(logits: &[f32], b: usize, hw: usize, stride: usize, res: usize) -> (Vec<f32>, Vec<usize>) {
    let classes = res * res;
    let mut flow = vec![0f32; b * 2 * hw];
    let mut modes = Vec::with_capacity(b * hw);
    for t in 0..b * hw {
        let row = &logits[t * stride..][..classes];
        let (mut mode, mut best) = (0, row[0]);
        for (k, &v) in row.iter().enumerate().skip(1) {
            if v > best {
                best = v;
                mode = k;
            }
        }
        let s: f64 = row.iter().map(|&v| (v as f64 - best as f64).exp()).sum();
        let m = mode as i64;
        let (mut nx, mut ny, mut tot) = (0.0, 0.0, 0.0);
        for q in [m - 1, m, m + 1, m - res as i64, m + res as i64] {
            let k = q.clamp(0, classes as i64 - 1) as usize;
            let p = (row[k] as f64 - best as f64).exp() / s;
            let (ax, ay) = anchor(k, res);
            nx += p * ax;
            ny += p * ay;
            tot += p;
        }
        let (bi, sp) = (t / hw, t % hw);
        flow[bi * 2 * hw + sp] = (nx / tot) as f32;
        flow[(bi * 2 + 1) * hw + sp] = (ny / tot) as f32;
        modes.push(mode);
    }
    (flow, modes)
}
