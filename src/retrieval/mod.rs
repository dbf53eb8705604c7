//! Retrieval: candidate tiles over the search area (DINOv2 + GeM, or the weight-free
//! structural backend), their ranking, and SGVA.

pub mod sgva;
pub mod structural;
pub mod synthetic;
pub mod database;
