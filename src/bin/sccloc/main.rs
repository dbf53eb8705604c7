//! `sccloc`: the scc-loc command line.

use clap::{Parser, Subcommand};

mod common;
mod eval;
mod bench;
mod info;
mod viz;
mod simulate;

/// scc-loc: GNSS-denied UAV localization (SCC-Loc) on the GPU through wgpu.
#[derive(Parser)]
#[command(name = "sccloc", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print the GPU adapter, backend, limits and features; `--check` runs every kernel
    /// against its CPU reference.
    Info(info::InfoArgs),
    /// Evaluate the Localizer on a dataset in the authors' layout (results.csv/jsonl, summary.json, trajectory.geojson).
    Eval(eval::EvalArgs),
    /// Build a dataset in the authors' layout from an image pair, with rendered query frames.
    Simulate(simulate::SimulateArgs),
    /// Benchmarks: `sccloc bench kernels [--json] [--iters N]`.
    Bench(bench::BenchArgs),
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Info(a) => info::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Simulate(a) => simulate::run(a),
        Command::Bench(a) => bench::run(a),
    }
}
