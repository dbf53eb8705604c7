//! C-SATSF part 3b: global rotation and scale consistency about the centroids (paper eqs.
//! 10–11).
//!
//! With `v_q = p_q − p̄_q`, `v_db = p_db − p̄_db`, the relative rotation
//! `φ = ang(v_db) − ang(v_q)` must lie within ε_ang of its median and the scale
//! `‖v_db‖ / ‖v_q‖` within ε_scale of the median scale (relative).

use crate::matching::Match;

/// ε_ang, degrees (paper table: 20°; the authors' call passes 20).
pub const EPS_ANG_DEG: f64 = 20.0;
/// ε_scale, relative (paper table: 0.3).
pub const EPS_SCALE: f64 = 0.3;
/// The angle test applies only to query points farther than this from the centroid, pixels
/// (authors: the direction of a short vector is noise).
pub const ANGLE_MIN_RADIUS_PX: f64 = 10.0;
/// The stage runs only on more than this many matches (authors: `> 8`).
pub const CONSISTENCY_MIN_MATCHES: usize = 8;
/// Fewer points than this are returned unchanged (authors: `n < 4`).
pub const CONSISTENCY_MIN_POINTS: usize = 4;
/// Added to both vector lengths before the ratio (authors), so a point at a centroid does not
/// divide by zero.
const LEN_EPS: f64 = 1e-6;

/// Settings of [`consistency_check`].
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ConsistencyParams {
    /// Run the stage.
    pub enabled: bool,
    /// ε_ang, degrees.
    pub eps_ang_deg: f64,
    /// ε_scale.
    pub eps_scale: f64,
    /// Radius of the angle test, query pixels.
    pub angle_min_radius_px: f64,
    /// Skip the stage on this many matches or fewer.
    pub min_matches: usize,
}

impl Default for ConsistencyParams {
    fn default() -> Self {
        Self { enabled: true, eps_ang_deg: EPS_ANG_DEG, eps_scale: EPS_SCALE, angle_min_radius_px: ANGLE_MIN_RADIUS_PX, min_matches: CONSISTENCY_MIN_MATCHES }
    }
}

fn wrap(a: f64) -> f64 {
    use std::f64::consts::PI;
    (a + PI).rem_euclid(2.0 * PI) - PI
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Keep flags of the consistency test (no gate).
pub fn consistency_keep(matches: &[Match], p: &ConsistencyParams) -> Vec<bool> {
    let n = matches.len();
    if n < CONSISTENCY_MIN_POINTS {
        return vec![true; n];
    }
    let mean = |f: &dyn Fn(&Match) -> f64| matches.iter().map(f).sum::<f64>() / n as f64;
    let (qx, qy) = (mean(&|m| m.query[0] as f64), mean(&|m| m.query[1] as f64));
    let (mx, my) = (mean(&|m| m.map[0] as f64), mean(&|m| m.map[1] as f64));
    let mut ratio = Vec::with_capacity(n);
    let mut dphi = Vec::with_capacity(n);
    let mut rq = Vec::with_capacity(n);
    for m in matches {
        let (ux, uy) = (m.query[0] as f64 - qx, m.query[1] as f64 - qy);
        let (vx, vy) = (m.map[0] as f64 - mx, m.map[1] as f64 - my);
        let lq = ux.hypot(uy) + LEN_EPS;
        let lm = vx.hypot(vy) + LEN_EPS;
        ratio.push(lm / lq);
        dphi.push(wrap(vy.atan2(vx) - uy.atan2(ux)));
        rq.push(lq);
    }
    let s = median(ratio.clone());
    // A plain (not circular) median of the wrapped differences, as the authors take it.
    let phi0 = median(dphi.clone());
    let lim = p.eps_ang_deg.to_radians();
    (0..n)
        .map(|i| {
            let scale_ok = ratio[i] >= s * (1.0 - p.eps_scale) && ratio[i] <= s * (1.0 + p.eps_scale);
            let ang_ok = rq[i] <= p.angle_min_radius_px || wrap(dphi[i] - phi0).abs() < lim;
            scale_ok && ang_ok
        })
        .collect()
}

/// Rotation and scale consistency with its gate (more than `min_matches` matches).
pub fn consistency_check(matches: &[Match], p: &ConsistencyParams) -> Vec<Match> {
    if !p.enabled || matches.len() <= p.min_matches {
        return matches.to_vec();
    }
    let keep = consistency_keep(matches, p);
    matches.iter().zip(&keep).filter(|(_, &k)| k).map(|(m, _)| *m).collect()
}
