//! Small shared utilities.

pub mod fs;
pub mod lock;
pub mod rng;
pub mod time;
