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
