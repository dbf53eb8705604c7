//! `sccloc eval`: the Localizer over a dataset in the authors' layout.

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use scc_loc::eval::run::{evaluate, EvalOptions, Evaluated};
use scc_loc::eval::{summarize, write_outputs, Summary};
use scc_loc::geo::prior::PriorSource;
use scc_loc::pipeline::{Localizer, LocalizerConfig};

use crate::common::PipelineArgs;
use crate::viz;

/// Arguments of `sccloc eval`.
#[derive(Args)]
pub struct EvalArgs {
    /// Dataset root (holds Regions_params/ and Data/).
    #[arg(long)]
    pub root: PathBuf,
    /// Region name (Regions_params/REGION.yaml).
    #[arg(long)]
    pub region: String,
    /// Split (Data/metadata/SPLIT_Thermal.json).
    #[arg(long, default_value = "test")]
    pub split: String,
    /// Evaluate at most K queries.
    #[arg(long)]
    pub limit: Option<usize>,
    /// Output folder for results.csv, results.jsonl, summary.json, trajectory.geojson.
    #[arg(long, default_value = "out/eval")]
    pub out: PathBuf,
    /// Write pictures per query into this folder.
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

fn run_once(a: &EvalArgs, loc: &Localizer<'_>, out: &std::path::Path, adapter: &str, peak: impl Fn() -> u64) -> anyhow::Result<(Summary, Vec<Evaluated>)> {
    let opts = EvalOptions {
        limit: a.limit,
        prior: PriorSource::Offset { max_offset_m: a.prior_offset, seed: a.prior_seed },
        noise_yaw_deg: a.noise_yaw,
        noise_pitch_deg: a.noise_pitch,
        noise_height_percent: a.noise_height_percent,
        noise_seed: a.noise_seed,
        viz: a.viz.is_some(),
        retrieval_only: a.retrieval_only,
    };
    let quiet = a.quiet;
    let retrieval_only = a.retrieval_only;
    let evs = evaluate(loc, &a.root, &a.region, &a.split, &opts, |i, n, r| {
        if !quiet {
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
            eprintln!("[{:>4}/{n}] {:<28} {status}  ({:.1} s){db}", i + 1, r.name, r.time_s);
            let _ = std::io::stderr().flush();
        }
    })
    .with_context(|| format!("evaluating region {} of {}", a.region, a.root.display()))?;
    let records: Vec<_> = evs.iter().map(|e| e.record.clone()).collect();
    let summary = summarize(&records, peak(), adapter);
    write_outputs(out, &records, &summary)?;
    if let Some(dir) = &a.viz {
        let region = scc_loc::geo::region::Region::load(&a.root, &a.region)?;
        for e in &evs {
            if let Some(l) = &e.localization {
                viz::write_query_pictures(dir, &region, &e.record, l)?;
            }
        }
    }
    Ok((summary, evs))
}

/// Prints the summary as a small table.
pub fn print_summary(s: &Summary) {
    println!("queries {}   failures {}", s.n_queries, s.failures);
    println!(
        "Recall@1/3/5/10  {:.1} / {:.1} / {:.1} / {:.1} %",
        s.recall_at.get("1").copied().unwrap_or(0.0),
        s.recall_at.get("3").copied().unwrap_or(0.0),
        s.recall_at.get("5").copied().unwrap_or(0.0),
        s.recall_at.get("10").copied().unwrap_or(0.0)
    );
    println!("Acc@5/10/20 m     {:.1} / {:.1} / {:.1} %", s.acc_at_5, s.acc_at_10, s.acc_at_20);
    println!("error             mean {:.2} ± {:.2} m, median {:.2} m (failures at 1000 m)", s.mean_error_m, s.sd_error_m, s.median_error_m);
    println!(
        "time per query    {:.2} s   peak device memory {:.1} MiB   adapter {}",
        s.time_per_query_s,
        s.peak_device_bytes as f64 / (1 << 20) as f64,
        s.adapter
    );
}

pub fn run(a: EvalArgs) -> anyhow::Result<()> {
    let ctx = a.pipeline.gpu.open()?;
    let cfg = a.pipeline.config()?;
    let backbone = a.pipeline.backbone(&ctx)?;
    let id = a.pipeline.backbone_id(&cfg)?;
    let adapter = ctx.adapter_label();
    if !a.ablation {
        ctx.alloc().reset_peak();
        let mut loc = a.pipeline.localizer(&ctx, cfg, backbone)?;
        if let Some(id) = id.clone() {
            loc = loc.with_backbone_id(id);
        }
        let (s, _) = run_once(&a, &loc, &a.out, &adapter, || ctx.alloc().peak_bytes())?;
        if a.retrieval_only {
            println!("retrieval only: the Acc@R and error figures below count every query as unlocalized");
        }
        print_summary(&s);
        println!("wrote {}", a.out.display());
        return Ok(());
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
    for (name, sgva, csatsf, cdraps) in grid {
        let mut c: LocalizerConfig = cfg.clone();
        c.sgva.enabled = sgva;
        c.csatsf.enabled = csatsf;
        c.cd_raps.enabled = cdraps;
        // CD-RAPS is the physically constrained refinement and the consensus selection together
        // (the paper's ablation times it as "iterative physics-constrained pose optimization").
        c.pose.constrained_refinement = cdraps;
        ctx.alloc().reset_peak();
        let mut loc = a.pipeline.localizer(&ctx, c, backbone.take())?;
        if let Some(id) = id.clone() {
            loc = loc.with_backbone_id(id);
        }
        let dir = a.out.join(name.replace([' ', '(', ')', '+'], "").to_lowercase());
        if !a.quiet {
            eprintln!("== ablation: {name}");
        }
        let (s, _) = run_once(&a, &loc, &dir, &adapter, || ctx.alloc().peak_bytes())?;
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
    }
    std::fs::create_dir_all(&a.out)?;
    let p = a.out.join("ablation.md");
    std::fs::write(&p, &table)?;
    println!("{table}");
    println!("wrote {}", p.display());
    Ok(())
}
