//! Bad inputs a careless user gives (copies of the demo scene with one thing broken, corrupt
//! files, impossible telemetry and settings): each is a clear error that names the input and
//! what is wrong, never a panic or an allocation abort.

#[path = "common/mod.rs"]
mod common;

use std::path::{Path, PathBuf};

use scc_loc::config::{apply_overrides, load_file};
use scc_loc::geo::query::{load_metadata_json, QueryMeta};
use scc_loc::geo::region::Region;
use scc_loc::imaging::load_image;
use scc_loc::pipeline::{FailureReason, Localizer, LocalizerConfig, PipelineError, QueryInput};

fn demo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("demo/scene")
}

/// The demo's region, its first query's metadata and frame.
fn demo_query() -> (Region, QueryMeta, scc_loc::imaging::ImageF32) {
    let root = demo();
    let region = Region::load(&root, "demo").unwrap();
    let text = std::fs::read_to_string(root.join("Data/metadata/test_Thermal.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let meta = QueryMeta::from_json(&v[0], 0).unwrap();
    let image = load_image(root.join(meta.name.trim_start_matches("./"))).unwrap();
    (region, meta, image)
}

/// A fresh copy of the demo scene's region file and rasters under a temporary root, with the
/// region YAML rewritten by `edit`.
fn scene_with_yaml(case: &str, edit: impl Fn(&str) -> String) -> PathBuf {
    let root = std::env::temp_dir().join(format!("sccloc_bad_{case}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    std::fs::create_dir_all(root.join("Regions_params")).unwrap();
    std::fs::create_dir_all(root.join("Data/Reference_map/demo")).unwrap();
    for f in ["ref.tif", "dsm.tif"] {
        std::fs::copy(demo().join("Data/Reference_map/demo").join(f), root.join("Data/Reference_map/demo").join(f)).unwrap();
    }
    let yaml = std::fs::read_to_string(demo().join("Regions_params/demo.yaml")).unwrap();
    std::fs::write(root.join("Regions_params/demo.yaml"), edit(&yaml)).unwrap();
    root
}

fn region_error(case: &str, edit: impl Fn(&str) -> String) -> String {
    let root = scene_with_yaml(case, edit);
    let e = Region::load(&root, "demo").err().unwrap_or_else(|| panic!("{case}: the region loaded"));
    let _ = std::fs::remove_dir_all(&root);
    e.to_string()
}

fn replace_key(yaml: &str, key: &str, value: &str) -> String {
    yaml.lines().map(|l| if l.starts_with(&format!("{key}:")) { format!("{key}: {value}") } else { l.to_string() }).collect::<Vec<_>>().join("\n")
}

#[test]
fn region_keys_out_of_range_are_named_before_any_allocation() {
    for (key, value) in [
        ("demo_HIGH_DSM_resolution", "0.00001"),
        ("demo_HIGH_REF_resolution", "0.00001"),
        ("demo_HIGH_REF_resolution", "-0.5"),
        ("demo_HIGH_REF_resolution", ".nan"),
        ("demo_HIGH_DSM_resolution", "1e9"),
        ("demo_HIGH_REF_initialX", ".inf"),
        ("demo_HIGH_REF_initialY", ".nan"),
    ] {
        let e = region_error("range", |y| replace_key(y, key, value));
        assert!(e.contains(key), "{key} = {value}: {e}");
    }
}

#[test]
fn region_zone_disagreeing_with_the_geotiff_is_an_error() {
    // The demo rasters carry EPSG 32649 (49N).
    let e = region_error("zone", |y| replace_key(y, "demo_UTM_SYSTEM", "50N"));
    assert!(e.contains("UTM_SYSTEM") && e.contains("32649") && e.contains("32650"), "{e}");
}

#[test]
fn region_files_missing_or_corrupt_name_the_file() {
    let e = region_error("missing", |y| y.replace("./Data/Reference_map/demo/ref.tif", "./Data/Reference_map/demo/none.tif"));
    assert!(e.contains("none.tif"), "{e}");
    let root = scene_with_yaml("corrupt", |y| y.to_string());
    std::fs::write(root.join("Data/Reference_map/demo/dsm.tif"), b"II*\0garbage").unwrap();
    let e = Region::load(&root, "demo").expect_err("corrupt DSM loaded").to_string();
    assert!(e.contains("dsm.tif"), "{e}");
    std::fs::write(root.join("Regions_params/demo.yaml"), "demo_UTM_SYSTEM: [unclosed").unwrap();
    let e = Region::load(&root, "demo").expect_err("bad YAML loaded").to_string();
    assert!(e.contains("demo.yaml"), "{e}");
    let _ = std::fs::remove_dir_all(&root);
}

fn meta_error(field: &str, value: serde_json::Value) -> String {
    let text = std::fs::read_to_string(demo().join("Data/metadata/test_Thermal.json")).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v[0][field] = value;
    QueryMeta::from_json(&v[0], 0).err().unwrap_or_else(|| panic!("{field}: accepted")).to_string()
}

#[test]
fn impossible_telemetry_names_the_field_and_value() {
    for (field, value) in [
        ("yaw", serde_json::json!(1e308)),
        ("yaw", serde_json::json!("nan")),
        ("pitch", serde_json::json!(5.0)),
        ("pitch", serde_json::json!(-91.0)),
        ("roll", serde_json::json!(720.0)),
        ("rel_height", serde_json::json!(0.0)),
        ("rel_height", serde_json::json!(1e7)),
        ("cam_size", serde_json::json!(-1.0)),
        ("focal_len", serde_json::json!(1e6)),
        ("width", serde_json::json!(0)),
        ("width", serde_json::json!(1_000_000)),
        ("height", serde_json::json!(12.5)),
        ("lat", serde_json::json!(89.0)),
        ("lon", serde_json::json!(null)),
    ] {
        let e = meta_error(field, value.clone());
        assert!(e.contains(field), "{field} = {value}: {e}");
    }
}

#[test]
fn metadata_files_that_are_not_lists_are_errors() {
    let dir = std::env::temp_dir().join(format!("sccloc_bad_meta_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("m.json");
    for text in ["", "{\"name\": 1}", "[1, 2", "null"] {
        std::fs::write(&p, text).unwrap();
        let r = load_metadata_json(&p);
        let e = match r {
            Err(e) => e.to_string(),
            Ok(entries) => entries.into_iter().find_map(|e| e.err()).map(|e| e.to_string()).unwrap_or_default(),
        };
        assert!(e.contains("m.json") || e.contains("#0") || e.contains("name"), "{text:?}: {e:?}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

#[test]
fn frames_corrupt_truncated_huge_or_misnamed_are_named_errors() {
    let dir = std::env::temp_dir().join(format!("sccloc_bad_frames_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let frame = std::fs::read(demo().join("Data/Thermal-UAV/test/demo/p1/Thermal/SIM_0001.JPG")).unwrap();
    // Truncated JPEG: the decoder alone would fill the rest in grey.
    let p = write(&dir, "cut.JPG", &frame[..frame.len() / 2]);
    let e = load_image(&p).unwrap_err().to_string();
    assert!(e.contains("cut.JPG") && e.contains("truncated"), "{e}");
    // Zero bytes, and text named .JPG.
    for (name, bytes) in [("empty.JPG", &b""[..]), ("text.JPG", &b"not an image at all"[..])] {
        let p = write(&dir, name, bytes);
        let e = load_image(&p).unwrap_err().to_string();
        assert!(e.contains(name), "{e}");
        assert_eq!(bytes.is_empty(), e.contains("empty (0 bytes)"), "{e}");
    }
    // A PNG named .JPG is read by its content.
    let img = image::GrayImage::from_pixel(40, 32, image::Luma([90u8]));
    let p = dir.join("png_named.JPG");
    img.save_with_format(&p, image::ImageFormat::Png).unwrap();
    assert_eq!(load_image(&p).unwrap().width, 40);
    // A decompression bomb: a small PNG claiming a frame beyond the decoder's limit.
    let bomb = image::GrayImage::new(scc_loc::imaging::MAX_DECODE_SIDE_PX + 1, 8);
    let p = dir.join("bomb.png");
    bomb.save(&p).unwrap();
    let e = load_image(&p).unwrap_err().to_string();
    assert!(e.contains("bomb.png"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn config_files_and_overrides_name_the_bad_key() {
    let dir = std::env::temp_dir().join(format!("sccloc_bad_cfg_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // The README's own example: a section with one field.
    let p = write(&dir, "ok.toml", b"[cd_raps]\nd_max_m = 25.0\n");
    let c: LocalizerConfig = load_file(&p).unwrap();
    assert_eq!(c.cd_raps.d_max_m, 25.0);
    assert_eq!(c.cd_raps.tau, LocalizerConfig::default().cd_raps.tau);
    let p = write(&dir, "typo.toml", b"[retrieval]\ntop_nn = 5\n");
    let e = load_file::<LocalizerConfig>(&p).unwrap_err().to_string();
    assert!(e.contains("top_nn") && e.contains("top_n"), "{e}");
    let p = write(&dir, "typo.yaml", b"sgva:\n  alhpa: 0.3\n");
    let e = load_file::<LocalizerConfig>(&p).unwrap_err().to_string();
    assert!(e.contains("alhpa") && e.contains("sgva"), "{e}");
    let p = write(&dir, "type.toml", b"[retrieval]\ntop_n = \"five\"\n");
    assert!(load_file::<LocalizerConfig>(&p).is_err());
    let e = apply_overrides(&LocalizerConfig::default(), &["retrieval.top_nn=3".into()]).unwrap_err().to_string();
    assert!(e.contains("top_nn"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn settings_out_of_range_fail_before_any_work() {
    let ctx = common::ctx();
    for set in ["retrieval.top_n=0", "search.side_m=1e12", "matching.num_matches=0", "tiles.min_valid=2"] {
        let cfg = apply_overrides(&LocalizerConfig::default(), &[set.into()]).unwrap();
        match Localizer::new(ctx, cfg, None) {
            Err(PipelineError::Config(e)) => assert!(e.to_string().contains(set.split('=').next().unwrap()), "{set}: {e}"),
            Err(e) => panic!("{set}: {e}"),
            Ok(_) => panic!("{set}: accepted"),
        }
    }
}

#[test]
fn near_horizon_pitch_and_oversized_frames_are_refused_by_name() {
    let ctx = common::ctx();
    let (region, meta, image) = demo_query();
    let loc = Localizer::new(ctx, LocalizerConfig::default(), None).unwrap();
    let (e, n) = region.map_pixel_to_utm(250.0, 250.0);
    let run = |meta: QueryMeta, image| loc.localize(&region, &QueryInput { name: "bad".into(), image, meta, prior: (e, n) }, false).error.unwrap_or_default();
    // Pitch −0.001°: the footprint reaches past the horizon.
    let err = run(QueryMeta { pitch: -0.001, ..meta.clone() }, image.clone());
    assert!(err.contains("pitch") && err.contains("horizon"), "{err}");
    // A frame larger than the metadata says (what a decompression bomb looks like once decoded).
    let err = run(QueryMeta { width: meta.width / 2, height: meta.height / 2, ..meta.clone() }, image.clone());
    assert!(err.contains("metadata says"), "{err}");
    // A prior off the map.
    let l = loc.localize(&region, &QueryInput { name: "far".into(), image, meta, prior: (e + 1e6, n) }, false);
    assert!(l.error.as_deref().unwrap_or("").contains("far"), "{:?}", l.error);
}

fn sccloc(args: &[&str]) -> std::process::Output {
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_sccloc")).args(args).output().expect("run sccloc");
    eprintln!("{}", String::from_utf8_lossy(&o.stderr));
    o
}

fn stderr(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn simulate_ranges_out_of_range_name_the_flag_and_the_range() {
    let pair = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("data/mmim/VIS_IR/VIS_IR_1");
    let out = std::env::temp_dir().join(format!("sccloc_bad_sim_{}", std::process::id()));
    for (flag, value, range) in
        [("--pitch", "10,20", "[-90, -1]"), ("--pitch", "-95,-60", "[-90, -1]"), ("--pitch", "nan,-60", "finite"), ("--rel-height", "0,100", "> 0 m")]
    {
        let o = sccloc(&["simulate", "--pair", pair.to_str().unwrap(), "--out", out.to_str().unwrap(), flag, value]);
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{flag} {value}: {e}");
        assert!(e.contains(flag) && e.contains(range), "{flag} {value}: {e}");
    }
    assert!(!out.exists(), "a refused simulation wrote nothing");
    // The library refuses the same ranges instead of clamping them.
    let p = scc_loc::sim::SimParams { pitch_deg: (10.0, 20.0), ..Default::default() };
    let e = p.validate().unwrap_err().to_string();
    assert!(e.contains("pitch_deg") && e.contains("10,20") && e.contains("[-90, -1]"), "{e}");
    assert!(scc_loc::sim::SimParams::default().validate().is_ok());
}

#[test]
fn register_reads_images_by_content_and_names_the_bad_one() {
    let dir = std::env::temp_dir().join(format!("sccloc_bad_register_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // A PNG named .JPG loads as the PNG it is.
    let png = dir.join("fixed.JPG");
    image::GrayImage::from_fn(48, 40, |x, y| image::Luma([(x * 5 + y * 3) as u8])).save_with_format(&png, image::ImageFormat::Png).unwrap();
    let g = scc_loc::imaging::GrayImage::load(&png).unwrap();
    assert_eq!((g.w, g.h), (48, 40));
    // Through the command: the fixed image (a PNG named .JPG) loads, the empty moving one is
    // the error, named with its flag, before the GPU opens.
    let empty = write(&dir, "moving.png", b"");
    let o = sccloc(&["register", "--fixed", png.to_str().unwrap(), "--moving", empty.to_str().unwrap()]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(e.contains("--moving") && e.contains("moving.png") && e.contains("empty (0 bytes)"), "{e}");
    assert!(!e.contains("panicked"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A copy of the whole demo scene (rasters, frames, metadata) under a temporary root.
fn scene_copy(case: &str) -> PathBuf {
    fn copy(from: &Path, to: &Path) {
        std::fs::create_dir_all(to).unwrap();
        for e in std::fs::read_dir(from).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                copy(&p, &to.join(e.file_name()));
            } else {
                std::fs::copy(&p, to.join(e.file_name())).unwrap();
            }
        }
    }
    let root = std::env::temp_dir().join(format!("sccloc_bad_{case}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    copy(&demo(), &root);
    root
}

#[test]
fn localize_names_the_bad_telemetry_field_and_an_empty_frame() {
    let root = scene_copy("localize_meta");
    let p = root.join("Data/metadata/test_Thermal.json");
    let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    v[0]["pitch"] = serde_json::json!(5.0);
    std::fs::write(&p, v.to_string()).unwrap();
    let o = sccloc(&["localize", "--root", root.to_str().unwrap(), "--region", "demo", "--image", "SIM_0001.JPG"]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(e.contains("SIM_0001.JPG") && e.contains("field `pitch`") && e.contains("horizon") && !e.contains("no telemetry"), "{e}");
    // A zero-byte frame with good telemetry: the error says the file is empty.
    let frame = root.join("Data/Thermal-UAV/test/demo/p1/Thermal/SIM_0002.JPG");
    std::fs::write(&frame, b"").unwrap();
    let o = sccloc(&["localize", "--root", root.to_str().unwrap(), "--region", "demo", "--image", frame.to_str().unwrap()]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(e.contains("SIM_0002.JPG") && e.contains("empty (0 bytes)"), "{e}");
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn localize_prints_the_position_before_a_picture_folder_fails() {
    let root = scene_copy("localize_viz");
    let blocker = write(&root, "not_a_folder", b"x");
    let viz = blocker.join("viz");
    let frame = root.join("Data/Thermal-UAV/test/demo/p1/Thermal/SIM_0001.JPG");
    let o = sccloc(&[
        "localize",
        "--root",
        root.to_str().unwrap(),
        "--region",
        "demo",
        "--image",
        frame.to_str().unwrap(),
        "--prior",
        "694925,3130575",
        "--viz",
        viz.to_str().unwrap(),
    ]);
    let (out, e) = (String::from_utf8_lossy(&o.stdout), stderr(&o));
    assert_eq!(o.status.code(), Some(1), "{out}{e}");
    assert!(out.contains("position  E "), "the position is printed first: {out}");
    assert!(e.contains("--viz") && e.contains("not_a_folder"), "{e}");
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn a_dsm_without_heights_or_off_the_map_is_named() {
    // Off the map: the DSM tied 100 km east of it.
    let e = region_error("dsm_off", |y| y.replacen("demo_HIGH_DSM_COORDINATE:\n  - 0.0", "demo_HIGH_DSM_COORDINATE:\n  - -200000.0", 1));
    assert!(e.contains("dsm.tif") && e.contains("does not overlap the map"), "{e}");
    // All no-data: the region loads, the query fails naming the DSM and why, before matching.
    let root = scene_copy("dsm_nan");
    let region = Region::load(&root, "demo").unwrap();
    let (w, h) = region.dsm_size;
    let nan = vec![f32::NAN; w as usize * h as usize];
    let t = region.dsm_transform;
    scc_loc::geo::raster::write_geotiff(
        &region.dsm_path,
        w,
        h,
        scc_loc::geo::raster::RasterData::F32(&nan),
        &t,
        region.crs.utm_zone().unwrap(),
        Some(f64::NAN),
        64,
    )
    .unwrap();
    let text = std::fs::read_to_string(root.join("Data/metadata/test_Thermal.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let meta = QueryMeta::from_json(&v[0], 0).unwrap();
    let image = load_image(root.join(meta.name.trim_start_matches("./"))).unwrap();
    let loc = Localizer::new(common::ctx(), LocalizerConfig::default(), None).unwrap();
    let prior = region.map_pixel_to_utm(250.0, 250.0);
    let l = loc.localize(&region, &QueryInput { name: "nan_dsm".into(), image, meta, prior }, false);
    let e = l.error.unwrap_or_default();
    assert!(e.contains("dsm.tif") && e.contains("no height") && e.contains("no-data"), "{e}");
    assert_eq!(l.failure, Some(scc_loc::pipeline::FailureReason::NoDsmHeight));
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn a_frame_without_texture_is_refused_before_the_map_is_read() {
    let ctx = common::ctx();
    let (region, meta, image) = demo_query();
    let loc = Localizer::new(ctx, LocalizerConfig::default(), None).unwrap();
    let prior = scc_loc::geo::utm::wgs84_to_utm(meta.lat, meta.lon, region.crs.utm_zone().unwrap());
    let input = |name: &str, image| QueryInput { name: name.into(), image, meta: meta.clone(), prior };
    // A blank frame with a faint ripple of ±0.3 grey levels (σ ≈ 0.2 of 255, as the JPEG of a
    // blank map rendering): refused with its σ before any candidate, so no stage ran.
    let mut blank = image.clone();
    for (i, v) in blank.data.iter_mut().enumerate() {
        *v = 0.9 + 0.3 / 255.0 * ((i % 7) as f32 / 3.0 - 1.0);
    }
    let l = loc.localize(&region, &input("blank", blank), false);
    assert!(l.position.is_none() && l.candidates.is_empty());
    assert_eq!(l.failure, Some(FailureReason::FeaturelessFrame));
    let err = l.error.unwrap();
    assert!(err.contains("blank") && err.contains("no texture") && err.contains("σ 0.2"), "{err}");
    assert!(!l.stage_time_s.contains_key("retrieval"), "{:?}", l.stage_time_s);
    // Retrieval alone refuses a uniform frame too.
    let mut flat = image.clone();
    flat.data.iter_mut().for_each(|v| *v = 0.5);
    assert_eq!(loc.retrieve(&region, &input("flat", flat)).unwrap_err().reason(), FailureReason::FeaturelessFrame);
    // The real frame passes the check and is localized.
    let l = loc.localize(&region, &input("real", image), false);
    assert!(l.position.is_some(), "{:?}", l.error);
}
