//! Matrix products (`shaders/matmul.wgsl`): batched `out = a·B (+ bias) (then GELU)` with
//! `B = b` or `bᵀ`, `b` in f32 or f16. CPU reference in [`crate::cpu::matmul`].
//!
//! Two kernel families, picked from [`GpuContext::variant`] (design.md section 3): workgroup
//! tiling for GPUs, and lane-per-row register blocking with uniform B loads for CPU adapters
//! (lavapipe). Large operands are split over batches and rows so that no binding exceeds
//! `max_storage_buffer_binding_size`.

use std::num::NonZeroU64;

use bytemuck::{Pod, Zeroable};

use super::{DType, GpuContext, GpuError, GpuResult, Kernel, KernelVariant, Tensor, TrackedBuffer};

/// Options of [`matmul`]. `Default` is a plain product.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct MatmulOpts {
    /// `b` is stored `[N, K]` (or `[Bt, N, K]`) and used transposed: `out = a·bᵀ`, the layout
    /// of PyTorch `nn.Linear` weights.
    pub trans_b: bool,
    /// Apply exact (erf) GELU after the bias, fused into the product.
    pub gelu: bool,
}

/// Overrides of the automatic kernel choice, for tests and benchmarks. `Default` = automatic.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct MatmulTuning {
    /// Force the GPU or CPU kernel family instead of [`GpuContext::variant`].
    pub variant: Option<KernelVariant>,
    /// Pretend bindings may hold at most this many bytes (below the adapter's
    /// `max_storage_buffer_binding_size`), to exercise the chunked path on small tensors.
    pub max_binding_bytes: Option<u64>,
}

/// Uniform of `matmul.wgsl` (see the WGSL `Params` for each field).
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, Debug, Default)]
pub struct MatmulParams {
    /// Rows of `a` per batch in this dispatch.
    pub m: u32,
    /// Inner dimension.
    pub k: u32,
    /// Output columns.
    pub n: u32,
    /// Batches in this dispatch.
    pub batch: u32,
    /// Element offset of `a` in its bound range.
    pub a_off: u32,
    /// Element offset of `b` (f32 or f16 elements) in its bound range.
    pub b_off: u32,
    /// Element offset of the output in its bound range.
    pub c_off: u32,
    /// Element offset of the bias in its bound range.
    pub bias_off: u32,
    /// Elements between batches of `a`.
    pub a_bstride: u32,
    /// Elements between batches of `b` (0 when shared).
    pub b_bstride: u32,
    /// Elements between batches of the output.
    pub c_bstride: u32,
    /// Padding.
    pub _pad: u32,
}

/// Problem sizes after shape checking. A batched `a` with a shared 2-D `b` is folded into one
/// product with `batch * m` rows.
#[derive(Clone, Copy, Debug)]
struct Geometry {
    batch: usize,
    m: usize,
    k: usize,
    n: usize,
    b_batched: bool,
    b_dtype: DType,
}

fn shape_err(message: String) -> GpuError {
    GpuError::Shape { op: "matmul", message }
}

fn geometry(a: &Tensor, b: &Tensor, bias: Option<&Tensor>, opts: &MatmulOpts) -> GpuResult<(Geometry, Vec<usize>)> {
    let (sa, sb) = (a.shape(), b.shape());
    let both = || format!("a {sa:?} ({:?}), b {sb:?} ({:?}{})", a.dtype(), b.dtype(), if opts.trans_b { ", transposed" } else { "" });
    if a.dtype() != DType::F32 {
        return Err(shape_err(format!("{}: a must be f32", both())));
    }
    if b.dtype() != DType::F32 && b.dtype() != DType::F16 {
        return Err(shape_err(format!("{}: b must be f32 or f16", both())));
    }
    let (batch, m, k) = match *sa {
        [m, k] => (1, m, k),
        [bt, m, k] => (bt, m, k),
        _ => return Err(shape_err(format!("{}: a must be [M, K] or [Bt, M, K]", both()))),
    };
    let (b_batch, kb, n) = match (sb, opts.trans_b) {
        (&[r, c], false) => (None, r, c),
        (&[r, c], true) => (None, c, r),
        (&[bt, r, c], false) => (Some(bt), r, c),
        (&[bt, r, c], true) => (Some(bt), c, r),
        _ => return Err(shape_err(format!("{}: b must be [K, N], [N, K] (trans_b), or batched [Bt, ..]", both()))),
    };
    if kb != k {
        return Err(shape_err(format!("{}: inner dimensions differ (a has K = {k}, b has K = {kb})", both())));
    }
    if let Some(bt) = b_batch {
        if sa.len() != 3 || bt != batch {
            return Err(shape_err(format!("{}: batched b needs a with the same batch count", both())));
        }
    }
    if let Some(bias) = bias {
        if bias.dtype() != DType::F32 || bias.shape() != [n] {
            return Err(shape_err(format!("{}: bias {:?} ({:?}) must be f32 [{n}]", both(), bias.shape(), bias.dtype())));
        }
    }
    let out_shape = if sa.len() == 3 { vec![batch, m, n] } else { vec![m, n] };
    let g = if b_batch.is_some() {
        Geometry { batch, m, k, n, b_batched: true, b_dtype: b.dtype() }
    } else {
        Geometry { batch: 1, m: batch * m, k, n, b_batched: false, b_dtype: b.dtype() }
    };
    Ok((g, out_shape))
}

/// `a·B (+ bias) (then GELU)` into a new f32 tensor.
///
/// - `a`: f32 `[M, K]` or `[Bt, M, K]`.
/// - `b`: `[K, N]`, or `[N, K]` with `opts.trans_b` (`out = a·bᵀ + bias`, PyTorch Linear); or
///   batched `[Bt, K, N]` / `[Bt, N, K]` with a batched `a`. f32 or [`DType::F16`].
/// - `bias`: f32 `[N]`, added to every row.
///
/// Output `[M, N]` or `[Bt, M, N]`, f32, accumulated in f32. Shape or dtype mismatches are
/// [`GpuError::Shape`] naming both shapes.
pub fn matmul(ctx: &GpuContext, a: &Tensor, b: &Tensor, bias: Option<&Tensor>, opts: &MatmulOpts) -> GpuResult<Tensor> {
    let (_, out_shape) = geometry(a, b, bias, opts)?;
    let out = Tensor::empty(ctx, "matmul out", &out_shape, DType::F32)?;
    matmul_into_with(ctx, a, b, bias, opts, &out, &MatmulTuning::default())?;
    Ok(out)
}

/// [`matmul`] into an existing f32 output of the right shape (tests poison it first; callers
/// can reuse buffers).
pub fn matmul_into(ctx: &GpuContext, a: &Tensor, b: &Tensor, bias: Option<&Tensor>, opts: &MatmulOpts, out: &Tensor) -> GpuResult<()> {
    matmul_into_with(ctx, a, b, bias, opts, out, &MatmulTuning::default())
}

/// A bound sub-range of a buffer: the binding starts at an aligned byte offset, the kernel gets
/// the remaining element offset.
struct Range<'a> {
    buf: &'a TrackedBuffer,
    offset: u64,
    size: u64,
}

/// Binds elements `[first, first + count)` (of `elem_bytes` each) of `buf`, the binding offset
/// rounded down to `align`. Returns the range and the element offset inside it.
fn range(buf: &TrackedBuffer, first: u64, count: u64, elem_bytes: u64, align: u64) -> (Range<'_>, u32) {
    let start = first * elem_bytes;
    let offset = start / align * align;
    let end = ((start + count * elem_bytes).div_ceil(4) * 4).min(buf.size()).max(offset + 4);
    (Range { buf, offset, size: end - offset }, ((start - offset) / elem_bytes) as u32)
}

/// Output tile of one workgroup: (rows, columns), and the entry point.
fn kernel_tile(variant: KernelVariant) -> (usize, usize, &'static str) {
    match variant {
        // 64×64 tile of 16×16 invocations (shaders/matmul.wgsl T_M, T_N).
        KernelVariant::Gpu => (64, 64, "matmul_tiled"),
        // 8 lanes × CPU_N = 16 columns (shaders/matmul.wgsl CPU_LANES, CPU_N).
        KernelVariant::Cpu => (8, 16, "matmul_cpu"),
    }
}

/// [`matmul_into`] with the kernel choice and the binding limit overridable (see
/// [`MatmulTuning`]).
pub fn matmul_into_with(
    ctx: &GpuContext,
    a: &Tensor,
    b: &Tensor,
    bias: Option<&Tensor>,
    opts: &MatmulOpts,
    out: &Tensor,
    tuning: &MatmulTuning,
) -> GpuResult<()> {
    let (g, out_shape) = geometry(a, b, bias, opts)?;
    if out.dtype() != DType::F32 || out.shape() != out_shape.as_slice() {
        return Err(shape_err(format!(
            "a {:?}, b {:?}: output {:?} ({:?}) must be f32 {out_shape:?}",
            a.shape(),
            b.shape(),
            out.shape(),
            out.dtype()
        )));
    }
    if g.batch == 0 || g.m == 0 || g.n == 0 {
        return Ok(());
    }
    let variant = tuning.variant.unwrap_or(ctx.variant());
    let (tile_m, tile_n, entry) = kernel_tile(variant);
    let kernel = Kernel::new("matmul", entry)
        .with("TRANS_B", opts.trans_b as u8 as f64)
        .with("B_F16", (g.b_dtype == DType::F16) as u8 as f64)
        .with("HAS_BIAS", bias.is_some() as u8 as f64)
        .with("GELU", opts.gelu as u8 as f64);

    let lim = ctx.limits();
    let max_binding = tuning.max_binding_bytes.unwrap_or(u64::MAX).min(lim.max_storage_buffer_binding_size);
    let align = lim.min_storage_buffer_offset_alignment.max(4) as u64;
    let max_groups = lim.max_compute_workgroups_per_dimension as usize;
    // Room left in a binding once its start is rounded down to the alignment.
    let room = max_binding.saturating_sub(align + 4);
    let b_elem = g.b_dtype.size() as u64;
    let (m, k, n) = (g.m as u64, g.k as u64, g.n as u64);
    let b_per_batch = k * n * b_elem;
    if b_per_batch > room {
        return Err(GpuError::LimitExceeded {
            what: format!("matmul b {:?} (one batch)", b.shape()),
            requested: b_per_batch,
            limit: room,
            limit_name: "max_storage_buffer_binding_size",
        });
    }
    // Bytes of one row of a / out; rows per dispatch so that a, out (and b's batches) fit.
    let row_bytes = (k * 4).max(n * 4).max(1);
    let batch_bytes = (m * row_bytes).max(if g.b_batched { b_per_batch } else { 0 }).max(1);
    let (batches_per, rows_per) = if batch_bytes <= room {
        (((room / batch_bytes) as usize).clamp(1, max_groups).min(g.batch), g.m)
    } else {
        let rows = (room / row_bytes) as usize;
        if rows == 0 {
            return Err(GpuError::LimitExceeded {
                what: format!("matmul a {:?} / out {out_shape:?} (one row)", a.shape()),
                requested: row_bytes,
                limit: room,
                limit_name: "max_storage_buffer_binding_size",
            });
        }
        (1, rows)
    };
    // Workgroups along y are limited too.
    let rows_per = rows_per.min(max_groups * tile_m);
    let groups_x = g.n.div_ceil(tile_n) as u32;

    let dummy_bias;
    let bias_buf = match bias {
        Some(t) => t.buffer(),
        None => {
            dummy_bias = ctx.storage_buffer("matmul no-bias", 4)?;
            &dummy_bias
        }
    };
    let pipeline = ctx.pipeline(&kernel)?;
    let layout = pipeline.get_bind_group_layout(0);
    let mut encoder = ctx.device().create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("matmul") });
    let mut keep = Vec::new();
    let mut b0 = 0usize;
    while b0 < g.batch {
        let nb = batches_per.min(g.batch - b0);
        let mut r0 = 0usize;
        while r0 < g.m {
            let nr = rows_per.min(g.m - r0);
            let a_first = (b0 * g.m + r0) as u64 * k;
            let a_count = if nb > 1 { nb as u64 * m * k } else { nr as u64 * k };
            let c_first = (b0 * g.m + r0) as u64 * n;
            let c_count = if nb > 1 { nb as u64 * m * n } else { nr as u64 * n };
            let (ra, a_off) = range(a.buffer(), a_first, a_count, 4, align);
            let (rc, c_off) = range(out.buffer(), c_first, c_count, 4, align);
            let (rb, b_off) = if g.b_batched {
                range(b.buffer(), b0 as u64 * k * n, nb as u64 * k * n, b_elem, align)
            } else {
                range(b.buffer(), 0, k * n, b_elem, align)
            };
            let rbias = Range { buf: bias_buf, offset: 0, size: bias_buf.size() };
            let p = MatmulParams {
                m: nr as u32,
                k: g.k as u32,
                n: g.n as u32,
                batch: nb as u32,
                a_off,
                b_off,
                c_off,
                bias_off: 0,
                a_bstride: (m * k) as u32,
                b_bstride: if g.b_batched { (k * n) as u32 } else { 0 },
                c_bstride: (m * n) as u32,
                _pad: 0,
            };
            let groups = [groups_x, nr.div_ceil(tile_m) as u32, nb as u32];
            ctx.check_groups(&kernel.label(), groups)?;
            let uniform = ctx.uniform_buffer(bytemuck::bytes_of(&p));
            let entries: Vec<wgpu::BindGroupEntry> = std::iter::once(wgpu::BindGroupEntry { binding: 0, resource: uniform.raw().as_entire_binding() })
                .chain([&ra, &rb, &rbias, &rc].into_iter().enumerate().map(|(i, r)| wgpu::BindGroupEntry {
                    binding: i as u32 + 1,
                    resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                        buffer: r.buf.raw(),
                        offset: r.offset,
                        size: NonZeroU64::new(r.size),
                    }),
                }))
                .collect();
            let bind_group = ctx.device().create_bind_group(&wgpu::BindGroupDescriptor { label: Some("matmul"), layout: &layout, entries: &entries });
            {
                let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some(entry), timestamp_writes: None });
                pass.set_pipeline(&pipeline);
                pass.set_bind_group(0, &bind_group, &[]);
                pass.dispatch_workgroups(groups[0], groups[1], groups[2]);
            }
            keep.push(uniform);
            r0 += nr;
        }
        b0 += nb;
    }
    ctx.queue().submit([encoder.finish()]);
    drop(keep);
    Ok(())
}
