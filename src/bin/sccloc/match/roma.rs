//! `sccloc match --matcher roma`: MINIMA-RoMa warp and certainty of one pair, and the
//! reference's threshold-balanced sample in pixels (SCC-Loc's MINIMA_match1.py: `match`,
//! `sample(num=3000)`, `to_pixel_coordinates` with the original image sizes).

use std::collections::HashMap;
use std::path::Path;

use anyhow::Context;
use scc_loc::gpu::GpuContext;
use scc_loc::imaging::{load_image, ImageF32};
use scc_loc::matching::roma::model::{RomaConfig, RomaMatcher, RomaWarp, DEFAULT_WEIGHT_STORAGE};
use scc_loc::matching::roma::sampling::{sample, SampleParams};
use scc_loc::model::{DinoV2, LoadOptions, SafetensorsFile, WeightStorage};
use scc_loc::util::rng::Rng;

use super::args::MatchArgs;
use super::output::{match_tensors, write_safetensors, OutTensor};

/// The matcher configuration of the command line (square sides; `fine = 0`: no fine pass),
/// checked by [`RomaConfig::validate`].
pub fn roma_config(coarse: usize, fine: usize, symmetric: bool) -> anyhow::Result<RomaConfig> {
    let cfg = RomaConfig {
        coarse: [coarse, coarse],
        fine: (fine > 0).then_some([fine, fine]),
        symmetric,
        // roma_models.py: attenuate_cert = True
        attenuate_cert: true,
    };
    cfg.validate().context("--coarse / --fine")?;
    Ok(cfg)
}

/// DINOv2 backbone from `path` (`num_heads`: None = width / 64), the error naming the file.
pub fn load_dino(ctx: &GpuContext, path: &Path, num_heads: Option<usize>, storage: WeightStorage) -> anyhow::Result<DinoV2> {
    let f = SafetensorsFile::open(path).with_context(|| format!("opening DINOv2 weights {}", path.display()))?;
    DinoV2::load(ctx, &f, &LoadOptions { num_heads, storage, ..Default::default() }).with_context(|| format!("loading DINOv2 from {}", path.display()))
}

/// RoMa matcher from `path`, the error naming the file.
pub fn load_roma(ctx: &GpuContext, path: &Path, cfg: RomaConfig, storage: WeightStorage) -> anyhow::Result<RomaMatcher> {
    anyhow::ensure!(path.is_file(), "RoMa weights {} not found (convert minima_roma.pth with weights-tools/convert_roma.py)", path.display());
    RomaMatcher::load_with(ctx, path, cfg, storage).with_context(|| format!("loading RoMa weights {}", path.display()))
}

/// `warp` [h, W', 4] and `certainty` [h, W'] (W' = 2w symmetric, else w) of a match.
pub fn warp_tensors(r: &RomaWarp) -> [OutTensor; 2] {
    let wide = if r.symmetric { 2 * r.w } else { r.w };
    [
        OutTensor { name: "warp", shape: vec![r.h, wide, 4], data: r.warp.clone() },
        OutTensor { name: "certainty", shape: vec![r.h, wide], data: r.certainty.clone() },
    ]
}

fn load(path: &Path, which: &str) -> anyhow::Result<ImageF32> {
    load_image(path).with_context(|| format!("reading image {which} {}", path.display()))
}

/// Runs `sccloc match --matcher roma`.
pub fn run(a: &MatchArgs) -> anyhow::Result<()> {
    let cfg = roma_config(a.coarse, a.fine, !a.no_symmetric)?;
    let (roma_path, dino_path) = match (&a.roma_weights, &a.dino_weights) {
        (Some(r), Some(d)) => (r, d),
        _ => anyhow::bail!("--matcher roma needs --roma-weights and --dino-weights"),
    };
    let img_a = load(&a.image_a, "A")?;
    let img_b = load(&a.image_b, "B")?;
    let ctx = a.gpu.open()?;
    // --weights-f16: both models' weights f16; else RoMa as stored and DINOv2 f32.
    let (roma_storage, dino_storage) = if a.weights_f16 { (WeightStorage::F16, WeightStorage::F16) } else { (DEFAULT_WEIGHT_STORAGE, WeightStorage::F32) };
    let roma = load_roma(&ctx, roma_path, cfg, roma_storage)?;
    let dino = load_dino(&ctx, dino_path, a.dino_heads, dino_storage)?;
    let t = std::time::Instant::now();
    let r = roma.match_images(&ctx, &dino, &img_a, &img_b).with_context(|| format!("RoMa matching {} against {}", a.image_a.display(), a.image_b.display()))?;
    let secs = t.elapsed().as_secs_f64();
    let mut tensors: Vec<OutTensor> = warp_tensors(&r).into();
    let mut sampled = None;
    if let Some(num) = a.matches {
        let p = SampleParams { num, ..Default::default() };
        let s = sample(&ctx, &r.warp, &r.certainty, &p, &mut Rng::new(a.seed)).context("sampling matches from the warp")?;
        let ms = s.to_matches([img_a.width, img_a.height], [img_b.width, img_b.height]);
        sampled = Some(ms.len());
        tensors.extend(match_tensors(&ms));
    }
    let meta = HashMap::from([
        ("matcher".to_string(), "roma".to_string()),
        ("roma_weights".to_string(), roma_path.display().to_string()),
        ("dino_weights".to_string(), dino_path.display().to_string()),
        ("image_a".to_string(), a.image_a.display().to_string()),
        ("image_b".to_string(), a.image_b.display().to_string()),
        ("size_a_wh".to_string(), format!("{}x{}", img_a.width, img_a.height)),
        ("size_b_wh".to_string(), format!("{}x{}", img_b.width, img_b.height)),
        ("coarse".to_string(), a.coarse.to_string()),
        ("fine".to_string(), a.fine.to_string()),
        ("symmetric".to_string(), r.symmetric.to_string()),
        ("seed".to_string(), a.seed.to_string()),
        ("sample".to_string(), "threshold_balanced (0.05, 4x candidates, KDE std 0.1), draw order".to_string()),
        ("adapter".to_string(), ctx.adapter_label()),
    ]);
    write_safetensors(&a.out, &tensors, meta)?;
    println!(
        "roma: warp {}x{}{}, {:.2} s, peak device {:.1} MB{} on {} -> {}",
        r.h,
        r.w,
        if r.symmetric { " (symmetric)" } else { "" },
        secs,
        r.peak_device_bytes as f64 / 1e6,
        sampled.map(|n| format!(", {n} matches sampled")).unwrap_or_default(),
        ctx.adapter_label(),
        a.out.display()
    );
    Ok(())
}
