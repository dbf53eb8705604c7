//! The physically constrained refinement of CD-RAPS: Levenberg–Marquardt on SE(3) of
//!
//! `E(ξ) = Σ ‖p_i − π(P_i, ξ)‖² + (λ_roll·(R_wc e1)ᵀn_z)² + (λ_pitch·(θ(ξ) − θ_prior))²
//!        + (λ_yaw·(ψ(ξ) − ψ_prior))² + (λ_h·(C_z(ξ) − C_z,prior))²`
//!
//! with the λs multiplying the residuals as in the authors' code (`cam_right_z * 1000`,
//! `pitch_diff * 15` with the pitch in degrees), the pose updated by the exponential map
//! `T ← exp(ξ^)·T` and analytic Jacobians. θ is the elevation of the optical axis,
//! `atan2(f_z, ‖(f_x, f_y)‖)` with `f = R_wc e3` (authors' `cost_function`), signed as
//! [`signed_pitch`] says; ψ the heading of the image's up side ([`heading`]); C_z the camera
//! centre's height. The paper has the roll and pitch terms only; the heading and height terms
//! are off unless a σ of the telemetry's heading or height is given ([`super::TelemetryPrior`]
//! sets every λ as σ_px / σ_prior, which makes E the MAP objective times σ_px²).

use nalgebra::{SMatrix, SVector, Vector3};

use super::dsm::Correspondence;
use super::se3::{heading, signed_pitch, CameraPose};
use crate::geo::camera::Intrinsics;

/// Relative decrease of the cost below which LM has converged.
pub const COST_TOL: f64 = 1e-12;
/// Step norm (metres and radians, local frame) below which LM has converged.
pub const STEP_TOL: f64 = 1e-12;
/// Rejected damping increases in one iteration before LM stops (no descent direction left:
/// a minimum to machine precision).
pub const MAX_REJECTIONS: usize = 12;
/// Initial LM damping relative to the Hessian diagonal.
pub const INITIAL_DAMPING: f64 = 1e-4;

/// The attitude and height priors of the objective, each residual multiplied by its λ.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Priors {
    /// λ_roll (pixels per unit of `(R_wc e1)ᵀn_z`, the sine of the x axis' tip; 0 disables
    /// the roll term).
    pub lambda_roll: f64,
    /// λ_pitch (pixels per degree; 0 disables the pitch term).
    pub lambda_pitch: f64,
    /// θ_prior, telemetry gimbal pitch in degrees (−90 = nadir); `None` disables the term
    /// (the authors skip it when the prior is missing).
    pub pitch_prior_deg: Option<f64>,
    /// λ_yaw (pixels per degree; 0 disables the heading term).
    pub lambda_yaw: f64,
    /// ψ_prior, telemetry heading of the image's up side, degrees clockwise from north; `None`
    /// disables the term.
    pub yaw_prior_deg: Option<f64>,
    /// λ_h (pixels per metre; 0 disables the height term).
    pub lambda_height: f64,
    /// The camera centre's height the telemetry gives, metres, in the frame of the
    /// correspondences' world points; `None` disables the term.
    pub height_prior_m: Option<f64>,
}

impl Priors {
    /// No priors: plain reprojection least squares.
    pub fn none() -> Self {
        Self { lambda_roll: 0.0, lambda_pitch: 0.0, pitch_prior_deg: None, lambda_yaw: 0.0, yaw_prior_deg: None, lambda_height: 0.0, height_prior_m: None }
    }

    /// The paper's two terms: roll and pitch with the given λs.
    pub fn roll_pitch(lambda_roll: f64, lambda_pitch: f64, pitch_prior_deg: Option<f64>) -> Self {
        Self { lambda_roll, lambda_pitch, pitch_prior_deg, ..Self::none() }
    }
}

/// Difference of two headings, degrees, wrapped to [−180, 180).
pub fn heading_difference(a_deg: f64, b_deg: f64) -> f64 {
    (a_deg - b_deg + 180.0).rem_euclid(360.0) - 180.0
}

/// Result of one LM run.
#[derive(Clone, Debug)]
pub struct LmOutcome {
    /// Final pose (local frame).
    pub pose: CameraPose,
    /// Final cost `E` (sum of squared residuals, priors included).
    pub cost: f64,
    /// Whether a tolerance was met before the iteration cap.
    pub converged: bool,
    /// Iterations run.
    pub iterations: usize,
    /// `JᵀJ` at the final pose (twist coordinates ρ then φ).
    pub jtj: SMatrix<f64, 6, 6>,
    /// Number of residuals (2 per correspondence plus the active priors).
    pub num_residuals: usize,
}

/// Roll and pitch residuals and their Jacobians with respect to φ (the ρ part is zero).
fn prior_terms(pose: &CameraPose, pr: &Priors, mut f: impl FnMut(f64, [f64; 6])) {
    let r = &pose.r;
    if pr.lambda_roll != 0.0 {
        // (R_wc e1)_z = R_cw[0,2]; d/dφ under R ← (I + [φ]×)R is (r3 × e1)ᵀ, r3 = R e3.
        let r3 = r.column(2).into_owned();
        let g = r3.cross(&Vector3::x()) * pr.lambda_roll;
        f(pr.lambda_roll * r[(0, 2)], [0.0, 0.0, 0.0, g.x, g.y, g.z]);
    }
    if let (Some(prior), true) = (pr.pitch_prior_deg, pr.lambda_pitch != 0.0) {
        if let Some((theta, grad)) = signed_pitch(r) {
            let g = grad * (pr.lambda_pitch * 180.0 / std::f64::consts::PI);
            f(pr.lambda_pitch * (theta - prior), [0.0, 0.0, 0.0, g.x, g.y, g.z]);
        }
    }
    if let (Some(prior), true) = (pr.yaw_prior_deg, pr.lambda_yaw != 0.0) {
        if let Some((psi, grad)) = heading(r) {
            let g = grad * (pr.lambda_yaw * 180.0 / std::f64::consts::PI);
            f(pr.lambda_yaw * heading_difference(psi, prior), [0.0, 0.0, 0.0, g.x, g.y, g.z]);
        }
    }
    if let (Some(prior), true) = (pr.height_prior_m, pr.lambda_height != 0.0) {
        // C = −Rᵀt; under T ← exp(ξ^)·T, dC = −Rᵀ dρ (module doc of `estimate_pose`), so
        // dC_z/dρ = −(Rᵀ)_{2,·} = −(column 2 of R)ᵀ and the rotation part does not move C.
        let c = pose.centre();
        let l = pr.lambda_height;
        f(l * (c.z - prior), [-l * r[(0, 2)], -l * r[(1, 2)], -l * r[(2, 2)], 0.0, 0.0, 0.0]);
    }
}

/// Cost, `JᵀJ` and `Jᵀr` at `pose`. Residuals `π(P_i) − p_i` (pixels); a point behind the
/// camera makes the cost infinite.
fn normal_equations(corr: &[Correspondence], k: &Intrinsics, pose: &CameraPose, pr: &Priors) -> (f64, SMatrix<f64, 6, 6>, SVector<f64, 6>, usize) {
    let mut h = SMatrix::<f64, 6, 6>::zeros();
    let mut g = SVector::<f64, 6>::zeros();
    let mut cost = 0.0;
    let mut m = 0;
    let add = |r: f64, j: [f64; 6], h: &mut SMatrix<f64, 6, 6>, g: &mut SVector<f64, 6>| {
        for a in 0..6 {
            g[a] += j[a] * r;
            for b in a..6 {
                h[(a, b)] += j[a] * j[b];
            }
        }
    };
    for c in corr {
        let x = pose.transform(&Vector3::new(c.world[0], c.world[1], c.world[2]));
        if x.z <= 0.0 || !x.z.is_finite() {
            return (f64::INFINITY, h, g, 0);
        }
        let iz = 1.0 / x.z;
        let (xn, yn) = (x.x * iz, x.y * iz);
        let ru = k.fx * xn + k.cx - c.query[0];
        let rv = k.fy * yn + k.cy - c.query[1];
        cost += ru * ru + rv * rv;
        // dπ/dX_c · [I | −[X_c]×]
        let (fx, fy) = (k.fx * iz, k.fy * iz);
        let ju = [fx, 0.0, -fx * xn, -fx * xn * x.y, fx * (x.z + xn * x.x), -fx * x.y];
        let jv = [0.0, fy, -fy * yn, -fy * (x.z + yn * x.y), fy * yn * x.x, fy * x.x];
        add(ru, ju, &mut h, &mut g);
        add(rv, jv, &mut h, &mut g);
        m += 2;
    }
    prior_terms(pose, pr, |r, j| {
        cost += r * r;
        add(r, j, &mut h, &mut g);
        m += 1;
    });
    for a in 0..6 {
        for b in 0..a {
            h[(a, b)] = h[(b, a)];
        }
    }
    (cost, h, g, m)
}

/// The cost `E` alone (pixels² plus the weighted prior residuals squared).
pub fn objective(corr: &[Correspondence], k: &Intrinsics, pose: &CameraPose, pr: &Priors) -> f64 {
    let mut cost = 0.0;
    for c in corr {
        let x = pose.transform(&Vector3::new(c.world[0], c.world[1], c.world[2]));
        if x.z <= 0.0 || !x.z.is_finite() {
            return f64::INFINITY;
        }
        let ru = k.fx * x.x / x.z + k.cx - c.query[0];
        let rv = k.fy * x.y / x.z + k.cy - c.query[1];
        cost += ru * ru + rv * rv;
    }
    prior_terms(pose, pr, |r, _| cost += r * r);
    cost
}

/// Levenberg–Marquardt from `init` over the local-frame correspondences, at most
/// `max_iterations` iterations.
pub fn levenberg_marquardt(corr: &[Correspondence], k: &Intrinsics, init: &CameraPose, pr: &Priors, max_iterations: usize) -> LmOutcome {
    let mut pose = *init;
    let (mut cost, mut h, mut g, mut m) = normal_equations(corr, k, &pose, pr);
    let mut mu = INITIAL_DAMPING;
    let mut converged = cost == 0.0;
    let mut iterations = 0;
    while !converged && iterations < max_iterations && cost.is_finite() {
        iterations += 1;
        let mut accepted = false;
        for _ in 0..MAX_REJECTIONS {
            let mut a = h;
            for d in 0..6 {
                a[(d, d)] += mu * (h[(d, d)] + 1e-12);
            }
            let Some(ch) = a.cholesky() else {
                mu *= 10.0;
                continue;
            };
            let step = ch.solve(&(-g));
            let xi = [step[0], step[1], step[2], step[3], step[4], step[5]];
            let cand = pose.left_update(&xi);
            let c_new = objective(corr, k, &cand, pr);
            if c_new.is_finite() && c_new <= cost {
                let rel = (cost - c_new) / cost.max(1e-300);
                pose = cand;
                (cost, h, g, m) = normal_equations(corr, k, &pose, pr);
                mu = (mu * 0.3).max(1e-15);
                accepted = true;
                if rel < COST_TOL || step.norm() < STEP_TOL || cost == 0.0 {
                    converged = true;
                }
                break;
            }
            mu *= 10.0;
        }
        if !accepted {
            // No damping gives a decrease: the cost is at its minimum to machine precision.
            converged = true;
        }
    }
    LmOutcome { pose, cost, converged, iterations, jtj: h, num_residuals: m }
}
