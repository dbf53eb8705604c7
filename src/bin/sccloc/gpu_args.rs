//! The device options every GPU command takes (`--adapter`), and the one place the GPU is opened.

use anyhow::Context;
use clap::Args;
use scc_loc::gpu::{GpuContext, GpuOptions, KernelVariant};

/// Device options, flattened into every command that uses the GPU.
#[derive(Args, Clone, Debug)]
pub struct GpuArgs {
    /// Adapter name substring (overrides SCCLOC_ADAPTER).
    #[arg(long)]
    pub adapter: Option<String>,
}

impl GpuArgs {
    /// The GPU context ([`GpuContext::new`]): the adapter whose name contains `--adapter`, else
    /// `SCCLOC_ADAPTER`, else the best one; the kernel variant the adapter gets.
    pub fn open(&self) -> anyhow::Result<GpuContext> {
        self.open_with(None)
    }

    /// The GPU context as [`GpuArgs::open`], with `variant` forcing a kernel family (`None`:
    /// the one the adapter gets).
    pub fn open_with(&self, variant: Option<KernelVariant>) -> anyhow::Result<GpuContext> {
        GpuContext::new(&GpuOptions { adapter_name: self.adapter.clone(), variant }).context("opening the GPU")
    }
}
