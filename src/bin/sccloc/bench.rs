//! `sccloc bench`: throughput and peak device memory of the GPU kernels (and, later, the
//! pipeline stages). Figures go to docs/benchmarks.md with the machine, adapter and date.

use std::time::Instant;

use anyhow::Context;
use clap::{Args, Subcommand, ValueEnum};
use scc_loc::gpu::matmul::{matmul_into_with, MatmulOpts, MatmulTuning};
use scc_loc::gpu::{attention, DType, GpuContext, GpuOptions, KernelVariant, Tensor};
use scc_loc::util::rng::Rng;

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
    Kernels(KernelsArgs),
    /// DINOv2 forward (ViT-S/14, ViT-L/14 at 224², 336², 518²; f32 and f16 weights), random weights.
    Vit(super::bench_vit::VitArgs),
    /// MINIMA-RoMa: match-sampling density kernel, sample(), and one symmetric match with
    /// random full-width weights at reduced resolution (`--coarse 224 --fine 288` by default).
    Roma(super::bench_roma::RomaBenchArgs),
    /// The weight-free matcher: its kernels at one demo query's shapes (gradient bins, blur,
    /// orientation norm, pooling, all-pairs correlation and best match, template ZNCC), and one
    /// whole registration of a synthetic pair.
    Structural(super::bench_structural::StructuralArgs),
}

/// Kernel family to force (default: the one the adapter gets).
#[derive(Clone, Copy, ValueEnum)]
pub enum VariantArg {
    /// Workgroup-tiled kernels.
    Gpu,
    /// CPU-adapter kernels.
    Cpu,
}

/// Arguments of `sccloc bench kernels`.
#[derive(Args)]
pub struct KernelsArgs {
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Timed runs per case (after one untimed warm-up run that includes the LLVM compile).
    #[arg(long, default_value_t = 3)]
    pub iters: usize,
    /// Adapter name substring (overrides SCCLOC_ADAPTER).
    #[arg(long)]
    pub adapter: Option<String>,
    /// Force a kernel family.
    #[arg(long, value_enum)]
    pub variant: Option<VariantArg>,
}

/// ViT matmul shapes (M tokens × K in × N out): ViT-S/14 MLP at 224² (257 tokens, 384 → 1536),
/// ViT-L/14 MLP at 336² (577 tokens, 1024 → 4096) and at 560² (1601 tokens, 1024 → 4096).
pub const MATMUL_SHAPES: [(usize, usize, usize); 3] = [(257, 384, 1536), (577, 1024, 4096), (1601, 1024, 4096)];

/// Attention token counts (ViT-L/14 at 336² and 560²), with 16 heads of 64.
pub const ATTENTION_TOKENS: [usize; 2] = [577, 1601];
/// Heads and head dimension of ViT-L.
pub const ATTENTION_HEADS: usize = 16;
/// Head dimension of ViT-L.
pub const ATTENTION_HEAD_DIM: usize = 64;

/// One measured case.
#[derive(Clone, Debug, serde::Serialize)]
pub struct BenchRow {
    /// Kernel and layout, e.g. `matmul a·bᵀ f32`.
    pub kernel: String,
    /// Problem size, e.g. `1601x1024x4096`.
    pub shape: String,
    /// Median wall time per call, milliseconds (dispatch to completion).
    pub median_ms: f64,
    /// Fastest call, milliseconds.
    pub min_ms: f64,
    /// Floating-point operations per call / median time, GFLOP/s.
    pub gflops: f64,
    /// Process CPU time per call (all threads, lavapipe's workers included), milliseconds;
    /// on a shared machine this shows how much CPU the kernel actually got. Linux only.
    pub cpu_ms: Option<f64>,
    /// Highest device memory in use during the calls (inputs, output and temporaries), bytes.
    pub peak_bytes: u64,
    /// Device memory of the inputs and the output alone, bytes.
    pub io_bytes: u64,
}

/// Process user + system CPU seconds (Linux `/proc/self/stat`), `None` elsewhere.
pub(crate) fn process_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let fields: Vec<&str> = stat.rsplit(')').next()?.split_whitespace().collect();
    // utime and stime are fields 14 and 15 of stat(5), in clock ticks (100 per second on Linux).
    let ticks: f64 = fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

/// Times `f` (one warm-up call, then `iters` calls, each waited for): (median ms, min ms, CPU ms
/// per call, peak device bytes during the timed calls).
pub(crate) fn time_calls(ctx: &GpuContext, iters: usize, mut f: impl FnMut() -> anyhow::Result<()>) -> anyhow::Result<(f64, f64, Option<f64>, u64)> {
    f()?;
    ctx.wait("bench warm-up")?;
    ctx.alloc().reset_peak();
    let mut ms = Vec::with_capacity(iters);
    let cpu0 = process_cpu_seconds();
    for _ in 0..iters.max(1) {
        let t = Instant::now();
        f()?;
        ctx.wait("bench")?;
        ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let cpu = match (cpu0, process_cpu_seconds()) {
        (Some(a), Some(b)) => Some((b - a) * 1e3 / ms.len() as f64),
        _ => None,
    };
    ms.sort_by(|a, b| a.total_cmp(b));
    Ok((ms[ms.len() / 2], ms[0], cpu, ctx.alloc().peak_bytes()))
}

/// `out = a·bᵀ` at M×K×N with Linear-layout f32 weights, the way the ViT uses it.
pub fn bench_matmul(ctx: &GpuContext, (m, k, n): (usize, usize, usize), iters: usize, tuning: &MatmulTuning) -> anyhow::Result<BenchRow> {
    let mut r = Rng::new(0x6d61_746d);
    let a = Tensor::from_f32(ctx, "a", &[m, k], &r.vec_f32(m * k, -1.0, 1.0))?;
    let b = Tensor::from_f32(ctx, "b", &[n, k], &r.vec_f32(n * k, -1.0, 1.0))?;
    let out = Tensor::empty(ctx, "out", &[m, n], DType::F32)?;
    let io_bytes = ((m * k + n * k + m * n) * 4) as u64;
    let opts = MatmulOpts { trans_b: true, gelu: false };
    ctx.alloc().reset_peak();
    let (median_ms, min_ms, cpu_ms, _) = time_calls(ctx, iters, || Ok(matmul_into_with(ctx, &a, &b, None, &opts, &out, tuning)?))?;
    let flop = 2.0 * (m * k * n) as f64;
    Ok(BenchRow {
        kernel: "matmul a·bᵀ f32".into(),
        shape: format!("{m}x{k}x{n}"),
        median_ms,
        min_ms,
        gflops: flop / (median_ms * 1e-3) / 1e9,
        cpu_ms,
        peak_bytes: ctx.alloc().peak_bytes(),
        io_bytes,
    })
}

/// Multi-head self-attention (`gpu::attention::attention_qkv`) on a `[1, N, 3·heads·Dh]` qkv
/// tensor: FLOP = 4·N²·Dh per head (Q·Kᵀ and P·V), softmax not counted.
pub fn bench_attention(ctx: &GpuContext, tokens: usize, heads: usize, head_dim: usize, iters: usize) -> anyhow::Result<Option<BenchRow>> {
    let mut r = Rng::new(0x6174_746e);
    let width = 3 * heads * head_dim;
    let qkv = Tensor::from_f32(ctx, "qkv", &[1, tokens, width], &r.vec_f32(tokens * width, -1.0, 1.0))?;
    let out = Tensor::empty(ctx, "out", &[1, tokens, heads * head_dim], DType::F32)?;
    let io_bytes = ((tokens * width + tokens * heads * head_dim) * 4) as u64;
    ctx.alloc().reset_peak();
    let (median_ms, min_ms, cpu_ms, _) = time_calls(ctx, iters, || Ok(attention::attention_qkv_into(ctx, &qkv, heads, None, &out)?))?;
    let flop = 4.0 * (tokens * tokens * head_dim * heads) as f64;
    Ok(Some(BenchRow {
        kernel: format!("attention {heads}x{head_dim}"),
        shape: format!("N={tokens}"),
        median_ms,
        min_ms,
        gflops: flop / (median_ms * 1e-3) / 1e9,
        cpu_ms,
        peak_bytes: ctx.alloc().peak_bytes(),
        io_bytes,
    }))
}

pub fn run(a: BenchArgs) -> anyhow::Result<()> {
    match a.what {
        BenchWhat::Kernels(k) => run_kernels(k),
        BenchWhat::Vit(v) => super::bench_vit::run(v),
        BenchWhat::Roma(r) => super::bench_roma::run(r),
        BenchWhat::Structural(s) => super::bench_structural::run(s),
    }
}

fn run_kernels(a: KernelsArgs) -> anyhow::Result<()> {
    let variant = a.variant.map(|v| match v {
        VariantArg::Gpu => KernelVariant::Gpu,
        VariantArg::Cpu => KernelVariant::Cpu,
    });
    let ctx = GpuContext::new(&GpuOptions { adapter_name: a.adapter.clone(), variant }).context("opening the GPU")?;
    let summary = ctx.summary();
    let tuning = MatmulTuning::default();
    let mut rows = Vec::new();
    let mut missing = Vec::new();
    for shape in MATMUL_SHAPES {
        if !a.json {
            eprintln!("matmul {}x{}x{} ...", shape.0, shape.1, shape.2);
        }
        rows.push(bench_matmul(&ctx, shape, a.iters, &tuning)?);
    }
    for n in ATTENTION_TOKENS {
        if !a.json {
            eprintln!("attention N={n} ...");
        }
        match bench_attention(&ctx, n, ATTENTION_HEADS, ATTENTION_HEAD_DIM, a.iters)? {
            Some(r) => rows.push(r),
            None => missing.push(format!("attention N={n} ({ATTENTION_HEADS}x{ATTENTION_HEAD_DIM})")),
        }
    }
    let load = std::fs::read_to_string("/proc/loadavg").ok().map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "));
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "adapter": summary, "iters": a.iters, "load_average": load, "rows": rows, "missing": missing
            }))?
        );
    } else {
        println!("adapter {} ({}, {}), kernel variant {}", summary.name, summary.backend, summary.device_type, summary.variant);
        if let Some(l) = &load {
            println!("load average {l}; {} timed runs per case after a warm-up", a.iters);
        }
        println!("{:<18} {:>16} {:>10} {:>10} {:>9} {:>9} {:>10} {:>10}", "kernel", "shape", "median ms", "min ms", "GFLOP/s", "cpu ms", "peak MiB", "io MiB");
        for r in &rows {
            let cpu = r.cpu_ms.map(|c| format!("{c:.0}")).unwrap_or_else(|| "-".into());
            let mib = |b: u64| b as f64 / (1u64 << 20) as f64;
            println!("{:<18} {:>16} {:>10.1} {:>10.1} {:>9.2} {:>9} {:>10.1} {:>10.1}", r.kernel, r.shape, r.median_ms, r.min_ms, r.gflops, cpu, mib(r.peak_bytes), mib(r.io_bytes));
        }
        for m in &missing {
            println!("not measured: {m}");
        }
    }
    Ok(())
}
