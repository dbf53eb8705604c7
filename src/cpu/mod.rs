//! Plain-Rust references of every WGSL kernel: the oracle of the parity tests, and readable
//! statements of what each kernel computes.

pub mod elementwise;
pub mod resample;
pub mod pool;
pub mod texture;
pub mod matmul;
pub mod warp;
pub mod conv;
pub mod grid_sample;
pub mod cholesky;
