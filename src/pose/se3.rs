//! Camera poses on SE(3): the world → camera transform, its exponential-map update and the
//! attitude angles of the telemetry convention.
//!
//! A pose maps a world point `X` (metres, in a local frame: UTM E, N, height minus a local
//! origin) to camera coordinates `X_c = R·X + t` (OpenCV axes: x right, y down, z forward).

use nalgebra::{Matrix3, Vector3};

/// World → camera rigid transform (`X_c = r·X + t`), metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraPose {
    /// Rotation world → camera, `R_cw`.
    pub r: Matrix3<f64>,
    /// Translation world → camera, `t_cw` (metres).
    pub t: Vector3<f64>,
}

/// Skew-symmetric matrix of `v` (`skew(v)·w = v × w`).
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Rotation matrix of the rotation vector `w` (Rodrigues), radians.
pub fn so3_exp(w: &Vector3<f64>) -> Matrix3<f64> {
    let th2 = w.norm_squared();
    let k = skew(w);
    if th2 < 1e-16 {
        return Matrix3::identity() + k + 0.5 * k * k;
    }
    let th = th2.sqrt();
    Matrix3::identity() + (th.sin() / th) * k + ((1.0 - th.cos()) / th2) * k * k
}

/// The left Jacobian `V(w)` of SO(3), which maps the translational part of an se(3) twist to
/// the translation of its exponential.
fn so3_left_jacobian(w: &Vector3<f64>) -> Matrix3<f64> {
    let th2 = w.norm_squared();
    let k = skew(w);
    if th2 < 1e-16 {
        return Matrix3::identity() + 0.5 * k + k * k / 6.0;
    }
    let th = th2.sqrt();
    Matrix3::identity() + ((1.0 - th.cos()) / th2) * k + ((th - th.sin()) / (th2 * th)) * k * k
}

impl CameraPose {
    /// Camera centre in the world frame, `C = −Rᵀt` (metres).
    pub fn centre(&self) -> Vector3<f64> {
        -(self.r.transpose() * self.t)
    }

    /// Pose with rotation `R_cw` and camera centre `c`.
    pub fn from_centre(r: Matrix3<f64>, c: Vector3<f64>) -> Self {
        Self { r, t: -(r * c) }
    }

    /// Left update `exp(ξ^)·T` with the twist `ξ = (ρ, φ)`: ρ translational (metres), φ
    /// rotational (radians), both in camera coordinates.
    pub fn left_update(&self, xi: &[f64; 6]) -> Self {
        let rho = Vector3::new(xi[0], xi[1], xi[2]);
        let phi = Vector3::new(xi[3], xi[4], xi[5]);
        let rd = so3_exp(&phi);
        let td = so3_left_jacobian(&phi) * rho;
        Self { r: rd * self.r, t: rd * self.t + td }
    }

    /// The same pose expressed with world points offset by `origin` (a world point `X`
    /// becomes `X − origin`).
    pub fn shift_origin(&self, origin: &Vector3<f64>) -> Self {
        Self { r: self.r, t: self.t + self.r * origin }
    }

    /// Camera coordinates of a world point.
    pub fn transform(&self, x: &Vector3<f64>) -> Vector3<f64> {
        self.r * x + self.t
    }

    /// Attitude in the telemetry convention, degrees (see [`Attitude`]).
    pub fn attitude(&self) -> Attitude {
        let rwc = self.r.transpose();
        let fwd = rwc.column(2).into_owned();
        // Signed against the image-up heading (see [`signed_pitch`]); equal to the
        // authors' elevation for a camera tilted toward its image's up side.
        let pitch = signed_pitch(&self.r).map(|(p, _)| p).unwrap_or_else(|| fwd.z.atan2(fwd.x.hypot(fwd.y)).to_degrees());
        // Heading of the image's up direction (camera −y), as the authors measure yaw.
        let up = -rwc.column(1).into_owned();
        let yaw = up.x.atan2(up.y).to_degrees();
        let right = rwc.column(0).into_owned();
        let roll = right.z.clamp(-1.0, 1.0).asin().to_degrees();
        Attitude { yaw, pitch, roll }
    }

    /// Rotation world → camera of a camera with the given telemetry attitude (degrees):
    /// pitch −90 looks straight down with the image's up side pointing to `yaw` (clockwise
    /// from north); above −90 the optical axis tilts toward the image's up side; roll turns
    /// the camera about its optical axis, tipping its x axis up by
    /// `asin(sin(roll)·cos(pitch))` (at nadir a roll is a change of yaw).
    pub fn rotation_from_attitude(yaw_deg: f64, pitch_deg: f64, roll_deg: f64) -> Matrix3<f64> {
        let (yaw, pitch, roll) = (yaw_deg.to_radians(), pitch_deg.to_radians(), roll_deg.to_radians());
        // Horizontal heading h (image up at nadir) and right-hand side r, ENU.
        let h = Vector3::new(yaw.sin(), yaw.cos(), 0.0);
        let rgt = Vector3::new(yaw.cos(), -yaw.sin(), 0.0);
        let zw = Vector3::z();
        // Forward = cos(p)·h + sin(p)·z; image up (−y) = the component orthogonal in the
        // vertical plane of h.
        let fwd = pitch.cos() * h + pitch.sin() * zw;
        let up = -pitch.sin() * h + pitch.cos() * zw;
        let (cr, sr) = (roll.cos(), roll.sin());
        let x = cr * rgt + sr * up;
        let y = -(cr * up - sr * rgt);
        // Columns of R_wc are the camera axes in the world; R_cw is its transpose.
        Matrix3::from_columns(&[x, y, fwd]).transpose()
    }
}

/// Camera attitude, degrees.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Attitude {
    /// Heading of the image's up direction (camera −y axis projected on the ground),
    /// clockwise from north, (−180, 180].
    pub yaw: f64,
    /// Elevation of the optical axis above the horizon: −90 = nadir.
    pub pitch: f64,
    /// Elevation of the camera's x axis above the horizon (0 for a level gimbal).
    pub roll: f64,
}

/// The signed gimbal pitch (degrees) of world → camera rotation `r` and its gradient (radians of
/// pitch per radian of φ) under `R ← (I + [φ]×)R`.
///
/// Why signed: the authors' pitch is the elevation of the optical axis alone, which is the same
/// for a camera tilted toward its image's up side and for one tilted the other way. Near nadir,
/// with a narrow field of view over flat ground, those two poses reproject almost alike (the
/// tilt–translation ambiguity), so the elevation prior cannot tell them apart and the position
/// lands `2·h·tan(tilt)` off along the heading. Measuring the elevation against the heading
/// `ĥ = horizontal(f + u)` (f optical axis, u image up, both in the world) keeps −90 at nadir and
/// the authors' values for the intended tilt, and gives −90 − tilt for the mirrored pose, which
/// the prior then rejects.
pub fn signed_pitch(r: &Matrix3<f64>) -> Option<(f64, Vector3<f64>)> {
    // f = R_wc e3 (third row of R), u = −R_wc e2 (minus the second row).
    let fw = r.row(2).transpose();
    let up = -r.row(1).transpose();
    let g = Vector3::new(fw.x + up.x, fw.y + up.y, 0.0);
    let gn = g.norm();
    if gn < 1e-12 {
        return None;
    }
    let hh = g / gn;
    let (a, b) = (fw.z, fw.dot(&hh));
    let theta = a.atan2(b).to_degrees();
    let den = a * a + b * b;
    if den < 1e-24 {
        return None;
    }
    // df/dφ = Rᵀ[e3]×, du/dφ = −Rᵀ[e2]×; dĥ = (I − ĥĥᵀ)·P·(df + du)/|g|, P the horizontal projection.
    let jf: Matrix3<f64> = r.transpose() * skew(&Vector3::z());
    let ju: Matrix3<f64> = -(r.transpose() * skew(&Vector3::y()));
    let p = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, 0.0));
    let proj = (Matrix3::identity() - hh * hh.transpose()) * p / gn;
    let da = jf.row(2).transpose();
    let db = jf.transpose() * hh + (proj * (jf + ju)).transpose() * fw;
    let grad = (da * b - db * a) / den;
    Some((theta, grad))
}

/// The heading of the image's up side (degrees clockwise from north, as
/// [`CameraPose::attitude`]'s yaw) of world → camera rotation `r`, and its gradient (radians of
/// heading per radian of φ) under `R ← (I + [φ]×)R`. `None` when the image's up side is
/// vertical (a camera looking at the horizon with the image turned by 90°).
pub fn heading(r: &Matrix3<f64>) -> Option<(f64, Vector3<f64>)> {
    // u = −R_wc e2 = −(second row of R)ᵀ; du/dφ = −Rᵀ[e2]× (as in `signed_pitch`).
    let up = -r.row(1).transpose();
    let den = up.x * up.x + up.y * up.y;
    if den < 1e-24 {
        return None;
    }
    let ju: Matrix3<f64> = -(r.transpose() * skew(&Vector3::y()));
    // ψ = atan2(u_x, u_y): dψ = (u_y du_x − u_x du_y) / (u_x² + u_y²).
    let grad = (ju.row(0).transpose() * up.y - ju.row(1).transpose() * up.x) / den;
    Some((up.x.atan2(up.y).to_degrees(), grad))
}

/// World → camera rotation from (yaw, pitch) with zero roll, for tests elsewhere in the crate.
#[cfg(test)]
pub(crate) fn rotation_from_attitude_for_tests(yaw_deg: f64, pitch_deg: f64) -> Matrix3<f64> {
    CameraPose::rotation_from_attitude(yaw_deg, pitch_deg, 0.0)
}

#[cfg(test)]
mod signed_pitch_tests {
    use super::{heading, rotation_from_attitude_for_tests as rot, signed_pitch, skew};
    use nalgebra::{Matrix3, Vector3};

    #[test]
    fn signed_pitch_matches_telemetry_and_rejects_the_mirrored_tilt() {
        for (yaw, pitch) in [(7.0, -86.0), (120.0, -75.0), (250.0, -60.0), (33.0, -89.5)] {
            let r = rot(yaw, pitch);
            let (t, g) = signed_pitch(&r).unwrap();
            assert!((t - pitch).abs() < 1e-9, "{t} vs {pitch}");
            // Gradient against central differences of R ← (I + [φ]×)R.
            for k in 0..3 {
                let mut e = Vector3::zeros();
                e[k] = 1e-6;
                let rp: Matrix3<f64> = (Matrix3::identity() + skew(&e)) * r;
                let rm: Matrix3<f64> = (Matrix3::identity() - skew(&e)) * r;
                let num = (signed_pitch(&rp).unwrap().0 - signed_pitch(&rm).unwrap().0).to_radians() / 2e-6;
                assert!((num - g[k]).abs() < 1e-4, "d/dφ{k}: {num} vs {}", g[k]);
            }
        }
        // The mirrored pose: tilted 4° the other way with the same image-up heading.
        let mirrored = rot(7.0 + 180.0, -86.0);
        // Rotate the image by 180° about the optical axis so the image-up heading is 7° again.
        let flip = Matrix3::from_diagonal(&Vector3::new(-1.0, -1.0, 1.0));
        let (t, _) = signed_pitch(&(flip * mirrored)).unwrap();
        assert!((t + 94.0).abs() < 1e-9, "mirrored tilt reads {t}");
    }

    #[test]
    fn heading_matches_the_attitude_and_its_gradient_the_differences() {
        for (yaw, pitch) in [(7.0, -86.0), (120.0, -75.0), (-110.0, -60.0), (33.0, -90.0)] {
            let r = rot(yaw, pitch);
            let (h, g) = heading(&r).unwrap();
            let dh = crate::pose::refine::heading_difference(h, yaw);
            assert!(dh.abs() < 1e-9, "{h} vs {yaw}");
            for k in 0..3 {
                let mut e = Vector3::zeros();
                e[k] = 1e-6;
                let rp: Matrix3<f64> = (Matrix3::identity() + skew(&e)) * r;
                let rm: Matrix3<f64> = (Matrix3::identity() - skew(&e)) * r;
                let num = (heading(&rp).unwrap().0 - heading(&rm).unwrap().0).to_radians() / 2e-6;
                assert!((num - g[k]).abs() < 1e-4, "d/dφ{k}: {num} vs {}", g[k]);
            }
        }
    }
}
