//! Parity of RoMa's coarse global matcher (src/matching/roma/coarse.rs) with the reference:
//! tests/fixtures/roma_coarse.safetensors holds romatch's `GP` (CosKernel, T 0.2, Fourier basis,
//! no_cov) and `TransformerDecoder` (2 romatch Blocks, 8 heads, width 32, res 8) with random
//! weights, batch 2 on a 5×7 grid where B's features are a smooth warp of A's plus noise
//! (weights-tools/make_roma_coarse_fixture.py), and the reference GP output, class logits,
//! certainty and flow.

#[path = "common/mod.rs"]
mod common;

use scc_loc::gpu::Tensor;
use scc_loc::matching::roma::coarse::{cls_to_flow, CoarseMatcher};
use scc_loc::matching::roma::weights::{self, WeightError};
use scc_loc::matching::roma::GlobalMatcher;

use common::{assert_close, ctx};

const FIXTURE: &[u8] = include_bytes!("fixtures/roma_coarse.safetensors");

/// GP posterior mean against the reference's own f32 result (which inverts K_yy + 0.1·I in
/// f32; ours is a Cholesky solve): both carry the solve's rounding, ~cond(K_yy + σI)·2⁻²⁴ with
/// cond ≤ (n + σ)/σ = 351 here. Measured 2.6e-6.
const GP_BOUND: f32 = 2e-5;
/// Decoder logits (class and certainty) from the reference GP output, against a float64
/// reference: two blocks of f32 LayerNorm, matmuls over ≤ 128 products, attention and exact
/// GELU. Measured 2.1e-7.
const DECODER_BOUND: f32 = 2e-6;
/// cls_to_flow_refine on the reference logits: one softmax over 64 classes and a 5-term mean;
/// no argmax can flip (same logits). Measured 1.2e-7.
const FLOW_BOUND: f32 = 2e-6;
/// End to end (our GP feeding our decoder): logits differ from the reference by the GP bound
/// carried through two blocks. Measured 1.2e-6 (logits), 6.6e-7 (flow).
const E2E_LOGIT_BOUND: f32 = 2e-5;
/// An argmax may flip only where the reference's top-2 class logits are closer than this
/// (a few times the end-to-end logit error times the logit scale).
const TIE_MARGIN: f32 = 1e-3;

fn read(st: &safetensors::SafeTensors<'_>, name: &str) -> (Vec<usize>, Vec<f32>) {
    weights::read_f32(st, name).unwrap()
}

fn upload(st: &safetensors::SafeTensors<'_>, name: &str) -> Tensor {
    let (s, v) = read(st, name);
    Tensor::from_f32(ctx(), name, &s, &v).unwrap()
}

fn matcher(st: &safetensors::SafeTensors<'_>) -> CoarseMatcher {
    CoarseMatcher::from_safetensors(ctx(), st).unwrap()
}

/// Argmax over the classes of NCHW logits `[b, c, hw]` per cell, and the top-2 gap.
fn argmax_nchw(x: &[f32], b: usize, c: usize, hw: usize) -> Vec<(usize, f32)> {
    let mut out = Vec::new();
    for bi in 0..b {
        for s in 0..hw {
            let mut v: Vec<(usize, f32)> = (0..c).map(|k| (k, x[(bi * c + k) * hw + s])).collect();
            v.sort_by(|a, b| b.1.total_cmp(&a.1));
            out.push((v[0].0, v[0].1 - v[1].1));
        }
    }
    out
}

#[test]
fn coarse_matcher_infers_widths_from_the_file() {
    let st = weights::parse(FIXTURE).unwrap();
    let m = matcher(&st);
    assert_eq!((m.gp_dim(), m.feat_dim(), m.dim(), m.num_blocks(), m.res()), (16, 16, 32, 2, 8));
}

#[test]
fn gp_matches_reference() {
    let ctx = ctx();
    let st = weights::parse(FIXTURE).unwrap();
    let m = matcher(&st);
    let got = m.gp_forward(ctx, &upload(&st, "f_a"), &upload(&st, "f_b")).unwrap();
    let (shape, want) = read(&st, "gp");
    assert_eq!(got.shape(), shape.as_slice());
    assert_close("roma gp posterior", &got.to_f32(ctx).unwrap(), &want, GP_BOUND);
}

#[test]
fn decoder_matches_reference() {
    let ctx = ctx();
    let st = weights::parse(FIXTURE).unwrap();
    let m = matcher(&st);
    let logits = m.decoder_logits(ctx, &upload(&st, "gp"), &upload(&st, "f_a")).unwrap();
    let (cls, cert) = m.split_logits(ctx, &logits, 5, 7).unwrap();
    for (name, got) in [("cls", cls), ("certainty", cert)] {
        let (shape, want) = read(&st, name);
        assert_eq!(got.shape(), shape.as_slice(), "{name}");
        assert_close(&format!("roma decoder {name}"), &got.to_f32(ctx).unwrap(), &want, DECODER_BOUND);
    }
}

#[test]
fn cls_to_flow_matches_reference() {
    let ctx = ctx();
    let st = weights::parse(FIXTURE).unwrap();
    let got = cls_to_flow(ctx, &upload(&st, "cls")).unwrap();
    let (shape, want) = read(&st, "flow");
    assert_eq!(got.shape(), shape.as_slice());
    assert_close("roma cls_to_flow", &got.to_f32(ctx).unwrap(), &want, FLOW_BOUND);
}

#[test]
fn global_match_matches_reference_counting_argmax_flips() {
    let ctx = ctx();
    let st = weights::parse(FIXTURE).unwrap();
    let m = matcher(&st);
    let (f_a, f_b) = (upload(&st, "f_a"), upload(&st, "f_b"));
    let (flow, cert) = m.global_match(ctx, &f_a, &f_b).unwrap();
    let (_, want_cert) = read(&st, "certainty");
    assert_close("roma global_match certainty", &cert.to_f32(ctx).unwrap(), &want_cert, E2E_LOGIT_BOUND);
    // Class logits of the same chain, to find flips.
    let gp = m.gp_forward(ctx, &f_a, &f_b).unwrap();
    let (cls, _) = m.split_logits(ctx, &m.decoder_logits(ctx, &gp, &f_a).unwrap(), 5, 7).unwrap();
    let (cs, want_cls) = read(&st, "cls");
    let got_cls = cls.to_f32(ctx).unwrap();
    assert_close("roma global_match cls", &got_cls, &want_cls, E2E_LOGIT_BOUND);
    let (b, c, hw) = (cs[0], cs[1], cs[2] * cs[3]);
    let got_arg = argmax_nchw(&got_cls, b, c, hw);
    let want_arg = argmax_nchw(&want_cls, b, c, hw);
    let (_, want_flow) = read(&st, "flow");
    let got_flow = flow.to_f32(ctx).unwrap();
    let (mut flips, mut kept_got, mut kept_want) = (0, Vec::new(), Vec::new());
    for (t, (g, w)) in got_arg.iter().zip(&want_arg).enumerate() {
        let (bi, s) = (t / hw, t % hw);
        if g.0 != w.0 {
            flips += 1;
            assert!(w.1 < TIE_MARGIN, "cell {t}: argmax {} vs reference {} with a top-2 gap of {} >= {TIE_MARGIN}", g.0, w.0, w.1);
            continue;
        }
        for ch in 0..2 {
            kept_got.push(got_flow[(bi * 2 + ch) * hw + s]);
            kept_want.push(want_flow[(bi * 2 + ch) * hw + s]);
        }
    }
    eprintln!("roma global_match: {flips} argmax flips of {} cells (tie margin {TIE_MARGIN})", b * hw);
    assert_close("roma global_match flow (cells without flips)", &kept_got, &kept_want, E2E_LOGIT_BOUND);
}

#[test]
fn coarse_weight_errors_name_the_tensor() {
    let ctx = ctx();
    let st = weights::parse(FIXTURE).unwrap();
    let dropped = "decoder.embedding_decoder.blocks.1.mlp.fc2.bias";
    let kept: Vec<_> = st.tensors().into_iter().filter(|(n, _)| n != dropped).collect();
    let bytes = safetensors::serialize(kept, &None).unwrap();
    match CoarseMatcher::from_safetensors(ctx, &weights::parse(&bytes).unwrap()) {
        Err(WeightError::Missing { name }) => assert_eq!(name, dropped),
        Err(e) => panic!("unexpected error {e}"),
        Ok(_) => panic!("a missing bias was accepted"),
    }
    // fc1's weight [128, 32] where proj's [32, 32] belongs.
    let fc1 = st.tensor("decoder.embedding_decoder.blocks.0.mlp.fc1.weight").unwrap();
    let target = "decoder.embedding_decoder.blocks.0.attn.proj.weight";
    let swapped: Vec<_> = st.tensors().into_iter().map(|(n, v)| if n == target { (n, fc1.clone()) } else { (n, v) }).collect();
    let bytes = safetensors::serialize(swapped, &None).unwrap();
    match CoarseMatcher::from_safetensors(ctx, &weights::parse(&bytes).unwrap()) {
        Err(WeightError::Shape { name, expected, found }) => {
            assert_eq!((name.as_str(), expected, found), (target, vec![32, 32], vec![128, 32]));
        }
        Err(e) => panic!("unexpected error {e}"),
        Ok(_) => panic!("a misshapen weight was accepted"),
    }
}

#[test]
fn coarse_input_shape_errors() {
    let ctx = ctx();
    let st = weights::parse(FIXTURE).unwrap();
    let m = matcher(&st);
    let f_a = upload(&st, "f_a");
    let wrong = Tensor::from_f32(ctx, "f", &[2, 8, 5, 7], &vec![0.5; 2 * 8 * 35]).unwrap();
    let e = m.decoder_logits(ctx, &upload(&st, "gp"), &wrong).unwrap_err().to_string();
    assert!(e.contains("[2, 8, 5, 7]"), "{e}");
    let e = m.gp_forward(ctx, &f_a, &wrong).unwrap_err().to_string();
    assert!(e.contains("[2, 8, 5, 7]"), "{e}");
}
