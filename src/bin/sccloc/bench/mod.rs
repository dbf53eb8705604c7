//! `sccloc bench`: the benchmark subcommands, one module each (GPU kernels, DINOv2, MINIMA-RoMa,
//! the structural matcher, the whole pipeline), and their dispatch; the timing helpers they share are in `timing`.
//! Figures go to docs/benchmarks.md with the machine, adapter and date.

use clap::{Args, Subcommand};

mod kernels;
mod pipeline;
mod roma;
mod structural;
mod timing;
mod vit;

/// Arguments of `sccloc bench`.
#[derive(Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    pub what: BenchWhat,
}

/// What to benchmark.
#[derive(Subcommand)]
pub enum BenchWhat {
    /// GPU kernels at ViT shapes: matmul (M×K×N = 257×384×1536, 577×1024×4096, 1601×1024×4096)
    /// and multi-head attention (N = 577, 1601; 16 heads of 64).
    Kernels(kernels::KernelsArgs),
    /// DINOv2 forward (ViT-S/14, ViT-L/14 at 224², 336², 518²; f32 and f16 weights), random weights.
    Vit(vit::VitArgs),
    /// MINIMA-RoMa: match-sampling density kernel, sample(), and one symmetric match with
    /// random full-width weights at reduced resolution (`--coarse 224 --fine 288` by default).
    Roma(roma::RomaBenchArgs),
    /// The weight-free matcher: its kernels at one demo query's shapes (gradient bins, blur,
    /// orientation norm, pooling, all-pairs correlation and best match, template ZNCC), and one
    /// whole registration of a synthetic pair.
    Structural(structural::StructuralArgs),
    /// The whole Localizer over a dataset's queries (`eval`'s protocol): per-query latency
    /// p50/p90/max, per-stage times, queries per second, GPU submissions and readbacks per
    /// query, peak device memory, adapter; `--throughput` keeps two queries in flight.
    Pipeline(pipeline::PipelineBenchArgs),
}

/// Runs the benchmark `a` names.
pub fn run(a: BenchArgs) -> anyhow::Result<()> {
    match a.what {
        BenchWhat::Kernels(k) => kernels::run(k),
        BenchWhat::Vit(v) => vit::run(v),
        BenchWhat::Roma(r) => roma::run(r),
        BenchWhat::Structural(s) => structural::run(s),
        BenchWhat::Pipeline(p) => pipeline::run(p),
    }
}
