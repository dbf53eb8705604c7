//! The DINOv2 vision transformer (facebookresearch/dinov2, `DinoVisionTransformer`) on the GPU:
//! ViT-S/B/L/g with patch 14, with or without register tokens, any input whose sides are
//! multiples of 14.
//!
//! The module tree mirrors the checkpoint names (`patch_embed.proj`, `cls_token`, `pos_embed`,
//! `register_tokens`, `blocks.{i}.{norm1, attn.qkv, attn.proj, ls1, norm2, mlp.fc1, mlp.fc2,
//! ls2}`, `norm`); weights are loaded through [`VarBuilder`] with every shape checked.
//!
//! Forward, as the official `forward_features`:
//! 1. patch embedding: Conv2d(3, D, 14, stride 14) as im2col + matmul;
//! 2. tokens `[cls + pos[0], registers, patches + pos[1..]]` (registers are inserted after the
//!    positional embedding is added, so they carry none);
//! 3. `depth` pre-norm blocks `x += ls1 * attn(norm1(x)); x += ls2 * ffn(norm2(x))`, exact GELU
//!    MLP (SwiGLU for ViT-g);
//! 4. the final LayerNorm, split into class, register and patch tokens.

use std::collections::HashMap;
use std::sync::Mutex;

use thiserror::Error;

use super::weights::{StoredDType, TensorSource, VarBuilder, WeightError};
use crate::gpu::{attention, elementwise, im2col, matmul, norm, pool, resample, swiglu};
use crate::gpu::{DType, GpuContext, GpuError, Tensor};

/// Patch side of every published DINOv2 backbone, pixels.
pub const PATCH_SIZE: usize = 14;
/// Head dimension of every published DINOv2 backbone (S: 384/6, B: 768/12, L: 1024/16,
/// g: 1536/24); used to infer the head count from the width.
pub const HEAD_DIM: usize = 64;
/// `interpolate_offset` of the official `DinoVisionTransformer` (hub backbones: 0.1): the
/// positional grid is resized with `scale_factor = ((gh + 0.1) / M, (gw + 0.1) / M)`.
pub const INTERPOLATE_OFFSET: f64 = 0.1;
/// MLP hidden width / embedding width of the published models (`mlp_ratio = 4`).
pub const MLP_RATIO: usize = 4;
/// Input channels (RGB).
pub const IN_CHANS: usize = 3;

/// Errors of building or running the model.
#[derive(Debug, Error)]
pub enum ModelError {
    /// Reading or checking the weights failed.
    #[error(transparent)]
    Weights(#[from] WeightError),
    /// The GPU runtime failed.
    #[error(transparent)]
    Gpu(#[from] GpuError),
    /// The input does not suit the model.
    #[error("input {shape:?}: {message}")]
    Input {
        /// Shape of the input tensor.
        shape: Vec<usize>,
        /// What is wrong.
        message: String,
    },
}

/// Feed-forward network of a block.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Ffn {
    /// `fc2(GELU(fc1(x)))` with exact (erf) GELU; `mlp.fc1`, `mlp.fc2`.
    Mlp {
        /// Hidden width (4·D in the published models).
        hidden: usize,
    },
    /// `w3(silu(x1) * x2)` with `x1, x2 = w12(x).chunk(2)`; `mlp.w12`, `mlp.w3` (ViT-g/14).
    SwiGlu {
        /// Hidden width (4096 for ViT-g/14: `(int(4·D·2/3) + 7) // 8 · 8`).
        hidden: usize,
    },
}

/// Architecture of a DINOv2 backbone.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DinoV2Config {
    /// Embedding width D.
    pub embed_dim: usize,
    /// Number of blocks.
    pub depth: usize,
    /// Attention heads (D / heads must be a multiple of 4, at most 128).
    pub num_heads: usize,
    /// Register tokens R (0 or 4 in the published models).
    pub num_registers: usize,
    /// Side M of the square positional-embedding grid (37 for the published models: 518/14).
    pub pos_grid: usize,
    /// Feed-forward network.
    pub ffn: Ffn,
    /// Patch side, pixels.
    pub patch_size: usize,
    /// LayerNorm epsilon (1e-6).
    pub ln_eps: f32,
}

impl DinoV2Config {
    fn published(embed_dim: usize, depth: usize, registers: bool, ffn: Ffn) -> Self {
        Self {
            embed_dim,
            depth,
            num_heads: embed_dim / HEAD_DIM,
            num_registers: if registers { 4 } else { 0 },
            pos_grid: 518 / PATCH_SIZE,
            ffn,
            patch_size: PATCH_SIZE,
            ln_eps: norm::DINOV2_LN_EPS,
        }
    }
    /// ViT-S/14 (`dinov2_vits14[_reg]`): D 384, depth 12, 6 heads.
    pub fn vit_s14(registers: bool) -> Self {
        Self::published(384, 12, registers, Ffn::Mlp { hidden: 384 * MLP_RATIO })
    }
    /// ViT-B/14: D 768, depth 12, 12 heads.
    pub fn vit_b14(registers: bool) -> Self {
        Self::published(768, 12, registers, Ffn::Mlp { hidden: 768 * MLP_RATIO })
    }
    /// ViT-L/14: D 1024, depth 24, 16 heads.
    pub fn vit_l14(registers: bool) -> Self {
        Self::published(1024, 24, registers, Ffn::Mlp { hidden: 1024 * MLP_RATIO })
    }
    /// ViT-g/14: D 1536, depth 40, 24 heads, SwiGLU FFN of hidden 4096.
    pub fn vit_g14(registers: bool) -> Self {
        Self::published(1536, 40, registers, Ffn::SwiGlu { hidden: (1536 * MLP_RATIO * 2 / 3).div_ceil(8) * 8 })
    }

    /// Tokens for a `gh × gw` patch grid: 1 + R + gh·gw.
    pub fn tokens(&self, gh: usize, gw: usize) -> usize {
        1 + self.num_registers + gh * gw
    }

    /// Multiply-adds ×2 of one forward at a `gh × gw` grid for one image (patch embedding,
    /// blocks with attention, no LayerNorm/elementwise terms): the "effective FLOP" count.
    pub fn flops(&self, gh: usize, gw: usize) -> f64 {
        let (d, t, n) = (self.embed_dim as f64, self.tokens(gh, gw) as f64, (gh * gw) as f64);
        let ffn = match self.ffn {
            Ffn::Mlp { hidden } => 2.0 * d * hidden as f64,
            Ffn::SwiGlu { hidden } => 3.0 * d * hidden as f64,
        };
        let per_token = 3.0 * d * d + d * d + ffn; // qkv, proj, ffn
        let attn = 2.0 * t * t * d; // q·k and p·v
        2.0 * (n * (IN_CHANS * self.patch_size * self.patch_size) as f64 * d + self.depth as f64 * (t * per_token + attn))
    }

    /// Infers the configuration from the tensors: width from `cls_token`, depth from the block
    /// count, registers from `register_tokens`, grid from `pos_embed`, FFN from `mlp.fc1` or
    /// `mlp.w12`. The head count is `num_heads` when given, else D / 64 (every published model).
    pub fn infer(src: &dyn TensorSource, num_heads: Option<usize>) -> Result<Self, WeightError> {
        let cfg_err = |m: String| WeightError::Config(m);
        let cls = src.shape("cls_token").ok_or(WeightError::Missing { name: "cls_token".into(), expected: vec![1, 1, 0] })?;
        let embed_dim = match cls.as_slice() {
            [1, 1, d] if *d > 0 => *d,
            _ => return Err(cfg_err(format!("cls_token has shape {cls:?}, expected [1, 1, D]"))),
        };
        let names = src.names();
        let mut depth = 0;
        while names.iter().any(|n| n.starts_with(&format!("blocks.{depth}."))) {
            depth += 1;
        }
        if depth == 0 {
            return Err(cfg_err("no tensors named blocks.0.* (chunked checkpoints `blocks.0.0.*` must be flattened first)".into()));
        }
        let num_registers = match src.shape("register_tokens") {
            None => 0,
            Some(s) => match s.as_slice() {
                [1, r, d] if *d == embed_dim => *r,
                _ => return Err(WeightError::Shape { name: "register_tokens".into(), expected: vec![1, 0, embed_dim], found: s }),
            },
        };
        let pos = src.shape("pos_embed").ok_or(WeightError::Missing { name: "pos_embed".into(), expected: vec![1, 0, embed_dim] })?;
        let pos_grid = match pos.as_slice() {
            [1, t, d] if *d == embed_dim && *t > 1 && ((t - 1) as f64).sqrt().round().powi(2) as usize == t - 1 => ((t - 1) as f64).sqrt().round() as usize,
            _ => return Err(cfg_err(format!("pos_embed has shape {pos:?}, expected [1, 1 + M*M, {embed_dim}]"))),
        };
        // A weight matrix is [hidden, D]; a checkpoint may hold a scalar under the name.
        let rows = |name: &str, s: Vec<usize>| match s.as_slice() {
            [h, d] if *d == embed_dim && *h > 0 => Ok(*h),
            _ => Err(WeightError::Shape { name: name.into(), expected: vec![0, embed_dim], found: s }),
        };
        let ffn = if let Some(s) = src.shape("blocks.0.mlp.fc1.weight") {
            Ffn::Mlp { hidden: rows("blocks.0.mlp.fc1.weight", s)? }
        } else if let Some(s) = src.shape("blocks.0.mlp.w12.weight") {
            Ffn::SwiGlu { hidden: rows("blocks.0.mlp.w12.weight", s)? / 2 }
        } else {
            return Err(WeightError::Missing { name: "blocks.0.mlp.fc1.weight".into(), expected: vec![embed_dim * MLP_RATIO, embed_dim] });
        };
        let num_heads = match num_heads {
            Some(h) => h,
            None if embed_dim % HEAD_DIM == 0 => embed_dim / HEAD_DIM,
            None => return Err(cfg_err(format!("width {embed_dim} is not a multiple of the head dimension {HEAD_DIM}; give the head count"))),
        };
        let patch = src
            .shape("patch_embed.proj.weight")
            .ok_or(WeightError::Missing { name: "patch_embed.proj.weight".into(), expected: vec![embed_dim, IN_CHANS, PATCH_SIZE, PATCH_SIZE] })?;
        let patch_size = patch.get(2).copied().unwrap_or(PATCH_SIZE);
        let cfg = Self { embed_dim, depth, num_heads, num_registers, pos_grid, ffn, patch_size, ln_eps: norm::DINOV2_LN_EPS };
        cfg.validate()?;
        Ok(cfg)
    }

    /// Every tensor of the official checkpoint layout for this configuration, `(name, shape)`,
    /// `mask_token` included.
    pub fn tensor_shapes(&self) -> Vec<(String, Vec<usize>)> {
        let (d, p, m) = (self.embed_dim, self.patch_size, self.pos_grid);
        let mut v: Vec<(String, Vec<usize>)> = vec![
            ("patch_embed.proj.weight".into(), vec![d, IN_CHANS, p, p]),
            ("patch_embed.proj.bias".into(), vec![d]),
            ("cls_token".into(), vec![1, 1, d]),
            ("pos_embed".into(), vec![1, 1 + m * m, d]),
            ("mask_token".into(), vec![1, d]),
            ("norm.weight".into(), vec![d]),
            ("norm.bias".into(), vec![d]),
        ];
        if self.num_registers > 0 {
            v.push(("register_tokens".into(), vec![1, self.num_registers, d]));
        }
        for i in 0..self.depth {
            let b = |s: &str| format!("blocks.{i}.{s}");
            let (f1, h1, f2, h2) = match self.ffn {
                Ffn::Mlp { hidden } => ("mlp.fc1", hidden, "mlp.fc2", hidden),
                Ffn::SwiGlu { hidden } => ("mlp.w12", 2 * hidden, "mlp.w3", hidden),
            };
            for (name, shape) in [
                (b("norm1.weight"), vec![d]),
                (b("norm1.bias"), vec![d]),
                (b("attn.qkv.weight"), vec![3 * d, d]),
                (b("attn.qkv.bias"), vec![3 * d]),
                (b("attn.proj.weight"), vec![d, d]),
                (b("attn.proj.bias"), vec![d]),
                (b("ls1.gamma"), vec![d]),
                (b("norm2.weight"), vec![d]),
                (b("norm2.bias"), vec![d]),
                (b(&format!("{f1}.weight")), vec![h1, d]),
                (b(&format!("{f1}.bias")), vec![h1]),
                (b(&format!("{f2}.weight")), vec![d, h2]),
                (b(&format!("{f2}.bias")), vec![d]),
                (b("ls2.gamma"), vec![d]),
            ] {
                v.push((name, shape));
            }
        }
        v
    }

    fn validate(&self) -> Result<(), WeightError> {
        if self.num_heads == 0 || !self.embed_dim.is_multiple_of(self.num_heads) {
            return Err(WeightError::Config(format!("width {} is not divisible by {} heads", self.embed_dim, self.num_heads)));
        }
        let dh = self.embed_dim / self.num_heads;
        if !dh.is_multiple_of(4) || dh > attention::MAX_HEAD_DIM {
            return Err(WeightError::Config(format!("head dimension {dh} must be a multiple of 4 up to {}", attention::MAX_HEAD_DIM)));
        }
        if self.patch_size == 0 {
            return Err(WeightError::Config("patch size 0".into()));
        }
        Ok(())
    }
}

/// How the matmul weights (patch embedding, qkv, proj, FFN) are kept on the device; every
/// other tensor is f32.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum WeightStorage {
    /// f32.
    #[default]
    F32,
    /// f16 (half the memory; products still accumulate in f32).
    F16,
    /// f16 when the checkpoint stores f16 or bf16, else f32.
    AsStored,
}

/// Options of [`DinoV2::load`].
#[derive(Clone, Debug, Default)]
pub struct LoadOptions {
    /// The configuration; `None` infers it ([`DinoV2Config::infer`]).
    pub config: Option<DinoV2Config>,
    /// Head count used by inference when `config` is `None` (default D / 64).
    pub num_heads: Option<usize>,
    /// Device storage of the matmul weights.
    pub storage: WeightStorage,
}

/// Options of [`DinoV2::forward`].
#[derive(Clone, Debug, Default)]
pub struct ForwardOptions {
    /// Blocks whose output token sequence (before the final norm) is returned, 0-based.
    pub intermediate_blocks: Vec<usize>,
}

/// Outputs of [`DinoV2::forward`], as the official `forward_features`.
pub struct DinoV2Output {
    /// `x_norm_clstoken`, `[B, D]`.
    pub x_norm_clstoken: Tensor,
    /// `x_norm_regtokens`, `[B, R, D]` (`None` without registers).
    pub x_norm_regtokens: Option<Tensor>,
    /// `x_norm_patchtokens`, `[B, gh·gw, D]`, row-major over the patch grid.
    pub x_norm_patchtokens: Tensor,
    /// `(block index, tokens [B, 1 + R + gh·gw, D])` after that block, before the final norm,
    /// in the order asked.
    pub blocks: Vec<(usize, Tensor)>,
    /// Patch grid (rows, columns).
    pub grid: (usize, usize),
}

/// Global descriptors of an image.
pub struct Descriptors {
    /// Retrieval descriptor: GeM (p = 4, clamp 1e-6) over the patch tokens, L2-normalised, `[B, D]`.
    pub gem: Tensor,
    /// The L2-normalised class token, `[B, D]`.
    pub cls_l2: Tensor,
}

/// A Linear layer: `y = x·Wᵀ + b`, W `[out, in]` (f32 or f16 on the device).
struct Linear {
    w: Tensor,
    b: Tensor,
}

struct LayerNorm {
    w: Tensor,
    b: Tensor,
}

enum FfnWeights {
    Mlp { fc1: Linear, fc2: Linear },
    SwiGlu { w12: Linear, w3: Linear },
}

struct Block {
    norm1: LayerNorm,
    qkv: Linear,
    proj: Linear,
    ls1: Tensor,
    norm2: LayerNorm,
    ffn: FfnWeights,
    ls2: Tensor,
}

/// A loaded DINOv2 backbone on one GPU context.
pub struct DinoV2 {
    cfg: DinoV2Config,
    /// Conv2d weight flattened to `[D, 3·p·p]` (im2col column order).
    patch: Linear,
    /// `cls_token + pos_embed[0]`, `[D]`.
    cls_pos: Tensor,
    /// `register_tokens`, `[R, D]`.
    registers: Option<Tensor>,
    /// Patch positional embedding as planes `[D, M, M]` (the bicubic resize input).
    pos_planes: Tensor,
    /// Patch positional embedding `[M·M, D]`, used as it is when the grid matches.
    pos_tokens: Tensor,
    /// Interpolated patch positional embeddings `[gh·gw, D]` by grid.
    pos_cache: Mutex<HashMap<(usize, usize), Tensor>>,
    blocks: Vec<Block>,
    norm: LayerNorm,
}

fn upload(ctx: &GpuContext, name: &str, shape: &[usize], v: &[f32]) -> Result<Tensor, ModelError> {
    Ok(Tensor::from_f32(ctx, name, shape, v)?)
}

fn use_f16(storage: WeightStorage, stored: Option<StoredDType>) -> bool {
    match storage {
        WeightStorage::F32 => false,
        WeightStorage::F16 => true,
        WeightStorage::AsStored => matches!(stored, Some(StoredDType::F16 | StoredDType::BF16)),
    }
}

fn linear(ctx: &GpuContext, vb: &VarBuilder, out: usize, inp: usize, storage: WeightStorage) -> Result<Linear, ModelError> {
    let w = vb.get("weight", &[out, inp])?;
    let b = vb.get("bias", &[out])?;
    let name = vb.path("weight");
    let w = if use_f16(storage, vb.dtype_of("weight")) { Tensor::from_f32_as_f16(ctx, &name, &[out, inp], &w)? } else { upload(ctx, &name, &[out, inp], &w)? };
    Ok(Linear { w, b: upload(ctx, &vb.path("bias"), &[out], &b)? })
}

fn layernorm(ctx: &GpuContext, vb: &VarBuilder, d: usize) -> Result<LayerNorm, ModelError> {
    let w = vb.get("weight", &[d])?;
    let b = vb.get("bias", &[d])?;
    Ok(LayerNorm { w: upload(ctx, &vb.path("weight"), &[d], &w)?, b: upload(ctx, &vb.path("bias"), &[d], &b)? })
}

impl LayerNorm {
    fn run(&self, ctx: &GpuContext, x: &Tensor, eps: f32) -> Result<Tensor, GpuError> {
        norm::layernorm(ctx, x, &self.w, &self.b, eps)
    }
}

impl Linear {
    fn run(&self, ctx: &GpuContext, x: &Tensor, gelu: bool) -> Result<Tensor, GpuError> {
        matmul::matmul(ctx, x, &self.w, Some(&self.b), &matmul::MatmulOpts { trans_b: true, gelu })
    }
}

/// `x + gamma * y` (LayerScale residual), `gamma` broadcast over rows.
fn residual(ctx: &GpuContext, x: &Tensor, y: &Tensor, gamma: &Tensor) -> Result<Tensor, GpuError> {
    let scaled = elementwise::mul(ctx, y, gamma)?;
    elementwise::add(ctx, x, &scaled, 1.0)
}

impl DinoV2 {
    /// Loads every tensor of `src` under the official names, checking shapes; `mask_token` is
    /// accepted and ignored; any other tensor the model does not use is an error
    /// ([`WeightError::Extra`]).
    pub fn load(ctx: &GpuContext, src: &dyn TensorSource, opts: &LoadOptions) -> Result<Self, ModelError> {
        let cfg = match opts.config {
            Some(c) => {
                c.validate()?;
                c
            }
            None => DinoV2Config::infer(src, opts.num_heads)?,
        };
        let vb = VarBuilder::new(src);
        let d = cfg.embed_dim;
        let p = cfg.patch_size;
        let m = cfg.pos_grid;
        let cols = IN_CHANS * p * p;
        // Conv2d weight [D, 3, p, p] flattened row-major is [D, 3·p·p] in im2col's column order.
        let pe = vb.pp("patch_embed").pp("proj");
        let pw = pe.get("weight", &[d, IN_CHANS, p, p])?;
        let pb = pe.get("bias", &[d])?;
        let pw_t = if use_f16(opts.storage, pe.dtype_of("weight")) {
            Tensor::from_f32_as_f16(ctx, "patch_embed.proj.weight", &[d, cols], &pw)?
        } else {
            upload(ctx, "patch_embed.proj.weight", &[d, cols], &pw)?
        };
        let patch = Linear { w: pw_t, b: upload(ctx, "patch_embed.proj.bias", &[d], &pb)? };
        let cls = vb.get("cls_token", &[1, 1, d])?;
        let pos = vb.get("pos_embed", &[1, 1 + m * m, d])?;
        let cls_pos: Vec<f32> = cls.iter().zip(&pos[..d]).map(|(a, b)| a + b).collect();
        let pos_tokens = &pos[d..];
        let mut planes = vec![0.0f32; d * m * m];
        for t in 0..m * m {
            for c in 0..d {
                planes[c * m * m + t] = pos_tokens[t * d + c];
            }
        }
        let registers = if cfg.num_registers > 0 {
            let r = vb.get("register_tokens", &[1, cfg.num_registers, d])?;
            Some(upload(ctx, "register_tokens", &[cfg.num_registers, d], &r)?)
        } else {
            None
        };
        vb.ignore("mask_token");
        let mut blocks = Vec::with_capacity(cfg.depth);
        for i in 0..cfg.depth {
            let bv = vb.pp("blocks").pp(i);
            let ffn = match cfg.ffn {
                Ffn::Mlp { hidden } => FfnWeights::Mlp {
                    fc1: linear(ctx, &bv.pp("mlp").pp("fc1"), hidden, d, opts.storage)?,
                    fc2: linear(ctx, &bv.pp("mlp").pp("fc2"), d, hidden, opts.storage)?,
                },
                Ffn::SwiGlu { hidden } => FfnWeights::SwiGlu {
                    w12: linear(ctx, &bv.pp("mlp").pp("w12"), 2 * hidden, d, opts.storage)?,
                    w3: linear(ctx, &bv.pp("mlp").pp("w3"), d, hidden, opts.storage)?,
                },
            };
            blocks.push(Block {
                norm1: layernorm(ctx, &bv.pp("norm1"), d)?,
                qkv: linear(ctx, &bv.pp("attn").pp("qkv"), 3 * d, d, opts.storage)?,
                proj: linear(ctx, &bv.pp("attn").pp("proj"), d, d, opts.storage)?,
                ls1: upload(ctx, &bv.path("ls1.gamma"), &[d], &bv.pp("ls1").get("gamma", &[d])?)?,
                norm2: layernorm(ctx, &bv.pp("norm2"), d)?,
                ffn,
                ls2: upload(ctx, &bv.path("ls2.gamma"), &[d], &bv.pp("ls2").get("gamma", &[d])?)?,
            });
        }
        let norm = layernorm(ctx, &vb.pp("norm"), d)?;
        vb.check_all_used()?;
        Ok(Self {
            cfg,
            patch,
            cls_pos: upload(ctx, "cls_token+pos_embed[0]", &[d], &cls_pos)?,
            registers,
            pos_planes: upload(ctx, "pos_embed planes", &[d, m, m], &planes)?,
            pos_tokens: upload(ctx, "pos_embed patches", &[m * m, d], pos_tokens)?,
            pos_cache: Mutex::new(HashMap::new()),
            blocks,
            norm,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &DinoV2Config {
        &self.cfg
    }

    /// Patch positional embedding `[gh·gw, D]` for an `h × w`-pixel input, as the official
    /// `interpolate_pos_encoding`: the stored `M × M` grid itself when the patch count matches
    /// and the input is square, else bicubic (a = −0.75, align_corners false, no antialias)
    /// with `scale_factor = ((gh + 0.1)/M, (gw + 0.1)/M)`. Cached per grid.
    pub fn patch_pos_embed(&self, ctx: &GpuContext, h: usize, w: usize) -> Result<Tensor, ModelError> {
        let p = self.cfg.patch_size;
        let (gh, gw) = (h / p, w / p);
        let m = self.cfg.pos_grid;
        if gh * gw == m * m && h == w {
            return Ok(self.pos_tokens.clone());
        }
        if let Some(t) = self.pos_cache.lock().unwrap_or_else(|e| e.into_inner()).get(&(gh, gw)) {
            return Ok(t.clone());
        }
        let scale = ((gh as f64 + INTERPOLATE_OFFSET) / m as f64, (gw as f64 + INTERPOLATE_OFFSET) / m as f64);
        let (oh, ow) = resample::bicubic_output_size(m, m, scale);
        if (oh, ow) != (gh, gw) {
            return Err(ModelError::Input {
                shape: vec![h, w],
                message: format!("positional grid {m}x{m} scaled by {scale:?} gives {oh}x{ow}, not the patch grid {gh}x{gw}"),
            });
        }
        let planes = resample::bicubic(ctx, &self.pos_planes, gh, gw, Some(scale))?.to_f32(ctx)?;
        let d = self.cfg.embed_dim;
        let n = gh * gw;
        let mut tokens = vec![0.0f32; n * d];
        for c in 0..d {
            for t in 0..n {
                tokens[t * d + c] = planes[c * n + t];
            }
        }
        let t = upload(ctx, "pos_embed interpolated", &[n, d], &tokens)?;
        self.pos_cache.lock().unwrap_or_else(|e| e.into_inner()).insert((gh, gw), t.clone());
        Ok(t)
    }

    /// Images per forward chunk so that the largest activation (`[b, T, max(3D, FFN)]` f32)
    /// fits one storage binding.
    fn chunk_size(&self, ctx: &GpuContext, tokens: usize) -> usize {
        let d = self.cfg.embed_dim;
        let widest = match self.cfg.ffn {
            Ffn::Mlp { hidden } => hidden.max(3 * d),
            Ffn::SwiGlu { hidden } => (2 * hidden).max(3 * d),
        }
        .max(IN_CHANS * self.cfg.patch_size * self.cfg.patch_size);
        let per_image = (tokens * widest * 4) as u64;
        let lim = ctx.limits().max_storage_buffer_binding_size;
        ((lim / per_image.max(1)) as usize).max(1)
    }

    /// Runs the backbone on `x` `[B, 3, H, W]` (f32, ImageNet-normalised; H and W multiples of
    /// the patch size). Large batches are processed in chunks that fit the binding limit.
    pub fn forward(&self, ctx: &GpuContext, x: &Tensor, opts: &ForwardOptions) -> Result<DinoV2Output, ModelError> {
        let cfg = &self.cfg;
        let p = cfg.patch_size;
        let input_err = |m: String| ModelError::Input { shape: x.shape().to_vec(), message: m };
        let &[b, c, h, w] = x.shape() else {
            return Err(input_err("expected [B, 3, H, W]".into()));
        };
        if c != IN_CHANS || x.dtype() != DType::F32 {
            return Err(input_err(format!("expected {IN_CHANS} f32 channels, got {c} {:?}", x.dtype())));
        }
        if h == 0 || w == 0 || h % p != 0 || w % p != 0 || b == 0 {
            return Err(input_err(format!("height and width must be positive multiples of the patch size {p}")));
        }
        if let Some(&bad) = opts.intermediate_blocks.iter().find(|&&i| i >= cfg.depth) {
            return Err(input_err(format!("intermediate block {bad} does not exist (depth {})", cfg.depth)));
        }
        let (gh, gw) = (h / p, w / p);
        let (n, r, d) = (gh * gw, cfg.num_registers, cfg.embed_dim);
        let t = cfg.tokens(gh, gw);
        let pos = self.patch_pos_embed(ctx, h, w)?;
        let out_cls = Tensor::empty(ctx, "x_norm_clstoken", &[b, d], DType::F32)?;
        let out_reg = if r > 0 { Some(Tensor::empty(ctx, "x_norm_regtokens", &[b, r, d], DType::F32)?) } else { None };
        let out_patch = Tensor::empty(ctx, "x_norm_patchtokens", &[b, n, d], DType::F32)?;
        let mut out_blocks = Vec::with_capacity(opts.intermediate_blocks.len());
        for &i in &opts.intermediate_blocks {
            out_blocks.push((i, Tensor::empty(ctx, &format!("blocks.{i} tokens"), &[b, t, d], DType::F32)?));
        }
        let chunk = self.chunk_size(ctx, t);
        let img = (c * h * w * 4) as u64;
        let row = (d * 4) as u64;
        for b0 in (0..b).step_by(chunk) {
            let bc = chunk.min(b - b0);
            let xc = if bc == b {
                x.clone()
            } else {
                let xc = Tensor::empty(ctx, "input chunk", &[bc, c, h, w], DType::F32)?;
                let mut batch = ctx.batch();
                batch.copy(x.buffer(), b0 as u64 * img, xc.buffer(), 0, bc as u64 * img);
                batch.submit();
                xc
            };
            // 1. patch embedding and positional embedding.
            let cols = im2col::im2col(ctx, &xc, p)?;
            drop(xc);
            let patches = self.patch.run(ctx, &cols, false)?;
            drop(cols);
            let emb = elementwise::add(ctx, &patches, &pos, 1.0)?;
            // Released now, not at the chunk's end (it would be held through every block).
            drop(patches);
            // 2. token sequence [cls + pos0, registers, patches].
            let mut xt = Tensor::empty(ctx, "tokens", &[bc, t, d], DType::F32)?;
            {
                let mut batch = ctx.batch();
                for i in 0..bc as u64 {
                    let base = i * t as u64 * row;
                    batch.copy(self.cls_pos.buffer(), 0, xt.buffer(), base, row);
                    if let Some(reg) = &self.registers {
                        batch.copy(reg.buffer(), 0, xt.buffer(), base + row, r as u64 * row);
                    }
                    batch.copy(emb.buffer(), i * n as u64 * row, xt.buffer(), base + (1 + r) as u64 * row, n as u64 * row);
                }
                batch.submit();
            }
            drop(emb);
            // 3. blocks.
            for (bi, blk) in self.blocks.iter().enumerate() {
                xt = self.block(ctx, blk, &xt)?;
                for (_, out) in out_blocks.iter().filter(|(i, _)| *i == bi) {
                    let mut batch = ctx.batch();
                    batch.copy(xt.buffer(), 0, out.buffer(), b0 as u64 * t as u64 * row, bc as u64 * t as u64 * row);
                    batch.submit();
                }
            }
            // 4. final norm, split.
            let xn = self.norm.run(ctx, &xt, cfg.ln_eps)?;
            drop(xt);
            let mut batch = ctx.batch();
            for i in 0..bc as u64 {
                let src = i * t as u64 * row;
                let bo = b0 as u64 + i;
                batch.copy(xn.buffer(), src, out_cls.buffer(), bo * row, row);
                if let Some(o) = &out_reg {
                    batch.copy(xn.buffer(), src + row, o.buffer(), bo * r as u64 * row, r as u64 * row);
                }
                batch.copy(xn.buffer(), src + (1 + r) as u64 * row, out_patch.buffer(), bo * n as u64 * row, n as u64 * row);
            }
            batch.submit();
        }
        Ok(DinoV2Output { x_norm_clstoken: out_cls, x_norm_regtokens: out_reg, x_norm_patchtokens: out_patch, blocks: out_blocks, grid: (gh, gw) })
    }

    fn block(&self, ctx: &GpuContext, blk: &Block, x: &Tensor) -> Result<Tensor, ModelError> {
        let eps = self.cfg.ln_eps;
        let h = blk.norm1.run(ctx, x, eps)?;
        let qkv = blk.qkv.run(ctx, &h, false)?;
        drop(h);
        let a = attention::attention_qkv(ctx, &qkv, self.cfg.num_heads, None)?;
        drop(qkv);
        let o = blk.proj.run(ctx, &a, false)?;
        drop(a);
        let x = residual(ctx, x, &o, &blk.ls1)?;
        drop(o);
        let h = blk.norm2.run(ctx, &x, eps)?;
        let f = match &blk.ffn {
            FfnWeights::Mlp { fc1, fc2 } => {
                let hid = fc1.run(ctx, &h, true)?;
                drop(h);
                fc2.run(ctx, &hid, false)?
            }
            FfnWeights::SwiGlu { w12, w3 } => {
                let x12 = w12.run(ctx, &h, false)?;
                drop(h);
                let g = swiglu::swiglu(ctx, &x12)?;
                drop(x12);
                w3.run(ctx, &g, false)?
            }
        };
        Ok(residual(ctx, &x, &f, &blk.ls2)?)
    }

    /// The retrieval descriptor (GeM over the patch tokens with p = [`pool::GEM_P`], clamp
    /// [`pool::GEM_EPS`], L2-normalised) and the L2-normalised class token of `out`.
    pub fn descriptors(&self, ctx: &GpuContext, out: &DinoV2Output) -> Result<Descriptors, ModelError> {
        Ok(Descriptors {
            gem: pool::gem(ctx, &out.x_norm_patchtokens, pool::GEM_P, pool::GEM_EPS)?,
            cls_l2: pool::l2_normalize_rows(ctx, &out.x_norm_clstoken)?,
        })
    }
}

/// Random weights for a configuration, generated when read (nothing is held in memory), for
/// tests and benchmarks of full-size models without a checkpoint. Per tensor, from a seed
/// mixed with its name: matrices uniform with variance 1/fan_in, biases U(−0.2, 0.2), norm gains
/// U(0.5, 1.5), LayerScale U(0.2, 1.2), tokens and positional embedding U(−1, 1).
pub struct RandomWeights {
    shapes: HashMap<String, Vec<usize>>,
    seed: u64,
}

impl RandomWeights {
    /// Weights of `cfg` from `seed`.
    pub fn new(cfg: &DinoV2Config, seed: u64) -> Self {
        Self { shapes: cfg.tensor_shapes().into_iter().collect(), seed }
    }
}

impl TensorSource for RandomWeights {
    fn names(&self) -> Vec<String> {
        self.shapes.keys().cloned().collect()
    }
    fn shape(&self, name: &str) -> Option<Vec<usize>> {
        self.shapes.get(name).cloned()
    }
    fn dtype(&self, name: &str) -> Option<StoredDType> {
        self.shapes.get(name).map(|_| StoredDType::F32)
    }
    fn read_f32(&self, name: &str) -> Result<Vec<f32>, WeightError> {
        let shape = self.shapes.get(name).ok_or_else(|| WeightError::Missing { name: name.to_string(), expected: Vec::new() })?;
        let n: usize = shape.iter().product();
        let h = name.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ b as u64).wrapping_mul(0x1000_0000_01b3));
        let mut r = crate::util::rng::Rng::new(self.seed ^ h);
        let (lo, hi) = if name.ends_with("gamma") {
            (0.2, 1.2)
        } else if name.starts_with("norm") || name.contains(".norm") {
            if name.ends_with("weight") {
                (0.5, 1.5)
            } else {
                (-0.2, 0.2)
            }
        } else if name.ends_with("bias") {
            (-0.2, 0.2)
        } else if name.ends_with("weight") {
            let fan_in: usize = shape[1..].iter().product();
            let a = (3.0 / fan_in.max(1) as f32).sqrt();
            (-a, a)
        } else {
            (-1.0, 1.0)
        };
        Ok(r.vec_f32(n, lo, hi))
    }
}
