//! `sccloc info`.

use clap::Args;
use scc_loc::gpu::selfcheck;

use crate::gpu_args::GpuArgs;

/// Arguments of `sccloc info`.
#[derive(Args)]
pub struct InfoArgs {
    /// Run every kernel once against its CPU reference and fail if one is off.
    #[arg(long)]
    pub check: bool,
    #[command(flatten)]
    pub gpu: GpuArgs,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: InfoArgs) -> anyhow::Result<()> {
    let ctx = a.gpu.open()?;
    let s = ctx.summary();
    let checks = if a.check { Some(selfcheck::run_all(&ctx, 0x5cc_10c)?) } else { None };
    if a.json {
        println!("{}", serde_json::to_string_pretty(&serde_json::json!({ "adapter": s, "checks": checks }))?);
    } else {
        println!("adapter        {}", s.name);
        println!("backend        {}", s.backend);
        println!("device type    {}", s.device_type);
        println!("driver         {}", s.driver);
        println!("storage bind   {} MiB", s.max_storage_binding >> 20);
        println!("max buffer     {} MiB", s.max_buffer >> 20);
        println!("wg storage     {} KiB", s.max_workgroup_storage >> 10);
        println!("invocations    {}", s.max_invocations);
        println!("subgroups      {} (size {}..{})", s.subgroups, s.subgroup_size.0, s.subgroup_size.1);
        println!("shader f16     {}", s.shader_f16);
        println!("kernel variant {}", s.variant);
        if let Some(c) = &checks {
            println!("\nkernel self-check");
            for r in c {
                println!("  {:<24} rel err {:.2e} (bound {:.0e})  {}", r.kernel, r.rel_err, r.bound, if r.ok { "ok" } else { "FAIL" });
            }
        }
    }
    if let Some(c) = checks {
        let bad: Vec<_> = c.iter().filter(|r| !r.ok).map(|r| r.kernel.clone()).collect();
        anyhow::ensure!(bad.is_empty(), "kernel self-check failed for: {}", bad.join(", "));
    }
    Ok(())
}
