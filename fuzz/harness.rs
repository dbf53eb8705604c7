//! What each fuzz target does with one input, shared by the targets (fuzz_targets/*.rs) and the
//! regression replay (tests/fuzz_regressions.rs), so both run the same library calls. Each
//! function returns the first error the library reported for the input, `Ok` when it parsed; a
//! panic is the failure the fuzzer looks for.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::OnceLock;

use scc_loc::config::{apply_overrides, load_file};
use scc_loc::geo::query::{load_metadata_csv, load_metadata_json};
use scc_loc::geo::raster::{read_ortho_window, Dsm, RasterFile, SampleType};
use scc_loc::geo::region::Region;
use scc_loc::geo::utm::UtmZone;
use scc_loc::model::weights::{SafetensorsFile, TensorSource, VarBuilder};
use scc_loc::model::DinoV2Config;
use scc_loc::pipeline::LocalizerConfig;

/// A fresh file name in this process's temp folder (the library reads paths, not bytes); the
/// counter keeps parallel test threads apart.
fn temp_file(stem: &str, ext: &str) -> PathBuf {
    static N: AtomicU64 = AtomicU64::new(0);
    let dir = std::env::temp_dir().join(format!("sccloc-fuzz-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    dir.join(format!("{stem}-{}.{ext}", N.fetch_add(1, Ordering::Relaxed) % 64))
}

fn written(stem: &str, ext: &str, data: &[u8]) -> Result<PathBuf, String> {
    let p = temp_file(stem, ext);
    std::fs::write(&p, data).map_err(|e| format!("{}: {e}", p.display()))?;
    Ok(p)
}

/// The GeoTIFF reader: header and georeference tags, then windows that straddle the raster's
/// edges read as raw samples, as an ortho window and as a DSM.
pub fn tiff(data: &[u8]) -> Result<(), String> {
    let path = written("tiff", "tif", data)?;
    let r = (|| {
        let mut f = RasterFile::open(&path).map_err(|e| e.to_string())?;
        let info = f.info().clone();
        let (w, h) = ((info.width as usize).min(40), (info.height as usize).min(40));
        f.read_window(-3, -2, w + 5, h + 4).map_err(|e| e.to_string())?;
        let ortho = read_ortho_window(&mut f, 1, 1, w, h);
        if let Some(t) = info.transform {
            Dsm::read(&mut f, t, 0, 0, w, h).map_err(|e| e.to_string())?.range();
        }
        // Only 8- and 16-bit maps are ortho-photos; for the others the refusal is the answer.
        match (ortho, info.sample_type) {
            (Ok(o), _) => {
                let _ = o.to_rgba8();
                Ok(())
            }
            (Err(e), SampleType::U8 | SampleType::U16) => Err(e.to_string()),
            (Err(_), _) => Ok(()),
        }
    })();
    let _ = std::fs::remove_file(&path);
    r
}

/// A scene root for [`region`]: `Regions_params/` for the input, `Data` linked to the demo
/// scene's rasters (which the seeds name).
fn region_root() -> &'static Path {
    static ROOT: OnceLock<PathBuf> = OnceLock::new();
    ROOT.get_or_init(|| {
        let root = std::env::temp_dir().join(format!("sccloc-fuzz-region-{}", std::process::id()));
        std::fs::create_dir_all(root.join("Regions_params")).expect("temp dir");
        let demo = Path::new(env!("CARGO_MANIFEST_DIR")).join("demo/scene/Data");
        let demo = if demo.exists() { demo } else { Path::new(env!("CARGO_MANIFEST_DIR")).join("../demo/scene/Data") };
        let link = root.join("Data");
        if !link.exists() {
            std::os::unix::fs::symlink(demo.canonicalize().expect("demo scene"), &link).expect("link");
        }
        root
    })
}

/// The region YAML parser (against the demo rasters), then the window reads a localization
/// makes from the parsed region.
pub fn region(data: &[u8]) -> Result<(), String> {
    static N: AtomicU64 = AtomicU64::new(0);
    let root = region_root();
    let name = format!("fz{}", N.fetch_add(1, Ordering::Relaxed) % 64);
    let yaml = String::from_utf8_lossy(data).replace("demo_", &format!("{name}_"));
    let path = root.join("Regions_params").join(format!("{name}.yaml"));
    std::fs::write(&path, yaml).map_err(|e| format!("{}: {e}", path.display()))?;
    let r = Region::load(root, &name).map_err(|e| e.to_string()).and_then(|r| {
        let _ = r.contains_map_pixel(1.0, 1.0);
        r.read_ortho(-5, -5, 32, 32).map_err(|e| e.to_string())?;
        r.read_dsm_for_map_window(10, 10, 32, 32, 5.0).map(drop).map_err(|e| e.to_string())
    });
    let _ = std::fs::remove_file(&path);
    r
}

/// The query metadata loaders, JSON and CSV, on the same bytes, then what the pipeline derives
/// from each entry that loads. `Ok` when one of the two reads the file with every entry valid;
/// else the first error.
pub fn metadata(data: &[u8]) -> Result<(), String> {
    let (json, csv) = (written("meta", "json", data)?, written("meta", "csv", data)?);
    let zone = UtmZone::parse("49N").expect("a valid zone");
    let mut first_err = None;
    let mut clean = false;
    for loaded in [load_metadata_json(&json), load_metadata_csv(&csv)] {
        let mut ok = true;
        match loaded {
            Err(e) => (ok, first_err) = (false, first_err.or(Some(e.to_string()))),
            Ok(entries) => {
                for m in entries {
                    match m.and_then(|m| m.validate().map(|_| m)) {
                        Ok(m) => {
                            let _ = (m.intrinsics(), m.gsd(), m.utm(zone));
                        }
                        Err(e) => (ok, first_err) = (false, first_err.or(Some(e.to_string()))),
                    }
                }
            }
        }
        clean |= ok;
    }
    let _ = (std::fs::remove_file(&json), std::fs::remove_file(&csv));
    match first_err {
        Some(e) if !clean => Err(e),
        _ => Ok(()),
    }
}

/// The safetensors reader: the header, every tensor as f32, the VarBuilder's shape-checked
/// reads, and the DINOv2 configuration inferred from the shapes.
pub fn safetensors(data: &[u8]) -> Result<(), String> {
    let path = written("st", "safetensors", data)?;
    let r = (|| {
        let f = SafetensorsFile::open(&path).map_err(|e| e.to_string())?;
        let _ = f.metadata();
        let mut first_err = None;
        for name in f.names() {
            if let Err(e) = f.read_f32(&name) {
                first_err = first_err.or(Some(e.to_string()));
            }
            let vb = VarBuilder::new(&f);
            if let Some(shape) = vb.shape_of(&name) {
                let _ = vb.get(&name, &shape);
            }
            let _ = vb.get(&name, &[1, 2]);
        }
        let _ = VarBuilder::new(&f).check_all_used();
        match DinoV2Config::infer(&f, None) {
            Ok(c) => {
                let _ = (c.tensor_shapes(), c.tokens(37, 37), c.flops(37, 37));
            }
            // A file with a class token is meant as a DINOv2 checkpoint: its refusal is the answer.
            Err(e) if f.names().iter().any(|n| n == "cls_token") => first_err = first_err.or(Some(e.to_string())),
            Err(_) => {}
        }
        first_err.map_or(Ok(()), Err)
    })();
    let _ = std::fs::remove_file(&path);
    r
}

/// The configuration loader: the first byte picks TOML (even) or YAML (odd), the text up to a
/// line `--` is the file, each line after it a `--set key.path=value`; then the range check.
pub fn config(data: &[u8]) -> Result<(), String> {
    let Some((&kind, rest)) = data.split_first() else { return Err("empty input".into()) };
    let text = std::str::from_utf8(rest).map_err(|e| e.to_string())?;
    let (file, sets) = text.split_once("\n--\n").unwrap_or((text, ""));
    let path = written("config", if kind & 1 == 0 { "toml" } else { "yaml" }, file.as_bytes())?;
    let r = load_file::<LocalizerConfig>(&path).map_err(|e| e.to_string()).and_then(|cfg| {
        let sets: Vec<String> = sets.lines().map(str::to_string).collect();
        let c = apply_overrides(&cfg, &sets).map_err(|e| e.to_string())?;
        c.seeded().validate().map_err(|e| e.to_string())?;
        c.validate().map_err(|e| e.to_string())
    });
    let _ = std::fs::remove_file(&path);
    r
}
