//! `sccloc embed`: DINOv2 class token, patch tokens and GeM descriptor of one image, written
//! as safetensors so they can be compared with another implementation.

use std::collections::HashMap;
use std::path::PathBuf;

use anyhow::{bail, Context};
use clap::Args;
use scc_loc::imaging;
use scc_loc::model::dinov2::{DinoV2, ForwardOptions, LoadOptions, WeightStorage, PATCH_SIZE};
use scc_loc::model::weights::SafetensorsFile;

use crate::gpu_args::GpuArgs;

/// Arguments of `sccloc embed`.
#[derive(Args)]
pub struct EmbedArgs {
    /// DINOv2 checkpoint (safetensors, official tensor names, f32 or f16).
    #[arg(long)]
    pub weights: PathBuf,
    /// Image (PNG, JPEG or TIFF; grey, RGB, 8 or 16 bit).
    #[arg(long)]
    pub image: PathBuf,
    /// Resize to HxW pixels (multiples of 14) with PIL-style antialiased bicubic, as the
    /// authors' query pipeline. Without it the image is used as it is, so its sides must be
    /// multiples of 14.
    #[arg(long, value_parser = parse_size)]
    pub size: Option<(usize, usize)>,
    /// Output safetensors file: `cls` [D], `patch_tokens` [tokens, D] (row-major over the patch
    /// grid), `gem` [D], all f32.
    #[arg(long)]
    pub out: PathBuf,
    /// Head count, when the width is not 64 per head (the published models all are).
    #[arg(long)]
    pub heads: Option<usize>,
    /// Keep the matmul weights in f16 on the device even if the file stores f32.
    #[arg(long)]
    pub f16: bool,
    #[command(flatten)]
    pub gpu: GpuArgs,
}

fn parse_size(s: &str) -> Result<(usize, usize), String> {
    let (h, w) = s.split_once(['x', 'X']).ok_or_else(|| format!("size {s:?} is not HxW"))?;
    let h: usize = h.trim().parse().map_err(|e| format!("height {h:?}: {e}"))?;
    let w: usize = w.trim().parse().map_err(|e| format!("width {w:?}: {e}"))?;
    if h == 0 || w == 0 || !h.is_multiple_of(PATCH_SIZE) || !w.is_multiple_of(PATCH_SIZE) {
        return Err(format!("size {h}x{w}: both sides must be positive multiples of {PATCH_SIZE}"));
    }
    Ok((h, w))
}

pub fn run(a: EmbedArgs) -> anyhow::Result<()> {
    let ctx = a.gpu.open()?;
    let file = SafetensorsFile::open(&a.weights)?;
    let storage = if a.f16 { WeightStorage::F16 } else { WeightStorage::AsStored };
    let model = DinoV2::load(&ctx, &file, &LoadOptions { num_heads: a.heads, storage, ..Default::default() })
        .with_context(|| format!("loading {}", a.weights.display()))?;
    let img = imaging::load_image(&a.image)?;
    let x = match a.size {
        Some((h, w)) => imaging::prepare_query(&ctx, &img, h, w)?,
        None => {
            if img.height % PATCH_SIZE != 0 || img.width % PATCH_SIZE != 0 {
                bail!("{} is {}x{} (HxW), not multiples of {PATCH_SIZE}; pass --size HxW to resize", a.image.display(), img.height, img.width);
            }
            imaging::imagenet_tensor(&ctx, &img)?
        }
    };
    let out = model.forward(&ctx, &x, &ForwardOptions::default())?;
    let desc = model.descriptors(&ctx, &out)?;
    let cfg = model.config();
    let d = cfg.embed_dim;
    let (gh, gw) = out.grid;
    let tensors: Vec<(&str, Vec<usize>, Vec<f32>)> = vec![
        ("cls", vec![d], out.x_norm_clstoken.to_f32(&ctx)?),
        ("patch_tokens", vec![gh * gw, d], out.x_norm_patchtokens.to_f32(&ctx)?),
        ("gem", vec![d], desc.gem.to_f32(&ctx)?),
    ];
    let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = tensors.into_iter().map(|(n, s, v)| (n.to_string(), s, bytemuck::cast_slice(&v).to_vec())).collect();
    let mut views = Vec::new();
    for (n, s, b) in &bytes {
        views.push((n.clone(), safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), b)?));
    }
    let meta: HashMap<String, String> = HashMap::from([
        ("weights".to_string(), a.weights.display().to_string()),
        ("image".to_string(), a.image.display().to_string()),
        ("input_hw".to_string(), format!("{}x{}", x.shape()[2], x.shape()[3])),
        ("grid_hw".to_string(), format!("{gh}x{gw}")),
        ("config".to_string(), format!("{cfg:?}")),
        ("adapter".to_string(), ctx.adapter_label()),
    ]);
    let bytes = safetensors::serialize(views, &Some(meta)).with_context(|| format!("serialising {}", a.out.display()))?;
    scc_loc::util::fs::write_atomic(&a.out, &bytes)?;
    println!(
        "{}: {}x{} input, {gh}x{gw} patches, D = {d}, {} blocks, {} registers -> {}",
        a.image.display(),
        x.shape()[2],
        x.shape()[3],
        cfg.depth,
        cfg.num_registers,
        a.out.display()
    );
    Ok(())
}
