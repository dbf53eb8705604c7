//! GPU-vs-CPU parity of every kernel family on fresh random inputs (outputs poisoned first,
//! shapes that are not multiples of the tile sizes). Runs on lavapipe in CI.

#[path = "../common/mod.rs"]
mod common;

mod elementwise;
mod resample;
mod pool;
mod texture;
mod matmul;
mod warp;
mod norm;
mod softmax;
mod attention;
mod im2col;
mod swiglu;
mod template;
mod fft;
mod template_fft;
mod structural;
mod correlation;
mod roma_conv;
mod roma_grid_sample;
mod roma_cholesky;
mod roma_refine;
mod transpose;
mod roma_coarse;
mod roma_kde;
mod roma_post;
mod cast;
