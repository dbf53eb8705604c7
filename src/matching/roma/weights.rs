//! Reading the converted RoMa safetensors (`weights-tools/convert_roma.py`): names as in the
//! reference's state_dict, f32 or f16, shapes checked by the caller.
//!
//! Device storage ([`WeightStorage`], shared with the DINOv2 backbone): the conv and linear
//! weights ([`upload_weight`]) may stay packed f16 on the device (half the memory; the kernels
//! widen each weight as they read it and accumulate in f32); biases, LayerNorm parameters and
//! everything else are always f32 ([`upload`]), as the ViT keeps its biases.

use safetensors::{Dtype, SafeTensors};
use thiserror::Error;

use crate::gpu::{GpuContext, GpuError, Tensor};
pub use crate::model::dinov2::WeightStorage;

/// What can be wrong with a RoMa weight file.
#[derive(Debug, Error)]
pub enum WeightError {
    /// The file is not a safetensors file.
    #[error("not a safetensors file: {0}")]
    Format(String),
    /// A tensor the model needs is not in the file.
    #[error("missing tensor '{name}' (convert the checkpoint with weights-tools/convert_roma.py)")]
    Missing {
        /// Tensor name.
        name: String,
    },
    /// A tensor has the wrong shape.
    #[error("tensor '{name}': expected shape {expected:?}, found {found:?}")]
    Shape {
        /// Tensor name.
        name: String,
        /// Shape the model needs.
        expected: Vec<usize>,
        /// Shape in the file.
        found: Vec<usize>,
    },
    /// A tensor has a dtype other than f32 / f16.
    #[error("tensor '{name}': dtype {found} (expected F32 or F16)")]
    Dtype {
        /// Tensor name.
        name: String,
        /// Dtype in the file.
        found: String,
    },
    /// Uploading to the device failed.
    #[error(transparent)]
    Gpu(#[from] GpuError),
}

/// Parses a safetensors buffer.
pub fn parse(bytes: &[u8]) -> Result<SafeTensors<'_>, WeightError> {
    SafeTensors::deserialize(bytes).map_err(|e| WeightError::Format(e.to_string()))
}

/// Tensor `name` as f32 values with its shape.
pub fn read_f32(st: &SafeTensors<'_>, name: &str) -> Result<(Vec<usize>, Vec<f32>), WeightError> {
    let t = st.tensor(name).map_err(|_| WeightError::Missing { name: name.to_string() })?;
    let data = t.data();
    let v = match t.dtype() {
        Dtype::F32 => data.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect(),
        Dtype::F16 => data.chunks_exact(2).map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f32()).collect(),
        d => return Err(WeightError::Dtype { name: name.to_string(), found: format!("{d:?}") }),
    };
    Ok((t.shape().to_vec(), v))
}

/// Tensor `name` uploaded as an f32 device tensor; `check` validates the shape (returns the
/// expected shape when it does not match).
pub fn upload(ctx: &GpuContext, st: &SafeTensors<'_>, name: &str, check: impl Fn(&[usize]) -> Option<Vec<usize>>) -> Result<Tensor, WeightError> {
    let (shape, v) = read_f32(st, name)?;
    if let Some(expected) = check(&shape) {
        return Err(WeightError::Shape { name: name.to_string(), expected, found: shape });
    }
    Ok(Tensor::from_f32(ctx, name, &shape, &v)?)
}

/// Whether tensor `name` goes to the device as f16 under `storage`: always with
/// [`WeightStorage::F16`], never with [`WeightStorage::F32`], and with
/// [`WeightStorage::AsStored`] when the file stores it as f16 (convert_roma.py `--f16`, whose
/// BatchNorm folding is done in float64 before the rounding).
pub fn stores_f16(st: &SafeTensors<'_>, name: &str, storage: WeightStorage) -> bool {
    match storage {
        WeightStorage::F32 => false,
        WeightStorage::F16 => true,
        WeightStorage::AsStored => st.tensor(name).is_ok_and(|t| t.dtype() == Dtype::F16),
    }
}

/// A conv or linear weight `name` uploaded as f32 or packed f16 per [`stores_f16`]; `check` as
/// in [`upload`]. An f32 value rounded to f16 here is rounded once (nearest, ties to even).
pub fn upload_weight(
    ctx: &GpuContext,
    st: &SafeTensors<'_>,
    name: &str,
    storage: WeightStorage,
    check: impl Fn(&[usize]) -> Option<Vec<usize>>,
) -> Result<Tensor, WeightError> {
    let (shape, v) = read_f32(st, name)?;
    if let Some(expected) = check(&shape) {
        return Err(WeightError::Shape { name: name.to_string(), expected, found: shape });
    }
    if stores_f16(st, name, storage) {
        Ok(Tensor::from_f32_as_f16(ctx, name, &shape, &v)?)
    } else {
        Ok(Tensor::from_f32(ctx, name, &shape, &v)?)
    }
}
