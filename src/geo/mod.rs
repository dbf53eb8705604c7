//! Geodata: region files, rasters (ortho, DSM), UTM/WGS84, the camera model, the search area,
//! its rotation by yaw and its tiling, the query metadata and the evaluation prior.

pub mod camera;
pub mod error;
pub mod frame_tags;
pub mod height;
pub mod raster;
pub mod utm;

pub use error::{GeoError, GeoResult};
pub mod prior;
pub mod query;
pub mod region;
pub mod search;
pub mod telemetry;
pub mod tiff_write;

/// A geographic position of the camera.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GeoPoint {
    /// UTM easting, metres.
    pub e: f64,
    /// UTM northing, metres.
    pub n: f64,
    /// WGS84 latitude, degrees.
    pub lat: f64,
    /// WGS84 longitude, degrees.
    pub lon: f64,
    /// Altitude (camera centre height, metres; DSM datum).
    pub alt: f64,
}
