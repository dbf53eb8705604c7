//! The match case of `sccloc bench roma`: one symmetric MINIMA-RoMa match with random
//! full-width weights — a random converted-layout RoMa file (widths of roma_models.py, written
//! to a temporary file and removed after loading) and a random ViT-L/14 — on two random images,
//! with per-stage times and peak device bytes.

use std::time::Instant;

use anyhow::Context;
use scc_loc::gpu::GpuContext;
use scc_loc::imaging::ImageF32;
use scc_loc::matching::roma::model::{RomaConfig, RomaMatcher};
use scc_loc::matching::roma::random::{write_random_roma_safetensors, RomaWidths};
use scc_loc::model::{DinoV2, DinoV2Config, LoadOptions, RandomWeights};
use scc_loc::util::rng::Rng;

/// Side of the random input images, pixels (they are resized to the coarse and fine sizes by
/// the matcher, as real frames are).
pub const BENCH_IMAGE_SIDE: usize = 320;

/// Runs the match once (after a warm-up match that includes the shader compiles) and returns
/// its figures as JSON.
pub fn bench_match(ctx: &GpuContext, coarse: usize, fine: usize, verbose: bool) -> anyhow::Result<serde_json::Value> {
    let widths = RomaWidths::full();
    let path = std::env::temp_dir().join(format!("sccloc-bench-roma-{}.safetensors", std::process::id()));
    if verbose {
        eprintln!("writing random RoMa weights ({} parameters) to {} ...", widths.parameters(), path.display());
    }
    write_random_roma_safetensors(&path, &widths, 0x526f_4d61, false)?;
    let cfg = RomaConfig { coarse: [coarse, coarse], fine: (fine > 0).then_some([fine, fine]), symmetric: true, attenuate_cert: true };
    let live0 = ctx.alloc().live_bytes();
    let roma = RomaMatcher::load(ctx, &path, cfg.clone()).with_context(|| format!("loading random RoMa weights {}", path.display()));
    let _ = std::fs::remove_file(&path);
    let roma = roma?;
    let roma_bytes = ctx.alloc().live_bytes() - live0;
    let vit_cfg = DinoV2Config::vit_l14(false);
    let dino = DinoV2::load(ctx, &RandomWeights::new(&vit_cfg, 1), &LoadOptions { config: Some(vit_cfg), ..Default::default() })?;
    let weight_bytes = ctx.alloc().live_bytes() - live0;
    let mut rng = Rng::new(7);
    let s = BENCH_IMAGE_SIDE;
    let img = |rng: &mut Rng| ImageF32::new(s, s, 3, rng.vec_f32(3 * s * s, 0.0, 1.0));
    let (a, b) = (img(&mut rng)?, img(&mut rng)?);
    if verbose {
        eprintln!("warm-up match at coarse {coarse}, fine {fine} ...");
    }
    let t = Instant::now();
    drop(roma.match_images(ctx, &dino, &a, &b)?);
    ctx.wait("warm-up")?;
    let warm_s = t.elapsed().as_secs_f64();
    if verbose {
        eprintln!("  {warm_s:.1} s; timed match ...");
    }
    ctx.alloc().reset_peak();
    let t = Instant::now();
    let r = roma.match_images(ctx, &dino, &a, &b)?;
    ctx.wait("match")?;
    let wall_s = t.elapsed().as_secs_f64();
    Ok(serde_json::json!({
        "coarse": coarse, "fine": fine, "symmetric": true, "image_side": s,
        "warp_hw": [r.h, if r.symmetric { 2 * r.w } else { r.w }],
        "wall_s": wall_s, "warm_up_wall_s": warm_s,
        "stage_time_s": r.stage_time_s,
        "peak_device_bytes_reported": r.peak_device_bytes,
        "peak_device_bytes_context": ctx.alloc().peak_bytes(),
        "roma_weight_bytes": roma_bytes, "weight_bytes": weight_bytes,
        "roma_parameters": widths.parameters(),
    }))
}
