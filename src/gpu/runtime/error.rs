//! Errors of the GPU runtime.

use thiserror::Error;

/// Everything that can go wrong between the library and the GPU.
#[derive(Debug, Error)]
pub enum GpuError {
    /// No adapter matched the request. `seen` lists every adapter wgpu enumerated
    /// as `name (backend, device type)`, so the user can pick one by name.
    #[error("no GPU adapter found{}: wgpu saw [{}]. On Linux install a Vulkan driver (Debian: mesa-vulkan-drivers for the lavapipe CPU adapter) or unset/adjust SCCLOC_ADAPTER", .wanted.as_ref().map(|w| format!(" matching SCCLOC_ADAPTER={w:?}")).unwrap_or_default(), .seen.join(", "))]
    NoAdapter {
        /// The name filter that was asked for, if any.
        wanted: Option<String>,
        /// Every adapter that was enumerated.
        seen: Vec<String>,
    },
    /// The device could not be created on the chosen adapter.
    #[error("could not open a device on adapter {adapter}: {message}")]
    RequestDevice {
        /// Adapter name.
        adapter: String,
        /// wgpu's message.
        message: String,
    },
    /// A buffer or dispatch would exceed a device limit.
    #[error("{what}: {requested} exceeds the adapter limit {limit} ({limit_name})")]
    LimitExceeded {
        /// What was being created (tensor name, dispatch).
        what: String,
        /// Requested amount (bytes or workgroups).
        requested: u64,
        /// The adapter's limit.
        limit: u64,
        /// Name of the wgpu limit.
        limit_name: &'static str,
    },
    /// A WGSL shader failed to compile or validate.
    #[error("shader {shader} (entry {entry}) failed to compile: {message}")]
    ShaderCompile {
        /// Shader file name (without .wgsl).
        shader: String,
        /// Entry point.
        entry: String,
        /// Compiler message.
        message: String,
    },
    /// A shader name that is not in the registry.
    #[error("unknown shader {0:?}")]
    UnknownShader(String),
    /// A tensor had the wrong shape or size for an operation.
    #[error("{op}: {message}")]
    Shape {
        /// The operation.
        op: &'static str,
        /// What was wrong, with the shapes.
        message: String,
    },
    /// Reading a buffer back failed.
    #[error("readback failed: {0}")]
    Readback(String),
    /// The device reported an error (out of memory, validation, device lost).
    #[error("device error during {during}: {message}")]
    Device {
        /// What was being done.
        during: String,
        /// wgpu's message.
        message: String,
    },
}

/// Result alias for GPU operations.
pub type GpuResult<T> = Result<T, GpuError>;
