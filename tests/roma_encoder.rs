//! Parity of the RoMa VGG19-BN encoder (src/matching/roma/encoder.rs) with the reference
//! module: tests/fixtures/roma_encoder.safetensors is romatch's `encoders.VGG19` at 1/16 width
//! with random weights and random BatchNorm statistics, folded by convert_roma.py
//! (weights-tools/make_roma_fixtures.py), with its stride 1, 2, 4, 8 outputs.

#[path = "common/mod.rs"]
mod common;

use scc_loc::gpu::Tensor;
use scc_loc::matching::roma::encoder::VggEncoder;
use scc_loc::matching::roma::weights::{self, WeightError};

use common::{assert_close, ctx};

const FIXTURE: &[u8] = include_bytes!("fixtures/roma_encoder.safetensors");

/// 12 stacked f32 convs (f32 accumulation over ≤ 288 products each, PyTorch's CPU conv in f32
/// with another summation order) after BatchNorm folding in float64: measured ~5e-7.
const ENCODER_BOUND: f32 = 5e-6;

#[test]
fn roma_vgg_pyramid_matches_reference() {
    let ctx = ctx();
    let st = weights::parse(FIXTURE).unwrap();
    let enc = VggEncoder::from_safetensors(ctx, &st).unwrap();
    assert_eq!(enc.channels(), [4, 8, 16, 32]);
    let (shape, x) = weights::read_f32(&st, "input").unwrap();
    let img = Tensor::from_f32(ctx, "image", &shape, &x).unwrap();
    let pyr = enc.forward(ctx, &img).unwrap();
    for s in [1usize, 2, 4, 8] {
        let (want_shape, want) = weights::read_f32(&st, &format!("feat.{s}")).unwrap();
        let got = pyr.at(s).unwrap();
        assert_eq!(got.shape(), want_shape.as_slice(), "stride {s} shape");
        assert_close(&format!("roma vgg stride {s}"), &got.to_f32(ctx).unwrap(), &want, ENCODER_BOUND);
    }
}

#[test]
fn roma_vgg_missing_or_misshapen_tensor_is_named() {
    let ctx = ctx();
    // Drop the second conv's bias from the fixture and re-serialise.
    let st = weights::parse(FIXTURE).unwrap();
    let mut kept = Vec::new();
    for (name, view) in st.tensors() {
        if name != "encoder.cnn.layers.3.bias" {
            kept.push((name, view));
        }
    }
    let bytes = safetensors::serialize(kept, &None).unwrap();
    let st2 = weights::parse(&bytes).unwrap();
    match VggEncoder::from_safetensors(ctx, &st2) {
        Err(WeightError::Missing { name }) => assert_eq!(name, "encoder.cnn.layers.3.bias"),
        Err(e) => panic!("unexpected error {e}"),
        Ok(_) => panic!("a missing bias was accepted"),
    }
    // Put conv 10's weight [8, 8, 3, 3] where conv 7's [8, 4, 3, 3] belongs.
    let w10 = st.tensor("encoder.cnn.layers.10.weight").unwrap();
    let swapped: Vec<_> = st.tensors().into_iter().map(|(n, v)| if n == "encoder.cnn.layers.7.weight" { (n, w10.clone()) } else { (n, v) }).collect();
    let bytes = safetensors::serialize(swapped, &None).unwrap();
    match VggEncoder::from_safetensors(ctx, &weights::parse(&bytes).unwrap()) {
        Err(WeightError::Shape { name, expected, found }) => {
            assert_eq!((name.as_str(), expected, found), ("encoder.cnn.layers.7.weight", vec![8, 4, 3, 3], vec![8, 8, 3, 3]))
        }
        Err(e) => panic!("unexpected error {e}"),
        Ok(_) => panic!("a misshapen weight was accepted"),
    }
}
