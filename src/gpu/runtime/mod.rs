//! The GPU runtime, everything that is not one kernel family: the device and adapter choice
//! ([`GpuContext`]), counted device memory ([`TrackedBuffer`]), tensors ([`Tensor`]), the
//! compiled-kernel cache ([`Kernel`], [`KernelCache`]), multi-dispatch encoding, errors, the
//! WGSL registry ([`shaders`]), the input checks the wrappers share, and workgroup-count helpers
//! (docs/architecture.md §3). The kernel wrappers are the sibling modules of `runtime` in
//! `src/gpu/`, one per shader family.

pub(crate) mod check;
mod context;
pub(crate) mod encode;
mod error;
mod kernel;
mod memory;
pub mod shaders;
mod tensor;

pub use context::{AdapterSummary, Batch, GpuContext, GpuCounts, GpuOptions, KernelTime, KernelVariant, ADAPTER_ENV};
pub use error::{GpuError, GpuResult};
pub use kernel::{Kernel, KernelCache};
pub use memory::{AllocCounter, TrackedBuffer};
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
