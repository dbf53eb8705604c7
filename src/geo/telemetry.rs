//! Field telemetry: a frame's attitude, heights, position prior and camera from any mix of
//! sources (the frame's own XMP/EXIF tags, a metadata entry, the command line), layered so a
//! later source overrides an earlier one field by field, and turned into the one [`QueryMeta`]
//! the pipeline takes, checked by [`QueryMeta::validate`] as a metadata entry is.

use super::camera::CameraCalibration;
use super::crs::MapCrs;
use super::error::{GeoError, GeoResult};
use super::query::{QueryMeta, TelemetrySigmas};

/// Diagonal of the 35 mm film frame (36 × 24 mm), millimetres: EXIF's FocalLengthIn35mmFilm is
/// the focal length that gives the same angle of view on it.
pub const FULL_FRAME_DIAGONAL_MM: f64 = 43.266_615_305_567_87;

/// Pixel pitch, millimetres, at which a calibrated camera without sensor data gets its
/// `cam_size` and `focal_len` (1 µm: any value gives the same field of view; the calibration,
/// not these two, is what the pipeline uses then).
pub const NOMINAL_PIXEL_PITCH_MM: f64 = 0.001;

/// A position prior as given.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PositionPrior {
    /// UTM easting and northing in the region's zone, metres.
    Utm {
        /// Easting, metres.
        e: f64,
        /// Northing, metres.
        n: f64,
    },
    /// WGS84 latitude and longitude, degrees.
    LatLon {
        /// Latitude, degrees.
        lat: f64,
        /// Longitude, degrees.
        lon: f64,
    },
}

/// One source's telemetry of a frame; every field optional (`None`: this source does not say).
/// As JSON (`sccloc serve` requests) an unknown key is an error.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FrameTelemetry {
    /// Heading of the image's up direction, degrees clockwise from north.
    pub yaw_deg: Option<f64>,
    /// Gimbal pitch, degrees (−90 = nadir).
    pub pitch_deg: Option<f64>,
    /// Roll, degrees (missing: 0, a stabilised gimbal).
    pub roll_deg: Option<f64>,
    /// Height, metres: above the view-centre ground or the take-off point, as
    /// `telemetry.height_reference` reads `rel_height`.
    pub rel_height_m: Option<f64>,
    /// Camera height in the DSM's height system, metres.
    pub abs_height_m: Option<f64>,
    /// Position prior.
    pub prior: Option<PositionPrior>,
    /// Calibrated intrinsics and distortion for the frame's full size.
    pub camera: Option<CameraCalibration>,
    /// Focal length, millimetres.
    pub focal_mm: Option<f64>,
    /// Sensor diagonal, millimetres.
    pub sensor_diagonal_mm: Option<f64>,
    /// σ of the heading, degrees (the refinement's prior; unset: `telemetry.sigma_yaw_deg`).
    pub sigma_yaw_deg: Option<f64>,
    /// σ of the pitch, degrees (unset: `telemetry.sigma_pitch_deg`).
    pub sigma_pitch_deg: Option<f64>,
    /// σ of the roll, degrees (unset: `telemetry.sigma_roll_deg`).
    pub sigma_roll_deg: Option<f64>,
    /// σ of the height above the ground, a share of it (unset: `telemetry.sigma_height_frac`).
    pub sigma_height_frac: Option<f64>,
}

/// Where each field can come from, for the message when none gave it.
fn sources(field: &str) -> &'static str {
    match field {
        "yaw" => "`yaw_deg` (localize --yaw DEG) or XMP drone-dji:GimbalYawDegree",
        "pitch" => "`pitch_deg` (localize --pitch DEG) or XMP drone-dji:GimbalPitchDegree",
        "rel_height" => {
            "`rel_height_m` or `abs_height_m` (localize --height-agl M or --abs-height M) or XMP drone-dji:RelativeAltitude or AbsoluteAltitude"
        }
        "prior" => "`prior` (localize --prior E,N or --prior-latlon LAT,LON), XMP drone-dji:GpsLatitude/GpsLongitude or EXIF GPSLatitude/GPSLongitude",
        "focal_len" => "`camera` or `focal_mm` (localize --camera fx,fy,cx,cy or --focal-mm F) or EXIF FocalLength or FocalLengthIn35mmFilm",
        "cam_size" => {
            "`camera` or `sensor_diagonal_mm` (localize --camera fx,fy,cx,cy or --sensor-mm W,H) or EXIF FocalPlaneXResolution/YResolution or FocalLengthIn35mmFilm"
        }
        _ => "",
    }
}

impl FrameTelemetry {
    /// This source over `base`: each field from `self` where it has one, else from `base`.
    pub fn over(self, base: &FrameTelemetry) -> FrameTelemetry {
        FrameTelemetry {
            yaw_deg: self.yaw_deg.or(base.yaw_deg),
            pitch_deg: self.pitch_deg.or(base.pitch_deg),
            roll_deg: self.roll_deg.or(base.roll_deg),
            rel_height_m: self.rel_height_m.or(base.rel_height_m),
            abs_height_m: self.abs_height_m.or(base.abs_height_m),
            prior: self.prior.or(base.prior),
            camera: self.camera.or(base.camera),
            focal_mm: self.focal_mm.or(base.focal_mm),
            sensor_diagonal_mm: self.sensor_diagonal_mm.or(base.sensor_diagonal_mm),
            sigma_yaw_deg: self.sigma_yaw_deg.or(base.sigma_yaw_deg),
            sigma_pitch_deg: self.sigma_pitch_deg.or(base.sigma_pitch_deg),
            sigma_roll_deg: self.sigma_roll_deg.or(base.sigma_roll_deg),
            sigma_height_frac: self.sigma_height_frac.or(base.sigma_height_frac),
        }
    }

    /// A metadata entry as a source, with `prior` (UTM, metres) as its position prior (the
    /// entry's own position is the benchmark's truth, not a prior).
    pub fn from_meta(m: &QueryMeta, prior: (f64, f64)) -> FrameTelemetry {
        FrameTelemetry {
            yaw_deg: Some(m.yaw),
            pitch_deg: Some(m.pitch),
            roll_deg: Some(m.roll),
            rel_height_m: Some(m.rel_height).filter(|h| !h.is_nan()),
            abs_height_m: Some(m.abs_height).filter(|h| !h.is_nan()),
            prior: Some(PositionPrior::Utm { e: prior.0, n: prior.1 }),
            camera: m.camera,
            focal_mm: Some(m.focal_len),
            sensor_diagonal_mm: Some(m.cam_size),
            sigma_yaw_deg: m.sigmas.sigma_yaw_deg,
            sigma_pitch_deg: m.sigmas.sigma_pitch_deg,
            sigma_roll_deg: m.sigmas.sigma_roll_deg,
            sigma_height_frac: m.sigmas.sigma_height_frac,
        }
    }

    /// The query's metadata and its position prior (the metric frame of `crs`, metres; a prior
    /// given as easting/northing is in the map CRS's grid, UTM for a UTM map) for a frame of
    /// `width` × `height` pixels named `name`, validated as a metadata entry is
    /// ([`QueryMeta::validate`]). A missing field is an error naming it and where it can come
    /// from; a height not given is NaN in the metadata (either one may be missing, not both);
    /// `lat`/`lon` are the prior's; with a calibration and no sensor data `cam_size` and
    /// `focal_len` describe the calibration's field of view at [`NOMINAL_PIXEL_PITCH_MM`].
    pub fn to_query(&self, name: &str, width: u32, height: u32, crs: &MapCrs) -> GeoResult<(QueryMeta, (f64, f64))> {
        let missing = |field: &str| GeoError::query(name, field, format!("missing: give it by {}", sources(field)));
        let yaw = self.yaw_deg.ok_or_else(|| missing("yaw"))?;
        let pitch = self.pitch_deg.ok_or_else(|| missing("pitch"))?;
        if self.rel_height_m.is_none() && self.abs_height_m.is_none() {
            return Err(missing("rel_height"));
        }
        let ((e, n), (lat, lon)) = match self.prior.ok_or_else(|| missing("prior"))? {
            PositionPrior::Utm { e, n } => {
                if !(e.is_finite() && n.is_finite()) {
                    return Err(GeoError::query(name, "prior", format!("E {e}, N {n} is not a finite map position")));
                }
                let (e, n) = crs.grid_to_metric(e, n);
                let at = crs.metric_to_wgs84(e, n).map_err(|err| GeoError::query(name, "prior", format!("E {e}, N {n}: {err}")))?;
                ((e, n), at)
            }
            PositionPrior::LatLon { lat, lon } => {
                if !((-84.0..=84.0).contains(&lat) && (-180.0..=180.0).contains(&lon)) {
                    return Err(GeoError::query(name, "prior", format!("lat {lat}, lon {lon} is outside [-84, 84] × [-180, 180] degrees")));
                }
                let en = crs.wgs84_to_metric(lat, lon).map_err(|err| GeoError::query(name, "prior", format!("lat {lat}, lon {lon}: {err}")))?;
                (en, (lat, lon))
            }
        };
        let diagonal_px = (width as f64).hypot(height as f64);
        let (focal_len, cam_size) = match (self.focal_mm, self.sensor_diagonal_mm, &self.camera) {
            (Some(f), Some(d), _) => (f, d),
            (_, _, Some(c)) => (c.fx * NOMINAL_PIXEL_PITCH_MM, diagonal_px * NOMINAL_PIXEL_PITCH_MM),
            (None, _, None) => return Err(missing("focal_len")),
            (Some(_), None, None) => return Err(missing("cam_size")),
        };
        let meta = QueryMeta {
            name: name.to_string(),
            lat,
            lon,
            abs_height: self.abs_height_m.unwrap_or(f64::NAN),
            rel_height: self.rel_height_m.unwrap_or(f64::NAN),
            pitch,
            yaw,
            roll: self.roll_deg.unwrap_or(0.0),
            cam_size,
            focal_len,
            width,
            height,
            camera: self.camera,
            sigmas: TelemetrySigmas {
                sigma_yaw_deg: self.sigma_yaw_deg,
                sigma_pitch_deg: self.sigma_pitch_deg,
                sigma_roll_deg: self.sigma_roll_deg,
                sigma_height_frac: self.sigma_height_frac,
            },
        };
        meta.validate()?;
        Ok((meta, (e, n)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geo::utm::UtmZone;

    fn zone() -> MapCrs {
        MapCrs::utm(UtmZone { zone: 49, north: true })
    }

    fn full() -> FrameTelemetry {
        FrameTelemetry {
            yaw_deg: Some(30.0),
            pitch_deg: Some(-80.0),
            rel_height_m: Some(150.0),
            prior: Some(PositionPrior::Utm { e: 694_920.0, n: 3_130_580.0 }),
            focal_mm: Some(13.0),
            sensor_diagonal_mm: Some(10.88),
            ..Default::default()
        }
    }

    #[test]
    fn later_sources_override_field_by_field() {
        let frame = FrameTelemetry { yaw_deg: Some(10.0), roll_deg: Some(1.0), ..full() };
        let cli = FrameTelemetry { yaw_deg: Some(12.5), ..Default::default() };
        let t = cli.over(&frame);
        assert_eq!((t.yaw_deg, t.roll_deg, t.pitch_deg), (Some(12.5), Some(1.0), Some(-80.0)));
        let (m, prior) = t.to_query("f.jpg", 640, 512, &zone()).unwrap();
        assert_eq!((m.yaw, m.roll, m.width, prior), (12.5, 1.0, 640, (694_920.0, 3_130_580.0)));
        assert!(m.abs_height.is_nan() && m.rel_height == 150.0);
        // The prior's own latitude and longitude go into the metadata.
        let (e, n) = zone().wgs84_to_metric(m.lat, m.lon).unwrap();
        assert!((e - prior.0).abs() < 1e-3 && (n - prior.1).abs() < 1e-3);
    }

    #[test]
    fn missing_and_out_of_range_fields_are_named_with_their_sources() {
        for (field, t) in [
            ("yaw", FrameTelemetry { yaw_deg: None, ..full() }),
            ("pitch", FrameTelemetry { pitch_deg: None, ..full() }),
            ("rel_height", FrameTelemetry { rel_height_m: None, ..full() }),
            ("prior", FrameTelemetry { prior: None, ..full() }),
            ("focal_len", FrameTelemetry { focal_mm: None, ..full() }),
            ("cam_size", FrameTelemetry { sensor_diagonal_mm: None, ..full() }),
        ] {
            let e = t.to_query("f.jpg", 640, 512, &zone()).unwrap_err().to_string();
            assert!(e.contains(&format!("field `{field}`")) && e.contains("missing") && e.contains("localize --"), "{field}: {e}");
        }
        for (field, t) in [
            ("pitch", FrameTelemetry { pitch_deg: Some(10.0), ..full() }),
            ("rel_height", FrameTelemetry { rel_height_m: Some(-3.0), ..full() }),
            ("abs_height", FrameTelemetry { abs_height_m: Some(1e9), ..full() }),
            ("prior", FrameTelemetry { prior: Some(PositionPrior::LatLon { lat: 88.0, lon: 0.0 }), ..full() }),
            ("fx", FrameTelemetry { camera: Some(CameraCalibration::parse("-5,700,320,256").unwrap()), ..full() }),
        ] {
            let e = t.to_query("f.jpg", 640, 512, &zone()).unwrap_err().to_string();
            assert!(e.contains(&format!("`{field}`")), "{field}: {e}");
        }
    }

    #[test]
    fn a_calibration_stands_in_for_the_sensor() {
        let cal = CameraCalibration::parse("800,790,330,250,-0.1,0.01,0.001,-0.002,0").unwrap();
        let t = FrameTelemetry { focal_mm: None, sensor_diagonal_mm: None, camera: Some(cal), ..full() };
        let (m, _) = t.to_query("f.jpg", 640, 512, &zone()).unwrap();
        let k = m.intrinsics();
        assert_eq!((k.fx, k.fy, k.cx, k.cy), (800.0, 790.0, 330.0, 250.0));
        // The stand-in sensor gives the same horizontal focal length in pixels.
        let pin = crate::geo::camera::Intrinsics::from_sensor(m.cam_size, m.focal_len, 640, 512);
        assert!((pin.fx - 800.0).abs() < 1e-9, "{}", pin.fx);
    }
}
