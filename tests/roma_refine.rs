//! Parity of RoMa's decoder apart from the global matcher (src/matching/roma/{refiner,decoder}.rs)
//! with the reference: tests/fixtures/roma_refine.safetensors is romatch's `Decoder` (RoMa_minima
//! matcher.py) at reduced widths with random weights and random BatchNorm statistics, folded by
//! convert_roma.py (weights-tools/make_roma_refine_fixture.py), run on a coarse case (scales 16
//! to 1) and a fine case (upsample from the coarse stride-1 output, scale_factor ≠ 1), with
//! every scale's flow and certainty.

#[path = "common/mod.rs"]
mod common;

use std::sync::Mutex;

use scc_loc::gpu::resample::bilinear;
use scc_loc::gpu::{GpuContext, GpuResult, Tensor};
use scc_loc::matching::roma::decoder::{Decoder, DecoderInit, DecoderOptions, COARSE_SCALES, FINE_SCALES};
use scc_loc::matching::roma::weights::{self, WeightError};
use scc_loc::matching::roma::{GlobalMatcher, Pyramid};

use common::{assert_close, ctx, rel_err};

const FIXTURE: &[u8] = include_bytes!("fixtures/roma_refine.safetensors");

/// Projected stride-16 features: one 1×1 conv over 12 channels in f32 after BatchNorm folding
/// in float64; measured 1.8e-7.
const PROJ_BOUND: f32 = 1e-6;
/// Flow and certainty at each scale: three-block refiners (depthwise 5×5 + 1×1 over ≤ 71
/// channels) chained over the scales, bilinear sampling / local correlation of the chained
/// flows, f32 throughout with other summation orders than PyTorch's CPU convs, so errors may
/// grow scale by scale. Measured on lavapipe (1×1 convs through matmul_sg): at most 3.1e-7
/// (flow) and 1.2e-6 (certainty, stride 2) over both passes; the bound leaves ~4× for other
/// adapters' FMA contraction and the direct-conv path.
const FLOW_BOUND: f32 = 5e-6;
const CERTAINTY_BOUND: f32 = 5e-6;
/// Each refiner alone on the reference's inputs (its Δ in units of 1/4 stride-1 cell per
/// stride, |Δ| up to ~6): same chain as above without the carry-over between scales.
/// Measured on lavapipe: at most 1.3e-6 (stride 4, direct convs) / 1.0e-6 (matmul_sg).
const DELTA_BOUND: f32 = 5e-6;
/// A wrong displacement-embedding scale must show far above the bounds (the test can fail);
/// measured 5.9e-4 for the stride-1 flow of the fine pass.
const MUTATION_MIN: f32 = 20.0 * FLOW_BOUND;

fn tensor(ctx: &GpuContext, st: &safetensors::SafeTensors<'_>, name: &str) -> Tensor {
    let (shape, v) = weights::read_f32(st, name).unwrap_or_else(|e| panic!("{name}: {e}"));
    Tensor::from_f32(ctx, name, &shape, &v).unwrap()
}

fn pyramid(ctx: &GpuContext, st: &safetensors::SafeTensors<'_>, case: &str, image: &str, strides: &[usize]) -> Pyramid {
    let mut p = Pyramid::default();
    for &s in strides {
        p.levels.insert(s, tensor(ctx, st, &format!("{case}.{image}.{s}")));
    }
    p
}

/// Test double standing in for the global matcher (GP + transformer decoder +
/// cls_to_flow_refine, another stage with its own parity test): returns the reference's
/// recorded stride-16 flow and certainty, and keeps the projected features it was given so the
/// test can check them against the reference's.
struct RecordedGlobalMatch {
    flow: Tensor,
    certainty: Tensor,
    seen: Mutex<Option<(Vec<f32>, Vec<f32>)>>,
}

impl GlobalMatcher for RecordedGlobalMatch {
    fn global_match(&self, ctx: &GpuContext, f_a: &Tensor, f_b: &Tensor) -> GpuResult<(Tensor, Tensor)> {
        *self.seen.lock().unwrap() = Some((f_a.to_f32(ctx)?, f_b.to_f32(ctx)?));
        Ok((self.flow.clone(), self.certainty.clone()))
    }
}

fn check_scales(
    ctx: &GpuContext,
    st: &safetensors::SafeTensors<'_>,
    case: &str,
    out: &std::collections::BTreeMap<usize, scc_loc::matching::roma::decoder::ScaleOutput>,
    scales: &[usize],
) {
    assert_eq!(out.keys().copied().rev().collect::<Vec<_>>(), scales, "{case}: scales");
    for &s in scales {
        let (fs, want_f) = weights::read_f32(st, &format!("{case}.flow.{s}")).unwrap();
        let (cs, want_c) = weights::read_f32(st, &format!("{case}.certainty.{s}")).unwrap();
        assert_eq!(out[&s].flow.shape(), fs.as_slice(), "{case} stride {s} flow shape");
        assert_eq!(out[&s].certainty.shape(), cs.as_slice(), "{case} stride {s} certainty shape");
        assert_close(&format!("roma decoder {case} stride {s} flow"), &out[&s].flow.to_f32(ctx).unwrap(), &want_f, FLOW_BOUND);
        assert_close(&format!("roma decoder {case} stride {s} certainty"), &out[&s].certainty.to_f32(ctx).unwrap(), &want_c, CERTAINTY_BOUND);
    }
}

/// Every refiner on the reference's flow at its scale (the global matcher's at 16, else the
/// previous scale's reference flow resized as the decoder does), compared with the reference's
/// refiner output.
fn check_refiners(ctx: &GpuContext, st: &safetensors::SafeTensors<'_>, dec: &Decoder, case: &str, scales: &[usize], first_flow: &str, sf: f32) {
    let mut prev = first_flow.to_string();
    for &s in scales {
        let (a, b) = (tensor(ctx, st, &format!("{case}.a.{s}")), tensor(ctx, st, &format!("{case}.b.{s}")));
        let p = dec.projection(s).unwrap();
        let (fa, fb) = (p.forward(ctx, &a).unwrap(), p.forward(ctx, &b).unwrap());
        let (h, w) = (a.shape()[2], a.shape()[3]);
        let flow = tensor(ctx, st, &prev);
        let flow = if flow.shape()[2..] == [h, w] { flow } else { bilinear(ctx, &flow, h, w).unwrap() };
        let delta = dec.refiner(s).unwrap().forward(ctx, &fa, &fb, &flow, sf, u64::MAX).unwrap();
        let (ds, want) = weights::read_f32(st, &format!("{case}.delta.{s}")).unwrap();
        assert_eq!(delta.shape(), ds.as_slice(), "{case} stride {s} delta shape");
        assert_close(&format!("roma refiner {case} stride {s} delta"), &delta.to_f32(ctx).unwrap(), &want, DELTA_BOUND);
        prev = format!("{case}.flow.{s}");
    }
}

fn fine_scale_factor(st_bytes: &[u8]) -> f32 {
    let (_, meta) = safetensors::SafeTensors::read_metadata(st_bytes).unwrap();
    let m = meta.metadata().as_ref().expect("fixture metadata");
    m["fine.scale_factor"].parse::<f64>().unwrap() as f32
}

#[test]
fn roma_decoder_coarse_pass_matches_reference() {
    let ctx = ctx();
    let st = weights::parse(FIXTURE).unwrap();
    let dec = Decoder::load(ctx, &st).unwrap();
    let radii: Vec<_> = COARSE_SCALES.iter().map(|&s| dec.refiner(s).unwrap().local_corr_radius()).collect();
    assert_eq!(radii, [Some(2), Some(3), Some(2), None, None], "correlation radii inferred from the widths");
    assert!(COARSE_SCALES.iter().all(|&s| dec.refiner(s).unwrap().blocks() == 3), "block1 + 2 hidden blocks");
    let a = pyramid(ctx, &st, "coarse", "a", &COARSE_SCALES);
    let b = pyramid(ctx, &st, "coarse", "b", &COARSE_SCALES);
    let gm = RecordedGlobalMatch { flow: tensor(ctx, &st, "coarse.gm.flow"), certainty: tensor(ctx, &st, "coarse.gm.certainty"), seen: Mutex::new(None) };
    ctx.alloc().reset_peak();
    let before = ctx.alloc().live_bytes();
    let t0 = std::time::Instant::now();
    let out = dec.forward(ctx, &a, &b, DecoderInit::Global(&gm), 1.0).unwrap();
    let _ = out[&1].flow.to_f32(ctx).unwrap();
    eprintln!("coarse pass: {:.3} s, peak {} bytes above the {} live before", t0.elapsed().as_secs_f64(), ctx.alloc().peak_bytes() - before, before);
    let (pa, pb) = gm.seen.lock().unwrap().take().expect("the global matcher was not called");
    assert_close("roma decoder proj 16 (A)", &pa, &weights::read_f32(&st, "coarse.proj16.a").unwrap().1, PROJ_BOUND);
    assert_close("roma decoder proj 16 (B)", &pb, &weights::read_f32(&st, "coarse.proj16.b").unwrap().1, PROJ_BOUND);
    check_scales(ctx, &st, "coarse", &out, &COARSE_SCALES);
    check_refiners(ctx, &st, &dec, "coarse", &COARSE_SCALES, "coarse.gm.flow", 1.0);
}

#[test]
fn roma_decoder_fine_pass_matches_reference() {
    let ctx = ctx();
    let st = weights::parse(FIXTURE).unwrap();
    let sf = fine_scale_factor(FIXTURE);
    assert!((sf as f64 - (32.0f64 * 40.0 / (48.0 * 64.0)).sqrt()).abs() < 1e-6);
    let mut dec = Decoder::load(ctx, &st).unwrap();
    let a = pyramid(ctx, &st, "fine", "a", &FINE_SCALES);
    let b = pyramid(ctx, &st, "fine", "b", &FINE_SCALES);
    let (flow, certainty) = (tensor(ctx, &st, "coarse.flow.1"), tensor(ctx, &st, "coarse.certainty.1"));
    let t0 = std::time::Instant::now();
    let out = dec.forward(ctx, &a, &b, DecoderInit::Upsample { flow: &flow, certainty: &certainty }, sf).unwrap();
    let _ = out[&1].flow.to_f32(ctx).unwrap();
    eprintln!("fine pass: {:.3} s", t0.elapsed().as_secs_f64());
    check_scales(ctx, &st, "fine", &out, &FINE_SCALES);
    check_refiners(ctx, &st, &dec, "fine", &FINE_SCALES, "coarse.flow.1", sf);

    // The batch split the binding limit forces at full size: with a 1-byte limit every refiner
    // runs one item at a time, and must give the same result.
    dec.options = DecoderOptions { max_binding_bytes: Some(1), ..Default::default() };
    let split = dec.forward(ctx, &a, &b, DecoderInit::Upsample { flow: &flow, certainty: &certainty }, sf).unwrap();
    for &s in &FINE_SCALES {
        let e = rel_err(&split[&s].flow.to_f32(ctx).unwrap(), &out[&s].flow.to_f32(ctx).unwrap());
        let ec = rel_err(&split[&s].certainty.to_f32(ctx).unwrap(), &out[&s].certainty.to_f32(ctx).unwrap());
        assert!(e == 0.0 && ec == 0.0, "stride {s}: batch-split result differs ({e:.3e}, {ec:.3e})");
    }
    check_scales(ctx, &st, "fine", &split, &FINE_SCALES);

    // The scale factor reaches the result: the coarse pass's 1 instead of the fine pass's.
    dec.options = DecoderOptions::default();
    let wrong = dec.forward(ctx, &a, &b, DecoderInit::Upsample { flow: &flow, certainty: &certainty }, 1.0).unwrap();
    let e = rel_err(&wrong[&1].flow.to_f32(ctx).unwrap(), &weights::read_f32(&st, "fine.flow.1").unwrap().1);
    eprintln!("scale_factor 1 instead of {sf}: stride-1 flow off by {e:.3e}");
    assert!(e > MUTATION_MIN, "scale_factor 1 instead of {sf} changes the stride-1 flow by only {e:.3e}");

    // A coarse-pass pyramid without stride 16 is refused with the strides it has.
    let gm = RecordedGlobalMatch { flow: flow.clone(), certainty: certainty.clone(), seen: Mutex::new(None) };
    let err = dec.forward(ctx, &a, &b, DecoderInit::Global(&gm), 1.0).err().expect("missing stride 16 accepted");
    assert!(err.to_string().contains("stride 16"), "{err}");
}

fn without(st: &safetensors::SafeTensors<'_>, drop: &str) -> Vec<u8> {
    let kept: Vec<_> = st.tensors().into_iter().filter(|(n, _)| n != drop).collect();
    safetensors::serialize(kept, &None).unwrap()
}

#[test]
fn roma_decoder_bad_weights_are_named() {
    let ctx = ctx();
    let st = weights::parse(FIXTURE).unwrap();
    let bytes = without(&st, "decoder.conv_refiner.8.hidden_blocks.1.3.bias");
    match Decoder::load(ctx, &weights::parse(&bytes).unwrap()) {
        Err(WeightError::Missing { name }) => assert_eq!(name, "decoder.conv_refiner.8.hidden_blocks.1.3.bias"),
        Err(e) => panic!("unexpected error {e}"),
        Ok(_) => panic!("a missing bias was accepted"),
    }
    // Stride 8's displacement embedding (6 channels) at stride 16 (8): 49 − 16 − 6 = 27 is no
    // correlation window, so block1 is named with the width features + embedding would give.
    let emb8 = st.tensor("decoder.conv_refiner.8.disp_emb.weight").unwrap();
    let b8 = st.tensor("decoder.conv_refiner.8.disp_emb.bias").unwrap();
    let swapped: Vec<_> = st
        .tensors()
        .into_iter()
        .map(|(n, v)| match n.as_str() {
            "decoder.conv_refiner.16.disp_emb.weight" => (n, emb8.clone()),
            "decoder.conv_refiner.16.disp_emb.bias" => (n, b8.clone()),
            _ => (n, v),
        })
        .collect();
    let bytes = safetensors::serialize(swapped, &None).unwrap();
    match Decoder::load(ctx, &weights::parse(&bytes).unwrap()) {
        Err(WeightError::Shape { name, expected, found }) => {
            assert_eq!((name.as_str(), expected, found), ("decoder.conv_refiner.16.block1.0.weight", vec![22, 1, 5, 5], vec![49, 1, 5, 5]))
        }
        Err(e) => panic!("unexpected error {e}"),
        Ok(_) => panic!("a width mismatch was accepted"),
    }
}

/// `forward_symmetric` on `[A; B]` (B's side swapped after the projections) equals `forward`
/// with the explicitly swapped pyramid `[B; A]`, bit for bit: the projections are per image.
#[test]
fn roma_decoder_symmetric_equals_swapped_pyramid() {
    let ctx = ctx();
    let st = weights::parse(FIXTURE).unwrap();
    let dec = Decoder::load(ctx, &st).unwrap();
    let a = pyramid(ctx, &st, "fine", "a", &FINE_SCALES);
    assert_eq!(a.levels[&1].shape()[0], 2, "the fixture's batch [A; B]");
    let mut b = Pyramid::default();
    for (&s, t) in &a.levels {
        let v = t.to_f32(ctx).unwrap();
        let half = v.len() / 2;
        let sw: Vec<f32> = v[half..].iter().chain(&v[..half]).copied().collect();
        b.levels.insert(s, Tensor::from_f32(ctx, "swapped", t.shape(), &sw).unwrap());
    }
    let (flow, certainty) = (tensor(ctx, &st, "coarse.flow.1"), tensor(ctx, &st, "coarse.certainty.1"));
    let init = || DecoderInit::Upsample { flow: &flow, certainty: &certainty };
    let want = dec.forward(ctx, &a, &b, init(), 1.5).unwrap();
    let got = dec.forward_symmetric(ctx, &a, init(), 1.5).unwrap();
    let bits = |t: &Tensor| t.to_f32(ctx).unwrap().iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    for &s in &FINE_SCALES {
        assert!(bits(&got[&s].flow) == bits(&want[&s].flow) && bits(&got[&s].certainty) == bits(&want[&s].certainty), "stride {s} differs");
    }
    // A batch of one cannot be symmetric.
    let mut one = Pyramid::default();
    for (&s, t) in &a.levels {
        let mut shape = t.shape().to_vec();
        shape[0] = 1;
        one.levels.insert(s, Tensor::from_f32(ctx, "one", &shape, &t.to_f32(ctx).unwrap()[..t.numel() / 2]).unwrap());
    }
    let f1 = Tensor::from_f32(ctx, "f1", &[1, 2, flow.shape()[2], flow.shape()[3]], &flow.to_f32(ctx).unwrap()[..flow.numel() / 2]).unwrap();
    let c1 =
        Tensor::from_f32(ctx, "c1", &[1, 1, certainty.shape()[2], certainty.shape()[3]], &certainty.to_f32(ctx).unwrap()[..certainty.numel() / 2]).unwrap();
    let e = dec.forward_symmetric(ctx, &one, DecoderInit::Upsample { flow: &f1, certainty: &c1 }, 1.5).err().unwrap().to_string();
    assert!(e.contains("symmetric") && e.contains("2 images"), "{e}");
}

/// Row bands (`ConvRefiner::forward_with` with a small `band_bytes`) give the bits of the whole
/// map at every scale of both passes, for budgets of one kept row per band and of about a
/// third of the map; f16 features widen exactly, so f16 inputs give the bits of their f32
/// widening. The decoder with `refiner_band_bytes: Some(1)` equals the unbanded decoder.
#[test]
fn roma_refiner_row_bands_are_bit_identical() {
    use scc_loc::gpu::cast;
    use scc_loc::matching::roma::refiner::refiner_band_rows;
    let ctx = ctx();
    let st = weights::parse(FIXTURE).unwrap();
    let dec = Decoder::load(ctx, &st).unwrap();
    let bits = |t: &Tensor| t.to_f32(ctx).unwrap().iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    let mut banded_scales = 0;
    for (case, scales, first) in [("coarse", &COARSE_SCALES[..], "coarse.gm.flow"), ("fine", &FINE_SCALES[..], "coarse.flow.1")] {
        let mut prev = first.to_string();
        for &s in scales {
            let (a, b) = (tensor(ctx, &st, &format!("{case}.a.{s}")), tensor(ctx, &st, &format!("{case}.b.{s}")));
            let p = dec.projection(s).unwrap();
            let (fa, fb) = (p.forward(ctx, &a).unwrap(), p.forward(ctx, &b).unwrap());
            let (n, h, w) = (a.shape()[0], a.shape()[2], a.shape()[3]);
            let flow = tensor(ctx, &st, &prev);
            let flow = if flow.shape()[2..] == [h, w] { flow } else { bilinear(ctx, &flow, h, w).unwrap() };
            let rf = dec.refiner(s).unwrap();
            let whole = bits(&rf.forward_with(ctx, &fa, &fb, &flow, 1.3, u64::MAX, u64::MAX).unwrap());
            let row_bytes = (n * rf.channels() * w * 4) as u64;
            for budget in [1, row_bytes * (h as u64 / 3 + 2 * rf.band_halo() as u64)] {
                let rows = refiner_band_rows(h, rf.band_halo(), row_bytes, budget);
                if rows < h {
                    banded_scales += 1;
                }
                let got = bits(&rf.forward_with(ctx, &fa, &fb, &flow, 1.3, u64::MAX, budget).unwrap());
                let diff = got.iter().zip(&whole).filter(|(g, w)| g != w).count();
                assert_eq!(diff, 0, "{case} stride {s}: bands of {rows} of {h} rows (halo {}) differ in {diff} of {} values", rf.band_halo(), whole.len());
            }
            // f16 features: the same bits as their f32 widening, banded or not.
            if (h * w) % 2 == 0 {
                let (ha, hb) = (cast::to_f16(ctx, &fa).unwrap(), cast::to_f16(ctx, &fb).unwrap());
                let (wa, wb) = (cast::to_f32(ctx, &ha).unwrap(), cast::to_f32(ctx, &hb).unwrap());
                let want = bits(&rf.forward_with(ctx, &wa, &wb, &flow, 1.3, u64::MAX, u64::MAX).unwrap());
                for budget in [1, u64::MAX] {
                    assert!(
                        bits(&rf.forward_with(ctx, &ha, &hb, &flow, 1.3, u64::MAX, budget).unwrap()) == want,
                        "{case} stride {s}: f16 features, budget {budget}"
                    );
                }
            }
            prev = format!("{case}.flow.{s}");
        }
    }
    assert!(banded_scales >= 4, "only {banded_scales} scales ran in bands");
    // The decoder's fine pass, banded to one kept row per band.
    let mut dec = dec;
    let a = pyramid(ctx, &st, "fine", "a", &FINE_SCALES);
    let b = pyramid(ctx, &st, "fine", "b", &FINE_SCALES);
    let (flow, certainty) = (tensor(ctx, &st, "coarse.flow.1"), tensor(ctx, &st, "coarse.certainty.1"));
    dec.options = DecoderOptions { refiner_band_bytes: Some(u64::MAX), ..Default::default() };
    let want = dec.forward(ctx, &a, &b, DecoderInit::Upsample { flow: &flow, certainty: &certainty }, 1.5).unwrap();
    dec.options = DecoderOptions { refiner_band_bytes: Some(1), ..Default::default() };
    let got = dec.forward(ctx, &a, &b, DecoderInit::Upsample { flow: &flow, certainty: &certainty }, 1.5).unwrap();
    for &s in &FINE_SCALES {
        assert!(bits(&got[&s].flow) == bits(&want[&s].flow) && bits(&got[&s].certainty) == bits(&want[&s].certainty), "decoder stride {s}: banded differs");
    }
}
