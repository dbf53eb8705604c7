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
