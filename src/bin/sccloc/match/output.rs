//! The output of `sccloc match`: f32 tensors written as safetensors with string metadata.

use std::collections::HashMap;
use std::path::Path;

use anyhow::Context;
use scc_loc::matching::Match;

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
    let bytes = safetensors::serialize(views, &Some(meta)).with_context(|| format!("serialising {}", path.display()))?;
    Ok(scc_loc::util::fs::write_atomic(path, &bytes)?)
}

/// `matches` [N, 4] and `match_certainty` [N] of pixel matches (query = A, map = B).
pub fn match_tensors(ms: &[Match]) -> [OutTensor; 2] {
    [
        OutTensor { name: "matches", shape: vec![ms.len(), 4], data: ms.iter().flat_map(|m| [m.query[0], m.query[1], m.map[0], m.map[1]]).collect() },
        OutTensor { name: "match_certainty", shape: vec![ms.len()], data: ms.iter().map(|m| m.confidence).collect() },
    ]
}
