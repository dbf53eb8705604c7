//! GPU-vs-CPU parity of every kernel family on fresh random inputs (outputs poisoned first,
//! shapes that are not multiples of the tile sizes). Runs on lavapipe in CI.

#[path = "../common/mod.rs"]
mod common;

mod attention;
mod cast;
mod correlation;
mod elementwise;
mod fft;
mod im2col;
mod matmul;
mod norm;
mod pool;
mod resample;
mod roma_cholesky;
mod roma_coarse;
mod roma_conv;
mod roma_grid_sample;
mod roma_kde;
mod roma_post;
mod roma_refine;
mod softmax;
mod structural;
mod swiglu;
mod template;
mod template_fft;
mod texture;
mod transpose;
mod warp;
