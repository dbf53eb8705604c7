//! Parity of `conv.wgsl` (dense k×k conv, depthwise conv, 2×2 max-pool: RoMa's CNN layers) with
//! the direct f64 CPU reference on fresh random inputs; output channels not a multiple of the
//! 8-channel block, pixel counts not a multiple of the 64-wide workgroup, outputs poisoned.

use scc_loc::cpu::conv as cref;
use scc_loc::cpu::matmul::round_f16;
use scc_loc::gpu::conv::{self, ConvOpts, ConvTuning};
use scc_loc::gpu::{DType, Tensor};
use scc_loc::util::rng::Rng;

use crate::common::{assert_close, ctx, rng, POISON};

/// f32 accumulation of up to cin·k² = 171 products of magnitude ≤ 0.5 against f64: a few
/// hundred ulps of the largest partial sum, relative to max(1, max |ref|).
const CONV_BOUND: f32 = 1e-5;

fn poisoned(shape: &[usize]) -> Tensor {
    let t = Tensor::empty(ctx(), "out", shape, DType::F32).unwrap();
    t.fill_u32(ctx(), POISON);
    t
}

fn upload(name: &str, shape: &[usize], v: &[f32]) -> Tensor {
    Tensor::from_f32(ctx(), name, shape, v).unwrap()
}

#[allow(clippy::too_many_arguments)]
fn check_conv(r: &mut Rng, b: usize, cin: usize, cout: usize, h: usize, w: usize, k: usize, relu: bool) {
    let ctx = ctx();
    let x = r.vec_f32(b * cin * h * w, -1.0, 1.0);
    let wt = r.vec_f32(cout * cin * k * k, -0.5, 0.5);
    let bias = r.vec_f32(cout, -0.5, 0.5);
    let out = poisoned(&[b, cout, h, w]);
    let (tx, tw, tb) = (upload("x", &[b, cin, h, w], &x), upload("w", &[cout, cin, k, k], &wt), upload("b", &[cout], &bias));
    conv::conv2d_into(ctx, &tx, &tw, &tb, &ConvOpts { relu }, &out).unwrap();
    let want = cref::conv2d(&x, b, cin, h, w, &wt, &bias, cout, k, relu);
    assert_close(&format!("conv2d {k}x{k} b{b} {cin}->{cout} {h}x{w} relu={relu}"), &out.to_f32(ctx).unwrap(), &want, CONV_BOUND);
    if relu {
        assert!(want.contains(&0.0) && want.iter().any(|&v| v > 0.0), "ReLU not exercised");
    } else {
        assert!(want.iter().any(|&v| v < 0.0));
    }
}

#[test]
fn conv3x3_matches_cpu() {
    let mut r = rng("roma_conv3x3");
    check_conv(&mut r, 2, 5, 11, 13, 17, 3, true);
    check_conv(&mut r, 1, 19, 8, 6, 5, 3, false);
    // Image smaller than the window on one axis.
    check_conv(&mut r, 1, 3, 3, 1, 9, 3, false);
}

#[test]
fn conv1x1_matches_cpu() {
    let mut r = rng("roma_conv1x1");
    check_conv(&mut r, 2, 21, 9, 7, 23, 1, false);
    check_conv(&mut r, 1, 4, 17, 11, 3, 1, true);
}

#[test]
fn depthwise5x5_matches_cpu() {
    let ctx = ctx();
    let mut r = rng("roma_depthwise5x5");
    for &(b, c, h, w, relu) in &[(2usize, 6usize, 11usize, 9usize, true), (1, 13, 3, 4, false), (1, 3, 37, 29, true)] {
        let k = 5;
        let x = r.vec_f32(b * c * h * w, -1.0, 1.0);
        let wt = r.vec_f32(c * k * k, -0.5, 0.5);
        let bias = r.vec_f32(c, -0.5, 0.5);
        let out = poisoned(&[b, c, h, w]);
        let (tx, tw, tb) = (upload("x", &[b, c, h, w], &x), upload("w", &[c, 1, k, k], &wt), upload("b", &[c], &bias));
        conv::depthwise_conv2d_into(ctx, &tx, &tw, &tb, &ConvOpts { relu }, &out).unwrap();
        let want = cref::depthwise_conv2d(&x, b, c, h, w, &wt, &bias, k, relu);
        assert_close(&format!("depthwise 5x5 b{b} c{c} {h}x{w} relu={relu}"), &out.to_f32(ctx).unwrap(), &want, CONV_BOUND);
    }
}

#[test]
fn maxpool2x2_matches_cpu() {
    let ctx = ctx();
    let mut r = rng("roma_maxpool2x2");
    for &(b, c, h, w) in &[(2usize, 3usize, 13usize, 10usize), (1, 5, 2, 31), (1, 2, 65, 67)] {
        let x = r.vec_f32(b * c * h * w, -3.0, 3.0);
        let out = poisoned(&[b, c, h / 2, w / 2]);
        conv::max_pool2x2_into(ctx, &upload("x", &[b, c, h, w], &x), &out).unwrap();
        // A maximum is one of the inputs: exact.
        assert_close(&format!("maxpool2x2 b{b} c{c} {h}x{w}"), &out.to_f32(ctx).unwrap(), &cref::max_pool2x2(&x, b * c, h, w), 0.0);
    }
}

#[test]
fn conv_shape_errors_name_the_tensor() {
    let ctx = ctx();
    let x = upload("x", &[1, 4, 5, 5], &[0.0; 100]);
    let w = upload("w", &[3, 5, 3, 3], &[0.0; 135]);
    let b = upload("b", &[3], &[0.0; 3]);
    let e = conv::conv2d(ctx, &x, &w, &b, &ConvOpts::default()).unwrap_err().to_string();
    assert!(e.contains("weight") && e.contains("[3, 5, 3, 3]"), "{e}");
    let w2 = upload("w", &[4, 1, 5, 5], &[0.0; 100]);
    let e = conv::depthwise_conv2d(ctx, &x, &w2, &b, &ConvOpts::default()).unwrap_err().to_string();
    assert!(e.contains("bias") && e.contains("[4]"), "{e}");
}

/// f16 weights (`W_F16`): the reference is the f32 conv with the same weights rounded to f16
/// (the kernel widens them exactly), so the f32 bound holds.
#[test]
fn conv_f16_weights_match_cpu() {
    let ctx = ctx();
    let mut r = rng("roma_conv_f16");
    for &(b, cin, cout, h, w, k, relu) in &[(2usize, 5usize, 11usize, 13usize, 17usize, 3usize, true), (1, 21, 9, 7, 23, 1, false), (1, 3, 1, 5, 3, 3, false)] {
        let x = r.vec_f32(b * cin * h * w, -1.0, 1.0);
        // An odd weight count (cout·cin·k² = 495 and 189) leaves a padded last word.
        let wt = r.vec_f32(cout * cin * k * k, -0.5, 0.5);
        let bias = r.vec_f32(cout, -0.5, 0.5);
        let out = poisoned(&[b, cout, h, w]);
        let tw = Tensor::from_f32_as_f16(ctx, "w", &[cout, cin, k, k], &wt).unwrap();
        conv::conv2d_into(ctx, &upload("x", &[b, cin, h, w], &x), &tw, &upload("b", &[cout], &bias), &ConvOpts { relu }, &out).unwrap();
        let want = cref::conv2d(&x, b, cin, h, w, &round_f16(&wt), &bias, cout, k, relu);
        assert_close(&format!("conv2d f16 {k}x{k} b{b} {cin}->{cout} {h}x{w}"), &out.to_f32(ctx).unwrap(), &want, CONV_BOUND);
    }
    for &(b, c, h, w) in &[(2usize, 7usize, 11usize, 9usize), (1, 3, 37, 29)] {
        let k = 5;
        let x = r.vec_f32(b * c * h * w, -1.0, 1.0);
        let wt = r.vec_f32(c * k * k, -0.5, 0.5);
        let bias = r.vec_f32(c, -0.5, 0.5);
        let out = poisoned(&[b, c, h, w]);
        let tw = Tensor::from_f32_as_f16(ctx, "w", &[c, 1, k, k], &wt).unwrap();
        conv::depthwise_conv2d_into(ctx, &upload("x", &[b, c, h, w], &x), &tw, &upload("b", &[c], &bias), &ConvOpts { relu: true }, &out).unwrap();
        let want = cref::depthwise_conv2d(&x, b, c, h, w, &round_f16(&wt), &bias, k, true);
        assert_close(&format!("depthwise f16 5x5 b{b} c{c} {h}x{w}"), &out.to_f32(ctx).unwrap(), &want, CONV_BOUND);
    }
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// Row bands (a forced small binding limit): bit-identical to the unsplit kernel, which itself
/// matches the CPU reference. `limit` is chosen per case so that the whole batch fits one band
/// of a few rows, or only one image does (then bands run image by image).
#[test]
fn banded_convs_equal_unsplit() {
    let ctx = ctx();
    let mut r = rng("roma_conv_bands");
    // (b, cin, cout, h, w, k, f16 weights, limit in bytes)
    let cases = [
        (2usize, 3usize, 10usize, 23usize, 13usize, 3usize, false, 2 * 10 * 4 * 13 * 4u64), // 4-row bands of both images
        (2, 6, 5, 19, 11, 3, true, 6 * 5 * 11 * 4),                                         // one image per band, 3-row bands
        (1, 4, 9, 17, 7, 1, false, 9 * 3 * 7 * 4),                                          // 1x1: 3-row bands, no halo
    ];
    for &(b, cin, cout, h, w, k, f16, limit) in &cases {
        let x = r.vec_f32(b * cin * h * w, -1.0, 1.0);
        let wt = r.vec_f32(cout * cin * k * k, -0.5, 0.5);
        let bias = r.vec_f32(cout, -0.5, 0.5);
        let tx = upload("x", &[b, cin, h, w], &x);
        assert!(tx.buffer().size() > limit, "case does not split");
        let tw = if f16 { Tensor::from_f32_as_f16(ctx, "w", &[cout, cin, k, k], &wt).unwrap() } else { upload("w", &[cout, cin, k, k], &wt) };
        let tb = upload("b", &[cout], &bias);
        let whole = poisoned(&[b, cout, h, w]);
        conv::conv2d_into(ctx, &tx, &tw, &tb, &ConvOpts { relu: true }, &whole).unwrap();
        let banded = poisoned(&[b, cout, h, w]);
        conv::conv2d_into_with(ctx, &tx, &tw, &tb, &ConvOpts { relu: true }, &banded, &ConvTuning { max_binding_bytes: Some(limit) }).unwrap();
        let (got, want) = (banded.to_f32(ctx).unwrap(), whole.to_f32(ctx).unwrap());
        let wref = if f16 { round_f16(&wt) } else { wt.clone() };
        assert_close(
            &format!("conv2d {k}x{k} unsplit b{b} {cin}->{cout} {h}x{w}"),
            &want,
            &cref::conv2d(&x, b, cin, h, w, &wref, &bias, cout, k, true),
            CONV_BOUND,
        );
        assert_eq!(bits(&got), bits(&want), "conv2d {k}x{k} b{b} {cin}->{cout} {h}x{w}: row bands under {limit} B differ from unsplit");
    }
    // Depthwise 5×5 (halo 2), both images per band.
    let (b, c, h, w, k) = (2usize, 3usize, 21usize, 10usize, 5usize);
    let x = r.vec_f32(b * c * h * w, -1.0, 1.0);
    let wt = r.vec_f32(c * k * k, -0.5, 0.5);
    let bias = r.vec_f32(c, -0.5, 0.5);
    let (tx, tw, tb) = (upload("x", &[b, c, h, w], &x), upload("w", &[c, 1, k, k], &wt), upload("b", &[c], &bias));
    let whole = poisoned(&[b, c, h, w]);
    conv::depthwise_conv2d_into(ctx, &tx, &tw, &tb, &ConvOpts { relu: false }, &whole).unwrap();
    let banded = poisoned(&[b, c, h, w]);
    let limit = (b * c * 8 * w * 4) as u64; // 4 output rows + 4 halo rows
    conv::depthwise_conv2d_into_with(ctx, &tx, &tw, &tb, &ConvOpts { relu: false }, &banded, &ConvTuning { max_binding_bytes: Some(limit) }).unwrap();
    assert_eq!(bits(&banded.to_f32(ctx).unwrap()), bits(&whole.to_f32(ctx).unwrap()), "depthwise: row bands differ from unsplit");
    // Max-pool with an odd height (the dropped last row must stay dropped).
    let (b, c, h, w) = (2usize, 4usize, 27usize, 12usize);
    let x = r.vec_f32(b * c * h * w, -3.0, 3.0);
    let tx = upload("x", &[b, c, h, w], &x);
    let banded = poisoned(&[b, c, h / 2, w / 2]);
    let limit = 700; // one image, one output row (two input rows, 384 B) per band
    conv::max_pool2x2_into_with(ctx, &tx, &banded, &ConvTuning { max_binding_bytes: Some(limit) }).unwrap();
    assert_close("maxpool2x2 banded", &banded.to_f32(ctx).unwrap(), &cref::max_pool2x2(&x, b * c, h, w), 0.0);
}

#[test]
fn band_that_cannot_fit_names_the_limit() {
    let ctx = ctx();
    let x = upload("x", &[1, 4, 9, 9], &[0.0; 324]);
    let w = upload("w", &[2, 4, 3, 3], &[0.0; 72]);
    let b = upload("b", &[2], &[0.0; 2]);
    let out = poisoned(&[1, 2, 9, 9]);
    // One output row needs 3 input rows of 4 channels (432 B); allow 256 B.
    let e = conv::conv2d_into_with(ctx, &x, &w, &b, &ConvOpts::default(), &out, &ConvTuning { max_binding_bytes: Some(256) }).unwrap_err().to_string();
    assert!(e.contains("conv::conv2d") && e.contains("max_storage_buffer_binding_size"), "{e}");
}
