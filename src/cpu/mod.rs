//! Plain-Rust references of every WGSL kernel: the oracle of the parity tests, and readable
//! statements of what each kernel computes.

pub mod elementwise;
pub mod structural;
pub mod correlation;
