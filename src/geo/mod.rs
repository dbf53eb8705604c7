//! Geodata: region files, rasters (ortho, DSM), UTM/WGS84, the camera model, the search area,
//! its rotation by yaw and its tiling.

pub mod camera;
