//! `sccloc eval`: the Localizer over a dataset in the authors' layout, its outputs streamed into
//! `--out` as each query finishes (scc_loc::eval::store): resumable, shardable, interruptible.

use std::collections::HashSet;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

use anyhow::Context;
use clap::Args;
use scc_loc::eval::run::{evaluate_entry, load_dataset, load_truth_poses, query_name, EvalOptions};
use scc_loc::eval::store::check_out_dir;
use scc_loc::eval::{EvalParams, OpenMode, QueryRecord, ResultsStore, RunInfo, RunSpec, Shard, Summary};
use scc_loc::geo::prior::PriorSource;
use scc_loc::geo::region::Region;
use scc_loc::geo::GeoResult;
use scc_loc::pipeline::{Localizer, LocalizerConfig};
use scc_loc::util::lock::OutLock;

use crate::common::{DatasetArgs, PipelineArgs};
use crate::viz;

/// The exit codes of `sccloc eval` and `sccloc merge` (their `--help` and the README).
pub const EXIT_CODES: &str = "Exit codes: 0 every query localized (retrieval-only: retrieved); 1 some queries failed (the run is \
complete; merge: or a shard is incomplete or missing); 2 usage, input or setup error (bad arguments, config, dataset, \
--out, a resume of another run); 130 / 143 interrupted by SIGINT / SIGTERM (the query in flight finished, the summary \
of what is done written and marked \"complete\": false; rerun with --resume).";

/// Arguments of `sccloc eval`.
#[derive(Args)]
pub struct EvalArgs {
    #[command(flatten)]
    pub data: DatasetArgs,
    /// Output folder for results.csv, results.jsonl (appended per query), run.json, summary.json,
    /// trajectory.geojson. Created if missing; a fresh run refuses a non-empty one.
    #[arg(long, default_value = "out/eval")]
    pub out: PathBuf,
    /// Continue the run in --out: queries it already recorded (under the same configuration,
    /// overrides, seeds and dataset: the run fingerprint) are skipped; another fingerprint is an error.
    #[arg(long, conflicts_with = "force")]
    pub resume: bool,
    /// Start over in a non-empty --out (its results files are removed, other files kept).
    #[arg(long)]
    pub force: bool,
    /// Evaluate only shard I of N (1-based): the queries whose name hashes to it, whatever their
    /// order. Applied after --limit; merge the N folders with `sccloc merge`.
    #[arg(long, value_name = "I/N")]
    pub shard: Option<Shard>,
    /// Acc@R radii, metres, comma-separated (summary.json `acc_at`).
    #[arg(long, value_delimiter = ',', default_values_t = [5.0, 10.0, 20.0], value_name = "R1,R2,...")]
    pub acc_radii: Vec<f64>,
    /// Write pictures per query into this folder (each as its query finishes).
    #[arg(long)]
    pub viz: Option<PathBuf>,
    /// Uniform yaw noise added to the telemetry, ± degrees.
    #[arg(long, default_value_t = 0.0)]
    pub noise_yaw: f64,
    /// Uniform pitch noise added to the telemetry, ± degrees.
    #[arg(long, default_value_t = 0.0)]
    pub noise_pitch: f64,
    /// Uniform height noise added to the telemetry, ± percent of the height above the view centre.
    #[arg(long, default_value_t = 0.0)]
    pub noise_height_percent: f64,
    /// Seed of the telemetry noise.
    #[arg(long, default_value_t = 7)]
    pub noise_seed: u64,
    /// Half-width of the uniform prior offset per axis, metres (authors: 120).
    #[arg(long, default_value_t = scc_loc::geo::prior::PRIOR_OFFSET_M)]
    pub prior_offset: f64,
    /// Seed of the prior offset.
    #[arg(long, default_value_t = scc_loc::geo::prior::DEFAULT_PRIOR_SEED)]
    pub prior_seed: u64,
    /// Run the paper's ablation grid (SGVA, C-SATSF, CD-RAPS each on/off) and write ablation.md.
    #[arg(long)]
    pub ablation: bool,
    /// Stop after retrieval and report Recall@N only (no matching, pose or selection: fast).
    #[arg(long, conflicts_with_all = ["ablation", "viz"])]
    pub retrieval_only: bool,
    /// Print no progress.
    #[arg(long, short)]
    pub quiet: bool,
    #[command(flatten)]
    pub pipeline: PipelineArgs,
}

/// Acc@R radii must be positive and finite.
pub fn check_radii(r: &[f64]) -> anyhow::Result<()> {
    anyhow::ensure!(!r.is_empty(), "--acc-radii needs at least one radius");
    for &x in r {
        anyhow::ensure!(x.is_finite() && x > 0.0, "--acc-radii: {x} is not a positive number of metres");
    }
    Ok(())
}

/// SIGINT / SIGTERM seen: the run stops before its next query. A second signal ends the process
/// at once (signal-hook's conditional shutdown), for a query that takes too long to finish.
struct Stop {
    flags: Vec<(i32, Arc<AtomicBool>)>,
}

impl Stop {
    fn install() -> anyhow::Result<Self> {
        use signal_hook::consts::{SIGINT, SIGTERM};
        let mut flags = Vec::new();
        for sig in [SIGINT, SIGTERM] {
            let f = Arc::new(AtomicBool::new(false));
            // Registered first, so it sees the flag still false on the first signal.
            signal_hook::flag::register_conditional_shutdown(sig, 128 + sig, f.clone()).context("installing the signal handlers")?;
            signal_hook::flag::register(sig, f.clone()).context("installing the signal handlers")?;
            flags.push((sig, f));
        }
        Ok(Self { flags })
    }

    /// The signal received, if any.
    fn signal(&self) -> Option<i32> {
        self.flags.iter().find(|(_, f)| f.load(Ordering::SeqCst)).map(|(s, _)| *s)
    }
}

/// The process exit code for a finished (or interrupted) run; see [`EXIT_CODES`].
pub fn exit_code(s: &Summary, records: &[QueryRecord], retrieval_only: bool, signal: Option<i32>) -> ExitCode {
    if let Some(sig) = signal {
        return ExitCode::from((128 + sig).clamp(1, 255) as u8);
    }
    if !s.complete || records.iter().any(|r| r.failed(retrieval_only)) {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    }
}

fn mode(a: &EvalArgs) -> OpenMode {
    if a.resume {
        OpenMode::Resume
    } else if a.force {
        OpenMode::Force
    } else {
        OpenMode::Fresh
    }
}

fn path_text(p: &Path) -> String {
    p.display().to_string()
}

/// What decides this run's results under `cfg` (the fingerprint's input).
fn spec(a: &EvalArgs, cfg: &LocalizerConfig) -> anyhow::Result<RunSpec> {
    let root = std::fs::canonicalize(&a.data.root).unwrap_or_else(|_| a.data.root.clone());
    Ok(RunSpec {
        root: path_text(&root),
        region: a.data.region.clone(),
        split: a.data.split.clone(),
        config: serde_json::to_value(cfg).context("serialising the configuration")?,
        config_file: a.pipeline.config.as_deref().map(path_text),
        overrides: a.pipeline.set.clone(),
        weights: a.pipeline.weights.as_deref().map(path_text),
        roma_weights: a.pipeline.roma_weights.as_deref().map(path_text),
        f16: a.pipeline.f16,
        prior_offset_m: a.prior_offset,
        prior_seed: a.prior_seed,
        noise_yaw_deg: a.noise_yaw,
        noise_pitch_deg: a.noise_pitch,
        noise_height_percent: a.noise_height_percent,
        noise_seed: a.noise_seed,
        retrieval_only: a.retrieval_only,
    })
}

/// Per-query progress: a plain line each (with rate and ETA), under an indicatif bar when
/// stderr is a terminal; nothing with `--quiet`.
struct Progress {
    bar: Option<indicatif::ProgressBar>,
    quiet: bool,
    t0: Instant,
    done: usize,
    todo: usize,
}

impl Progress {
    fn new(quiet: bool, todo: usize) -> Self {
        let bar = (!quiet && std::io::stderr().is_terminal()).then(|| {
            let b = indicatif::ProgressBar::new(todo as u64);
            if let Ok(style) = indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} queries, {per_sec}, ETA {eta}") {
                b.set_style(style);
            }
            b
        });
        Self { bar, quiet, t0: Instant::now(), done: 0, todo }
    }

    fn line(&mut self, i: usize, n: usize, r: &QueryRecord, retrieval_only: bool) {
        self.done += 1;
        if self.quiet {
            return;
        }
        let status = match (r.error_m, &r.error) {
            (Some(e), _) => format!("error {e:8.2} m"),
            (None, Some(err)) => format!("FAILED: {err}"),
            (None, None) if retrieval_only => {
                let hit = r.pde_ranked.iter().position(|&p| p < scc_loc::eval::PDE_HIT);
                format!("best PDE {:.2}, first hit at rank {}", r.best_pde().unwrap_or(f64::NAN), hit.map_or("-".into(), |h| (h + 1).to_string()))
            }
            (None, None) => "no estimate".into(),
        };
        let db = match &r.database {
            Some(u) if u.used => "  [db]".to_string(),
            Some(u) => format!("  [db not used: {}]", u.note.as_deref().unwrap_or("?")),
            None => String::new(),
        };
        let per = self.t0.elapsed().as_secs_f64() / self.done as f64;
        let eta = per * (self.todo - self.done) as f64;
        let line = format!("[{:>4}/{n}] {:<28} {status}  ({:.1} s){db}  {:.2} s/query, ETA {:.0} s", i + 1, r.name, r.time_s, per, eta);
        match &self.bar {
            Some(b) => {
                b.println(line);
                b.inc(1);
            }
            None => {
                eprintln!("{line}");
                let _ = std::io::stderr().flush();
            }
        }
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

/// One run's outcome.
struct Outcome {
    summary: Summary,
    records: Vec<QueryRecord>,
    signal: Option<i32>,
}

/// Evaluates the queries of `store`'s run not yet recorded there, appending each record as it
/// finishes, then writes the summary from the records on disk.
#[allow(clippy::too_many_arguments)]
fn run_queries(
    a: &EvalArgs,
    loc: &Localizer<'_>,
    region: &Region,
    queries: Vec<GeoResult<scc_loc::geo::query::Query>>,
    mut store: ResultsStore,
    done: Vec<QueryRecord>,
    stop: &Stop,
    adapter: &str,
    peak: impl Fn() -> u64,
) -> anyhow::Result<Outcome> {
    let opts = EvalOptions {
        limit: a.data.limit,
        prior: PriorSource::Offset { max_offset_m: a.prior_offset, seed: a.prior_seed },
        noise_yaw_deg: a.noise_yaw,
        noise_pitch_deg: a.noise_pitch,
        noise_height_percent: a.noise_height_percent,
        noise_seed: a.noise_seed,
        viz: a.viz.is_some(),
        retrieval_only: a.retrieval_only,
        truth_poses: load_truth_poses(&a.data.root, &a.data.split, &a.data.region).context("reading the dataset's ground truth")?,
    };
    let recorded: HashSet<String> = done.iter().map(|r| r.name.clone()).collect();
    // Queries asked for: this shard's, and whatever an earlier session recorded.
    let mut expected = recorded.clone();
    let mut todo = Vec::new();
    for (i, q) in queries.into_iter().enumerate() {
        let name = query_name(&q, i);
        if a.shard.is_some_and(|s| !s.contains(&name)) {
            continue;
        }
        expected.insert(name.clone());
        if !recorded.contains(&name) {
            todo.push((i, q));
        }
    }
    let n = expected.len();
    if !a.quiet && !recorded.is_empty() {
        eprintln!("resuming {}: {} of {n} queries already recorded", store.dir().display(), recorded.len());
    }
    let mut progress = Progress::new(a.quiet, todo.len());
    let mut signal = None;
    for (k, (i, q)) in todo.into_iter().enumerate() {
        if let Some(s) = stop.signal() {
            signal = Some(s);
            break;
        }
        let mut ev = evaluate_entry(loc, region, i, q, &opts);
        ev.record.peak_device_bytes = peak();
        store.append(&ev.record)?;
        if let (Some(dir), Some(l)) = (&a.viz, &ev.localization) {
            viz::write_query_pictures(dir, region, &ev.record, l).with_context(|| format!("writing the pictures of {}", ev.record.name))?;
        }
        progress.line(recorded.len() + k, n, &ev.record, a.retrieval_only);
    }
    // A signal during the last query still marks the run interrupted, though nothing was lost.
    let signal = signal.or_else(|| stop.signal());
    drop(progress);
    let (summary, records) = store.finish(n, signal.is_none(), adapter)?;
    if let Some(s) = signal {
        eprintln!("interrupted by signal {s}: {} of {n} queries recorded in {}; rerun with --resume to finish", summary.n_queries, store.dir().display());
    }
    Ok(Outcome { summary, records, signal })
}

/// Prints the summary as a small table.
pub fn print_summary(s: &Summary) {
    let state = if s.complete { String::new() } else { format!("   INCOMPLETE ({} of {} asked for)", s.n_queries, s.n_expected) };
    println!("queries {}   failures {}{state}", s.n_queries, s.failures);
    if !s.failures_by_reason.is_empty() {
        // Most frequent first; ties by name, so the table is stable.
        let mut by: Vec<(&String, &usize)> = s.failures_by_reason.iter().collect();
        by.sort_by(|a, b| b.1.cmp(a.1).then(a.0.cmp(b.0)));
        let parts: Vec<String> = by.iter().map(|(k, v)| format!("{k} {v}")).collect();
        println!("failures by reason  {}", parts.join(", "));
    }
    println!(
        "Recall@1/3/5/10  {:.1} / {:.1} / {:.1} / {:.1} %",
        s.recall_at.get("1").copied().unwrap_or(0.0),
        s.recall_at.get("3").copied().unwrap_or(0.0),
        s.recall_at.get("5").copied().unwrap_or(0.0),
        s.recall_at.get("10").copied().unwrap_or(0.0)
    );
    let mut radii: Vec<(f64, f64)> = s.acc_at.iter().map(|(k, v)| (k.parse().unwrap_or(f64::NAN), *v)).collect();
    radii.sort_by(|a, b| a.0.total_cmp(&b.0));
    let keys: Vec<String> = radii.iter().map(|(r, _)| format!("{r}")).collect();
    let vals: Vec<String> = radii.iter().map(|(_, v)| format!("{v:.1}")).collect();
    println!("Acc@{} m  {} %", keys.join("/"), vals.join(" / "));
    println!("error             mean {:.2} ± {:.2} m, median {:.2} m (failures at 1000 m)", s.mean_error_m, s.sd_error_m, s.median_error_m);
    for (what, unit, e) in [("yaw", "°", &s.yaw_error_deg), ("pitch", "°", &s.pitch_error_deg), ("altitude", " m", &s.alt_error_m)] {
        if let Some(e) = e {
            println!(
                "{what:<8} error    mean |e| {:.2}{unit}, median {:.2}{unit}, max {:.2}{unit}, bias {:+.2}{unit} ({} queries)",
                e.mean_abs, e.median_abs, e.max_abs, e.mean, e.n
            );
        }
    }
    println!(
        "time per query    {:.2} s   peak device memory {:.1} MiB   adapter {}",
        s.time_per_query_s,
        s.peak_device_bytes as f64 / (1 << 20) as f64,
        s.adapter
    );
}

pub fn run(a: EvalArgs) -> anyhow::Result<ExitCode> {
    check_radii(&a.acc_radii)?;
    let params = EvalParams { acc_radii_m: a.acc_radii.clone() };
    let cfg = a.pipeline.config()?;
    let mode = mode(&a);
    // Everything about --out and the dataset is checked before the GPU and the weights load. The
    // lock comes first: two runs must not both find the folder empty. It is released when this
    // function returns, on a signal too; a second signal ends the process and leaves a stale
    // lock, which the next run takes over.
    let lock = OutLock::acquire(&a.out).with_context(|| format!("--out {}", a.out.display()))?;
    if let Some(note) = &lock.note {
        eprintln!("note: {note}");
    }
    check_out_dir(&a.out, mode).with_context(|| format!("--out {}", a.out.display()))?;
    let load = || {
        load_dataset(&a.data.root, &a.data.region, &a.data.split, a.data.limit)
            .with_context(|| format!("loading region {} of {}", a.data.region, a.data.root.display()))
    };
    let mut loaded = Some(load()?);
    let first = if a.ablation { None } else { Some(ResultsStore::open(&a.out, mode, RunInfo::new(spec(&a, &cfg)?, a.shard, params.clone()))?) };
    let stop = Stop::install()?;
    let ctx = a.pipeline.gpu.open()?;
    let backbone = a.pipeline.backbone(&ctx)?;
    let id = a.pipeline.backbone_id(&cfg)?;
    let adapter = ctx.adapter_label();
    if let Some((store, done)) = first {
        ctx.alloc().reset_peak();
        let mut loc = a.pipeline.localizer(&ctx, cfg, backbone)?;
        if let Some(id) = id.clone() {
            loc = loc.with_backbone_id(id);
        }
        let (region, queries) = loaded.take().context("the dataset is loaded once")?;
        let o = run_queries(&a, &loc, &region, queries, store, done, &stop, &adapter, || ctx.alloc().peak_bytes())?;
        if a.retrieval_only {
            println!("retrieval only: the Acc@R and error figures below count every query as unlocalized");
        }
        print_summary(&o.summary);
        println!("wrote {}", a.out.display());
        return Ok(exit_code(&o.summary, &o.records, a.retrieval_only, o.signal));
    }
    // The paper's ablation grid (its Table "ablation_study": each module alone, each pair, all
    // three), with the all-off baseline first.
    let grid: [(&str, bool, bool, bool); 8] = [
        ("baseline", false, false, false),
        ("+SGVA", true, false, false),
        ("+C-SATSF", false, true, false),
        ("+CD-RAPS", false, false, true),
        ("+SGVA +C-SATSF", true, true, false),
        ("+SGVA +CD-RAPS", true, false, true),
        ("+C-SATSF +CD-RAPS", false, true, true),
        ("SCC-Loc (all)", true, true, true),
    ];
    let mut table = String::from("| setting | SGVA | C-SATSF | CD-RAPS | Recall@5 | Acc@5 | Acc@10 | Acc@20 | mean ± SD (m) | median (m) | s/query |\n|---|---|---|---|---|---|---|---|---|---|---|\n");
    let mut backbone = backbone;
    let mut code = ExitCode::SUCCESS;
    for (name, sgva, csatsf, cdraps) in grid {
        let mut c: LocalizerConfig = cfg.clone();
        c.sgva.enabled = sgva;
        c.csatsf.enabled = csatsf;
        c.cd_raps.enabled = cdraps;
        // CD-RAPS is the physically constrained refinement and the consensus selection together
        // (the paper's ablation times it as "iterative physics-constrained pose optimization").
        c.pose.constrained_refinement = cdraps;
        let dir = a.out.join(name.replace([' ', '(', ')', '+'], "").to_lowercase());
        // Each setting is a run of its own (its own fingerprint), resumable on its own.
        let (store, done) = ResultsStore::open(&dir, mode, RunInfo::new(spec(&a, &c)?, a.shard, params.clone()))?;
        ctx.alloc().reset_peak();
        let mut loc = a.pipeline.localizer(&ctx, c, backbone.take())?;
        if let Some(id) = id.clone() {
            loc = loc.with_backbone_id(id);
        }
        if !a.quiet {
            eprintln!("== ablation: {name}");
        }
        // Each setting reads the dataset afresh (a run consumes its queries).
        let (region, queries) = match loaded.take() {
            Some(d) => d,
            None => load()?,
        };
        let o = run_queries(&a, &loc, &region, queries, store, done, &stop, &adapter, || ctx.alloc().peak_bytes())?;
        let s = &o.summary;
        let on = |b: bool| if b { "✓" } else { "" };
        table.push_str(&format!(
            "| {name} | {} | {} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.2} ± {:.2} | {:.2} | {:.2} |\n",
            on(sgva),
            on(csatsf),
            on(cdraps),
            s.recall_at.get("5").copied().unwrap_or(0.0),
            s.acc_at_5,
            s.acc_at_10,
            s.acc_at_20,
            s.mean_error_m,
            s.sd_error_m,
            s.median_error_m,
            s.time_per_query_s
        ));
        backbone = loc.into_backbone();
        if o.signal.is_some() {
            return Ok(exit_code(&o.summary, &o.records, a.retrieval_only, o.signal));
        }
        if exit_code(&o.summary, &o.records, a.retrieval_only, None) != ExitCode::SUCCESS {
            code = ExitCode::from(1);
        }
    }
    let p = a.out.join("ablation.md");
    scc_loc::util::fs::write_atomic(&p, table.as_bytes())?;
    println!("{table}");
    println!("wrote {}", p.display());
    Ok(code)
}
