//! Timing helpers shared by the benchmarks: the per-call timer ([`time_calls`]), process CPU
//! time ([`process_cpu_seconds`]) and the row of a kernel case ([`BenchRow`]).

use std::time::Instant;

use scc_loc::gpu::GpuContext;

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
