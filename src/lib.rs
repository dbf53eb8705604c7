//! # scc-loc
//!
//! GNSS-denied UAV localization after SCC-Loc: a thermal frame, a telemetry prior (height,
//! yaw, pitch) and a rough position prior, matched against a geo-referenced ortho-photo and its
//! DSM, give the camera's metric position, attitude and a reliability score.
//!
//! Tensor work runs as WGSL compute shaders through wgpu ([`gpu`], references in [`cpu`]);
//! Delaunay filtering, PnP and consensus run on the CPU. Conventions (pixel centres at +0.5,
//! UTM ENU metres, OpenCV camera axes, yaw clockwise from north) are in the README.

#![warn(missing_docs)]
// `!(x > t)` is how this crate rejects NaN together with out-of-range values, on purpose.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod config;
pub mod cpu;
pub mod eval;
pub mod filter;
pub mod geo;
pub mod geometry;
pub mod gpu;
pub mod imaging;
pub mod matching;
pub mod model;
pub mod pipeline;
pub mod pose;
pub mod retrieval;
pub mod select;
pub mod sim;
pub mod util;
pub mod viz;

/// The crate version (`CARGO_PKG_VERSION`), recorded in run summaries.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");

/// The git commit this build was made from (12 hex digits), when it was built in a git checkout
/// (see build.rs); `None` otherwise.
pub const GIT_COMMIT: Option<&str> = option_env!("SCCLOC_GIT_COMMIT");
