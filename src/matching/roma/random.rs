//! Random RoMa matcher weights in the converted layout of `weights-tools/convert_roma.py`
//! (BatchNorm folded: every folded conv has a bias, no BatchNorm tensors), for benchmarks and
//! smoke tests without the real checkpoint. The widths default to the full-size model of
//! romatch/models/model_zoo/roma_models.py `roma_model` ([`RomaWidths::full`]).

use std::collections::HashMap;

use thiserror::Error;

use crate::util::rng::Rng;

/// torchvision vgg19_bn `features[:40]` indices of the 3×3 convs (convert_roma.py `VGG_CONVS`).
pub const VGG_CONVS: [usize; 12] = [0, 3, 7, 10, 14, 17, 20, 23, 27, 30, 33, 36];
/// Decoder scales, coarse to fine (roma_models.py `scales=["16", "8", "4", "2", "1"]`).
pub const SCALES: [usize; 5] = [16, 8, 4, 2, 1];
/// Depthwise kernel of the refiner blocks (roma_models.py `kernel_size = 5`).
pub const REFINER_KERNEL: usize = 5;
/// Flow (2) + certainty (1) outputs of each refiner (roma_models.py `2 + 1`).
pub const REFINER_OUT: usize = 3;

/// One ConvRefiner's widths.
#[derive(Clone, Debug, PartialEq)]
pub struct RefinerWidths {
    /// Scale (stride) it refines at.
    pub scale: usize,
    /// Displacement embedding channels (`displacement_emb_dim`).
    pub disp_emb_dim: usize,
    /// Local correlation radius (`local_corr_radius`), `None` without correlation.
    pub local_corr_radius: Option<usize>,
    /// Hidden blocks after `block1` (`hidden_blocks`).
    pub hidden_blocks: usize,
}

/// The widths of a RoMa matcher (what convert_roma.py infers and writes as `config`).
#[derive(Clone, Debug, PartialEq)]
pub struct RomaWidths {
    /// Output channels of the 12 VGG19-BN convs.
    pub vgg_channels: [usize; 12],
    /// `(scale, in, out)` of each `decoder.proj.{scale}` 1×1 conv.
    pub proj: [(usize, usize, usize); 5],
    /// GP posterior channels (`gp_dim`).
    pub gp_dim: usize,
    /// Transformer blocks of the coordinate decoder.
    pub decoder_blocks: usize,
    /// Attention heads of each block.
    pub decoder_heads: usize,
    /// MLP hidden width of each block (`mlp_ratio` 4 × dim).
    pub decoder_mlp_hidden: usize,
    /// Anchor grid side of the classifier (`cls_to_coord_res`).
    pub cls_to_coord_res: usize,
    /// The refiners, coarse to fine.
    pub refiners: [RefinerWidths; 5],
}

impl RomaWidths {
    /// The full-size RoMa of roma_models.py (`gp_dim = feat_dim = 512`, 5 decoder blocks of
    /// 1024 with 8 heads, `cls_to_coord_res = 64`, refiner embeddings 128/64/32/16/6 and
    /// correlation radii 7/3/2 at strides 16/8/4).
    pub fn full() -> Self {
        let r = |scale, disp_emb_dim, local_corr_radius| RefinerWidths { scale, disp_emb_dim, local_corr_radius, hidden_blocks: 8 };
        Self {
            vgg_channels: [64, 64, 128, 128, 256, 256, 256, 256, 512, 512, 512, 512],
            proj: [(16, 1024, 512), (8, 512, 512), (4, 256, 256), (2, 128, 64), (1, 64, 9)],
            gp_dim: 512,
            decoder_blocks: 5,
            decoder_heads: 8,
            decoder_mlp_hidden: 4 * 1024,
            cls_to_coord_res: 64,
            refiners: [r(16, 128, Some(7)), r(8, 64, Some(3)), r(4, 32, Some(2)), r(2, 16, None), r(1, 6, None)],
        }
    }

    /// Width of the decoder tokens: GP posterior + projected stride-16 features.
    pub fn decoder_dim(&self) -> usize {
        self.gp_dim + self.proj[0].2
    }

    /// Channels of the refiner at `scale`: both images' projected features, the displacement
    /// embedding and the (2r+1)² correlation window.
    pub fn refiner_channels(&self, rf: &RefinerWidths) -> usize {
        let feat = self.proj.iter().find(|p| p.0 == rf.scale).map(|p| p.2).unwrap_or(0);
        2 * feat + rf.disp_emb_dim + rf.local_corr_radius.map(|r| (2 * r + 1) * (2 * r + 1)).unwrap_or(0)
    }

    /// Every tensor of the converted file, `(name, shape)`, in convert_roma.py's names.
    pub fn tensor_shapes(&self) -> Vec<(String, Vec<usize>)> {
        let mut t = Vec::new();
        let conv = |t: &mut Vec<(String, Vec<usize>)>, name: String, o: usize, i: usize, k: usize| {
            t.push((format!("{name}.weight"), vec![o, i, k, k]));
            t.push((format!("{name}.bias"), vec![o]));
        };
        let mut cin = 3;
        for (c, &o) in VGG_CONVS.iter().zip(&self.vgg_channels) {
            conv(&mut t, format!("encoder.cnn.layers.{c}"), o, cin, 3);
            cin = o;
        }
        for &(s, i, o) in &self.proj {
            conv(&mut t, format!("decoder.proj.{s}.0"), o, i, 1);
        }
        conv(&mut t, "decoder.gps.16.pos_conv".into(), self.gp_dim, 2, 1);
        let (d, hid) = (self.decoder_dim(), self.decoder_mlp_hidden);
        for b in 0..self.decoder_blocks {
            let p = format!("decoder.embedding_decoder.blocks.{b}");
            for (n, s) in [
                ("norm1.weight", vec![d]),
                ("norm1.bias", vec![d]),
                ("attn.qkv.weight", vec![3 * d, d]),
                ("attn.proj.weight", vec![d, d]),
                ("attn.proj.bias", vec![d]),
                ("norm2.weight", vec![d]),
                ("norm2.bias", vec![d]),
                ("mlp.fc1.weight", vec![hid, d]),
                ("mlp.fc1.bias", vec![hid]),
                ("mlp.fc2.weight", vec![d, hid]),
                ("mlp.fc2.bias", vec![d]),
            ] {
                t.push((format!("{p}.{n}"), s));
            }
        }
        let r2 = self.cls_to_coord_res * self.cls_to_coord_res + 1;
        t.push(("decoder.embedding_decoder.to_out.weight".into(), vec![r2, d]));
        t.push(("decoder.embedding_decoder.to_out.bias".into(), vec![r2]));
        for rf in &self.refiners {
            let p = format!("decoder.conv_refiner.{}", rf.scale);
            let c = self.refiner_channels(rf);
            let blocks = std::iter::once("block1".to_string()).chain((0..rf.hidden_blocks).map(|j| format!("hidden_blocks.{j}")));
            for blk in blocks {
                conv(&mut t, format!("{p}.{blk}.0"), c, 1, REFINER_KERNEL);
                conv(&mut t, format!("{p}.{blk}.3"), c, c, 1);
            }
            conv(&mut t, format!("{p}.out_conv"), REFINER_OUT, c, 1);
            conv(&mut t, format!("{p}.disp_emb"), rf.disp_emb_dim, 2, 1);
        }
        t
    }

    /// Number of parameters.
    pub fn parameters(&self) -> usize {
        self.tensor_shapes().iter().map(|(_, s)| s.iter().product::<usize>()).sum()
    }

    /// The `config` metadata convert_roma.py writes (same keys), as JSON.
    pub fn config_json(&self, dtype: &str) -> serde_json::Value {
        let proj: serde_json::Map<String, serde_json::Value> =
            self.proj.iter().map(|&(s, i, o)| (s.to_string(), serde_json::json!({ "in": i, "out": o }))).collect();
        let refiners: serde_json::Map<String, serde_json::Value> = self
            .refiners
            .iter()
            .map(|rf| {
                (
                    rf.scale.to_string(),
                    serde_json::json!({
                        "channels": self.refiner_channels(rf), "disp_emb_dim": rf.disp_emb_dim,
                        "local_corr_radius": rf.local_corr_radius, "hidden_blocks": rf.hidden_blocks, "out": REFINER_OUT
                    }),
                )
            })
            .collect();
        serde_json::json!({
            "vgg_channels": self.vgg_channels, "proj": proj, "gp_dim": self.gp_dim, "decoder_dim": self.decoder_dim(),
            "decoder_blocks": self.decoder_blocks, "decoder_heads": self.decoder_heads,
            "decoder_mlp_hidden": self.decoder_mlp_hidden, "cls_to_coord_res": self.cls_to_coord_res,
            "refiners": refiners, "dtype": dtype, "bn_eps": 1e-5, "source": "random (scc_loc::matching::roma::random)",
        })
    }
}

/// Failure to build the random file.
#[derive(Debug, Error)]
pub enum RandomWeightsError {
    /// safetensors serialisation failed.
    #[error("serialising random RoMa weights: {0}")]
    Serialize(String),
    /// Writing the file failed.
    #[error("writing random RoMa weights to {path}: {source}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
}

/// Random weights for `widths` as a safetensors file image (f32, or f16 with `f16`), with the
/// `config` metadata. Convolution and linear weights and biases are uniform in ±1/√fan_in
/// (PyTorch's default init scale, so activations stay O(1) through the network); LayerNorm
/// weights 1 ± 0.1, biases ± 0.1. Deterministic in `seed`.
pub fn random_roma_safetensors(widths: &RomaWidths, seed: u64, f16: bool) -> Result<Vec<u8>, RandomWeightsError> {
    let mut rng = Rng::new(seed);
    let shapes = widths.tensor_shapes();
    let mut data: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::with_capacity(shapes.len());
    for (name, shape) in shapes {
        let n: usize = shape.iter().product();
        let vals: Vec<f32> = if name.contains(".norm") {
            let (c, s) = if name.ends_with(".weight") { (1.0, 0.1) } else { (0.0, 0.1) };
            (0..n).map(|_| c + rng.uniform_f32(-s, s)).collect()
        } else {
            // fan_in of the layer the tensor belongs to: weight [o, i, k, k] or [o, i]; the
            // bias takes its weight's fan_in (pushed just before it).
            let fan_in = if name.ends_with(".bias") {
                data.last().map(|(_, s, _)| s[1..].iter().product::<usize>()).unwrap_or(1)
            } else {
                shape[1..].iter().product::<usize>()
            };
            let b = 1.0 / (fan_in.max(1) as f32).sqrt();
            rng.vec_f32(n, -b, b)
        };
        let bytes = if f16 { vals.iter().flat_map(|&v| half::f16::from_f32(v).to_le_bytes()).collect() } else { bytemuck::cast_slice(&vals).to_vec() };
        data.push((name, shape, bytes));
    }
    let dtype = if f16 { safetensors::Dtype::F16 } else { safetensors::Dtype::F32 };
    let mut views = Vec::with_capacity(data.len());
    for (n, s, b) in &data {
        let v = safetensors::tensor::TensorView::new(dtype, s.clone(), b).map_err(|e| RandomWeightsError::Serialize(e.to_string()))?;
        views.push((n.clone(), v));
    }
    let meta =
        HashMap::from([("config".to_string(), widths.config_json(if f16 { "f16" } else { "f32" }).to_string()), ("format".to_string(), "pt".to_string())]);
    safetensors::serialize(views, &Some(meta)).map_err(|e| RandomWeightsError::Serialize(e.to_string()))
}

/// [`random_roma_safetensors`] written to `path`.
pub fn write_random_roma_safetensors(path: &std::path::Path, widths: &RomaWidths, seed: u64, f16: bool) -> Result<(), RandomWeightsError> {
    let bytes = random_roma_safetensors(widths, seed, f16)?;
    std::fs::write(path, bytes).map_err(|source| RandomWeightsError::Io { path: path.to_path_buf(), source })
}
