//! Random RoMa weights in the converted layout (src/matching/roma/random.rs), used by
//! `sccloc bench roma`.

use scc_loc::matching::roma::random::{random_roma_safetensors, RefinerWidths, RomaWidths};
use scc_loc::matching::roma::weights;

/// The full-size widths give the tensors of convert_roma.py's `expected_shapes` for the
/// reference's `roma_model` less the 62 BatchNorms (293 tensors, 111 220 200 parameters; the
/// shape lists were compared name by name with the script once, with this file's config JSON
/// fed to `expected_shapes`).
#[test]
fn full_widths_have_the_converted_tensor_count() {
    let w = RomaWidths::full();
    let t = w.tensor_shapes();
    assert_eq!(t.len(), 293);
    assert_eq!(w.parameters(), 111_220_200);
    let get = |n: &str| t.iter().find(|(k, _)| k == n).map(|(_, s)| s.clone()).unwrap_or_else(|| panic!("{n} missing"));
    assert_eq!(get("decoder.conv_refiner.16.block1.0.weight"), vec![1377, 1, 5, 5]);
    assert_eq!(get("decoder.conv_refiner.8.hidden_blocks.7.3.weight"), vec![1137, 1137, 1, 1]);
    assert_eq!(get("decoder.conv_refiner.4.block1.0.bias"), vec![569]);
    assert_eq!(get("decoder.conv_refiner.2.out_conv.weight"), vec![3, 144, 1, 1]);
    assert_eq!(get("decoder.embedding_decoder.to_out.weight"), vec![4097, 1024]);
    assert_eq!(get("encoder.cnn.layers.36.weight"), vec![512, 512, 3, 3]);
    assert!(t.iter().all(|(k, _)| !k.contains("running_")), "BatchNorms are folded away");
}

fn small() -> RomaWidths {
    let r = |scale, disp_emb_dim, local_corr_radius| RefinerWidths { scale, disp_emb_dim, local_corr_radius, hidden_blocks: 2 };
    RomaWidths {
        vgg_channels: [4, 4, 8, 8, 16, 16, 16, 16, 32, 32, 32, 32],
        proj: [(16, 64, 32), (8, 32, 32), (4, 16, 16), (2, 8, 4), (1, 4, 3)],
        gp_dim: 32,
        decoder_blocks: 2,
        decoder_heads: 8,
        decoder_mlp_hidden: 256,
        cls_to_coord_res: 8,
        refiners: [r(16, 8, Some(7)), r(8, 4, Some(3)), r(4, 4, Some(2)), r(2, 4, None), r(1, 2, None)],
    }
}

#[test]
fn random_file_parses_with_shapes_metadata_and_scale() {
    let w = small();
    for f16 in [false, true] {
        let bytes = random_roma_safetensors(&w, 5, f16).unwrap();
        // Same seed, same tensors (the metadata map's order is the hash map's, so compare
        // tensors, not file bytes).
        let again = random_roma_safetensors(&w, 5, f16).unwrap();
        let st2 = weights::parse(&again).unwrap();
        let st = weights::parse(&bytes).unwrap();
        for (name, shape) in w.tensor_shapes() {
            let (s, v) = weights::read_f32(&st, &name).unwrap();
            assert_eq!(s, shape, "{name}");
            assert!(weights::read_f32(&st2, &name).unwrap().1 == v, "{name}: not deterministic in the seed");
            let fan_in: usize = if name.ends_with(".bias") || name.contains(".norm") { 1 } else { shape[1..].iter().product() };
            let bound = if name.contains(".norm") { 1.1 } else { 1.0 / (fan_in as f32).sqrt() + 1e-3 };
            assert!(v.iter().all(|x| x.is_finite() && x.abs() <= bound), "{name} out of ±{bound}");
        }
        let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
        let cfg: serde_json::Value = serde_json::from_str(meta.metadata().as_ref().unwrap().get("config").unwrap()).unwrap();
        assert_eq!(cfg["decoder_dim"], 64);
        assert_eq!(cfg["refiners"]["16"]["channels"], 2 * 32 + 8 + 225);
        assert_eq!(cfg["dtype"], if f16 { "f16" } else { "f32" });
    }
    let (a, b) = (random_roma_safetensors(&w, 5, false).unwrap(), random_roma_safetensors(&w, 6, false).unwrap());
    let name = "decoder.conv_refiner.8.block1.3.weight";
    assert!(
        weights::read_f32(&weights::parse(&a).unwrap(), name).unwrap().1 != weights::read_f32(&weights::parse(&b).unwrap(), name).unwrap().1,
        "seed ignored"
    );
}
