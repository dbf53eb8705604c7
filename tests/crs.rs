//! Maps in CRSs other than WGS84 / UTM, georeferences the pipeline refuses (with the `gdalwarp`
//! command that fixes them), and regions built from rasters in memory.

mod common;

use std::path::{Path, PathBuf};

use scc_loc::geo::crs::MapCrs;
use scc_loc::geo::query::QueryMeta;
use scc_loc::geo::raster::{read_ortho_window, write_geotiff_tagged, Dsm, GeoTags, GeoTransform, OrthoWindow, RasterData, RasterFile, TiffCrs};
use scc_loc::geo::region::Region;
use scc_loc::geo::utm::{utm_to_wgs84, wgs84_to_utm, UtmZone, WGS84_A};
use scc_loc::geo::GeoPoint;
use scc_loc::imaging::load_image;
use scc_loc::pipeline::{Localization, Localizer, LocalizerConfig, QueryInput};

fn demo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("demo/scene")
}

fn tmp(case: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("sccloc_crs_{case}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(d.join("Regions_params")).unwrap();
    d
}

/// Meridian arc from the equator to `lat_deg` on an ellipsoid (a, f), metres: Simpson's rule
/// on `a(1−e²)/(1−e² sin²φ)^{3/2}`, independent of both projection codes under test.
fn meridian_arc(lat_deg: f64, a: f64, f: f64) -> f64 {
    let e2 = f * (2.0 - f);
    let m = |phi: f64| a * (1.0 - e2) / (1.0 - e2 * phi.sin().powi(2)).powf(1.5);
    let n = 2000;
    let h = lat_deg.to_radians() / n as f64;
    let mut s = m(0.0) + m(lat_deg.to_radians());
    for i in 1..n {
        s += m(i as f64 * h) * if i % 2 == 1 { 4.0 } else { 2.0 };
    }
    s * h / 3.0
}

/// GRS80 flattening (ETRS89, CGCS2000's is the same to 1e-11).
const GRS80_F: f64 = 1.0 / 298.257_222_101;

#[test]
fn epsg_grids_match_published_and_independent_values() {
    // EPSG Guidance Note 7-2, Popular Visualisation Pseudo-Mercator example: 24°22'54.433"N,
    // 100°20'W is E −11 169 055.58 m, N 2 800 000.00 m.
    let lat = 24.0 + 22.0 / 60.0 + 54.433 / 3600.0;
    let lon = -(100.0 + 20.0 / 60.0);
    let webm = MapCrs::from_epsg(3857, (-11_169_055.58, 2_800_000.0)).unwrap();
    let (e, n) = webm.wgs84_to_metric(lat, lon).unwrap();
    let g = webm.map_point(e, n);
    assert_eq!(g.epsg, 3857);
    assert!((g.x + 11_169_055.58).abs() < 0.01 && (g.y - 2_800_000.0).abs() < 0.01, "{g:?}");
    let (la, lo) = webm.metric_to_wgs84(e, n).unwrap();
    assert!((la - lat).abs() < 1e-9 && (lo - lon).abs() < 1e-9, "{la} {lo}");
    // Its metric frame is ground metres at the centre: 1/cos φ scaling (within Web Mercator's
    // 0.5 % north–south vs east–west difference).
    let sec = 1.0 / lat.to_radians().cos();
    assert!((webm.grid_scale() / sec - 1.0).abs() < 5e-3, "{} vs {sec}", webm.grid_scale());

    // ETRS89 / UTM 32N (EPSG:25832), on the central meridian: E = 500 000, N = 0.9996 × the
    // GRS80 meridian arc; off it, the project's own WGS84 / UTM series (same ellipsoid to 1e-11).
    let etrs = MapCrs::from_epsg(25832, (500_000.0, 5_761_000.0)).unwrap();
    assert_eq!(etrs.grid_scale(), 1.0);
    let (e, n) = etrs.wgs84_to_metric(52.0, 9.0).unwrap();
    let want = 0.9996 * meridian_arc(52.0, WGS84_A, GRS80_F);
    assert!((e - 500_000.0).abs() < 1e-3 && (n - want).abs() < 1e-3, "({e}, {n}) vs {want}");
    let zone32 = UtmZone::new(32, true).unwrap();
    for (la, lo) in [(47.3, 7.1), (54.9, 11.8), (50.0, 9.0)] {
        let (e, n) = etrs.wgs84_to_metric(la, lo).unwrap();
        let (ue, un) = wgs84_to_utm(la, lo, zone32);
        assert!((e - ue).abs() < 2e-3 && (n - un).abs() < 2e-3, "({la}, {lo}): ({e}, {n}) vs ({ue}, {un})");
        let (bl, bo) = etrs.metric_to_wgs84(e, n).unwrap();
        assert!((bl - la).abs() < 1e-9 && (bo - lo).abs() < 1e-9);
    }

    // CGCS2000 / 3-degree Gauss-Krüger CM 114E (EPSG:4547, k = 1): the arc itself.
    let gk = MapCrs::from_epsg(4547, (500_000.0, 3_300_000.0)).unwrap();
    let (e, n) = gk.wgs84_to_metric(30.0, 114.0).unwrap();
    let want = meridian_arc(30.0, WGS84_A, GRS80_F);
    assert!((e - 500_000.0).abs() < 1e-3 && (n - want).abs() < 1e-3, "({e}, {n}) vs {want}");

    // WGS84 / UTM codes keep the project's exact series, bit for bit.
    let utm = MapCrs::from_epsg(32649, (0.0, 0.0)).unwrap();
    assert_eq!(utm.utm_zone(), Some(UtmZone::new(49, true).unwrap()));
    assert_eq!(utm.wgs84_to_metric(28.3, 113.0).unwrap(), wgs84_to_utm(28.3, 113.0, UtmZone::new(49, true).unwrap()));

    // What cannot be a map grid is named.
    for (code, says) in [(4326, "geographic"), (2227, "grid units"), (32767, "user-defined"), (65000, "EPSG table")] {
        let e = MapCrs::from_epsg(code, (0.0, 0.0)).unwrap_err().to_string();
        assert!(e.contains(&format!("EPSG:{code}")) && e.contains(says), "{code}: {e}");
    }
}

/// The demo rasters (UTM 49N) as memory: the ortho window, its transform and the DSM.
fn demo_rasters() -> (OrthoWindow, GeoTransform, Dsm) {
    let region = Region::load(&demo(), "demo").unwrap();
    let mut f = RasterFile::open(&region.ref_path).unwrap();
    let (w, h) = region.ref_size;
    let ortho = read_ortho_window(&mut f, 0, 0, w as usize, h as usize).unwrap();
    (ortho, region.ref_transform, region.read_dsm().unwrap())
}

/// Bilinear sample of plane `k` of `data` (`w × h`) at continuous pixel (x, y); `None` off it.
fn bilinear(data: &[f32], w: usize, h: usize, x: f64, y: f64) -> Option<f32> {
    let (u, v) = (x - 0.5, y - 0.5);
    if !(u >= 0.0 && v >= 0.0 && u <= (w - 1) as f64 && v <= (h - 1) as f64) {
        return None;
    }
    let (c, r) = ((u.floor() as usize).min(w - 2), (v.floor() as usize).min(h - 2));
    let (fu, fv) = ((u - c as f64) as f32, (v - r as f64) as f32);
    let at = |cc: usize, rr: usize| data[rr * w + cc];
    let s = at(c, r) * (1.0 - fu) * (1.0 - fv) + at(c + 1, r) * fu * (1.0 - fv) + at(c, r + 1) * (1.0 - fu) * fv + at(c + 1, r + 1) * fu * fv;
    (!s.is_nan()).then_some(s)
}

/// Writes the demo scene reprojected into EPSG `code` (grid pixels of about `ground_res`
/// ground metres, bilinear from the UTM rasters) under `root`, with a region file that names
/// no zone (the CRS comes from the GeoTIFF keys).
fn write_reprojected_demo(root: &Path, code: u32, ground_res: f64) {
    let zone = UtmZone::new(49, true).unwrap();
    let (ortho, t, dsm) = demo_rasters();
    let (w, h) = (ortho.width, ortho.height);
    let centre_utm = t.pixel_to_utm(w as f64 / 2.0, h as f64 / 2.0);
    let (clat, clon) = utm_to_wgs84(centre_utm.0, centre_utm.1, zone);
    let probe = MapCrs::from_epsg(code, (0.0, 0.0)).unwrap();
    let centre = {
        let (e, n) = probe.wgs84_to_metric(clat, clon).unwrap();
        let g = probe.map_point(e, n);
        (g.x, g.y)
    };
    let crs = MapCrs::from_epsg(code, centre).unwrap();
    let res = ground_res * crs.grid_scale();
    let (ow, oh) = (w, h);
    let (x0, y0) = (centre.0 - ow as f64 / 2.0 * res, centre.1 + oh as f64 / 2.0 * res);
    let (mut rgba, mut heights) = (vec![0u8; ow * oh * 4], vec![f32::NAN; ow * oh]);
    let n = w * h;
    for r in 0..oh {
        for c in 0..ow {
            let (gx, gy) = (x0 + (c as f64 + 0.5) * res, y0 - (r as f64 + 0.5) * res);
            let (e, nn) = crs.grid_to_metric(gx, gy);
            let (lat, lon) = crs.metric_to_wgs84(e, nn).unwrap();
            let (ue, un) = wgs84_to_utm(lat, lon, zone);
            let (px, py) = t.utm_to_pixel(ue, un);
            let i = r * ow + c;
            let valid = bilinear(&ortho.valid, w, h, px, py).is_some_and(|v| v > 0.999);
            if valid {
                for k in 0..3 {
                    let plane = &ortho.data[k.min(ortho.channels - 1) * n..][..n];
                    rgba[i * 4 + k] = bilinear(plane, w, h, px, py).unwrap_or(0.0).round().clamp(0.0, 255.0) as u8;
                }
                rgba[i * 4 + 3] = 255;
            }
            let (dx, dy) = dsm.transform.utm_to_pixel(ue, un);
            heights[i] = bilinear(&dsm.data, dsm.width, dsm.height, dx, dy).unwrap_or(f32::NAN);
        }
    }
    let dir = root.join("Data/Reference_map/demo");
    std::fs::create_dir_all(&dir).unwrap();
    let tags = GeoTags { x0, y0, sx: res, sy: res, crs: TiffCrs::Projected(code as u16), matrix: None };
    write_geotiff_tagged(&dir.join("ref.tif"), ow as u32, oh as u32, RasterData::Rgba8(&rgba), &tags, None, 16).unwrap();
    write_geotiff_tagged(&dir.join("dsm.tif"), ow as u32, oh as u32, RasterData::F32(&heights), &tags, Some(f64::NAN), 16).unwrap();
    std::fs::write(
        root.join("Regions_params/demo.yaml"),
        "demo_HIGH_REF_PATH: ./Data/Reference_map/demo/ref.tif\ndemo_HIGH_DSM_PATH: ./Data/Reference_map/demo/dsm.tif\n",
    )
    .unwrap();
}

fn demo_meta(i: usize) -> QueryMeta {
    let text = std::fs::read_to_string(demo().join("Data/metadata/test_Thermal.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    QueryMeta::from_json(&v[i], i).unwrap()
}

/// Localizes demo query `i` against `region` from a prior 30 m east and 20 m south of the
/// truth (given to each region as WGS84, as a GPS would).
fn localize_demo(loc: &Localizer, region: &Region, i: usize) -> Localization {
    let m = demo_meta(i);
    let zone = UtmZone::new(49, true).unwrap();
    let (te, tn) = wgs84_to_utm(m.lat, m.lon, zone);
    let (plat, plon) = utm_to_wgs84(te + 30.0, tn - 20.0, zone);
    let image = load_image(demo().join(m.name.trim_start_matches("./"))).unwrap();
    let prior = region.from_wgs84(plat, plon).unwrap();
    loc.localize(region, &QueryInput { name: m.name.clone(), image, meta: m, prior }, false)
}

/// Ground distance between two WGS84 positions, metres (through UTM 49N, the demo's zone).
fn ground_distance(a: (f64, f64), b: (f64, f64)) -> f64 {
    let zone = UtmZone::new(49, true).unwrap();
    let (p, q) = (wgs84_to_utm(a.0, a.1, zone), wgs84_to_utm(b.0, b.1, zone));
    (p.0 - q.0).hypot(p.1 - q.1)
}

/// Demo query 1 localized on the UTM original and on `other` (labelled `label`): both
/// positions and their distances to the truth, metres.
fn against_the_original(ctx: &scc_loc::gpu::GpuContext, other: &Region, label: &str) -> (GeoPoint, GeoPoint, f64, f64) {
    let utm = Region::load(&demo(), "demo").unwrap();
    let loc = Localizer::new(ctx, LocalizerConfig::default(), None).unwrap();
    let m = demo_meta(0);
    let a = localize_demo(&loc, &utm, 0);
    let b = localize_demo(&loc, other, 0);
    let (pa, pb) = (a.position.unwrap_or_else(|| panic!("UTM: {:?}", a.error)), b.position.unwrap_or_else(|| panic!("{label}: {:?}", b.error)));
    let (da, db) = (ground_distance((pa.lat, pa.lon), (m.lat, m.lon)), ground_distance((pb.lat, pb.lon), (m.lat, m.lon)));
    (pa, pb, da, db)
}

#[test]
fn a_web_mercator_map_localizes_like_its_utm_original() {
    let ctx = common::ctx();
    let root = tmp("webmerc");
    write_reprojected_demo(&root, 3857, 0.5);
    let merc = Region::load(&root, "demo").unwrap();
    assert_eq!(merc.crs.epsg(), 3857);
    // The metric frame is the grid scaled to ground metres at the centre (1/cos 28.3° ≈ 1.136).
    assert!((merc.crs.grid_scale() - 1.136).abs() < 0.01, "{}", merc.crs.grid_scale());
    assert!((merc.ref_transform.res - 0.5).abs() < 1e-9, "{}", merc.ref_transform.res);
    let (pa, pb, da, db) = against_the_original(ctx, &merc, "3857");
    let dab = ground_distance((pa.lat, pa.lon), (pb.lat, pb.lon));
    eprintln!("UTM {da:.2} m, Web Mercator {db:.2} m from the truth, {dab:.2} m apart");
    assert!(da < 5.0 && db < 5.0 && dab < 3.0, "UTM {da} m, 3857 {db} m, apart {dab} m");
    // Reported in the map's CRS too: the grid position is the WGS84 position projected.
    let g = pb.map.unwrap();
    assert_eq!(g.epsg, 3857);
    let (e, n) = merc.from_wgs84(pb.lat, pb.lon).unwrap();
    let want = merc.to_map_crs(e, n);
    assert!((g.x - want.x).abs() < 1e-3 && (g.y - want.y).abs() < 1e-3, "{g:?} vs {want:?}");
    // And the UTM map reports its own grid as its CRS.
    assert_eq!(pa.map.map(|p| (p.epsg, p.x, p.y)), Some((32649, pa.e, pa.n)));
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn a_gauss_kruger_map_loads_in_its_own_grid() {
    let root = tmp("gk");
    write_reprojected_demo(&root, 4547, 0.5);
    let r = Region::load(&root, "demo").unwrap();
    assert_eq!((r.crs.epsg(), r.crs.grid_scale(), r.crs.utm_zone()), (4547, 1.0, None));
    // Grid metres are the metric frame: the file's tags unchanged.
    let f = RasterFile::open(&r.ref_path).unwrap();
    assert_eq!(f.info().transform, Some(r.ref_transform));
    assert_eq!(f.info().projected_epsg, Some(4547));
    // The map centre goes to WGS84 and back through proj4rs to well under a millimetre.
    let (e, n) = r.map_pixel_to_utm(250.0, 250.0);
    let (lat, lon) = r.to_wgs84(e, n).unwrap();
    let (e2, n2) = r.from_wgs84(lat, lon).unwrap();
    assert!((e - e2).abs() < 1e-4 && (n - n2).abs() < 1e-4);
    // It is where the UTM original says (CGCS2000 is taken as WGS84).
    let utm = Region::load(&demo(), "demo").unwrap();
    let (ue, un) = utm.map_pixel_to_utm(250.0, 250.0);
    let (ulat, ulon) = utm.to_wgs84(ue, un).unwrap();
    assert!(ground_distance((lat, lon), (ulat, ulon)) < 1.0);
    let _ = std::fs::remove_dir_all(&root);
}

/// A tiny two-raster region under `root` with the given ortho and DSM tags.
fn tiny_region(root: &Path, ortho: &GeoTags, dsm: &GeoTags, yaml_extra: &str) -> Result<Region, String> {
    let dir = root.join("Data/Reference_map/demo");
    std::fs::create_dir_all(&dir).unwrap();
    let (w, h) = (8u32, 6u32);
    write_geotiff_tagged(&dir.join("ref.tif"), w, h, RasterData::Gray8(&[100u8; 48]), ortho, None, 4).unwrap();
    write_geotiff_tagged(&dir.join("dsm.tif"), w, h, RasterData::F32(&[5.0f32; 48]), dsm, None, 4).unwrap();
    std::fs::write(
        root.join("Regions_params/demo.yaml"),
        format!("{yaml_extra}demo_HIGH_REF_PATH: ./Data/Reference_map/demo/ref.tif\ndemo_HIGH_DSM_PATH: ./Data/Reference_map/demo/dsm.tif\n"),
    )
    .unwrap();
    Region::load(root, "demo").map_err(|e| e.to_string())
}

#[test]
fn unusable_georeferences_are_refused_with_the_gdalwarp_fix() {
    let root = tmp("refused");
    let good = GeoTags { x0: 400_000.0, y0: 5_800_000.0, sx: 0.5, sy: 0.5, crs: TiffCrs::Projected(25832), matrix: None };
    tiny_region(&root, &good, &good, "").unwrap();
    let ortho = root.join("Data/Reference_map/demo/ref.tif");
    let dsm = root.join("Data/Reference_map/demo/dsm.tif");
    // Pixel sizes differing by decimal noise (2e-7) are square, at their geometric mean.
    let r = tiny_region(&root, &GeoTags { sy: 0.5000001, ..good }, &good, "").unwrap();
    assert!((r.ref_transform.res - (0.5f64 * 0.5000001).sqrt()).abs() < 1e-15, "{}", r.ref_transform.res);
    // Non-square pixels are read on the square grid of the finer size (8 × 6 file pixels of
    // 0.5 × 0.75 m: 8 × 9 grid pixels of 0.5 m); an aspect beyond 4 is refused with the fix.
    let r = tiny_region(&root, &GeoTags { sy: 0.75, ..good }, &good, "").unwrap();
    assert_eq!((r.ref_transform.res, r.ref_size), (0.5, (8, 9)));
    let e = tiny_region(&root, &GeoTags { sy: 2.5, ..good }, &good, "").unwrap_err();
    let fix = format!("gdalwarp -tr 0.5 0.5 -r bilinear {} ", ortho.display());
    assert!(e.contains("0.5 × 2.5") && e.contains("aspect") && e.contains(&fix), "{e}");
    // Rotated grid: warp north-up.
    let (c, s) = (10f64.to_radians().cos() * 0.5, 10f64.to_radians().sin() * 0.5);
    let m = [c, -s, 0.0, 400_000.0, -s, -c, 0.0, 5_800_000.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
    let e = tiny_region(&root, &GeoTags { matrix: Some(m), ..good }, &good, "").unwrap_err();
    assert!(e.contains("rotated") && e.contains(&format!("gdalwarp -r bilinear {}", ortho.display())), "{e}");
    // A north-up ModelTransformation with non-square pixels: 0.5 × 0.25 is read at 0.25 m,
    // 0.5 × 0.1 refused.
    let m = [0.5, 0.0, 0.0, 400_000.0, 0.0, -0.25, 0.0, 5_800_000.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
    let r = tiny_region(&root, &good, &GeoTags { matrix: Some(m), ..good }, "").unwrap();
    assert_eq!((r.dsm_transform.res, r.dsm_size), (0.25, (16, 6)));
    let m = [0.5, 0.0, 0.0, 400_000.0, 0.0, -0.1, 0.0, 5_800_000.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
    let e = tiny_region(&root, &good, &GeoTags { matrix: Some(m), ..good }, "").unwrap_err();
    assert!(e.contains(&format!("gdalwarp -tr 0.1 0.1 -r bilinear {}", dsm.display())), "{e}");
    // Degrees: reproject to the UTM zone of the centre (9.0°E, 52°N: zone 32N) at ~0.5 m.
    let geo = GeoTags { x0: 9.0, y0: 52.0, sx: 0.5 / 111_320.0, sy: 0.5 / 111_320.0, crs: TiffCrs::Geographic(4326), matrix: None };
    let e = tiny_region(&root, &geo, &geo, "").unwrap_err();
    assert!(e.contains("EPSG:4326") && e.contains("gdalwarp -t_srs EPSG:32632 -tr 0.5 0.5"), "{e}");
    // Ortho and DSM in different CRSs: both files and both codes, and the warp of the DSM.
    let e = tiny_region(&root, &good, &GeoTags { crs: TiffCrs::Projected(25833), ..good }, "").unwrap_err();
    assert!(
        e.contains(&dsm.display().to_string())
            && e.contains(&ortho.display().to_string())
            && e.contains("EPSG:25833")
            && e.contains("EPSG:25832")
            && e.contains(&format!("gdalwarp -t_srs EPSG:25832 -tr 0.5 0.5 -r bilinear {}", dsm.display())),
        "{e}"
    );
    // A grid in US feet.
    let e = tiny_region(&root, &GeoTags { crs: TiffCrs::Projected(2227), ..good }, &GeoTags { crs: TiffCrs::Projected(2227), ..good }, "").unwrap_err();
    assert!(e.contains("EPSG:2227") && e.contains("grid units") && e.contains("gdalwarp -t_srs EPSG:326zz"), "{e}");
    // The region file's CRS must agree with the files'.
    let e = tiny_region(&root, &good, &good, "demo_CRS: EPSG:25833\n").unwrap_err();
    assert!(e.contains("demo_CRS") && e.contains("25832") && e.contains("25833"), "{e}");
    let r = tiny_region(&root, &good, &good, "demo_CRS: EPSG:25832\n").unwrap();
    assert_eq!(r.crs.epsg(), 25832);
    let e = tiny_region(&root, &good, &good, "demo_CRS: ETRS89\n").unwrap_err();
    assert!(e.contains("demo_CRS") && e.contains("ETRS89"), "{e}");
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn in_memory_regions_check_their_rasters() {
    let t = GeoTransform { x0: 400_000.0, y0: 5_800_000.0, res: 0.5 };
    let ortho = || OrthoWindow::from_u8(4, 3, 3, &[7u8; 36]).unwrap();
    let dsm = |t: GeoTransform| Dsm::new(t, 4, 3, vec![1.0; 12]).unwrap();
    let r = Region::from_rasters("m", ortho(), t, dsm(t), 25832).unwrap();
    assert!(r.is_in_memory() && r.open_ortho().is_err());
    assert_eq!((r.ref_size, r.crs.epsg()), ((4, 3), 25832));
    // Windows past the edge come back invalid / no-data, as from a file.
    let w = r.read_ortho(-1, 0, 3, 2).unwrap();
    assert_eq!((w.valid[0], w.valid[1], w.data[1]), (0.0, 1.0, 7.0));
    let d = r.read_dsm_for_map_window(0, 0, 4, 3, 0.0).unwrap();
    assert_eq!(d.at(0, 0), Some(1.0));
    // Bad inputs are named.
    let e = OrthoWindow::from_u8(4, 3, 3, &[7u8; 35]).unwrap_err().to_string();
    assert!(e.contains("36 bytes") && e.contains("35"), "{e}");
    let e = OrthoWindow::from_u8(4, 3, 2, &[7u8; 24]).unwrap_err().to_string();
    assert!(e.contains("channels"), "{e}");
    let far = GeoTransform { x0: 500_000.0, ..t };
    let e = Region::from_rasters("m", ortho(), t, dsm(far), 25832).unwrap_err().to_string();
    assert!(e.contains("does not overlap") && e.contains("memory:m/dsm"), "{e}");
    let e = Region::from_rasters("m", ortho(), GeoTransform { res: f64::NAN, ..t }, dsm(t), 25832).unwrap_err().to_string();
    assert!(e.contains("ortho_transform"), "{e}");
    let e = Region::from_rasters("m", ortho(), t, dsm(t), 4326).unwrap_err().to_string();
    assert!(e.contains("EPSG:4326") && e.contains("geographic"), "{e}");
}

#[test]
fn an_in_memory_region_localizes_like_the_file_region() {
    let ctx = common::ctx();
    let files = Region::load(&demo(), "demo").unwrap();
    let (ortho, t, dsm) = demo_rasters();
    let memory = Region::from_rasters("demo", ortho, t, dsm, 32649).unwrap();
    assert_eq!((memory.ref_transform, memory.dsm_transform, memory.ref_size), (files.ref_transform, files.dsm_transform, files.ref_size));
    // One localizer, called per frame, against either region.
    let loc = Localizer::new(ctx, LocalizerConfig::default(), None).unwrap();
    for i in 0..2 {
        let (a, b) = (localize_demo(&loc, &files, i), localize_demo(&loc, &memory, i));
        let (pa, pb) = (a.position.unwrap_or_else(|| panic!("{i}: {:?}", a.error)), b.position.unwrap_or_else(|| panic!("{i}: {:?}", b.error)));
        assert!((pa.e - pb.e).abs() < 1e-6 && (pa.n - pb.n).abs() < 1e-6 && (pa.alt - pb.alt).abs() < 1e-6, "{i}: {pa:?} vs {pb:?}");
        assert_eq!(a.selected_rank, b.selected_rank);
    }
}

#[test]
fn non_square_pixels_are_read_on_the_square_grid() {
    // A ramp h = a·E + b·N on file pixels of 0.5 × 1.0 m: bilinear resampling reproduces a
    // linear field exactly, so every grid pixel whose four file neighbours hold data must read
    // the ramp at its own centre; a no-data pixel stays no-data around it (nearest), not blended.
    let root = tmp("nonsquare");
    std::fs::create_dir_all(&root).unwrap();
    let path = root.join("ramp.tif");
    let (w, h, sx, sy) = (13usize, 7usize, 0.5, 1.0);
    let (x0, y0) = (400_000.0, 5_800_000.0);
    let ramp = |e: f64, n: f64| (0.3 * (e - x0) - 0.7 * (y0 - n) + 50.0) as f32;
    let mut data = vec![0f32; w * h];
    for r in 0..h {
        for c in 0..w {
            data[r * w + c] = ramp(x0 + (c as f64 + 0.5) * sx, y0 - (r as f64 + 0.5) * sy);
        }
    }
    data[3 * w + 6] = f32::NAN;
    let tags = GeoTags { x0, y0, sx, sy, crs: TiffCrs::Projected(25832), matrix: None };
    write_geotiff_tagged(&path, w as u32, h as u32, RasterData::F32(&data), &tags, Some(f64::NAN), 4).unwrap();
    let mut f = RasterFile::open(&path).unwrap();
    let info = f.info().clone();
    let t = info.transform.unwrap();
    assert_eq!((t.res, t.x0, t.y0, info.width, info.height), (0.5, x0, y0, 13, 14));
    let win = f.read_window(-1, -1, 15, 16).unwrap();
    let (mut exact, mut holes) = (0, 0);
    for r in 0..16i64 {
        for c in 0..15i64 {
            let v = win.data[(r * 15 + c) as usize];
            let (gc, gr) = (c - 1, r - 1);
            let (e, n) = t.pixel_to_utm(gc as f64 + 0.5, gr as f64 + 0.5);
            // The file pixel position of this centre and its four neighbours.
            let (u, q) = ((e - x0) / sx - 0.5, (y0 - n) / sy - 0.5);
            let inside = |a: f64, len: usize| a >= 0.0 && a < (len - 1) as f64;
            // The hole (6, 3) is one of the four bilinear neighbours.
            let near_hole = matches!(u.floor() as i64, 5 | 6) && matches!(q.floor() as i64, 2 | 3);
            if !(0..13).contains(&gc) || !(0..14).contains(&gr) {
                assert!(v.is_nan(), "({gc}, {gr}) outside the grid: {v}");
            } else if inside(u, w) && inside(q, h) && !near_hole {
                assert!((v - ramp(e, n)).abs() < 1e-3, "({gc}, {gr}): {v} vs {}", ramp(e, n));
                exact += 1;
            } else if near_hole {
                // Nearest file pixel: the hole itself or a true ramp value, never a blend.
                let (nc, nr) = ((u + 0.5).floor() as usize, (q + 0.5).floor() as usize);
                let want = data[nr * w + nc];
                assert!(v.is_nan() == want.is_nan() && (v.is_nan() || v == want), "({gc}, {gr}): {v} vs {want}");
                holes += v.is_nan() as usize;
            }
        }
    }
    assert!(exact > 120 && holes >= 2, "{exact} exact, {holes} no-data");
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn a_map_of_non_square_pixels_localizes_like_its_square_original() {
    // The demo ortho resampled to 0.5 × 0.75 m pixels (rows bilinear), the DSM as it is.
    let ctx = common::ctx();
    let root = tmp("aniso");
    let (ortho, t, dsm) = demo_rasters();
    let (w, h) = (ortho.width, ortho.height);
    let sy = 0.75;
    let oh = (h as f64 * t.res / sy).floor() as usize;
    let n = w * h;
    let mut rgba = vec![0u8; w * oh * 4];
    for r in 0..oh {
        let y = (r as f64 + 0.5) * sy / t.res;
        for c in 0..w {
            let i = r * w + c;
            let x = c as f64 + 0.5;
            if bilinear(&ortho.valid, w, h, x, y).is_some_and(|v| v > 0.999) {
                for k in 0..3 {
                    let plane = &ortho.data[k.min(ortho.channels - 1) * n..][..n];
                    rgba[i * 4 + k] = bilinear(plane, w, h, x, y).unwrap_or(0.0).round().clamp(0.0, 255.0) as u8;
                }
                rgba[i * 4 + 3] = 255;
            }
        }
    }
    let dir = root.join("Data/Reference_map/demo");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::create_dir_all(root.join("Regions_params")).unwrap();
    let otags = GeoTags { x0: t.x0, y0: t.y0, sx: t.res, sy, crs: TiffCrs::Projected(32649), matrix: None };
    write_geotiff_tagged(&dir.join("ref.tif"), w as u32, oh as u32, RasterData::Rgba8(&rgba), &otags, None, 16).unwrap();
    let d = dsm.transform;
    let dtags = GeoTags { x0: d.x0, y0: d.y0, sx: d.res, sy: d.res, crs: TiffCrs::Projected(32649), matrix: None };
    write_geotiff_tagged(&dir.join("dsm.tif"), dsm.width as u32, dsm.height as u32, RasterData::F32(&dsm.data), &dtags, Some(f64::NAN), 16).unwrap();
    std::fs::write(
        root.join("Regions_params/demo.yaml"),
        "demo_HIGH_REF_PATH: ./Data/Reference_map/demo/ref.tif\ndemo_HIGH_DSM_PATH: ./Data/Reference_map/demo/dsm.tif\n",
    )
    .unwrap();
    let aniso = Region::load(&root, "demo").unwrap();
    assert_eq!(aniso.ref_transform.res, t.res);
    assert!((aniso.ref_size.1 as usize).abs_diff(h) <= 1 && aniso.ref_size.0 as usize == w, "{:?} vs {w}×{h}", aniso.ref_size);
    let (_, _, da, db) = against_the_original(ctx, &aniso, "0.5 × 0.75");
    eprintln!("square {da:.2} m, 0.5 × 0.75 m pixels {db:.2} m from the truth");
    assert!(da < 5.0 && db < 5.0, "square {da} m, non-square {db} m");
    let _ = std::fs::remove_dir_all(&root);
}
