//! RoMa's coarse global matcher, the stride-16 stage of the decoder (romatch `matcher.py` `GP`
//! with `CosKernel`, `transformer/__init__.py` `TransformerDecoder` over romatch's `Block`,
//! `utils.py` `cls_to_flow_refine`; widths in `model_zoo/roma_models.py`).
//!
//! 1. Gaussian process ([`CoarseMatcher::gp_forward`]): with `x` the projected stride-16
//!    features of A and `y` those of B as tokens, `K(x, y) = exp((cos(x, y) − 1) / T)` with the
//!    cosine `x·y / (|x|·|y| + eps)`, the Fourier basis `f = cos(8π·pos_conv(grid))` of B's cell
//!    centres, and the posterior mean `μ = K_xy (K_yy + σ I)⁻¹ f`, solved by a GPU Cholesky
//!    factorisation (never an explicit inverse; the reference inverts, same result up to
//!    rounding). `no_cov` is true in RoMa, so μ is the whole GP output.
//! 2. Coordinate decoder ([`CoarseMatcher::decoder_logits`]): tokens of `cat(μ, features of A)`
//!    (written straight into one token matrix at channel offsets), pre-norm transformer blocks
//!    `x += proj(attn(LN1 x)); x += fc2(GELU(fc1(LN2 x)))`, `to_out` to `res² + 1` logits per
//!    cell: `res²` anchor classes and a certainty logit.
//! 3. [`cls_to_flow`]: softmax over the anchors, argmax, the probability-weighted mean of the
//!    argmax and its four flat neighbours' anchor coordinates.

use safetensors::SafeTensors;

use super::weights::{self, WeightError, WeightStorage};
use super::GlobalMatcher;
use crate::gpu::attention::attention_qkv;
use crate::gpu::cholesky::{cholesky_in_place, cholesky_solve_in_place};
use crate::gpu::elementwise::add;
use crate::gpu::matmul::{matmul, MatmulOpts};
use crate::gpu::norm::layernorm;
use crate::gpu::roma_coarse::{cls_to_flow_tokens, cos_kernel_in_place, row_norms};
use crate::gpu::transpose::{nchw_to_tokens, nchw_to_tokens_into, tokens_to_nchw};
use crate::gpu::{DType, GpuContext, GpuError, GpuResult, Tensor};

/// Attention heads of the coordinate decoder's blocks (roma_models.py
/// `Block(decoder_dim, 8, attn_class=MemEffAttention)`); not recoverable from the weights.
pub const DECODER_HEADS: usize = 8;
/// LayerNorm eps of the decoder blocks: romatch `Block`'s `norm_layer` is `nn.LayerNorm` with
/// its default 1e-5 (DINOv2 itself uses 1e-6).
pub const DECODER_LN_EPS: f32 = 1e-5;
/// Cosine-kernel temperature T (roma_models.py `kernel_temperature = 0.2`, not learnt).
pub const GP_TEMPERATURE: f32 = 0.2;
/// Observation noise σ added to `K_yy`'s diagonal (matcher.py `GP(sigma_noise=0.1)` default).
pub const GP_SIGMA_NOISE: f32 = 0.1;
/// eps added to the product of the norms in the cosine (matcher.py `CosKernel.__call__(eps=1e-6)`).
pub const COS_KERNEL_EPS: f32 = 1e-6;
/// Frequency of the Fourier basis `cos(FOURIER_FREQ · pos_conv(grid))` (matcher.py
/// `project_to_basis`: `8 * math.pi`).
pub const FOURIER_FREQ: f64 = 8.0 * std::f64::consts::PI;
/// Weight-name prefix of the stride-16 GP.
pub const GP_PREFIX: &str = "decoder.gps.16";
/// Weight-name prefix of the coordinate decoder.
pub const DECODER_PREFIX: &str = "decoder.embedding_decoder";

/// One pre-norm transformer block of the decoder (romatch `Block`: no layer scale, qkv without
/// bias in RoMa, MLP ratio 4 with exact GELU).
struct DecoderBlock {
    norm1: (Tensor, Tensor),
    qkv_w: Tensor,
    qkv_b: Option<Tensor>,
    proj: (Tensor, Tensor),
    norm2: (Tensor, Tensor),
    fc1: (Tensor, Tensor),
    fc2: (Tensor, Tensor),
}

/// The stride-16 GP and coordinate decoder of RoMa on the device.
pub struct CoarseMatcher {
    /// `pos_conv` weight `[gp_dim, 2]` (1×1 conv; input channel 0 is x, 1 is y) and bias.
    pos_w: Vec<f32>,
    pos_b: Vec<f32>,
    gp_dim: usize,
    dim: usize,
    res: usize,
    blocks: Vec<DecoderBlock>,
    to_out: (Tensor, Tensor),
}

fn shape_is(want: Vec<usize>) -> impl Fn(&[usize]) -> Option<Vec<usize>> {
    move |s: &[usize]| (s != want.as_slice()).then(|| want.clone())
}

fn shape_err(message: String) -> GpuError {
    GpuError::Shape { op: "roma coarse matcher", message }
}

/// Linear-layer pair `(weight [out, inp], bias [out])` under `name`; the weight stored per
/// `storage` (the matmul reads f16 `b` operands), the bias f32.
fn linear(ctx: &GpuContext, st: &SafeTensors<'_>, name: &str, out: usize, inp: usize, storage: WeightStorage) -> Result<(Tensor, Tensor), WeightError> {
    Ok((
        weights::upload_weight(ctx, st, &format!("{name}.weight"), storage, shape_is(vec![out, inp]))?,
        weights::upload(ctx, st, &format!("{name}.bias"), shape_is(vec![out]))?,
    ))
}

fn first_dim(st: &SafeTensors<'_>, name: &str, rank: usize) -> Result<usize, WeightError> {
    let (shape, _) = weights::read_f32(st, name)?;
    match shape.first() {
        Some(&d) if shape.len() == rank && d > 0 => Ok(d),
        _ => Err(WeightError::Shape { name: name.to_string(), expected: vec![0; rank], found: shape }),
    }
}

/// Cell centres `linspace(−1 + 1/n, 1 − 1/n, n)` (the reference's coarse grid), value `i`.
fn centre(i: usize, n: usize) -> f64 {
    -1.0 + (2 * i + 1) as f64 / n as f64
}

impl CoarseMatcher {
    /// Loads `decoder.gps.16.pos_conv.*` and `decoder.embedding_decoder.*` (reference state_dict
    /// names, as weights-tools/convert_roma.py copies them). gp_dim, the decoder width, the
    /// block count and the anchor resolution `res` (`to_out` has `res² + 1` outputs) are read
    /// from the file; every shape is checked against them (full RoMa: gp_dim 512, width 1024,
    /// 5 blocks, res 64). The heads are [`DECODER_HEADS`].
    pub fn from_safetensors(ctx: &GpuContext, st: &SafeTensors<'_>) -> Result<Self, WeightError> {
        Self::from_safetensors_as(ctx, st, WeightStorage::F32)
    }

    /// [`CoarseMatcher::from_safetensors`] with the linear weights (qkv, proj, fc1, fc2,
    /// to_out) kept as `storage` says; biases, LayerNorms and the host-side `pos_conv` f32.
    pub fn from_safetensors_as(ctx: &GpuContext, st: &SafeTensors<'_>, storage: WeightStorage) -> Result<Self, WeightError> {
        let pos_name = format!("{GP_PREFIX}.pos_conv.weight");
        let gp_dim = first_dim(st, &pos_name, 4)?;
        let (shape, pos_w) = weights::read_f32(st, &pos_name)?;
        if shape != [gp_dim, 2, 1, 1] {
            return Err(WeightError::Shape { name: pos_name, expected: vec![gp_dim, 2, 1, 1], found: shape });
        }
        let bias_name = format!("{GP_PREFIX}.pos_conv.bias");
        let (shape, pos_b) = weights::read_f32(st, &bias_name)?;
        if shape != [gp_dim] {
            return Err(WeightError::Shape { name: bias_name, expected: vec![gp_dim], found: shape });
        }
        let out_name = format!("{DECODER_PREFIX}.to_out.weight");
        let (out_shape, _) = weights::read_f32(st, &out_name)?;
        let (n_out, dim) = match out_shape[..] {
            [o, d] if o >= 5 => (o, d),
            _ => return Err(WeightError::Shape { name: out_name, expected: vec![4097, 1024], found: out_shape }),
        };
        let res = ((n_out - 1) as f64).sqrt().round() as usize;
        if res * res + 1 != n_out {
            return Err(WeightError::Shape { name: out_name, expected: vec![res * res + 1, dim], found: out_shape });
        }
        // The feature half of the decoder input must be non-empty and the heads must split the
        // width into the attention kernel's head sizes (multiples of 4).
        if dim <= gp_dim || dim % DECODER_HEADS != 0 || !(dim / DECODER_HEADS).is_multiple_of(4) {
            let want = (gp_dim + DECODER_HEADS * 4).div_ceil(DECODER_HEADS * 4) * DECODER_HEADS * 4;
            return Err(WeightError::Shape { name: out_name, expected: vec![n_out, want], found: out_shape });
        }
        let to_out = linear(ctx, st, &format!("{DECODER_PREFIX}.to_out"), n_out, dim, storage)?;
        let mut blocks = Vec::new();
        loop {
            let p = format!("{DECODER_PREFIX}.blocks.{}", blocks.len());
            if st.tensor(&format!("{p}.norm1.weight")).is_err() {
                break;
            }
            let vec_d = |n: &str| weights::upload(ctx, st, &format!("{p}.{n}"), shape_is(vec![dim]));
            let hidden = first_dim(st, &format!("{p}.mlp.fc1.weight"), 2)?;
            let qkv_b = match st.tensor(&format!("{p}.attn.qkv.bias")) {
                Ok(_) => Some(weights::upload(ctx, st, &format!("{p}.attn.qkv.bias"), shape_is(vec![3 * dim]))?),
                Err(_) => None,
            };
            blocks.push(DecoderBlock {
                norm1: (vec_d("norm1.weight")?, vec_d("norm1.bias")?),
                qkv_w: weights::upload_weight(ctx, st, &format!("{p}.attn.qkv.weight"), storage, shape_is(vec![3 * dim, dim]))?,
                qkv_b,
                proj: linear(ctx, st, &format!("{p}.attn.proj"), dim, dim, storage)?,
                norm2: (vec_d("norm2.weight")?, vec_d("norm2.bias")?),
                fc1: linear(ctx, st, &format!("{p}.mlp.fc1"), hidden, dim, storage)?,
                fc2: linear(ctx, st, &format!("{p}.mlp.fc2"), dim, hidden, storage)?,
            });
        }
        if blocks.is_empty() {
            return Err(WeightError::Missing { name: format!("{DECODER_PREFIX}.blocks.0.norm1.weight") });
        }
        Ok(Self { pos_w, pos_b, gp_dim, dim, res, blocks, to_out })
    }

    /// Channels of the GP output (RoMa: 512).
    pub fn gp_dim(&self) -> usize {
        self.gp_dim
    }

    /// Channels of the projected features the decoder concatenates after the GP output
    /// (decoder width − gp_dim; RoMa: 512).
    pub fn feat_dim(&self) -> usize {
        self.dim - self.gp_dim
    }

    /// Width of the decoder tokens (RoMa: 1024).
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Number of transformer blocks (RoMa: 5).
    pub fn num_blocks(&self) -> usize {
        self.blocks.len()
    }

    /// Anchors per side of the classification grid (RoMa: `cls_to_coord_res` 64).
    pub fn res(&self) -> usize {
        self.res
    }

    /// The Fourier basis `cos(8π·pos_conv(grid))` of an `h × w` grid of cell centres, token-major
    /// `[h·w, gp_dim]` (token `r·w + c`), computed on the host in f64.
    pub fn pos_enc(&self, h: usize, w: usize) -> Vec<f32> {
        let mut f = Vec::with_capacity(h * w * self.gp_dim);
        for r in 0..h {
            for c in 0..w {
                let (x, y) = (centre(c, w), centre(r, h));
                for d in 0..self.gp_dim {
                    let v = self.pos_w[2 * d] as f64 * x + self.pos_w[2 * d + 1] as f64 * y + self.pos_b[d] as f64;
                    f.push((FOURIER_FREQ * v).cos() as f32);
                }
            }
        }
        f
    }

    /// The GP posterior mean `[B, gp_dim, h1, w1]` of A's cells given the projected features
    /// `f_a` `[B, C, h1, w1]` and `f_b` `[B, C, h2, w2]` (any C; RoMa: 512).
    pub fn gp_forward(&self, ctx: &GpuContext, f_a: &Tensor, f_b: &Tensor) -> GpuResult<Tensor> {
        let (sa, sb) = (f_a.shape(), f_b.shape());
        let (b, c, h1, w1, h2, w2) = match (sa, sb) {
            (&[b, c, h1, w1], &[bb, cb, h2, w2]) if b == bb && c == cb && f_a.dtype() == DType::F32 && f_b.dtype() == DType::F32 => (b, c, h1, w1, h2, w2),
            _ => return Err(shape_err(format!("gp: f_a {sa:?} and f_b {sb:?} must be f32 [B, C, h, w] with the same B and C"))),
        };
        if b * c * h1 * w1 * h2 * w2 == 0 {
            return Err(shape_err(format!("gp: empty input f_a {sa:?}, f_b {sb:?}")));
        }
        let (n2, d) = (h2 * w2, self.gp_dim);
        let x = nchw_to_tokens(ctx, f_a)?;
        let y = nchw_to_tokens(ctx, f_b)?;
        let (nx, ny) = (row_norms(ctx, &x)?, row_norms(ctx, &y)?);
        let bt = MatmulOpts { trans_b: true, gelu: false };
        let k_yy = matmul(ctx, &y, &y, None, &bt)?;
        cos_kernel_in_place(ctx, &k_yy, &ny, &ny, GP_TEMPERATURE, COS_KERNEL_EPS, GP_SIGMA_NOISE)?;
        let k_xy = matmul(ctx, &x, &y, None, &bt)?;
        cos_kernel_in_place(ctx, &k_xy, &nx, &ny, GP_TEMPERATURE, COS_KERNEL_EPS, 0.0)?;
        drop((x, y, nx, ny));
        let f = Tensor::from_f32(ctx, "gp basis", &[n2, d], &self.pos_enc(h2, w2))?;
        let l = Tensor::empty(ctx, "gp cholesky", &[n2, n2], DType::F32)?;
        let sol = Tensor::empty(ctx, "gp solve", &[n2, d], DType::F32)?;
        let coef = Tensor::empty(ctx, "gp (K_yy + sI)^-1 f", &[b, n2, d], DType::F32)?;
        let (kb, fb) = ((n2 * n2 * 4) as u64, (n2 * d * 4) as u64);
        for bi in 0..b as u64 {
            let mut batch = ctx.batch();
            batch.copy(k_yy.buffer(), bi * kb, l.buffer(), 0, kb);
            batch.copy(f.buffer(), 0, sol.buffer(), 0, fb);
            batch.submit();
            cholesky_in_place(ctx, &l)?;
            cholesky_solve_in_place(ctx, &l, &sol)?;
            let mut batch = ctx.batch();
            batch.copy(sol.buffer(), 0, coef.buffer(), bi * fb, fb);
            batch.submit();
        }
        drop((k_yy, l, sol, f));
        let mu = matmul(ctx, &k_xy, &coef, None, &MatmulOpts::default())?;
        tokens_to_nchw(ctx, &mu, 0, d, h1, w1)
    }

    /// The decoder's logits in token layout `[B, h·w, res² + 1]` (anchor classes in columns
    /// `0..res²`, the certainty logit last) from the GP output `gp` `[B, gp_dim, h, w]` and A's
    /// projected features `f_a` `[B, feat_dim, h, w]`.
    pub fn decoder_logits(&self, ctx: &GpuContext, gp: &Tensor, f_a: &Tensor) -> GpuResult<Tensor> {
        let (sg, sf) = (gp.shape(), f_a.shape());
        let (b, h, w) = match (sg, sf) {
            (&[b, cg, h, w], &[bf, cf, hf, wf]) if b == bf && h == hf && w == wf && cg == self.gp_dim && cf == self.feat_dim() && b * h * w > 0 => (b, h, w),
            _ => return Err(shape_err(format!("decoder: gp {sg:?} and f_a {sf:?} must be [B, {}, h, w] and [B, {}, h, w]", self.gp_dim, self.feat_dim()))),
        };
        let mut x = Tensor::empty(ctx, "decoder tokens", &[b, h * w, self.dim], DType::F32)?;
        nchw_to_tokens_into(ctx, gp, &x, 0)?;
        nchw_to_tokens_into(ctx, f_a, &x, self.gp_dim)?;
        let bt = MatmulOpts { trans_b: true, gelu: false };
        for blk in &self.blocks {
            let hn = layernorm(ctx, &x, &blk.norm1.0, &blk.norm1.1, DECODER_LN_EPS)?;
            let qkv = matmul(ctx, &hn, &blk.qkv_w, blk.qkv_b.as_ref(), &bt)?;
            drop(hn);
            let a = attention_qkv(ctx, &qkv, DECODER_HEADS, None)?;
            drop(qkv);
            let o = matmul(ctx, &a, &blk.proj.0, Some(&blk.proj.1), &bt)?;
            drop(a);
            x = add(ctx, &x, &o, 1.0)?;
            drop(o);
            let hn = layernorm(ctx, &x, &blk.norm2.0, &blk.norm2.1, DECODER_LN_EPS)?;
            let hid = matmul(ctx, &hn, &blk.fc1.0, Some(&blk.fc1.1), &MatmulOpts { trans_b: true, gelu: true })?;
            drop(hn);
            let f = matmul(ctx, &hid, &blk.fc2.0, Some(&blk.fc2.1), &bt)?;
            drop(hid);
            x = add(ctx, &x, &f, 1.0)?;
        }
        matmul(ctx, &x, &self.to_out.0, Some(&self.to_out.1), &bt)
    }

    /// Splits token-layout logits `[B, h·w, res² + 1]` into the reference's NCHW class logits
    /// `[B, res², h, w]` and certainty logits `[B, 1, h, w]`.
    pub fn split_logits(&self, ctx: &GpuContext, logits: &Tensor, h: usize, w: usize) -> GpuResult<(Tensor, Tensor)> {
        let classes = self.res * self.res;
        Ok((tokens_to_nchw(ctx, logits, 0, classes, h, w)?, tokens_to_nchw(ctx, logits, classes, 1, h, w)?))
    }
}

/// `cls_to_flow_refine` of NCHW class logits `cls` `[B, res², h, w]` (res from the channel
/// count, which must be a square): the flow `[B, 2, h, w]`; see
/// [`crate::gpu::roma_coarse::cls_to_flow_tokens`].
pub fn cls_to_flow(ctx: &GpuContext, cls: &Tensor) -> GpuResult<Tensor> {
    let (c, h, w) = match *cls.shape() {
        [_, c, h, w] => (c, h, w),
        _ => return Err(shape_err(format!("cls_to_flow: cls must be [B, res^2, h, w], got {:?}", cls.shape()))),
    };
    let res = (c as f64).sqrt().round() as usize;
    if res * res != c {
        return Err(shape_err(format!("cls_to_flow: {c} classes is not a square number")));
    }
    let t = nchw_to_tokens(ctx, cls)?;
    cls_to_flow_tokens(ctx, &t, res, h, w)
}

impl GlobalMatcher for CoarseMatcher {
    fn global_match(&self, ctx: &GpuContext, f_a: &Tensor, f_b: &Tensor) -> GpuResult<(Tensor, Tensor)> {
        let gp = self.gp_forward(ctx, f_a, f_b)?;
        let logits = self.decoder_logits(ctx, &gp, f_a)?;
        drop(gp);
        let (h, w) = (f_a.shape()[2], f_a.shape()[3]);
        let flow = cls_to_flow_tokens(ctx, &logits, self.res, h, w)?;
        let classes = self.res * self.res;
        let certainty = tokens_to_nchw(ctx, &logits, classes, 1, h, w)?;
        Ok((flow, certainty))
    }
}
