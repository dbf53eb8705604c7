//! Small shared utilities.

pub mod fs;
pub mod rng;
pub mod time;
