//! `sccloc bench roma`: the MINIMA-RoMa matcher's costs on this adapter — the match-sampling
//! density kernel (`shaders/kde.wgsl`) at the reference's candidate counts, the whole
//! threshold-balanced `sample()` on a warp of the fine-pass size, and one symmetric match with
//! random full-width weights (random converted-layout RoMa file + random ViT-L/14) at reduced
//! resolution, with per-stage times and peak device bytes. Figures go to docs/benchmarks.md
//! under "MINIMA-RoMa (lavapipe)".


use anyhow::Context;
use clap::Args;
use scc_loc::gpu::{kde, GpuContext, GpuOptions, Tensor};
use scc_loc::matching::roma::sampling::{sample, SampleParams, BALANCED_EXPANSION, KDE_STD, SCC_LOC_NUM_MATCHES};
use scc_loc::util::rng::Rng;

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
    /// Adapter name substring (overrides SCCLOC_ADAPTER).
    #[arg(long)]
    pub adapter: Option<String>,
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

use super::bench::time_calls as timed;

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

pub fn run(a: RomaBenchArgs) -> anyhow::Result<()> {
    let ctx = GpuContext::new(&GpuOptions { adapter_name: a.adapter.clone(), ..Default::default() }).context("opening the GPU")?;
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
    rows.push(RomaRow { case: format!("sample() threshold_balanced, {SCC_LOC_NUM_MATCHES} matches"), shape: format!("warp {h}x{w}"), median_ms, min_ms, cpu_ms, peak_bytes });

    let mut missing = Vec::new();
    let stages = if a.no_match {
        missing.push("match (--no-match)".to_string());
        serde_json::Value::Null
    } else {
        if !a.json {
            eprintln!("symmetric match, random full-width weights, coarse {}, fine {} ...", a.coarse, a.fine);
        }
        super::bench_roma_match::bench_match(&ctx, a.coarse, a.fine, a.weights_f16, a.refiner_band_bytes, !a.no_warm_up, !a.json)?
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
