//! GPU runtime: device and adapter choice, counted buffers, tensors, the pipeline cache, and one
//! Rust wrapper per kernel family in `shaders/` (each with its CPU reference in [`crate::cpu`]).

mod context;
mod error;
mod memory;
mod pipeline;
pub mod shaders;
mod tensor;
pub(crate) mod encode;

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
pub mod conv;
pub mod grid_sample;
pub mod cholesky;
pub mod roma_refine;
pub mod concat;
pub mod transpose;
pub mod roma_coarse;
pub mod kde;
pub mod roma_post;
pub mod cast;
pub mod selfcheck;

pub use context::{AdapterSummary, Batch, GpuContext, GpuOptions, KernelVariant, ADAPTER_ENV};
pub use error::{GpuError, GpuResult};
pub use memory::{AllocCounter, TrackedBuffer};
pub use pipeline::{Kernel, PipelineCache};
pub use tensor::{DType, Tensor};

/// Workgroups needed to cover `n` items with `per_group` items each.
pub fn groups_for(n: usize, per_group: usize) -> u32 {
    n.div_ceil(per_group.max(1)) as u32
}

/// `n` workgroups along one dimension (one per row or plane), saturated at `u32::MAX`: an
/// oversized dimension then fails the device's dispatch limit instead of wrapping around.
pub fn groups_exact(n: usize) -> u32 {
    u32::try_from(n).unwrap_or(u32::MAX)
}

/// Splits a 1-D workgroup count over x and y so neither exceeds `max_per_dim` (65535 on most
/// adapters); kernels recover the flat index as `gid.x + gid.y * num_workgroups.x * wg_size`.
pub fn groups_2d(total: u32, max_per_dim: u32) -> [u32; 3] {
    if total <= max_per_dim {
        [total, 1, 1]
    } else {
        let y = total.div_ceil(max_per_dim);
        [total.div_ceil(y), y, 1]
    }
}
