//! The MINIMA-RoMa dense matcher (RoMa, Edstedt et al. CVPR 2024, fine-tuned by MINIMA), built
//! from the WGSL kernels of [`crate::gpu`] and weights converted by
//! `weights-tools/convert_roma.py` (BatchNorm folded).
//!
//! Present so far: the VGG19-BN feature pyramid ([`encoder`]). The GP, the coordinate decoder,
//! the ConvRefiners and the two-pass matching follow (issue 8).

pub mod encoder;
pub mod weights;
