//! `sccloc`: the scc-loc command line.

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
    /// Evaluate the Localizer on a dataset in the authors' layout (results.csv/jsonl, summary.json, trajectory.geojson).
    Eval(eval::EvalArgs),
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

fn main() -> anyhow::Result<()> {
    quiet_runtime_dir();
    let cli = Cli::parse();
    match cli.command {
        Command::Info(a) => info::run(a),
        Command::Embed(a) => embed::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Localize(a) => localize::run(a),
        Command::Demo(a) => demo::run(a),
        Command::Simulate(a) => simulate::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Register(a) => register::run(a),
        Command::BuildDb(a) => build_db::run(a),
        Command::Match(a) => r#match::run(a),
        Command::Serve(a) => serve::run(a),
    }
}
