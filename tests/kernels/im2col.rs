use scc_loc::cpu;
use scc_loc::gpu::{im2col, DType, Tensor};

use crate::common::{assert_close, ctx, rng, POISON};

#[test]
fn im2col_matches_cpu() {
    let ctx = ctx();
    let mut r = rng("im2col");
    // Rectangular, batch 2, sides not multiples of the patch (the remainder is dropped).
    for &(b, c, h, w, p) in &[(2usize, 3usize, 44usize, 31usize, 14usize), (1, 2, 9, 12, 3)] {
        let x = r.vec_f32(b * c * h * w, -1.0, 1.0);
        let tx = Tensor::from_f32(ctx, "x", &[b, c, h, w], &x).unwrap();
        let shape = im2col::im2col_shape(tx.shape(), p).unwrap();
        assert_eq!(shape, [b, (h / p) * (w / p), c * p * p]);
        let out = Tensor::empty(ctx, "out", &shape, DType::F32).unwrap();
        out.fill_u32(ctx, POISON);
        im2col::im2col_into(ctx, &tx, p, &out).unwrap();
        // A pure copy: exact.
        assert_close("im2col", &out.to_f32(ctx).unwrap(), &cpu::im2col::im2col(&x, b, c, h, w, p), 0.0);
    }
}

#[test]
fn im2col_column_order_is_conv2d_weight_order() {
    // One patch, channel-major then row then column: out[c*p*p + ky*p + kx] = x[c][ky][kx].
    let x: Vec<f32> = (0..2 * 2 * 2).map(|v| v as f32).collect();
    assert_eq!(cpu::im2col::im2col(&x, 1, 2, 2, 2, 2), x);
    let ctx = ctx();
    let e = im2col::im2col(ctx, &Tensor::from_f32(ctx, "x", &[3, 4], &[0.0; 12]).unwrap(), 2).unwrap_err().to_string();
    assert!(e.contains("[B, C, H, W]") && e.contains("[3, 4]"), "{e}");
}
