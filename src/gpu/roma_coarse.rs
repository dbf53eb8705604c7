//! Kernels of RoMa's coarse global matcher (`shaders/roma_coarse.wgsl`): row norms, the
//! cosine kernel of the Gaussian process applied in place to a Gram matrix (romatch
//! `CosKernel`), and the decoding of the coordinate decoder's anchor logits into a flow
//! (romatch `cls_to_flow_refine`). CPU reference in [`crate::cpu::roma_coarse`]; the matcher
//! that chains them is [`crate::matching::roma::coarse`].

use bytemuck::{Pod, Zeroable};

use super::check::shape_err;
use super::{groups_2d, groups_for, DType, GpuContext, GpuResult, Kernel, Tensor};

/// Workgroup size of every entry point (`WG` in the shader).
const WG: usize = 256;
const OP: &str = "roma_coarse";

/// Uniform of `roma_coarse.wgsl` (see the WGSL `Params` for each field's meaning per entry).
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, Debug, Default)]
pub struct RomaCoarseParams {
    /// Rows (norms), batches (kernel) or tokens (flow).
    pub rows: u32,
    /// Row length (norms), Gram rows N (kernel) or cells per image H·W (flow).
    pub n: u32,
    /// Gram columns M (kernel) or anchors per side `res` (flow).
    pub m: u32,
    /// Logit row stride (flow).
    pub stride: u32,
    /// Kernel temperature T.
    pub t: f32,
    /// Added to the product of the norms (kernel).
    pub eps: f32,
    /// Added on the diagonal (kernel).
    pub diag: f32,
    /// Padding to 32 bytes.
    pub _pad: u32,
}

fn grid(ctx: &GpuContext, n: usize) -> [u32; 3] {
    groups_2d(groups_for(n, WG), ctx.limits().max_compute_workgroups_per_dimension)
}

/// Euclidean norm of every row of the f32 `x` `[.., D]` (all leading axes flattened into
/// rows): a new tensor of the leading shape.
pub fn row_norms(ctx: &GpuContext, x: &Tensor) -> GpuResult<Tensor> {
    let s = x.shape();
    if s.len() < 2 {
        return Err(shape_err(OP, format!("row_norms: x must be f32 [.., D], got {s:?}")));
    }
    let out = Tensor::empty(ctx, "row_norms", &s[..s.len() - 1], DType::F32)?;
    row_norms_into(ctx, x, &out)?;
    Ok(out)
}

/// [`row_norms`] into an existing f32 tensor `out` with one element per row of `x`.
pub fn row_norms_into(ctx: &GpuContext, x: &Tensor, out: &Tensor) -> GpuResult<()> {
    let s = x.shape();
    if x.dtype() != DType::F32 || s.len() < 2 || x.numel() == 0 {
        return Err(shape_err(OP, format!("row_norms: x must be a non-empty f32 [.., D], got {:?} {s:?}", x.dtype())));
    }
    let d = s[s.len() - 1];
    let rows = x.numel() / d;
    if out.dtype() != DType::F32 || out.numel() != rows {
        return Err(shape_err(OP, format!("row_norms: out {:?} must be f32 with {rows} elements for x {s:?}", out.shape())));
    }
    let p = RomaCoarseParams { rows: rows as u32, n: d as u32, ..Default::default() };
    ctx.dispatch(&Kernel::new("roma_coarse", "row_norms"), bytemuck::bytes_of(&p), &[x.buffer(), out.buffer()], grid(ctx, rows))
}

/// Turns the Gram matrices `g` `[B, N, M]` (`g[b,i,j] = x_i·y_j`) in place into RoMa's cosine
/// kernel `exp((g / (|x_i|·|y_j| + eps) − 1) / t)`, plus `diag` on the entries with `i = j`
/// (σ_noise·I for `K_yy`). `nx` `[B, N]` and `ny` `[B, M]` are the row norms.
pub fn cos_kernel_in_place(ctx: &GpuContext, g: &Tensor, nx: &Tensor, ny: &Tensor, t: f32, eps: f32, diag: f32) -> GpuResult<()> {
    let (b, n, m) = match *g.shape() {
        [b, n, m] if g.dtype() == DType::F32 && b * n * m > 0 => (b, n, m),
        _ => return Err(shape_err(OP, format!("cos_kernel: g must be a non-empty f32 [B, N, M], got {:?} {:?}", g.dtype(), g.shape()))),
    };
    if nx.dtype() != DType::F32 || nx.numel() != b * n || ny.dtype() != DType::F32 || ny.numel() != b * m {
        return Err(shape_err(
            OP,
            format!("cos_kernel: norms {:?} and {:?} must be f32 [{b}, {n}] and [{b}, {m}] for g {:?}", nx.shape(), ny.shape(), g.shape()),
        ));
    }
    if t.is_nan() || t <= 0.0 {
        return Err(shape_err(OP, format!("cos_kernel: temperature must be > 0, got {t}")));
    }
    let p = RomaCoarseParams { rows: b as u32, n: n as u32, m: m as u32, stride: 0, t, eps, diag, _pad: 0 };
    ctx.dispatch(&Kernel::new("roma_coarse", "cos_kernel"), bytemuck::bytes_of(&p), &[g.buffer(), nx.buffer(), ny.buffer()], grid(ctx, b * n * m))
}

/// RoMa's `cls_to_flow_refine` on anchor logits in token layout: `logits` `[B, h·w, S]` with
/// the `res²` class logits in columns `0..res²` (S ≥ res²; the decoder's certainty column may
/// follow). Per cell: softmax over the classes, the argmax (first maximum), and the
/// probability-weighted mean of the anchor coordinates of the argmax and its flat neighbours
/// −1, +1, −res, +res (indices clamped to `[0, res² − 1]` as the reference does). Anchor `k` is
/// at `x = −1 + (2·(k mod res) + 1)/res`, `y = −1 + (2·⌊k/res⌋ + 1)/res`. Returns the flow
/// `[B, 2, h, w]` (x, y in normalised coordinates, align_corners = false).
pub fn cls_to_flow_tokens(ctx: &GpuContext, logits: &Tensor, res: usize, h: usize, w: usize) -> GpuResult<Tensor> {
    let b = logits.shape().first().copied().unwrap_or(0);
    let flow = Tensor::empty(ctx, "cls_to_flow", &[b, 2, h, w], DType::F32)?;
    cls_to_flow_tokens_into(ctx, logits, res, &flow)?;
    Ok(flow)
}

/// [`cls_to_flow_tokens`] into an existing f32 flow tensor `[B, 2, h, w]`.
pub fn cls_to_flow_tokens_into(ctx: &GpuContext, logits: &Tensor, res: usize, flow: &Tensor) -> GpuResult<()> {
    let (b, n, s) = match *logits.shape() {
        [b, n, s] if logits.dtype() == DType::F32 && b * n * s > 0 => (b, n, s),
        _ => return Err(shape_err(OP, format!("cls_to_flow: logits must be a non-empty f32 [B, h*w, S], got {:?} {:?}", logits.dtype(), logits.shape()))),
    };
    let hw = match *flow.shape() {
        [fb, 2, h, w] if fb == b && flow.dtype() == DType::F32 => h * w,
        _ => return Err(shape_err(OP, format!("cls_to_flow: flow must be f32 [{b}, 2, h, w], got {:?}", flow.shape()))),
    };
    if n != hw || res < 2 || s < res * res {
        return Err(shape_err(OP, format!("cls_to_flow: logits {:?} do not hold {hw} cells of {res}^2 classes", logits.shape())));
    }
    let p = RomaCoarseParams { rows: (b * n) as u32, n: n as u32, m: res as u32, stride: s as u32, ..Default::default() };
    ctx.dispatch(&Kernel::new("roma_coarse", "cls_to_flow"), bytemuck::bytes_of(&p), &[logits.buffer(), flow.buffer()], grid(ctx, b * n))
}
