//! Shared test support: one GPU context per test binary, seeded random inputs, error metrics.
#![allow(dead_code)]

use std::sync::OnceLock;

use scc_loc::gpu::{GpuContext, GpuOptions};
use scc_loc::util::rng::Rng;

/// The test GPU context. GPU tests must fail, not skip, when no adapter is found (CI installs
/// lavapipe), so this panics with the library's explanation.
pub fn ctx() -> &'static GpuContext {
    static CTX: OnceLock<GpuContext> = OnceLock::new();
    CTX.get_or_init(|| match GpuContext::new(&GpuOptions::default()) {
        Ok(c) => {
            eprintln!("test adapter: {}", c.adapter_label());
            c
        }
        Err(e) => panic!("GPU tests need an adapter: {e}"),
    })
}

/// A generator with a fixed seed per test (derived from its name), so CI runs are reproducible.
/// `SCCLOC_TEST_SEED=N` replays another seed; `SCCLOC_TEST_SEED=random` draws a fresh one per run
/// (the opt-in randomised sweep); the seed is printed either way.
pub fn rng(test: &str) -> Rng {
    let seed = match std::env::var("SCCLOC_TEST_SEED").ok().as_deref() {
        Some("random") => std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(1),
        Some(s) => s.parse().unwrap_or_else(|_| panic!("SCCLOC_TEST_SEED must be a number or \"random\", got {s:?}")),
        None => 0,
    };
    eprintln!("{test}: seed {seed}");
    Rng::new(seed ^ fxhash(test))
}

fn fxhash(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ b as u64).wrapping_mul(0x1000_0000_01b3))
}

/// NaN bit pattern used to poison output buffers before a dispatch.
pub const POISON: u32 = 0x7fc0_0000;

/// max |a-b| / max(1, max |b|): the relative error the parity tests bound.
pub fn rel_err(got: &[f32], want: &[f32]) -> f32 {
    assert_eq!(got.len(), want.len(), "length mismatch");
    let scale = want.iter().fold(1.0f32, |m, &v| m.max(v.abs()));
    let mut worst = 0.0f32;
    for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
        if !g.is_finite() {
            panic!("element {i} is not finite ({g}); want {w}");
        }
        worst = worst.max((g - w).abs());
    }
    worst / scale
}

/// Asserts `rel_err(got, want) <= bound`, naming the kernel.
pub fn assert_close(kernel: &str, got: &[f32], want: &[f32], bound: f32) {
    let e = rel_err(got, want);
    eprintln!("{kernel}: relative error {e:.3e} (bound {bound:.1e})");
    assert!(e <= bound, "{kernel}: relative error {e:.3e} exceeds {bound:.1e}");
}

/// The mmim pairs' root: `SCCLOC_MMIM` when set (a fuller copy laid out `CATEGORY/PAIR/`), else
/// the repository's own `data/mmim` (docs/architecture.md §9).
pub fn mmim_root() -> std::path::PathBuf {
    match std::env::var_os("SCCLOC_MMIM") {
        Some(s) => std::path::PathBuf::from(s),
        None => std::path::PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/data/mmim")),
    }
}

/// The folder of one mmim pair, e.g. `mmim_pair("VIS_IR/VIS_IR_1")`, with `fixed.png`,
/// `moving.png` and `gt.json`. Panics with the place it looked when the pair is missing: tests
/// on real data fail rather than skip.
pub fn mmim_pair(pair: &str) -> std::path::PathBuf {
    let p = mmim_root().join(pair);
    assert!(
        p.join("gt.json").is_file(),
        "the mmim pair {pair} is missing at {} (the repository keeps it under data/mmim; SCCLOC_MMIM, when set, must point at a copy laid out CATEGORY/PAIR/)",
        p.display()
    );
    p
}
