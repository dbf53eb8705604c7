use scc_loc::cpu::structural as cref;
use scc_loc::gpu::{structural, DType, Tensor};

use crate::common::{assert_close, ctx, rng, POISON};

fn poisoned(shape: &[usize]) -> Tensor {
    let t = Tensor::empty(ctx(), "out", shape, DType::F32).unwrap();
    t.fill_u32(ctx(), POISON);
    t
}

#[test]
fn cfog_chain_matches_cpu() {
    let ctx = ctx();
    let mut r = rng("structural");
    // Odd sizes: not multiples of the workgroup or the pool factor.
    let (w, h, bins) = (67usize, 45usize, 9usize);
    let img = r.vec_f32(w * h, 0.0, 1.0);
    let ti = Tensor::from_f32(ctx, "img", &[h, w], &img).unwrap();

    let g = poisoned(&[bins, h, w]);
    structural::gradient_bins_into(ctx, &ti, &g).unwrap();
    let gw = cref::gradient_bins(&img, w, h, bins);
    let gb = g.to_f32(ctx).unwrap();
    assert_close("gradient_bins", &gb, &gw, 1e-5);
    // Fused with the pooling: the bits of pool(gradient_bins) on the GPU, and the CPU chain.
    for (s, nb) in [(2usize, bins), (3, 6)] {
        let gs = if nb == bins { g.clone() } else { structural::gradient_bins(ctx, &ti, nb).unwrap() };
        let fused = structural::gradient_bins_pooled(ctx, &ti, nb, s).unwrap().to_f32(ctx).unwrap();
        let two = structural::pool(ctx, &gs, s).unwrap().to_f32(ctx).unwrap();
        assert_eq!(
            fused.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            two.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            "gradient_bins_pooled s={s} bins={nb}"
        );
        assert_close("gradient_bins_pooled", &fused, &cref::pool(&cref::gradient_bins(&img, w, h, nb), nb, h, w, s), 1e-5);
    }
    assert!(structural::gradient_bins_pooled(ctx, &ti, structural::MAX_POOLED_BINS + 1, 2).is_err());

    let sigma = 1.7;
    let b = poisoned(&[bins, h, w]);
    structural::blur_into(ctx, &g, sigma, &b).unwrap();
    let bw = cref::blur(&gw, bins, h, w, &cref::gaussian_weights(sigma));
    assert_close("blur", &b.to_f32(ctx).unwrap(), &bw, 1e-5);

    for smooth in [false, true] {
        let o = poisoned(&[bins, h, w]);
        structural::orient_norm_into(ctx, &b, smooth, 0.02, &o).unwrap();
        assert_close("orient_norm", &o.to_f32(ctx).unwrap(), &cref::orient_norm(&bw, bins, h, w, smooth, 0.02), 1e-5);
    }

    let full = structural::cfog(ctx, &ti, bins, sigma, true, 0.02).unwrap().to_f32(ctx).unwrap();
    assert_close("cfog", &full, &cref::cfog(&img, w, h, bins, sigma, true, 0.02), 1e-5);

    // Fused with the pooling (blur runs, orient_norm + pool in one pass): pool(cfog)'s values.
    for (s, smooth, sg) in [(8usize, true, 2.0f32), (3, false, sigma)] {
        let fused = structural::cfog_pooled(ctx, &ti, bins, sg, smooth, 0.02, s).unwrap().to_f32(ctx).unwrap();
        let two = structural::pool(ctx, &structural::cfog(ctx, &ti, bins, sg, smooth, 0.02).unwrap(), s).unwrap().to_f32(ctx).unwrap();
        assert_close(&format!("cfog_pooled s={s} vs pool(cfog)"), &fused, &two, 1e-6);
        assert_close(&format!("cfog_pooled s={s} vs cpu"), &fused, &cref::pool(&cref::cfog(&img, w, h, bins, sg, smooth, 0.02), bins, h, w, s), 1e-5);
        let same = fused.iter().zip(&two).filter(|(a, b)| a.to_bits() == b.to_bits()).count();
        eprintln!("cfog_pooled s={s}: {same} of {} values bit-identical to pool(cfog)", fused.len());
    }
    // At a base stride: the channels pooled before the blur (the retrieval descriptor).
    for (base, s, smooth, sg) in [(2usize, 8usize, true, 2.0f32), (2, 2, false, sigma), (3, 6, true, 2.5)] {
        let got = structural::cfog_pooled_base(ctx, &ti, bins, sg, smooth, 0.02, base, s).unwrap().to_f32(ctx).unwrap();
        let want = cref::cfog_pooled_base(&img, w, h, bins, sg, smooth, 0.02, base, s);
        assert_eq!(got.len(), bins * (h / s) * (w / s), "cfog_pooled_base base={base} s={s} shape");
        assert_close(&format!("cfog_pooled_base base={base} s={s} vs cpu"), &got, &want, 1e-5);
    }
    assert!(structural::cfog_pooled_base(ctx, &ti, bins, sigma, true, 0.02, 2, 7).is_err(), "s not a multiple of the base");
    assert!(structural::cfog_pooled(ctx, &ti, bins, sigma, true, 0.02, 100).is_err());
    assert!(structural::cfog_pooled(ctx, &ti, bins, 0.0, true, 0.02, 2).is_err());
}

/// The four-column passes (`structural_vec4.wgsl`) on rows padded to whole vec4s: widths at the
/// base stride of 1, 2, 3 and 4 mod 4 (one to three padding columns or none), one vec4 per row,
/// radii 1 to 4, and a radius past the vec4 window (the scalar passes).
#[test]
fn cfog_pooled_base_matches_cpu_on_padded_rows() {
    let ctx = ctx();
    let mut r = rng("structural vec4");
    let bins = 9;
    for (w, h, base, s, sigma) in [
        (6usize, 20usize, 2usize, 2usize, 2.0f32),
        (18, 11, 2, 2, 0.6),
        (30, 14, 2, 2, 1.2),
        (25, 30, 2, 4, 2.0),
        (64, 17, 2, 8, 2.6),
        (80, 21, 2, 2, 7.0),
        (47, 33, 3, 3, 3.5),
    ] {
        let img = r.vec_f32(w * h, 0.0, 1.0);
        let ti = Tensor::from_f32(ctx, "img", &[h, w], &img).unwrap();
        for smooth in [false, true] {
            let got = structural::cfog_pooled_base(ctx, &ti, bins, sigma, smooth, 0.05, base, s).unwrap().to_f32(ctx).unwrap();
            let want = cref::cfog_pooled_base(&img, w, h, bins, sigma, smooth, 0.05, base, s);
            assert_eq!(got.len(), bins * (h / s) * (w / s), "{w}x{h} base {base} s {s}: shape");
            assert_close(&format!("cfog_pooled_base {w}x{h} base {base} s {s} sigma {sigma} smooth {smooth}"), &got, &want, 1e-5);
        }
    }
    // Several σ over one gradient pass: each the single-σ chain's values (the four-column passes
    // for [0.6, 2.0], the scalar ones for [2.0, 7.0]).
    let (w, h) = (30usize, 22usize);
    let img = r.vec_f32(w * h, 0.0, 1.0);
    let ti = Tensor::from_f32(ctx, "img", &[h, w], &img).unwrap();
    for sigmas in [[0.6f32, 2.0], [2.0, 7.0]] {
        let outs = structural::cfog_scales_pooled_base(ctx, &ti, bins, &sigmas, true, 0.05, 2, 2).unwrap();
        assert_eq!(outs.len(), 2);
        for (o, &sg) in outs.iter().zip(&sigmas) {
            let want = cref::cfog_pooled_base(&img, w, h, bins, sg, true, 0.05, 2, 2);
            assert_close(&format!("cfog_scales_pooled_base {sigmas:?} sigma {sg} vs cpu"), &o.to_f32(ctx).unwrap(), &want, 1e-5);
        }
    }
    assert!(structural::cfog_scales_pooled_base(ctx, &ti, bins, &[], true, 0.05, 2, 2).is_err(), "no sigma");
    assert!(structural::cfog_scales_pooled_base(ctx, &ti, bins, &[2.0, f32::NAN], true, 0.05, 2, 2).is_err(), "NaN sigma");
}

#[test]
fn pool_stack_l2norm_match_cpu() {
    let ctx = ctx();
    let mut r = rng("structural pool");
    let (c, h, w) = (5usize, 29usize, 38usize);
    let x = r.vec_f32(c * h * w, -1.0, 1.0);
    let tx = Tensor::from_f32(ctx, "x", &[c, h, w], &x).unwrap();
    let s = 3;
    let o = poisoned(&[c, h / s, w / s]);
    structural::pool_into(ctx, &tx, s, &o).unwrap();
    assert_close("pool", &o.to_f32(ctx).unwrap(), &cref::pool(&x, c, h, w, s), 1e-5);

    let (rad, dil) = (1, 2);
    let o = poisoned(&[c * 9, h, w]);
    structural::stack_into(ctx, &tx, rad, dil, &o).unwrap();
    assert_close("stack", &o.to_f32(ctx).unwrap(), &cref::stack(&x, c, h, w, rad, dil), 0.0);

    for zm in [false, true] {
        let o = poisoned(&[c, h, w]);
        structural::l2norm_into(ctx, &tx, zm, 0.01, &o).unwrap();
        assert_close("l2norm", &o.to_f32(ctx).unwrap(), &cref::l2norm(&x, c, h, w, zm, 0.01), 1e-5);
    }
}

#[test]
fn warp_matches_cpu() {
    let ctx = ctx();
    let mut r = rng("structural warp");
    let (sw, sh) = (53usize, 41usize);
    let img = r.vec_f32(sw * sh, 0.0, 1.0);
    let ti = Tensor::from_f32(ctx, "img", &[sh, sw], &img).unwrap();
    let ang = r.uniform_f32(-0.5, 0.5);
    let sc = r.uniform_f32(0.8, 1.25);
    // A rotation-scale with a mild perspective row.
    let hm = [sc * ang.cos(), -sc * ang.sin(), 7.3, sc * ang.sin(), sc * ang.cos(), -3.1, r.uniform_f32(-2e-3, 2e-3), r.uniform_f32(-2e-3, 2e-3), 1.0];
    let (ow, oh) = (47usize, 39usize);
    let o = poisoned(&[2, oh, ow]);
    structural::warp_into(ctx, &ti, &hm, &o).unwrap();
    let (v, m) = cref::warp(&img, sw, sh, &hm, ow, oh);
    let want: Vec<f32> = v.into_iter().chain(m).collect();
    // Division by w: the source position differs in the last bits; 1e-4 on [0, 1] values.
    assert_close("warp", &o.to_f32(ctx).unwrap(), &want, 1e-4);
}

#[test]
fn wrong_shapes_are_errors() {
    let ctx = ctx();
    let x = Tensor::from_f32(ctx, "x", &[2, 3, 4], &[0.0; 24]).unwrap();
    let e = structural::gradient_bins(ctx, &x, 9).unwrap_err().to_string();
    assert!(e.contains("gray image"), "{e}");
    let e = structural::pool(ctx, &x, 5).unwrap_err().to_string();
    assert!(e.contains("factor 5"), "{e}");
}
