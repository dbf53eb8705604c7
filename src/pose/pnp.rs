//! PnP inside the seeded LO-RANSAC: P3P hypotheses, reprojection residuals in pixels with a
//! cheirality test, Gauss–Newton refits on the inliers.

use nalgebra::Vector3;

use super::dsm::Correspondence;
use super::p3p::p3p;
use super::refine::{levenberg_marquardt, Priors};
use super::se3::CameraPose;
use crate::geo::camera::Intrinsics;
use crate::geometry::ransac::Estimator;

/// Minimal sample of P3P.
pub const P3P_SAMPLE: usize = 3;
/// Twice the triangle area (m², local frame) below which three world points count as collinear
/// for a P3P sample; DSM points a metre apart are well above it.
pub const WORLD_COLLINEAR_EPS: f64 = 1e-6;
/// Cosine above which two bearings of a sample count as the same ray (about 0.03°).
pub const BEARING_SAME_COS: f64 = 1.0 - 1e-7;
/// Gauss–Newton iterations of a RANSAC refit (the full refinement runs afterwards).
pub const REFIT_ITERATIONS: usize = 8;

/// The PnP estimator over correspondences with world points already in a local frame.
pub struct PnpEstimator<'a> {
    /// Correspondences, world points minus the local origin.
    pub corr: &'a [Correspondence],
    /// Camera intrinsics (pixels).
    pub k: &'a Intrinsics,
    /// Unit bearings of the query pixels (camera frame).
    pub bearings: Vec<Vector3<f64>>,
}

impl<'a> PnpEstimator<'a> {
    /// Estimator over local-frame correspondences.
    pub fn new(corr: &'a [Correspondence], k: &'a Intrinsics) -> Self {
        let bearings = corr.iter().map(|c| Vector3::new((c.query[0] - k.cx) / k.fx, (c.query[1] - k.cy) / k.fy, 1.0).normalize()).collect();
        Self { corr, k, bearings }
    }
}

/// Squared reprojection error (pixels²) of a local world point, infinite behind the camera.
pub fn reprojection_sq(pose: &CameraPose, k: &Intrinsics, c: &Correspondence) -> f64 {
    let x = pose.transform(&Vector3::new(c.world[0], c.world[1], c.world[2]));
    if x.z <= 0.0 {
        return f64::INFINITY;
    }
    let u = k.fx * x.x / x.z + k.cx;
    let v = k.fy * x.y / x.z + k.cy;
    let r = (u - c.query[0]).powi(2) + (v - c.query[1]).powi(2);
    if r.is_finite() {
        r
    } else {
        f64::INFINITY
    }
}

impl Estimator for PnpEstimator<'_> {
    type Model = CameraPose;

    fn sample_size(&self) -> usize {
        P3P_SAMPLE
    }

    fn num_data(&self) -> usize {
        self.corr.len()
    }

    fn model_cost(&self) -> f64 {
        // Companion-matrix eigenvalues and up to four 3×3 SVDs.
        400.0
    }

    fn random_consistency(&self, threshold: f64) -> f64 {
        // Threshold disc over the image area.
        let area = (self.k.width as f64 * self.k.height as f64).max(1.0);
        (std::f64::consts::PI * threshold * threshold / area).min(crate::geometry::ransac::SPRT_DELTA0)
    }

    fn models_per_sample(&self) -> f64 {
        // P3P gives two real solutions on average.
        2.0
    }

    fn sample_is_degenerate(&self, s: &[usize]) -> bool {
        let w = |i: usize| Vector3::from(self.corr[s[i]].world);
        let area2 = (w(1) - w(0)).cross(&(w(2) - w(0))).norm();
        if area2 < WORLD_COLLINEAR_EPS {
            return true;
        }
        let b = |i: usize| &self.bearings[s[i]];
        b(0).dot(b(1)) > BEARING_SAME_COS || b(0).dot(b(2)) > BEARING_SAME_COS || b(1).dot(b(2)) > BEARING_SAME_COS
    }

    fn fit_minimal(&self, s: &[usize], out: &mut Vec<CameraPose>) {
        let b = [self.bearings[s[0]], self.bearings[s[1]], self.bearings[s[2]]];
        let w = [Vector3::from(self.corr[s[0]].world), Vector3::from(self.corr[s[1]].world), Vector3::from(self.corr[s[2]].world)];
        p3p(&b, &w, out);
    }

    fn fit_nonminimal(&self, data: &[usize], init: &CameraPose) -> Option<CameraPose> {
        let sub: Vec<Correspondence> = data.iter().map(|&i| self.corr[i]).collect();
        let out = levenberg_marquardt(&sub, self.k, init, &Priors::none(), REFIT_ITERATIONS);
        out.cost.is_finite().then_some(out.pose)
    }

    fn residual_sq(&self, pose: &CameraPose, i: usize) -> f64 {
        reprojection_sq(pose, self.k, &self.corr[i])
    }
}
