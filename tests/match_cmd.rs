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
    let pair = common::mmim_pair("VIS_IR/VIS_IR_1");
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
    let conf = f32_le(c.data());
    assert!(conf.windows(2).all(|w| w[0] >= w[1]), "sorted by decreasing certainty");
    let img = image::image_dimensions(pair.join("moving.png")).unwrap();
    let xy = f32_le(m.data());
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

/// Little-endian f32 words of a tensor's bytes.
fn f32_le(data: &[u8]) -> Vec<f32> {
    data.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
}

/// A scratch folder with the RoMa parity fixture's DINOv2 split out under its official names
/// (tests/fixtures/roma_model.safetensors: converted-layout RoMa tensors plus a 2-head D-16
/// DINOv2 under `dinov2.*`; the extra tensors are ignored by the loader) and two random PNGs.
struct RomaSetup {
    fixture: std::path::PathBuf,
    dir: std::path::PathBuf,
    dino: std::path::PathBuf,
    a: std::path::PathBuf,
    b: std::path::PathBuf,
}

impl RomaSetup {
    fn new(tag: &str, seed: u64, a_size: (u32, u32), b_size: (u32, u32)) -> Self {
        let fixture = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/roma_model.safetensors");
        let bytes = std::fs::read(&fixture).unwrap();
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let dir = std::env::temp_dir().join(format!("sccloc-match-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let dino_tensors: Vec<(String, safetensors::tensor::TensorView<'_>)> =
            st.tensors().into_iter().filter_map(|(n, v)| n.strip_prefix("dinov2.").map(|s| (s.to_string(), v))).collect();
        assert!(!dino_tensors.is_empty(), "fixture has no dinov2.* tensors");
        let dino = dir.join("dino.safetensors");
        safetensors::serialize_to_file(dino_tensors, &None, &dino).unwrap();
        let mut rng = scc_loc::util::rng::Rng::new(seed);
        let mut write_png = |name: &str, (w, h): (u32, u32)| {
            let img = image::RgbImage::from_fn(w, h, |_, _| image::Rgb([rng.below(256) as u8, rng.below(256) as u8, rng.below(256) as u8]));
            let p = dir.join(name);
            img.save(&p).unwrap();
            p
        };
        let (a, b) = (write_png("a.png", a_size), write_png("b.png", b_size));
        Self { fixture, dir, dino, a, b }
    }

    /// `sccloc match --matcher roma` at coarse 56 / fine 64 with `extra` arguments; the output
    /// file's bytes.
    fn run(&self, extra: &[&str], out: &str) -> Vec<u8> {
        let out = self.dir.join(out);
        let o = sccloc()
            .args(["match", "--matcher", "roma", "--coarse", "56", "--fine", "64", "--dino-heads", "2"])
            .args(extra)
            .arg("--roma-weights")
            .arg(&self.fixture)
            .arg("--dino-weights")
            .arg(&self.dino)
            .arg("--image-a")
            .arg(&self.a)
            .arg("--image-b")
            .arg(&self.b)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        assert!(o.status.success(), "sccloc match --matcher roma {extra:?} failed: {}", String::from_utf8_lossy(&o.stderr));
        std::fs::read(&out).unwrap()
    }
}

impl Drop for RomaSetup {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// `--matcher roma` end to end on the reduced-width RoMa parity fixture: the output file has
/// the reference's warp / certainty layout and the sampled pixel matches.
#[test]
fn roma_match_writes_warp_certainty_and_matches() {
    let setup = RomaSetup::new("roma", 3, (90, 70), (61, 77));
    let res = setup.run(&["--matches", "50", "--seed", "4"], "out.safetensors");
    let r = safetensors::SafeTensors::deserialize(&res).unwrap();
    let f32s = |n: &str| -> (Vec<usize>, Vec<f32>) {
        let t = r.tensor(n).unwrap_or_else(|_| panic!("no {n} in the output"));
        assert_eq!(t.dtype(), safetensors::Dtype::F32, "{n}");
        (t.shape().to_vec(), f32_le(t.data()))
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
    let setup = RomaSetup::new("roma-f16", 5, (80, 60), (70, 66));
    let warp = |bytes: Vec<u8>| f32_le(safetensors::SafeTensors::deserialize(&bytes).unwrap().tensor("warp").unwrap().data());
    let w32 = warp(setup.run(&[], "f32.safetensors"));
    let w16 = warp(setup.run(&["--weights-f16"], "f16.safetensors"));
    let e = w32.iter().zip(&w16).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
    eprintln!("--weights-f16: warp max |Δ| {e:.3e}");
    assert!(e > 0.0, "--weights-f16 changed nothing");
    // RoMa and DINOv2 weights both rounded (2⁻¹¹ relative each); warp coordinates are in
    // [−1, 1] (measured 3.7e-4 here).
    assert!(e <= MATCH_F16_BOUND, "--weights-f16: warp off by {e:.3e}");
}

/// Bound of `roma_match_weights_f16_flag` on the warp (normalised coordinates).
const MATCH_F16_BOUND: f32 = 5e-3;
