//! `sccloc bench pipeline`: the whole Localizer over a dataset's queries, as `sccloc eval` runs
//! it (evaluation prior, paper defaults or the given config): per-query latency percentiles,
//! per-stage times, queries per second, GPU submissions and readbacks per query, peak device
//! memory and the adapter. `--throughput` keeps two queries in flight so one query's CPU stages
//! (image decoding, C-SATSF, pose, CD-RAPS) overlap the other's GPU work.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

use anyhow::Context;
use clap::Args;
use scc_loc::eval::run::{evaluate_query, load_dataset, EvalOptions};
use scc_loc::geo::prior::PriorSource;

use super::timing::process_cpu_seconds;
use crate::common::{DatasetArgs, PipelineArgs};

/// Queries kept in flight by `--throughput`: one in its GPU stages while the other is in its CPU
/// stages.
const THROUGHPUT_IN_FLIGHT: usize = 2;

/// Arguments of `sccloc bench pipeline`.
#[derive(Args)]
pub struct PipelineBenchArgs {
    #[command(flatten)]
    pub data: DatasetArgs,
    /// Untimed queries run first (the first dispatch of each kernel compiles it).
    #[arg(long, default_value_t = 1)]
    pub warmup: usize,
    /// Two queries in flight (throughput); per-query latency then includes waiting for the
    /// device, and submissions/readbacks are shares of the run's totals.
    #[arg(long)]
    pub throughput: bool,
    /// Also time every kernel (each dispatch submitted alone and waited for, so the run is
    /// slower than without): the kernels with the most device time per query.
    #[arg(long)]
    pub kernels: bool,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub pipeline: PipelineArgs,
}

/// Minimum, median, 90th percentile and maximum of a sample, seconds.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct Spread {
    /// Fastest.
    pub min: f64,
    /// Median (nearest rank).
    pub p50: f64,
    /// 90th percentile (nearest rank).
    pub p90: f64,
    /// Slowest.
    pub max: f64,
    /// Mean.
    pub mean: f64,
}

impl Spread {
    fn of(mut v: Vec<f64>) -> Self {
        if v.is_empty() {
            return Self::default();
        }
        v.sort_by(f64::total_cmp);
        let rank = |q: f64| v[((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
        Self { min: v[0], p50: rank(0.5), p90: rank(0.9), max: v[v.len() - 1], mean: v.iter().sum::<f64>() / v.len() as f64 }
    }
}

/// What `sccloc bench pipeline` reports.
#[derive(Debug, serde::Serialize)]
pub struct PipelineBench {
    /// Adapter label.
    pub adapter: String,
    /// Queries timed (after the warm-up).
    pub queries: usize,
    /// Of those, queries without a position (still timed).
    pub failures: usize,
    /// Whether two queries were in flight.
    pub throughput_mode: bool,
    /// Localization time per query (excludes decoding the image, as `eval` reports), seconds.
    pub latency_s: Spread,
    /// Seconds per stage over the timed queries.
    pub stage_s: BTreeMap<String, Spread>,
    /// Timed queries over the wall time of the timed part (decoding included).
    pub queries_per_s: f64,
    /// Process CPU seconds per query (all threads: lavapipe's workers included), when known.
    pub cpu_s_per_query: Option<f64>,
    /// Command submissions per query.
    pub submissions_per_query: f64,
    /// GPU → CPU readbacks per query (each a queue sync).
    pub readbacks_per_query: f64,
    /// Highest device memory in use during the timed queries, bytes.
    pub peak_device_bytes: u64,
    /// With `--kernels`: device seconds and dispatches per query of each kernel, most first.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub kernels: Vec<KernelShare>,
}

/// One kernel's share of a query (`--kernels`).
#[derive(Debug, serde::Serialize)]
pub struct KernelShare {
    /// Kernel label (`shader::entry[constants]`).
    pub kernel: String,
    /// Device seconds per query (wall from submit to completion).
    pub seconds_per_query: f64,
    /// Dispatches per query.
    pub dispatches_per_query: f64,
}

/// Runs `sccloc bench pipeline`.
pub fn run(a: PipelineBenchArgs) -> anyhow::Result<()> {
    let ctx = a.pipeline.gpu.open()?;
    let loc = a.pipeline.open_localizer(&ctx)?;
    let limit = a.data.limit.map(|l| l + a.warmup);
    let (region, queries) =
        load_dataset(&a.data.root, &a.data.region, &a.data.split, limit).with_context(|| format!("loading {} / {}", a.data.root.display(), a.data.region))?;
    anyhow::ensure!(
        queries.len() > a.warmup,
        "{} queries in {} / {}: none left to time after {} warm-up",
        queries.len(),
        a.data.root.display(),
        a.data.region,
        a.warmup
    );
    let opts = EvalOptions { prior: PriorSource::default(), ..Default::default() };
    let mut queries = queries.into_iter();
    for q in queries.by_ref().take(a.warmup) {
        evaluate_query(&loc, &region, q, &opts);
    }
    let timed: Vec<_> = queries.collect();
    let n = timed.len();
    ctx.alloc().reset_peak();
    ctx.profile_kernels(a.kernels);
    let (c0, cpu0, t0) = (ctx.counts(), process_cpu_seconds(), Instant::now());
    let records = if a.throughput {
        // Workers pull the next query as they finish one; at most THROUGHPUT_IN_FLIGHT at a time.
        let next = AtomicUsize::new(0);
        let slots: Vec<Mutex<Option<_>>> = timed.into_iter().map(|q| Mutex::new(Some(q))).collect();
        let done = Mutex::new(Vec::with_capacity(n));
        std::thread::scope(|s| {
            for _ in 0..THROUGHPUT_IN_FLIGHT.min(n) {
                s.spawn(|| loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(slot) = slots.get(i) else { break };
                    let Some(q) = slot.lock().unwrap_or_else(|e| e.into_inner()).take() else { continue };
                    let ev = evaluate_query(&loc, &region, q, &opts);
                    done.lock().unwrap_or_else(|e| e.into_inner()).push(ev.record);
                });
            }
        });
        done.into_inner().unwrap_or_else(|e| e.into_inner())
    } else {
        timed.into_iter().map(|q| evaluate_query(&loc, &region, q, &opts).record).collect()
    };
    let wall = t0.elapsed().as_secs_f64();
    let (c1, cpu1) = (ctx.counts(), process_cpu_seconds());
    let mut stages: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for r in &records {
        for (k, v) in &r.stage_time_s {
            stages.entry(k.clone()).or_default().push(*v);
        }
    }
    let per = |x: u64| x as f64 / n as f64;
    let report = PipelineBench {
        adapter: ctx.adapter_label(),
        queries: n,
        failures: records.iter().filter(|r| r.predicted.is_none()).count(),
        throughput_mode: a.throughput,
        latency_s: Spread::of(records.iter().map(|r| r.time_s).collect()),
        stage_s: stages.into_iter().map(|(k, v)| (k, Spread::of(v))).collect(),
        queries_per_s: n as f64 / wall.max(1e-9),
        cpu_s_per_query: cpu0.zip(cpu1).map(|(a, b)| (b - a) / n as f64),
        submissions_per_query: per(c1.submissions - c0.submissions),
        readbacks_per_query: per(c1.readbacks - c0.readbacks),
        peak_device_bytes: ctx.alloc().peak_bytes(),
        kernels: ctx
            .kernel_profile()
            .into_iter()
            .map(|(kernel, t)| KernelShare { kernel, seconds_per_query: t.seconds / n as f64, dispatches_per_query: t.dispatches as f64 / n as f64 })
            .collect(),
    };
    ctx.profile_kernels(false);
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    println!("adapter {}   queries {} ({} without a position){}", report.adapter, n, report.failures, if a.throughput { "   throughput mode" } else { "" });
    let row = |name: &str, s: &Spread| println!("{name:<14} {:>8.3} {:>8.3} {:>8.3} {:>8.3} {:>8.3}", s.min, s.p50, s.p90, s.max, s.mean);
    println!("{:<14} {:>8} {:>8} {:>8} {:>8} {:>8}   (seconds)", "", "min", "p50", "p90", "max", "mean");
    row("per query", &report.latency_s);
    for (k, s) in &report.stage_s {
        row(k, s);
    }
    println!("queries per second {:.3}   CPU s per query {}", report.queries_per_s, report.cpu_s_per_query.map_or("n/a".into(), |c| format!("{c:.2}")));
    println!(
        "submissions per query {:.1}   readbacks per query {:.1}   peak device memory {:.1} MiB",
        report.submissions_per_query,
        report.readbacks_per_query,
        report.peak_device_bytes as f64 / (1 << 20) as f64
    );
    if !report.kernels.is_empty() {
        let total: f64 = report.kernels.iter().map(|k| k.seconds_per_query).sum();
        println!("kernels (each dispatch alone): {total:.3} device s per query");
        println!("{:>9} {:>6} {:>10}  kernel", "s/query", "share", "dispatches");
        for k in &report.kernels {
            println!("{:>9.4} {:>5.1}% {:>10.1}  {}", k.seconds_per_query, 100.0 * k.seconds_per_query / total.max(1e-12), k.dispatches_per_query, k.kernel);
        }
    }
    Ok(())
}
