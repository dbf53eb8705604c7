//! Neural-network backbones on the GPU runtime, loaded from safetensors checkpoints under
//! their official tensor names: [`dinov2`] (the DINOv2 ViT that retrieval, the semantic heatmap
//! and the dense matcher stand on) and the checkpoint reader [`weights`].

pub mod dinov2;
pub mod weights;

pub use dinov2::{Descriptors, DinoV2, DinoV2Config, DinoV2Output, Ffn, ForwardOptions, LoadOptions, ModelError, RandomWeights, WeightStorage};
pub use weights::{MemTensors, SafetensorsFile, StoredDType, TensorSource, VarBuilder, WeightError};
