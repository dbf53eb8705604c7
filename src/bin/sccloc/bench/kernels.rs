//! `sccloc bench kernels`: throughput and peak device memory of the GPU kernels at ViT shapes
//! (matmul and multi-head attention). Figures go to docs/benchmarks.md with the machine, adapter
//! and date.

use clap::{Args, ValueEnum};
use scc_loc::gpu::matmul::{matmul_into_with, MatmulOpts, MatmulTuning};
use scc_loc::gpu::{attention, DType, GpuContext, KernelVariant, Tensor};
use scc_loc::util::rng::Rng;

use super::timing::{time_calls, BenchRow};
use crate::gpu_args::GpuArgs;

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
    #[command(flatten)]
    pub gpu: GpuArgs,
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

/// Runs `sccloc bench kernels`: prints one row per case (table or JSON).
pub fn run(a: KernelsArgs) -> anyhow::Result<()> {
    let variant = a.variant.map(|v| match v {
        VariantArg::Gpu => KernelVariant::Gpu,
        VariantArg::Cpu => KernelVariant::Cpu,
    });
    let ctx = a.gpu.open_with(variant)?;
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
            println!(
                "{:<18} {:>16} {:>10.1} {:>10.1} {:>9.2} {:>9} {:>10.1} {:>10.1}",
                r.kernel,
                r.shape,
                r.median_ms,
                r.min_ms,
                r.gflops,
                cpu,
                mib(r.peak_bytes),
                mib(r.io_bytes)
            );
        }
        for m in &missing {
            println!("not measured: {m}");
        }
    }
    Ok(())
}
