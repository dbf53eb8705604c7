//! Geodata: region files, rasters (ortho, DSM), UTM/WGS84, the camera model, the search area,
//! its rotation by yaw and its tiling, the query metadata and the evaluation prior.

pub mod camera;
pub mod crs;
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
    /// Easting in the map's metric frame, metres: the UTM easting for a WGS84 / UTM map
    /// ([`crs::MapCrs`] says what it is for other CRSs).
    pub e: f64,
    /// Northing in the map's metric frame, metres (UTM northing for a WGS84 / UTM map).
    pub n: f64,
    /// WGS84 latitude, degrees.
    pub lat: f64,
    /// WGS84 longitude, degrees.
    pub lon: f64,
    /// Altitude (camera centre height, metres; DSM datum).
    pub alt: f64,
    /// The position in the map's own CRS (grid coordinates and EPSG code); absent in records
    /// written before maps in other CRSs were read.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub map: Option<crs::MapPoint>,
}
