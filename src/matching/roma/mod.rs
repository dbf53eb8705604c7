//! The MINIMA-RoMa dense matcher (RoMa, Edstedt et al. CVPR 2024, fine-tuned by MINIMA), built
//! from the WGSL kernels of [`crate::gpu`] and weights converted by
//! `weights-tools/convert_roma.py` (BatchNorm folded).
//!
//! Stages, in the reference's order: the VGG19-BN pyramid ([`encoder`]) and DINOv2 ViT-L/14
//! tokens (the crate's [`crate::model`] backbone) form a [`Pyramid`] per image; the decoder
//! projects each stride, the global matcher ([`GlobalMatcher`]: Gaussian process + transformer
//! coordinate decoder) gives the stride-16 flow, and the ConvRefiners refine it down to stride 1.

use std::collections::BTreeMap;

use crate::gpu::{GpuContext, GpuResult, Tensor};

pub mod coarse;
pub mod decoder;
pub mod encoder;
pub mod model;
mod pair;
pub mod random;
pub mod refiner;
pub mod sampling;
pub mod weights;

pub use pair::RomaPairMatcher;

/// Feature maps of a batch of images by stride (pixels of the network input per feature cell):
/// 1, 2, 4, 8 from VGG19-BN and 16 from DINOv2's last-block `x_norm_patchtokens` (patch 14,
/// stored under key 16 as the reference does). Every level is NCHW f32 with the same batch.
/// The fine (upsampling) pass has no stride 16.
#[derive(Clone, Default)]
pub struct Pyramid {
    /// `stride → [B, C, H, W]` features.
    pub levels: BTreeMap<usize, Tensor>,
}

impl Pyramid {
    /// The features at `stride`, if present.
    pub fn at(&self, stride: usize) -> Option<&Tensor> {
        self.levels.get(&stride)
    }
}

/// The coarse global matcher of the decoder's stride-16 stage: given the *projected* stride-16
/// features of image A and image B (`[B, C, h, w]` each, after `decoder.proj.16`), returns the
/// flow `[B, 2, h, w]` (for every cell of A, where it lands in B, normalised coordinates in
/// [−1, 1], x first, align_corners = false convention) and the certainty logits `[B, 1, h, w]`.
/// RoMa's implementation is GP → transformer decoder → `cls_to_flow_refine`.
pub trait GlobalMatcher {
    /// Runs the global match on projected stride-16 features.
    fn global_match(&self, ctx: &GpuContext, f_a: &Tensor, f_b: &Tensor) -> GpuResult<(Tensor, Tensor)>;
}
