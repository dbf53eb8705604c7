//! `sccloc match`: dense matching of one image pair, written as safetensors.
//!
//! `--matcher roma`: MINIMA-RoMa (the reference's `match` + `sample`): `warp` and `certainty`
//! in the reference's layout, and with `--matches N` the threshold-balanced sample in pixels.
//! `--matcher structural`: the weight-free structural registration's matches.

mod args;
mod output;
mod roma;
mod structural;

pub use args::{MatchArgs, MatcherKind};

/// Runs `sccloc match` with the matcher `a` names.
pub fn run(a: MatchArgs) -> anyhow::Result<()> {
    match a.matcher {
        MatcherKind::Structural => structural::run(&a),
        MatcherKind::Roma => roma::run(&a),
    }
}
