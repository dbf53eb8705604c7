//! The match case of `sccloc bench roma`: one symmetric MINIMA-RoMa match with random
//! full-width weights — a random converted-layout RoMa file (widths of roma_models.py, built in
//! memory) and a random ViT-L/14 — on two random images, with per-stage times and peak device
//! bytes.

use std::time::Instant;

use anyhow::Context;
use scc_loc::gpu::GpuContext;
use scc_loc::imaging::ImageF32;
use scc_loc::matching::roma::model::{RomaConfig, RomaMatcher};
use scc_loc::matching::roma::random::{random_roma_safetensors, RomaWidths};
use scc_loc::model::{DinoV2, DinoV2Config, LoadOptions, RandomWeights, WeightStorage};
use scc_loc::util::rng::Rng;

use super::bench::process_cpu_seconds;

/// Side of the random input images, pixels (they are resized to the coarse and fine sizes by
/// the matcher, as real frames are).
pub const BENCH_IMAGE_SIDE: usize = 320;

/// Runs the match once (after a warm-up match that includes the shader compiles, unless
/// `warm_up` is false) and returns its figures as JSON. `weights_f16`: the random RoMa file is
/// f16 (kept f16 on the device) and the DINOv2 matmul weights are f16. `refiner_band_bytes`:
/// the refiners' row-band budget (`None`: the matcher's default).
pub fn bench_match(ctx: &GpuContext, coarse: usize, fine: usize, weights_f16: bool, refiner_band_bytes: Option<u64>, warm_up: bool, verbose: bool) -> anyhow::Result<serde_json::Value> {
    let widths = RomaWidths::full();
    if verbose {
        eprintln!("random RoMa weights, {} parameters ...", widths.parameters());
    }
    let bytes = random_roma_safetensors(&widths, 0x526f_4d61, weights_f16)?;
    // roma_outdoor: symmetric = True, attenuate_cert = True.
    let cfg = RomaConfig { coarse: [coarse, coarse], fine: (fine > 0).then_some([fine, fine]), symmetric: true, attenuate_cert: true };
    let live0 = ctx.alloc().live_bytes();
    let label = std::path::Path::new("<random RoMa weights>");
    let roma = RomaMatcher::from_bytes(ctx, &bytes, label, cfg).context("loading random RoMa weights")?.with_refiner_band_bytes(refiner_band_bytes);
    drop(bytes);
    let roma_bytes = ctx.alloc().live_bytes() - live0;
    let vit_cfg = DinoV2Config::vit_l14(false);
    let storage = if weights_f16 { WeightStorage::F16 } else { WeightStorage::F32 };
    let dino = DinoV2::load(ctx, &RandomWeights::new(&vit_cfg, 1), &LoadOptions { config: Some(vit_cfg), storage, ..Default::default() })?;
    let weight_bytes = ctx.alloc().live_bytes() - live0;
    let mut rng = Rng::new(7);
    let s = BENCH_IMAGE_SIDE;
    let img = |rng: &mut Rng| ImageF32::new(s, s, 3, rng.vec_f32(3 * s * s, 0.0, 1.0));
    let (a, b) = (img(&mut rng)?, img(&mut rng)?);
    let mut warm_s = None;
    if warm_up {
        if verbose {
            eprintln!("warm-up match at coarse {coarse}, fine {fine} ...");
        }
        let t = Instant::now();
        drop(roma.match_images(ctx, &dino, &a, &b)?);
        ctx.wait("warm-up")?;
        warm_s = Some(t.elapsed().as_secs_f64());
        if verbose {
            eprintln!("  {:.1} s; timed match ...", t.elapsed().as_secs_f64());
        }
    }
    let cpu0 = process_cpu_seconds();
    ctx.alloc().reset_peak();
    let t = Instant::now();
    let r = roma.match_images(ctx, &dino, &a, &b)?;
    ctx.wait("match")?;
    let wall_s = t.elapsed().as_secs_f64();
    let cpu_s = match (cpu0, process_cpu_seconds()) {
        (Some(x), Some(y)) => Some(y - x),
        _ => None,
    };
    Ok(serde_json::json!({
        "coarse": coarse, "fine": fine, "symmetric": true, "image_side": s, "weights_f16": weights_f16,
        "refiner_band_bytes": refiner_band_bytes, "f16_pyramids": roma.f16_pyramids(),
        "warp_hw": [r.h, if r.symmetric { 2 * r.w } else { r.w }],
        "wall_s": wall_s, "cpu_s": cpu_s, "warm_up_wall_s": warm_s, "includes_shader_compile": !warm_up,
        "stage_time_s": r.stage_time_s,
        "peak_device_bytes_reported": r.peak_device_bytes,
        "peak_device_bytes_context": ctx.alloc().peak_bytes(),
        "roma_weight_bytes": roma_bytes, "weight_bytes": weight_bytes,
        "roma_parameters": widths.parameters(),
    }))
}
