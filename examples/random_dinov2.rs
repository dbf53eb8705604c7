//! Writes a DINOv2 checkpoint with random weights (official tensor names, f32 safetensors), for
//! measuring `sccloc build-db` / `eval --weights` without a real checkpoint:
//! `cargo run --example random_dinov2 -- OUT.safetensors [tiny|vits14] [SEED]`.
//! `tiny` is D 64, depth 2, 1 head (head dim 64, so the head count is inferable).

use scc_loc::model::dinov2::{DinoV2Config, Ffn, RandomWeights};
use scc_loc::model::weights::TensorSource;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let out = args.get(1).ok_or_else(|| anyhow::anyhow!("usage: random_dinov2 OUT.safetensors [tiny|vits14] [SEED]"))?;
    let cfg = match args.get(2).map(String::as_str).unwrap_or("tiny") {
        "vits14" => DinoV2Config::vit_s14(false),
        "tiny" => {
            DinoV2Config { embed_dim: 64, depth: 2, num_heads: 1, num_registers: 0, pos_grid: 16, ffn: Ffn::Mlp { hidden: 128 }, patch_size: 14, ln_eps: 1e-6 }
        }
        o => anyhow::bail!("unknown config {o:?} (tiny or vits14)"),
    };
    let seed: u64 = args.get(3).map(|s| s.parse()).transpose()?.unwrap_or(1);
    let src = RandomWeights::new(&cfg, seed);
    let mut names = src.names();
    names.sort();
    let data: Vec<(String, Vec<usize>, Vec<u8>)> = names
        .iter()
        .map(|n| Ok((n.clone(), src.shape(n).unwrap_or_default(), bytemuck::cast_slice(&src.read_f32(n)?).to_vec())))
        .collect::<anyhow::Result<_>>()?;
    let views = data
        .iter()
        .map(|(n, s, b)| Ok((n.clone(), safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), b)?)))
        .collect::<anyhow::Result<Vec<_>>>()?;
    safetensors::serialize_to_file(views, &None, std::path::Path::new(out))?;
    println!("wrote {out}: {} tensors, D {}, depth {}", names.len(), cfg.embed_dim, cfg.depth);
    Ok(())
}
