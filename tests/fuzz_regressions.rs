//! Replays every input the fuzzers found crashing (tests/fixtures/fuzz-regressions/<target>/)
//! through the same library calls as the fuzz targets (fuzz/harness.rs): none may panic, and
//! each must be reported as an error. The seed corpora (fuzz/corpus/<target>/seed-*) must not
//! panic either, and the seeds named `seed-*` without `-bad` must load.

#[path = "../fuzz/harness.rs"]
mod harness;

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::Path;

type Target = fn(&[u8]) -> Result<(), String>;

const TARGETS: [(&str, Target); 5] =
    [("tiff", harness::tiff), ("region", harness::region), ("metadata", harness::metadata), ("safetensors", harness::safetensors), ("config", harness::config)];

fn files(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut v: Vec<_> = std::fs::read_dir(dir).map(|d| d.flatten().map(|e| e.path()).filter(|p| p.is_file()).collect()).unwrap_or_default();
    v.sort();
    v
}

fn run(target: &str, f: Target, path: &Path) -> Result<(), String> {
    let data = std::fs::read(path).unwrap();
    catch_unwind(AssertUnwindSafe(|| f(&data))).unwrap_or_else(|_| panic!("{target}: {} panicked", path.display()))
}

#[test]
fn crashing_inputs_are_errors_not_panics() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/fuzz-regressions");
    let mut n = 0;
    for (target, f) in TARGETS {
        for path in files(&root.join(target)) {
            if path.extension().is_some_and(|e| e == "md") {
                continue;
            }
            let r = run(target, f, &path);
            assert!(r.is_err(), "{target}: {} loaded, expected an error", path.display());
            n += 1;
        }
    }
    assert!(n > 0, "no regression inputs under {}", root.display());
}

#[test]
fn seeds_load_without_panics() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/corpus");
    for (target, f) in TARGETS {
        let seeds: Vec<_> = files(&root.join(target)).into_iter().filter(|p| p.file_name().is_some_and(|n| n.to_string_lossy().starts_with("seed-"))).collect();
        assert!(!seeds.is_empty(), "{target}: no seeds");
        for path in seeds {
            let r = run(target, f, &path);
            let bad = path.file_name().is_some_and(|n| n.to_string_lossy().contains("-bad"));
            assert_eq!(r.is_err(), bad, "{target}: {}: {r:?}", path.display());
        }
    }
}
