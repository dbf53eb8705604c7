//! Pinhole camera model (OpenCV axes: x right, y down, z forward; no distortion).

/// Pinhole intrinsics in pixels, principal point in the continuous pixel convention
/// (pixel (c, r) covers [c, c+1) x [r, r+1), so the image centre is (width/2, height/2)).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Intrinsics {
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
}

impl Intrinsics {
    /// Intrinsics from the authors' metadata (design.md section 5): pixel pitch
    /// `pix = cam_size / hypot(width, height)` with `cam_size` the sensor diagonal in mm,
    /// `fx = fy = focal_len / pix` with `focal_len` in mm, principal point at the centre.
    pub fn from_sensor(cam_size_mm: f64, focal_len_mm: f64, width: u32, height: u32) -> Self {
        let pix = cam_size_mm / (width as f64).hypot(height as f64);
        let f = focal_len_mm / pix;
        Self { fx: f, fy: f, cx: width as f64 / 2.0, cy: height as f64 / 2.0, width, height }
    }

    /// The same camera with the image resized by `s` (pixel coordinates scale by `s`).
    pub fn scaled(&self, s: f64) -> Self {
        Self {
            fx: self.fx * s,
            fy: self.fy * s,
            cx: self.cx * s,
            cy: self.cy * s,
            width: ((self.width as f64 * s).round() as u32).max(1),
            height: ((self.height as f64 * s).round() as u32).max(1),
        }
    }

    /// Ground sample distance at the image centre, metres per pixel:
    /// `rel_height / (fx * sin(-pitch))` with `rel_height` the range to the centre target in
    /// metres and `pitch_deg` the gimbal pitch (-90 = nadir).
    pub fn gsd(&self, rel_height_m: f64, pitch_deg: f64) -> f64 {
        rel_height_m / (self.fx * (-pitch_deg).to_radians().sin())
    }
}
