//! `sccloc match`: dense matching of one image pair, written as safetensors.
//!
//! `--matcher roma`: MINIMA-RoMa (the reference's `match` + `sample`): `warp` and `certainty`
//! in the reference's layout, and with `--matches N` the threshold-balanced sample in pixels.
//! `--matcher structural`: the weight-free structural registration's matches.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use clap::{Args, ValueEnum};
use scc_loc::gpu::{GpuContext, GpuOptions};
use scc_loc::imaging::GrayImage;
use scc_loc::matching::structural::register::{register, RegisterParams};
use scc_loc::matching::Match;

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
    /// Adapter name substring (overrides SCCLOC_ADAPTER).
    #[arg(long)]
    pub adapter: Option<String>,
}

/// One f32 output tensor.
pub struct OutTensor {
    /// Name in the file.
    pub name: &'static str,
    /// Shape.
    pub shape: Vec<usize>,
    /// Values, row-major.
    pub data: Vec<f32>,
}

/// Writes f32 tensors and string metadata to `path`.
pub fn write_safetensors(path: &Path, tensors: &[OutTensor], meta: HashMap<String, String>) -> anyhow::Result<()> {
    let bytes: Vec<Vec<u8>> = tensors.iter().map(|t| bytemuck::cast_slice(&t.data).to_vec()).collect();
    let mut views = Vec::new();
    for (t, b) in tensors.iter().zip(&bytes) {
        anyhow::ensure!(t.shape.iter().product::<usize>() == t.data.len(), "{}: shape {:?} does not hold {} values", t.name, t.shape, t.data.len());
        views.push((t.name.to_string(), safetensors::tensor::TensorView::new(safetensors::Dtype::F32, t.shape.clone(), b)?));
    }
    safetensors::serialize_to_file(views, &Some(meta), path).with_context(|| format!("writing {}", path.display()))
}

/// `matches` [N, 4] and `match_certainty` [N] of pixel matches (query = A, map = B).
pub fn match_tensors(ms: &[Match]) -> [OutTensor; 2] {
    [
        OutTensor { name: "matches", shape: vec![ms.len(), 4], data: ms.iter().flat_map(|m| [m.query[0], m.query[1], m.map[0], m.map[1]]).collect() },
        OutTensor { name: "match_certainty", shape: vec![ms.len()], data: ms.iter().map(|m| m.confidence).collect() },
    ]
}

fn gpu(adapter: &Option<String>) -> anyhow::Result<GpuContext> {
    GpuContext::new(&GpuOptions { adapter_name: adapter.clone(), ..Default::default() }).context("opening the GPU")
}

fn load_grey(path: &Path, which: &str) -> anyhow::Result<GrayImage> {
    GrayImage::load(path).with_context(|| format!("reading image {which} {}", path.display()))
}

pub fn run(a: MatchArgs) -> anyhow::Result<()> {
    match a.matcher {
        MatcherKind::Structural => run_structural(&a),
        MatcherKind::Roma => super::match_roma::run(&a),
    }
}

fn run_structural(a: &MatchArgs) -> anyhow::Result<()> {
    if a.roma_weights.is_some() || a.dino_weights.is_some() {
        bail!("--matcher structural takes no weights (drop --roma-weights / --dino-weights)");
    }
    let img_a = load_grey(&a.image_a, "A")?;
    let img_b = load_grey(&a.image_b, "B")?;
    let ctx = gpu(&a.adapter)?;
    let t = std::time::Instant::now();
    // A is the moving (query) image, B the fixed (map) one: query = A, map = B.
    let r = register(&ctx, &img_b, &img_a, &RegisterParams::default())
        .with_context(|| format!("structural matching of {} against {}", a.image_a.display(), a.image_b.display()))?;
    let secs = t.elapsed().as_secs_f64();
    let mut ms = r.matches.clone();
    ms.sort_by(|x, y| y.confidence.total_cmp(&x.confidence));
    if let Some(n) = a.matches {
        ms.truncate(n);
    }
    let meta = HashMap::from([
        ("matcher".to_string(), "structural".to_string()),
        ("image_a".to_string(), a.image_a.display().to_string()),
        ("image_b".to_string(), a.image_b.display().to_string()),
        ("size_a_wh".to_string(), format!("{}x{}", img_a.w, img_a.h)),
        ("size_b_wh".to_string(), format!("{}x{}", img_b.w, img_b.h)),
        ("order".to_string(), "decreasing certainty".to_string()),
        ("adapter".to_string(), ctx.adapter_label()),
    ]);
    write_safetensors(&a.out, &match_tensors(&ms), meta)?;
    println!(
        "structural: {} matches ({} registration inliers) in {secs:.2} s on {} -> {}",
        ms.len(),
        r.num_inliers,
        ctx.adapter_label(),
        a.out.display()
    );
    Ok(())
}
