//! The tile database of `sccloc build-db`: build → reload, fingerprint mismatches named, the
//! database shortlist against live retrieval on the same scene, rendering identical to the
//! pipeline's rotated canvas, and clear errors for missing or corrupt files. Small enough for
//! lavapipe: the shipped demo region (250 m at 0.5 m), a tiny random DINOv2 at 112² inputs.

#[path = "common/mod.rs"]
mod common;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use scc_loc::geo::query::load_queries;
use scc_loc::geo::region::Region;
use scc_loc::geo::search::{crop_rgba8, prepare_search, SearchParams, TileParams};
use scc_loc::geo::utm::utm_distance;
use scc_loc::gpu::{warp, Tensor};
use scc_loc::imaging::load_image;
use scc_loc::model::dinov2::{DinoV2, DinoV2Config, Ffn, LoadOptions, RandomWeights};
use scc_loc::model::weights::{MemTensors, TensorSource};
use scc_loc::pipeline::{Localizer, LocalizerConfig, QueryInput, RetrievalBackend, RetrievedTile};
use scc_loc::retrieval::database::{
    build_database, side_bins_px, tile_affine, weights_fingerprint, BackboneId, BuildParams, DatabaseError, DatabaseFingerprint, TileDatabase,
};

use common::ctx;

/// DINOv2 input side of these tests (8 × 8 patches: lavapipe-sized).
const SIZE: usize = 112;
/// Heading step of the test database, degrees (12 bins keep the build small).
const STEP: f64 = 30.0;

fn tiny() -> DinoV2Config {
    DinoV2Config { embed_dim: 32, depth: 2, num_heads: 2, num_registers: 0, pos_grid: 8, ffn: Ffn::Mlp { hidden: 64 }, patch_size: 14, ln_eps: 1e-6 }
}

fn weights(seed: u64) -> MemTensors {
    let src = RandomWeights::new(&tiny(), seed);
    let mut m = MemTensors::default();
    for n in src.names() {
        m.insert(n.clone(), &src.shape(&n).unwrap(), src.read_f32(&n).unwrap());
    }
    m
}

fn model(src: &MemTensors) -> DinoV2 {
    DinoV2::load(ctx(), src, &LoadOptions { config: Some(tiny()), ..Default::default() }).unwrap()
}

fn id(src: &MemTensors) -> BackboneId {
    BackboneId { weights: weights_fingerprint(src).unwrap(), storage: "f32".into() }
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let t = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &t);
        } else {
            std::fs::copy(e.path(), &t).unwrap();
        }
    }
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("sccloc-db-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn demo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("demo/scene")
}

fn config(db: Option<PathBuf>) -> LocalizerConfig {
    let mut c = LocalizerConfig::default();
    c.retrieval.backend = RetrievalBackend::Dinov2;
    c.retrieval.dinov2_size = SIZE;
    c.retrieval.database = db;
    c
}

fn query(i: usize) -> QueryInput {
    let root = demo_root();
    let region = Region::load(&root, "demo").unwrap();
    let q = load_queries(&root, "test", "demo").unwrap().remove(i).unwrap();
    let image = load_image(&q.image_path).unwrap();
    let prior = q.meta.utm(region.crs.utm_zone().unwrap());
    QueryInput { name: q.meta.name.clone(), image, meta: q.meta, prior }
}

/// The tile side (map pixels) the pipeline uses for a query on the demo region.
fn live_side(q: &QueryInput) -> usize {
    let region = Region::load(&demo_root(), "demo").unwrap();
    let p = prepare_search(ctx(), &region, q.prior, &q.meta, &SearchParams::default(), &TileParams::default()).unwrap();
    p.block.0.min(p.block.1)
}

/// The database of the demo region with the seed-1 weights, built once per test binary.
fn built() -> &'static (PathBuf, TileDatabase) {
    static DB: OnceLock<(PathBuf, TileDatabase)> = OnceLock::new();
    DB.get_or_init(|| {
        let region = Region::load(&demo_root(), "demo").unwrap();
        let w = weights(1);
        let sides: Vec<usize> = (0..2).map(|i| live_side(&query(i))).collect();
        let p = BuildParams { sides_px: side_bins_px(&sides, 0.05, 10), heading_step_deg: STEP, dinov2_size: SIZE, ..Default::default() };
        let t = std::time::Instant::now();
        let mut db = build_database(ctx(), &region, &model(&w), &id(&w), &p, |_, _| {}).unwrap();
        eprintln!("built {} entries (sides {:?} px) in {:.1} s", db.len(), db.sides_px, t.elapsed().as_secs_f64());
        let path = tmp("built").join("demo.db.safetensors");
        db.save(&path).unwrap();
        (path, db)
    })
}

#[test]
fn side_bins_cover_every_need_within_tolerance() {
    let needs = [180, 184, 190, 200, 232, 236, 300];
    let bins = side_bins_px(&needs, 0.05, 10);
    for n in needs {
        assert!(bins.iter().any(|&b| (b as f64 / n as f64 - 1.0).abs() <= 0.05), "need {n} not covered by {bins:?}");
    }
    assert!(bins.iter().all(|b| b % 2 == 0), "{bins:?}");
    assert!(bins.len() < needs.len(), "no binning happened: {bins:?}");
    assert_eq!(side_bins_px(&[200, 200], 0.0, 10), vec![200]);
}

#[test]
fn build_then_reload_gives_the_same_database() {
    let (path, db) = built();
    assert!(!db.is_empty());
    assert_eq!(db.heading_bins_deg.len(), (360.0 / STEP) as usize);
    let back = TileDatabase::load(path).unwrap();
    assert_eq!(back.entries, db.entries);
    assert_eq!((back.dim, &back.sides_px, &back.heading_bins_deg), (db.dim, &db.sides_px, &db.heading_bins_deg));
    assert_eq!(back.fingerprint, db.fingerprint);
    // f16 storage of unit vectors: absolute error ≤ 2⁻¹¹ per component (half an f16 ulp at 1).
    let worst = back.descriptors.iter().zip(&db.descriptors).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    assert!(worst <= 1.0 / 2048.0, "f16 round trip error {worst}");
    // Every descriptor is a unit vector (GeM is L2-normalised).
    for i in 0..db.len() {
        let n: f32 = db.descriptor(i).iter().map(|v| v * v).sum::<f32>().sqrt();
        assert!((n - 1.0).abs() < 1e-3, "entry {i} norm {n}");
    }
    let region = Region::load(&demo_root(), "demo").unwrap();
    let w = weights(1);
    back.check(&DatabaseFingerprint::current(&region, &id(&w), SIZE, &TileParams::default()).unwrap()).unwrap();
}

#[test]
fn fingerprint_mismatch_names_what_differs_and_the_pipeline_falls_back() {
    let (path, db) = built();
    let region = Region::load(&demo_root(), "demo").unwrap();
    // One weight changed.
    let mut w = weights(1);
    let (shape, mut v) = w.tensors["blocks.1.mlp.fc2.bias"].clone();
    v[3] += 1e-3;
    w.insert("blocks.1.mlp.fc2.bias", &shape, v);
    let e = db.check(&DatabaseFingerprint::current(&region, &id(&w), SIZE, &TileParams::default()).unwrap()).unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, DatabaseError::Stale { .. }) && msg.contains("weights") && msg.contains(&path.display().to_string()), "{msg}");
    assert!(!msg.contains("ortho"), "only the weights differ: {msg}");
    // Another input size and tiling.
    let t = TileParams { cover_percent: 50.0, ..Default::default() };
    let msg = db.check(&DatabaseFingerprint::current(&region, &id(&weights(1)), 224, &t).unwrap()).unwrap_err().to_string();
    assert!(msg.contains("dinov2_size") && msg.contains("tiles.cover_percent"), "{msg}");
    // One byte of the map changed (same size): the content hash notices.
    let root = tmp("map");
    copy_dir(&demo_root(), &root);
    let ortho = Region::load(&root, "demo").unwrap().ref_path;
    let mut bytes = std::fs::read(&ortho).unwrap();
    let mid = bytes.len() / 2 + 7;
    bytes[mid] ^= 0x40;
    std::fs::write(&ortho, &bytes).unwrap();
    let changed = Region::load(&root, "demo").unwrap();
    let msg = db.check(&DatabaseFingerprint::current(&changed, &id(&weights(1)), SIZE, &TileParams::default()).unwrap()).unwrap_err().to_string();
    assert!(msg.contains("ortho.full_hash") && !msg.contains("weights"), "{msg}");
    // The pipeline with the changed map: live retrieval, the report names the mismatch.
    let w1 = weights(1);
    let loc = Localizer::new(ctx(), config(Some(path.clone())), Some(model(&w1))).unwrap().with_backbone_id(id(&w1));
    let (tiles, u) = loc.retrieve(&changed, &query(0)).unwrap();
    let u = u.unwrap();
    assert!(!u.used && u.note.as_deref().unwrap().contains("ortho.full_hash"), "{u:?}");
    assert!(!tiles.is_empty(), "live fallback gave no tiles");
    // Without the backbone's identity the database is never trusted.
    let loc = Localizer::new(ctx(), config(Some(path.clone())), Some(model(&w1))).unwrap();
    let (_, u) = loc.retrieve(&region, &query(0)).unwrap();
    assert!(!u.unwrap().used);
    std::fs::remove_dir_all(&root).ok();
}

fn hit(tiles: &[RetrievedTile], truth: (f64, f64)) -> bool {
    tiles.iter().any(|t| utm_distance(t.tile_centre_utm, truth) / t.tile_side_m < 0.5)
}

#[test]
fn database_shortlist_agrees_with_live_retrieval() {
    let (path, _) = built();
    let region = Region::load(&demo_root(), "demo").unwrap();
    let w = weights(1);
    let live = Localizer::new(ctx(), config(None), Some(model(&w))).unwrap();
    let cached = Localizer::new(ctx(), config(Some(path.clone())), Some(model(&w))).unwrap().with_backbone_id(id(&w));
    let mut overlaps = Vec::new();
    for i in 0..2 {
        let q = query(i);
        let truth = q.prior;
        let (lt, lu) = live.retrieve(&region, &q).unwrap();
        let (dt, du) = cached.retrieve(&region, &q).unwrap();
        assert!(lu.is_none());
        let du = du.unwrap();
        assert!(du.used, "{du:?}");
        assert!(du.heading_error_deg.unwrap().abs() <= STEP / 2.0 + 1e-9 && du.ranked >= dt.len(), "{du:?}");
        assert_eq!(dt.len(), lt.len());
        // Same side as live, viewports inside the canvas frame.
        assert!((dt[0].tile_side_m - lt[0].tile_side_m).abs() < 1e-9);
        // Top-N overlap: live tiles with a database tile within half a side.
        let near = lt.iter().filter(|l| dt.iter().any(|d| utm_distance(l.tile_centre_utm, d.tile_centre_utm) < 0.5 * l.tile_side_m)).count();
        eprintln!(
            "query {i}: live hit {}, db hit {}, overlap {near}/{} ({} ranked, heading error {:.1}°)",
            hit(&lt, truth),
            hit(&dt, truth),
            lt.len(),
            du.ranked,
            du.heading_error_deg.unwrap()
        );
        if hit(&lt, truth) {
            assert!(hit(&dt, truth), "query {i}: live top-N has the true tile, the database's does not");
        }
        let gap = dt.iter().map(|t| (t.database_score.unwrap() - t.score).abs()).fold(0.0, f64::max);
        eprintln!("query {i}: largest |cached − live| score at {:.1}° heading error {gap:.2e}", du.heading_error_deg.unwrap());
        overlaps.push(near as f64 / lt.len() as f64);
        // The scores are the live cosines of the tiles cut from this query's canvas: sorted.
        assert!(dt.windows(2).all(|w| w[0].score >= w[1].score));
    }
    let mean = overlaps.iter().sum::<f64>() / overlaps.len() as f64;
    assert!(mean >= 0.4, "mean top-N overlap {mean}");
    // At a yaw on a heading bin the cached descriptor is the live one of the same tile, up to
    // f16 storage and the sub-pixel snap of the centre onto the canvas grid.
    let mut q = query(0);
    q.meta.yaw = 240.0;
    let (dt, du) = cached.retrieve(&region, &q).unwrap();
    assert_eq!(du.unwrap().heading_error_deg, Some(0.0));
    let worst = dt.iter().map(|t| (t.database_score.unwrap() - t.score).abs()).fold(0.0, f64::max);
    eprintln!("yaw on a bin: largest |cached − live| score {worst:.2e}");
    assert!(worst < SCORE_BOUND, "cached and live scores differ by {worst}");
}

/// Cached vs live cosine of the same tile at a yaw on a bin: f16 storage (≤ 1e-3 on a cosine
/// of unit vectors) plus the ≤ 0.5 px snap of the centre onto the canvas grid, to which the tiny
/// random ViT is sensitive; measured 9.0e-3 here (heading errors of 7–13° give more, printed).
const SCORE_BOUND: f64 = 2e-2;

#[test]
fn database_tiles_render_like_the_rotated_canvas() {
    // A tile of the pipeline's rotated canvas and the database rendering at the same centre
    // and heading sample the same map positions with the same warp kernel.
    let region = Region::load(&demo_root(), "demo").unwrap();
    let mut q = query(0);
    q.meta.yaw = 30.0;
    let p = prepare_search(ctx(), &region, q.prior, &q.meta, &SearchParams::default(), &TileParams::default()).unwrap();
    let t = p.tiles[p.tiles.len() / 2];
    let want = crop_rgba8(&p.canvas, p.geometry.width, &t);
    let b = t.width;
    let m = (b as f64 * 0.75).ceil() as i64;
    let (c0, r0) = (t.centre_map.0 as i64 - m, t.centre_map.1 as i64 - m);
    let win = region.read_ortho(c0, r0, 2 * m as usize, 2 * m as usize).unwrap();
    let src = Tensor::from_u32(ctx(), "w", &[win.height, win.width], &win.to_rgba8()).unwrap();
    let got = warp::warp_rgba8(ctx(), &src, &tile_affine(t.centre_map, 30.0, b, win.col, win.row).to_f32(), b, b).unwrap().to_u32(ctx()).unwrap();
    let mut worst = 0i32;
    for (g, w) in got.iter().zip(&want) {
        for k in 0..4 {
            worst = worst.max((((g >> (8 * k)) & 0xff) as i32 - ((w >> (8 * k)) & 0xff) as i32).abs());
        }
    }
    // The affines differ only in f32 rounding of their offsets: at most one 8-bit level.
    assert!(worst <= 1, "largest channel difference {worst}");
}

#[test]
fn missing_or_corrupt_database_is_a_clear_error_naming_the_file() {
    let dir = tmp("bad");
    let missing = dir.join("nope.safetensors");
    let e = TileDatabase::load(&missing).unwrap_err().to_string();
    assert!(e.contains(&missing.display().to_string()), "{e}");
    let garbage = dir.join("garbage.safetensors");
    std::fs::write(&garbage, b"this is not a database").unwrap();
    let e = TileDatabase::load(&garbage).unwrap_err();
    assert!(matches!(e, DatabaseError::Corrupt { .. }) && e.to_string().contains(&garbage.display().to_string()), "{e}");
    let (path, _) = built();
    let bytes = std::fs::read(path).unwrap();
    let cut = dir.join("truncated.safetensors");
    std::fs::write(&cut, &bytes[..bytes.len() - 100]).unwrap();
    let e = TileDatabase::load(&cut).unwrap_err();
    assert!(matches!(e, DatabaseError::Corrupt { .. }) && e.to_string().contains("truncated.safetensors"), "{e}");
    // Through the pipeline: live retrieval, the note names the file.
    let region = Region::load(&demo_root(), "demo").unwrap();
    let w = weights(1);
    let loc = Localizer::new(ctx(), config(Some(missing.clone())), Some(model(&w))).unwrap().with_backbone_id(id(&w));
    let (tiles, u) = loc.retrieve(&region, &query(0)).unwrap();
    let u = u.unwrap();
    assert!(!u.used && u.note.as_deref().unwrap().contains("nope.safetensors"), "{u:?}");
    assert!(!tiles.is_empty());
    std::fs::remove_dir_all(&dir).ok();
}
