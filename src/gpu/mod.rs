//! GPU compute through wgpu, in two parts (docs/architecture.md §3):
//!
//! - the runtime, `src/gpu/runtime/`: device and adapter choice ([`GpuContext`]), counted
//!   buffers ([`TrackedBuffer`]), tensors ([`Tensor`]), the kernel cache ([`Kernel`],
//!   [`KernelCache`]), multi-dispatch encoding, errors ([`GpuError`]), the WGSL registry
//!   ([`shaders`]) and the input checks the wrappers share. Its public names are re-exported
//!   here (`crate::gpu::GpuContext`, ...);
//! - the kernel wrappers, one module per shader family in `shaders/` (`matmul` drives
//!   `matmul.wgsl` and `matmul_sg.wgsl`, ...), each with its CPU reference in [`crate::cpu`].
//!   [`concat`] (buffer copies, no shader) and [`selfcheck`] (the kernels against their CPU
//!   references) sit beside them.

mod runtime;

// Shared by the wrappers below (`super::check`, `super::encode`).
use runtime::{check, encode};

pub use runtime::shaders;
pub use runtime::{groups_2d, groups_exact, groups_for};
pub use runtime::{
    AdapterSummary, AllocCounter, Batch, GpuContext, GpuCounts, GpuError, GpuOptions, GpuResult, KernelTime, KernelVariant, TrackedBuffer, ADAPTER_ENV,
};
pub use runtime::{DType, Kernel, KernelCache, Tensor};

// Kernel wrappers, one per shader family in `shaders/`.
pub mod attention;
pub mod cast;
pub mod cholesky;
pub mod concat;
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
pub mod selfcheck;
pub mod softmax;
pub mod structural;
pub mod swiglu;
pub mod template;
pub mod template_fft;
pub mod texture;
pub mod transpose;
pub mod warp;
