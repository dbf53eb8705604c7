//! Camera pose from 2D–3D correspondences (CD-RAPS part 1): DSM lifting, P3P inside the
//! seeded LO-RANSAC, the physically constrained SE(3) refinement with roll and pitch priors,
//! and the positional uncertainty.

pub mod dsm;
pub mod p3p;
pub mod pnp;
pub mod refine;
pub mod se3;

use nalgebra::{Matrix3, Vector3};

pub use dsm::{lift_matches, Correspondence, ElevationModel, Lifted, SyntheticDsm};
pub use refine::Priors;
pub use se3::{Attitude, CameraPose};

use crate::geo::camera::Intrinsics;
use crate::geometry::ransac::{ransac, RansacError, RansacParams};

/// PnP RANSAC threshold, pixels (authors: `solvePnPRansac(..., reprojectionError=8.0)`).
pub const PNP_THRESHOLD_PX: f64 = 8.0;
/// PnP RANSAC iterations (authors: `iterationsCount=1000`).
pub const PNP_ITERATIONS: usize = 1000;
/// PnP RANSAC confidence (authors: `confidence=0.999`).
pub const PNP_CONFIDENCE: f64 = 0.999;
/// Fewest PnP inliers of a valid candidate (authors: `len(inliers) < 5` fails).
pub const MIN_INLIERS: usize = 5;
/// Fewest correspondences PnP is attempted on (authors: `len(pose_3d) < 4` fails).
pub const MIN_CORRESPONDENCES: usize = 4;
/// λ_roll (paper table; authors multiply the residual by 1000).
pub const LAMBDA_ROLL: f64 = 1000.0;
/// λ_pitch per degree (paper table; authors multiply the pitch residual in degrees by 15).
pub const LAMBDA_PITCH: f64 = 15.0;
/// LM iteration cap of the refinement; a well-posed problem converges in well under 20.
pub const REFINE_MAX_ITERATIONS: usize = 100;
/// Reciprocal condition number of the Jacobi-scaled `JᵀJ` (see [`scaled_rcond`]) below which
/// the Hessian counts as singular: at 1e-14 the smallest direction is lost in f64 round-off.
pub const HESSIAN_RCOND_MIN: f64 = 1e-14;

/// Reciprocal condition number `λ_min / λ_max` of `D·H·D` with `D = diag(H)^(-1/2)`, in [0, 1].
///
/// `H = JᵀJ` mixes translation (per metre) and rotation (per radian) columns, so its raw
/// condition number changes with the units and the scene's scale; the scaled form does not
/// (it is the condition number of the parameters' correlation). 0 when a diagonal entry is not
/// positive or anything is non-finite.
pub fn scaled_rcond(h: &nalgebra::SMatrix<f64, 6, 6>) -> f64 {
    let d = h.diagonal();
    if !d.iter().all(|&v| v.is_finite() && v > 0.0) {
        return 0.0;
    }
    let s = d.map(|v| 1.0 / v.sqrt());
    let scaled = nalgebra::SMatrix::<f64, 6, 6>::from_fn(|i, j| h[(i, j)] * s[i] * s[j]);
    let eig = scaled.symmetric_eigenvalues();
    let (lo, hi) = (eig.min(), eig.max());
    let r = if hi > 0.0 { lo / hi } else { 0.0 };
    if r.is_finite() {
        r.max(0.0)
    } else {
        0.0
    }
}

/// Settings of [`estimate_pose`]. Defaults: the paper's table and the authors' code.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PoseParams {
    /// RANSAC inlier threshold on the reprojection error, pixels.
    pub ransac_threshold_px: f64,
    /// RANSAC iteration cap.
    pub ransac_iterations: usize,
    /// RANSAC confidence in (0, 1).
    pub ransac_confidence: f64,
    /// Seed of the RANSAC sampler.
    pub seed: u64,
    /// Fewest inliers for a valid pose (hard gate).
    pub min_inliers: usize,
    /// Run the physically constrained refinement (CD-RAPS part 1). Off: the RANSAC pose
    /// refit on its inliers by plain reprojection least squares (the ablation baseline).
    pub constrained_refinement: bool,
    /// λ_roll of the roll residual.
    pub lambda_roll: f64,
    /// λ_pitch of the pitch residual (per degree).
    pub lambda_pitch: f64,
    /// Iteration cap of the refinement (hard gate: hitting it is "no convergence").
    pub max_iterations: usize,
}

impl Default for PoseParams {
    fn default() -> Self {
        Self {
            ransac_threshold_px: PNP_THRESHOLD_PX,
            ransac_iterations: PNP_ITERATIONS,
            ransac_confidence: PNP_CONFIDENCE,
            seed: 0,
            min_inliers: MIN_INLIERS,
            constrained_refinement: true,
            lambda_roll: LAMBDA_ROLL,
            lambda_pitch: LAMBDA_PITCH,
            max_iterations: REFINE_MAX_ITERATIONS,
        }
    }
}

/// The hard gate a candidate failed, with the values that explain it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PoseError {
    /// Too few correspondences to attempt PnP.
    #[error("PnP needs at least {needed} correspondences, found {found}")]
    TooFewCorrespondences {
        /// Required.
        needed: usize,
        /// Given.
        found: usize,
    },
    /// A correspondence has a NaN or infinite coordinate.
    #[error("correspondence {index} has a non-finite coordinate (query {query:?}, world {world:?})")]
    NonFinite {
        /// Index of the correspondence.
        index: usize,
        /// Its query pixel.
        query: [f64; 2],
        /// Its world point.
        world: [f64; 3],
    },
    /// Intrinsics unusable (non-positive or non-finite focal length or principal point).
    #[error("intrinsics field {field} = {value} is invalid (need finite, focal lengths > 0)")]
    InvalidIntrinsics {
        /// Field name.
        field: &'static str,
        /// Value found.
        value: f64,
    },
    /// The world points are collinear or coincide, or all query pixels coincide.
    #[error("degenerate correspondences: {what}")]
    Degenerate {
        /// What is degenerate.
        what: &'static str,
    },
    /// RANSAC found no pose.
    #[error("PnP RANSAC failed: {0}")]
    Ransac(#[from] RansacError),
    /// Gate: fewer inliers than required.
    #[error("gate: {found} PnP inliers, need at least {needed}")]
    TooFewInliers {
        /// Required.
        needed: usize,
        /// Found.
        found: usize,
    },
    /// Gate: the refinement did not converge.
    #[error("gate: refinement did not converge in {iterations} iterations (cost {cost})")]
    NotConverged {
        /// Iterations run.
        iterations: usize,
        /// Cost at the end.
        cost: f64,
    },
    /// Gate: the Hessian `JᵀJ` has non-finite entries.
    #[error("gate: the Hessian JᵀJ is not finite")]
    NonFiniteHessian,
    /// Gate: the Hessian is singular (uncertainty unbounded). Seen on the simulated scenes when
    /// the refinement of a wrong tile's matches drifts the camera off towards infinity (10⁷ km
    /// in one case), where the rotation columns grow with the distance and become parallel.
    #[error("gate: the Hessian JᵀJ is singular (scaled reciprocal condition {rcond:e}, need >= {min:e}): the pose is unobservable or the refinement diverged")]
    SingularHessian {
        /// Reciprocal condition number of the Jacobi-scaled Hessian ([`scaled_rcond`]).
        rcond: f64,
        /// Threshold.
        min: f64,
    },
}

/// A refined camera pose and the reliability cues CD-RAPS scores.
#[derive(Clone, Debug)]
pub struct PoseEstimate {
    /// World → camera pose with world points expressed relative to `origin`.
    pub pose: CameraPose,
    /// Local origin subtracted from the world points before least squares, `[E, N, h]` m.
    pub origin: [f64; 3],
    /// Camera centre in the world frame, `[E, N, h]` (metres, UTM).
    pub centre: [f64; 3],
    /// Camera attitude (degrees).
    pub attitude: Attitude,
    /// PnP inlier flag per correspondence.
    pub inliers: Vec<bool>,
    /// N_in: number of PnP inliers.
    pub num_inliers: usize,
    /// E_err: mean reprojection error over the inliers after refinement, pixels (authors:
    /// mean of the residual norms).
    pub reprojection_error_px: f64,
    /// U_unc = √tr Σ_C, metres: the camera centre's standard deviation from
    /// `σ̂²(JᵀJ)⁻¹` with `σ̂² = E/(m − 6)` over all m residuals.
    pub uncertainty_m: f64,
    /// Σ_C, covariance of the camera centre (m², world axes E, N, up).
    pub centre_covariance: [[f64; 3]; 3],
    /// Median elevation of the inliers' world points, metres (the ground the camera sees).
    pub inlier_ground_elevation_m: f64,
    /// Final value of the objective E.
    pub cost: f64,
    /// Refinement iterations.
    pub iterations: usize,
}

fn check_intrinsics(k: &Intrinsics) -> Result<(), PoseError> {
    for (field, value, positive) in [("fx", k.fx, true), ("fy", k.fy, true), ("cx", k.cx, false), ("cy", k.cy, false)] {
        if !value.is_finite() || (positive && value <= 0.0) {
            return Err(PoseError::InvalidIntrinsics { field, value });
        }
    }
    Ok(())
}

/// Camera pose from 2D–3D correspondences: P3P in LO-RANSAC, refit on the inliers, the
/// constrained refinement (roll prior, and the pitch prior where `pitch_prior_deg` is given,
/// degrees, −90 = nadir), the uncertainty and the hard gates.
///
/// `corr` holds query pixels (in `k`'s image frame) and world points `[E, N, h]` (metres). A
/// local origin (their mean) is subtracted before any least squares.
pub fn estimate_pose(corr: &[Correspondence], k: &Intrinsics, pitch_prior_deg: Option<f64>, params: &PoseParams) -> Result<PoseEstimate, PoseError> {
    check_intrinsics(k)?;
    if corr.len() < MIN_CORRESPONDENCES {
        return Err(PoseError::TooFewCorrespondences { needed: MIN_CORRESPONDENCES, found: corr.len() });
    }
    for (index, c) in corr.iter().enumerate() {
        if !(c.query.iter().all(|v| v.is_finite()) && c.world.iter().all(|v| v.is_finite())) {
            return Err(PoseError::NonFinite { index, query: c.query, world: c.world });
        }
    }
    let n = corr.len() as f64;
    let mut o = Vector3::zeros();
    for c in corr {
        o += Vector3::from(c.world);
    }
    o /= n;
    let local: Vec<Correspondence> =
        corr.iter().map(|c| Correspondence { query: c.query, world: [c.world[0] - o.x, c.world[1] - o.y, c.world[2] - o.z] }).collect();
    // Whole-set degeneracy: collinear world points, or all query pixels at one place.
    let mut sw = Matrix3::zeros();
    let (mut qx, mut qy) = (0.0, 0.0);
    for c in &local {
        let w = Vector3::from(c.world);
        sw += w * w.transpose();
        qx += c.query[0];
        qy += c.query[1];
    }
    let (qx, qy) = (qx / n, qy / n);
    let qspread: f64 = local.iter().map(|c| (c.query[0] - qx).powi(2) + (c.query[1] - qy).powi(2)).sum();
    if qspread / n < 1e-12 {
        return Err(PoseError::Degenerate { what: "all query pixels coincide" });
    }
    // Rank of the world scatter: with the two largest eigenvalues the points span a plane;
    // a tiny middle eigenvalue means a line.
    let e = sw.symmetric_eigenvalues();
    let mut ev = [e[0], e[1], e[2]];
    ev.sort_by(|a, b| b.total_cmp(a));
    if ev[0] <= 0.0 || ev[1] / ev[0] < 1e-12 {
        return Err(PoseError::Degenerate { what: "world points are collinear or coincide" });
    }

    let est = pnp::PnpEstimator::new(&local, k);
    let rp = RansacParams {
        threshold: params.ransac_threshold_px,
        max_iterations: params.ransac_iterations,
        confidence: params.ransac_confidence,
        seed: params.seed,
        local_optimisation: true,
        sprt: true,
        min_inliers: pnp::P3P_SAMPLE + 1,
    };
    let res = ransac(&est, &rp)?;
    if res.num_inliers < params.min_inliers {
        return Err(PoseError::TooFewInliers { needed: params.min_inliers, found: res.num_inliers });
    }
    let inl: Vec<Correspondence> = local.iter().zip(&res.inliers).filter(|(_, &b)| b).map(|(c, _)| *c).collect();
    let priors = if params.constrained_refinement {
        Priors { lambda_roll: params.lambda_roll, lambda_pitch: params.lambda_pitch, pitch_prior_deg }
    } else {
        Priors::none()
    };
    let lm = refine::levenberg_marquardt(&inl, k, &res.model, &priors, params.max_iterations);
    if !lm.converged || !lm.cost.is_finite() {
        return Err(PoseError::NotConverged { iterations: lm.iterations, cost: lm.cost });
    }
    if !lm.jtj.iter().all(|v| v.is_finite()) {
        return Err(PoseError::NonFiniteHessian);
    }
    let rcond = scaled_rcond(&lm.jtj);
    if !(rcond >= HESSIAN_RCOND_MIN) {
        return Err(PoseError::SingularHessian { rcond, min: HESSIAN_RCOND_MIN });
    }
    let Some(hinv) = lm.jtj.cholesky().map(|c| c.inverse()) else {
        return Err(PoseError::SingularHessian { rcond, min: HESSIAN_RCOND_MIN });
    };
    // σ̂² over all residuals (authors: 2·cost/(m − 6), scipy's cost being half the sum).
    let dof = lm.num_residuals.saturating_sub(6);
    let sigma2 = if dof > 0 { lm.cost / dof as f64 } else { 1.0 };
    // Under T ← exp(ξ^)·T the centre moves by dC = −Rᵀ dρ (the rotation part leaves it in
    // place), so Σ_C = Rᵀ Σ_ρρ R.
    let s_rho = hinv.fixed_view::<3, 3>(0, 0).into_owned() * sigma2;
    let rt = lm.pose.r.transpose();
    let s_c = rt * s_rho * rt.transpose();
    let uncertainty_m = s_c.trace().max(0.0).sqrt();
    let mut err = 0.0;
    for c in &inl {
        err += pnp::reprojection_sq(&lm.pose, k, c).sqrt();
    }
    let reprojection_error_px = err / inl.len() as f64;
    let mut zs: Vec<f64> = inl.iter().map(|c| c.world[2]).collect();
    zs.sort_by(f64::total_cmp);
    let inlier_ground_elevation_m = zs[zs.len() / 2] + o.z;
    let c = lm.pose.centre() + o;
    let cov = [[s_c[(0, 0)], s_c[(0, 1)], s_c[(0, 2)]], [s_c[(1, 0)], s_c[(1, 1)], s_c[(1, 2)]], [s_c[(2, 0)], s_c[(2, 1)], s_c[(2, 2)]]];
    Ok(PoseEstimate {
        pose: lm.pose,
        origin: [o.x, o.y, o.z],
        centre: [c.x, c.y, c.z],
        attitude: lm.pose.attitude(),
        inliers: res.inliers,
        num_inliers: res.num_inliers,
        reprojection_error_px,
        uncertainty_m,
        centre_covariance: cov,
        inlier_ground_elevation_m,
        cost: lm.cost,
        iterations: lm.iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::SMatrix;

    /// An 8 × 6 Jacobian with entries uniform in [−0.5, 0.5).
    fn jacobian(seed: u64) -> SMatrix<f64, 8, 6> {
        let mut r = crate::util::rng::Rng::new(seed);
        SMatrix::<f64, 8, 6>::from_fn(|_, _| r.uniform(-0.5, 0.5))
    }

    fn spd(seed: u64) -> SMatrix<f64, 6, 6> {
        let a = jacobian(seed);
        a.transpose() * a
    }

    #[test]
    fn scaled_rcond_ignores_units() {
        let h = spd(3);
        // Translation in millimetres instead of metres: its columns and rows scale by 1e-3.
        let d = SMatrix::<f64, 6, 6>::from_diagonal(&nalgebra::SVector::<f64, 6>::from([1.0, 1.0, 1.0, 1e-3, 1e-3, 1e-3]));
        let hmm = d * h * d;
        let (a, b) = (scaled_rcond(&h), scaled_rcond(&hmm));
        assert!(a > 1e-6 && (a - b).abs() <= 1e-9 * a, "{a} vs {b}");
        // The raw condition number does change, by about the square of the unit factor.
        let raw = |m: &SMatrix<f64, 6, 6>| {
            let e = m.symmetric_eigenvalues();
            e.min() / e.max()
        };
        assert!(raw(&hmm) < 1e-3 * raw(&h));
    }

    #[test]
    fn scaled_rcond_flags_rank_deficiency() {
        // Two identical parameter columns: the fifth direction is unobservable.
        let mut a = jacobian(17);
        let c = a.column(0).into_owned();
        a.set_column(5, &c);
        assert!(scaled_rcond(&(a.transpose() * a)) < HESSIAN_RCOND_MIN);
        let mut z = spd(5);
        z[(2, 2)] = 0.0;
        assert_eq!(scaled_rcond(&z), 0.0);
        z[(2, 2)] = f64::NAN;
        assert_eq!(scaled_rcond(&z), 0.0);
    }
}
