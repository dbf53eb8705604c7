//! Geodata: UTM/WGS84 against published points and round trips, camera projection, ray–DSM
//! intersection, search area, rotation maps, tiles, region/raster reading and every bad input.

#[path = "common/mod.rs"]
mod common;

use std::path::{Path, PathBuf};

use nalgebra::Vector3;
use scc_loc::geo::camera::{camera_from_view_centre, ground_rectification, intersect_dsm, view_centre_flat, Camera, Intrinsics, Pose, RayCastParams};
use scc_loc::geo::error::GeoError;
use scc_loc::geo::prior::{evaluation_prior, PriorSource, PRIOR_OFFSET_M};
use scc_loc::geo::query::{load_metadata_csv, load_metadata_json, load_queries, locate_images, write_metadata_csv};
use scc_loc::geo::raster::{read_ortho_window, write_geotiff, Dsm, GeoTransform, MapDsm, RasterData, RasterFile};
use scc_loc::geo::region::Region;
use scc_loc::geo::search::{block_size, rotate_cpu, rotate_geometry, rotate_gpu, search_area, tile_starts, tiles, valid_mask, SearchParams, TileParams};
use scc_loc::geo::utm::{equirectangular_error_m, utm_distance, utm_to_wgs84, wgs84_to_utm, UtmZone};

use common::rng;

/// A fresh directory under Cargo's per-test-target scratch space.
fn scratch(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("geo-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn dms(d: f64, m: f64, s: f64) -> f64 {
    d + m / 60.0 + s / 3600.0
}

// ---------------------------------------------------------------- UTM / WGS84

#[test]
fn utm_matches_published_points() {
    // GeographicLib GeoConvert(1) manual: "33.3 44.4" is equivalent to "38n 444140.54 3684706.36"
    // (given to the centimetre).
    let z = UtmZone::parse("38N").unwrap();
    let (e, n) = wgs84_to_utm(33.3, 44.4, z);
    assert!((e - 444_140.54).abs() < 0.006 && (n - 3_684_706.36).abs() < 0.006, "GeoConvert point: {e:.4} {n:.4}");
    let (lat, lon) = utm_to_wgs84(444_140.54, 3_684_706.36, z);
    let (e2, n2) = wgs84_to_utm(lat, lon, z);
    assert!(utm_distance((e2, n2), (444_140.54, 3_684_706.36)) < 1e-6);
    assert!((lat - 33.3).abs() < 1e-7 && (lon - 44.4).abs() < 1e-7, "{lat} {lon}");
    // Southern hemisphere, zone 22S: CoordConverterJS example (SIRGAS 2000 = GRS80, identical
    // to WGS84 at the mm level): 10°10'52.14396"S 48°20'16.79136"W = 791679.526 E 8873360.353 N.
    let z = UtmZone::parse("22S").unwrap();
    let (e, n) = wgs84_to_utm(-dms(10.0, 10.0, 52.14396), -dms(48.0, 20.0, 16.79136), z);
    assert!((e - 791_679.526).abs() < 0.005 && (n - 8_873_360.353).abs() < 0.005, "22S point: {e:.4} {n:.4}");
    // AGI STK Connect manual: 33.5 N 74.75 E = 43S(band) 476779 3706747 (metres).
    let z = UtmZone::for_position(33.5, 74.75);
    assert_eq!((z.zone, z.north), (43, true));
    let (e, n) = wgs84_to_utm(33.5, 74.75, z);
    assert!((e - 476_779.0).abs() < 0.51 && (n - 3_706_747.0).abs() < 0.51, "STK point: {e:.3} {n:.3}");
    // Definition: the equator on the central meridian is (500 000, 0) north and
    // (500 000, 10 000 000) south.
    let (e, n) = wgs84_to_utm(0.0, 111.0, UtmZone::new(49, true).unwrap());
    assert!((e - 500_000.0).abs() < 1e-6 && n.abs() < 1e-6);
    let (e, n) = wgs84_to_utm(0.0, 111.0, UtmZone::new(49, false).unwrap());
    assert!((e - 500_000.0).abs() < 1e-6 && (n - 10_000_000.0).abs() < 1e-6);
}

#[test]
fn utm_round_trips_every_zone_and_hemisphere() {
    let mut r = rng("utm_round_trip");
    for _ in 0..2000 {
        let zone = 1 + r.below(60) as u8;
        let north = r.below(2) == 0;
        let z = UtmZone::new(zone, north).unwrap();
        let lat = if north { r.uniform(0.0, 84.0) } else { r.uniform(-80.0, 0.0) };
        let lon = z.central_meridian_deg() + r.uniform(-3.5, 3.5);
        let (e, n) = wgs84_to_utm(lat, lon, z);
        let (lat2, lon2) = utm_to_wgs84(e, n, z);
        let (e2, n2) = wgs84_to_utm(lat2, lon2, z);
        assert!(utm_distance((e, n), (e2, n2)) < 1e-4, "zone {z}: {lat} {lon}: {e} {n} vs {e2} {n2}");
        let dlon = ((lon2 - lon + 540.0) % 360.0) - 180.0;
        assert!((lat2 - lat).abs() < 1e-9 && dlon.abs() < 1e-9, "zone {z}: {lat},{lon} -> {lat2},{lon2}");
    }
}

#[test]
fn pixel_utm_wgs84_round_trip() {
    let mut r = rng("pixel_utm_wgs84");
    let t = GeoTransform { x0: 694_811.457_7, y0: 3_130_673.661_5, res: 0.3 };
    let z = UtmZone::parse("49N").unwrap();
    for _ in 0..500 {
        let (x, y) = (r.uniform(0.0, 20_000.0), r.uniform(0.0, 20_000.0));
        let (e, n) = t.pixel_to_utm(x, y);
        let (lat, lon) = utm_to_wgs84(e, n, z);
        let (e2, n2) = wgs84_to_utm(lat, lon, z);
        let (x2, y2) = t.utm_to_pixel(e2, n2);
        assert!((x - x2).abs() < 1e-3 && (y - y2).abs() < 1e-3, "({x}, {y}) -> ({x2}, {y2})");
    }
    // Pixel centre convention: the centre of pixel (0, 0) is half a pixel from the corner.
    let (e, n) = t.pixel_to_utm(0.5, 0.5);
    assert!((e - (t.x0 + 0.15)).abs() < 1e-9 && (n - (t.y0 - 0.15)).abs() < 1e-9);
}

#[test]
fn zone_parsing_and_epsg() {
    assert_eq!(UtmZone::parse("49N").unwrap(), UtmZone { zone: 49, north: true });
    assert_eq!(UtmZone::parse(" 33s ").unwrap(), UtmZone { zone: 33, north: false });
    assert_eq!(UtmZone::parse("49").unwrap(), UtmZone { zone: 49, north: true });
    assert_eq!(UtmZone::parse("49R").unwrap(), UtmZone { zone: 49, north: true }); // band R
    assert_eq!(UtmZone::parse("19H").unwrap(), UtmZone { zone: 19, north: false }); // band H
    for bad in ["61N", "0N", "N", "49Q2", "abc", ""] {
        let e = UtmZone::parse(bad).unwrap_err().to_string();
        assert!(e.contains("UTM_SYSTEM"), "{bad}: {e}");
    }
    assert_eq!(UtmZone::from_epsg(32649).unwrap(), UtmZone { zone: 49, north: true });
    assert_eq!(UtmZone::from_epsg(32722).unwrap(), UtmZone { zone: 22, north: false });
    assert_eq!(UtmZone { zone: 7, north: false }.epsg(), 32707);
    assert!(UtmZone::from_epsg(4326).unwrap_err().to_string().contains("4326"));
    assert_eq!(UtmZone::for_position(60.0, 5.0).zone, 32); // Norway exception
    assert_eq!(UtmZone::for_position(78.0, 15.0).zone, 33); // Svalbard exception
}

#[test]
fn equirectangular_formula_is_close_to_utm_distance() {
    let z = UtmZone::parse("49N").unwrap();
    let (lat, lon) = (28.2865, 112.988);
    let (e, n) = wgs84_to_utm(lat, lon, z);
    for (de, dn) in [(30.0, 40.0), (-100.0, 5.0), (0.0, -250.0)] {
        let (lat2, lon2) = utm_to_wgs84(e + de, n + dn, z);
        let d_utm = utm_distance((e, n), (e + de, n + dn));
        let d_eq = equirectangular_error_m(lat, lon, lat2, lon2);
        // The spherical 111 320 m/° and the UTM scale differ by well under 1 %.
        assert!((d_eq - d_utm).abs() < 0.01 * d_utm, "{d_eq} vs {d_utm}");
    }
}

// ---------------------------------------------------------------- camera

fn test_intrinsics() -> Intrinsics {
    Intrinsics::from_sensor(9.83, 13.5, 320, 256)
}

#[test]
fn project_unproject_round_trip_and_attitude() {
    let mut r = rng("project_unproject");
    let k = test_intrinsics();
    for _ in 0..500 {
        let (yaw, pitch, roll) = (r.uniform(-179.0, 179.0), r.uniform(-90.0, -5.0), r.uniform(-10.0, 10.0));
        let c = Vector3::new(r.uniform(-1e3, 1e3) + 5e5, r.uniform(-1e3, 1e3) + 3e6, r.uniform(50.0, 500.0));
        let cam = Camera { intrinsics: k, pose: Pose::from_attitude(c, yaw, pitch, roll) };
        let (x, y) = (r.uniform(0.0, 320.0), r.uniform(0.0, 256.0));
        let depth = r.uniform(10.0, 1000.0);
        let p = cam.unproject(x, y, depth);
        let (x2, y2) = cam.project(&p).unwrap();
        assert!((x - x2).abs() < 1e-7 && (y - y2).abs() < 1e-7);
        // Ray through the pixel hits the same point at the right distance.
        let ray = cam.ray(x, y);
        let t = (p - c).norm();
        assert!((ray.at(t) - p).norm() < 1e-6);
        let (yaw2, pitch2, roll2) = cam.pose.attitude();
        let dyaw = ((yaw2 - yaw + 540.0) % 360.0) - 180.0;
        if pitch > -89.0 {
            assert!(dyaw.abs() < 1e-7 && (pitch2 - pitch).abs() < 1e-7 && (roll2 - roll).abs() < 1e-7, "{yaw},{pitch},{roll} -> {yaw2},{pitch2},{roll2}");
        }
        // R is a rotation and t = -R C.
        let rt = cam.pose.rotation * cam.pose.rotation.transpose();
        assert!((rt - nalgebra::Matrix3::identity()).norm() < 1e-12 && (cam.pose.rotation.determinant() - 1.0).abs() < 1e-12);
        assert!((cam.pose.world_to_camera(&p) - (cam.pose.rotation * p + cam.pose.translation())).norm() < 1e-6);
    }
    // Behind the camera: no projection.
    let cam = Camera { intrinsics: k, pose: Pose::from_attitude(Vector3::new(0.0, 0.0, 100.0), 0.0, -90.0, 0.0) };
    assert!(cam.project(&Vector3::new(0.0, 0.0, 200.0)).is_none());
}

#[test]
fn yaw_pitch_conventions() {
    let k = test_intrinsics();
    // Nadir, heading east (yaw 90): the ground below is the principal point, a point east of it
    // is above the image centre (up = heading), a point south is to the right.
    let cam = Camera { intrinsics: k, pose: Pose::from_attitude(Vector3::new(0.0, 0.0, 100.0), 90.0, -90.0, 0.0) };
    let (x, y) = cam.project(&Vector3::new(0.0, 0.0, 0.0)).unwrap();
    assert!((x - 160.0).abs() < 1e-9 && (y - 128.0).abs() < 1e-9);
    let (x, y) = cam.project(&Vector3::new(10.0, 0.0, 0.0)).unwrap();
    assert!((x - 160.0).abs() < 1e-9 && y < 128.0 - 10.0);
    let (x, y) = cam.project(&Vector3::new(0.0, -10.0, 0.0)).unwrap();
    assert!(x > 170.0 && (y - 128.0).abs() < 1e-9);
    // Oblique: pitch -60, yaw 0: the optical axis hits flat ground north of the camera at
    // rel_height / tan(60°) (the authors' view_center).
    let cam = Camera { intrinsics: k, pose: Pose::from_attitude(Vector3::new(1000.0, 2000.0, 150.0), 30.0, -60.0, 0.0) };
    let hit = cam.ray(160.0, 128.0).intersect_height(0.0).unwrap();
    let (ve, vn) = view_centre_flat(1000.0, 2000.0, 150.0, 30.0, -60.0);
    assert!((hit.x - ve).abs() < 1e-6 && (hit.y - vn).abs() < 1e-6);
    let (ce, cn) = camera_from_view_centre(ve, vn, 150.0, 30.0, -60.0);
    assert!((ce - 1000.0).abs() < 1e-9 && (cn - 2000.0).abs() < 1e-9);
    // GSD: at nadir two neighbouring pixel centres land GSD apart on flat ground.
    let cam = Camera { intrinsics: k, pose: Pose::from_attitude(Vector3::new(0.0, 0.0, 120.0), 0.0, -90.0, 0.0) };
    let a = cam.ray(160.0, 128.0).intersect_height(0.0).unwrap();
    let b = cam.ray(161.0, 128.0).intersect_height(0.0).unwrap();
    assert!(((a - b).norm() - k.gsd(120.0, -90.0)).abs() < 1e-9);
    // Footprint on a plane: four corners, centred on the nadir point.
    let f = cam.footprint_on_plane(0.0).unwrap();
    let mean = f.iter().fold(Vector3::zeros(), |s, p| s + p) / 4.0;
    assert!(mean.norm() < 1e-6);
    let cam_up = Camera { intrinsics: k, pose: Pose::from_attitude(Vector3::new(0.0, 0.0, 120.0), 0.0, -5.0, 0.0) };
    assert!(cam_up.footprint_on_plane(0.0).is_none(), "top corners look above the horizon");
}

#[test]
fn ray_dsm_intersection_slope_and_no_data() {
    // A tilted plane h = 20 + 0.1·E (metres) as a DSM window at 0.5 m.
    let t = GeoTransform { x0: -200.0, y0: 200.0, res: 0.5 };
    let (w, h) = (800usize, 800usize);
    let mut data: Vec<f32> = (0..w * h)
        .map(|i| {
            let (e, _) = t.pixel_to_utm((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
            (20.0 + 0.1 * e) as f32
        })
        .collect();
    let dsm = Dsm::new(t, w, h, data.clone()).unwrap();
    let height = |e: f64, n: f64| dsm.height_at_utm(e, n);
    let k = test_intrinsics();
    let cam = Camera { intrinsics: k, pose: Pose::from_attitude(Vector3::new(0.0, 0.0, 150.0), 45.0, -70.0, 0.0) };
    let params = RayCastParams { max_surface_height: dsm.range().map(|r| r.1), ..RayCastParams::default() };
    for &(x, y) in &[(160.0, 128.0), (10.0, 10.0), (300.5, 250.0)] {
        let ray = cam.ray(x, y);
        let p = intersect_dsm(&ray, &height, &params).unwrap();
        // Exact: the plane's height at the hit and the hit on the ray.
        assert!((p.z - (20.0 + 0.1 * p.x)).abs() < 1e-4, "{p:?}");
        let (px, py) = cam.project(&p).unwrap();
        assert!((px - x).abs() < 1e-6 && (py - y).abs() < 1e-6);
    }
    // A no-data hole where the centre ray lands: no intersection there (no guessing through it).
    let centre_hit = intersect_dsm(&cam.ray(160.0, 128.0), &height, &params).unwrap();
    let (hx, hy) = t.utm_to_pixel(centre_hit.x, centre_hit.y);
    for r in (hy as usize - 20)..(hy as usize + 20) {
        for c in (hx as usize - 20)..(hx as usize + 20) {
            data[r * w + c] = f32::NAN;
        }
    }
    let holed = Dsm::new(t, w, h, data).unwrap();
    let height2 = |e: f64, n: f64| holed.height_at_utm(e, n);
    match intersect_dsm(&cam.ray(160.0, 128.0), &height2, &params) {
        None => {}
        Some(p) => {
            // Any hit found must be on valid data, outside the hole.
            let (px, py) = t.utm_to_pixel(p.x, p.y);
            assert!((px - hx).abs() > 19.0 || (py - hy).abs() > 19.0, "hit inside the no-data hole: {p:?}");
        }
    }
    assert!(holed.height_at_utm(centre_hit.x, centre_hit.y).is_none());
    // A ray starting below the surface: none.
    let under = Camera { intrinsics: k, pose: Pose::from_attitude(Vector3::new(0.0, 0.0, 0.0), 0.0, -90.0, 0.0) };
    assert!(intersect_dsm(&under.ray(160.0, 128.0), &height, &RayCastParams::default()).is_none());
}

// ---------------------------------------------------------------- search area, rotation, tiles

#[test]
fn search_area_is_centred_and_clamped() {
    let t = GeoTransform { x0: 1000.0, y0: 5000.0, res: 0.5 };
    let size = (3000u32, 2000u32);
    let p = SearchParams::default();
    let (e, n) = t.pixel_to_utm(1500.0, 1000.0);
    let a = search_area(&t, size, e, n, &p).unwrap();
    assert_eq!((a.col, a.row, a.width, a.height), (900, 400, 1200, 1200));
    // Near the corner: clamped (shrinks) to the map.
    let (e, n) = t.pixel_to_utm(100.0, 1950.0);
    let a = search_area(&t, size, e, n, &p).unwrap();
    assert_eq!((a.col, a.row), (0, 1350));
    assert_eq!((a.width, a.height), (700, 650));
    // Prior off the map: an error naming the prior and the map size.
    let (e, n) = t.pixel_to_utm(-10.0, 50.0);
    let err = search_area(&t, size, e, n, &p).unwrap_err();
    assert!(matches!(err, GeoError::OutsideMap { .. }));
    let s = err.to_string();
    assert!(s.contains("prior") && s.contains("3000x2000"), "{s}");
}

#[test]
fn rotation_maps_are_exact_inverses() {
    let mut r = rng("rotation_maps");
    for _ in 0..200 {
        let area = scc_loc::geo::search::SearchArea {
            col: r.below(5000) as i64,
            row: r.below(5000) as i64,
            width: 10 + r.below(3000),
            height: 10 + r.below(3000),
            prior_utm: (0.0, 0.0),
        };
        let yaw = r.uniform(-360.0, 360.0);
        let rot = rotate_geometry(&area, yaw);
        for _ in 0..20 {
            let (x, y) = (area.col as f64 + r.uniform(0.0, area.width as f64), area.row as f64 + r.uniform(0.0, area.height as f64));
            let (u, v) = rot.to_rotated.apply(x, y);
            let (x2, y2) = rot.to_map.apply(u, v);
            assert!((x - x2).abs() < 1e-3 && (y - y2).abs() < 1e-3, "yaw {yaw}: ({x},{y}) -> ({x2},{y2})");
            // Every map point of the area lands on the canvas.
            assert!(u > -1e-6 && v > -1e-6 && u < rot.width as f64 + 1e-6 && v < rot.height as f64 + 1e-6, "({u},{v}) off {}x{}", rot.width, rot.height);
        }
        // The heading direction (sin ψ, −cos ψ) in map pixels points up on the canvas.
        let (cx, cy) = (area.col as f64 + area.width as f64 / 2.0, area.row as f64 + area.height as f64 / 2.0);
        let (sy, cyaw) = yaw.to_radians().sin_cos();
        let (u0, v0) = rot.to_rotated.apply(cx, cy);
        let (u1, v1) = rot.to_rotated.apply(cx + 10.0 * sy, cy - 10.0 * cyaw);
        assert!((u1 - u0).abs() < 1e-6 && (v1 - v0 + 10.0).abs() < 1e-6);
        assert!((u0 - rot.width as f64 / 2.0).abs() < 1e-6 && (v0 - rot.height as f64 / 2.0).abs() < 1e-6);
    }
    // 90° exactly: the canvas swaps sides without growing.
    let area = scc_loc::geo::search::SearchArea { col: 0, row: 0, width: 300, height: 200, prior_utm: (0.0, 0.0) };
    let rot = rotate_geometry(&area, 90.0);
    assert_eq!((rot.width, rot.height), (200, 300));
}

#[test]
fn gpu_rotation_matches_cpu_and_moves_content_where_the_map_says() {
    let ctx = common::ctx();
    let mut r = rng("gpu_rotation");
    let (w, h) = (173usize, 141usize);
    // A random ortho window with a no-data corner.
    let mut win = scc_loc::geo::raster::OrthoWindow {
        col: 40,
        row: 25,
        width: w,
        height: h,
        channels: 3,
        data: r.vec_f32(3 * w * h, 0.0, 255.0),
        valid: vec![1.0; w * h],
    };
    for y in 0..20 {
        for x in 0..30 {
            win.valid[y * w + x] = 0.0;
        }
    }
    let area = scc_loc::geo::search::SearchArea { col: 45, row: 30, width: 160, height: 130, prior_utm: (0.0, 0.0) };
    let yaw = r.uniform(0.0, 360.0);
    let rot = rotate_geometry(&area, yaw);
    let gpu = rotate_gpu(ctx, &win, &rot).unwrap().tensor.to_u32(ctx).unwrap();
    let cpu = rotate_cpu(&win, &rot);
    assert_eq!(gpu.len(), rot.width * rot.height);
    let worst =
        gpu.iter().zip(&cpu).map(|(g, c)| (0..4).map(|b| (((g >> (8 * b)) & 255) as i32 - ((c >> (8 * b)) & 255) as i32).abs()).max().unwrap()).max().unwrap();
    assert!(worst <= 1, "GPU vs CPU rotation: {worst} LSB");
    // A canvas pixel whose centre maps (by to_map) exactly onto a window pixel centre carries
    // that pixel's colour: pick canvas centres, map them, compare with bilinear of the source.
    let rgba = win.to_rgba8();
    let mut checked = 0;
    for v in (5..rot.height - 5).step_by(7) {
        for u in (5..rot.width - 5).step_by(7) {
            let (x, y) = rot.to_map.apply(u as f64 + 0.5, v as f64 + 0.5);
            let (wx, wy) = (x - win.col as f64 - 0.5, y - win.row as f64 - 0.5);
            if wx < 1.0 || wy < 1.0 || wx > (w - 2) as f64 || wy > (h - 2) as f64 {
                continue;
            }
            let (c0, r0) = (wx.floor() as usize, wy.floor() as usize);
            let (fx, fy) = (wx - c0 as f64, wy - r0 as f64);
            let px = |c: usize, rr: usize| (rgba[rr * w + c] & 255) as f64;
            let want =
                px(c0, r0) * (1.0 - fx) * (1.0 - fy) + px(c0 + 1, r0) * fx * (1.0 - fy) + px(c0, r0 + 1) * (1.0 - fx) * fy + px(c0 + 1, r0 + 1) * fx * fy;
            let got = (gpu[v * rot.width + u] & 255) as f64;
            assert!((got - want).abs() <= 1.0, "canvas ({u},{v}) -> map ({x:.2},{y:.2}): {got} vs {want:.2}");
            checked += 1;
        }
    }
    assert!(checked > 100);
    // The no-data corner and the outside of the area are invalid.
    let valid = valid_mask(&gpu);
    let (u, v) = rot.to_rotated.apply(50.0, 35.0); // map (50, 35) is in the no-data corner
    assert!(!valid[v as usize * rot.width + u as usize]);
    let (u, v) = rot.to_rotated.apply(120.0, 100.0);
    assert!(valid[v as usize * rot.width + u as usize]);
}

#[test]
fn tiles_cover_the_search_area_as_specified() {
    // Block: min(W, H)·GSD·1.5/res, rounded up to even.
    let p = TileParams::default();
    assert_eq!(block_size(640, 512, 0.3, 0.3, (2000, 2000), &p), (768, 768));
    assert_eq!(block_size(640, 512, 0.2999, 0.5, (2000, 2000), &p), (462, 462)); // ceil 460.7 = 461 -> even 462
    assert_eq!(block_size(64, 48, 0.01, 0.5, (2000, 2000), &p), (10, 10)); // at least 10
    assert_eq!(block_size(640, 512, 0.3, 0.3, (700, 2000), &p), (698, 768)); // shrunk to fit
                                                                             // Starts every step, last flush with the edge.
    assert_eq!(tile_starts(100, 30, 12), vec![0, 12, 24, 36, 48, 60, 70]);
    assert_eq!(tile_starts(60, 30, 12), vec![0, 12, 24, 30]);
    assert_eq!(tile_starts(30, 30, 12), vec![0]);

    let t = GeoTransform { x0: 500_000.0, y0: 3_000_000.0, res: 0.5 };
    let area = scc_loc::geo::search::SearchArea { col: 300, row: 200, width: 1200, height: 1200, prior_utm: (0.0, 0.0) };
    for yaw in [0.0, 33.0, 90.0, 211.0] {
        let rot = rotate_geometry(&area, yaw);
        // Validity: exactly the pixels whose centre maps into the area.
        let valid: Vec<bool> = (0..rot.width * rot.height)
            .map(|i| {
                let (x, y) = rot.to_map.apply((i % rot.width) as f64 + 0.5, (i / rot.width) as f64 + 0.5);
                x >= 300.0 && y >= 200.0 && x < 1500.0 && y < 1400.0
            })
            .collect();
        let block = block_size(320, 256, 0.3, 0.5, (rot.width, rot.height), &p);
        assert_eq!(block, (232, 232));
        let ts = tiles(&rot, &valid, block, &t, &p);
        assert!(!ts.is_empty());
        let step = (232.0 * 0.4) as usize;
        for tile in &ts {
            assert!(tile.valid_fraction >= 0.9, "{tile:?}");
            assert_eq!((tile.width, tile.height), block);
            assert!(tile.x0 + tile.width <= rot.width && tile.y0 + tile.height <= rot.height);
            assert!(tile.x0 % step == 0 || tile.x0 == rot.width - tile.width, "x0 {} not on the step grid", tile.x0);
            // Centres agree across frames.
            let (mx, my) = rot.to_map.apply(tile.centre_rotated.0, tile.centre_rotated.1);
            assert!((mx - tile.centre_map.0).abs() < 1e-9 && (my - tile.centre_map.1).abs() < 1e-9);
            let (e, n) = t.pixel_to_utm(mx, my);
            assert!((e - tile.centre_utm.0).abs() < 1e-6 && (n - tile.centre_utm.1).abs() < 1e-6);
            // Brute-force valid share.
            let mut cnt = 0;
            for y in tile.y0..tile.y0 + tile.height {
                for x in tile.x0..tile.x0 + tile.width {
                    cnt += valid[y * rot.width + x] as usize;
                }
            }
            assert!((cnt as f64 / (232.0 * 232.0) - tile.valid_fraction).abs() < 1e-12);
        }
        // Coverage: every area pixel well inside (more than a tile's diagonal from the rotated
        // border would be needed in general; 0.9-valid tiles reach to within ~10 % of a block of
        // the border) lies in some tile.
        let mut r = rng("tile_coverage");
        for _ in 0..300 {
            let (x, y) = (300.0 + r.uniform(0.0, 1200.0), 200.0 + r.uniform(0.0, 1200.0));
            let (u, v) = rot.to_rotated.apply(x, y);
            // Distance to the area border in pixels.
            let border = (x - 300.0).min(1500.0 - x).min(y - 200.0).min(1400.0 - y);
            let inside = ts.iter().any(|t| u >= t.x0 as f64 && v >= t.y0 as f64 && u < (t.x0 + t.width) as f64 && v < (t.y0 + t.height) as f64);
            if border > 0.5 * 232.0 * std::f64::consts::SQRT_2 {
                assert!(inside, "yaw {yaw}: map ({x:.0},{y:.0}) is in no tile");
            }
        }
        if yaw == 0.0 {
            // Unrotated: a full grid; starts 0, 92, ..., flush at 968.
            assert_eq!(ts.len(), tile_starts(1200, 232, step).len().pow(2));
        }
    }
    // All invalid: the authors' single-tile fallback at the centre.
    let rot = rotate_geometry(&area, 0.0);
    let none = vec![false; rot.width * rot.height];
    let ts = tiles(&rot, &none, (232, 232), &t, &p);
    assert_eq!(ts.len(), 1);
    assert_eq!(ts[0].valid_fraction, 0.0);
    assert!((ts[0].centre_rotated.0 - 600.0).abs() < 1e-9);
}

// ---------------------------------------------------------------- rasters and region files

const ZONE49: UtmZone = UtmZone { zone: 49, north: true };

/// Writes a tiled, uncompressed, little-endian GeoTIFF by hand (the tiff crate's encoder writes
/// strips only): `samples` u16 samples per pixel or one i16 sample.
fn write_tiled(
    path: &Path,
    w: u32,
    h: u32,
    tile: u32,
    samples: u16,
    sample_format: u16,
    value: impl Fn(u32, u32, u16) -> u16,
    t: &GeoTransform,
    nodata: Option<&str>,
) {
    use tiff::encoder::TiffEncoder;
    use tiff::tags::Tag;
    let f = std::fs::File::create(path).unwrap();
    let mut enc = TiffEncoder::new(std::io::BufWriter::new(f)).unwrap();
    let mut dir = enc.new_directory().unwrap();
    let (across, down) = (w.div_ceil(tile), h.div_ceil(tile));
    let mut offsets = Vec::new();
    let mut counts = Vec::new();
    for ty in 0..down {
        for tx in 0..across {
            let mut bytes = Vec::new();
            for y in 0..tile {
                for x in 0..tile {
                    for s in 0..samples {
                        let (gx, gy) = (tx * tile + x, ty * tile + y);
                        let v = if gx < w && gy < h { value(gx, gy, s) } else { 0xdead };
                        bytes.extend_from_slice(&v.to_le_bytes());
                    }
                }
            }
            offsets.push(dir.write_data(&bytes[..]).unwrap() as u32);
            counts.push(bytes.len() as u32);
        }
    }
    dir.write_tag(Tag::ImageWidth, w).unwrap();
    dir.write_tag(Tag::ImageLength, h).unwrap();
    dir.write_tag(Tag::BitsPerSample, &vec![16u16; samples as usize][..]).unwrap();
    dir.write_tag(Tag::Compression, 1u16).unwrap();
    dir.write_tag(Tag::PhotometricInterpretation, if samples == 3 { 2u16 } else { 1u16 }).unwrap();
    dir.write_tag(Tag::SamplesPerPixel, samples).unwrap();
    dir.write_tag(Tag::PlanarConfiguration, 1u16).unwrap();
    dir.write_tag(Tag::SampleFormat, &vec![sample_format; samples as usize][..]).unwrap();
    dir.write_tag(Tag::TileWidth, tile).unwrap();
    dir.write_tag(Tag::TileLength, tile).unwrap();
    dir.write_tag(Tag::TileOffsets, &offsets[..]).unwrap();
    dir.write_tag(Tag::TileByteCounts, &counts[..]).unwrap();
    dir.write_tag(Tag::ModelPixelScaleTag, &[t.res, t.res, 0.0][..]).unwrap();
    dir.write_tag(Tag::ModelTiepointTag, &[0.0, 0.0, 0.0, t.x0, t.y0, 0.0][..]).unwrap();
    dir.write_tag(Tag::GeoKeyDirectoryTag, &[1u16, 1, 0, 2, 1025, 0, 1, 1, 3072, 0, 1, 32649][..]).unwrap();
    if let Some(nd) = nodata {
        dir.write_tag(Tag::GdalNodata, nd).unwrap();
    }
    dir.finish().unwrap();
}

#[test]
fn tiled_16bit_ortho_and_int16_dsm_windows() {
    let d = scratch("tiled");
    let t = GeoTransform { x0: 694_800.0, y0: 3_130_700.0, res: 0.5 };
    let (w, h) = (77u32, 53u32);
    let val = |x: u32, y: u32, s: u16| (x * 700 + y * 11 + s as u32 * 5000) as u16;
    write_tiled(&d.join("ortho16.tif"), w, h, 16, 3, 1, val, &t, None);
    let mut f = RasterFile::open(&d.join("ortho16.tif")).unwrap();
    assert_eq!((f.info().width, f.info().height, f.info().samples, f.info().bits), (w, h, 3, 16));
    assert_eq!(f.info().transform, Some(t));
    assert_eq!(f.info().zone, Some(ZONE49));
    // A window straddling tiles and the image edge.
    let win = read_ortho_window(&mut f, 60, 40, 25, 20).unwrap();
    for y in 0..20 {
        for x in 0..25 {
            let (gx, gy) = (60 + x as u32, 40 + y as u32);
            let i = y * 25 + x;
            if gx < w && gy < h {
                assert_eq!(win.valid[i], 1.0);
                for s in 0..3 {
                    let want = val(gx, gy, s) as f32 * 255.0 / 65535.0;
                    assert!((win.data[s as usize * 500 + i] - want).abs() < 1e-3);
                }
            } else {
                assert_eq!(win.valid[i], 0.0, "outside the image must be invalid");
            }
        }
    }
    // int16 DSM with GDAL_NODATA -9999.
    let dval = |x: u32, y: u32, _s: u16| {
        if (30..34).contains(&x) && (20..24).contains(&y) {
            (-9999i16) as u16
        } else {
            (100 + (x as i32) - (y as i32)) as i16 as u16
        }
    };
    write_tiled(&d.join("dsm16.tif"), w, h, 32, 1, 2, dval, &t, Some("-9999"));
    let mut f = RasterFile::open(&d.join("dsm16.tif")).unwrap();
    assert_eq!(f.info().nodata, Some(-9999.0));
    let dsm = Dsm::read(&mut f, t, 0, 0, w as usize, h as usize).unwrap();
    assert_eq!(dsm.at(10, 5), Some(105.0));
    assert_eq!(dsm.at(31, 21), None, "GDAL_NODATA becomes no-data");
    // Bilinear between centres: exact on this linear surface, None next to the hole.
    let (e, n) = t.pixel_to_utm(10.75, 5.25);
    assert!((dsm.height_at_utm(e, n).unwrap() - (100.0 + 10.25 - 4.75)).abs() < 1e-9);
    let (e, n) = t.pixel_to_utm(30.0, 22.0);
    assert!(dsm.height_at_utm(e, n).is_none());
    let md = MapDsm { map: t, dsm };
    assert!((md.height_at_map_pixel(10.75, 5.25).unwrap() - 105.5).abs() < 1e-9);
    let wp = md.world_at_map_pixel(10.5, 5.5).unwrap();
    assert!((wp[0] - (t.x0 + 5.25)).abs() < 1e-9 && (wp[2] - 105.0).abs() < 1e-9);
    assert!(md.height_at_map_pixel(-3.0, 5.0).is_none(), "outside the DSM");
    // The pose stage's elevation trait sees the same surface.
    use scc_loc::pose::ElevationModel;
    assert_eq!(md.world_at([10.5, 5.5]), Some(wp));
    assert_eq!(md.world_at([31.5, 21.5]), None, "inside the no-data hole");
}

/// Writes a small region (RGBA ortho + f32 DSM with a NaN hole) and its YAML.
fn write_region(root: &Path, yaml_georef: bool) -> (GeoTransform, GeoTransform) {
    let ref_dir = root.join("Data/Reference_map/reg");
    std::fs::create_dir_all(&ref_dir).unwrap();
    std::fs::create_dir_all(root.join("Regions_params")).unwrap();
    let t = GeoTransform { x0: 500_100.0, y0: 2_000_300.0, res: 0.5 };
    let (w, h) = (120u32, 90u32);
    let mut rgba = Vec::new();
    for y in 0..h {
        for x in 0..w {
            rgba.extend_from_slice(&[(x * 2) as u8, (y * 2) as u8, 77, if x < 5 { 0 } else { 255 }]);
        }
    }
    write_geotiff(&ref_dir.join("ref.tif"), w, h, RasterData::Rgba8(&rgba), &t, ZONE49, None, 7).unwrap();
    // DSM at 1 m, its top-left 10 m west and 5 m north of the ortho's.
    let dt = GeoTransform { x0: t.x0 - 10.0, y0: t.y0 + 5.0, res: 1.0 };
    let (dw, dh) = (80usize, 60usize);
    let mut dsm: Vec<f32> = (0..dw * dh).map(|i| 30.0 + (i % dw) as f32 * 0.1).collect();
    dsm[20 * dw + 40] = f32::NAN;
    write_geotiff(&ref_dir.join("dsm.tif"), dw as u32, dh as u32, RasterData::F32(&dsm), &dt, ZONE49, Some(f64::NAN), 9).unwrap();
    let mut yaml = String::from("reg_UTM_SYSTEM: 49N\nreg_SAMPLE_INTERVAL: 10\nreg_UAV_PLACES:\n  - a1\n  - b2\nreg_HIGH_REF_PATH: ./Data/Reference_map/reg/ref.tif\nreg_HIGH_DSM_PATH: ./Data/Reference_map/reg/dsm.tif\n");
    if yaml_georef {
        // The tie point: ortho pixel (20, 10) is DSM pixel (20, 10)·0.5 + (10, 5) = (20, 10).
        yaml += &format!("reg_HIGH_REF_initialX: {}\nreg_HIGH_REF_initialY: {}\nreg_HIGH_REF_resolution: 0.5\nreg_HIGH_DSM_resolution: 1.0\nreg_HIGH_REF_COORDINATE:\n  - 20\n  - 10\nreg_HIGH_DSM_COORDINATE: \n  - 20.0\n  - 10.0\n", t.x0, t.y0);
    }
    std::fs::write(root.join("Regions_params/reg.yaml"), yaml).unwrap();
    (t, dt)
}

#[test]
fn region_yaml_and_geotiff_fallback_agree() {
    for yaml_georef in [true, false] {
        let root = scratch(&format!("region-{yaml_georef}"));
        let (t, dt) = write_region(&root, yaml_georef);
        let reg = Region::load(&root, "reg").unwrap();
        assert_eq!(reg.crs.utm_zone(), Some(ZONE49));
        assert_eq!(reg.ref_transform, t);
        assert!(
            (reg.dsm_transform.x0 - dt.x0).abs() < 1e-9 && (reg.dsm_transform.y0 - dt.y0).abs() < 1e-9 && reg.dsm_transform.res == 1.0,
            "{:?}",
            reg.dsm_transform
        );
        assert_eq!(reg.ref_size, (120, 90));
        assert_eq!(reg.dsm_size, (80, 60));
        assert_eq!(reg.places, vec!["a1".to_string(), "b2".to_string()]);
        assert_eq!(reg.ref_path, root.join("Data/Reference_map/reg/ref.tif"));
        // Ortho window: RGBA alpha 0 is invalid.
        let win = reg.read_ortho(0, 0, 10, 3).unwrap();
        assert_eq!(win.channels, 3);
        assert_eq!(win.valid[2], 0.0);
        assert_eq!(win.valid[7], 1.0);
        assert_eq!(win.data[7], 14.0);
        // DSM under a map window, with margin; the NaN cell is no-data.
        let dsm = reg.read_dsm_for_map_window(10, 10, 50, 40, 5.0).unwrap();
        let (e, n) = dt.pixel_to_utm(40.5, 20.5);
        assert!(dsm.height_at_utm(e, n).is_none());
        let (e, n) = dt.pixel_to_utm(30.5, 20.5);
        assert!((dsm.height_at_utm(e, n).unwrap() - 33.0).abs() < 1e-5);
        let whole = reg.read_dsm().unwrap();
        assert_eq!((whole.width, whole.height), (80, 60));
    }
}

#[test]
fn region_bad_inputs_name_the_problem() {
    let root = scratch("region-bad");
    write_region(&root, true);
    let yaml = root.join("Regions_params/reg.yaml");
    let good = std::fs::read_to_string(&yaml).unwrap();
    // Missing region file.
    let e = Region::load(&root, "nope").unwrap_err().to_string();
    assert!(e.contains("nope.yaml"), "{e}");
    // Missing key.
    std::fs::write(&yaml, good.replace("reg_HIGH_DSM_PATH", "reg_HIGH_DSMX_PATH")).unwrap();
    let e = Region::load(&root, "reg").unwrap_err().to_string();
    assert!(e.contains("reg_HIGH_DSM_PATH"), "{e}");
    // Bad zone, bad number.
    std::fs::write(&yaml, good.replace("49N", "99Q")).unwrap();
    let e = Region::load(&root, "reg").unwrap_err().to_string();
    assert!(e.contains("reg_UTM_SYSTEM") && e.contains("99Q"), "{e}");
    std::fs::write(&yaml, good.replace("reg_HIGH_REF_resolution: 0.5", "reg_HIGH_REF_resolution: fast")).unwrap();
    let e = Region::load(&root, "reg").unwrap_err().to_string();
    assert!(e.contains("reg_HIGH_REF_resolution") && e.contains("fast"), "{e}");
    // Not YAML.
    std::fs::write(&yaml, "reg_UTM_SYSTEM: [49N\n  :: nope").unwrap();
    let e = Region::load(&root, "reg").unwrap_err().to_string();
    assert!(e.contains("cannot parse"), "{e}");
    // Missing raster file.
    std::fs::write(&yaml, good.replace("dsm.tif", "gone.tif")).unwrap();
    let e = Region::load(&root, "reg").unwrap_err().to_string();
    assert!(e.contains("gone.tif"), "{e}");
    // Corrupt raster file.
    std::fs::write(&yaml, &good).unwrap();
    std::fs::write(root.join("Data/Reference_map/reg/dsm.tif"), b"II*\0garbage that is not a tiff directory").unwrap();
    let e = Region::load(&root, "reg").unwrap_err();
    assert!(matches!(e, GeoError::Tiff { .. }), "{e}");
    assert!(e.to_string().contains("dsm.tif"));
    // No georeference anywhere: a plain TIFF and a YAML without the keys.
    let root2 = scratch("region-nogeo");
    write_region(&root2, false);
    let p = root2.join("Data/Reference_map/reg/ref.tif");
    let img = image::RgbImage::new(8, 8);
    img.save_with_format(&p, image::ImageFormat::Tiff).unwrap();
    let e = Region::load(&root2, "reg").unwrap_err();
    assert!(matches!(e, GeoError::NoGeoreference { .. }), "{e}");
    assert!(e.to_string().contains("reg_HIGH_REF_initialX"), "{e}");
}

// ---------------------------------------------------------------- query metadata, prior

fn meta_entry(name: &str) -> serde_json::Value {
    serde_json::json!({
        "name": name, "lat": 28.28, "lon": 112.99, "abs_height": 210.5, "rel_height": 150.0,
        "pitch": -80.0, "yaw": 45.0, "roll": 0.0, "cam_size": 9.83, "focal_len": 13.5,
        "width": 640, "height": 512, "gimbal_model": "H20T"
    })
}

#[test]
fn metadata_loads_per_query_and_names_bad_fields() {
    let root = scratch("meta");
    let places = root.join("Data/Thermal-UAV/test/reg/cs1/Thermal");
    std::fs::create_dir_all(&places).unwrap();
    std::fs::create_dir_all(root.join("Data/metadata")).unwrap();
    for f in ["good.JPG", "nan_pitch.JPG", "up.JPG", "low.JPG", "nofocal.JPG", "bare.JPG", "null_yaw.JPG", "missing_lat.JPG"] {
        std::fs::write(places.join(f), b"x").unwrap();
    }
    let p = |f: &str| format!("./Data/Thermal-UAV/test/reg/cs1/Thermal/{f}");
    let mut items = vec![meta_entry(&p("good.JPG"))];
    let mut e = meta_entry(&p("nan_pitch.JPG"));
    e["pitch"] = serde_json::json!("NaN");
    items.push(e);
    let mut e = meta_entry(&p("up.JPG"));
    e["pitch"] = serde_json::json!(0.0);
    items.push(e);
    let mut e = meta_entry(&p("low.JPG"));
    e["rel_height"] = serde_json::json!(-3.0);
    items.push(e);
    let mut e = meta_entry(&p("nofocal.JPG"));
    e["focal_len"] = serde_json::json!(0);
    items.push(e);
    items.push(meta_entry(&p("absent.JPG"))); // image file missing
    items.push(meta_entry("bare.JPG")); // bare name, found under the region's places
    let mut e = meta_entry(&p("null_yaw.JPG"));
    e["yaw"] = serde_json::Value::Null;
    items.push(e);
    let mut e = meta_entry(&p("missing_lat.JPG"));
    e.as_object_mut().unwrap().remove("lat");
    items.push(e);
    items.push(serde_json::json!(42));
    let path = root.join("Data/metadata/test_Thermal.json");
    std::fs::write(&path, serde_json::to_string(&items).unwrap()).unwrap();

    let qs = load_queries(&root, "test", "reg").unwrap();
    assert_eq!(qs.len(), items.len());
    let expect: [(&str, Option<&str>); 10] = [
        ("good.JPG", None),
        ("nan_pitch.JPG", Some("pitch")),
        ("up.JPG", Some("pitch")),
        ("low.JPG", Some("rel_height")),
        ("nofocal.JPG", Some("focal_len")),
        ("absent.JPG", Some("name")),
        ("bare.JPG", None),
        ("null_yaw.JPG", Some("yaw")),
        ("missing_lat.JPG", Some("lat")),
        ("#9", Some("(entry)")),
    ];
    for (q, (name, field)) in qs.iter().zip(expect) {
        match (q, field) {
            (Ok(q), None) => {
                assert!(q.meta.name.ends_with(name));
                assert!(q.image_path.is_file());
                assert_eq!((q.meta.width, q.meta.height), (640, 512));
            }
            (Err(GeoError::Query { query, field: f, .. }), Some(want)) => {
                assert!(query.ends_with(name), "{query} vs {name}");
                assert_eq!(f, want, "{name}");
            }
            (other, _) => panic!("{name}: unexpected {other:?}"),
        }
    }
    let good = qs[0].as_ref().unwrap();
    let k = good.meta.intrinsics();
    assert!((k.fx - 13.5 / (9.83 / (640f64).hypot(512.0))).abs() < 1e-9 && k.cx == 320.0 && k.cy == 256.0);
    assert!((good.meta.gsd() - 150.0 / (k.fx * 80f64.to_radians().sin())).abs() < 1e-12);

    // CSV with the same columns (plus an unknown one) gives the same metadata.
    let metas: Vec<_> = load_metadata_json(&path).unwrap().into_iter().filter_map(Result::ok).collect();
    let csv = root.join("scene.csv");
    write_metadata_csv(&csv, &metas).unwrap();
    let text = std::fs::read_to_string(&csv).unwrap();
    let text = text.lines().enumerate().map(|(i, l)| if i == 0 { format!("{l},extra") } else { format!("{l},\"x, y\"") }).collect::<Vec<_>>().join("\n");
    std::fs::write(&csv, text + "\n" + &p("bad.JPG") + ",28,113,200,nan,-80,0,0,9.83,13.5,640,512,z\n").unwrap();
    let back = load_metadata_csv(&csv).unwrap();
    assert_eq!(back.len(), metas.len() + 1);
    for (a, b) in back.iter().zip(&metas) {
        let a = a.as_ref().unwrap();
        assert_eq!(a.name, b.name);
        assert!((a.lat - b.lat).abs() < 1e-9 && (a.pitch - b.pitch).abs() < 1e-6 && a.width == b.width);
    }
    let e = back.last().unwrap().as_ref().unwrap_err().to_string();
    assert!(e.contains("bad.JPG") && e.contains("rel_height"), "{e}");
    // locate_images on CSV results keeps per-query errors.
    let located = locate_images(&root, "test", "reg", back);
    assert!(located.last().unwrap().is_err());

    // File-level errors: missing, not JSON, not a list.
    assert!(matches!(load_metadata_json(&root.join("none.json")), Err(GeoError::Io { .. })));
    std::fs::write(root.join("bad.json"), "[{").unwrap();
    assert!(matches!(load_metadata_json(&root.join("bad.json")), Err(GeoError::Parse { .. })));
    std::fs::write(root.join("obj.json"), "{}").unwrap();
    assert!(load_metadata_json(&root.join("obj.json")).unwrap_err().to_string().contains("list"));
}

#[test]
fn evaluation_prior_is_seeded_bounded_and_order_free() {
    let src = PriorSource::default();
    let mut seen = Vec::new();
    for i in 0..400 {
        let name = format!("q{i}");
        let (e, n) = evaluation_prior(&src, &name, 1000.0, 2000.0);
        assert!((e - 1000.0).abs() <= PRIOR_OFFSET_M && (n - 2000.0).abs() <= PRIOR_OFFSET_M);
        assert_eq!((e, n), evaluation_prior(&src, &name, 1000.0, 2000.0), "deterministic");
        seen.push((e - 1000.0, n - 2000.0));
    }
    // Spread over the whole ±120 m square (uniform, not clustered).
    let max_e = seen.iter().map(|s| s.0).fold(f64::MIN, f64::max);
    let min_e = seen.iter().map(|s| s.0).fold(f64::MAX, f64::min);
    assert!(max_e > 100.0 && min_e < -100.0);
    let other = PriorSource::Offset { max_offset_m: PRIOR_OFFSET_M, seed: 99 };
    assert_ne!(evaluation_prior(&other, "q1", 0.0, 0.0), evaluation_prior(&src, "q1", 0.0, 0.0));
    let given = PriorSource::Given([("q1".to_string(), (5.0, 6.0))].into_iter().collect());
    assert_eq!(evaluation_prior(&given, "q1", 0.0, 0.0), (5.0, 6.0));
    assert_eq!(evaluation_prior(&given, "q2", 1.0, 2.0), (1.0, 2.0));
}

#[test]
fn compressed_strips_and_uncompressed_rows_read_the_same_window() {
    use tiff::encoder::{colortype, compression::Lzw, TiffEncoder};
    use tiff::tags::Tag;
    let d = scratch("strips");
    let t = GeoTransform { x0: 300_000.0, y0: 4_000_000.0, res: 2.0 };
    let (w, h) = (97u32, 71u32);
    let vals: Vec<f32> = (0..w * h).map(|i| (i % w) as f32 * 0.25 - (i / w) as f32 + 500.0).collect();
    // LZW-compressed strips of 8 rows (the chunk path), big-endian is not producible here.
    {
        let f = std::fs::File::create(d.join("lzw.tif")).unwrap();
        let mut enc = TiffEncoder::new(std::io::BufWriter::new(f)).unwrap();
        let mut img = enc.new_image_with_compression::<colortype::Gray32Float, _>(w, h, Lzw).unwrap();
        img.rows_per_strip(8).unwrap();
        img.encoder().write_tag(Tag::ModelPixelScaleTag, &[2.0, 2.0, 0.0][..]).unwrap();
        img.encoder().write_tag(Tag::ModelTiepointTag, &[0.0, 0.0, 0.0, t.x0, t.y0, 0.0][..]).unwrap();
        img.write_data(&vals).unwrap();
    }
    // Uncompressed, one strip for the whole image (the raw row path).
    write_geotiff(&d.join("raw.tif"), w, h, RasterData::F32(&vals), &t, ZONE49, None, h).unwrap();
    for file in ["lzw.tif", "raw.tif"] {
        let mut f = RasterFile::open(&d.join(file)).unwrap();
        assert_eq!(f.info().transform, Some(t), "{file}");
        let win = f.read_window(-3, 60, 20, 15).unwrap();
        for y in 0..15i64 {
            for x in 0..20i64 {
                let (gx, gy) = (x - 3, y + 60);
                let got = win.data[(y * 20 + x) as usize];
                if gx < 0 || gy >= h as i64 {
                    assert!(got.is_nan(), "{file}: outside must be NaN");
                } else {
                    assert_eq!(got, vals[(gy * w as i64 + gx) as usize], "{file} ({gx},{gy})");
                }
            }
        }
    }
}

#[test]
fn parameter_structs_default_to_the_paper_and_load_partially() {
    let t: TileParams = serde_yaml::from_str("min_valid: 0.8").unwrap();
    assert_eq!(t, TileParams { min_valid: 0.8, ..TileParams::default() });
    assert_eq!((t.s_gsd, t.cover_percent, t.min_block), (1.5, 60.0, 10));
    let s: SearchParams = serde_yaml::from_str("{}").unwrap();
    assert_eq!(s.side_m, 600.0);
    let r: RayCastParams = serde_yaml::from_str("step_m: 0.1").unwrap();
    assert_eq!((r.step_m, r.max_range_m), (0.1, 5000.0));
    let p: PriorSource = serde_json::from_str(r#"{"offset": {"max_offset_m": 120.0, "seed": 3}}"#).unwrap();
    assert_eq!(p, PriorSource::Offset { max_offset_m: 120.0, seed: 3 });
}

/// Applies a rectification homography to an output position.
fn apply_h(h: &[[f64; 3]; 3], u: f64, v: f64) -> Option<(f64, f64)> {
    let w = h[2][0] * u + h[2][1] * v + h[2][2];
    (w > 0.0).then(|| ((h[0][0] * u + h[0][1] * v + h[0][2]) / w, (h[1][0] * u + h[1][1] * v + h[1][2]) / w))
}

#[test]
fn ground_rectification_is_the_identity_at_nadir_and_the_ground_plane_otherwise() {
    let k = Intrinsics::from_sensor(9.0, 13.0, 320, 256);
    // Nadir: the output is the frame itself.
    let g = k.gsd(120.0, -90.0);
    let r = ground_rectification(&k, -90.0, 120.0, g).unwrap();
    assert_eq!((r.width, r.height), (320, 256));
    for (u, v) in [(0.0, 0.0), (160.0, 128.0), (320.0, 17.5), (3.25, 256.0)] {
        let (x, y) = apply_h(&r.homography, u, v).unwrap();
        assert!((x - u).abs() < 1e-9 && (y - v).abs() < 1e-9, "({u}, {v}) → ({x}, {y})");
    }
    // Oblique, random attitudes and heights: an output pixel is the ground point gsd metres per
    // pixel from the view centre (up = heading), and the homography sends it where the camera
    // model projects that ground point.
    let mut rg = rng("ground_rectification");
    for _ in 0..20 {
        let (pitch, h, yaw) = (rg.uniform(-89.0, -50.0), rg.uniform(60.0, 300.0), rg.uniform(-180.0, 180.0));
        let g = k.gsd(h, pitch);
        let r = ground_rectification(&k, pitch, h, g).unwrap();
        let (cx, cy) = (r.width as f64 / 2.0, r.height as f64 / 2.0);
        // The camera in world axes, view centre at (500, 800) on ground at 20 m.
        let (ve, vn, z0) = (500.0, 800.0, 20.0);
        let (ce, cn) = camera_from_view_centre(ve, vn, h, yaw, pitch);
        let cam = Camera { intrinsics: k, pose: Pose::from_attitude(Vector3::new(ce, cn, z0 + h), yaw, pitch, 0.0) };
        let (sy, cyw) = yaw.to_radians().sin_cos();
        for _ in 0..10 {
            let (u, v) = (rg.uniform(0.0, r.width as f64), rg.uniform(0.0, r.height as f64));
            // Ground offset: right of the heading and along it.
            let (a, b) = ((u - cx) * g, -(v - cy) * g);
            let p = Vector3::new(ve + a * cyw + b * sy, vn - a * sy + b * cyw, z0);
            match (cam.project(&p), apply_h(&r.homography, u, v)) {
                (Some((x, y)), Some((hx, hy))) => assert!((x - hx).abs() < 1e-6 && (y - hy).abs() < 1e-6, "pitch {pitch}: ({x}, {y}) vs ({hx}, {hy})"),
                (None, None) => {}
                (a, b) => panic!("pitch {pitch}: camera {a:?}, homography {b:?}"),
            }
        }
        // The centre is the principal point, and the frame's corners fall inside the output.
        let (x, y) = apply_h(&r.homography, cx, cy).unwrap();
        assert!((x - k.cx).abs() < 1e-9 && (y - k.cy).abs() < 1e-9);
        assert!(r.width >= 320 && r.height >= 200, "{} × {}", r.width, r.height);
    }
    for (pitch, h, g) in [(0.0, 100.0, 0.1), (-95.0, 100.0, 0.1), (-60.0, -1.0, 0.1), (-60.0, 100.0, 0.0), (f64::NAN, 100.0, 0.1)] {
        assert!(ground_rectification(&k, pitch, h, g).is_none(), "({pitch}, {h}, {g})");
    }
}
