//! Pinhole camera model (OpenCV axes: x right, y down, z forward) and, for calibrated cameras,
//! OpenCV's Brown–Conrady lens distortion ([`Distortion`], [`CameraCalibration`]).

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
    /// Intrinsics from the authors' metadata (docs/architecture.md §5): pixel pitch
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

use nalgebra::{Matrix3, Vector3};

impl Intrinsics {
    /// The intrinsic matrix K (pixels).
    pub fn k(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// Direction in camera axes (OpenCV: x right, y down, z forward) through the continuous
    /// pixel position `(x, y)`, with z = 1 (not normalised).
    pub fn pixel_to_camera(&self, x: f64, y: f64) -> Vector3<f64> {
        Vector3::new((x - self.cx) / self.fx, (y - self.cy) / self.fy, 1.0)
    }

    /// Pixel position of a point in camera axes; `None` when it is not in front of the camera
    /// (z ≤ 0).
    pub fn camera_to_pixel(&self, p: &Vector3<f64>) -> Option<(f64, f64)> {
        if p.z <= 0.0 {
            return None;
        }
        Some((self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy))
    }

    /// Whether the continuous pixel position lies inside the image ([0, width) × [0, height)).
    pub fn contains(&self, x: f64, y: f64) -> bool {
        x >= 0.0 && y >= 0.0 && x < self.width as f64 && y < self.height as f64
    }
}

/// Camera pose in the world frame (UTM easting, northing, height; ENU metres).
///
/// `rotation` is **R world→camera** (OpenCV's `R` of `x_cam = R (X − C)`, the matrix of
/// `cv2.Rodrigues(rvec)` after `solvePnP`); its rows are the camera axes expressed in world
/// coordinates, so `rotation.transpose()` is camera→world. `centre` is the camera centre C.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// R world→camera.
    pub rotation: Matrix3<f64>,
    /// Camera centre C, world metres (E, N, up).
    pub centre: Vector3<f64>,
}

impl Pose {
    /// Pose from the metadata's attitude (docs/architecture.md §5), degrees:
    /// `yaw` clockwise from north of the image's up direction; `pitch` the gimbal pitch,
    /// −90 = nadir, above −90 the optical axis tilts toward the image's up side (0 = horizon);
    /// `roll` a rotation about the optical axis, positive tilting the image's up direction toward
    /// the image's left (counter-clockwise as seen from behind the camera; 0 for a stabilised
    /// gimbal).
    pub fn from_attitude(centre: Vector3<f64>, yaw_deg: f64, pitch_deg: f64, roll_deg: f64) -> Self {
        let (sy, cy) = yaw_deg.to_radians().sin_cos();
        let (sp, cp) = pitch_deg.to_radians().sin_cos();
        let heading = Vector3::new(sy, cy, 0.0);
        let up = Vector3::new(0.0, 0.0, 1.0);
        let z = heading * cp + up * sp; // optical axis
        let x0 = Vector3::new(cy, -sy, 0.0); // image right, horizontal
        let y0 = z.cross(&x0); // image down
        let (sr, cr) = roll_deg.to_radians().sin_cos();
        let x = x0 * cr - y0 * sr;
        let y = x0 * sr + y0 * cr;
        let rotation = Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
        Self { rotation, centre }
    }

    /// The attitude `(yaw, pitch, roll)` in degrees, inverse of [`Pose::from_attitude`], yaw in
    /// (−180, 180]. With roll 0 the yaw is the heading of the image's up direction (−y), as in the
    /// authors' `angles_from_pnp_rvec_heading_pitch`; with roll the heading is taken from the
    /// optical axis and roll from the tilt of the image x axis. At nadir (optical axis vertical)
    /// yaw and roll are the same rotation: all of it is reported as yaw, roll 0.
    pub fn attitude(&self) -> (f64, f64, f64) {
        let x = self.rotation.row(0).transpose();
        let y = self.rotation.row(1).transpose();
        let z = self.rotation.row(2).transpose();
        let pitch = z.z.clamp(-1.0, 1.0).asin().to_degrees();
        let horiz = z.x.hypot(z.y);
        if horiz < 1e-9 {
            let up = -y;
            return (up.x.atan2(up.y).to_degrees(), pitch, 0.0);
        }
        // Unrolled image-right vector: horizontal, perpendicular to the heading.
        let x0 = Vector3::new(z.y / horiz, -z.x / horiz, 0.0);
        let yaw = (-x0.y).atan2(x0.x).to_degrees();
        let y0 = z.cross(&x0);
        let roll = (-x.dot(&y0)).atan2(x.dot(&x0)).to_degrees();
        (yaw, pitch, roll)
    }

    /// World point to camera axes: `R (X − C)`.
    pub fn world_to_camera(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * (p - self.centre)
    }

    /// Camera axes to world: `Rᵀ p + C`.
    pub fn camera_to_world(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rotation.transpose() * p + self.centre
    }

    /// OpenCV translation `t = −R C`.
    pub fn translation(&self) -> Vector3<f64> {
        -(self.rotation * self.centre)
    }
}

/// A ray in the world frame: origin and unit direction.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ray {
    /// Origin, world metres.
    pub origin: Vector3<f64>,
    /// Unit direction.
    pub dir: Vector3<f64>,
}

impl Ray {
    /// The point at distance `t` metres along the ray.
    pub fn at(&self, t: f64) -> Vector3<f64> {
        self.origin + self.dir * t
    }

    /// Intersection with the horizontal plane `height = z`; `None` when the ray runs parallel
    /// to it or away from it.
    pub fn intersect_height(&self, z: f64) -> Option<Vector3<f64>> {
        if self.dir.z.abs() < 1e-12 {
            return None;
        }
        let t = (z - self.origin.z) / self.dir.z;
        (t > 0.0).then(|| self.at(t))
    }
}

/// A pinhole camera with a pose: projection and unprojection between world (UTM ENU metres)
/// and continuous pixel coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    /// Intrinsics, pixels.
    pub intrinsics: Intrinsics,
    /// Pose, world frame.
    pub pose: Pose,
}

impl Camera {
    /// World point to continuous pixel coordinates; `None` when behind the camera. The result may
    /// lie outside the image (check with [`Intrinsics::contains`]).
    pub fn project(&self, p: &Vector3<f64>) -> Option<(f64, f64)> {
        self.intrinsics.camera_to_pixel(&self.pose.world_to_camera(p))
    }

    /// The world ray through pixel `(x, y)`.
    pub fn ray(&self, x: f64, y: f64) -> Ray {
        let d = self.pose.rotation.transpose() * self.intrinsics.pixel_to_camera(x, y);
        Ray { origin: self.pose.centre, dir: d.normalize() }
    }

    /// The world point seen at pixel `(x, y)` at camera depth `depth` (metres along the
    /// optical axis, camera z): the inverse of [`Camera::project`] given the depth.
    pub fn unproject(&self, x: f64, y: f64, depth: f64) -> Vector3<f64> {
        self.pose.camera_to_world(&(self.intrinsics.pixel_to_camera(x, y) * depth))
    }

    /// Ground footprint on the plane `height = ground`: the four image corners (top-left,
    /// top-right, bottom-right, bottom-left) projected to the plane, `None` if any corner ray
    /// misses the plane (looks above the horizon).
    pub fn footprint_on_plane(&self, ground: f64) -> Option<[Vector3<f64>; 4]> {
        let (w, h) = (self.intrinsics.width as f64, self.intrinsics.height as f64);
        let c = [(0.0, 0.0), (w, 0.0), (w, h), (0.0, h)];
        let mut out = [Vector3::zeros(); 4];
        for (o, &(x, y)) in out.iter_mut().zip(&c) {
            *o = self.ray(x, y).intersect_height(ground)?;
        }
        Some(out)
    }

    /// Ground footprint on a DSM: the four image corners cast with [`intersect_dsm`].
    pub fn footprint_on_dsm(&self, height: &dyn Fn(f64, f64) -> Option<f64>, params: &RayCastParams) -> Option<[Vector3<f64>; 4]> {
        let (w, h) = (self.intrinsics.width as f64, self.intrinsics.height as f64);
        let c = [(0.0, 0.0), (w, 0.0), (w, h), (0.0, h)];
        let mut out = [Vector3::zeros(); 4];
        for (o, &(x, y)) in out.iter_mut().zip(&c) {
            *o = intersect_dsm(&self.ray(x, y), height, params)?;
        }
        Some(out)
    }
}

/// The view centre after the authors' `view_center`: the ground point the optical axis hits,
/// on flat ground `rel_height` below the camera. `(easting, northing)` of the camera, metres;
/// yaw and pitch in degrees (section 5). The horizontal offset is `rel_height / tan(−pitch)`
/// along the heading; `rel_height` is the camera's height above that ground point (metres).
pub fn view_centre_flat(easting: f64, northing: f64, rel_height: f64, yaw_deg: f64, pitch_deg: f64) -> (f64, f64) {
    let d = rel_height / (-pitch_deg).to_radians().tan();
    let (sy, cy) = yaw_deg.to_radians().sin_cos();
    (easting + d * sy, northing + d * cy)
}

/// How far the rectified view may reach beyond the query's own footprint at the centre GSD, as a
/// multiple of its half-width and half-height: bounds the output when the frame's top edge nears
/// the horizon (a pitch near −45° with a tall field of view).
pub const RECTIFY_MAX_EXTENT: f64 = 2.0;

/// A query frame resampled onto the ground plane ("bird's-eye" view) by a homography.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GroundRectification {
    /// Output width, pixels.
    pub width: usize,
    /// Output height, pixels.
    pub height: usize,
    /// Output → query homography in continuous pixel coordinates (both y down): output
    /// position q = (u, v, 1) samples the query at `(h0·q, h1·q) / (h2·q)`.
    pub homography: [[f64; 3]; 3],
}

/// The ground-plane rectification of a frame seen at `pitch_deg` (degrees, −90 = nadir, zero
/// roll) from `rel_height_m` metres above flat ground: output pixels are `gsd_m` metres on the
/// ground, the output's up is the heading (the image's up direction projected on the ground),
/// and its centre `(width/2, height/2)` is the view centre, the ground point of the principal
/// point. At nadir it is the identity. The output covers the frame's ground footprint (capped
/// at [`RECTIFY_MAX_EXTENT`] times the centre footprint); pixels that see no part of the frame
/// map outside it. `None` for non-finite or impossible inputs (pitch not in [−90, 0), height
/// or GSD not positive).
pub fn ground_rectification(k: &Intrinsics, pitch_deg: f64, rel_height_m: f64, gsd_m: f64) -> Option<GroundRectification> {
    let ok = pitch_deg.is_finite() && (-90.0..0.0).contains(&pitch_deg) && rel_height_m.is_finite() && rel_height_m > 0.0 && gsd_m.is_finite() && gsd_m > 0.0;
    if !ok {
        return None;
    }
    let (s, c) = (-pitch_deg).to_radians().sin_cos();
    let h = rel_height_m;
    // Local frame: x right of the heading, y along it, z up; the view centre at the origin and
    // the camera at (0, −d, h). Camera axes: x = (1, 0, 0), y = (0, −s, −c), z = (0, c, −s).
    let d = h * c / s;
    // Ground (x, y, 1) → camera (X, Y, Z) for a ground point G: G − C = (x, y + d, −h).
    let m = Matrix3::new(1.0, 0.0, 0.0, 0.0, -s, -s * d + c * h, 0.0, c, c * d + s * h);
    // Footprint: where the corner rays meet the ground (rays at or above the horizon are capped).
    let (w, hh) = (k.width as f64, k.height as f64);
    let (cap_x, cap_y) = (RECTIFY_MAX_EXTENT * w / 2.0 * gsd_m, RECTIFY_MAX_EXTENT * hh / 2.0 * gsd_m);
    let (mut ex, mut ey) = (0.0f64, 0.0f64);
    for (px, py) in [(0.0, 0.0), (w, 0.0), (0.0, hh), (w, hh)] {
        let (xn, yn) = ((px - k.cx) / k.fx, (py - k.cy) / k.fy);
        // World direction of the ray: xn·x_c + yn·y_c + z_c.
        let dir = Vector3::new(xn, -yn * s + c, -yn * c - s);
        if dir.z >= -1e-9 {
            ex = cap_x;
            ey = cap_y;
            continue;
        }
        let t = h / -dir.z;
        ex = ex.max((t * dir.x).abs());
        ey = ey.max((t * dir.y - d).abs());
    }
    let (ex, ey) = (ex.min(cap_x), ey.min(cap_y));
    let width = ((2.0 * ex / gsd_m).round() as usize).max(8);
    let height = ((2.0 * ey / gsd_m).round() as usize).max(8);
    // Output (u, v, 1) → ground (x, y, 1): x = g·(u − W/2), y = −g·(v − H/2).
    let a = Matrix3::new(gsd_m, 0.0, -gsd_m * width as f64 / 2.0, 0.0, -gsd_m, gsd_m * height as f64 / 2.0, 0.0, 0.0, 1.0);
    let hm = k.k() * m * a;
    if !hm.iter().all(|v| v.is_finite()) {
        return None;
    }
    // Scale so the centre's third coordinate is 1 (the slant range otherwise).
    let q = hm * Vector3::new(width as f64 / 2.0, height as f64 / 2.0, 1.0);
    let hm = hm / q.z;
    Some(GroundRectification {
        width,
        height,
        homography: [[hm[(0, 0)], hm[(0, 1)], hm[(0, 2)]], [hm[(1, 0)], hm[(1, 1)], hm[(1, 2)]], [hm[(2, 0)], hm[(2, 1)], hm[(2, 2)]]],
    })
}

/// Camera position from the view centre, the inverse of [`view_centre_flat`].
pub fn camera_from_view_centre(centre_e: f64, centre_n: f64, rel_height: f64, yaw_deg: f64, pitch_deg: f64) -> (f64, f64) {
    let d = rel_height / (-pitch_deg).to_radians().tan();
    let (sy, cy) = yaw_deg.to_radians().sin_cos();
    (centre_e - d * sy, centre_n - d * cy)
}

/// Parameters of the ray–DSM intersection.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct RayCastParams {
    /// March step along the ray, metres. Half the DSM resolution keeps a 1-pixel spike from
    /// being stepped over.
    pub step_m: f64,
    /// Give up beyond this range, metres.
    pub max_range_m: f64,
    /// Bisection steps after the first crossing (each halves the bracket: 30 steps bring a
    /// 0.25 m step below a nanometre).
    pub bisection_steps: u32,
    /// Highest surface height anywhere along the ray (e.g. the DSM's maximum), metres: marching
    /// starts where a descending ray reaches it. `None` marches from the camera.
    pub max_surface_height: Option<f64>,
}

impl Default for RayCastParams {
    fn default() -> Self {
        // 0.25 m: half of the 0.5 m/px DSMs of the simulator, below the authors' 0.3 m maps' pixel.
        Self { step_m: 0.25, max_range_m: 5000.0, bisection_steps: 30, max_surface_height: None }
    }
}

/// First intersection of a ray with a height field, by marching at `params.step_m` until the ray
/// goes below the surface, then bisecting the bracket. `height(e, n)` returns the surface height
/// (metres) or `None` for no-data; samples in no-data are skipped (no crossing can be detected
/// there, and a bracket touching no-data is not bisected). Returns `None` when the ray starts
/// below the surface, never crosses it within `max_range_m`, or only crosses in no-data.
pub fn intersect_dsm(ray: &Ray, height: &dyn Fn(f64, f64) -> Option<f64>, params: &RayCastParams) -> Option<Vector3<f64>> {
    let above = |t: f64| -> Option<f64> {
        let p = ray.at(t);
        height(p.x, p.y).map(|h| p.z - h)
    };
    let step = params.step_m.max(1e-6);
    // Above the highest surface nothing can be hit: start where the ray comes down to it.
    let t0 = match params.max_surface_height {
        Some(zmax) if ray.origin.z > zmax => {
            if ray.dir.z >= 0.0 {
                return None;
            }
            (zmax - ray.origin.z) / ray.dir.z
        }
        _ => 0.0,
    };
    let mut t_prev = t0;
    let mut d_prev = above(t0);
    if let Some(d) = d_prev {
        if d < 0.0 {
            return None;
        }
    }
    let n = ((params.max_range_m - t0).max(0.0) / step).ceil() as usize;
    for i in 1..=n {
        let t = t0 + i as f64 * step;
        let d = above(t);
        if let (Some(dp), Some(dc)) = (d_prev, d) {
            if dp >= 0.0 && dc < 0.0 {
                let (mut lo, mut hi) = (t_prev, t);
                for _ in 0..params.bisection_steps {
                    let mid = 0.5 * (lo + hi);
                    match above(mid) {
                        Some(dm) if dm >= 0.0 => lo = mid,
                        Some(_) => hi = mid,
                        None => break,
                    }
                }
                return Some(ray.at(0.5 * (lo + hi)));
            }
        }
        t_prev = t;
        d_prev = d;
    }
    None
}

/// Brown–Conrady lens distortion in OpenCV's order and convention (`distCoeffs = (k1, k2, p1,
/// p2, k3)`): an ideal normalised image point (x, y) = (X/Z, Y/Z) is observed at
/// `x·(1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x y + p2 (r² + 2x²)`,
/// `y·(1 + k1 r² + k2 r⁴ + k3 r⁶) + p1 (r² + 2y²) + 2 p2 x y` (r² = x² + y²), then mapped to
/// pixels by the intrinsics. All coefficients are dimensionless (normalised coordinates), so they
/// do not change when the image is resized.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct Distortion {
    /// Radial coefficient of r².
    pub k1: f64,
    /// Radial coefficient of r⁴.
    pub k2: f64,
    /// Tangential coefficient p1.
    pub p1: f64,
    /// Tangential coefficient p2.
    pub p2: f64,
    /// Radial coefficient of r⁶.
    pub k3: f64,
}

/// Iteration cap of [`Distortion::undistort`]: the fixed point converges geometrically for
/// calibrated lenses inside their image (a few iterations for mild distortion); 100 bounds the
/// work where it converges slowly.
pub const UNDISTORT_MAX_ITERATIONS: usize = 100;
/// [`Distortion::undistort`] stops when re-distorting its estimate lands within this distance
/// (normalised image units) of the observed point: 1e-12 is 1e-9 px at a focal length of 1000 px.
pub const UNDISTORT_TOLERANCE: f64 = 1e-12;

impl Distortion {
    /// Whether every coefficient is zero (a pinhole camera).
    pub fn is_zero(&self) -> bool {
        [self.k1, self.k2, self.p1, self.p2, self.k3].iter().all(|&c| c == 0.0)
    }

    /// The coefficients as OpenCV's `distCoeffs` vector `(k1, k2, p1, p2, k3)`.
    pub fn coefficients(&self) -> [f64; 5] {
        [self.k1, self.k2, self.p1, self.p2, self.k3]
    }

    /// The observed (distorted) normalised point of the ideal normalised point `(x, y)`.
    pub fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        (x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x), y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y)
    }

    /// The ideal normalised point seen at the observed normalised point `(xd, yd)`: the inverse of
    /// [`Distortion::distort`] by OpenCV's fixed point (`undistortPoints`: x ← (x_d − Δ(x)) /
    /// radial(x), starting at x = x_d), run until re-distorting lands within
    /// [`UNDISTORT_TOLERANCE`] of the observation (OpenCV stops after 5 iterations by default).
    /// `None` when it does not converge within [`UNDISTORT_MAX_ITERATIONS`], when the radial
    /// factor turns non-positive (the point lies beyond where the model folds back), or for a
    /// non-finite input.
    pub fn undistort(&self, xd: f64, yd: f64) -> Option<(f64, f64)> {
        if !(xd.is_finite() && yd.is_finite()) {
            return None;
        }
        if self.is_zero() {
            return Some((xd, yd));
        }
        let (mut x, mut y) = (xd, yd);
        for _ in 0..UNDISTORT_MAX_ITERATIONS {
            let (ex, ey) = self.distort(x, y);
            if (ex - xd).hypot(ey - yd) <= UNDISTORT_TOLERANCE {
                return Some((x, y));
            }
            let r2 = x * x + y * y;
            let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
            if !(radial > 0.0) {
                return None;
            }
            let dx = 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x);
            let dy = self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y;
            (x, y) = ((xd - dx) / radial, (yd - dy) / radial);
        }
        let (ex, ey) = self.distort(x, y);
        ((ex - xd).hypot(ey - yd) <= UNDISTORT_TOLERANCE).then_some((x, y))
    }

    /// The ideal (undistorted) pixel of an observed pixel `(u, v)` of a camera with intrinsics
    /// `k`: OpenCV's `undistortPoints(src, K, D, P = K)`. `None` as for [`Distortion::undistort`].
    pub fn undistort_pixel(&self, k: &Intrinsics, u: f64, v: f64) -> Option<(f64, f64)> {
        let (x, y) = self.undistort((u - k.cx) / k.fx, (v - k.cy) / k.fy)?;
        Some((k.fx * x + k.cx, k.fy * y + k.cy))
    }

    /// The observed pixel of an ideal pixel `(u, v)` of a camera with intrinsics `k` (what
    /// OpenCV's `projectPoints` gives for the ray through the ideal pixel).
    pub fn distort_pixel(&self, k: &Intrinsics, u: f64, v: f64) -> (f64, f64) {
        let (x, y) = self.distort((u - k.cx) / k.fx, (v - k.cy) / k.fy);
        (k.fx * x + k.cx, k.fy * y + k.cy)
    }
}

/// A calibrated camera: pinhole intrinsics in pixels (continuous pixel convention, as
/// [`Intrinsics`]) for the full frame of the metadata's `width` × `height`, and its lens
/// distortion. A frame decoded smaller (same aspect) uses them scaled.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CameraCalibration {
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Lens distortion (zero: a pinhole).
    #[serde(default)]
    pub distortion: Distortion,
}

/// Largest |coefficient| of a calibration's distortion accepted: the five-coefficient model of
/// real (non-fisheye) lenses stays within a few units; a larger value is a unit or ordering
/// error.
pub const MAX_DISTORTION_COEFFICIENT: f64 = 100.0;

impl CameraCalibration {
    /// Reads `fx,fy,cx,cy[,k1,k2,p1,p2,k3]` (pixels, then OpenCV's coefficients; missing
    /// coefficients are 0). The error says what is wrong with the text.
    pub fn parse(s: &str) -> Result<Self, String> {
        let v: Vec<f64> = s.split(',').map(|t| t.trim().parse::<f64>().map_err(|_| format!("{:?} is not a number", t.trim()))).collect::<Result<_, _>>()?;
        if !(v.len() == 4 || v.len() == 9) {
            return Err(format!("expected fx,fy,cx,cy or fx,fy,cx,cy,k1,k2,p1,p2,k3 (4 or 9 numbers), found {}", v.len()));
        }
        let d = if v.len() == 9 { Distortion { k1: v[4], k2: v[5], p1: v[6], p2: v[7], k3: v[8] } } else { Distortion::default() };
        Ok(Self { fx: v[0], fy: v[1], cx: v[2], cy: v[3], distortion: d })
    }

    /// The first field that is not usable, as `(field, value, accepted range)`: fx and fy finite
    /// and positive, cx in [0, width] and cy in [0, height] (pixels of the frame the calibration
    /// is for), every distortion coefficient finite with |c| ≤ [`MAX_DISTORTION_COEFFICIENT`].
    pub fn invalid_field(&self, width: u32, height: u32) -> Option<(&'static str, f64, String)> {
        for (f, v) in [("fx", self.fx), ("fy", self.fy)] {
            if !(v.is_finite() && v > 0.0) {
                return Some((f, v, "must be finite and > 0 px".into()));
            }
        }
        for (f, v, side) in [("cx", self.cx, width), ("cy", self.cy, height)] {
            if !(v.is_finite() && (0.0..=side as f64).contains(&v)) {
                return Some((f, v, format!("must be in [0, {side}] px (the frame's side)")));
            }
        }
        let d = &self.distortion;
        for (f, v) in [("k1", d.k1), ("k2", d.k2), ("p1", d.p1), ("p2", d.p2), ("k3", d.k3)] {
            if !(v.is_finite() && v.abs() <= MAX_DISTORTION_COEFFICIENT) {
                return Some((f, v, format!("must be finite, within ±{MAX_DISTORTION_COEFFICIENT}")));
            }
        }
        None
    }

    /// The pinhole intrinsics of a `width` × `height` frame (the calibration's own size).
    pub fn intrinsics(&self, width: u32, height: u32) -> Intrinsics {
        Intrinsics { fx: self.fx, fy: self.fy, cx: self.cx, cy: self.cy, width, height }
    }
}
