//! `sccloc bench roma`: the MINIMA-RoMa matcher's costs on this adapter — the match-sampling
//! density kernel (`shaders/kde.wgsl`) at the reference's candidate counts, the whole
//! threshold-balanced `sample()` on a warp of the fine-pass size, and one symmetric match with
//! random full-width weights (random converted-layout RoMa file + random ViT-L/14) at reduced
//! resolution, with per-stage times and peak device bytes. Figures go to docs/benchmarks.md
//! under "MINIMA-RoMa (lavapipe)".

use std::time::Instant;

use anyhow::Context;
use clap::Args;
use scc_loc::gpu::{kde, GpuContext, Tensor};
use scc_loc::imaging::ImageF32;
use scc_loc::matching::roma::model::{RomaConfig, RomaMatcher};
use scc_loc::matching::roma::random::{random_roma_safetensors, RomaWidths};
use scc_loc::matching::roma::sampling::{sample, SampleParams, BALANCED_EXPANSION, KDE_STD, SCC_LOC_NUM_MATCHES};
use scc_loc::model::{DinoV2, DinoV2Config, LoadOptions, RandomWeights, WeightStorage};
use scc_loc::util::rng::Rng;

use super::timing::{process_cpu_seconds, time_calls as timed};
use crate::gpu_args::GpuArgs;

/// Candidate counts of the density: SCC-Loc's 4·3000 and the reference's default 4·10000.
pub const KDE_SIZES: [usize; 2] = [BALANCED_EXPANSION * SCC_LOC_NUM_MATCHES, BALANCED_EXPANSION * 10_000];

/// Arguments of `sccloc bench roma`.
#[derive(Args)]
pub struct RomaBenchArgs {
    /// Coarse resolution of the match, pixels (multiple of 14; the reference's is 560).
    #[arg(long, default_value_t = 224)]
    pub coarse: usize,
    /// Fine resolution of the match, pixels (multiple of 8; the reference's is 864); also the
    /// warp size of the sampling case.
    #[arg(long, default_value_t = 288)]
    pub fine: usize,
    /// Timed runs of the density and sampling cases (after one warm-up).
    #[arg(long, default_value_t = 3)]
    pub iters: usize,
    /// Time the first match (shader compiles included) instead of a second one.
    #[arg(long)]
    pub no_warm_up: bool,
    /// Skip the full match (density and sampling only).
    #[arg(long)]
    pub no_match: bool,
    /// Match with f16 weights: the random RoMa file stored as f16 (kept f16 on the device) and
    /// the DINOv2 matmul weights f16.
    #[arg(long)]
    pub weights_f16: bool,
    /// Refiner row-band budget of the match, bytes of one band's concatenated input
    /// (`RomaMatcher::with_refiner_band_bytes`; default `refiner::REFINER_BAND_BYTES`): a small
    /// value makes the refiners band at reduced resolution, to check the memory model.
    #[arg(long)]
    pub refiner_band_bytes: Option<u64>,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub gpu: GpuArgs,
}

/// One measured case.
#[derive(Clone, Debug, serde::Serialize)]
pub struct RomaRow {
    /// What ran.
    pub case: String,
    /// Problem size.
    pub shape: String,
    /// Median wall time, milliseconds.
    pub median_ms: f64,
    /// Fastest run, milliseconds.
    pub min_ms: f64,
    /// Process CPU time per run (all threads, lavapipe's workers included), milliseconds: on
    /// a shared machine the figure least distorted by the load. Linux only.
    pub cpu_ms: Option<f64>,
    /// Peak device bytes during the timed runs (everything live on the context: the case's
    /// inputs, outputs and temporaries).
    pub peak_bytes: u64,
}

fn loadavg() -> Option<String> {
    std::fs::read_to_string("/proc/loadavg").ok().map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
}

/// A smooth synthetic certainty over an `h × w` warp (identity warp), so the threshold and the
/// density balancing both have work: the sigmoid of a few random plane waves.
pub fn synthetic_warp(h: usize, w: usize, rng: &mut Rng) -> (Vec<f32>, Vec<f32>) {
    let waves: Vec<[f32; 3]> = (0..4).map(|_| [rng.uniform_f32(-6.0, 6.0), rng.uniform_f32(-6.0, 6.0), rng.uniform_f32(0.0, 6.3)]).collect();
    let mut warp = Vec::with_capacity(h * w * 4);
    let mut cert = Vec::with_capacity(h * w);
    for r in 0..h {
        for c in 0..w {
            let x = (2 * c + 1) as f32 / w as f32 - 1.0;
            let y = (2 * r + 1) as f32 / h as f32 - 1.0;
            warp.extend_from_slice(&[x, y, x, y]);
            let z: f32 = waves.iter().map(|k| (k[0] * x + k[1] * y + k[2]).sin()).sum::<f32>() - 1.0;
            cert.push(1.0 / (1.0 + (-2.0 * z).exp()));
        }
    }
    (warp, cert)
}

/// Runs `sccloc bench roma`: prints the density and sampling rows and the match's figures
/// (table or JSON).
pub fn run(a: RomaBenchArgs) -> anyhow::Result<()> {
    let ctx = a.gpu.open()?;
    let load_before = loadavg();
    let mut rows = Vec::new();
    let mut rng = Rng::new(0x6b_6465);
    for n in KDE_SIZES {
        if !a.json {
            eprintln!("kde n={n} ...");
        }
        let x = Tensor::from_f32(&ctx, "points", &[n, 4], &rng.vec_f32(4 * n, -1.0, 1.0))?;
        let out = Tensor::empty(&ctx, "density", &[n], scc_loc::gpu::DType::F32)?;
        let (median_ms, min_ms, cpu_ms, peak_bytes) = timed(&ctx, a.iters, || Ok(kde::kde_into(&ctx, &x, KDE_STD, &out)?))?;
        rows.push(RomaRow { case: "kde (f32, 4-d, std 0.1)".into(), shape: format!("{n}x{n}"), median_ms, min_ms, cpu_ms, peak_bytes });
    }
    // The whole sample() on a symmetric warp of the fine size ([fine, 2·fine]).
    let (h, w) = (a.fine.max(1), 2 * a.fine.max(1));
    let (warp, cert) = synthetic_warp(h, w, &mut rng);
    if !a.json {
        eprintln!("sample {SCC_LOC_NUM_MATCHES} of {h}x{w} ...");
    }
    let p = SampleParams::default();
    let mut srng = Rng::new(1);
    let (median_ms, min_ms, cpu_ms, peak_bytes) = timed(&ctx, a.iters, || {
        sample(&ctx, &warp, &cert, &p, &mut srng)?;
        Ok(())
    })?;
    rows.push(RomaRow {
        case: format!("sample() threshold_balanced, {SCC_LOC_NUM_MATCHES} matches"),
        shape: format!("warp {h}x{w}"),
        median_ms,
        min_ms,
        cpu_ms,
        peak_bytes,
    });

    let mut missing = Vec::new();
    let stages = if a.no_match {
        missing.push("match (--no-match)".to_string());
        serde_json::Value::Null
    } else {
        if !a.json {
            eprintln!("symmetric match, random full-width weights, coarse {}, fine {} ...", a.coarse, a.fine);
        }
        bench_match(&ctx, a.coarse, a.fine, a.weights_f16, a.refiner_band_bytes, !a.no_warm_up, !a.json)?
    };
    let load_after = loadavg();
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "adapter": ctx.summary(), "iters": a.iters, "load_average_before": load_before,
                "load_average_after": load_after, "rows": rows, "match": stages, "missing": missing,
            }))?
        );
    } else {
        println!("adapter {}; load average {} (before) {} (after)", ctx.adapter_label(), load_before.unwrap_or_default(), load_after.unwrap_or_default());
        println!("| case | size | median ms | min ms | CPU ms | peak device MB |");
        println!("|---|---|---|---|---|---|");
        for r in &rows {
            let cpu = r.cpu_ms.map(|c| format!("{c:.0}")).unwrap_or_else(|| "-".into());
            println!("| {} | {} | {:.1} | {:.1} | {cpu} | {:.2} |", r.case, r.shape, r.median_ms, r.min_ms, r.peak_bytes as f64 / 1e6);
        }
        if !stages.is_null() {
            println!("match: {}", serde_json::to_string_pretty(&stages)?);
        }
        for m in &missing {
            println!("not measured: {m}");
        }
    }
    Ok(())
}

/// Side of the random input images, pixels (they are resized to the coarse and fine sizes by
/// the matcher, as real frames are).
pub const BENCH_IMAGE_SIDE: usize = 320;

/// The match case: one symmetric MINIMA-RoMa match with random full-width weights — a random
/// converted-layout RoMa file (widths of roma_models.py, built in memory) and a random
/// ViT-L/14 — on two random images, with per-stage times and peak device bytes. Runs the match
/// once (after a warm-up match that includes the shader compiles, unless `warm_up` is false)
/// and returns its figures as JSON. `weights_f16`: the random RoMa file is f16 (kept f16 on
/// the device) and the DINOv2 matmul weights are f16. `refiner_band_bytes`: the refiners'
/// row-band budget (`None`: the matcher's default).
pub fn bench_match(
    ctx: &GpuContext,
    coarse: usize,
    fine: usize,
    weights_f16: bool,
    refiner_band_bytes: Option<u64>,
    warm_up: bool,
    verbose: bool,
) -> anyhow::Result<serde_json::Value> {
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
