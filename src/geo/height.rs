//! The camera's height above the ground its optical axis meets (the view centre), from its
//! height in the DSM's system and the DSM: the quantity the pipeline's GSD, footprint and tiles
//! are sized from (`rel_height` under `telemetry.height_reference = "ground"`).
//!
//! The view centre moves with that height (`rel_height / tan(−pitch)` along the heading, the
//! authors' `view_center`), and the height with the ground there, so it is a fixed point:
//! start from the ground under the camera, place the view centre with the height so far, read
//! the ground there, repeat until the height changes by less than [`HEIGHT_FIX_TOLERANCE_M`].

use super::camera::view_centre_flat;

/// The iteration stops when the height changes by less than this, metres (a tenth of a metre is
/// 0.1 % of a 100 m flight height, well below the telemetry's own accuracy).
pub const HEIGHT_FIX_TOLERANCE_M: f64 = 0.1;
/// Iteration cap: the fixed point contracts by |slope·cot(pitch)| per step, so on ground that
/// allows it a handful of steps suffice; 20 leaves room for slow contraction and bounds the work.
pub const HEIGHT_FIX_MAX_ITERATIONS: usize = 20;

/// Why the height above the view-centre ground could not be found.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HeightError {
    /// The DSM has no height at a point the iteration needs (no-data, or outside the DSM read).
    #[error("the DSM has no height at the {what} (E {e:.1}, N {n:.1}): no-data or outside the DSM")]
    NoData {
        /// Which point: "camera position" or "view centre".
        what: &'static str,
        /// Easting, metres.
        e: f64,
        /// Northing, metres.
        n: f64,
    },
    /// The camera is not above the ground it would see.
    #[error("the camera at {camera_height_m:.1} m is not above the ground at the {what} ({ground_m:.1} m, DSM height system)")]
    BelowGround {
        /// Camera height, metres (DSM height system).
        camera_height_m: f64,
        /// Ground height there, metres.
        ground_m: f64,
        /// Which point: "camera position" or "view centre".
        what: &'static str,
    },
    /// The iteration did not settle (ground too steep for this view angle).
    #[error("the view-centre height did not settle in {iterations} iterations (last change {last_change_m:.2} m); the ground is too steep for this pitch")]
    NotConverged {
        /// Iterations run.
        iterations: usize,
        /// The last change of the height, metres.
        last_change_m: f64,
    },
}

/// The result of [`height_above_view_centre`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HeightFix {
    /// Height of the camera above the view-centre ground, metres.
    pub above_ground_m: f64,
    /// The view centre, UTM (E, N) metres.
    pub view_centre: (f64, f64),
    /// Ground height there, metres (DSM height system).
    pub ground_m: f64,
    /// Iterations used.
    pub iterations: usize,
}

/// The height above the view-centre ground of a camera at UTM (`e`, `n`) metres and
/// `camera_height_m` metres in the DSM's height system, looking along `yaw_deg` (clockwise from
/// north) at `pitch_deg` (−90 = nadir, docs/architecture.md §5). `ground(e, n)` is the DSM
/// height there (`None`: no-data). See the module documentation for the iteration.
pub fn height_above_view_centre(
    e: f64,
    n: f64,
    camera_height_m: f64,
    yaw_deg: f64,
    pitch_deg: f64,
    ground: &dyn Fn(f64, f64) -> Option<f64>,
) -> Result<HeightFix, HeightError> {
    let under = ground(e, n).ok_or(HeightError::NoData { what: "camera position", e, n })?;
    if !(camera_height_m > under) {
        return Err(HeightError::BelowGround { camera_height_m, ground_m: under, what: "camera position" });
    }
    let mut h = camera_height_m - under;
    let mut change = f64::INFINITY;
    for i in 1..=HEIGHT_FIX_MAX_ITERATIONS {
        let (ve, vn) = view_centre_flat(e, n, h, yaw_deg, pitch_deg);
        let g = ground(ve, vn).ok_or(HeightError::NoData { what: "view centre", e: ve, n: vn })?;
        if !(camera_height_m > g) {
            return Err(HeightError::BelowGround { camera_height_m, ground_m: g, what: "view centre" });
        }
        let next = camera_height_m - g;
        change = (next - h).abs();
        h = next;
        if change < HEIGHT_FIX_TOLERANCE_M {
            return Ok(HeightFix { above_ground_m: h, view_centre: (ve, vn), ground_m: g, iterations: i });
        }
    }
    Err(HeightError::NotConverged { iterations: HEIGHT_FIX_MAX_ITERATIONS, last_change_m: change })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flat_ground_and_nadir_settle_at_once() {
        let flat = |_: f64, _: f64| Some(40.0);
        let f = height_above_view_centre(500.0, 800.0, 190.0, 30.0, -60.0, &flat).unwrap();
        assert!((f.above_ground_m - 150.0).abs() < 1e-12);
        assert!(f.iterations <= 2, "{f:?}");
        // Nadir on a slope: the view centre is under the camera.
        let slope = |e: f64, _: f64| Some(0.1 * e);
        let f = height_above_view_centre(500.0, 800.0, 200.0, 0.0, -90.0, &slope).unwrap();
        assert!((f.above_ground_m - 150.0).abs() < 1e-9 && (f.view_centre.0 - 500.0).abs() < 1e-6);
    }

    #[test]
    fn a_slope_along_the_heading_gives_the_ray_intersection() {
        // Ground rising 0.2 m per metre northward; camera at N = 0, 300 m up, looking north at
        // −45°: the optical axis z = 300 − d meets the ground z = 0.2·d at d = 250, where the
        // ground is 50 m high: 250 m below the camera.
        let ground = |_: f64, n: f64| Some(0.2 * n);
        let f = height_above_view_centre(0.0, 0.0, 300.0, 0.0, -45.0, &ground).unwrap();
        assert!((f.above_ground_m - 250.0).abs() < HEIGHT_FIX_TOLERANCE_M, "{f:?}");
        assert!((f.view_centre.1 - 250.0).abs() < 0.2, "{f:?}");
    }

    #[test]
    fn no_data_steep_ground_and_a_camera_underground_are_named() {
        let hole = |_: f64, n: f64| (n < 50.0).then_some(0.0);
        let e = height_above_view_centre(0.0, 0.0, 100.0, 0.0, -45.0, &hole).unwrap_err();
        assert!(matches!(e, HeightError::NoData { what: "view centre", .. }), "{e}");
        let e = height_above_view_centre(0.0, 0.0, 100.0, 0.0, -45.0, &|_, _| None).unwrap_err();
        assert!(e.to_string().contains("camera position"), "{e}");
        // Ground rising 1.5 m per metre toward a 45° view (capped at 900 m): the iteration
        // alternates between 100 m and 850 m above ground.
        let e = height_above_view_centre(0.0, 0.0, 1000.0, 0.0, -45.0, &|_, n| Some((1.5 * n).min(900.0))).unwrap_err();
        assert!(matches!(e, HeightError::NotConverged { iterations: HEIGHT_FIX_MAX_ITERATIONS, .. }), "{e}");
        let e = height_above_view_centre(0.0, 0.0, 10.0, 0.0, -90.0, &|_, _| Some(20.0)).unwrap_err();
        assert!(matches!(e, HeightError::BelowGround { .. }), "{e}");
    }
}
