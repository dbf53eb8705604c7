//! `sccloc merge`: the output folders of `sccloc eval --shard I/N` merged into one run's.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Args;
use scc_loc::eval::store::check_out_dir;
use scc_loc::eval::{merge, OpenMode, ResultsStore};
use scc_loc::util::lock::OutLock;

use crate::eval::{exit_code, print_summary};

/// Arguments of `sccloc merge`.
#[derive(Args)]
pub struct MergeArgs {
    /// The shards' output folders (each `sccloc eval --shard I/N --out DIR` of one run).
    #[arg(required = true, value_name = "SHARD_DIR")]
    pub shards: Vec<PathBuf>,
    /// Folder for the merged results.csv, results.jsonl, summary.json, trajectory.geojson.
    #[arg(long)]
    pub out: PathBuf,
    /// Overwrite the results files of a non-empty --out.
    #[arg(long)]
    pub force: bool,
    /// Acc@R radii, metres, comma-separated (default: the shards' own).
    #[arg(long, value_delimiter = ',', value_name = "R1,R2,...")]
    pub acc_radii: Option<Vec<f64>>,
}

pub fn run(a: MergeArgs) -> anyhow::Result<ExitCode> {
    let mode = if a.force { OpenMode::Force } else { OpenMode::Fresh };
    // Held until the merge returns (see `sccloc eval`).
    let lock = OutLock::acquire(&a.out).with_context(|| format!("--out {}", a.out.display()))?;
    if let Some(note) = &lock.note {
        eprintln!("note: {note}");
    }
    check_out_dir(&a.out, mode)?;
    let m = merge(&a.shards)?;
    let mut run = m.run;
    if let Some(r) = a.acc_radii {
        crate::eval::check_radii(&r)?;
        run.params.acc_radii_m = r;
    }
    let retrieval_only = run.spec.retrieval_only;
    let (mut store, _) = ResultsStore::open(&a.out, mode, run)?;
    store.append_all(&m.records).with_context(|| format!("writing the merged records into {}", a.out.display()))?;
    let (summary, records) = store.finish(m.n_expected, m.complete, &m.adapters.join(", "))?;
    for note in &m.missing {
        eprintln!("warning: {note}: the merged summary is marked incomplete");
    }
    print_summary(&summary);
    println!("merged {} shards into {}", a.shards.len(), a.out.display());
    Ok(exit_code(&summary, &records, retrieval_only, None))
}
