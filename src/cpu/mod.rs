//! Plain-Rust references of every WGSL kernel: the oracle of the parity tests, and readable
//! statements of what each kernel computes.

pub mod elementwise;
pub mod structural;
pub mod correlation;
pub mod resample;
pub mod pool;
pub mod texture;
pub mod matmul;
pub mod warp;
pub mod norm;
pub mod softmax;
pub mod attention;
pub mod im2col;
pub mod swiglu;
pub mod template;
pub mod fft;
pub mod template_fft;
pub mod conv;
pub mod grid_sample;
pub mod cholesky;
pub mod roma_refine;
pub mod transpose;
pub mod roma_coarse;
pub mod kde;
pub mod roma_post;
pub mod cast;
