//! Query metadata of the authors' layout: `ROOT/Data/metadata/SPLIT_Thermal.json`, a JSON list of
//! objects with `name`, `lat`, `lon` (ground truth, WGS84 degrees), `abs_height` (metres above
//! the ellipsoid/datum of the DSM), `rel_height` (metres above the image-centre ground point),
//! `pitch`, `yaw`, `roll` (degrees, docs/architecture.md §5), `cam_size` (sensor diagonal, mm),
//! `focal_len` (mm), `width`, `height` (pixels), optionally a calibration (`fx`, `fy`, `cx`, `cy`
//! in pixels, all four, and OpenCV's `k1`, `k2`, `p1`, `p2`, `k3`), optionally the telemetry's
//! accuracy (`sigma_yaw_deg`, `sigma_pitch_deg`, `sigma_roll_deg` in degrees, `sigma_height_frac`
//! as a share of the height, [`TelemetrySigmas`]); unknown fields are ignored. The same columns as
//! a per-scene CSV (header row, comma-separated) are read by [`load_metadata_csv`].
//!
//! `name` is, as in the authors' `Baseline.py`, the image path relative to the dataset root
//! (`./Data/Thermal-UAV/SPLIT/REGION/PLACE/Thermal/X.JPG`); a bare file name is looked up under
//! `ROOT/Data/Thermal-UAV/SPLIT/REGION/*/Thermal/`.
//!
//! Loading is per query: one bad entry (missing or NaN field, impossible telemetry, missing
//! image) yields an error naming the query and the field, and the others load normally.

use std::path::{Path, PathBuf};

use serde_json::Value;

use super::camera::{CameraCalibration, Distortion, Intrinsics};
use super::error::{GeoError, GeoResult};
use super::region::resolve_path;
use super::utm::{wgs84_to_utm, UtmZone};

/// Folder of the metadata files under the dataset root.
pub const METADATA_DIR: &str = "Data/metadata";
/// Folder of the query images under the dataset root.
pub const QUERY_DIR: &str = "Data/Thermal-UAV";
/// The query modality of the authors' benchmark.
pub const QUERY_MODALITY: &str = "Thermal";

/// One query's metadata, validated.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct QueryMeta {
    /// Image path relative to the dataset root (or a bare file name).
    pub name: String,
    /// Latitude of the camera, WGS84 degrees (ground truth in the benchmark).
    pub lat: f64,
    /// Longitude of the camera, WGS84 degrees.
    pub lon: f64,
    /// Camera height, metres, in the DSM's height system. `f64::NAN` when the telemetry has none
    /// (field use without an absolute altitude; a metadata file must give it); the pipeline
    /// reads it only with `telemetry.height_reference = "absolute"`.
    pub abs_height: f64,
    /// Camera height, metres: above the image-centre ground point (the authors' reading and
    /// `telemetry.height_reference = "ground"`), or above the take-off point (`"take_off"`).
    /// `f64::NAN` when the telemetry has none (field use with only an absolute altitude; a
    /// metadata file must give it).
    pub rel_height: f64,
    /// Gimbal pitch, degrees (−90 = nadir).
    pub pitch: f64,
    /// Heading of the image's up direction, degrees clockwise from north.
    pub yaw: f64,
    /// Roll, degrees.
    pub roll: f64,
    /// Sensor diagonal, mm.
    pub cam_size: f64,
    /// Focal length, mm.
    pub focal_len: f64,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// The camera's calibration for this `width` × `height` frame, when known (optional keys
    /// `fx`, `fy`, `cx`, `cy` in pixels and `k1`, `k2`, `p1`, `p2`, `k3`); it replaces the
    /// pinhole from `cam_size` and `focal_len`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera: Option<CameraCalibration>,
    /// This query's telemetry accuracy, where the entry gives it (optional keys
    /// [`SIGMA_FIELDS`]); each replaces the config's `telemetry.sigma_*` for this query.
    #[serde(flatten)]
    pub sigmas: TelemetrySigmas,
}

/// A query's own telemetry standard deviations (1σ), each optional (`None`: the config's).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TelemetrySigmas {
    /// σ of the heading, degrees.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma_yaw_deg: Option<f64>,
    /// σ of the gimbal pitch, degrees.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma_pitch_deg: Option<f64>,
    /// σ of the roll, degrees.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma_roll_deg: Option<f64>,
    /// σ of the height above the ground as a share of it (0.05 = 5 %).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma_height_frac: Option<f64>,
}

impl TelemetrySigmas {
    /// The σs with their metadata keys ([`SIGMA_FIELDS`] order).
    pub fn fields(&self) -> [(&'static str, Option<f64>); 4] {
        [
            (SIGMA_FIELDS[0], self.sigma_yaw_deg),
            (SIGMA_FIELDS[1], self.sigma_pitch_deg),
            (SIGMA_FIELDS[2], self.sigma_roll_deg),
            (SIGMA_FIELDS[3], self.sigma_height_frac),
        ]
    }
}

/// Optional per-query keys of the telemetry's accuracy (1σ): heading, pitch and roll in degrees,
/// height as a share of the height above the ground.
pub const SIGMA_FIELDS: [&str; 4] = ["sigma_yaw_deg", "sigma_pitch_deg", "sigma_roll_deg", "sigma_height_frac"];

/// Optional per-query calibration keys: the intrinsics (all four or none), pixels.
pub const CALIBRATION_FIELDS: [&str; 4] = ["fx", "fy", "cx", "cy"];
/// Optional per-query distortion keys (OpenCV's order; missing ones are 0).
pub const DISTORTION_FIELDS: [&str; 5] = ["k1", "k2", "p1", "p2", "k3"];

/// Largest |yaw| and |roll| accepted, degrees: one turn either way (headings wrap; a larger
/// value is a unit or sign error, not an attitude).
pub const MAX_ANGLE_DEG: f64 = 360.0;
/// Largest height above the image-centre ground accepted, metres (far above any UAV ceiling;
/// bounds the footprint and the allocations sized from it).
pub const MAX_REL_HEIGHT_M: f64 = 10_000.0;
/// Largest |abs_height| accepted, metres (above Everest and below the Dead Sea with a wide margin;
/// a larger value is a unit error, e.g. millimetres).
pub const MAX_ABS_HEIGHT_M: f64 = 20_000.0;
/// Largest sensor diagonal accepted, millimetres (a full-frame sensor is 43 mm).
pub const MAX_SENSOR_MM: f64 = 100.0;
/// Largest focal length accepted, millimetres.
pub const MAX_FOCAL_MM: f64 = 2_000.0;
/// Largest frame side accepted, pixels (also the decoder's limit for query frames).
pub const MAX_FRAME_SIDE_PX: u32 = crate::imaging::MAX_DECODE_SIDE_PX;

/// Fields every entry must carry, in the authors' order.
pub const FIELDS: [&str; 12] = ["name", "lat", "lon", "abs_height", "rel_height", "pitch", "yaw", "roll", "cam_size", "focal_len", "width", "height"];

impl QueryMeta {
    /// Builds and validates an entry from a JSON object (CSV rows are converted to one).
    /// `index` names entries that lack a `name`.
    pub fn from_json(v: &Value, index: usize) -> GeoResult<Self> {
        let obj = v.as_object().ok_or_else(|| GeoError::query(format!("#{index}"), "(entry)", "not a JSON object"))?;
        let name = match obj.get("name") {
            Some(Value::String(s)) if !s.trim().is_empty() => s.trim().to_string(),
            _ => return Err(GeoError::query(format!("#{index}"), "name", "missing or not a non-empty string")),
        };
        let num = |f: &str| -> GeoResult<f64> {
            let x = match obj.get(f) {
                Some(Value::Number(n)) => n.as_f64(),
                Some(Value::String(s)) => match s.trim().to_ascii_lowercase().as_str() {
                    "nan" | "" => Some(f64::NAN),
                    t => t.parse::<f64>().ok(),
                },
                Some(Value::Null) => Some(f64::NAN),
                None => return Err(GeoError::query(&name, f, "missing")),
                _ => None,
            };
            match x {
                Some(x) if x.is_finite() => Ok(x),
                Some(x) => Err(GeoError::query(&name, f, format!("not a finite number ({x})"))),
                None => Err(GeoError::query(&name, f, format!("not a number ({})", obj[f]))),
            }
        };
        let int = |f: &str| -> GeoResult<u32> {
            let x = num(f)?;
            if x < 1.0 || x.fract() != 0.0 || x > u32::MAX as f64 {
                return Err(GeoError::query(&name, f, format!("expected a positive whole number of pixels, found {x}")));
            }
            Ok(x as u32)
        };
        // A key counts as given when present and not empty (CSV cells) or null.
        let given = |f: &str| match obj.get(f) {
            None | Some(Value::Null) => false,
            Some(Value::String(s)) => !s.trim().is_empty(),
            Some(_) => true,
        };
        let camera = if CALIBRATION_FIELDS.iter().chain(&DISTORTION_FIELDS).any(|f| given(f)) {
            let coef = |f: &str| if given(f) { num(f) } else { Ok(0.0) };
            Some(CameraCalibration {
                fx: num("fx")?,
                fy: num("fy")?,
                cx: num("cx")?,
                cy: num("cy")?,
                distortion: Distortion { k1: coef("k1")?, k2: coef("k2")?, p1: coef("p1")?, p2: coef("p2")?, k3: coef("k3")? },
            })
        } else {
            None
        };
        let sig = |f: &str| if given(f) { num(f).map(Some) } else { Ok(None) };
        let sigmas = TelemetrySigmas {
            sigma_yaw_deg: sig(SIGMA_FIELDS[0])?,
            sigma_pitch_deg: sig(SIGMA_FIELDS[1])?,
            sigma_roll_deg: sig(SIGMA_FIELDS[2])?,
            sigma_height_frac: sig(SIGMA_FIELDS[3])?,
        };
        let m = QueryMeta {
            camera,
            sigmas,
            lat: num("lat")?,
            lon: num("lon")?,
            abs_height: num("abs_height")?,
            rel_height: num("rel_height")?,
            pitch: num("pitch")?,
            yaw: num("yaw")?,
            roll: match obj.get("roll") {
                // The pipeline takes roll as 0 (stabilised gimbal); a missing roll is not fatal.
                None => 0.0,
                Some(_) => num("roll")?,
            },
            cam_size: num("cam_size")?,
            focal_len: num("focal_len")?,
            width: int("width")?,
            height: int("height")?,
            name,
        };
        m.validate()?;
        Ok(m)
    }

    /// Checks that the telemetry is physically possible: |lat| ≤ 84 (UTM), |lon| ≤ 180,
    /// pitch in [−90, 0) (the camera must look below the horizon), |yaw| and |roll| ≤
    /// [`MAX_ANGLE_DEG`], rel_height in (0, [`MAX_REL_HEIGHT_M`]] and |abs_height| ≤
    /// [`MAX_ABS_HEIGHT_M`] (each NaN when not measured), cam_size in (0, [`MAX_SENSOR_MM`]],
    /// focal_len in (0, [`MAX_FOCAL_MM`]], width and height ≤ [`MAX_FRAME_SIDE_PX`], and a
    /// calibration's fields in range ([`CameraCalibration::invalid_field`]).
    pub fn validate(&self) -> GeoResult<()> {
        let q = |f: &str, m: String| Err(GeoError::query(&self.name, f, m));
        if !(-84.0..=84.0).contains(&self.lat) {
            return q("lat", format!("{} is outside the UTM latitude range [-84, 84]", self.lat));
        }
        if !(-180.0..=180.0).contains(&self.lon) {
            return q("lon", format!("{} is outside [-180, 180]", self.lon));
        }
        if !(self.pitch < 0.0 && self.pitch >= -90.0) {
            return q("pitch", format!("{} must be in [-90, 0): the camera must look below the horizon", self.pitch));
        }
        if !(-MAX_ANGLE_DEG..=MAX_ANGLE_DEG).contains(&self.yaw) {
            return q("yaw", format!("{} is outside [-{MAX_ANGLE_DEG}, {MAX_ANGLE_DEG}] degrees", self.yaw));
        }
        if !(-MAX_ANGLE_DEG..=MAX_ANGLE_DEG).contains(&self.roll) {
            return q("roll", format!("{} is outside [-{MAX_ANGLE_DEG}, {MAX_ANGLE_DEG}] degrees", self.roll));
        }
        // NaN: not measured (field telemetry); the pipeline names it if its height reference needs it.
        if !(self.rel_height.is_nan() || (self.rel_height > 0.0 && self.rel_height <= MAX_REL_HEIGHT_M)) {
            return q("rel_height", format!("{} must be in (0, {MAX_REL_HEIGHT_M}] m", self.rel_height));
        }
        if !(self.abs_height.is_nan() || self.abs_height.abs() <= MAX_ABS_HEIGHT_M) {
            return q("abs_height", format!("{} must be within ±{MAX_ABS_HEIGHT_M} m", self.abs_height));
        }
        if !(self.cam_size > 0.0 && self.cam_size <= MAX_SENSOR_MM) {
            return q("cam_size", format!("{} must be in (0, {MAX_SENSOR_MM}] mm (the sensor diagonal)", self.cam_size));
        }
        if !(self.focal_len > 0.0 && self.focal_len <= MAX_FOCAL_MM) {
            return q("focal_len", format!("{} must be in (0, {MAX_FOCAL_MM}] mm", self.focal_len));
        }
        for (f, v) in [("width", self.width), ("height", self.height)] {
            if v > MAX_FRAME_SIDE_PX {
                return q(f, format!("{v} px is more than the {MAX_FRAME_SIDE_PX} px a frame may have"));
            }
        }
        if let Some((f, v, why)) = self.camera.and_then(|c| c.invalid_field(self.width, self.height)) {
            return q(f, format!("{v} {why}"));
        }
        for (f, v) in self.sigmas.fields() {
            if let Some(v) = v.filter(|v| !(v.is_finite() && *v > 0.0)) {
                return q(f, format!("{v} must be finite and > 0 (a standard deviation)"));
            }
        }
        Ok(())
    }

    /// Intrinsics of the `width` × `height` frame: the calibration's when given, else the
    /// pinhole from `cam_size`, `focal_len` (docs/architecture.md §5).
    pub fn intrinsics(&self) -> Intrinsics {
        match &self.camera {
            Some(c) => c.intrinsics(self.width, self.height),
            None => Intrinsics::from_sensor(self.cam_size, self.focal_len, self.width, self.height),
        }
    }

    /// Ground sample distance at the image centre, metres per pixel.
    pub fn gsd(&self) -> f64 {
        self.intrinsics().gsd(self.rel_height, self.pitch)
    }

    /// The camera's UTM (E, N) in `zone`.
    pub fn utm(&self, zone: UtmZone) -> (f64, f64) {
        wgs84_to_utm(self.lat, self.lon, zone)
    }
}

/// Reads a JSON metadata list. The outer error is for the file (missing, not JSON, not a list);
/// each entry gets its own result.
pub fn load_metadata_json(path: &Path) -> GeoResult<Vec<GeoResult<QueryMeta>>> {
    let text = std::fs::read_to_string(path).map_err(|e| GeoError::io(path, e))?;
    let v: Value = serde_json::from_str(&text).map_err(|e| GeoError::Parse { path: path.into(), message: e.to_string() })?;
    let Value::Array(items) = v else {
        return Err(GeoError::Parse { path: path.into(), message: "expected a JSON list of query objects".into() });
    };
    Ok(items.iter().enumerate().map(|(i, it)| QueryMeta::from_json(it, i)).collect())
}

/// Reads a CSV metadata file with a header row naming (at least) the [`FIELDS`]; extra columns
/// are ignored. Fields may be double-quoted. The outer error is for the file.
pub fn load_metadata_csv(path: &Path) -> GeoResult<Vec<GeoResult<QueryMeta>>> {
    let text = std::fs::read_to_string(path).map_err(|e| GeoError::io(path, e))?;
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let header = lines.next().ok_or_else(|| GeoError::Parse { path: path.into(), message: "empty file (no header row)".into() })?;
    let cols: Vec<String> = split_csv(header).into_iter().map(|s| s.trim().to_string()).collect();
    if !cols.iter().any(|c| c == "name") {
        return Err(GeoError::Parse { path: path.into(), message: format!("header {cols:?} has no `name` column") });
    }
    Ok(lines
        .enumerate()
        .map(|(i, line)| {
            let cells = split_csv(line);
            let mut obj = serde_json::Map::new();
            for (c, v) in cols.iter().zip(cells) {
                obj.insert(c.clone(), Value::String(v));
            }
            QueryMeta::from_json(&Value::Object(obj), i)
        })
        .collect())
}

fn split_csv(line: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut cur = String::new();
    let mut quoted = false;
    let mut chars = line.chars().peekable();
    while let Some(c) = chars.next() {
        match c {
            '"' if quoted && chars.peek() == Some(&'"') => {
                cur.push('"');
                chars.next();
            }
            '"' => quoted = !quoted,
            ',' if !quoted => out.push(std::mem::take(&mut cur)),
            _ => cur.push(c),
        }
    }
    out.push(cur);
    out
}

/// Writes metadata as CSV with the [`FIELDS`] header (the simulator's per-scene file).
pub fn write_metadata_csv(path: &Path, metas: &[QueryMeta]) -> GeoResult<()> {
    let mut s = FIELDS.join(",");
    s.push('\n');
    for m in metas {
        let name = if m.name.contains(',') || m.name.contains('"') { format!("\"{}\"", m.name.replace('"', "\"\"")) } else { m.name.clone() };
        s.push_str(&format!(
            "{},{:.10},{:.10},{:.4},{:.4},{:.6},{:.6},{:.6},{},{},{},{}\n",
            name, m.lat, m.lon, m.abs_height, m.rel_height, m.pitch, m.yaw, m.roll, m.cam_size, m.focal_len, m.width, m.height
        ));
    }
    crate::util::fs::write_atomic(path, s.as_bytes()).map_err(|e| GeoError::io(path, e.source))
}

/// A query whose image file exists.
#[derive(Clone, Debug, PartialEq)]
pub struct Query {
    /// Validated metadata.
    pub meta: QueryMeta,
    /// The image file.
    pub image_path: PathBuf,
}

/// Finds each query's image under the dataset root: `name` as a root-relative path, else as a
/// bare file name under `ROOT/Data/Thermal-UAV/SPLIT/REGION/*/Thermal/`. A missing image is an
/// error for that query (field `name`); the others continue.
pub fn locate_images(root: &Path, split: &str, region: &str, metas: Vec<GeoResult<QueryMeta>>) -> Vec<GeoResult<Query>> {
    let region_dir = root.join(QUERY_DIR).join(split).join(region);
    metas
        .into_iter()
        .map(|m| {
            let meta = m?;
            let direct = resolve_path(root, &meta.name);
            if direct.is_file() {
                return Ok(Query { image_path: direct, meta });
            }
            let file = Path::new(&meta.name).file_name().map(|f| f.to_os_string());
            if let (Some(file), Ok(places)) = (file, std::fs::read_dir(&region_dir)) {
                for p in places.flatten() {
                    let cand = p.path().join(QUERY_MODALITY).join(&file);
                    if cand.is_file() {
                        return Ok(Query { image_path: cand, meta });
                    }
                }
            }
            Err(GeoError::query(&meta.name, "name", format!("image not found (tried {} and {}/*/{QUERY_MODALITY}/)", direct.display(), region_dir.display())))
        })
        .collect()
}

/// Loads `ROOT/Data/metadata/SPLIT_Thermal.json` and locates the images of `region`; entries
/// whose image lies in another region's folder are not this region's and are dropped.
pub fn load_queries(root: &Path, split: &str, region: &str) -> GeoResult<Vec<GeoResult<Query>>> {
    let path = root.join(METADATA_DIR).join(format!("{split}_{QUERY_MODALITY}.json"));
    let metas = load_metadata_json(&path)?;
    let marker = format!("/{split}/{region}/");
    let other_region = |m: &GeoResult<QueryMeta>| match m {
        Ok(m) => m.name.contains(&format!("{QUERY_DIR}/{split}/")) && !m.name.replace('\\', "/").contains(&marker),
        Err(_) => false,
    };
    let metas: Vec<_> = metas.into_iter().filter(|m| !other_region(m)).collect();
    Ok(locate_images(root, split, region, metas))
}

#[cfg(test)]
mod sigma_tests {
    use super::*;

    fn entry(extra: &str) -> Value {
        let base = r#""name": "f.jpg", "lat": 28.28, "lon": 112.98, "abs_height": 200, "rel_height": 150, "pitch": -80, "yaw": 30, "roll": 0, "cam_size": 9.83, "focal_len": 13.5, "width": 640, "height": 512"#;
        serde_json::from_str(&format!("{{{base}{extra}}}")).unwrap()
    }

    #[test]
    fn per_query_sigmas_are_read_when_present_and_checked() {
        let m = QueryMeta::from_json(&entry(""), 0).unwrap();
        assert_eq!(m.sigmas, TelemetrySigmas::default());
        let m = QueryMeta::from_json(&entry(r#", "sigma_pitch_deg": 0.5, "sigma_yaw_deg": "10", "sigma_height_frac": 0.05"#), 0).unwrap();
        assert_eq!(m.sigmas, TelemetrySigmas { sigma_yaw_deg: Some(10.0), sigma_pitch_deg: Some(0.5), sigma_roll_deg: None, sigma_height_frac: Some(0.05) });
        // They round-trip through the metadata JSON the simulator writes.
        let back: QueryMeta = serde_json::from_value(serde_json::to_value(&m).unwrap()).unwrap();
        assert_eq!(back.sigmas, m.sigmas);
        for (field, bad) in [("sigma_roll_deg", "0"), ("sigma_pitch_deg", "-1"), ("sigma_height_frac", "\"nan\""), ("sigma_yaw_deg", "\"x\"")] {
            let e = QueryMeta::from_json(&entry(&format!(r#", "{field}": {bad}"#)), 0).unwrap_err().to_string();
            assert!(e.contains(field), "{field}: {e}");
        }
    }
}
