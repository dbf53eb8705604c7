//! Errors of the geodata layer: every variant names the input (file, query, key) and the value
//! that was wrong, so a user can fix the dataset without reading code.

use std::path::PathBuf;

/// Result alias of the geodata layer.
pub type GeoResult<T> = Result<T, GeoError>;

/// What can go wrong while reading regions, rasters and metadata, or placing a search area.
#[derive(Debug, thiserror::Error)]
pub enum GeoError {
    /// A file could not be opened, read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// A YAML / JSON / CSV file does not parse.
    #[error("{path}: cannot parse: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's explanation.
        message: String,
    },
    /// A required key is missing from a region file.
    #[error("{path}: missing key `{key}`{hint}")]
    MissingKey {
        /// The file.
        path: PathBuf,
        /// The full key name (with the region prefix).
        key: String,
        /// Extra explanation (may be empty).
        hint: String,
    },
    /// A value is present but unusable.
    #[error("{what}: field `{field}` expected {expected}, found {found}")]
    BadValue {
        /// The file or object holding the field.
        what: String,
        /// The field name.
        field: String,
        /// What would have been valid.
        expected: String,
        /// What was found.
        found: String,
    },
    /// The TIFF decoder or encoder failed.
    #[error("{path}: TIFF: {message}")]
    Tiff {
        /// The file.
        path: PathBuf,
        /// The decoder's explanation.
        message: String,
    },
    /// The raster is a valid TIFF but of a layout or sample type this reader does not handle.
    #[error("{path}: unsupported raster: {message}")]
    Unsupported {
        /// The file.
        path: PathBuf,
        /// What is unsupported.
        message: String,
    },
    /// Neither the region file nor the GeoTIFF tags say where the raster lies.
    #[error("{path}: no georeference: {message}")]
    NoGeoreference {
        /// The file.
        path: PathBuf,
        /// Which keys or tags were missing.
        message: String,
    },
    /// A query's telemetry or image is unusable.
    #[error("query `{query}`: field `{field}`: {message}")]
    Query {
        /// The query's `name`.
        query: String,
        /// The offending field (`pitch`, `rel_height`, `image`, ...).
        field: String,
        /// Why it is unusable.
        message: String,
    },
    /// A point or window lies outside the map.
    #[error("{what} at ({x:.2}, {y:.2}) lies outside the {width}x{height} map")]
    OutsideMap {
        /// What was placed (prior, search area, window).
        what: String,
        /// Column, map pixels.
        x: f64,
        /// Row, map pixels.
        y: f64,
        /// Map width, pixels.
        width: u32,
        /// Map height, pixels.
        height: u32,
    },
    /// The DSM gives no height where the pipeline needs one: it does not overlap the map (or
    /// the search area), or every cell there is no-data (NaN, GDAL_NODATA).
    #[error("{dsm}: the DSM has no height under {what}: {reason}")]
    NoHeight {
        /// The DSM file.
        dsm: PathBuf,
        /// Where a height was needed (the map, the search area around a prior).
        what: String,
        /// Why there is none.
        reason: String,
    },
    /// A CRS cannot serve as the map's (geographic, not in metres, unknown) or a position has no
    /// conversion in it.
    #[error("EPSG:{epsg}: {message}")]
    Crs {
        /// The EPSG code.
        epsg: u32,
        /// What is wrong, with the fix where there is one.
        message: String,
    },
    /// A GPU step (the map rotation) failed.
    #[error(transparent)]
    Gpu(#[from] crate::gpu::GpuError),
}

impl GeoError {
    /// Shorthand for [`GeoError::Io`].
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        GeoError::Io { path: path.into(), source }
    }
    /// Shorthand for [`GeoError::BadValue`].
    pub fn bad(what: impl std::fmt::Display, field: impl Into<String>, expected: impl Into<String>, found: impl std::fmt::Display) -> Self {
        GeoError::BadValue { what: what.to_string(), field: field.into(), expected: expected.into(), found: found.to_string() }
    }
    /// Shorthand for [`GeoError::Query`].
    pub fn query(query: impl Into<String>, field: impl Into<String>, message: impl Into<String>) -> Self {
        GeoError::Query { query: query.into(), field: field.into(), message: message.into() }
    }
}
