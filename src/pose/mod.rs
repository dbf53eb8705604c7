//! Camera pose from 2D–3D correspondences (CD-RAPS part 1): DSM lifting, P3P inside the
//! seeded LO-RANSAC, the physically constrained SE(3) refinement with the telemetry as priors
//! (a MAP estimate, [`TelemetryPrior`]), and the posterior uncertainty of position, pitch and
//! heading.

pub mod dsm;
pub mod p3p;
pub mod pnp;
pub mod refine;
pub mod se3;

use nalgebra::{Matrix3, Vector3};

pub use dsm::{lift_matches, Correspondence, ElevationModel, Lifted, SyntheticDsm};
pub use refine::Priors;
pub use se3::{heading, signed_pitch, Attitude, CameraPose};

use crate::geo::camera::Intrinsics;
use crate::geometry::ransac::{ransac_from, RansacError, RansacParams};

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

// The telemetry as measurements. With Gaussian pixel noise σ_px on the matches and a
// telemetry angle measured with σ_θ, the MAP pose minimises Σ‖r_i‖²/σ_px² + (Δθ/σ_θ)²; times
// σ_px² that is Σ‖r_i‖² + ((σ_px/σ_θ)·Δθ)², the paper's objective (design notes §7: the λs
// multiply the residuals) with λ = σ_px/σ_θ. The authors' λ_pitch = 15 per degree and
// λ_roll = 1000 (on the sine (R_wc e1)ᵀn_z) therefore are the MAP weights at σ_px = 1 px for
// σ_pitch = 1/15° and σ_roll = asin(1/1000) ≈ 1/1000 rad: those are the defaults, so at the
// reference noise of 1 px the refinement is the paper's, and matches noisier than that lean
// more on the telemetry, cleaner ones less.

/// Pixel noise at which the default σs reproduce the paper's λs, pixels (the authors' residuals
/// are unweighted pixels: their objective is the MAP one in units of σ_px = 1 px).
pub const REFERENCE_PIXEL_NOISE_PX: f64 = 1.0;
/// Default σ of the telemetry pitch, degrees: `REFERENCE_PIXEL_NOISE_PX / LAMBDA_PITCH` = 1/15°.
pub const SIGMA_PITCH_DEG: f64 = REFERENCE_PIXEL_NOISE_PX / LAMBDA_PITCH;
/// Default σ of the roll, degrees: `REFERENCE_PIXEL_NOISE_PX / LAMBDA_ROLL` radians (≈ 0.0573°),
/// the residual being the sine of the x axis' tip, equal to the angle to 1e-7 here.
pub const SIGMA_ROLL_DEG: f64 = REFERENCE_PIXEL_NOISE_PX / LAMBDA_ROLL * (180.0 / std::f64::consts::PI);
/// Consistency constant of the MAD: σ = 1.4826 · median|r| for Gaussian r (1 / Φ⁻¹(3/4)).
pub const MAD_TO_SIGMA: f64 = 1.4826;
/// Smallest pixel noise the prior weights are computed with, pixels: below the sub-pixel
/// precision of any matcher (RoMa and template refinement reach about 0.1 px), it only keeps
/// the weights away from 0 on noise-free synthetic matches, where the priors would vanish.
pub const MIN_PIXEL_NOISE_PX: f64 = 0.01;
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
    /// Its prior weights follow the telemetry's σ ([`TelemetryPrior`], config `telemetry.sigma_*`).
    pub constrained_refinement: bool,
    /// Iteration cap of the refinement (hard gate: hitting it is "no convergence").
    pub max_iterations: usize,
    /// The matches' pixel noise the prior weights are set against, pixels; `None` (default):
    /// estimated per pose from the RANSAC residuals ([`pixel_noise`]). `Some(1.0)` with the
    /// default σs is the paper's fixed λs exactly.
    #[serde(default)]
    pub pixel_noise_px: Option<f64>,
    /// Score poses at the telemetry's attitude before the random P3P samples
    /// ([`attitude_starts`]): deterministic starts, so where one leads to the best pose the seed
    /// does not move it (a departure from the authors' plain RANSAC; off: theirs).
    #[serde(default = "crate::util::default_true")]
    pub attitude_starts: bool,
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
            max_iterations: REFINE_MAX_ITERATIONS,
            pixel_noise_px: None,
            attitude_starts: true,
        }
    }
}

/// Standard deviations of the telemetry, the priors of the refinement. Defaults: the paper's
/// λs at [`REFERENCE_PIXEL_NOISE_PX`] (module constants), no heading and no height prior.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PriorSigmas {
    /// σ of the roll (the camera's x axis tipping out of the horizontal), degrees.
    pub roll_deg: f64,
    /// σ of the gimbal pitch, degrees.
    pub pitch_deg: f64,
    /// σ of the heading (yaw), degrees; `None`: no heading prior (the paper).
    pub yaw_deg: Option<f64>,
    /// σ of the height above the ground as a share of that height (0.05 = ±5 % at 1σ);
    /// `None`: no height prior (the paper).
    pub height_frac: Option<f64>,
}

impl Default for PriorSigmas {
    fn default() -> Self {
        Self { roll_deg: SIGMA_ROLL_DEG, pitch_deg: SIGMA_PITCH_DEG, yaw_deg: None, height_frac: None }
    }
}

impl PriorSigmas {
    /// The first σ that is not finite and > 0, as (field name, value).
    pub fn invalid(&self) -> Option<(&'static str, f64)> {
        let ok = |v: f64| v.is_finite() && v > 0.0;
        [
            ("sigma_roll_deg", Some(self.roll_deg)),
            ("sigma_pitch_deg", Some(self.pitch_deg)),
            ("sigma_yaw_deg", self.yaw_deg),
            ("sigma_height_frac", self.height_frac),
        ]
        .into_iter()
        .find_map(|(f, v)| v.filter(|&v| !ok(v)).map(|v| (f, v)))
    }
}

/// The telemetry the refinement takes as measurements: each value with its σ.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct TelemetryPrior {
    /// Gimbal pitch, degrees (−90 = nadir); `None`: no pitch term.
    pub pitch_deg: Option<f64>,
    /// Heading of the image's up side, degrees clockwise from north; used where
    /// `sigmas.yaw_deg` is set.
    pub yaw_deg: Option<f64>,
    /// Height of the camera above the ground it sees, metres; used where `sigmas.height_frac`
    /// is set, against the median height of the inliers' world points.
    pub height_above_ground_m: Option<f64>,
    /// The σs.
    pub sigmas: PriorSigmas,
}

impl TelemetryPrior {
    /// A pitch prior alone, with the default σs (the paper's refinement).
    pub fn pitch(pitch_deg: Option<f64>) -> Self {
        Self { pitch_deg, ..Self::default() }
    }

    /// The refinement's weights for matches with pixel noise `sigma_px` (pixels): every λ is
    /// σ_px / σ_prior (module comment); `ground_m` is the height of the ground the camera sees,
    /// in the correspondences' frame.
    pub fn weights(&self, sigma_px: f64, ground_m: f64) -> Priors {
        let s = &self.sigmas;
        let height = match (self.height_above_ground_m, s.height_frac) {
            (Some(h), Some(f)) if h > 0.0 => Some((ground_m + h, sigma_px / (f * h))),
            _ => None,
        };
        let yaw = match (self.yaw_deg, s.yaw_deg) {
            (Some(y), Some(sy)) => Some((y, sigma_px / sy)),
            _ => None,
        };
        Priors {
            lambda_roll: sigma_px / s.roll_deg.to_radians(),
            lambda_pitch: sigma_px / s.pitch_deg,
            pitch_prior_deg: self.pitch_deg,
            lambda_yaw: yaw.map_or(0.0, |y| y.1),
            yaw_prior_deg: yaw.map(|y| y.0),
            lambda_height: height.map_or(0.0, |h| h.1),
            height_prior_m: height.map(|h| h.0),
        }
    }
}

/// The matches' pixel noise, pixels: [`MAD_TO_SIGMA`] times the median absolute reprojection
/// residual component (u and v apart) of `pose` over `corr`, at least [`MIN_PIXEL_NOISE_PX`].
/// Robust (the MAD ignores up to half the residuals), so outliers that passed RANSAC's
/// threshold do not inflate it. Points behind the camera are skipped.
pub fn pixel_noise(corr: &[Correspondence], k: &Intrinsics, pose: &CameraPose) -> f64 {
    let mut r: Vec<f64> = Vec::with_capacity(2 * corr.len());
    for c in corr {
        let x = pose.transform(&Vector3::from(c.world));
        if x.z > 0.0 && x.z.is_finite() {
            r.push((k.fx * x.x / x.z + k.cx - c.query[0]).abs());
            r.push((k.fy * x.y / x.z + k.cy - c.query[1]).abs());
        }
    }
    if r.is_empty() {
        return REFERENCE_PIXEL_NOISE_PX;
    }
    let mid = r.len() / 2;
    let (_, m, _) = r.select_nth_unstable_by(mid, f64::total_cmp);
    (MAD_TO_SIGMA * *m).max(MIN_PIXEL_NOISE_PX)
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
    /// A telemetry σ is not finite and > 0.
    #[error("telemetry {field} = {value} is invalid (need finite and > 0)")]
    InvalidSigma {
        /// Field name (`sigma_pitch_deg`, ...).
        field: &'static str,
        /// Value found.
        value: f64,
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
    /// U_unc = √tr Σ_C, metres: the camera centre's standard deviation from the posterior
    /// `σ̂²(JᵀJ)⁻¹` with `σ̂² = E/(m − 6)` over all m residuals, the prior terms included in
    /// both (with σ̂ = σ_px this is the Gaussian posterior of the MAP estimate).
    pub uncertainty_m: f64,
    /// Σ_C, covariance of the camera centre (m², world axes E, N, up).
    pub centre_covariance: [[f64; 3]; 3],
    /// Posterior standard deviation of the pitch, degrees (from the same covariance); `None`
    /// where the pitch has no gradient (see [`signed_pitch`]).
    pub pitch_sigma_deg: Option<f64>,
    /// Posterior standard deviation of the heading (yaw), degrees; `None` where the heading has
    /// no gradient (see [`heading`]).
    pub yaw_sigma_deg: Option<f64>,
    /// The matches' pixel noise the prior weights were set with, pixels ([`pixel_noise`] of the
    /// RANSAC pose over its inliers).
    pub pixel_noise_px: f64,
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

/// [`estimate_pose_map`] with the pitch prior alone (degrees, −90 = nadir; `None`: none) and the
/// default σs: the paper's refinement.
pub fn estimate_pose(corr: &[Correspondence], k: &Intrinsics, pitch_prior_deg: Option<f64>, params: &PoseParams) -> Result<PoseEstimate, PoseError> {
    estimate_pose_map(corr, k, &TelemetryPrior::pitch(pitch_prior_deg), params)
}

/// Camera pose from 2D–3D correspondences: P3P in LO-RANSAC, refit on the inliers, the
/// constrained refinement as a MAP estimate with the telemetry `prior` (roll level, pitch,
/// and heading and height where their σ is set), its weights σ_px/σ_prior with σ_px the
/// inliers' [`pixel_noise`] at the RANSAC pose, the posterior uncertainty and the hard gates.
///
/// `corr` holds query pixels (in `k`'s image frame) and world points `[E, N, h]` (metres). A
/// local origin (their mean) is subtracted before any least squares.
pub fn estimate_pose_map(corr: &[Correspondence], k: &Intrinsics, prior: &TelemetryPrior, params: &PoseParams) -> Result<PoseEstimate, PoseError> {
    check_intrinsics(k)?;
    if let Some((field, value)) = prior.sigmas.invalid() {
        return Err(PoseError::InvalidSigma { field, value });
    }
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
        random_samples: true,
    };
    let starts = if params.attitude_starts { attitude_starts(&est, prior) } else { Vec::new() };
    let res = ransac_from(&est, &rp, &starts)?;
    if res.num_inliers < params.min_inliers {
        return Err(PoseError::TooFewInliers { needed: params.min_inliers, found: res.num_inliers });
    }
    let inl: Vec<Correspondence> = local.iter().zip(&res.inliers).filter(|(_, &b)| b).map(|(c, _)| *c).collect();
    let mut zs: Vec<f64> = inl.iter().map(|c| c.world[2]).collect();
    zs.sort_by(f64::total_cmp);
    let ground_local = zs[zs.len() / 2];
    // The RANSAC pose is a plain least-squares refit on the inliers: its residuals are the
    // matches' own noise, untouched by the telemetry.
    let pixel_noise_px = params.pixel_noise_px.unwrap_or_else(|| pixel_noise(&inl, k, &res.model));
    let priors = if params.constrained_refinement { prior.weights(pixel_noise_px, ground_local) } else { Priors::none() };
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
    // Angles depend on φ alone: σ² = gᵀ Σ_φφ g with g the angle's gradient in φ.
    let s_phi = hinv.fixed_view::<3, 3>(3, 3).into_owned() * sigma2;
    let angle_sigma = |g: Vector3<f64>| (g.transpose() * s_phi * g)[(0, 0)].max(0.0).sqrt().to_degrees();
    let pitch_sigma_deg = signed_pitch(&lm.pose.r).map(|(_, g)| angle_sigma(g));
    let yaw_sigma_deg = heading(&lm.pose.r).map(|(_, g)| angle_sigma(g));
    let rt = lm.pose.r.transpose();
    let s_c = rt * s_rho * rt.transpose();
    let uncertainty_m = s_c.trace().max(0.0).sqrt();
    let mut err = 0.0;
    for c in &inl {
        err += pnp::reprojection_sq(&lm.pose, k, c).sqrt();
    }
    let reprojection_error_px = err / inl.len() as f64;
    let inlier_ground_elevation_m = ground_local + o.z;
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
        pitch_sigma_deg,
        yaw_sigma_deg,
        pixel_noise_px,
        inlier_ground_elevation_m,
        cost: lm.cost,
        iterations: lm.iterations,
    })
}

/// Yaw offsets of the [`attitude_starts`] around the telemetry's yaw, degrees: a compass that
/// is 20° off (the evaluation suite's poorest telemetry) still has a start within 5°.
pub const ATTITUDE_START_YAW_OFFSETS_DEG: [f64; 9] = [0.0, -5.0, 5.0, -10.0, 10.0, -15.0, 15.0, -20.0, 20.0];

/// Camera poses at the telemetry's attitude (each yaw of [`ATTITUDE_START_YAW_OFFSETS_DEG`]
/// around `prior.yaw_deg`, `prior.pitch_deg`, level roll) with the camera centre that fits
/// every correspondence best at that rotation: with `R` known, each bearing `d_i` of world
/// point `X_i` gives `d_i × R (X_i − C) = 0`, linear in `C`, solved by least squares over all
/// of them. C-SATSF leaves mostly inliers, so this is near the answer whenever the telemetry
/// is; RANSAC then scores these before its random samples. Empty without a yaw and a pitch.
pub fn attitude_starts(est: &pnp::PnpEstimator<'_>, prior: &TelemetryPrior) -> Vec<CameraPose> {
    let (Some(yaw), Some(pitch)) = (prior.yaw_deg, prior.pitch_deg) else { return Vec::new() };
    if !(yaw.is_finite() && pitch.is_finite()) {
        return Vec::new();
    }
    let mut out = Vec::new();
    for dy in ATTITUDE_START_YAW_OFFSETS_DEG {
        let r = CameraPose::rotation_from_attitude(yaw + dy, pitch, 0.0);
        let (mut a, mut b) = (Matrix3::zeros(), Vector3::zeros());
        for (c, d) in est.corr.iter().zip(&est.bearings) {
            // Rows of [d]× R: the constraint's matrix; AᵀA and Aᵀ(A X) accumulate.
            let m = se3::skew(d) * r;
            let mtm = m.transpose() * m;
            a += mtm;
            b += mtm * Vector3::from(c.world);
        }
        let Some(centre) = a.try_inverse().map(|ai| ai * b) else { continue };
        if centre.iter().all(|v| v.is_finite()) {
            out.push(CameraPose { r, t: -(r * centre) });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::SMatrix;

    #[test]
    fn attitude_starts_put_the_centre_where_the_rotation_is_right() {
        // A camera 200 m above rolling ground at yaw 30°, pitch −70°; exact correspondences.
        let k = Intrinsics { fx: 500.0, fy: 500.0, cx: 320.0, cy: 256.0, width: 640, height: 512 };
        let centre = Vector3::new(12.0, -7.0, 200.0);
        let r = CameraPose::rotation_from_attitude(30.0, -70.0, 0.0);
        let truth = CameraPose { r, t: -(r * centre) };
        let mut rng = crate::util::rng::Rng::new(9);
        let mut corr = Vec::new();
        while corr.len() < 40 {
            let w = Vector3::new(rng.uniform(-150.0, 150.0), rng.uniform(0.0, 400.0), rng.uniform(-5.0, 5.0));
            let x = truth.transform(&w);
            let (u, v) = (k.fx * x.x / x.z + k.cx, k.fy * x.y / x.z + k.cy);
            if x.z > 0.0 && (0.0..640.0).contains(&u) && (0.0..512.0).contains(&v) {
                corr.push(Correspondence { query: [u, v], world: [w.x, w.y, w.z] });
            }
        }
        let est = pnp::PnpEstimator::new(&corr, &k);
        // The telemetry's yaw 10° off: the start at offset −10° has the true rotation, and its
        // least-squares centre is the true one.
        let prior = TelemetryPrior { yaw_deg: Some(40.0), pitch_deg: Some(-70.0), ..TelemetryPrior::default() };
        let starts = attitude_starts(&est, &prior);
        assert_eq!(starts.len(), ATTITUDE_START_YAW_OFFSETS_DEG.len());
        let at = ATTITUDE_START_YAW_OFFSETS_DEG.iter().position(|&d| d == -10.0).unwrap();
        let c = starts[at].centre();
        assert!((c - centre).norm() < 1e-6, "centre {c:?} against {centre:?}");
        assert!((0..corr.len()).all(|i| pnp::reprojection_sq(&starts[at], &k, &corr[i]) < 1e-12));
        // The other yaws reproject worse.
        let worst = |p: &CameraPose| (0..corr.len()).map(|i| pnp::reprojection_sq(p, &k, &corr[i])).fold(0.0, f64::max);
        assert!(starts.iter().enumerate().filter(|(j, _)| *j != at).all(|(_, p)| worst(p) > 1.0));
        // No yaw or pitch: no start.
        assert!(attitude_starts(&est, &TelemetryPrior { yaw_deg: None, ..prior }).is_empty());
        assert!(attitude_starts(&est, &TelemetryPrior { pitch_deg: Some(f64::NAN), ..prior }).is_empty());
    }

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
