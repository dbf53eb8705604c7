//! Robust two-view and 2D–3D geometry shared by C-SATSF and the pose stage: a seeded
//! RANSAC framework with local optimisation and MSAC scoring ([`ransac`](mod@ransac)) and the
//! normalised-DLT homography estimator built on it ([`homography`]).

pub mod homography;
pub mod ransac;
pub mod synthetic;

pub use homography::{estimate_homography, estimate_homography_points, Homography, HomographyError, HomographyFit, HomographyParams};
pub use ransac::{ransac, Estimator, RansacError, RansacParams, RansacResult};
