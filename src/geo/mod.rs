//! Geodata: region files, rasters (ortho, DSM), UTM/WGS84, the camera model, the search area,
//! its rotation by yaw and its tiling, the query metadata and the evaluation prior.

pub mod camera;
pub mod error;
pub mod raster;
pub mod utm;

pub use error::{GeoError, GeoResult};
pub mod prior;
pub mod query;
pub mod region;
pub mod search;
