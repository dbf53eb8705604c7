//! Field use: telemetry from the command line and from the frame's own XMP/EXIF tags, heights
//! measured from the take-off point or the DSM datum, calibrated cameras with lens distortion.

mod common;

use std::io::Cursor;
use std::path::{Path, PathBuf};
use std::process::Command;

use exif::experimental::Writer;
use exif::{Field, In, Rational, Tag, Value};
use nalgebra::Vector3;
use scc_loc::config::apply_overrides;
use scc_loc::geo::camera::{CameraCalibration, Distortion, Intrinsics, Pose};
use scc_loc::geo::frame_tags::{read_frame_telemetry, XMP_APP1_HEADER};
use scc_loc::geo::query::QueryMeta;
use scc_loc::geo::region::Region;
use scc_loc::geo::telemetry::PositionPrior;
use scc_loc::geo::utm::wgs84_to_utm;
use scc_loc::imaging::load_image;
use scc_loc::pipeline::{Localizer, LocalizerConfig, PipelineError, QueryInput};
use scc_loc::pose::{estimate_pose, Correspondence, PoseParams};

fn demo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("demo/scene")
}

fn tmp(case: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("sccloc_field_{case}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// `jpeg` with APP1 segments (EXIF TIFF body, XMP packet) inserted after its SOI marker.
fn with_app1(jpeg: &[u8], exif_tiff: Option<&[u8]>, xmp: Option<&str>) -> Vec<u8> {
    assert_eq!(&jpeg[..2], &[0xFF, 0xD8]);
    let mut out = jpeg[..2].to_vec();
    let mut segment = |body: Vec<u8>| {
        out.extend([0xFF, 0xE1]);
        out.extend(((body.len() + 2) as u16).to_be_bytes());
        out.extend(body);
    };
    if let Some(t) = exif_tiff {
        segment([b"Exif\0\0".as_slice(), t].concat());
    }
    if let Some(x) = xmp {
        segment([XMP_APP1_HEADER, x.as_bytes()].concat());
    }
    out.extend(&jpeg[2..]);
    out
}

fn rational(num: u32, denom: u32) -> Value {
    Value::Rational(vec![Rational { num, denom }])
}

/// Degrees as EXIF's three rationals (degrees, minutes, seconds with 1e-4 s resolution).
fn dms(deg: f64) -> Value {
    let d = deg.abs().floor();
    let m = ((deg.abs() - d) * 60.0).floor();
    let s = ((deg.abs() - d) * 60.0 - m) * 60.0;
    Value::Rational(vec![Rational { num: d as u32, denom: 1 }, Rational { num: m as u32, denom: 1 }, Rational { num: (s * 1e4).round() as u32, denom: 10_000 }])
}

/// An EXIF TIFF body: FocalLength, the focal plane resolution (per cm) and GPS.
fn exif_body(focal: Value, plane_px_per_cm: Option<Value>, lat: f64, lon: f64, alt_m: u32) -> Vec<u8> {
    let f = |tag: Tag, value: Value| Field { tag, ifd_num: In::PRIMARY, value };
    let mut fields = vec![
        f(Tag::FocalLength, focal),
        f(Tag::GPSLatitudeRef, Value::Ascii(vec![if lat < 0.0 { b"S".to_vec() } else { b"N".to_vec() }])),
        f(Tag::GPSLatitude, dms(lat)),
        f(Tag::GPSLongitudeRef, Value::Ascii(vec![if lon < 0.0 { b"W".to_vec() } else { b"E".to_vec() }])),
        f(Tag::GPSLongitude, dms(lon)),
        f(Tag::GPSAltitude, rational(alt_m, 1)),
    ];
    if let Some(r) = plane_px_per_cm {
        fields.push(f(Tag::FocalPlaneXResolution, r.clone()));
        fields.push(f(Tag::FocalPlaneYResolution, r));
        fields.push(f(Tag::FocalPlaneResolutionUnit, Value::Short(vec![3])));
    }
    let mut w = Writer::new();
    for x in &fields {
        w.push_field(x);
    }
    let mut cur = Cursor::new(Vec::new());
    w.write(&mut cur, false).unwrap();
    cur.into_inner()
}

fn small_jpeg(w: u32, h: u32) -> Vec<u8> {
    let img = image::GrayImage::from_fn(w, h, |x, y| image::Luma([((x * 7 + y * 3) % 251) as u8]));
    let mut buf = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut buf, 90).encode_image(&img).unwrap();
    buf
}

#[test]
fn xmp_and_exif_tags_of_a_written_jpeg_are_read() {
    let dir = tmp("tags");
    // Attribute form for the gimbal, element form for the altitudes, DJI's misspelt longitude.
    let xmp = r#"<?xpacket begin="" id="W5M0MpCehiHzreSzNTczkc9d"?><x:xmpmeta xmlns:x="adobe:ns:meta/"><rdf:RDF xmlns:rdf="http://www.w3.org/1999/02/22-rdf-syntax-ns#">
      <rdf:Description rdf:about="" xmlns:drone-dji="http://www.dji.com/drone-dji/1.0/"
        drone-dji:GimbalYawDegree="-112.98" drone-dji:GimbalPitchDegree="-81.55" drone-dji:GimbalRollDegree="+0.40"
        drone-dji:GpsLatitude="28.2871" drone-dji:GpsLongtitude="112.9876">
        <drone-dji:RelativeAltitude>+115.25</drone-dji:RelativeAltitude>
        <drone-dji:AbsoluteAltitude>175.13</drone-dji:AbsoluteAltitude>
      </rdf:Description></rdf:RDF></x:xmpmeta><?xpacket end="w"?>"#;
    // 640 px over 6.4 mm: 1000 px per cm; the sensor is 6.4 × 5.12 mm.
    let exif = exif_body(rational(135, 10), Some(rational(1000, 1)), -33.5, -70.25, 812);
    let p = dir.join("tagged.jpg");
    std::fs::write(&p, with_app1(&small_jpeg(640, 512), Some(&exif), Some(xmp))).unwrap();
    assert_eq!(load_image(&p).unwrap().width, 640, "the tagged JPEG still decodes");
    let t = read_frame_telemetry(&p, 640, 512).unwrap();
    assert_eq!((t.yaw_deg, t.pitch_deg, t.roll_deg), (Some(-112.98), Some(-81.55), Some(0.4)));
    assert_eq!((t.rel_height_m, t.abs_height_m), (Some(115.25), Some(175.13)), "XMP altitudes win over EXIF's");
    assert_eq!(t.prior, Some(PositionPrior::LatLon { lat: 28.2871, lon: 112.9876 }), "XMP position wins over EXIF's");
    assert_eq!(t.focal_mm, Some(13.5));
    let diag = 6.4f64.hypot(5.12);
    assert!((t.sensor_diagonal_mm.unwrap() - diag).abs() < 1e-9, "{:?} vs {diag}", t.sensor_diagonal_mm);

    // EXIF alone: the GPS fix (southern and western signs) and altitude, the 35 mm equivalent.
    let exif = exif_body(rational(9, 1), None, -33.5, -70.25, 812);
    let f35 = Field { tag: Tag::FocalLengthIn35mmFilm, ifd_num: In::PRIMARY, value: Value::Short(vec![36]) };
    let mut w = Writer::new();
    let parsed = exif::Reader::new().read_raw(exif.clone()).unwrap();
    let fields: Vec<Field> = parsed.fields().cloned().collect();
    for x in fields.iter().chain([&f35]) {
        w.push_field(x);
    }
    let mut cur = Cursor::new(Vec::new());
    w.write(&mut cur, false).unwrap();
    let p = dir.join("exif_only.jpg");
    std::fs::write(&p, with_app1(&small_jpeg(64, 48), Some(&cur.into_inner()), None)).unwrap();
    let t = read_frame_telemetry(&p, 64, 48).unwrap();
    let Some(PositionPrior::LatLon { lat, lon }) = t.prior else { panic!("{:?}", t.prior) };
    assert!((lat + 33.5).abs() < 1e-7 && (lon + 70.25).abs() < 1e-7, "{lat} {lon}");
    assert_eq!((t.abs_height_m, t.yaw_deg, t.focal_mm), (Some(812.0), None, Some(9.0)));
    // 9 mm giving a 36 mm field of view: a sensor diagonal of 43.27·9/36 mm.
    assert!((t.sensor_diagonal_mm.unwrap() - 36f64.hypot(24.0) / 4.0).abs() < 1e-9);

    // No tags at all, and a tag with an unusable value named with its file.
    let p = dir.join("plain.jpg");
    std::fs::write(&p, small_jpeg(32, 32)).unwrap();
    assert_eq!(read_frame_telemetry(&p, 32, 32).unwrap(), Default::default());
    let p = dir.join("bad.jpg");
    std::fs::write(&p, with_app1(&small_jpeg(32, 32), None, Some(r#"<r drone-dji:GimbalYawDegree="north"/>"#))).unwrap();
    let e = read_frame_telemetry(&p, 32, 32).unwrap_err().to_string();
    assert!(e.contains("bad.jpg") && e.contains("GimbalYawDegree") && e.contains("north"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

fn demo_meta() -> QueryMeta {
    let text = std::fs::read_to_string(demo().join("Data/metadata/test_Thermal.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    QueryMeta::from_json(&v[0], 0).unwrap()
}

fn sccloc(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_sccloc")).args(args).env("XDG_RUNTIME_DIR", std::env::temp_dir()).output().unwrap()
}

#[test]
fn localize_takes_telemetry_from_the_frame_and_the_command_line() {
    let dir = tmp("cli");
    let m = demo_meta();
    let frame = std::fs::read(demo().join(m.name.trim_start_matches("./"))).unwrap();
    // The demo frame outside the dataset (so no metadata entry), its telemetry in XMP (DJI's
    // ±180° yaw) and EXIF (focal length, the sensor's 9.83 mm diagonal as 320 px over 7.676 mm),
    // the GPS prior 60 m east and 40 m south of the truth.
    let region = Region::load(&demo(), "demo").unwrap();
    let (te, tn) = wgs84_to_utm(m.lat, m.lon, region.crs.utm_zone().unwrap());
    let (plat, plon) = scc_loc::geo::utm::utm_to_wgs84(te + 60.0, tn - 40.0, region.crs.utm_zone().unwrap());
    let xmp = format!(
        r#"<rdf:Description drone-dji:GimbalYawDegree="{:.4}" drone-dji:GimbalPitchDegree="{:.4}" drone-dji:RelativeAltitude="{:.3}" drone-dji:GpsLatitude="{plat:.9}" drone-dji:GpsLongitude="{plon:.9}"/>"#,
        m.yaw - 360.0,
        m.pitch,
        m.rel_height
    );
    let exif = exif_body(rational(135, 10), Some(rational(3_200_000, 7676)), m.lat, m.lon, 175);
    let p = dir.join("field.jpg");
    std::fs::write(&p, with_app1(&frame, Some(&exif), Some(&xmp))).unwrap();
    let root = demo();
    let (root, image) = (root.to_str().unwrap(), p.to_str().unwrap());
    let out = sccloc(&["localize", "--root", root, "--region", "demo", "--image", image, "--json"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    let l: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let (e, n) = (l["position"]["e"].as_f64().unwrap(), l["position"]["n"].as_f64().unwrap());
    let err = (e - te).hypot(n - tn);
    assert!(err < 5.0, "{err} m off ({e}, {n}) vs ({te}, {tn})");
    assert!((l["height_above_ground_m"].as_f64().unwrap() - m.rel_height).abs() < 1e-3);

    // Command-line values override the frame's: a negative --height-agl replaces the frame's
    // RelativeAltitude and is refused by name and value.
    let out = sccloc(&["localize", "--root", root, "--region", "demo", "--image", image, "--yaw", "0", "--pitch", "-45", "--height-agl", "-4"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("`rel_height`") && stderr.contains("-4"), "{stderr}");

    // A frame without tags and without a metadata entry: the first missing field is named with
    // where it can come from.
    let plain = dir.join("plain.jpg");
    std::fs::write(&plain, &frame).unwrap();
    let out = sccloc(&["localize", "--root", root, "--region", "demo", "--image", plain.to_str().unwrap(), "--yaw", "10"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("`pitch`") && stderr.contains("missing") && stderr.contains("--pitch"), "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}

fn demo_query(meta: QueryMeta, prior: (f64, f64)) -> QueryInput {
    let image = load_image(demo().join(meta.name.trim_start_matches("./"))).unwrap();
    QueryInput { name: "q".into(), image, meta, prior }
}

#[test]
fn heights_from_the_take_off_point_or_the_datum_come_from_the_dsm() {
    let ctx = common::ctx();
    let region = Region::load(&demo(), "demo").unwrap();
    let m = demo_meta();
    // The simulator's rel_height is the camera's height above the ground its optical axis hits
    // and abs_height is the camera's DSM height (both off by the same height error), so with the
    // prior at the camera the DSM fixed point must give rel_height back, to within what its stop
    // rule (a change < 0.1 m) leaves on the demo's relief.
    let truth = wgs84_to_utm(m.lat, m.lon, region.crs.utm_zone().unwrap());
    let ground_seen = m.abs_height - m.rel_height;
    let loc = |sets: &[&str]| {
        Localizer::new(ctx, apply_overrides(&LocalizerConfig::default(), &sets.iter().map(|s| s.to_string()).collect::<Vec<_>>()).unwrap(), None).unwrap()
    };
    let height = |l: &Localizer, meta: QueryMeta, prior| l.query_camera(&region, &demo_query(meta, prior)).map(|c| c.meta.rel_height);
    let ground = loc(&[]);
    assert_eq!(height(&ground, m.clone(), truth).unwrap(), m.rel_height, "ground: as given");
    let abs = loc(&["telemetry.height_reference=absolute"]);
    let h = height(&abs, QueryMeta { rel_height: f64::NAN, ..m.clone() }, truth).unwrap();
    assert!((h - m.rel_height).abs() < 0.3, "absolute: {h} vs {}", m.rel_height);
    // Take-off 12 m below the ground seen: rel_height above it is 12 m more.
    let take_off = loc(&["telemetry.height_reference=take_off", &format!("telemetry.take_off_ground_m={}", ground_seen - 12.0)]);
    let h = height(&take_off, QueryMeta { rel_height: m.rel_height + 12.0, abs_height: f64::NAN, ..m.clone() }, truth).unwrap();
    assert!((h - m.rel_height).abs() < 0.3, "take_off: {h} vs {}", m.rel_height);
    // The height each mode needs, missing, is named.
    let e = height(&abs, QueryMeta { abs_height: f64::NAN, ..m.clone() }, truth).unwrap_err().to_string();
    assert!(e.contains("abs_height") && e.contains("absolute"), "{e}");
    let e = height(&ground, QueryMeta { rel_height: f64::NAN, ..m.clone() }, truth).unwrap_err().to_string();
    assert!(e.contains("rel_height") && e.contains("not measured"), "{e}");
    // A camera below the DSM surface.
    let e = height(&abs, QueryMeta { abs_height: ground_seen - 30.0, ..m.clone() }, truth).unwrap_err().to_string();
    assert!(e.contains("not above the ground"), "{e}");
    // Out-of-range settings are named before any work.
    let cfg = apply_overrides(&LocalizerConfig::default(), &["telemetry.take_off_ground_m=1e9".into()]).unwrap();
    assert!(matches!(Localizer::new(ctx, cfg, None), Err(PipelineError::Config(e)) if e.key == "telemetry.take_off_ground_m"));
}

#[test]
fn calibrations_come_from_the_query_or_the_config_and_are_scaled_to_the_frame() {
    let ctx = common::ctx();
    let region = Region::load(&demo(), "demo").unwrap();
    let m = demo_meta();
    let prior = wgs84_to_utm(m.lat, m.lon, region.crs.utm_zone().unwrap());
    // Config calibration for the 320 × 256 frame.
    let sets: Vec<String> = ["camera.fx=400", "camera.fy=402", "camera.cx=161", "camera.cy=127", "camera.k1=-0.1"].iter().map(|s| s.to_string()).collect();
    let loc = Localizer::new(ctx, apply_overrides(&LocalizerConfig::default(), &sets).unwrap(), None).unwrap();
    let c = loc.query_camera(&region, &demo_query(m.clone(), prior)).unwrap();
    assert_eq!((c.k.fx, c.k.fy, c.k.cx, c.k.cy), (400.0, 402.0, 161.0, 127.0));
    assert_eq!(c.distortion.map(|d| d.k1), Some(-0.1));
    // The authors' GSD: rel_height / (fx·sin(−pitch)).
    assert!((c.gsd - m.rel_height / (400.0 * (-m.pitch).to_radians().sin())).abs() < 1e-12);
    // The query's own wins; metadata for a 640 × 512 frame decoded at 320 × 256 scales it.
    let own = CameraCalibration::parse("900,880,330,250").unwrap();
    let c = loc.query_camera(&region, &demo_query(QueryMeta { width: 640, height: 512, camera: Some(own), ..m.clone() }, prior)).unwrap();
    assert_eq!((c.k.fx, c.k.fy, c.k.cx, c.k.cy, c.k.width), (450.0, 440.0, 165.0, 125.0, 320));
    assert_eq!(c.distortion, None);
    // Per-query keys in the metadata, all four intrinsics or an error naming the missing one.
    let mut v = serde_json::to_value(&m).unwrap();
    for (k, x) in [("fx", 400.0), ("fy", 401.0), ("cx", 160.0), ("cy", 128.0), ("k2", 0.02)] {
        v[k] = serde_json::json!(x);
    }
    let q = QueryMeta::from_json(&v, 0).unwrap();
    assert_eq!(q.camera.map(|c| (c.fx, c.distortion.k2, c.distortion.k1)), Some((400.0, 0.02, 0.0)));
    v.as_object_mut().unwrap().remove("cy");
    let e = QueryMeta::from_json(&v, 0).unwrap_err().to_string();
    assert!(e.contains("`cy`") && e.contains("missing"), "{e}");
    v["cy"] = serde_json::json!(1e5);
    let e = QueryMeta::from_json(&v, 0).unwrap_err().to_string();
    assert!(e.contains("`cy`") && e.contains("[0, 256]"), "{e}");
    // Config: partial intrinsics, and distortion without them.
    for (set, key) in [("camera.fx=400", "camera"), ("camera.k1=0.1", "camera.k1")] {
        let cfg = apply_overrides(&LocalizerConfig::default(), &[set.into()]).unwrap();
        assert!(matches!(Localizer::new(ctx, cfg, None), Err(PipelineError::Config(e)) if e.key == key), "{set}");
    }
}

#[derive(serde::Deserialize)]
struct CvCamera {
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    dist: [f64; 5],
    ideal: Vec<[f64; 2]>,
    observed: Vec<[f64; 2]>,
    undistorted: Vec<[f64; 2]>,
}

#[derive(serde::Deserialize)]
struct CvFixture {
    width: u32,
    height: u32,
    cameras: Vec<CvCamera>,
}

fn distortion(d: [f64; 5]) -> Distortion {
    Distortion { k1: d[0], k2: d[1], p1: d[2], p2: d[3], k3: d[4] }
}

#[test]
fn distortion_matches_opencv_and_inverts_to_a_micro_pixel() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/distortion_opencv.json");
    let f: CvFixture = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    assert_eq!(f.cameras.len(), 3);
    for (i, c) in f.cameras.iter().enumerate() {
        let k = Intrinsics { fx: c.fx, fy: c.fy, cx: c.cx, cy: c.cy, width: f.width, height: f.height };
        let d = distortion(c.dist);
        for ((ideal, obs), und) in c.ideal.iter().zip(&c.observed).zip(&c.undistorted) {
            // Forward: OpenCV's projectPoints.
            let (u, v) = d.distort_pixel(&k, ideal[0], ideal[1]);
            assert!((u - obs[0]).hypot(v - obs[1]) < 1e-8, "camera {i}: distort {ideal:?} = ({u}, {v}), OpenCV {obs:?}");
            // Inverse: OpenCV's undistortPoints (to convergence), and back to the ideal pixel.
            let (x, y) = d.undistort_pixel(&k, obs[0], obs[1]).unwrap();
            assert!((x - und[0]).hypot(y - und[1]) < 1e-6, "camera {i}: undistort {obs:?} = ({x}, {y}), OpenCV {und:?}");
            assert!((x - ideal[0]).hypot(y - ideal[1]) < 1e-6, "camera {i}: round trip {ideal:?} -> ({x}, {y})");
        }
    }
    // Beyond where the model folds back there is no inverse.
    let d = Distortion { k1: -0.5, ..Default::default() };
    assert_eq!(d.undistort(3.0, 3.0), None);
    assert_eq!(Distortion::default().undistort(0.3, -0.2), Some((0.3, -0.2)));
}

#[test]
fn pnp_on_undistorted_matches_recovers_the_true_pose() {
    let k = Intrinsics { fx: 420.0, fy: 420.0, cx: 320.0, cy: 256.0, width: 640, height: 512 };
    let d = Distortion { k1: -0.28, k2: 0.09, p1: 0.0005, p2: 0.0002, k3: -0.012 };
    let centre = Vector3::new(500_000.0, 3_000_000.0, 300.0);
    let pose = Pose::from_attitude(centre, 30.0, -70.0, 0.0);
    let cam = scc_loc::geo::camera::Camera { intrinsics: k, pose };
    // Ground points seen over the whole frame, on hilly terrain (height known per point).
    let mut rng = common::rng("pnp_on_undistorted_matches_recovers_the_true_pose");
    let mut observed = Vec::new();
    while observed.len() < 200 {
        let (x, y) = (rng.uniform(0.0, 640.0), rng.uniform(0.0, 512.0));
        let ray = cam.ray(x, y);
        let ground = |e: f64, n: f64| 20.0 * ((e - 500_000.0) / 90.0).sin() + 15.0 * ((n - 3_000_000.0) / 70.0).cos();
        let Some(w) = scc_loc::geo::camera::intersect_dsm(&ray, &|e, n| Some(ground(e, n)), &Default::default()) else { continue };
        let (u, v) = d.distort_pixel(&k, x, y);
        observed.push(Correspondence { query: [u, v], world: [w.x, w.y, w.z] });
    }
    let params = PoseParams::default();
    let undistorted: Vec<Correspondence> = observed
        .iter()
        .map(|c| {
            let (u, v) = d.undistort_pixel(&k, c.query[0], c.query[1]).unwrap();
            Correspondence { query: [u, v], world: c.world }
        })
        .collect();
    let est = estimate_pose(&undistorted, &k, Some(-70.0), &params).unwrap();
    let err = (Vector3::from(est.centre) - centre).norm();
    assert!(err < 1e-3 && est.num_inliers == 200, "undistorted: {err} m, {} inliers", est.num_inliers);
    // The same matches taken as pinhole pixels: the lens bends the pose metres away, or RANSAC
    // loses most of them.
    let raw = estimate_pose(&observed, &k, Some(-70.0), &params);
    let off = raw.map(|e| ((Vector3::from(e.centre) - centre).norm(), e.num_inliers));
    assert!(off.as_ref().map_or(true, |&(m, n)| m > 1.0 || n < 150), "distorted matches as pinhole: {off:?}");
}
