//! Checkpoint reading: a small [`TensorSource`] trait over named tensors, its memory-mapped
//! safetensors implementation, and [`VarBuilder`], which walks a module tree whose paths mirror
//! the checkpoint names (the idea of candle's `VarBuilder`) and checks every shape on load.

use std::cell::RefCell;
use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};
use std::rc::Rc;

use thiserror::Error;

/// Element type of a stored tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StoredDType {
    /// IEEE binary32.
    F32,
    /// IEEE binary16.
    F16,
    /// bfloat16.
    BF16,
}

/// What can go wrong while reading weights.
#[derive(Debug, Error)]
pub enum WeightError {
    /// The file could not be opened or mapped.
    #[error("{path}: {message}")]
    Io {
        /// File.
        path: PathBuf,
        /// OS message.
        message: String,
    },
    /// The file is not valid safetensors.
    #[error("{path}: not a valid safetensors file: {message}")]
    Format {
        /// File.
        path: PathBuf,
        /// Parser message.
        message: String,
    },
    /// A tensor the model needs is absent.
    #[error("tensor {name} is missing (expected shape {expected:?})")]
    Missing {
        /// Full tensor name.
        name: String,
        /// Shape the model expects.
        expected: Vec<usize>,
    },
    /// A tensor has the wrong shape.
    #[error("tensor {name} has shape {found:?}, expected {expected:?}")]
    Shape {
        /// Full tensor name.
        name: String,
        /// Shape the model expects.
        expected: Vec<usize>,
        /// Shape in the checkpoint.
        found: Vec<usize>,
    },
    /// The checkpoint holds tensors the model does not use.
    #[error("unexpected tensor{} {}: not part of the model (expected shape: none)", if .tensors.len() > 1 { "s" } else { "" }, .tensors.iter().map(|(n, s)| format!("{n} with shape {s:?}")).collect::<Vec<_>>().join(", "))]
    Extra {
        /// `(name, shape)` of every unused tensor.
        tensors: Vec<(String, Vec<usize>)>,
    },
    /// A tensor's element type is not f32, f16 or bf16.
    #[error("tensor {name}: element type {dtype} is not supported (f32, f16, bf16)")]
    DType {
        /// Full tensor name.
        name: String,
        /// The stored type.
        dtype: String,
    },
    /// The configuration cannot be inferred or contradicts the tensors.
    #[error("model configuration: {0}")]
    Config(String),
}

/// Named tensors readable as f32: a checkpoint file, an in-memory map, or a generator.
pub trait TensorSource {
    /// Every tensor name.
    fn names(&self) -> Vec<String>;
    /// Shape of `name`, if present.
    fn shape(&self, name: &str) -> Option<Vec<usize>>;
    /// Stored element type of `name`, if present.
    fn dtype(&self, name: &str) -> Option<StoredDType>;
    /// The values of `name`, row-major, converted to f32.
    fn read_f32(&self, name: &str) -> Result<Vec<f32>, WeightError>;
}

/// A safetensors file, memory-mapped; tensors are converted when read.
pub struct SafetensorsFile {
    path: PathBuf,
    mmap: memmap2::Mmap,
    /// Byte offset of the data section (8 + header length).
    data_start: usize,
    tensors: HashMap<String, (safetensors::Dtype, Vec<usize>, (usize, usize))>,
    metadata: HashMap<String, String>,
}

impl SafetensorsFile {
    /// Maps `path` and parses its header.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, WeightError> {
        let path = path.as_ref().to_path_buf();
        let io = |e: std::io::Error| WeightError::Io { path: path.clone(), message: e.to_string() };
        let file = std::fs::File::open(&path).map_err(io)?;
        // SAFETY: the map is read-only; the file must not be truncated while mapped, as with
        // every memory-mapped checkpoint reader.
        let mmap = unsafe { memmap2::Mmap::map(&file) }.map_err(io)?;
        let (header_len, meta) =
            safetensors::SafeTensors::read_metadata(&mmap).map_err(|e| WeightError::Format { path: path.clone(), message: format!("{e:?}") })?;
        let tensors = meta.tensors().into_iter().map(|(n, i)| (n, (i.dtype, i.shape.clone(), i.data_offsets))).collect();
        let metadata = meta.metadata().clone().unwrap_or_default();
        Ok(Self { path, mmap, data_start: 8 + header_len, tensors, metadata })
    }

    /// The `__metadata__` string map (empty when absent).
    pub fn metadata(&self) -> &HashMap<String, String> {
        &self.metadata
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

fn stored(dtype: safetensors::Dtype) -> Option<StoredDType> {
    match dtype {
        safetensors::Dtype::F32 => Some(StoredDType::F32),
        safetensors::Dtype::F16 => Some(StoredDType::F16),
        safetensors::Dtype::BF16 => Some(StoredDType::BF16),
        _ => None,
    }
}

impl TensorSource for SafetensorsFile {
    fn names(&self) -> Vec<String> {
        self.tensors.keys().cloned().collect()
    }
    fn shape(&self, name: &str) -> Option<Vec<usize>> {
        self.tensors.get(name).map(|t| t.1.clone())
    }
    fn dtype(&self, name: &str) -> Option<StoredDType> {
        self.tensors.get(name).and_then(|t| stored(t.0))
    }
    fn read_f32(&self, name: &str) -> Result<Vec<f32>, WeightError> {
        let (dtype, shape, (a, b)) = self.tensors.get(name).ok_or_else(|| WeightError::Missing { name: name.to_string(), expected: Vec::new() })?;
        let bytes = &self.mmap[self.data_start + a..self.data_start + b];
        let n: usize = shape.iter().product();
        let kind = stored(*dtype).ok_or_else(|| WeightError::DType { name: name.to_string(), dtype: format!("{dtype:?}") })?;
        let size = match kind {
            StoredDType::F32 => 4,
            _ => 2,
        };
        if bytes.len() != n * size {
            return Err(WeightError::Format {
                path: self.path.clone(),
                message: format!("tensor {name}: {} bytes for shape {shape:?} of {kind:?}", bytes.len()),
            });
        }
        // The data section need not be aligned for f32, so decode bytewise.
        Ok(match kind {
            StoredDType::F32 => bytes.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect(),
            StoredDType::F16 => bytes.chunks_exact(2).map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f32()).collect(),
            StoredDType::BF16 => bytes.chunks_exact(2).map(|c| half::bf16::from_le_bytes([c[0], c[1]]).to_f32()).collect(),
        })
    }
}

/// Tensors held in memory (tests, converted checkpoints).
#[derive(Clone, Debug, Default)]
pub struct MemTensors {
    /// `name -> (shape, values)`.
    pub tensors: HashMap<String, (Vec<usize>, Vec<f32>)>,
}

impl MemTensors {
    /// Adds or replaces a tensor.
    pub fn insert(&mut self, name: impl Into<String>, shape: &[usize], values: Vec<f32>) {
        self.tensors.insert(name.into(), (shape.to_vec(), values));
    }
}

impl TensorSource for MemTensors {
    fn names(&self) -> Vec<String> {
        self.tensors.keys().cloned().collect()
    }
    fn shape(&self, name: &str) -> Option<Vec<usize>> {
        self.tensors.get(name).map(|t| t.0.clone())
    }
    fn dtype(&self, name: &str) -> Option<StoredDType> {
        self.tensors.get(name).map(|_| StoredDType::F32)
    }
    fn read_f32(&self, name: &str) -> Result<Vec<f32>, WeightError> {
        self.tensors.get(name).map(|t| t.1.clone()).ok_or_else(|| WeightError::Missing { name: name.to_string(), expected: Vec::new() })
    }
}

/// A cursor into a [`TensorSource`] at a name prefix (`blocks.3.attn.`), recording which
/// tensors were read so that unused (extra) ones can be reported.
#[derive(Clone)]
pub struct VarBuilder<'a> {
    src: &'a dyn TensorSource,
    prefix: String,
    used: Rc<RefCell<BTreeSet<String>>>,
}

impl<'a> VarBuilder<'a> {
    /// The root of `src`.
    pub fn new(src: &'a dyn TensorSource) -> Self {
        Self { src, prefix: String::new(), used: Rc::default() }
    }

    /// The sub-tree `name` (`vb.pp("blocks").pp("0")` reads `blocks.0.*`).
    pub fn pp(&self, name: impl std::fmt::Display) -> Self {
        Self { src: self.src, prefix: format!("{}{name}.", self.prefix), used: self.used.clone() }
    }

    /// Full name of `name` under this prefix.
    pub fn path(&self, name: &str) -> String {
        format!("{}{name}", self.prefix)
    }

    /// Whether `name` exists under this prefix.
    pub fn contains(&self, name: &str) -> bool {
        self.src.shape(&self.path(name)).is_some()
    }

    /// Stored shape of `name`, if present.
    pub fn shape_of(&self, name: &str) -> Option<Vec<usize>> {
        self.src.shape(&self.path(name))
    }

    /// Stored element type of `name`, if present.
    pub fn dtype_of(&self, name: &str) -> Option<StoredDType> {
        self.src.dtype(&self.path(name))
    }

    /// Reads `name` as f32 after checking it has exactly `shape`.
    pub fn get(&self, name: &str, shape: &[usize]) -> Result<Vec<f32>, WeightError> {
        let full = self.path(name);
        let found = self.src.shape(&full).ok_or_else(|| WeightError::Missing { name: full.clone(), expected: shape.to_vec() })?;
        if found != shape {
            return Err(WeightError::Shape { name: full, expected: shape.to_vec(), found });
        }
        if self.src.dtype(&full).is_none() {
            return Err(WeightError::DType { name: full, dtype: "unsupported".into() });
        }
        let v = self.src.read_f32(&full)?;
        self.used.borrow_mut().insert(full);
        Ok(v)
    }

    /// Marks `name` as read without reading it (tensors accepted and ignored, e.g. `mask_token`).
    pub fn ignore(&self, name: &str) {
        let full = self.path(name);
        if self.src.shape(&full).is_some() {
            self.used.borrow_mut().insert(full);
        }
    }

    /// Errors with [`WeightError::Extra`] when the source holds tensors never read or ignored.
    pub fn check_all_used(&self) -> Result<(), WeightError> {
        let used = self.used.borrow();
        let mut extra: Vec<(String, Vec<usize>)> = self
            .src
            .names()
            .into_iter()
            .filter(|n| !used.contains(n))
            .map(|n| {
                let s = self.src.shape(&n).unwrap_or_default();
                (n, s)
            })
            .collect();
        if extra.is_empty() {
            return Ok(());
        }
        extra.sort();
        Err(WeightError::Extra { tensors: extra })
    }
}
