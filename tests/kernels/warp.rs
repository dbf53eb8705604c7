//! Parity of the affine resample kernel (`warp.wgsl`) with its CPU reference: random images,
//! random rotation + scale + crop offsets that send part of the output outside the source (zero
//! fill), sizes that are not multiples of the 16×16 workgroup, outputs poisoned first.

use scc_loc::cpu;
use scc_loc::gpu::{warp, DType, Tensor};

use crate::common::{assert_close, ctx, rng, POISON};

fn random_affine(r: &mut scc_loc::util::rng::Rng, in_w: usize, in_h: usize, out_w: usize, out_h: usize, scale: (f64, f64)) -> [[f32; 3]; 2] {
    let th = r.uniform(-std::f64::consts::PI, std::f64::consts::PI);
    let s = r.uniform(scale.0, scale.1);
    let (c, sn) = (th.cos() * s, th.sin() * s);
    // Centre of the output goes near (but not exactly at) the centre of the source.
    let (mx, my) = (in_w as f64 / 2.0 + r.uniform(-10.0, 10.0), in_h as f64 / 2.0 + r.uniform(-10.0, 10.0));
    let (ox, oy) = (out_w as f64 / 2.0, out_h as f64 / 2.0);
    [[c as f32, -sn as f32, (mx - (c * ox - sn * oy)) as f32], [sn as f32, c as f32, (my - (sn * ox + c * oy)) as f32]]
}

#[test]
fn warp_f32_matches_cpu() {
    let ctx = ctx();
    let mut r = rng("warp_f32");
    for &(in_w, in_h, ch, out_w, out_h) in &[(97usize, 61usize, 3usize, 83usize, 77usize), (45, 130, 1, 150, 37), (33, 29, 5, 40, 41)] {
        let src = r.vec_f32(ch * in_w * in_h, 0.0, 1.0);
        // Source pixels per output pixel: large enough that the output's footprint (at any
        // rotation at least min(out) × s across, centred within ±10 px) overhangs the source,
        // so part of the output is always zero-filled.
        let s_lo = (in_w.max(in_h) as f64 + 2.0 * 10.0 + 2.0) / out_w.min(out_h) as f64;
        let m = random_affine(&mut r, in_w, in_h, out_w, out_h, (s_lo.max(0.6), s_lo.max(0.6) + 1.1));
        let t = Tensor::from_f32(ctx, "src", &[ch, in_h, in_w], &src).unwrap();
        let out = Tensor::empty(ctx, "out", &[ch, out_h, out_w], DType::F32).unwrap();
        out.fill_u32(ctx, POISON);
        warp::warp_f32_into(ctx, &t, &m, &out).unwrap();
        let got = out.to_f32(ctx).unwrap();
        let want = cpu::warp::warp_f32(&src, in_w, in_h, ch, &m, out_w, out_h);
        // Values in [0, 1] with neighbour differences up to 1 per pixel: the output moves by at
        // most (position error) × 1. Source coordinates reach ~200 px, where one f32 ulp is
        // 1.5e-5 px, and the device may fuse the multiply-adds of the affine map differently
        // (a couple of ulps): bound 5e-5.
        assert_close("warp_f32", &got, &want, 5e-5);
        // Some output must be zero-filled and some not, or the test would not cover both.
        assert!(want.contains(&0.0) && want.iter().any(|&v| v > 0.0));
    }
}

#[test]
fn warp_rgba8_matches_cpu() {
    let ctx = ctx();
    let mut r = rng("warp_rgba8");
    let (in_w, in_h, out_w, out_h) = (131usize, 87usize, 150usize, 101usize);
    let src: Vec<u32> = (0..in_w * in_h).map(|_| r.next_u64() as u32).collect();
    let m = random_affine(&mut r, in_w, in_h, out_w, out_h, (0.6, 1.7));
    let t = Tensor::from_u32(ctx, "src", &[in_h, in_w], &src).unwrap();
    let out = Tensor::empty(ctx, "out", &[out_h, out_w], DType::U32).unwrap();
    // 0x7fc00000 decodes to bytes (0, 0, 192, 127): an unwritten word would differ by > 1 LSB
    // from almost any resampled word, so the bound below catches it.
    out.fill_u32(ctx, POISON);
    warp::warp_rgba8_into(ctx, &t, &m, &out).unwrap();
    let got = out.to_u32(ctx).unwrap();
    let want = cpu::warp::warp_rgba8(&src, in_w, in_h, &m, out_w, out_h);
    // Bound: 1 LSB per byte (rounding half up can flip on a 1-ulp difference of the sum).
    let mut worst = 0i32;
    let mut off_by_one = 0usize;
    for (g, w) in got.iter().zip(&want) {
        for b in 0..4 {
            let d = (((g >> (8 * b)) & 0xff) as i32 - ((w >> (8 * b)) & 0xff) as i32).abs();
            worst = worst.max(d);
            off_by_one += (d == 1) as usize;
        }
    }
    eprintln!("warp_rgba8: max byte difference {worst} (bound 1), {off_by_one} bytes off by one of {}", 4 * want.len());
    assert!(worst <= 1, "warp_rgba8: byte difference {worst} > 1");
    assert!(off_by_one * 1000 <= 4 * want.len(), "warp_rgba8: too many rounding flips ({off_by_one})");
    assert!(want.contains(&0) && want.iter().any(|&v| v != 0));
}

#[test]
fn warp_identity_is_exact_and_shape_errors_are_named() {
    let ctx = ctx();
    let mut r = rng("warp_identity");
    let (w, h) = (37usize, 19usize);
    let src = r.vec_f32(2 * w * h, -3.0, 3.0);
    let t = Tensor::from_f32(ctx, "src", &[2, h, w], &src).unwrap();
    let id = [[1.0f32, 0.0, 0.0], [0.0, 1.0, 0.0]];
    let got = warp::warp_f32(ctx, &t, &id, w, h).unwrap().to_f32(ctx).unwrap();
    assert_eq!(got, src, "identity warp must reproduce the source exactly");
    let flat = Tensor::from_f32(ctx, "flat", &[w * h], &src[..w * h]).unwrap();
    let e = warp::warp_f32(ctx, &flat, &id, w, h).unwrap_err().to_string();
    assert!(e.contains("[channels, h, w]"), "{e}");
}

#[test]
fn warp_f32_projective_matches_cpu() {
    // Random homographies whose horizon (m2·q = 0) crosses the output, so part of it lies
    // behind the source plane (zero), part samples outside the source (zero) and part inside.
    let ctx = ctx();
    let mut r = rng("warp_f32_projective");
    for &(in_w, in_h, ch, out_w, out_h) in &[(97usize, 61usize, 2usize, 83usize, 77usize), (64, 120, 1, 130, 45)] {
        let src = r.vec_f32(ch * in_w * in_h, 0.0, 1.0);
        let a = random_affine(&mut r, in_w, in_h, out_w, out_h, (0.8, 1.6));
        // Third row: zero at a random output row above the middle (the horizon), positive below
        // it and 1 at the centre, so the centre samples the source where the affine part puts it
        // (inside) and rows towards the horizon magnify out of it.
        let v0 = out_h as f64 * r.uniform(0.15, 0.35);
        let tilt = 1.0 / (out_h as f64 / 2.0 - v0);
        let m20 = r.uniform(-0.2, 0.2) * tilt * (out_h as f64 / out_w as f64);
        let m = [a[0], a[1], [m20 as f32, tilt as f32, (1.0 - tilt * out_h as f64 / 2.0 - m20 * out_w as f64 / 2.0) as f32]];
        let t = Tensor::from_f32(ctx, "src", &[ch, in_h, in_w], &src).unwrap();
        let out = Tensor::empty(ctx, "out", &[ch, out_h, out_w], DType::F32).unwrap();
        out.fill_u32(ctx, POISON);
        warp::warp_f32_projective_into(ctx, &t, &m, &out).unwrap();
        let got = out.to_f32(ctx).unwrap();
        let want = cpu::warp::warp_f32_projective(&src, in_w, in_h, ch, &m, out_w, out_h);
        // Near the horizon the division magnifies rounding: a position error of δ/w² for a
        // numerator rounding δ. Compare where the source position is within 4× the source size
        // (w not tiny) tightly, and require equality of the zero pattern elsewhere.
        let mut tight = Vec::new();
        let mut tw = Vec::new();
        for oy in 0..out_h {
            let wq = m[2][1] * (oy as f32 + 0.5) + m[2][2];
            for ox in 0..out_w {
                let wq = wq + m[2][0] * (ox as f32 + 0.5);
                for c in 0..ch {
                    let i = c * out_w * out_h + oy * out_w + ox;
                    if wq > 0.2 {
                        tight.push(got[i]);
                        tw.push(want[i]);
                    } else if wq <= 0.0 {
                        assert_eq!(got[i], 0.0, "behind the plane at ({ox}, {oy}) must read zero");
                    }
                }
            }
        }
        assert_close("warp_f32_projective", &tight, &tw, 2e-4);
        assert!(want.contains(&0.0) && want.iter().any(|&v| v > 0.0));
        assert!(tight.len() > out_w * out_h / 4, "too little of the output compared: {}", tight.len());
    }
}
