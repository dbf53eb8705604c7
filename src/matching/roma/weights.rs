//! Reading the converted RoMa safetensors (`weights-tools/convert_roma.py`): names as in the
//! reference's state_dict, f32 or f16 (widened to f32 on upload), shapes checked by the caller.

use safetensors::{Dtype, SafeTensors};
use thiserror::Error;

use crate::gpu::{GpuContext, GpuError, Tensor};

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
