//! A device tensor: a counted buffer, a shape (row-major, last axis fastest) and a dtype.

use std::sync::Arc;

use super::context::GpuContext;
use super::error::{GpuError, GpuResult};
use super::memory::TrackedBuffer;

/// Element type of a [`Tensor`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DType {
    /// 32-bit float.
    F32,
    /// 16-bit float, stored two per `u32` word (WGSL `unpack2x16float`), so kernels need no
    /// SHADER_F16 to read it. Element count must be even when packed.
    F16,
    /// 32-bit unsigned integer (indices).
    U32,
}

impl DType {
    /// Bytes per element.
    pub fn size(self) -> usize {
        match self {
            DType::F32 | DType::U32 => 4,
            DType::F16 => 2,
        }
    }
}

/// A tensor in device memory. Cloning shares the buffer.
#[derive(Clone, Debug)]
pub struct Tensor {
    buf: Arc<TrackedBuffer>,
    shape: Vec<usize>,
    dtype: DType,
}

impl Tensor {
    /// Uninitialised (zeroed by wgpu) tensor. `name` appears in limit errors.
    pub fn empty(ctx: &GpuContext, name: &str, shape: &[usize], dtype: DType) -> GpuResult<Self> {
        let n: usize = shape.iter().product();
        let bytes = (n * dtype.size()) as u64;
        let buf = ctx.storage_buffer(&format!("{name} {shape:?} {dtype:?}"), bytes)?;
        Ok(Self { buf: Arc::new(buf), shape: shape.to_vec(), dtype })
    }

    /// Uploads f32 data. Errors if `data.len()` differs from the shape's element count.
    pub fn from_f32(ctx: &GpuContext, name: &str, shape: &[usize], data: &[f32]) -> GpuResult<Self> {
        let n: usize = shape.iter().product();
        if n != data.len() {
            return Err(GpuError::Shape { op: "Tensor::from_f32", message: format!("{name}: shape {shape:?} has {n} elements, data has {}", data.len()) });
        }
        let t = Self::empty(ctx, name, shape, DType::F32)?;
        ctx.write(&t.buf, 0, bytemuck::cast_slice(data));
        Ok(t)
    }

    /// Uploads u32 data.
    pub fn from_u32(ctx: &GpuContext, name: &str, shape: &[usize], data: &[u32]) -> GpuResult<Self> {
        let n: usize = shape.iter().product();
        if n != data.len() {
            return Err(GpuError::Shape { op: "Tensor::from_u32", message: format!("{name}: shape {shape:?} has {n} elements, data has {}", data.len()) });
        }
        let t = Self::empty(ctx, name, shape, DType::U32)?;
        ctx.write(&t.buf, 0, bytemuck::cast_slice(data));
        Ok(t)
    }

    /// Uploads f32 data converted to packed f16 (an odd element count is padded with one zero).
    pub fn from_f32_as_f16(ctx: &GpuContext, name: &str, shape: &[usize], data: &[f32]) -> GpuResult<Self> {
        let n: usize = shape.iter().product();
        if n != data.len() {
            return Err(GpuError::Shape {
                op: "Tensor::from_f32_as_f16",
                message: format!("{name}: shape {shape:?} has {n} elements, data has {}", data.len()),
            });
        }
        let mut h: Vec<half::f16> = data.iter().map(|&x| half::f16::from_f32(x)).collect();
        if h.len() % 2 == 1 {
            h.push(half::f16::ZERO);
        }
        let t = Self::empty(ctx, name, shape, DType::F16)?;
        ctx.write(&t.buf, 0, bytemuck::cast_slice(&h));
        Ok(t)
    }

    /// Fills the tensor with a 32-bit pattern (tests poison outputs with NaN before a dispatch).
    pub fn fill_u32(&self, ctx: &GpuContext, word: u32) {
        let words = (self.buf.size() / 4) as usize;
        ctx.write(&self.buf, 0, bytemuck::cast_slice(&vec![word; words]));
    }

    /// Reads an f32 (or f16, converted) tensor back.
    pub fn to_f32(&self, ctx: &GpuContext) -> GpuResult<Vec<f32>> {
        let n = self.numel();
        match self.dtype {
            DType::F32 => Ok(bytemuck::pod_collect_to_vec(&ctx.read_bytes(&self.buf, (n * 4) as u64)?)),
            DType::F16 => {
                let b = ctx.read_bytes(&self.buf, (n * 2) as u64)?;
                let h: Vec<half::f16> = bytemuck::pod_collect_to_vec(&b);
                Ok(h.into_iter().map(f32::from).collect())
            }
            DType::U32 => Err(GpuError::Shape { op: "Tensor::to_f32", message: "tensor is u32".into() }),
        }
    }

    /// Reads a u32 tensor back.
    pub fn to_u32(&self, ctx: &GpuContext) -> GpuResult<Vec<u32>> {
        if self.dtype != DType::U32 {
            return Err(GpuError::Shape { op: "Tensor::to_u32", message: format!("tensor is {:?}", self.dtype) });
        }
        Ok(bytemuck::pod_collect_to_vec(&ctx.read_bytes(&self.buf, (self.numel() * 4) as u64)?))
    }

    /// Shape, row-major.
    pub fn shape(&self) -> &[usize] {
        &self.shape
    }
    /// Element type.
    pub fn dtype(&self) -> DType {
        self.dtype
    }
    /// Number of elements.
    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }
    /// The counted buffer.
    pub fn buffer(&self) -> &TrackedBuffer {
        &self.buf
    }
    /// Same buffer, new shape with the same element count.
    pub fn reshape(&self, shape: &[usize]) -> GpuResult<Self> {
        let n: usize = shape.iter().product();
        if n != self.numel() {
            return Err(GpuError::Shape { op: "Tensor::reshape", message: format!("{:?} -> {shape:?}", self.shape) });
        }
        Ok(Self { buf: self.buf.clone(), shape: shape.to_vec(), dtype: self.dtype })
    }
}
