//! CPU reference of `shaders/pool.wgsl` (f64 accumulation): GeM pooling, row L2
//! normalisation, the cosine heatmap and row-wise top-k.

/// `F.normalize`'s default epsilon: norms below it are replaced by it.
pub const NORM_EPS: f64 = 1e-12;

/// GeM over tokens: `tokens` is `[b, n, d]`; returns `[b, d]` with
/// `(mean_n max(x, eps)^p)^(1/p)` (not normalised).
pub fn gem(tokens: &[f32], b: usize, n: usize, d: usize, p: f32, eps: f32) -> Vec<f32> {
    let mut out = vec![0f32; b * d];
    for bi in 0..b {
        for c in 0..d {
            let s: f64 = (0..n).map(|t| (tokens[(bi * n + t) * d + c].max(eps) as f64).powf(p as f64)).sum();
            out[bi * d + c] = (s / n as f64).powf(1.0 / p as f64) as f32;
        }
    }
    out
}

/// Each row of `x` (`[rows, d]`) divided by `max(|row|, 1e-12)`.
pub fn l2_normalize_rows(x: &[f32], d: usize) -> Vec<f32> {
    x.chunks(d)
        .flat_map(|row| {
            let n = row.iter().map(|&v| v as f64 * v as f64).sum::<f64>().sqrt().max(NORM_EPS);
            row.iter().map(move |&v| (v as f64 / n) as f32)
        })
        .collect()
}

/// Cosine similarity of `v` (`[v_rows, d]`, `v_rows` = 1 broadcasts over the batch) with every
/// token of `tokens` (`[b, n, d]`); returns `[b, n]`.
pub fn cosine_heatmap(v: &[f32], v_rows: usize, tokens: &[f32], b: usize, n: usize, d: usize) -> Vec<f32> {
    let norm = |s: &[f32]| s.iter().map(|&x| x as f64 * x as f64).sum::<f64>().sqrt().max(NORM_EPS);
    let mut out = vec![0f32; b * n];
    for bi in 0..b {
        let vr = &v[if v_rows == 1 { 0 } else { bi * d }..][..d];
        let nv = norm(vr);
        for t in 0..n {
            let tr = &tokens[(bi * n + t) * d..][..d];
            let dot: f64 = vr.iter().zip(tr).map(|(&a, &c)| a as f64 * c as f64).sum();
            out[bi * n + t] = (dot / (nv * norm(tr))) as f32;
        }
    }
    out
}

/// Index written where a row has fewer than k non-NaN values.
pub const TOPK_NONE: u32 = u32::MAX;

/// The `k` largest values of every row of `x` (`[rows, cols]`), descending; ties go to the
/// lower index; NaN is never selected (missing slots: `-inf`, [`TOPK_NONE`]).
/// Returns `(values [rows, k], indices [rows, k])`.
pub fn topk_rows(x: &[f32], cols: usize, k: usize) -> (Vec<f32>, Vec<u32>) {
    let mut vals = Vec::new();
    let mut idx = Vec::new();
    for row in x.chunks(cols) {
        let mut order: Vec<u32> = (0..cols as u32).filter(|&i| !row[i as usize].is_nan()).collect();
        // Stable sort by descending value keeps lower indices first among ties.
        order.sort_by(|&a, &b| row[b as usize].partial_cmp(&row[a as usize]).unwrap_or(std::cmp::Ordering::Equal));
        for j in 0..k {
            match order.get(j) {
                Some(&i) => {
                    vals.push(row[i as usize]);
                    idx.push(i);
                }
                None => {
                    vals.push(f32::NEG_INFINITY);
                    idx.push(TOPK_NONE);
                }
            }
        }
    }
    (vals, idx)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gem_of_a_constant_is_the_constant() {
        let t = vec![0.7f32; 3 * 5 * 2];
        assert!(gem(&t, 3, 5, 2, 4.0, 1e-6).iter().all(|v| (v - 0.7).abs() < 1e-6));
        // Negative inputs clamp to eps.
        let t = vec![-1.0f32; 4];
        assert!(gem(&t, 1, 4, 1, 4.0, 1e-6).iter().all(|v| (v - 1e-6).abs() < 1e-12));
    }

    #[test]
    fn topk_orders_ties_and_skips_nan() {
        let x = [1.0, f32::NAN, 3.0, 3.0, -2.0];
        let (v, i) = topk_rows(&x, 5, 6);
        assert_eq!(i, vec![2, 3, 0, 4, TOPK_NONE, TOPK_NONE]);
        assert_eq!(&v[..4], &[3.0, 3.0, 1.0, -2.0]);
        assert_eq!(v[4], f32::NEG_INFINITY);
    }

    #[test]
    fn cosine_of_parallel_vectors_is_one() {
        let v = [1.0, 2.0, 2.0];
        let t = [2.0, 4.0, 4.0, -1.0, -2.0, -2.0];
        let h = cosine_heatmap(&v, 1, &t, 1, 2, 3);
        assert!((h[0] - 1.0).abs() < 1e-7 && (h[1] + 1.0).abs() < 1e-7);
    }
}
