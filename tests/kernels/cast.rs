//! Parity of `cast.wgsl` (packed f16 widened to f32) with the CPU reference: exact, on fresh
//! random values spanning normal and subnormal f16, odd element counts (a padded last word),
//! outputs poisoned.

use scc_loc::cpu::cast as cref;
use scc_loc::gpu::{cast, DType, Tensor};

use crate::common::{assert_close, ctx, rng, POISON};

#[test]
fn f16_to_f32_matches_cpu() {
    let ctx = ctx();
    let mut r = rng("cast_f16_to_f32");
    for &n in &[1usize, 2, 257, 1031] {
        // Magnitudes from f16 subnormals (< 6.1e-5) up to near the f16 maximum.
        let v: Vec<f32> = (0..n).map(|_| r.uniform_f32(-1.0, 1.0) * 10f32.powf(r.uniform_f32(-7.0, 4.5))).collect();
        let mut h: Vec<half::f16> = v.iter().map(|&x| half::f16::from_f32(x)).collect();
        if n % 2 == 1 {
            h.push(half::f16::ZERO);
        }
        let words: Vec<u32> = h.chunks_exact(2).map(|p| p[0].to_bits() as u32 | ((p[1].to_bits() as u32) << 16)).collect();
        let src = Tensor::from_f32_as_f16(ctx, "src", &[n], &v).unwrap();
        let out = Tensor::empty(ctx, "out", &[n], DType::F32).unwrap();
        out.fill_u32(ctx, POISON);
        cast::f16_to_f32_into(ctx, &src, &out).unwrap();
        let want = cref::f16_to_f32(&words, n);
        if n > 100 {
            assert!(want.iter().any(|&x| x != 0.0 && x.abs() < 6.1e-5), "no subnormal exercised (n = {n})");
        }
        // Widening is exact.
        assert_close(&format!("f16_to_f32 n={n}"), &out.to_f32(ctx).unwrap(), &want, 0.0);
    }
}

#[test]
fn to_f32_keeps_f32_and_rejects_bad_shapes() {
    let ctx = ctx();
    let t = Tensor::from_f32(ctx, "t", &[3], &[1.0, 2.0, 3.0]).unwrap();
    assert_eq!(cast::to_f32(ctx, &t).unwrap().to_f32(ctx).unwrap(), vec![1.0, 2.0, 3.0]);
    let h = Tensor::from_f32_as_f16(ctx, "h", &[2, 3], &[0.5, -1.0, 2.0, 3.0, 4.0, 5.0]).unwrap();
    let w = cast::to_f32(ctx, &h).unwrap();
    assert_eq!((w.shape(), w.dtype()), (&[2usize, 3][..], DType::F32));
    let out = Tensor::empty(ctx, "out", &[5], DType::F32).unwrap();
    let e = cast::f16_to_f32_into(ctx, &h, &out).unwrap_err().to_string();
    assert!(e.contains("same element count"), "{e}");
}

/// Random values spanning f16 subnormals up to ~3e4 (inside the f16 range).
fn spread(r: &mut scc_loc::util::rng::Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| r.uniform_f32(-1.0, 1.0) * 10f32.powf(r.uniform_f32(-7.0, 4.5))).collect()
}

#[test]
fn rows_f32_widens_and_copies_row_bands() {
    let ctx = ctx();
    let mut r = rng("cast_rows_f32");
    // Odd W and H: the f16 band starts inside a word.
    let (b, c, h, w) = (2usize, 3usize, 7usize, 5usize);
    let v = spread(&mut r, b * c * h * w);
    let want = |vals: &[f32], r0: usize, r1: usize| -> Vec<f32> {
        let mut o = Vec::new();
        for q in 0..b * c {
            o.extend_from_slice(&vals[q * h * w + r0 * w..q * h * w + r1 * w]);
        }
        o
    };
    let t32 = Tensor::from_f32(ctx, "x", &[b, c, h, w], &v).unwrap();
    let t16 = Tensor::from_f32_as_f16(ctx, "x", &[b, c, h, w], &v).unwrap();
    let h16 = cref::f16_to_f32(&cref::f32_to_f16(&v), v.len());
    for (r0, r1) in [(0, h), (1, 4), (3, 7), (6, 7)] {
        let got = cast::rows_f32(ctx, &t32, r0, r1).unwrap();
        assert_eq!(got.shape(), &[b, c, r1 - r0, w]);
        assert_close(&format!("rows_f32 f32 rows {r0}..{r1}"), &got.to_f32(ctx).unwrap(), &want(&v, r0, r1), 0.0);
        let got = cast::rows_f32(ctx, &t16, r0, r1).unwrap();
        assert_close(&format!("rows_f32 f16 rows {r0}..{r1}"), &got.to_f32(ctx).unwrap(), &want(&h16, r0, r1), 0.0);
    }
    assert!(cast::rows_f32(ctx, &t32, 3, 3).is_err());
    assert!(cast::rows_f32(ctx, &t16, 2, 8).is_err());
}

#[test]
fn narrow_rows_into_matches_cpu_and_keeps_other_rows() {
    let ctx = ctx();
    let mut r = rng("cast_narrow_rows");
    let (b, c, h, w) = (2usize, 3usize, 7usize, 6usize);
    // Source band of 5 rows; rows 1..4 of it go to rows 2..5 of dst.
    let hs = 5;
    let src_v = spread(&mut r, b * c * hs * w);
    let dst_v = spread(&mut r, b * c * h * w);
    let src = Tensor::from_f32(ctx, "src", &[b, c, hs, w], &src_v).unwrap();
    let dst = Tensor::from_f32_as_f16(ctx, "dst", &[b, c, h, w], &dst_v).unwrap();
    cast::narrow_rows_into(ctx, &src, 1, 4, &dst, 2).unwrap();
    let mut want = dst_v.clone();
    for q in 0..b * c {
        want[q * h * w + 2 * w..q * h * w + 5 * w].copy_from_slice(&src_v[q * hs * w + w..q * hs * w + 4 * w]);
    }
    let want = cref::f16_to_f32(&cref::f32_to_f16(&want), want.len());
    // One of the two nearest f16 values (WGSL); round to nearest even is exact here, and a
    // neighbour differs by at most 2^-10 relative.
    let got = dst.to_f32(ctx).unwrap();
    let exact = got.iter().zip(&want).filter(|(g, w)| g.to_bits() == w.to_bits()).count();
    eprintln!("narrow_rows_into: {exact} / {} equal to round-to-nearest-even", got.len());
    assert_close("narrow_rows_into", &got, &want, 1.0 / 1024.0);
    // Whole tensor, poisoned output, an odd source width is refused.
    let x = Tensor::from_f32(ctx, "x", &[1, 2, 3, 4], &src_v[..24]).unwrap();
    let out = Tensor::empty(ctx, "out", &[1, 2, 3, 4], DType::F16).unwrap();
    out.fill_u32(ctx, POISON);
    cast::narrow_rows_into(ctx, &x, 0, 3, &out, 0).unwrap();
    assert_close("narrow whole", &out.to_f32(ctx).unwrap(), &cref::f16_to_f32(&cref::f32_to_f16(&src_v[..24]), 24), 1.0 / 1024.0);
    let out = cast::to_f16(ctx, &x).unwrap();
    assert_close("to_f16", &out.to_f32(ctx).unwrap(), &cref::f16_to_f32(&cref::f32_to_f16(&src_v[..24]), 24), 1.0 / 1024.0);
    let odd = Tensor::from_f32(ctx, "odd", &[1, 1, 3, 3], &src_v[..9]).unwrap();
    let e = cast::to_f16(ctx, &odd).unwrap_err().to_string();
    assert!(e.contains("whole words"), "{e}");
}
