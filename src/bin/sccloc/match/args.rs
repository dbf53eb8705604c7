//! The arguments of `sccloc match` ([`MatchArgs`]), shared by the dispatch and both matchers.

use std::path::PathBuf;

use clap::{Args, ValueEnum};

use crate::gpu_args::GpuArgs;

/// Default seed of the match sampling (any fixed value: the draw is reproducible from it).
pub const DEFAULT_SEED: u64 = 0;

/// Which matcher to run.
#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum MatcherKind {
    /// MINIMA-RoMa dense matcher (needs --roma-weights and --dino-weights).
    Roma,
    /// Weight-free structural registration (src/matching/register.rs).
    Structural,
}

/// Arguments of `sccloc match`.
#[derive(Args)]
#[command(after_help = "Examples:
  sccloc match --matcher roma --roma-weights minima_roma.safetensors \\
      --dino-weights dinov2_vitl14.safetensors --image-a uav.png --image-b map.png \\
      --matches 3000 --seed 0 --out pair.safetensors
  sccloc match --matcher structural --image-a uav.png --image-b map.png --out pair.safetensors

Output (f32 safetensors):
  warp             [H, 2W, 4] (symmetric; [H, W, 4] with --no-symmetric), normalised
                   (xA, yA, xB, yB) in [-1, 1], align_corners=False (roma only)
  certainty        [H, 2W] or [H, W], sigmoid certainty (roma only)
  matches          [N, 4] pixel coordinates (xA, yA, xB, yB) of the original images, pixel
                   centres at +0.5 (W/2*(x+1), H/2*(y+1)); roma: with --matches N, in draw order
  match_certainty  [N] (roma: after the 0.05 threshold, as the reference's sample())
Weights: convert minima_roma.pth with weights-tools/convert_roma.py; the ViT-L/14 is DINOv2's
own checkpoint converted by weights-tools/convert.py.")]
pub struct MatchArgs {
    /// Matcher.
    #[arg(long, value_enum, default_value = "roma")]
    pub matcher: MatcherKind,
    /// Converted RoMa / MINIMA-RoMa weights (weights-tools/convert_roma.py).
    #[arg(long, required_if_eq("matcher", "roma"))]
    pub roma_weights: Option<PathBuf>,
    /// DINOv2 ViT-L/14 weights (safetensors, official names).
    #[arg(long, required_if_eq("matcher", "roma"))]
    pub dino_weights: Option<PathBuf>,
    /// Attention heads of the DINOv2 backbone (not recoverable from the tensor shapes; default
    /// width / 64, as every published model).
    #[arg(long)]
    pub dino_heads: Option<usize>,
    /// Image A (the query / UAV frame).
    #[arg(long)]
    pub image_a: PathBuf,
    /// Image B (the map crop).
    #[arg(long)]
    pub image_b: PathBuf,
    /// Coarse resolution, pixels (square, multiple of 14; the reference's 560).
    #[arg(long, default_value_t = 560)]
    pub coarse: usize,
    /// Fine (upsampling) resolution, pixels (square, multiple of 8; the reference's 864);
    /// 0 disables the fine pass.
    #[arg(long, default_value_t = 864)]
    pub fine: usize,
    /// Match A→B only (the reference's default is symmetric: A→B and B→A).
    #[arg(long)]
    pub no_symmetric: bool,
    /// Keep the RoMa conv and linear weights and the DINOv2 matmul weights as f16 on the
    /// device even when the files store f32 (half the weight memory; products accumulate in
    /// f32). Without it, an f16 RoMa file stays f16 and the DINOv2 weights are f32.
    #[arg(long)]
    pub weights_f16: bool,
    /// Also write N sampled matches (roma: threshold-balanced sample(); structural: the N most
    /// confident). SCC-Loc samples 3000.
    #[arg(long)]
    pub matches: Option<usize>,
    /// Seed of the match sampling.
    #[arg(long, default_value_t = DEFAULT_SEED)]
    pub seed: u64,
    /// Output safetensors file.
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub gpu: GpuArgs,
}
