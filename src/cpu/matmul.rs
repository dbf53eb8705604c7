//! CPU reference of `shaders/matmul.wgsl`: batched `out = a·b (+ bias) (then GELU)` with f64
//! accumulation, so the parity tests measure the kernels' f32 rounding and nothing else.

use super::elementwise;

/// Sizes of one (batched) matrix product. Matrices are row-major, last axis fastest.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MatmulDims {
    /// Number of independent products (1 for a plain matmul).
    pub batch: usize,
    /// Rows of `a` and of the output.
    pub m: usize,
    /// Inner dimension (columns of `a`).
    pub k: usize,
    /// Columns of the output.
    pub n: usize,
    /// `b` holds one matrix per batch (`[batch, K, N]` or `[batch, N, K]`); otherwise one matrix
    /// is shared by every batch.
    pub b_batched: bool,
}

/// `out[bt, i, j] = gelu?(sum_k a[bt, i, k] * B[bt, k, j] + bias[j])`, where `B = b` (`[K, N]`)
/// or `B = bᵀ` with `b` stored `[N, K]` when `trans_b` (PyTorch Linear weights).
/// Accumulates in f64; `gelu` is the exact (erf) GELU of [`elementwise::gelu`].
///
/// Panics if the slice lengths do not match `dims` (it is a test oracle, not library input).
pub fn matmul(a: &[f32], b: &[f32], bias: Option<&[f32]>, dims: MatmulDims, trans_b: bool, gelu: bool) -> Vec<f32> {
    let MatmulDims { batch, m, k, n, b_batched } = dims;
    assert_eq!(a.len(), batch * m * k, "a length");
    assert_eq!(b.len(), if b_batched { batch } else { 1 } * k * n, "b length");
    if let Some(bias) = bias {
        assert_eq!(bias.len(), n, "bias length");
    }
    let mut out = vec![0.0f32; batch * m * n];
    for bt in 0..batch {
        let ab = &a[bt * m * k..(bt + 1) * m * k];
        let bb = if b_batched { &b[bt * k * n..(bt + 1) * k * n] } else { b };
        for i in 0..m {
            for j in 0..n {
                let mut s = 0.0f64;
                for kk in 0..k {
                    let bv = if trans_b { bb[j * k + kk] } else { bb[kk * n + j] };
                    s += ab[i * k + kk] as f64 * bv as f64;
                }
                if let Some(bias) = bias {
                    s += bias[j] as f64;
                }
                let v = s as f32;
                out[(bt * m + i) * n + j] = if gelu { elementwise::gelu(v) } else { v };
            }
        }
    }
    out
}

/// Rounds every value to f16 and back, the values a kernel sees from an f16 tensor.
pub fn round_f16(x: &[f32]) -> Vec<f32> {
    x.iter().map(|&v| half::f16::from_f32(v).to_f32()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_product_by_hand() {
        // [[1,2],[3,4]] · [[5,6],[7,8]] = [[19,22],[43,50]]
        let d = MatmulDims { batch: 1, m: 2, k: 2, n: 2, b_batched: false };
        assert_eq!(matmul(&[1., 2., 3., 4.], &[5., 6., 7., 8.], None, d, false, false), vec![19., 22., 43., 50.]);
        // bᵀ stored [N, K]: same product with b transposed in memory, plus a bias.
        let got = matmul(&[1., 2., 3., 4.], &[5., 7., 6., 8.], Some(&[1., -1.]), d, true, false);
        assert_eq!(got, vec![20., 21., 44., 49.]);
    }
}
