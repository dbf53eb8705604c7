//! `sccloc match` end to end: the structural matcher's output file, and errors that name the
//! file at fault.

#[path = "common/mod.rs"]
mod common;

use std::process::Command;

fn sccloc() -> Command {
    Command::new(env!("CARGO_BIN_EXE_sccloc"))
}

#[test]
fn structural_match_writes_pixel_matches() {
    let pair = common::shared_mmim("VIS_IR/VIS_IR_1").join("VIS_IR/VIS_IR_1");
    let out = std::env::temp_dir().join(format!("sccloc-match-test-{}.safetensors", std::process::id()));
    let o = sccloc()
        .args(["match", "--matcher", "structural", "--matches", "100", "--image-a"])
        .arg(pair.join("moving.png"))
        .arg("--image-b")
        .arg(pair.join("fixed.png"))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "sccloc match failed: {}", String::from_utf8_lossy(&o.stderr));
    let bytes = std::fs::read(&out).unwrap();
    let _ = std::fs::remove_file(&out);
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let m = st.tensor("matches").unwrap();
    let c = st.tensor("match_certainty").unwrap();
    assert_eq!(m.dtype(), safetensors::Dtype::F32);
    let n = m.shape()[0];
    assert!(n > 20 && n <= 100, "{n} matches");
    assert_eq!(m.shape(), [n, 4]);
    assert_eq!(c.shape(), [n]);
    assert!(st.tensor("warp").is_err(), "the structural matcher has no dense warp");
    let conf: Vec<f32> = c.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
    assert!(conf.windows(2).all(|w| w[0] >= w[1]), "sorted by decreasing certainty");
    let img = image::image_dimensions(pair.join("moving.png")).unwrap();
    let xy: Vec<f32> = m.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
    assert!(xy.chunks(4).all(|q| q[0] >= 0.0 && q[0] <= img.0 as f32 && q[1] >= 0.0 && q[1] <= img.1 as f32), "A coordinates inside image A");
}

#[test]
fn errors_name_the_missing_file() {
    let o = sccloc()
        .args(["match", "--matcher", "structural", "--image-a", "/nonexistent/a.png", "--image-b", "/nonexistent/b.png", "--out", "/tmp/x.safetensors"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("/nonexistent/a.png"), "error does not name the file: {err}");
    let o = sccloc().args(["match", "--help"]).output().unwrap();
    let help = String::from_utf8_lossy(&o.stdout);
    assert!(help.contains("Examples:") && help.contains("--roma-weights"), "help: {help}");
}

/// `--matcher roma` end to end on the reduced-width RoMa parity fixture
/// (tests/fixtures/roma_model.safetensors: converted-layout RoMa tensors plus a 2-head D-16
/// DINOv2 under `dinov2.*`; the extra tensors are ignored by the loader): the output file has
/// the reference's warp / certainty layout and the sampled pixel matches.
#[test]
fn roma_match_writes_warp_certainty_and_matches() {
    let fixture = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/roma_model.safetensors");
    let bytes = std::fs::read(&fixture).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let dir = std::env::temp_dir().join(format!("sccloc-match-roma-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // The fixture's DINOv2 under its official names.
    let dino: Vec<(String, safetensors::tensor::TensorView<'_>)> = st
        .tensors()
        .into_iter()
        .filter_map(|(n, v)| n.strip_prefix("dinov2.").map(|s| (s.to_string(), v)))
        .collect();
    assert!(!dino.is_empty(), "fixture has no dinov2.* tensors");
    let dino_path = dir.join("dino.safetensors");
    safetensors::serialize_to_file(dino, &None, &dino_path).unwrap();
    let mut rng = scc_loc::util::rng::Rng::new(3);
    let mut write_png = |name: &str, w: u32, h: u32| {
        let img = image::RgbImage::from_fn(w, h, |_, _| image::Rgb([rng.below(256) as u8, rng.below(256) as u8, rng.below(256) as u8]));
        let p = dir.join(name);
        img.save(&p).unwrap();
        p
    };
    let (a, b) = (write_png("a.png", 90, 70), write_png("b.png", 61, 77));
    let out = dir.join("out.safetensors");
    let o = sccloc()
        .args(["match", "--matcher", "roma", "--coarse", "56", "--fine", "64", "--dino-heads", "2", "--matches", "50", "--seed", "4"])
        .arg("--roma-weights")
        .arg(&fixture)
        .arg("--dino-weights")
        .arg(&dino_path)
        .arg("--image-a")
        .arg(&a)
        .arg("--image-b")
        .arg(&b)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "sccloc match --matcher roma failed: {}", String::from_utf8_lossy(&o.stderr));
    let res = std::fs::read(&out).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    let r = safetensors::SafeTensors::deserialize(&res).unwrap();
    let f32s = |n: &str| -> (Vec<usize>, Vec<f32>) {
        let t = r.tensor(n).unwrap_or_else(|_| panic!("no {n} in the output"));
        assert_eq!(t.dtype(), safetensors::Dtype::F32, "{n}");
        (t.shape().to_vec(), t.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect())
    };
    let (ws, warp) = f32s("warp");
    let (cs, cert) = f32s("certainty");
    assert_eq!(ws, [64, 128, 4], "symmetric warp [H, 2W, 4] at the fine size");
    assert_eq!(cs, [64, 128]);
    assert!(warp.iter().all(|v| v.is_finite()) && cert.iter().all(|&c| (0.0..=1.0).contains(&c)));
    let (ms, m) = f32s("matches");
    let (mcs, mc) = f32s("match_certainty");
    assert_eq!(ms, [50, 4]);
    assert_eq!(mcs, [50]);
    assert!(mc.iter().all(|&c| (0.0..=1.0).contains(&c)));
    // Pixel coordinates of the original images: A is 90×70, B 61×77 (W/2·(x+1) of a warp in
    // [−1, 1]; the warp may leave the image slightly, where its certainty is 0).
    for (q, &c) in m.chunks(4).zip(&mc) {
        if c == 0.0 {
            continue;
        }
        assert!(q[0] >= 0.0 && q[0] <= 90.0 && q[1] >= 0.0 && q[1] <= 70.0, "A coordinates {q:?}");
    }
}

/// `--weights-f16`: the same fixture match with the RoMa and DINOv2 weights kept f16 on the
/// device. The rounding must reach the result (else the flag did nothing) and stay small.
#[test]
fn roma_match_weights_f16_flag() {
    let fixture = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/roma_model.safetensors");
    let bytes = std::fs::read(&fixture).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let dir = std::env::temp_dir().join(format!("sccloc-match-roma-f16-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let dino: Vec<(String, safetensors::tensor::TensorView<'_>)> =
        st.tensors().into_iter().filter_map(|(n, v)| n.strip_prefix("dinov2.").map(|s| (s.to_string(), v))).collect();
    let dino_path = dir.join("dino.safetensors");
    safetensors::serialize_to_file(dino, &None, &dino_path).unwrap();
    let mut rng = scc_loc::util::rng::Rng::new(5);
    let mut write_png = |name: &str, w: u32, h: u32| {
        let img = image::RgbImage::from_fn(w, h, |_, _| image::Rgb([rng.below(256) as u8, rng.below(256) as u8, rng.below(256) as u8]));
        let p = dir.join(name);
        img.save(&p).unwrap();
        p
    };
    let (a, b) = (write_png("a.png", 80, 60), write_png("b.png", 70, 66));
    let run = |extra: &[&str], out: &str| -> Vec<f32> {
        let out = dir.join(out);
        let o = sccloc()
            .args(["match", "--matcher", "roma", "--coarse", "56", "--fine", "64", "--dino-heads", "2"])
            .args(extra)
            .arg("--roma-weights")
            .arg(&fixture)
            .arg("--dino-weights")
            .arg(&dino_path)
            .arg("--image-a")
            .arg(&a)
            .arg("--image-b")
            .arg(&b)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        assert!(o.status.success(), "sccloc match {extra:?} failed: {}", String::from_utf8_lossy(&o.stderr));
        let res = std::fs::read(&out).unwrap();
        let r = safetensors::SafeTensors::deserialize(&res).unwrap();
        r.tensor("warp").unwrap().data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
    };
    let w32 = run(&[], "f32.safetensors");
    let w16 = run(&["--weights-f16"], "f16.safetensors");
    let _ = std::fs::remove_dir_all(&dir);
    let e = w32.iter().zip(&w16).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
    eprintln!("--weights-f16: warp max |Δ| {e:.3e}");
    assert!(e > 0.0, "--weights-f16 changed nothing");
    // RoMa and DINOv2 weights both rounded (2⁻¹¹ relative each); warp coordinates are in
    // [−1, 1] (measured 3.7e-4 here).
    assert!(e <= MATCH_F16_BOUND, "--weights-f16: warp off by {e:.3e}");
}

/// Bound of `roma_match_weights_f16_flag` on the warp (normalised coordinates).
const MATCH_F16_BOUND: f32 = 5e-3;
