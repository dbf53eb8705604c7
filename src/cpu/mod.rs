//! Plain-Rust references of every WGSL kernel: the oracle of the parity tests, and readable
//! statements of what each kernel computes.

pub mod attention;
pub mod cast;
pub mod cholesky;
pub mod conv;
pub mod correlation;
pub mod elementwise;
pub mod fft;
pub mod grid_sample;
pub mod im2col;
pub mod kde;
pub mod matmul;
pub mod norm;
pub mod pool;
pub mod resample;
pub mod roma_coarse;
pub mod roma_post;
pub mod roma_refine;
pub mod softmax;
pub mod structural;
pub mod swiglu;
pub mod template;
pub mod template_fft;
pub mod texture;
pub mod transpose;
pub mod warp;
