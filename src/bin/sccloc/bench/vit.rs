//! `sccloc bench vit`: forward time, effective GFLOP/s and peak device memory of the DINOv2
//! backbone with random weights (ViT-S/14 and ViT-L/14 at 224², 336², 518²; f32 and f16
//! matmul weights). Figures go to docs/benchmarks.md under "DINOv2".

use std::time::Instant;

use clap::{Args, ValueEnum};
use scc_loc::gpu::Tensor;
use scc_loc::model::dinov2::{DinoV2, DinoV2Config, ForwardOptions, LoadOptions, RandomWeights, WeightStorage};
use scc_loc::util::rng::Rng;

use super::timing::process_cpu_seconds;
use crate::gpu_args::GpuArgs;

/// Backbones `sccloc bench vit` knows.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum VitModel {
    /// ViT-S/14 (D 384, 12 blocks).
    S,
    /// ViT-B/14 (D 768, 12 blocks).
    B,
    /// ViT-L/14 (D 1024, 24 blocks).
    L,
    /// ViT-g/14 (D 1536, 40 blocks, SwiGLU).
    G,
}

impl VitModel {
    fn config(self) -> DinoV2Config {
        match self {
            VitModel::S => DinoV2Config::vit_s14(false),
            VitModel::B => DinoV2Config::vit_b14(false),
            VitModel::L => DinoV2Config::vit_l14(false),
            VitModel::G => DinoV2Config::vit_g14(false),
        }
    }
    fn name(self) -> &'static str {
        match self {
            VitModel::S => "ViT-S/14",
            VitModel::B => "ViT-B/14",
            VitModel::L => "ViT-L/14",
            VitModel::G => "ViT-g/14",
        }
    }
}

/// Device storage of the matmul weights.
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum VitStorage {
    /// f32.
    F32,
    /// f16.
    F16,
}

/// Arguments of `sccloc bench vit`.
#[derive(Args)]
pub struct VitArgs {
    /// Models to run.
    #[arg(long, value_enum, value_delimiter = ',', default_values_t = [VitModel::S, VitModel::L])]
    pub models: Vec<VitModel>,
    /// Square input sides, pixels (multiples of 14).
    #[arg(long, value_delimiter = ',', default_values_t = [224usize, 336, 518])]
    pub sizes: Vec<usize>,
    /// Weight storages to run.
    #[arg(long, value_enum, value_delimiter = ',', default_values_t = [VitStorage::F32, VitStorage::F16])]
    pub storage: Vec<VitStorage>,
    /// Timed forwards per case, after one untimed warm-up forward per model and storage at
    /// the smallest size (it includes the LLVM compile of every kernel).
    #[arg(long, default_value_t = 1)]
    pub iters: usize,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub gpu: GpuArgs,
}

/// One measured case.
#[derive(Clone, Debug, serde::Serialize)]
pub struct VitRow {
    /// Model name.
    pub model: String,
    /// Storage of the matmul weights.
    pub storage: String,
    /// Input side, pixels.
    pub size: usize,
    /// Tokens (1 + patches; no registers).
    pub tokens: usize,
    /// Median forward wall time (upload excluded, readback of nothing), milliseconds.
    pub median_ms: f64,
    /// Effective FLOP of one forward ([`DinoV2Config::flops`]), GFLOP.
    pub gflop: f64,
    /// gflop / median time, GFLOP/s.
    pub gflops: f64,
    /// Process CPU time per forward (all threads, lavapipe's workers included), ms. Linux only.
    pub cpu_ms: Option<f64>,
    /// Peak device bytes during the forward (weights included).
    pub peak_bytes: u64,
    /// Device bytes of the weights alone.
    pub weight_bytes: u64,
    /// 1-minute load average before the case (the machine is shared).
    pub loadavg: Option<f64>,
}

fn loadavg() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg").ok()?.split_whitespace().next()?.parse().ok()
}

/// Runs `sccloc bench vit`: prints one row per case (table or JSON).
pub fn run(a: VitArgs) -> anyhow::Result<()> {
    let ctx = a.gpu.open()?;
    let mut rows = Vec::new();
    let mut rng = Rng::new(0x5cc_b17);
    for &model in &a.models {
        let cfg = model.config();
        for &st in &a.storage {
            let storage = match st {
                VitStorage::F32 => WeightStorage::F32,
                VitStorage::F16 => WeightStorage::F16,
            };
            let live0 = ctx.alloc().live_bytes();
            let vit = DinoV2::load(&ctx, &RandomWeights::new(&cfg, 1), &LoadOptions { config: Some(cfg), storage, ..Default::default() })?;
            let weight_bytes = ctx.alloc().live_bytes() - live0;
            let mut warmed = false;
            for &s in &a.sizes {
                anyhow::ensure!(s % 14 == 0 && s > 0, "size {s} is not a positive multiple of 14");
                let x = Tensor::from_f32(&ctx, "x", &[1, 3, s, s], &rng.vec_f32(3 * s * s, -2.0, 2.0))?;
                if !warmed {
                    if !a.json {
                        eprintln!("{} {st:?} warm-up at {s}² ...", model.name());
                    }
                    drop(vit.forward(&ctx, &x, &ForwardOptions::default())?);
                    ctx.wait("warm-up")?;
                    warmed = true;
                }
                let load = loadavg();
                if !a.json {
                    eprintln!("{} {st:?} {s}² ...", model.name());
                }
                ctx.alloc().reset_peak();
                let mut ms = Vec::new();
                let cpu0 = process_cpu_seconds();
                for _ in 0..a.iters.max(1) {
                    let t0 = Instant::now();
                    let out = vit.forward(&ctx, &x, &ForwardOptions::default())?;
                    ctx.wait("forward")?;
                    ms.push(t0.elapsed().as_secs_f64() * 1e3);
                    drop(out);
                }
                let cpu_ms = match (cpu0, process_cpu_seconds()) {
                    (Some(a0), Some(a1)) => Some((a1 - a0) * 1e3 / ms.len() as f64),
                    _ => None,
                };
                ms.sort_by(|a, b| a.total_cmp(b));
                let median_ms = ms[ms.len() / 2];
                let g = s / 14;
                let gflop = cfg.flops(g, g) / 1e9;
                rows.push(VitRow {
                    model: model.name().into(),
                    storage: format!("{st:?}").to_lowercase(),
                    size: s,
                    tokens: cfg.tokens(g, g),
                    median_ms,
                    gflop,
                    gflops: gflop / (median_ms / 1e3),
                    cpu_ms,
                    peak_bytes: ctx.alloc().peak_bytes() - live0,
                    weight_bytes,
                    loadavg: load,
                });
                if let (false, Some(r)) = (a.json, rows.last()) {
                    eprintln!("  {:.0} ms, {:.2} GFLOP/s, peak {:.0} MB", r.median_ms, r.gflops, r.peak_bytes as f64 / 1e6);
                }
            }
        }
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&serde_json::json!({ "adapter": ctx.summary(), "rows": rows }))?);
    } else {
        println!("adapter: {}", ctx.adapter_label());
        println!("| model | weights | input | tokens | forward ms | CPU ms | GFLOP | GFLOP/s | peak device MB | weights MB | load avg |");
        println!("|---|---|---|---|---|---|---|---|---|---|---|");
        for r in &rows {
            println!(
                "| {} | {} | {}² | {} | {:.0} | {} | {:.1} | {:.2} | {:.0} | {:.0} | {} |",
                r.model,
                r.storage,
                r.size,
                r.tokens,
                r.median_ms,
                r.cpu_ms.map(|c| format!("{c:.0}")).unwrap_or_else(|| "-".into()),
                r.gflop,
                r.gflops,
                r.peak_bytes as f64 / 1e6,
                r.weight_bytes as f64 / 1e6,
                r.loadavg.map(|l| format!("{l:.1}")).unwrap_or_else(|| "-".into())
            );
        }
    }
    Ok(())
}
