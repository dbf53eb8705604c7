//! Parity of `roma_refine.wgsl` (the refiner's displacement input and the decoder's flow /
//! certainty update) with the CPU reference, and of the copy-based channel concat and batch
//! slicing, on fresh random inputs with odd sizes, outputs poisoned where the wrapper allows.

use scc_loc::cpu::roma_refine as cref;
use scc_loc::gpu::concat::{concat_channels, slice_batch, write_batch};
use scc_loc::gpu::roma_refine::{bias_channels, cell_centres, displacement, refine_update};
use scc_loc::gpu::{DType, Tensor};

use crate::common::{assert_close, ctx, rng, POISON};

/// One f32 subtraction and multiplication (GPU may fuse them): a few ulp of values ≤ ~3.
const DISPLACEMENT_BOUND: f32 = 1e-6;
/// WGSL f32 division is accurate to 2.5 ulp (not correctly rounded), then one multiply-add.
const UPDATE_BOUND: f32 = 1e-6;

#[test]
fn displacement_matches_cpu() {
    let ctx = ctx();
    let mut r = rng("roma_refine_displacement");
    let (b, h, w) = (2usize, 7usize, 13usize);
    let flow = r.vec_f32(b * 2 * h * w, -1.2, 1.2);
    let k = r.uniform_f32(0.5, 2.0);
    let want = cref::displacement(&flow, b, h, w, &cell_centres(w), &cell_centres(h), k);
    let got = displacement(ctx, &Tensor::from_f32(ctx, "flow", &[b, 2, h, w], &flow).unwrap(), k).unwrap();
    assert_close("roma_refine displacement", &got.to_f32(ctx).unwrap(), &want, DISPLACEMENT_BOUND);
    // Cell centres themselves: the flow of the identity warp gives zero displacement.
    let ident: Vec<f32> = (0..b).flat_map(|_| (0..h * w).map(|p| cell_centres(w)[p % w]).chain((0..h * w).map(|p| cell_centres(h)[p / w]))).collect();
    let got = displacement(ctx, &Tensor::from_f32(ctx, "flow", &[b, 2, h, w], &ident).unwrap(), k).unwrap().to_f32(ctx).unwrap();
    assert!(got.iter().all(|&v| v == 0.0), "identity flow must give zero displacement");
}

#[test]
fn update_matches_cpu() {
    let ctx = ctx();
    let mut r = rng("roma_refine_update");
    let (b, h, w) = (3usize, 5usize, 11usize);
    let flow = r.vec_f32(b * 2 * h * w, -1.0, 1.0);
    let cert = r.vec_f32(b * h * w, -3.0, 3.0);
    let delta = r.vec_f32(b * 3 * h * w, -2.0, 2.0);
    let (stride, div) = (8.0f32, (4.0 * 88.0, 4.0 * 40.0));
    let (wf, wc) = cref::update(&flow, &cert, &delta, b, h, w, stride, div.0, div.1);
    let t = |name: &str, s: &[usize], v: &[f32]| Tensor::from_f32(ctx, name, s, v).unwrap();
    let (gf, gc) =
        refine_update(ctx, &t("flow", &[b, 2, h, w], &flow), &t("cert", &[b, 1, h, w], &cert), &t("delta", &[b, 3, h, w], &delta), stride, div).unwrap();
    assert_close("roma_refine update flow", &gf.to_f32(ctx).unwrap(), &wf, UPDATE_BOUND);
    assert_close("roma_refine update certainty", &gc.to_f32(ctx).unwrap(), &wc, UPDATE_BOUND);
    assert!(refine_update(
        ctx,
        &t("flow", &[b, 2, h, w], &flow),
        &t("cert", &[b, 1, h, w], &cert),
        &t("d", &[b, 2, h, w], &delta[..b * 2 * h * w]),
        stride,
        div
    )
    .is_err());
}

#[test]
fn concat_and_batch_slices_are_exact() {
    let ctx = ctx();
    let mut r = rng("roma_concat");
    let (b, h, w) = (3usize, 5usize, 7usize);
    let chans = [2usize, 5, 1];
    let parts: Vec<Vec<f32>> = chans.iter().map(|&c| r.vec_f32(b * c * h * w, -1.0, 1.0)).collect();
    let tensors: Vec<Tensor> = parts.iter().zip(&chans).map(|(p, &c)| Tensor::from_f32(ctx, "part", &[b, c, h, w], p).unwrap()).collect();
    let refs: Vec<&Tensor> = tensors.iter().collect();
    let got = concat_channels(ctx, &refs).unwrap();
    assert_eq!(got.shape(), [b, 8, h, w]);
    let mut want = Vec::new();
    for bi in 0..b {
        for (p, &c) in parts.iter().zip(&chans) {
            want.extend_from_slice(&p[bi * c * h * w..(bi + 1) * c * h * w]);
        }
    }
    assert_eq!(got.to_f32(ctx).unwrap(), want);
    let bad = Tensor::from_f32(ctx, "bad", &[b, 1, h, w + 1], &vec![0.0; b * h * (w + 1)]).unwrap();
    assert!(concat_channels(ctx, &[&tensors[0], &bad]).is_err());

    let s = slice_batch(ctx, &got, 1, 2).unwrap();
    assert_eq!(s.shape(), [2, 8, h, w]);
    assert_eq!(s.to_f32(ctx).unwrap(), want[8 * h * w..].to_vec());
    let out = Tensor::empty(ctx, "out", &[b, 8, h, w], DType::F32).unwrap();
    out.fill_u32(ctx, POISON);
    write_batch(ctx, &slice_batch(ctx, &got, 0, 1).unwrap(), &out, 0).unwrap();
    write_batch(ctx, &s, &out, 1).unwrap();
    assert_eq!(out.to_f32(ctx).unwrap(), want);
    assert!(slice_batch(ctx, &got, 2, 2).is_err());
    assert!(write_batch(ctx, &s, &out, 2).is_err());
    // f16 items of whole words slice bit for bit; items of an odd element count are refused.
    let g16 = Tensor::from_f32_as_f16(ctx, "f16", &[b, 8, h, 2 * w], &r.vec_f32(b * 8 * h * 2 * w, -1.0, 1.0)).unwrap();
    let s16 = slice_batch(ctx, &g16, 1, 2).unwrap();
    assert_eq!((s16.shape(), s16.dtype()), (&[2, 8, h, 2 * w][..], DType::F16));
    // Widening is exact, so equal f32 values are equal f16 bits.
    let all = g16.to_f32(ctx).unwrap();
    assert_eq!(s16.to_f32(ctx).unwrap(), all[all.len() / 3..].to_vec());
    let odd = Tensor::from_f32_as_f16(ctx, "odd f16", &[2, 1, 1, 3], &[0.5; 6]).unwrap();
    assert!(slice_batch(ctx, &odd, 1, 1).is_err());
}

#[test]
fn bias_channels_matches_cpu() {
    let ctx = ctx();
    let mut r = rng("roma_refine_bias");
    let (b, c, h, w) = (2usize, 5usize, 3usize, 7usize);
    let x = r.vec_f32(b * c * h * w, -1.0, 1.0);
    let bias = r.vec_f32(c, -1.0, 1.0);
    let t = Tensor::from_f32(ctx, "x", &[b, c, h, w], &x).unwrap();
    bias_channels(ctx, &t, &Tensor::from_f32(ctx, "bias", &[c], &bias).unwrap()).unwrap();
    // One f32 addition each: exact against the same addition on the CPU.
    assert_eq!(t.to_f32(ctx).unwrap(), cref::bias_channels(&x, b, c, h * w, &bias));
    assert!(bias_channels(ctx, &t, &Tensor::from_f32(ctx, "bias", &[c + 1], &vec![0.0; c + 1]).unwrap()).is_err());
}
