//! Telemetry a frame carries itself: DJI-style XMP (the `drone-dji` namespace) and EXIF.
//!
//! - XMP is a plain XML packet in a JPEG APP1 segment that starts with
//!   `http://ns.adobe.com/xap/1.0/\0`. The properties are read by local name under any prefix,
//!   in attribute form (`drone-dji:GimbalYawDegree="+12.30"`) or element form
//!   (`<drone-dji:GimbalYawDegree>12.3</drone-dji:GimbalYawDegree>`): GimbalYawDegree,
//!   GimbalPitchDegree (−90 = nadir, the pipeline's convention), GimbalRollDegree,
//!   RelativeAltitude (above the take-off point), AbsoluteAltitude, GpsLatitude and GpsLongitude
//!   (also DJI's misspelt GpsLongtitude).
//! - EXIF (kamadak-exif): FocalLength, FocalLengthIn35mmFilm, FocalPlaneXResolution /
//!   YResolution with FocalPlaneResolutionUnit and PixelXDimension / PixelYDimension (the
//!   sensor's size), GPSLatitude / GPSLongitude with their Ref (the prior when the XMP has no
//!   position) and GPSAltitude (the absolute height when the XMP has none).
//!
//! A frame without XMP or EXIF gives an empty [`FrameTelemetry`]; a tag that is present but
//! unreadable is an error naming the file, the tag and its value.

use std::path::{Path, PathBuf};

use exif::{In, Tag, Value};

use super::telemetry::{FrameTelemetry, PositionPrior, FULL_FRAME_DIAGONAL_MM};

/// Header of the XMP packet's APP1 segment (Adobe XMP specification part 3, §1.1.3).
pub const XMP_APP1_HEADER: &[u8] = b"http://ns.adobe.com/xap/1.0/\0";

/// JPEG markers (ITU-T T.81 Table B.1).
const JPEG_SOI: u8 = 0xD8;
const JPEG_APP1: u8 = 0xE1;
const JPEG_SOS: u8 = 0xDA;
const JPEG_EOI: u8 = 0xD9;

/// Why a frame's tags could not be read.
#[derive(Debug, thiserror::Error)]
pub enum FrameTagError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The frame.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The EXIF block is present but malformed.
    #[error("{path}: EXIF: {message}")]
    Exif {
        /// The frame.
        path: PathBuf,
        /// The reader's explanation.
        message: String,
    },
    /// A tag is present but its value is unusable.
    #[error("{path}: tag {tag} = {value:?}: {why}")]
    BadTag {
        /// The frame.
        path: PathBuf,
        /// The tag (`XMP drone-dji:GimbalYawDegree`, `EXIF FocalLength`, ...).
        tag: String,
        /// Its value as found.
        value: String,
        /// What is wrong.
        why: &'static str,
    },
}

/// The telemetry in the frame file at `path` (see the module documentation). `width` × `height`
/// is the decoded frame's size (pixels), used for the sensor size when EXIF has no
/// PixelXDimension / PixelYDimension.
pub fn read_frame_telemetry(path: &Path, width: u32, height: u32) -> Result<FrameTelemetry, FrameTagError> {
    let bytes = std::fs::read(path).map_err(|source| FrameTagError::Io { path: path.into(), source })?;
    frame_telemetry(&bytes, width, height).map_err(|e| e.at(path))
}

/// A [`FrameTagError`] before the path is known.
#[derive(Debug)]
pub enum TagError {
    /// See [`FrameTagError::Exif`].
    Exif(String),
    /// See [`FrameTagError::BadTag`].
    BadTag(String, String, &'static str),
}

impl TagError {
    /// The error for the frame at `path`.
    pub fn at(self, path: &Path) -> FrameTagError {
        match self {
            TagError::Exif(message) => FrameTagError::Exif { path: path.into(), message },
            TagError::BadTag(tag, value, why) => FrameTagError::BadTag { path: path.into(), tag, value, why },
        }
    }
}

/// [`read_frame_telemetry`] on the file's bytes: XMP first, EXIF for what XMP lacks.
pub fn frame_telemetry(bytes: &[u8], width: u32, height: u32) -> Result<FrameTelemetry, TagError> {
    let xmp = xmp_packet(bytes).map(|p| xmp_telemetry(&p)).transpose()?.unwrap_or_default();
    let exif = exif_telemetry(bytes, width, height)?;
    Ok(xmp.over(&exif))
}

/// The XMP packet of a JPEG (the first APP1 segment with [`XMP_APP1_HEADER`]), as text (invalid
/// UTF-8 replaced). `None` for a non-JPEG or a JPEG without one.
pub fn xmp_packet(jpeg: &[u8]) -> Option<String> {
    if jpeg.len() < 4 || jpeg[0] != 0xFF || jpeg[1] != JPEG_SOI {
        return None;
    }
    let mut i = 2;
    while i + 4 <= jpeg.len() {
        if jpeg[i] != 0xFF {
            return None;
        }
        let marker = jpeg[i + 1];
        if marker == 0xFF {
            // Fill byte before a marker (T.81 B.1.1.2).
            i += 1;
            continue;
        }
        if marker == JPEG_SOS || marker == JPEG_EOI {
            return None;
        }
        let len = u16::from_be_bytes([jpeg[i + 2], jpeg[i + 3]]) as usize;
        let (start, end) = (i + 4, i + 2 + len);
        if len < 2 || end > jpeg.len() {
            return None;
        }
        let body = &jpeg[start..end];
        if marker == JPEG_APP1 && body.starts_with(XMP_APP1_HEADER) {
            return Some(String::from_utf8_lossy(&body[XMP_APP1_HEADER.len()..]).into_owned());
        }
        i = end;
    }
    None
}

fn is_name_char(c: char) -> bool {
    c.is_alphanumeric() || matches!(c, '_' | '-' | '.')
}

/// The value of the XMP property with local name `name` under any namespace prefix, in
/// attribute form (`prefix:name="v"` or `'v'`) or simple element form
/// (`<prefix:name ...>v</prefix:name>`), trimmed, the five predefined XML entities decoded.
pub fn xmp_value(xmp: &str, name: &str) -> Option<String> {
    let needle = format!(":{name}");
    let mut from = 0;
    while let Some(found) = xmp[from..].find(&needle) {
        let at = from + found;
        let end = at + needle.len();
        from = end;
        let rest = &xmp[end..];
        // The local name must end here (not a longer name that starts the same).
        if rest.chars().next().is_none_or(is_name_char) {
            continue;
        }
        let before = &xmp[..at];
        let prefix_start = before.char_indices().rev().find(|&(_, c)| !is_name_char(c)).map_or(0, |(p, c)| p + c.len_utf8());
        if prefix_start == at {
            continue;
        }
        if before[..prefix_start].ends_with('<') {
            let Some(gt) = rest.find('>') else { continue };
            if rest[..gt].ends_with('/') {
                continue;
            }
            let text = &rest[gt + 1..];
            let Some(lt) = text.find('<') else { continue };
            let v = text[..lt].trim();
            if !v.is_empty() {
                return Some(unescape(v));
            }
        } else if let Some(r) = rest.trim_start().strip_prefix('=') {
            let r = r.trim_start();
            let Some(q) = r.chars().next().filter(|&c| c == '"' || c == '\'') else { continue };
            let body = &r[1..];
            if let Some(close) = body.find(q) {
                return Some(unescape(body[..close].trim()));
            }
        }
    }
    None
}

fn unescape(s: &str) -> String {
    s.replace("&lt;", "<").replace("&gt;", ">").replace("&quot;", "\"").replace("&apos;", "'").replace("&amp;", "&")
}

/// The DJI properties of an XMP packet.
fn xmp_telemetry(xmp: &str) -> Result<FrameTelemetry, TagError> {
    let num = |name: &str| -> Result<Option<f64>, TagError> {
        match xmp_value(xmp, name) {
            None => Ok(None),
            Some(v) => match v.parse::<f64>() {
                Ok(x) if x.is_finite() => Ok(Some(x)),
                _ => Err(TagError::BadTag(format!("XMP drone-dji:{name}"), v, "not a finite number")),
            },
        }
    };
    let lat = num("GpsLatitude")?;
    let lon = match num("GpsLongitude")? {
        Some(x) => Some(x),
        None => num("GpsLongtitude")?,
    };
    Ok(FrameTelemetry {
        yaw_deg: num("GimbalYawDegree")?,
        pitch_deg: num("GimbalPitchDegree")?,
        roll_deg: num("GimbalRollDegree")?,
        rel_height_m: num("RelativeAltitude")?,
        abs_height_m: num("AbsoluteAltitude")?,
        // A (0, 0) fix is what some firmware writes without one.
        prior: lat.zip(lon).filter(|&(a, o)| !(a == 0.0 && o == 0.0)).map(|(lat, lon)| PositionPrior::LatLon { lat, lon }),
        ..Default::default()
    })
}

/// Millimetres per EXIF FocalPlaneResolutionUnit (EXIF 2.32 §4.6.5: 2 = inch, 3 = cm; TIFF/EP
/// adds 4 = mm and 5 = µm, which some cameras write).
fn resolution_unit_mm(unit: u32) -> Option<f64> {
    match unit {
        2 => Some(25.4),
        3 => Some(10.0),
        4 => Some(1.0),
        5 => Some(0.001),
        _ => None,
    }
}

/// The EXIF part: focal length and sensor, GPS position and altitude.
fn exif_telemetry(bytes: &[u8], width: u32, height: u32) -> Result<FrameTelemetry, TagError> {
    let exif = match exif::Reader::new().read_from_container(&mut std::io::Cursor::new(bytes)) {
        Ok(e) => e,
        Err(exif::Error::NotFound(_)) => return Ok(FrameTelemetry::default()),
        Err(e) => return Err(TagError::Exif(e.to_string())),
    };
    let field = |tag: Tag| exif.get_field(tag, In::PRIMARY);
    let shown = |tag: Tag| field(tag).map(|f| f.display_value().to_string()).unwrap_or_default();
    let bad = |tag: Tag, why: &'static str| TagError::BadTag(format!("EXIF {tag}"), shown(tag), why);
    let rational = |tag: Tag, i: usize| -> Option<f64> {
        match &field(tag)?.value {
            Value::Rational(v) => v.get(i).map(|r| r.to_f64()),
            Value::SRational(v) => v.get(i).map(|r| r.to_f64()),
            other => other.get_uint(i).map(f64::from),
        }
    };
    let uint = |tag: Tag| field(tag).and_then(|f| f.value.get_uint(0));
    let positive = |tag: Tag, v: Option<f64>| -> Result<Option<f64>, TagError> {
        match v {
            Some(x) if !(x.is_finite() && x > 0.0) => Err(bad(tag, "must be a positive number")),
            v => Ok(v),
        }
    };
    let focal = positive(Tag::FocalLength, rational(Tag::FocalLength, 0))?;
    // 0 means "unknown" (EXIF 2.32 §4.6.5).
    let f35 = uint(Tag::FocalLengthIn35mmFilm).filter(|&f| f > 0).map(f64::from);
    let plane = |res_tag: Tag, dim_tag: Tag, frame_px: u32| -> Result<Option<f64>, TagError> {
        let Some(res) = positive(res_tag, rational(res_tag, 0))? else { return Ok(None) };
        let unit = uint(Tag::FocalPlaneResolutionUnit).unwrap_or(2);
        let mm = resolution_unit_mm(unit).ok_or_else(|| bad(Tag::FocalPlaneResolutionUnit, "unknown unit (2 inch, 3 cm, 4 mm, 5 µm)"))?;
        let px = uint(dim_tag).filter(|&p| p > 0).unwrap_or(frame_px);
        Ok(Some(px as f64 / res * mm))
    };
    let sensor_w = plane(Tag::FocalPlaneXResolution, Tag::PixelXDimension, width)?;
    let sensor_h = plane(Tag::FocalPlaneYResolution, Tag::PixelYDimension, height)?;
    let (focal_mm, sensor_diagonal_mm) = match (focal, sensor_w.zip(sensor_h), f35) {
        (Some(f), Some((w, h)), _) => (Some(f), Some(w.hypot(h))),
        // The 35 mm equivalent scales the diagonal (the usual crop-factor reading).
        (Some(f), None, Some(f35)) => (Some(f), Some(FULL_FRAME_DIAGONAL_MM * f / f35)),
        (None, _, Some(f35)) => (Some(f35), Some(FULL_FRAME_DIAGONAL_MM)),
        (f, _, None) => (f, None),
    };
    let dms = |tag: Tag, ref_tag: Tag, negative: u8, limit: f64| -> Result<Option<f64>, TagError> {
        let Some(d) = rational(tag, 0) else { return Ok(None) };
        let (m, s) = (rational(tag, 1).unwrap_or(0.0), rational(tag, 2).unwrap_or(0.0));
        let deg = d + m / 60.0 + s / 3600.0;
        if !(deg.is_finite() && deg <= limit) {
            return Err(bad(tag, "not an angle in degrees, minutes, seconds"));
        }
        let sign = match field(ref_tag).map(|f| &f.value) {
            Some(Value::Ascii(v)) if v.first().and_then(|s| s.first()) == Some(&negative) => -1.0,
            _ => 1.0,
        };
        Ok(Some(sign * deg))
    };
    let lat = dms(Tag::GPSLatitude, Tag::GPSLatitudeRef, b'S', 90.0)?;
    let lon = dms(Tag::GPSLongitude, Tag::GPSLongitudeRef, b'W', 180.0)?;
    // GPSAltitudeRef 1: below sea level (EXIF 2.32 §4.6.6).
    let alt = rational(Tag::GPSAltitude, 0).map(|a| if uint(Tag::GPSAltitudeRef) == Some(1) { -a } else { a });
    Ok(FrameTelemetry {
        focal_mm,
        sensor_diagonal_mm,
        prior: lat.zip(lon).filter(|&(a, o)| !(a == 0.0 && o == 0.0)).map(|(lat, lon)| PositionPrior::LatLon { lat, lon }),
        abs_height_m: alt.filter(|a| a.is_finite()),
        ..Default::default()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn xmp_values_in_attribute_and_element_form() {
        let x = r#"<x:xmpmeta><rdf:RDF><rdf:Description xmlns:drone-dji="http://www.dji.com/drone-dji/1.0/"
            drone-dji:GimbalYawDegree = '+12.30' drone-dji:GimbalYawDegreeOffset="9"
            drone-dji:RelativeAltitude="+150.25">
            <drone-dji:GimbalPitchDegree>-89.9</drone-dji:GimbalPitchDegree>
            <dji:AbsoluteAltitude rdf:parseType="Literal"> 312.5 </dji:AbsoluteAltitude>
            <drone-dji:Empty/>
            </rdf:Description></rdf:RDF></x:xmpmeta>"#;
        assert_eq!(xmp_value(x, "GimbalYawDegree").as_deref(), Some("+12.30"));
        assert_eq!(xmp_value(x, "GimbalPitchDegree").as_deref(), Some("-89.9"));
        assert_eq!(xmp_value(x, "AbsoluteAltitude").as_deref(), Some("312.5"));
        assert_eq!(xmp_value(x, "RelativeAltitude").as_deref(), Some("+150.25"));
        assert_eq!(xmp_value(x, "Empty"), None);
        assert_eq!(xmp_value(x, "GimbalRollDegree"), None);
        let t = xmp_telemetry(x).unwrap();
        assert_eq!((t.yaw_deg, t.pitch_deg, t.rel_height_m, t.abs_height_m), (Some(12.3), Some(-89.9), Some(150.25), Some(312.5)));
        let e = xmp_telemetry(r#"<a drone-dji:GimbalPitchDegree="down"/>"#).unwrap_err().at(Path::new("f.jpg")).to_string();
        assert!(e.contains("GimbalPitchDegree") && e.contains("down") && e.contains("f.jpg"), "{e}");
    }

    #[test]
    fn non_jpeg_and_truncated_segments_have_no_packet() {
        assert_eq!(xmp_packet(b"\x89PNG...."), None);
        assert_eq!(xmp_packet(&[0xFF, 0xD8, 0xFF, 0xE1, 0xFF, 0xFF, 0x00]), None);
        assert_eq!(xmp_packet(&[]), None);
    }
}
