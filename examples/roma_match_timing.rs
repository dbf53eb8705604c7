//! One MINIMA-RoMa match with random full-size weights (roma_models.py widths, DINOv2 ViT-L/14)
//! at a chosen resolution: per-stage seconds and peak device bytes. For the benchmark table
//! (docs/benchmarks.md); speed is not tested.
//!
//! `cargo run --release --example roma_match_timing -- [COARSE] [FINE]` (square sides; FINE 0
//! skips the fine pass). Defaults 560 864, the reference's.

use scc_loc::gpu::{GpuContext, GpuOptions};
use scc_loc::imaging::ImageF32;
use scc_loc::matching::roma::model::{RomaConfig, RomaMatcher};
use scc_loc::matching::roma::random::{random_roma_safetensors, RomaWidths};
use scc_loc::model::dinov2::{DinoV2, DinoV2Config, LoadOptions, RandomWeights};
use scc_loc::util::rng::Rng;

fn image(rng: &mut Rng, w: usize, h: usize) -> ImageF32 {
    ImageF32::new(w, h, 3, (0..3 * w * h).map(|_| rng.uniform_f32(0.0, 1.0)).collect()).unwrap()
}

fn main() -> anyhow::Result<()> {
    let args: Vec<usize> = std::env::args().skip(1).map(|a| a.parse()).collect::<Result<_, _>>()?;
    let coarse = args.first().copied().unwrap_or(560);
    let fine = args.get(1).copied().unwrap_or(864);
    let cfg = RomaConfig { coarse: [coarse, coarse], fine: (fine > 0).then_some([fine, fine]), ..RomaConfig::default() };
    let ctx = GpuContext::new(&GpuOptions::default())?;
    let bytes = random_roma_safetensors(&RomaWidths::full(), 1, false)?;
    let roma = RomaMatcher::from_bytes(&ctx, &bytes, std::path::Path::new("random full-size RoMa"), cfg)?;
    drop(bytes);
    let vit = DinoV2Config::vit_l14(false);
    let dino = DinoV2::load(&ctx, &RandomWeights::new(&vit, 2), &LoadOptions { config: Some(vit), ..Default::default() })?;
    let weights = ctx.alloc().live_bytes();
    let mut rng = Rng::new(3);
    let (a, b) = (image(&mut rng, 640, 512), image(&mut rng, 700, 700));
    let r = roma.match_images(&ctx, &dino, &a, &b)?;
    println!("adapter {}; coarse {coarse}, fine {fine}", ctx.adapter_label());
    for (k, v) in &r.stage_time_s {
        println!("  {k:<15} {v:8.3} s");
    }
    println!("weights on device {:.1} MB (RoMa + DINOv2 f32); peak during the match {:.1} MB", weights as f64 / 1e6, r.peak_device_bytes as f64 / 1e6);
    Ok(())
}
