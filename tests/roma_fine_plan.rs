//! The binding-limit plan of RoMa's fine pass at the reference's 864² with the full widths of
//! roma_models.py (`RomaWidths::full`), computed without a device: under lavapipe's 128 MiB
//! `max_storage_buffer_binding_size`, every VGG19-BN conv and max-pool, every 1×1 projection
//! and every refiner layer must either fit one binding or have a row-band plan whose bands fit
//! (`gpu::conv::conv_plan`, the function the kernels themselves follow). The stride-1 VGG maps
//! (64 × 864² × 4 B = 191 MB per image) must need bands, or the test would not test anything.

use scc_loc::gpu::conv::{conv_plan, max_pool2x2_plan, ConvPlan};
use scc_loc::matching::roma::random::RomaWidths;

/// lavapipe's `max_storage_buffer_binding_size` (Mesa 22.3, `sccloc info`).
const LAVAPIPE_BINDING: u64 = 128 << 20;
/// The reference's fine size (model_zoo `upsample_res = 864`).
const FINE: usize = 864;
/// Symmetric matching: A→B and B→A in one batch.
const BATCH: usize = 2;
/// VGG19-BN convs per stage (strides 1, 2, 4, 8), as `encoder::VGG_STAGES`.
const STAGE_CONVS: [usize; 4] = [2, 2, 4, 4];

fn mb(b: usize) -> f64 {
    b as f64 / 1e6
}

/// Checks a plan: it exists, and a layer whose input or output exceeds the limit is banded
/// with bands that fit. Returns whether it is banded.
fn check(what: &str, plan: Option<ConvPlan>, in_bytes: usize, out_bytes: usize) -> bool {
    let plan = plan.unwrap_or_else(|| panic!("{what}: no band fits {LAVAPIPE_BINDING} B"));
    let big = in_bytes as u64 > LAVAPIPE_BINDING || out_bytes as u64 > LAVAPIPE_BINDING;
    match plan {
        ConvPlan::Whole => {
            assert!(!big, "{what}: {:.1} / {:.1} MB planned as one binding", mb(in_bytes), mb(out_bytes));
            eprintln!("{what}: in {:.1} MB, out {:.1} MB, one binding", mb(in_bytes), mb(out_bytes));
            false
        }
        ConvPlan::Bands { images, rows, input_bytes, output_bytes } => {
            assert!(big, "{what}: banded although it fits");
            assert!(input_bytes <= LAVAPIPE_BINDING && output_bytes <= LAVAPIPE_BINDING, "{what}: bands {input_bytes} / {output_bytes} B");
            eprintln!(
                "{what}: in {:.1} MB, out {:.1} MB, bands of {rows} rows × {images} image(s) ({:.1} / {:.1} MB)",
                mb(in_bytes),
                mb(out_bytes),
                input_bytes as f64 / 1e6,
                output_bytes as f64 / 1e6
            );
            true
        }
    }
}

#[test]
fn fine_pass_at_864_fits_lavapipe_bindings() {
    let w = RomaWidths::full();
    let f = 4; // f32 activations
    let mut banded = Vec::new();
    // VGG19-BN on [A; B] at 864².
    let (mut cin, mut side, mut layer) = (3usize, FINE, 0usize);
    let mut pyramid = 0usize;
    for (stage, &n) in STAGE_CONVS.iter().enumerate() {
        if stage > 0 {
            let what = format!("vgg maxpool before stride {}", 1 << stage);
            let (i, o) = (BATCH * cin * side * side * f, BATCH * cin * (side / 2) * (side / 2) * f);
            if check(&what, max_pool2x2_plan([BATCH, cin, side, side], LAVAPIPE_BINDING), i, o) {
                banded.push(what);
            }
            side /= 2;
        }
        for _ in 0..n {
            let cout = w.vgg_channels[layer];
            let what = format!("vgg conv {layer} {cin}->{cout} at {side}²");
            let (i, o) = (BATCH * cin * side * side * f, BATCH * cout * side * side * f);
            if check(&what, conv_plan([BATCH, cin, side, side], cout, 3, false, LAVAPIPE_BINDING), i, o) {
                banded.push(what);
            }
            cin = cout;
            layer += 1;
        }
        pyramid += BATCH * cin * side * side * f;
    }
    eprintln!("fine VGG pyramid of [A; B] (strides 1, 2, 4, 8): {:.1} MB", mb(pyramid));
    assert!(banded.iter().any(|s| s.starts_with("vgg conv 1 64->64 at 864")), "the stride-1 conv must need bands: {banded:?}");
    // The decoder's fine scales 8, 4, 2, 1: projection of each image batch, then the refiner,
    // whose batch is split into chunks of one image when the concatenated input needs it.
    for &(s, pin, pout) in w.proj.iter().filter(|p| p.0 <= 8) {
        let side = FINE / s;
        let what = format!("proj {s} {pin}->{pout}");
        check(&what, conv_plan([BATCH, pin, side, side], pout, 1, false, LAVAPIPE_BINDING), BATCH * pin * side * side * f, BATCH * pout * side * side * f);
        let rf = w.refiners.iter().find(|r| r.scale == s).unwrap();
        let c = w.refiner_channels(rf);
        let item = c * side * side * f;
        let chunk = ((LAVAPIPE_BINDING / item as u64) as usize).clamp(1, BATCH);
        assert!(item as u64 <= LAVAPIPE_BINDING, "refiner {s}: one image's input {c}×{side}² is {:.1} MB", mb(item));
        let shape = [chunk, c, side, side];
        check(&format!("refiner {s} depthwise 5x5 ({chunk} image(s))"), conv_plan(shape, c, 5, true, LAVAPIPE_BINDING), chunk * item, chunk * item);
        check(&format!("refiner {s} 1x1 {c}->{c}"), conv_plan(shape, c, 1, false, LAVAPIPE_BINDING), chunk * item, chunk * item);
    }
}
