//! The whole MINIMA-RoMa matcher: romatch's `RegressionMatcher.match` (matcher.py) as
//! `roma_outdoor` / `roma_model` (model_zoo) build it, on the GPU.
//!
//! [`RomaMatcher::match_images`] runs, for images A and B:
//! 1. resize both to the coarse size, not aspect-preserving, as romatch's `TupleResize`
//!    (torchvision `Resize` on PIL images: `Image.resize(BICUBIC)`, antialiased, on 8-bit RGB):
//!    [`prepare_image`] emulates the 8-bit path by rounding the input and each resampling pass
//!    to 8 bits ([`roma_post::quantize_u8`]); then `ToTensor` + ImageNet `Normalize`;
//! 2. the pyramids of A and B: VGG19-BN at strides 1, 2, 4, 8 ([`VggEncoder`], one image at a
//!    time) and the DINOv2 ViT-L/14 last-block `x_norm_patchtokens` of the batch `[A; B]`
//!    reshaped to NCHW under stride 16 (the backbone is passed in, so the pipeline's one ViT
//!    serves retrieval and matching); each level goes through the decoder's `decoder.proj.{s}`
//!    as soon as it exists and the raw level is dropped (the reference reads it only through
//!    that projection), large VGG stages in row bands ([`VggEncoder::forward_projected`]);
//!    with f16 weights the projected levels are stored f16, as fp16 autocast stores them
//!    ([`RomaMatcher::with_f16_pyramids`]);
//! 3. symmetric matching (`forward_symmetric`): romatch matches the batch `[A; B]` against
//!    `[B; A]`; here each refiner runs on (A, B) and then (B, A) from the two projected
//!    pyramids ([`Decoder::forward_projected_symmetric_per_image`]; same kernels per image, so
//!    the same result, without the batch copies); the decoder's coarse pass (global matcher at
//!    16, refiners 16..1);
//! 4. the fine pass at the fine size (VGG only; refiners 8..1 from the coarse stride-1 flow and
//!    certainty, `scale_factor = √(fine_h·fine_w / (coarse_h·coarse_w))`);
//! 5. certainty attenuation (`attenuate_cert`): the coarse pass's stride-16 certainty logits
//!    `a`, bilinearly upsampled to the output size, enter as `c − 0.5·a·(a < 0)`; sigmoid;
//!    certainty 0 where the warp leaves [−1, 1]; warp clamped; symmetric layout
//!    ([`roma_post::finalize`]).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use thiserror::Error;

use super::coarse::CoarseMatcher;
use super::decoder::{Decoder, DecoderInit, ScaleOutput};
use super::encoder::{VggEncoder, STREAM_BAND_BYTES};
use super::weights::{self, WeightError, WeightStorage};
use super::Pyramid;
use crate::gpu::conv::ConvTuning;
use crate::gpu::{resample, roma_post, transpose, DType, GpuContext, GpuError, Tensor};
use crate::imaging::{ImageF32, ImagingError, IMAGENET_MEAN, IMAGENET_STD};
use crate::model::dinov2::{DinoV2, ForwardOptions, ModelError};

/// Coarse resolution (h, w) of `roma_outdoor` / `roma_indoor` (model_zoo/__init__.py
/// `coarse_res = 560`), the size SCC-Loc's MINIMA-RoMa runs at.
pub const DEFAULT_COARSE: [usize; 2] = [560, 560];
/// Fine (upsample) resolution (h, w) of `roma_outdoor` (`upsample_res = 864`).
pub const DEFAULT_FINE: [usize; 2] = [864, 864];
/// Device storage of the matcher's conv and linear weights when none is asked for: as the file
/// stores them (an f16 checkpoint from `convert_roma.py --f16` stays f16, half the memory).
pub const DEFAULT_WEIGHT_STORAGE: WeightStorage = WeightStorage::AsStored;
/// `roma_model`: `symmetric = True`.
pub const DEFAULT_SYMMETRIC: bool = true;
/// `roma_model`: `attenuate_cert = True`.
pub const DEFAULT_ATTENUATE_CERT: bool = true;
/// matcher.py `match`: `factor = 0.5`, `cert_clamp = 0` (the attenuation
/// `factor · a · (a < cert_clamp)`; applied in `shaders/roma_post.wgsl::finalize`).
pub const ATTENUATION_FACTOR: f32 = 0.5;
/// The coarse size must be a multiple of DINOv2's patch (14, encoders.py reshapes the tokens
/// to `H // 14`) and of VGG's deepest stride (8).
pub const COARSE_MULTIPLE: usize = 56;
/// The fine size must be a multiple of VGG's deepest stride.
pub const FINE_MULTIPLE: usize = 8;
/// DINOv2's patch side (the stride-16 level is its token grid).
pub const PATCH: usize = 14;

/// Resolutions and options of the matcher. `Default`: the reference's (`roma_outdoor`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RomaConfig {
    /// Coarse pass size (h, w), pixels; multiples of [`COARSE_MULTIPLE`].
    pub coarse: [usize; 2],
    /// Fine pass size (h, w), pixels, multiples of [`FINE_MULTIPLE`]; `None` skips the fine
    /// pass (`upsample_preds = False`) and the warp is at the coarse size.
    pub fine: Option<[usize; 2]>,
    /// Match A→B and B→A in one batch and return both halves.
    pub symmetric: bool,
    /// Attenuate the final certainty by the coarse stride-16 certainty.
    pub attenuate_cert: bool,
}

impl Default for RomaConfig {
    fn default() -> Self {
        Self { coarse: DEFAULT_COARSE, fine: Some(DEFAULT_FINE), symmetric: DEFAULT_SYMMETRIC, attenuate_cert: DEFAULT_ATTENUATE_CERT }
    }
}

impl RomaConfig {
    /// Checks the sizes; the error names the field and the rule.
    pub fn validate(&self) -> Result<(), RomaError> {
        let [h, w] = self.coarse;
        if h == 0 || w == 0 || h % COARSE_MULTIPLE != 0 || w % COARSE_MULTIPLE != 0 {
            return Err(RomaError::Config { field: "coarse", message: format!("{h}x{w} must be positive multiples of 14 and 8 ({COARSE_MULTIPLE})") });
        }
        if let Some([fh, fw]) = self.fine {
            if fh == 0 || fw == 0 || fh % FINE_MULTIPLE != 0 || fw % FINE_MULTIPLE != 0 {
                return Err(RomaError::Config { field: "fine", message: format!("{fh}x{fw} must be positive multiples of {FINE_MULTIPLE}") });
            }
        }
        Ok(())
    }

    /// Size (h, w) of the returned warp: the fine size, or the coarse one without a fine pass.
    pub fn output_size(&self) -> [usize; 2] {
        self.fine.unwrap_or(self.coarse)
    }

    /// The fine pass's refiner `scale_factor`, `√(fine area / coarse area)` (matcher.py), 1
    /// without a fine pass.
    pub fn scale_factor(&self) -> f32 {
        match self.fine {
            Some([fh, fw]) => ((fh * fw) as f64 / (self.coarse[0] * self.coarse[1]) as f64).sqrt() as f32,
            None => 1.0,
        }
    }
}

/// What can go wrong loading or running the matcher.
#[derive(Debug, Error)]
pub enum RomaError {
    /// The weight file cannot be read.
    #[error("cannot read RoMa weights {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The weight file is not a converted RoMa checkpoint (missing or misshapen tensor).
    #[error("RoMa weights {path}: {source}")]
    Weights {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        source: WeightError,
    },
    /// The DINOv2 backbone does not produce the width `decoder.proj.16` takes.
    #[error(
        "RoMa weights {path}: decoder.proj.16 takes {expected}-channel DINOv2 tokens, but the DINOv2 backbone has width {found} (RoMa uses ViT-L/14, 1024)"
    )]
    DinoWidth {
        /// The RoMa weight file.
        path: PathBuf,
        /// Input channels of `decoder.proj.16.0.weight`.
        expected: usize,
        /// `embed_dim` of the backbone.
        found: usize,
    },
    /// The DINOv2 backbone's patch is not 14.
    #[error("DINOv2 patch size {found}: RoMa's stride-16 level needs patch {PATCH}")]
    DinoPatch {
        /// Patch size of the backbone.
        found: usize,
    },
    /// A configuration value is not usable.
    #[error("RoMa config {field}: {message}")]
    Config {
        /// Field of [`RomaConfig`].
        field: &'static str,
        /// The rule and the value.
        message: String,
    },
    /// An input image is not usable.
    #[error("image {which}: {source}")]
    Image {
        /// "A" or "B".
        which: &'static str,
        /// What is wrong.
        source: ImagingError,
    },
    /// The DINOv2 backbone failed.
    #[error("DINOv2: {0}")]
    Dino(#[from] ModelError),
    /// A kernel or the device failed.
    #[error(transparent)]
    Gpu(#[from] GpuError),
}

/// The dense result of [`RomaMatcher::match_images`], romatch's `(warp, certainty)`.
#[derive(Clone, Debug)]
pub struct RomaWarp {
    /// Rows h of the output grid (the fine size, or the coarse one without a fine pass).
    pub h: usize,
    /// Columns w of one image's grid; the arrays are `2w` wide when `symmetric`.
    pub w: usize,
    /// Whether the B→A half is present (columns w..2w).
    pub symmetric: bool,
    /// `[h, 2w or w, 4]` row-major: per cell `(xA, yA, xB, yB)` in normalised coordinates
    /// ([−1, 1], −1 and 1 the outer image edges, pixel centres at `−1 + (2i+1)/n`). Columns
    /// `0..w` are A's grid with where it lands in B; columns `w..2w` are where B's grid lands in
    /// A with B's grid. Pixel coordinates: `x_px = W/2·(x + 1)` for an image W pixels wide.
    pub warp: Vec<f32>,
    /// `[h, 2w or w]`: the match probability of each cell (0 where the warp left the image).
    pub certainty: Vec<f32>,
    /// Seconds per stage (the device is waited for at each stage's end): `preprocess`,
    /// `dinov2`, `vgg_coarse`, `decoder_coarse`, `vgg_fine`, `decoder_fine`, `finalize`
    /// (includes the read-back).
    pub stage_time_s: BTreeMap<String, f64>,
    /// Peak device bytes during the call (everything live on the context counts, the weights of
    /// RoMa and DINOv2 included); the context's own peak is left as if not reset.
    pub peak_device_bytes: u64,
}

/// Host copies of the intermediate results of one run ([`RomaMatcher::match_prepared`] with
/// `record = true`), named as the parity fixture names them: `coarse.feat.{s}`,
/// `coarse.{s}.flow` / `.certainty`, `fine.{s}.flow` / `.certainty`; `(shape, values)`.
pub type RomaStages = BTreeMap<String, (Vec<usize>, Vec<f32>)>;

/// The loaded matcher: VGG19-BN encoder, global matcher (GP + transformer decoder) and the
/// decoder's projections and refiners.
pub struct RomaMatcher {
    cfg: RomaConfig,
    path: PathBuf,
    vgg: VggEncoder,
    coarse: CoarseMatcher,
    decoder: Decoder,
    /// Input channels of `decoder.proj.16` (the DINOv2 width it expects).
    dino_width: usize,
    /// Binding limit of the VGG convs and pools ([`RomaMatcher::with_max_binding_bytes`]).
    conv_tuning: ConvTuning,
    /// VGG stages whose output map exceeds this run in row bands
    /// ([`RomaMatcher::with_stream_band_bytes`]).
    stream_band_bytes: Option<u64>,
    /// Projected VGG levels stored f16 ([`RomaMatcher::with_f16_pyramids`]).
    f16_pyramids: bool,
}

fn wait(ctx: &GpuContext, stage: &str, t0: Instant, times: &mut BTreeMap<String, f64>) -> Result<Instant, RomaError> {
    ctx.wait(stage)?;
    let now = Instant::now();
    times.insert(stage.to_string(), now.duration_since(t0).as_secs_f64());
    Ok(now)
}

/// `count` images of `x` `[B, ...]` from `start`, copied into a new tensor.
fn slice_batch(ctx: &GpuContext, x: &Tensor, start: usize, count: usize) -> Result<Tensor, RomaError> {
    let s = x.shape();
    let per = x.numel() / s[0].max(1);
    let mut shape = s.to_vec();
    shape[0] = count;
    let out = Tensor::empty(ctx, "roma batch slice", &shape, DType::F32)?;
    let mut b = ctx.batch();
    b.copy(x.buffer(), (start * per * 4) as u64, out.buffer(), 0, (count * per * 4) as u64);
    b.submit();
    Ok(out)
}

/// `[a; b]` of two `[1, ...]` tensors of one shape.
fn stack2(ctx: &GpuContext, a: &Tensor, b: &Tensor) -> Result<Tensor, GpuError> {
    let mut shape = a.shape().to_vec();
    shape[0] = 2;
    let per = (a.numel() * 4) as u64;
    let out = Tensor::empty(ctx, "roma image batch", &shape, DType::F32)?;
    let mut bt = ctx.batch();
    bt.copy(a.buffer(), 0, out.buffer(), 0, per);
    bt.copy(b.buffer(), 0, out.buffer(), per, per);
    bt.submit();
    Ok(out)
}

fn record(ctx: &GpuContext, stages: &mut Option<RomaStages>, name: String, t: &Tensor) -> Result<(), RomaError> {
    if let Some(s) = stages.as_mut() {
        s.insert(name, (t.shape().to_vec(), t.to_f32(ctx)?));
    }
    Ok(())
}

/// One image as romatch's `TupleResize` + `ToTensorScaled` give it, before `Normalize`:
/// RGB (grey replicated), rounded to 8 bits (romatch opens images as 8-bit PIL RGB), resized
/// to `h × w` by PIL's antialiased bicubic one axis at a time (horizontal, then vertical, as
/// PIL's two-pass resampler), each pass rounded to 8 bits and saturated as PIL's 8-bit path;
/// a pass whose size already matches is skipped, as PIL skips it. `[1, 3, h, w]`, values `k/255`.
///
/// PIL accumulates in 22-bit fixed point and we in f32, so a pixel whose exact value lies within
/// ~1e-4 of a rounding tie can land one level apart (the fixture test counts them).
pub fn prepare_image(ctx: &GpuContext, img: &ImageF32, h: usize, w: usize) -> Result<Tensor, ImagingError> {
    let t = roma_post::quantize_u8(ctx, &img.to_rgb().to_tensor(ctx)?)?;
    let t = if w != img.width { roma_post::quantize_u8(ctx, &resample::resize_antialias_bicubic(ctx, &t, img.height, w)?)? } else { t };
    let t = if h != img.height { roma_post::quantize_u8(ctx, &resample::resize_antialias_bicubic(ctx, &t, h, w)?)? } else { t };
    Ok(t)
}

/// ImageNet normalisation of a `[B, 3, H, W]` batch in [0, 1] (`TupleNormalize`).
pub fn normalize_batch(ctx: &GpuContext, x: &Tensor) -> Result<Tensor, GpuError> {
    resample::normalize_channels(ctx, x, &IMAGENET_MEAN, &IMAGENET_STD, f32::NEG_INFINITY, f32::INFINITY)
}

impl RomaMatcher {
    /// Loads a converted RoMa checkpoint (`weights-tools/convert_roma.py`; f32 or f16) for
    /// `cfg`, with the weights kept on the device as the file stores them
    /// ([`DEFAULT_WEIGHT_STORAGE`]: an f16 file stays f16). Errors name the file and the tensor.
    pub fn load(ctx: &GpuContext, roma_weights: &Path, cfg: RomaConfig) -> Result<Self, RomaError> {
        Self::load_with(ctx, roma_weights, cfg, DEFAULT_WEIGHT_STORAGE)
    }

    /// [`RomaMatcher::load`] with the device storage of the conv and linear weights chosen
    /// (`F16` rounds an f32 file's weights to f16 once at upload; biases, LayerNorms stay f32).
    pub fn load_with(ctx: &GpuContext, roma_weights: &Path, cfg: RomaConfig, storage: WeightStorage) -> Result<Self, RomaError> {
        cfg.validate()?;
        let path = roma_weights.to_path_buf();
        let bytes = std::fs::read(roma_weights).map_err(|source| RomaError::Io { path: path.clone(), source })?;
        Self::from_bytes_with(ctx, &bytes, &path, cfg, storage)
    }

    /// [`RomaMatcher::load`] from the file's bytes; `path` names it in errors.
    pub fn from_bytes(ctx: &GpuContext, bytes: &[u8], path: &Path, cfg: RomaConfig) -> Result<Self, RomaError> {
        Self::from_bytes_with(ctx, bytes, path, cfg, DEFAULT_WEIGHT_STORAGE)
    }

    /// [`RomaMatcher::load_with`] from the file's bytes; `path` names it in errors.
    pub fn from_bytes_with(ctx: &GpuContext, bytes: &[u8], path: &Path, cfg: RomaConfig, storage: WeightStorage) -> Result<Self, RomaError> {
        cfg.validate()?;
        let path = path.to_path_buf();
        let werr = |source| RomaError::Weights { path: path.clone(), source };
        let st = weights::parse(bytes).map_err(werr)?;
        let vgg = VggEncoder::from_safetensors_as(ctx, &st, storage).map_err(werr)?;
        let coarse = CoarseMatcher::from_safetensors_as(ctx, &st, storage).map_err(werr)?;
        let decoder = Decoder::load_as(ctx, &st, storage).map_err(werr)?;
        let proj16 = "decoder.proj.16.0.weight";
        let shape = st.tensor(proj16).map_err(|_| werr(WeightError::Missing { name: proj16.to_string() }))?.shape().to_vec();
        let dino_width = match shape.as_slice() {
            [_, cin, 1, 1] => *cin,
            _ => return Err(werr(WeightError::Shape { name: proj16.to_string(), expected: vec![0, 1024, 1, 1], found: shape })),
        };
        // f16 pyramids with f16 weights (the precision the paper's fp16 autocast run has).
        let f16_pyramids = decoder.projection(1).is_some_and(|p| p.weight_dtype() == DType::F16);
        Ok(Self { cfg, path, vgg, coarse, decoder, dino_width, conv_tuning: ConvTuning::default(), stream_band_bytes: Some(STREAM_BAND_BYTES), f16_pyramids })
    }

    /// Pretends bindings may hold at most `max_binding_bytes` (below the adapter's
    /// `max_storage_buffer_binding_size`; `None`: the adapter's): the VGG convs and pools then
    /// run in row bands and the refiners in batch chunks ([`super::decoder::DecoderOptions`]), as they do past
    /// the real limit (RoMa's fine pass at 864² on lavapipe). For tests of the splitting on
    /// small inputs; the projections' and refiners' own convs keep the adapter's limit.
    pub fn with_max_binding_bytes(mut self, max_binding_bytes: Option<u64>) -> Self {
        self.decoder.options.max_binding_bytes = max_binding_bytes;
        self.conv_tuning = ConvTuning { max_binding_bytes };
        self
    }

    /// VGG stages whose output map (one image) exceeds `bytes` run in row bands of about that
    /// size, so their full-resolution maps never exist ([`VggEncoder::forward_projected`];
    /// bit-identical). Default [`STREAM_BAND_BYTES`]; `None` runs every stage whole. Runs that
    /// record their stages (`match_prepared` with `record`) never stream: they read the raw
    /// levels.
    pub fn with_stream_band_bytes(mut self, bytes: Option<u64>) -> Self {
        self.stream_band_bytes = bytes;
        self
    }

    /// Stores the projected VGG levels (strides 1, 2, 4, 8 of both passes) as f16 on the
    /// device, half their memory (at 864² 147 MB → 73 MB per image): each value rounded to
    /// the nearest f16 as it is made, as PyTorch's fp16 autocast (the paper's setting) stores
    /// its conv outputs; the refiners widen them exactly as they read them and compute in f32.
    /// Default: on when the decoder's weights are stored f16 (`WeightStorage::F16`, or an f16
    /// file kept as stored), off with f32 weights (the f32 parity path). Levels of odd width
    /// stay f32 ([`VggEncoder::forward_projected`]).
    pub fn with_f16_pyramids(mut self, on: bool) -> Self {
        self.f16_pyramids = on;
        self
    }

    /// Row-band budget of the refiners (bytes of one band's concatenated input;
    /// [`super::decoder::DecoderOptions::refiner_band_bytes`]): `None` the default
    /// [`super::refiner::REFINER_BAND_BYTES`], `Some(u64::MAX)` whole maps. Bit-identical.
    pub fn with_refiner_band_bytes(mut self, bytes: Option<u64>) -> Self {
        self.decoder.options.refiner_band_bytes = bytes;
        self
    }

    /// Whether the projected VGG levels are stored f16 ([`RomaMatcher::with_f16_pyramids`]).
    pub fn f16_pyramids(&self) -> bool {
        self.f16_pyramids
    }

    /// The configuration.
    pub fn config(&self) -> &RomaConfig {
        &self.cfg
    }

    /// The global matcher (GP + transformer coordinate decoder).
    pub fn global_matcher(&self) -> &CoarseMatcher {
        &self.coarse
    }

    /// The decoder's projections and refiners.
    pub fn decoder(&self) -> &Decoder {
        &self.decoder
    }

    /// The DINOv2 width `decoder.proj.16` takes (1024 for ViT-L/14).
    pub fn dino_width(&self) -> usize {
        self.dino_width
    }

    /// Matches image A to image B (any sizes, grey or RGB, values in [0, 1]) with the DINOv2
    /// backbone `dino` (ViT-L/14 for the published weights): romatch's `match(im_A, im_B)`.
    pub fn match_images(&self, ctx: &GpuContext, dino: &DinoV2, a: &ImageF32, b: &ImageF32) -> Result<RomaWarp, RomaError> {
        self.check_dino(dino)?;
        // The call's own peak; an enclosing measurement (an evaluation's) is restored below.
        let outer_peak = ctx.alloc().peak_bytes();
        ctx.alloc().reset_peak();
        let t0 = Instant::now();
        let result = self.match_images_inner(ctx, dino, a, b, t0);
        let peak = ctx.alloc().peak_bytes();
        ctx.alloc().raise_peak(outer_peak);
        let mut warp = result?;
        warp.stage_time_s.insert("total".into(), t0.elapsed().as_secs_f64());
        warp.peak_device_bytes = peak;
        Ok(warp)
    }

    fn match_images_inner(&self, ctx: &GpuContext, dino: &DinoV2, a: &ImageF32, b: &ImageF32, t0: Instant) -> Result<RomaWarp, RomaError> {
        let mut times = BTreeMap::new();
        let prep = |size: [usize; 2]| -> Result<Tensor, RomaError> {
            let ta = prepare_image(ctx, a, size[0], size[1]).map_err(|source| RomaError::Image { which: "A", source })?;
            let tb = prepare_image(ctx, b, size[0], size[1]).map_err(|source| RomaError::Image { which: "B", source })?;
            Ok(normalize_batch(ctx, &stack2(ctx, &ta, &tb)?)?)
        };
        let coarse = prep(self.cfg.coarse)?;
        let fine = self.cfg.fine.map(prep).transpose()?;
        wait(ctx, "preprocess", t0, &mut times)?;
        // Handed over: each input is released once its VGG has read it.
        Ok(self.run(ctx, dino, coarse, fine, false, times)?.0)
    }

    /// The matcher from already prepared inputs: `coarse` `[2, 3, h, w]` and `fine`
    /// `[2, 3, H, W]` (A then B, ImageNet-normalised, at the configured sizes; `fine` required
    /// exactly when the configuration has a fine pass). With `record`, host copies of the
    /// intermediate results come back too (for parity tests; slow).
    pub fn match_prepared(
        &self,
        ctx: &GpuContext,
        dino: &DinoV2,
        coarse: &Tensor,
        fine: Option<&Tensor>,
        record: bool,
    ) -> Result<(RomaWarp, Option<RomaStages>), RomaError> {
        self.run(ctx, dino, coarse.clone(), fine.cloned(), record, BTreeMap::new())
    }

    fn check_dino(&self, dino: &DinoV2) -> Result<(), RomaError> {
        let dcfg = dino.config();
        if dcfg.embed_dim != self.dino_width {
            return Err(RomaError::DinoWidth { path: self.path.clone(), expected: self.dino_width, found: dcfg.embed_dim });
        }
        if dcfg.patch_size != PATCH {
            return Err(RomaError::DinoPatch { found: dcfg.patch_size });
        }
        Ok(())
    }

    fn check_input(&self, what: &'static str, x: Option<&Tensor>, size: Option<[usize; 2]>) -> Result<(), RomaError> {
        match (x, size) {
            (None, None) => Ok(()),
            (Some(x), Some([h, w])) if x.shape() == [2, 3, h, w] && x.dtype() == DType::F32 => Ok(()),
            (x, size) => Err(RomaError::Config {
                field: what,
                message: format!("input {:?} does not match the configured size {size:?} (expected f32 [2, 3, h, w], A then B)", x.map(|t| t.shape().to_vec())),
            }),
        }
    }

    /// The VGG pyramids of A and B (`x` `[2, 3, H, W]`, A then B) run one image at a time,
    /// each level projected by the decoder's `decoder.proj.{s}` as soon as its stage ends and
    /// the raw level dropped (the decoder reads the raw features only through the projections,
    /// romatch matcher.py `Decoder.forward`); `extra` (the DINOv2 stride-16 tokens of the
    /// batch) is projected per image too. Returns A's and B's projected pyramids (batch 1
    /// each). With `stages`, the raw levels are recorded as `{pass}.feat.{s}` of the batch (the
    /// fixture's encoder outputs).
    /// `x` is released once image B is sliced out of it (unless the caller holds it too).
    fn projected_pyramids(
        &self,
        ctx: &GpuContext,
        x: Tensor,
        extra: Option<(usize, Tensor)>,
        stages: &mut Option<RomaStages>,
        pass: &str,
    ) -> Result<(Pyramid, Pyramid), RomaError> {
        let (mut pa, mut pb) = (Pyramid::default(), Pyramid::default());
        let mut x = Some(x);
        for i in 0..2 {
            let img = match &x {
                Some(t) => slice_batch(ctx, t, i, 1)?,
                None => return Err(RomaError::Gpu(GpuError::Shape { op: "roma::RomaMatcher", message: "input released before image B".into() })),
            };
            if i == 1 {
                x = None;
            }
            let mut rec = Vec::new();
            if stages.is_none() {
                let pr =
                    |s: usize| self.decoder.projection(s).ok_or_else(|| GpuError::Shape { op: "roma::RomaMatcher", message: format!("no decoder.proj.{s}") });
                let projections = [pr(1)?, pr(2)?, pr(4)?, pr(8)?];
                let dst = if i == 0 { &mut pa } else { &mut pb };
                self.vgg.forward_projected(ctx, &img, &self.conv_tuning, projections, self.stream_band_bytes, self.f16_pyramids, |s, p| {
                    dst.levels.insert(s, p);
                    Ok(())
                })?;
                continue;
            }
            self.vgg.forward_each(ctx, &img, &self.conv_tuning, |s, level| {
                if stages.is_some() {
                    rec.push((s, level.shape().to_vec(), level.to_f32(ctx)?));
                }
                let p = self.decoder.project(ctx, s, level)?;
                if i == 0 {
                    pa.levels.insert(s, p)
                } else {
                    pb.levels.insert(s, p)
                };
                Ok(())
            })?;
            drop(img);
            if let Some(st) = stages.as_mut() {
                for (s, shape, v) in rec {
                    let e = st.entry(format!("{pass}.feat.{s}")).or_insert_with(|| (vec![0, shape[1], shape[2], shape[3]], Vec::new()));
                    e.0[0] += shape[0];
                    e.1.extend_from_slice(&v);
                }
            }
        }
        if let Some((s, t)) = extra {
            record(ctx, stages, format!("{pass}.feat.{s}"), &t)?;
            let (ta, tb) = (slice_batch(ctx, &t, 0, 1)?, slice_batch(ctx, &t, 1, 1)?);
            drop(t);
            pa.levels.insert(s, self.decoder.project(ctx, s, &ta)?);
            pb.levels.insert(s, self.decoder.project(ctx, s, &tb)?);
        }
        Ok((pa, pb))
    }

    /// The decoder on A's and B's projected pyramids ([`RomaMatcher::projected_pyramids`]):
    /// symmetric, `[A; B]` against `[B; A]` with the refiners one image at a time
    /// ([`Decoder::forward_projected_symmetric_per_image`]); else A against B.
    fn decode(
        &self,
        ctx: &GpuContext,
        (a, b): (Pyramid, Pyramid),
        init: DecoderInit<'_>,
        scale_factor: f32,
    ) -> Result<BTreeMap<usize, ScaleOutput>, RomaError> {
        Ok(if self.cfg.symmetric {
            self.decoder.forward_projected_symmetric_per_image(ctx, a, b, init, scale_factor)?
        } else {
            self.decoder.forward_projected(ctx, a, b, init, scale_factor)?
        })
    }

    /// Coarse pass, fine pass and finalisation on prepared inputs; stage times are added to
    /// `times`.
    /// The inputs are consumed, each released once its VGG pass has read it (when the caller
    /// holds no other handle).
    fn run(
        &self,
        ctx: &GpuContext,
        dino: &DinoV2,
        coarse: Tensor,
        fine: Option<Tensor>,
        record_stages: bool,
        mut times: BTreeMap<String, f64>,
    ) -> Result<(RomaWarp, Option<RomaStages>), RomaError> {
        let cfg = &self.cfg;
        cfg.validate()?;
        self.check_input("coarse", Some(&coarse), Some(cfg.coarse))?;
        self.check_input("fine", fine.as_ref(), cfg.fine)?;
        self.check_dino(dino)?;
        let dcfg = dino.config();
        let mut stages = record_stages.then(RomaStages::new);
        let mut t = Instant::now();

        // Coarse pyramid of [A; B]: DINOv2 tokens at "16", VGG at 1..8.
        let tokens = dino.forward(ctx, &coarse, &ForwardOptions::default())?;
        let (gh, gw) = tokens.grid;
        let f16 = transpose::tokens_to_nchw(ctx, &tokens.x_norm_patchtokens, 0, dcfg.embed_dim, gh, gw)?;
        drop(tokens);
        t = wait(ctx, "dinov2", t, &mut times)?;
        let pyr = self.projected_pyramids(ctx, coarse, Some((16, f16)), &mut stages, "coarse")?;
        t = wait(ctx, "vgg_coarse", t, &mut times)?;
        let coarse_out = self.decode(ctx, pyr, DecoderInit::Global(&self.coarse), 1.0)?;
        t = wait(ctx, "decoder_coarse", t, &mut times)?;
        record_scales(ctx, &mut stages, "coarse", &coarse_out)?;
        // What the rest reads: the stride-1 result (the fine pass's start, or the output) and
        // the stride-16 certainty (the attenuation).
        let mut coarse_out = coarse_out;
        coarse_out.retain(|&s, _| s == 1 || s == 16);

        // Fine pass: VGG only, refiners 8..1 from the coarse stride-1 result.
        let fine_out = match fine {
            Some(xf) => {
                // The coarse stride-1 result resized to the fine stride-8 grid (what the decoder
                // does first; its own resize is then to the same size, an exact copy), so the
                // 560² maps are released before the fine pass.
                let c1 = coarse_out.remove(&1).ok_or_else(|| missing_scale("coarse", 1))?;
                let [fh, fw] = cfg.fine.unwrap_or(cfg.coarse);
                let (h8, w8) = (fh / 8, fw / 8);
                let (flow8, cert8) = (resample::bilinear(ctx, &c1.flow, h8, w8)?, resample::bilinear(ctx, &c1.certainty, h8, w8)?);
                drop(c1);
                let pyr = self.projected_pyramids(ctx, xf, None, &mut None, "fine")?;
                t = wait(ctx, "vgg_fine", t, &mut times)?;
                let out = self.decode(ctx, pyr, DecoderInit::Upsample { flow: &flow8, certainty: &cert8 }, cfg.scale_factor())?;
                drop((flow8, cert8));
                t = wait(ctx, "decoder_fine", t, &mut times)?;
                record_scales(ctx, &mut stages, "fine", &out)?;
                Some(out)
            }
            None => None,
        };

        // Attenuation, sigmoid, out-of-image rule, clamp, layout.
        let [oh, ow] = cfg.output_size();
        let finest = match &fine_out {
            Some(f) => f.get(&1).ok_or_else(|| missing_scale("fine", 1))?,
            None => coarse_out.get(&1).ok_or_else(|| missing_scale("coarse", 1))?,
        };
        let att = if cfg.attenuate_cert {
            let c16 = coarse_out.get(&16).ok_or_else(|| missing_scale("coarse", 16))?;
            Some(resample::bilinear(ctx, &c16.certainty, oh, ow)?)
        } else {
            None
        };
        let (warp, cert) = roma_post::finalize(ctx, &finest.flow, &finest.certainty, att.as_ref())?;
        let warp = warp.to_f32(ctx)?;
        let certainty = cert.to_f32(ctx)?;
        wait(ctx, "finalize", t, &mut times)?;
        let out = RomaWarp { h: oh, w: ow, symmetric: cfg.symmetric, warp, certainty, stage_time_s: times, peak_device_bytes: ctx.alloc().peak_bytes() };
        Ok((out, stages))
    }
}

fn missing_scale(pass: &str, s: usize) -> RomaError {
    RomaError::Gpu(GpuError::Shape { op: "roma::RomaMatcher", message: format!("the decoder's {pass} pass returned no stride {s}") })
}

fn record_scales(ctx: &GpuContext, stages: &mut Option<RomaStages>, pass: &str, out: &BTreeMap<usize, ScaleOutput>) -> Result<(), RomaError> {
    if stages.is_none() {
        return Ok(());
    }
    for (s, o) in out {
        record(ctx, stages, format!("{pass}.{s}.flow"), &o.flow)?;
        record(ctx, stages, format!("{pass}.{s}.certainty"), &o.certainty)?;
    }
    Ok(())
}
