//! `sccloc match --matcher structural`: the weight-free structural registration's matches of one
//! pair (query = A, map = B), most confident first.

use std::collections::HashMap;
use std::path::Path;

use anyhow::{bail, Context};
use scc_loc::imaging::GrayImage;
use scc_loc::matching::structural::register::{register, RegisterParams};

use super::args::MatchArgs;
use super::output::{match_tensors, write_safetensors};

fn load_grey(path: &Path, which: &str) -> anyhow::Result<GrayImage> {
    GrayImage::load(path).with_context(|| format!("reading image {which} {}", path.display()))
}

/// Runs `sccloc match --matcher structural`.
pub fn run(a: &MatchArgs) -> anyhow::Result<()> {
    if a.roma_weights.is_some() || a.dino_weights.is_some() {
        bail!("--matcher structural takes no weights (drop --roma-weights / --dino-weights)");
    }
    let img_a = load_grey(&a.image_a, "A")?;
    let img_b = load_grey(&a.image_b, "B")?;
    let ctx = a.gpu.open()?;
    let t = std::time::Instant::now();
    // A is the moving (query) image, B the fixed (map) one: query = A, map = B.
    let r = register(&ctx, &img_b, &img_a, &RegisterParams::default())
        .with_context(|| format!("structural matching of {} against {}", a.image_a.display(), a.image_b.display()))?;
    let secs = t.elapsed().as_secs_f64();
    let mut ms = r.matches.clone();
    ms.sort_by(|x, y| y.confidence.total_cmp(&x.confidence));
    if let Some(n) = a.matches {
        ms.truncate(n);
    }
    let meta = HashMap::from([
        ("matcher".to_string(), "structural".to_string()),
        ("image_a".to_string(), a.image_a.display().to_string()),
        ("image_b".to_string(), a.image_b.display().to_string()),
        ("size_a_wh".to_string(), format!("{}x{}", img_a.w, img_a.h)),
        ("size_b_wh".to_string(), format!("{}x{}", img_b.w, img_b.h)),
        ("order".to_string(), "decreasing certainty".to_string()),
        ("adapter".to_string(), ctx.adapter_label()),
    ]);
    write_safetensors(&a.out, &match_tensors(&ms), meta)?;
    println!("structural: {} matches ({} registration inliers) in {secs:.2} s on {} -> {}", ms.len(), r.num_inliers, ctx.adapter_label(), a.out.display());
    Ok(())
}
