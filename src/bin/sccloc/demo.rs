//! `sccloc demo`: the whole pipeline on the small scene shipped in `demo/scene` (simulated with
//! `sccloc simulate` from a pair of the multimodal image matching database; see demo/README.md).
//! No weights, no network.

use std::path::PathBuf;

use clap::Args;

use crate::common::{DatasetArgs, PipelineArgs};
use crate::eval::{self, EvalArgs};

/// Arguments of `sccloc demo`.
#[derive(Args)]
pub struct DemoArgs {
    /// The scene (default: the one shipped with the sources).
    #[arg(long)]
    pub root: Option<PathBuf>,
    /// Output folder (results and pictures).
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    #[command(flatten)]
    pub pipeline: PipelineArgs,
}

/// The shipped scene: `demo/scene` next to the binary's sources, or under the working folder.
fn default_root() -> PathBuf {
    let src = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("demo/scene");
    if src.exists() {
        src
    } else {
        PathBuf::from("demo/scene")
    }
}

pub fn run(a: DemoArgs) -> anyhow::Result<()> {
    let root = a.root.unwrap_or_else(default_root);
    anyhow::ensure!(root.join("Regions_params").exists(), "demo scene not found at {} (pass --root)", root.display());
    println!("scc-loc demo: weight-free SCC-Loc on {}", root.display());
    let t = std::time::Instant::now();
    // The demo's figures are the printed summary; its exit status is the command's, not the run's.
    let _ = eval::run(EvalArgs {
        data: DatasetArgs { root, region: "demo".into(), split: "test".into(), limit: None },
        out: a.out.clone(),
        // A demo is rerun as is: each run replaces the last one's results.
        resume: false,
        force: true,
        shard: None,
        acc_radii: vec![5.0, 10.0, 20.0],
        viz: Some(a.out.join("viz")),
        noise_yaw: 0.0,
        noise_pitch: 0.0,
        noise_height_percent: 0.0,
        noise_seed: 7,
        prior_offset: scc_loc::geo::prior::PRIOR_OFFSET_M,
        prior_seed: scc_loc::geo::prior::DEFAULT_PRIOR_SEED,
        ablation: false,
        retrieval_only: false,
        quiet: false,
        pipeline: a.pipeline,
    })?;
    println!("pictures in {}/viz; total {:.1} s", a.out.display(), t.elapsed().as_secs_f64());
    Ok(())
}
