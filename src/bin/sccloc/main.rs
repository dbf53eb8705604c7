//! `sccloc`: the scc-loc command line.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod bench;
mod build_db;
mod common;
mod demo;
mod embed;
mod eval;
mod gpu_args;
mod info;
mod localize;
mod r#match;
mod merge;
mod register;
mod serve;
mod simulate;
mod viz;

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
    /// Localize one frame (telemetry from the command line, the frame's XMP/EXIF tags and the
    /// split's metadata if it lists the frame).
    Localize(localize::LocalizeArgs),
    /// Run the weight-free pipeline on the small scene shipped in demo/scene and write pictures.
    Demo(demo::DemoArgs),
    /// DINOv2 embedding of one image: `--weights W.safetensors --image IMG [--size HxW]
    /// --out OUT.safetensors` writes cls, patch_tokens and gem (f32).
    Embed(embed::EmbedArgs),
    /// Evaluate the Localizer on a dataset in the authors' layout (results.csv/jsonl streamed per
    /// query, summary.json, trajectory.geojson); `--resume`, `--shard I/N`.
    #[command(after_help = eval::EXIT_CODES)]
    Eval(eval::EvalArgs),
    /// Merge the output folders of `sccloc eval --shard I/N` into one run's results and summary.
    #[command(after_help = eval::EXIT_CODES)]
    Merge(merge::MergeArgs),
    /// Build a dataset in the authors' layout from an image pair, with rendered query frames.
    Simulate(simulate::SimulateArgs),
    /// Benchmarks: `sccloc bench kernels [--json] [--iters N]`.
    Bench(bench::BenchArgs),
    /// Register a moving image onto a fixed one with weight-free structural features (prints
    /// the moving->fixed homography), or score every pair of an mmim-style `--dataset`.
    Register(register::RegisterArgs),
    /// Precompute the tile database of a region (DINOv2 GeM per map-fixed tile, heading bin
    /// and side) for `eval`/`localize --db`.
    BuildDb(build_db::BuildDbArgs),
    /// Serve localizations from one warm localizer: `--stdio` answers JSON lines (request: image,
    /// telemetry, prior, config overrides; answer: eval's results.jsonl record).
    Serve(serve::ServeArgs),
    /// Match one image pair: `--matcher roma` writes RoMa's warp and certainty (and `--matches N`
    /// sampled pixel matches), `--matcher structural` the weight-free matches, to safetensors.
    Match(r#match::MatchArgs),
}

/// Mesa's Vulkan drivers print "error: XDG_RUNTIME_DIR is invalid or not set in the environment."
/// (twice) when that variable is unset, which reads like a failure of a normal run; a compute-only
/// program needs no display runtime directory, so an unset or missing one points to the temporary
/// directory. Done first in `main`, while the process has one thread.
fn quiet_runtime_dir() {
    let ok = std::env::var_os("XDG_RUNTIME_DIR").is_some_and(|d| std::path::Path::new(&d).is_dir());
    if !ok {
        std::env::set_var("XDG_RUNTIME_DIR", std::env::temp_dir());
    }
}

/// `eval` and `merge` report through their exit code (eval::EXIT_CODES); an error before or
/// outside the run is a usage, input or setup error: 2.
fn with_exit_code(r: anyhow::Result<ExitCode>) -> anyhow::Result<ExitCode> {
    match r {
        Ok(c) => Ok(c),
        Err(e) => {
            // The cause chain on one line, without anyhow's backtrace: this is a user's error.
            eprintln!("Error: {e:#}");
            Ok(ExitCode::from(2))
        }
    }
}

fn main() -> anyhow::Result<ExitCode> {
    quiet_runtime_dir();
    let cli = Cli::parse();
    let done = |r: anyhow::Result<()>| r.map(|()| ExitCode::SUCCESS);
    match cli.command {
        Command::Eval(a) => with_exit_code(eval::run(a)),
        Command::Merge(a) => with_exit_code(merge::run(a)),
        Command::Info(a) => done(info::run(a)),
        Command::Embed(a) => done(embed::run(a)),
        Command::Localize(a) => done(localize::run(a)),
        Command::Demo(a) => done(demo::run(a)),
        Command::Simulate(a) => done(simulate::run(a)),
        Command::Bench(a) => done(bench::run(a)),
        Command::Register(a) => done(register::run(a)),
        Command::BuildDb(a) => done(build_db::run(a)),
        Command::Match(a) => done(r#match::run(a)),
        Command::Serve(a) => done(serve::run(a)),
    }
}
