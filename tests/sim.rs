//! The scene simulator: a synthetic cross-modal pair through `scene_from_pair` and `simulate`,
//! read back with the evaluation's loaders; known ground points land where the camera model
//! says; given poses; telemetry errors kept apart from the truth; bad pairs.

#[path = "common/mod.rs"]
mod common;

use std::path::{Path, PathBuf};

use nalgebra::Vector3;
use scc_loc::geo::error::GeoError;
use scc_loc::geo::query::{load_metadata_csv, load_queries};
use scc_loc::geo::region::Region;
use scc_loc::sim::{load_truth, scene_from_pair, simulate, DsmSource, FrameFormat, GivenPose, SimParams, TerrainParams};
use scc_loc::util::rng::Rng;

fn scratch(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("sim-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Moving → fixed homography of the synthetic pair (0-based pixel centres, column vectors).
const H: [[f64; 3]; 3] = [[0.97, -0.05, 6.0], [0.04, 0.99, -3.0], [2e-5, -1e-5, 1.0]];

/// Writes a pair: `optical` (random 8-px colour blocks) and its inverted grey seen through H⁻¹.
/// `optical_fixed` puts the optical image on the fixed side.
fn write_pair(dir: &Path, r: &mut Rng, optical_fixed: bool) -> (u32, u32) {
    std::fs::create_dir_all(dir).unwrap();
    let (w, h) = (240u32, 200u32);
    let colours: Vec<[u8; 3]> = (0..(w / 8 + 1) * (h / 8 + 1)).map(|_| [r.below(256) as u8, r.below(256) as u8, r.below(256) as u8]).collect();
    let optical = image::RgbImage::from_fn(w, h, |x, y| image::Rgb(colours[((y / 8) * (w / 8 + 1) + x / 8) as usize]));
    let hm = nalgebra::Matrix3::from_row_slice(&H.concat());
    // The other side: pixel m of it shows the inverted grey of optical pixel H·m (nearest).
    let (to_optical, other_name, optical_name) =
        if optical_fixed { (hm, "moving.png", "fixed.png") } else { (hm.try_inverse().unwrap(), "fixed.png", "moving.png") };
    let other = image::GrayImage::from_fn(w, h, |x, y| {
        let p = to_optical * Vector3::new(x as f64, y as f64, 1.0);
        let (u, v) = ((p.x / p.z).round(), (p.y / p.z).round());
        if u < 0.0 || v < 0.0 || u >= w as f64 || v >= h as f64 {
            return image::Luma([0]);
        }
        let c = optical.get_pixel(u as u32, v as u32).0;
        image::Luma([255 - (0.299 * c[0] as f32 + 0.587 * c[1] as f32 + 0.114 * c[2] as f32).round() as u8])
    });
    optical.save(dir.join(optical_name)).unwrap();
    other.save(dir.join(other_name)).unwrap();
    let (fm, mm) = if optical_fixed { ("visible", "infrared") } else { ("depth", "optical") };
    let gt = serde_json::json!({"homography_moving_to_fixed": H, "fixed_modality": fm, "moving_modality": mm, "pair": "synthetic"});
    std::fs::write(dir.join("gt.json"), serde_json::to_string(&gt).unwrap()).unwrap();
    (w, h)
}

fn terrain() -> DsmSource {
    // Gentle relief keeps every ground point visible (no self-occlusion) at these pitches.
    DsmSource::Synthetic(TerrainParams { relief_m: 8.0, ..TerrainParams::default() })
}

fn params() -> SimParams {
    SimParams {
        region: "synth".into(),
        queries: 4,
        width: 160,
        height: 128,
        rel_height_m: (60.0, 90.0),
        pitch_deg: (-90.0, -70.0),
        yaw_error_deg: 5.0,
        pitch_error_deg: 2.0,
        height_error_m: 3.0,
        format: FrameFormat::Png,
        seed: 11,
        ..SimParams::default()
    }
}

#[test]
fn simulated_dataset_loads_back_and_ground_points_land_where_the_camera_says() {
    let mut r = common::rng("sim_roundtrip");
    let work = scratch("roundtrip");
    let pair = work.join("pair");
    write_pair(&pair, &mut r, true);
    let scene = scene_from_pair(&pair, &terrain()).unwrap();
    assert_eq!((scene.width, scene.height), (240, 200));
    // The other modality in the map frame is the inverted grey of the map where it covers it.
    let mut agree = 0;
    let mut total = 0;
    for y in (4..196).step_by(8) {
        for x in (4..236).step_by(8) {
            let i = y * 240 + x;
            if !scene.covered[i] {
                continue;
            }
            let c = &scene.map_rgb[3 * i..3 * i + 3];
            let g = 0.299 * c[0] as f32 + 0.587 * c[1] as f32 + 0.114 * c[2] as f32;
            total += 1;
            agree += (((255.0 - g) - scene.other[i]).abs() < 2.0) as usize;
        }
    }
    assert!(total > 400 && agree as f64 > 0.95 * total as f64, "{agree} of {total} block centres agree");

    let root = work.join("dataset");
    let p = params();
    let out = simulate(&scene, &p, &root).unwrap();
    // Loads back through the evaluation's readers.
    let region = Region::load(&root, "synth").unwrap();
    assert_eq!(region.ref_size, (240, 200));
    assert_eq!(region.ref_transform, scene.transform);
    let map = region.read_ortho(0, 0, 240, 200).unwrap();
    assert!(map.valid.iter().all(|&v| v == 1.0));
    assert_eq!(map.data[0], scene.map_rgb[0] as f32);
    let dsm = region.read_dsm().unwrap();
    assert_eq!(dsm.data, scene.dsm.data);
    let queries = load_queries(&root, &p.split, "synth").unwrap();
    assert_eq!(queries.len(), 4);
    let truth = load_truth(&out.truth_json).unwrap();
    // serde_json's default float printing round-trips to within an ulp or two.
    assert_eq!(truth.len(), out.truth.len());
    for (a, b) in truth.iter().zip(&out.truth) {
        assert_eq!(a.name, b.name);
        assert!(
            (a.easting - b.easting).abs() < 1e-6 && (a.lat - b.lat).abs() < 1e-12 && (a.yaw - b.yaw).abs() < 1e-9 && (a.yaw_error - b.yaw_error).abs() < 1e-9
        );
    }
    let csv = load_metadata_csv(&out.metadata_csv).unwrap();
    assert_eq!(csv.len(), 4);

    let mut checked = 0;
    for ((q, t), c) in queries.iter().zip(&truth).zip(&csv) {
        let q = q.as_ref().unwrap();
        let c = c.as_ref().unwrap();
        assert_eq!(q.meta.name, t.name);
        assert_eq!(c.name, t.name);
        assert!((c.yaw - q.meta.yaw).abs() < 1e-5 && (c.rel_height - q.meta.rel_height).abs() < 1e-3);
        // Telemetry errors are bounded and recorded; lat/lon are the truth.
        let dyaw = ((q.meta.yaw - t.yaw + 540.0) % 360.0) - 180.0;
        assert!(dyaw.abs() <= 5.0 + 1e-9 && (dyaw - t.yaw_error).abs() < 1e-9);
        assert!((q.meta.pitch - t.pitch).abs() <= 2.0 + 1e-9 && (q.meta.pitch - t.pitch - t.pitch_error).abs() < 1e-9);
        assert!((q.meta.abs_height - t.abs_height - t.height_error).abs() < 1e-9);
        assert!((q.meta.lat - t.lat).abs() < 1e-12 && (q.meta.lon - t.lon).abs() < 1e-12);
        // The true camera: optical axis through the recorded view centre, rel_height above it.
        let cam = t.camera(q.meta.intrinsics());
        let (cx, cy) = cam.project(&Vector3::new(t.view_centre_e, t.view_centre_n, t.view_centre_h)).unwrap();
        assert!((cx - 80.0).abs() < 1e-6 && (cy - 64.0).abs() < 1e-6);
        assert!((t.abs_height - t.view_centre_h - t.rel_height).abs() < 1e-9);
        // Known ground points: map pixels where the other modality is locally constant; their
        // world point (DSM height) projected by the camera model must show that value.
        let frame = image::open(&q.image_path).unwrap().to_luma8();
        assert_eq!(frame.dimensions(), (160, 128));
        for y in (3..197).step_by(3) {
            for x in (3..237).step_by(3) {
                let v = scene.other[y * 240 + x];
                let flat = (-2i64..=2).all(|dy| {
                    (-2i64..=2).all(|dx| {
                        let j = (y as i64 + dy) as usize * 240 + (x as i64 + dx) as usize;
                        scene.covered[j] && (scene.other[j] - v).abs() < 0.5
                    })
                });
                if !flat {
                    continue;
                }
                let (e, n) = scene.transform.pixel_to_utm(x as f64 + 0.5, y as f64 + 0.5);
                let hgt = scene.dsm.height_at_utm(e, n).unwrap();
                let Some((u, w)) = cam.project(&Vector3::new(e, n, hgt)) else { continue };
                if u < 1.0 || w < 1.0 || u > 159.0 || w > 127.0 {
                    continue;
                }
                let got = frame.get_pixel(u as u32, w as u32).0[0] as f32;
                assert!((got - v).abs() <= 1.0, "query {}: ground ({e:.2}, {n:.2}) -> pixel ({u:.1}, {w:.1}) shows {got}, map frame has {v}", t.name);
                checked += 1;
            }
        }
    }
    assert!(checked > 100, "only {checked} ground points checked");
}

#[test]
fn given_poses_and_moving_side_optical() {
    let mut r = common::rng("sim_given");
    let work = scratch("given");
    let pair = work.join("pair");
    write_pair(&pair, &mut r, false);
    let scene = scene_from_pair(&pair, &terrain()).unwrap();
    // The optical (moving) side became the map.
    let moving = image::open(pair.join("moving.png")).unwrap().to_rgb8();
    assert_eq!(scene.map_rgb, moving.into_raw());
    let pose = GivenPose { target_x: 120.0, target_y: 100.0, rel_height: 70.0, yaw: 30.0, pitch: -80.0 };
    let p = SimParams { poses: Some(vec![pose]), yaw_error_deg: 0.0, pitch_error_deg: 0.0, height_error_m: 0.0, ..params() };
    let out = simulate(&scene, &p, &work.join("dataset")).unwrap();
    let t = &out.truth[0];
    let (e, n) = scene.transform.pixel_to_utm(120.0, 100.0);
    assert!((t.view_centre_e - e).abs() < 1e-9 && (t.view_centre_n - n).abs() < 1e-9);
    assert_eq!((t.yaw, t.pitch, t.rel_height), (30.0, -80.0, 70.0));
    let m = &out.metadata[0];
    assert_eq!((m.yaw, m.pitch, m.rel_height), (30.0, -80.0, 70.0));
    // A given pose whose target is off the DSM is an error naming it.
    let bad = SimParams { poses: Some(vec![GivenPose { target_x: -50.0, ..pose }]), ..p };
    let e = simulate(&scene, &bad, &work.join("dataset2")).unwrap_err();
    assert!(matches!(e, GeoError::OutsideMap { .. }) && e.to_string().contains("given pose 0"), "{e}");
}

#[test]
fn bad_pairs_are_named() {
    let mut r = Rng::new(3);
    let work = scratch("bad");
    let e = scene_from_pair(&work.join("absent"), &terrain()).unwrap_err().to_string();
    assert!(e.contains("gt.json"), "{e}");
    let pair = work.join("pair");
    write_pair(&pair, &mut r, true);
    let gt = std::fs::read_to_string(pair.join("gt.json")).unwrap();
    std::fs::write(pair.join("gt.json"), gt.replace("visible", "sar").replace("infrared", "lidar")).unwrap();
    let e = scene_from_pair(&pair, &terrain()).unwrap_err().to_string();
    assert!(e.contains("optical") && e.contains("sar"), "{e}");
    std::fs::write(pair.join("gt.json"), &gt).unwrap();
    std::fs::write(pair.join("moving.png"), b"not a png").unwrap();
    let e = scene_from_pair(&pair, &terrain()).unwrap_err().to_string();
    assert!(e.contains("moving.png"), "{e}");
}

#[test]
fn prepared_search_on_a_simulated_scene_contains_the_true_view_centre() {
    use scc_loc::geo::prior::{evaluation_prior, PriorSource};
    use scc_loc::geo::search::{prepare_search, SearchParams, TileParams};
    let ctx = common::ctx();
    let mut r = common::rng("prepared_search");
    let work = scratch("prepared");
    write_pair(&work.join("pair"), &mut r, true);
    let scene = scene_from_pair(&work.join("pair"), &terrain()).unwrap();
    let root = work.join("dataset");
    let out = simulate(&scene, &SimParams { queries: 2, ..params() }, &root).unwrap();
    let region = Region::load(&root, "synth").unwrap();
    let queries = load_queries(&root, "test", "synth").unwrap();
    for (q, t) in queries.iter().zip(&out.truth) {
        let q = q.as_ref().unwrap();
        // Prior near the view centre, kept on the (small) map: a prior off the map is an error.
        let prior = evaluation_prior(&PriorSource::Offset { max_offset_m: 20.0, seed: 5 }, &q.meta.name, t.view_centre_e, t.view_centre_n);
        let (px, py) = region.utm_to_map_pixel(prior.0, prior.1);
        let prior = region.map_pixel_to_utm(px.clamp(1.0, 239.0), py.clamp(1.0, 199.0));
        let s = prepare_search(ctx, &region, prior, &q.meta, &SearchParams { side_m: 100.0 }, &TileParams::default()).unwrap();
        assert_eq!(s.canvas.len(), s.geometry.width * s.geometry.height);
        assert!(!s.tiles.is_empty());
        // The DSM under the area answers for the true view centre (the prior is at most 28 m
        // from it, well inside the 100 m area).
        let (vx, vy) = region.utm_to_map_pixel(t.view_centre_e, t.view_centre_n);
        let h = s.dsm.height_at_map_pixel(vx, vy).unwrap();
        assert!((h - t.view_centre_h).abs() < 1e-3);
        // Tile centres are consistent with the map georeference.
        for tile in &s.tiles {
            let (e, n) = region.map_pixel_to_utm(tile.centre_map.0, tile.centre_map.1);
            assert!((e - tile.centre_utm.0).abs() < 1e-6 && (n - tile.centre_utm.1).abs() < 1e-6);
        }
    }
}
