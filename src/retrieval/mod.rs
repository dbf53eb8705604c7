//! Retrieval: candidate tiles over the rotated search area, by the paper's DINOv2 + GeM
//! ([`dinov2`], with the optional precomputed [`database`]) or the weight-free structural
//! backend ([`structural`]), both giving [`Candidate`]s; and SGVA ([`sgva`]).

mod candidate;

pub mod database;
pub mod dinov2;
pub mod sgva;
pub mod structural;
pub mod synthetic;

pub use candidate::{Candidate, Heatmap, DINOV2_RETRIEVAL_SIZE};
pub use database::DatabaseUse;
