//! Matrix products (`shaders/matmul.wgsl`, `shaders/matmul_sg.wgsl`): batched
//! `out = a·B (+ bias) (then GELU)` with `B = b` or `bᵀ`, `b` in f32 or f16. CPU reference in
//! [`crate::cpu::matmul`].
//!
//! Kernels, picked from [`GpuContext::variant`] (docs/architecture.md §3):
//! - GPU family: `matmul_tiled`, 64×64 workgroup-shared-memory tiles, 4×4 outputs per invocation.
//! - CPU family (lavapipe) with 8-lane subgroups: `matmul_sg`, operands repacked into rgba32f
//!   textures, 32×32 outputs per subgroup, A shared across lanes with subgroupBroadcast (why:
//!   docs/benchmarks.md, "Kernels (lavapipe)").
//! - CPU family without such subgroups: `matmul_cpu`, one lane per row, plain storage buffers.
//!
//! Large operands are split over batches and rows so that no binding exceeds
//! `max_storage_buffer_binding_size` (and no texture exceeds `max_texture_dimension_2d`).

use std::num::NonZeroU64;

use bytemuck::{Pod, Zeroable};

use super::check::shape_err;
use super::encode::{record, CountedTexture};
use super::{DType, GpuContext, GpuError, GpuResult, Kernel, KernelVariant, Tensor, TrackedBuffer};

/// Options of [`matmul`]. `Default` is a plain product.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct MatmulOpts {
    /// `b` is stored `[N, K]` (or `[Bt, N, K]`) and used transposed: `out = a·bᵀ`, the layout
    /// of PyTorch `nn.Linear` weights.
    pub trans_b: bool,
    /// Apply exact (erf) GELU after the bias, fused into the product. erf is Abramowitz &
    /// Stegun 7.1.26 (|error| ≤ 1.5e-7), so GELU's absolute error is ≤ 0.75e-7·|x|.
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
    /// Pretend textures may have at most this many rows (below `max_texture_dimension_2d`),
    /// to exercise the splitting of the CPU-adapter kernel, whose operands live in textures.
    pub max_texture_rows: Option<usize>,
    /// With the CPU family, use the plain storage-buffer kernel that serves adapters without
    /// 8-lane subgroups, even where subgroups exist (so tests cover it on lavapipe).
    pub cpu_fallback: bool,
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

const OP: &str = "matmul";

fn geometry(a: &Tensor, b: &Tensor, bias: Option<&Tensor>, opts: &MatmulOpts) -> GpuResult<(Geometry, Vec<usize>)> {
    let (sa, sb) = (a.shape(), b.shape());
    let both = || format!("a {sa:?} ({:?}), b {sb:?} ({:?}{})", a.dtype(), b.dtype(), if opts.trans_b { ", transposed" } else { "" });
    if a.dtype() != DType::F32 {
        return Err(shape_err(OP, format!("{}: a must be f32", both())));
    }
    if b.dtype() != DType::F32 && b.dtype() != DType::F16 {
        return Err(shape_err(OP, format!("{}: b must be f32 or f16", both())));
    }
    let (batch, m, k) = match *sa {
        [m, k] => (1, m, k),
        [bt, m, k] => (bt, m, k),
        _ => return Err(shape_err(OP, format!("{}: a must be [M, K] or [Bt, M, K]", both()))),
    };
    let (b_batch, kb, n) = match (sb, opts.trans_b) {
        (&[r, c], false) => (None, r, c),
        (&[r, c], true) => (None, c, r),
        (&[bt, r, c], false) => (Some(bt), r, c),
        (&[bt, r, c], true) => (Some(bt), c, r),
        _ => return Err(shape_err(OP, format!("{}: b must be [K, N], [N, K] (trans_b), or batched [Bt, ..]", both()))),
    };
    if kb != k {
        return Err(shape_err(OP, format!("{}: inner dimensions differ (a has K = {k}, b has K = {kb})", both())));
    }
    if let Some(bt) = b_batch {
        if sa.len() != 3 || bt != batch {
            return Err(shape_err(OP, format!("{}: batched b needs a with the same batch count", both())));
        }
    }
    if let Some(bias) = bias {
        if bias.dtype() != DType::F32 || bias.shape() != [n] {
            return Err(shape_err(OP, format!("{}: bias {:?} ({:?}) must be f32 [{n}]", both(), bias.shape(), bias.dtype())));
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

/// Output tile of one workgroup of the `matmul.wgsl` kernels: (rows, columns), entry point.
fn kernel_tile(variant: KernelVariant) -> (usize, usize, &'static str) {
    match variant {
        // 64×64 tile of 16×16 invocations (shaders/matmul.wgsl T_M, T_N).
        KernelVariant::Gpu => (64, 64, "matmul_tiled"),
        // 8 lanes × CPU_N = 16 columns (shaders/matmul.wgsl CPU_LANES, CPU_N).
        KernelVariant::Cpu => (8, 16, "matmul_cpu"),
    }
}

/// Output tile of `matmul_sg.wgsl` (SG_ROWS × SG_COLS) and the subgroup width it is unrolled for.
const SG_ROWS: usize = 32;
const SG_COLS: usize = 32;
const SG_LANES: u32 = 8;

/// Uniform of `matmul_sg.wgsl` (see the WGSL `Params` for each field).
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, Debug, Default)]
pub struct SgParams {
    /// Rows of `a` per batch in this piece.
    pub m: u32,
    /// Inner dimension.
    pub k: u32,
    /// Output columns.
    pub n: u32,
    /// `k` padded to a multiple of 4.
    pub kp: u32,
    /// Element offset of `a` in its bound range.
    pub a_off: u32,
    /// Element offset of `b` in its bound range.
    pub b_off: u32,
    /// Element offset of the output in its bound range.
    pub c_off: u32,
    /// Texture rows per batch of A (`m` padded to the tile).
    pub mp: u32,
    /// Texture rows per batch of Bᵀ (`n` padded to the tile).
    pub np: u32,
    /// Elements between batches of `a`.
    pub a_bstride: u32,
    /// Elements between batches of `b` (0 when shared).
    pub b_bstride: u32,
    /// Elements between batches of the output.
    pub c_bstride: u32,
    /// Padding to 64 bytes.
    pub _pad: [u32; 4],
}

/// How a product is split into pieces: `batches` whole batches at a time, or (when one batch
/// is too large) `rows` rows of one batch at a time.
#[derive(Clone, Copy, Debug)]
struct Split {
    batches: usize,
    rows: usize,
}

/// Splits so that a piece's a, out and b ranges fit in `room` bytes; `row_cap` and `batch_cap`
/// are further limits (workgroup counts, texture height).
fn split(g: &Geometry, room: u64, b_shape: &[usize], a_shape: &[usize], row_cap: usize, batch_cap: usize) -> GpuResult<Split> {
    let (m, k, n) = (g.m as u64, g.k as u64, g.n as u64);
    let b_per_batch = k * n * g.b_dtype.size() as u64;
    if b_per_batch > room {
        return Err(GpuError::LimitExceeded {
            what: format!("matmul b {b_shape:?} (one batch)"),
            requested: b_per_batch,
            limit: room,
            limit_name: "max_storage_buffer_binding_size",
        });
    }
    let row_bytes = (k * 4).max(n * 4).max(1);
    let batch_bytes = (m * row_bytes).max(if g.b_batched { b_per_batch } else { 0 }).max(1);
    let (batches, rows) = if batch_bytes <= room {
        (((room / batch_bytes) as usize).max(1).min(g.batch), g.m)
    } else {
        let rows = (room / row_bytes) as usize;
        if rows == 0 {
            return Err(GpuError::LimitExceeded {
                what: format!("matmul a {a_shape:?} (one row of a or out)"),
                requested: row_bytes,
                limit: room,
                limit_name: "max_storage_buffer_binding_size",
            });
        }
        (1, rows)
    };
    let rows = rows.min(row_cap.max(1));
    let batches = if rows < g.m { 1 } else { batches.min(batch_cap.max(1)) };
    Ok(Split { batches, rows })
}

/// One piece of a split product: batches `b0 .. b0 + nb`, rows `r0 .. r0 + nr` of each.
#[derive(Clone, Copy, Debug)]
struct Piece {
    b0: usize,
    nb: usize,
    r0: usize,
    nr: usize,
}

fn pieces(g: &Geometry, s: Split) -> Vec<Piece> {
    let mut v = Vec::new();
    let mut b0 = 0;
    while b0 < g.batch {
        let nb = s.batches.min(g.batch - b0);
        let mut r0 = 0;
        while r0 < g.m {
            let nr = s.rows.min(g.m - r0);
            v.push(Piece { b0, nb, r0, nr });
            r0 += nr;
        }
        b0 += nb;
    }
    v
}

/// The bound ranges of one piece, with the element offsets inside them.
struct PieceRanges<'a> {
    a: (Range<'a>, u32),
    b: (Range<'a>, u32),
    c: (Range<'a>, u32),
}

fn piece_ranges<'a>(g: &Geometry, pc: Piece, a: &'a Tensor, b: &'a Tensor, out: &'a Tensor, align: u64) -> PieceRanges<'a> {
    let (m, k, n) = (g.m as u64, g.k as u64, g.n as u64);
    let first_row = (pc.b0 * g.m + pc.r0) as u64;
    let rows = if pc.nb > 1 { pc.nb as u64 * m } else { pc.nr as u64 };
    let b_elem = g.b_dtype.size() as u64;
    PieceRanges {
        a: range(a.buffer(), first_row * k, rows * k, 4, align),
        c: range(out.buffer(), first_row * n, rows * n, 4, align),
        b: if g.b_batched { range(b.buffer(), pc.b0 as u64 * k * n, pc.nb as u64 * k * n, b_elem, align) } else { range(b.buffer(), 0, k * n, b_elem, align) },
    }
}

fn entry<'a>(binding: u32, r: &Range<'a>) -> (u32, wgpu::BindingResource<'a>) {
    (binding, wgpu::BindingResource::Buffer(wgpu::BufferBinding { buffer: r.buf.raw(), offset: r.offset, size: NonZeroU64::new(r.size) }))
}

/// Whether `matmul_sg.wgsl` can run: it needs subgroups of exactly [`SG_LANES`] lanes (its
/// broadcasts are unrolled for 8) and textures wide and tall enough for one tile row.
fn sg_usable(ctx: &GpuContext, g: &Geometry) -> bool {
    let info = ctx.adapter_info();
    let max_tex = ctx.limits().max_texture_dimension_2d as usize;
    // K = 0 would make zero-width textures; the storage-buffer kernel handles it.
    g.k > 0
        && ctx.has_subgroups()
        && info.subgroup_min_size == SG_LANES
        && info.subgroup_max_size == SG_LANES
        && g.k.div_ceil(4) <= max_tex
        && g.n.div_ceil(SG_COLS) * SG_COLS <= max_tex
        && SG_ROWS <= max_tex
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
        return Err(shape_err(OP, format!("a {:?}, b {:?}: output {:?} ({:?}) must be f32 {out_shape:?}", a.shape(), b.shape(), out.shape(), out.dtype())));
    }
    if g.batch == 0 || g.m == 0 || g.n == 0 {
        return Ok(());
    }
    let variant = tuning.variant.unwrap_or(ctx.variant());
    let lim = ctx.limits();
    let max_binding = tuning.max_binding_bytes.unwrap_or(u64::MAX).min(lim.max_storage_buffer_binding_size);
    let align = lim.min_storage_buffer_offset_alignment.max(4) as u64;
    // Room left in a binding once its start is rounded down to the alignment.
    let room = max_binding.saturating_sub(align + 4);
    let max_groups = lim.max_compute_workgroups_per_dimension as usize;
    let f = |x: bool| x as u8 as f64;

    let dummy_bias;
    let bias_buf = match bias {
        Some(t) => t.buffer(),
        None => {
            dummy_bias = ctx.storage_buffer("matmul no-bias", 4)?;
            &dummy_bias
        }
    };
    let rbias = Range { buf: bias_buf, offset: 0, size: bias_buf.size() };
    let mut encoder = ctx.device().create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("matmul") });
    let mut keep = Vec::new();

    if variant == KernelVariant::Cpu && !tuning.cpu_fallback && sg_usable(ctx, &g) {
        let max_tex = (lim.max_texture_dimension_2d as usize).min(tuning.max_texture_rows.unwrap_or(usize::MAX)).max(SG_ROWS.max(SG_COLS));
        let np = g.n.div_ceil(SG_COLS) * SG_COLS;
        let mp_full = g.m.div_ceil(SG_ROWS) * SG_ROWS;
        let row_cap = (max_groups * SG_ROWS).min(max_tex / SG_ROWS * SG_ROWS);
        let mut batch_cap = (max_tex / mp_full).min(max_groups);
        if g.b_batched {
            batch_cap = batch_cap.min(max_tex / np);
        }
        let s = split(&g, room, b.shape(), a.shape(), row_cap, batch_cap)?;
        if np > max_tex || (g.b_batched && s.batches * np > max_tex) {
            return Err(GpuError::LimitExceeded {
                what: format!("matmul b {:?} as a texture", b.shape()),
                requested: np as u64,
                limit: max_tex as u64,
                limit_name: "max_texture_dimension_2d",
            });
        }
        let kp = g.k.div_ceil(4) * 4;
        let mp = s.rows.div_ceil(SG_ROWS) * SG_ROWS;
        let tex_a = CountedTexture::rgba32f(ctx, "matmul a (packed)", kp / 4, s.batches * mp);
        let tex_b = CountedTexture::rgba32f(ctx, "matmul b (packed)", kp / 4, if g.b_batched { s.batches } else { 1 } * np);
        let k_pack_a = Kernel::new("matmul_sg", "pack_a");
        let k_pack_b = Kernel::new("matmul_sg", "pack_b").with("TRANS_B", f(opts.trans_b)).with("B_F16", f(g.b_dtype == DType::F16));
        let k_mm = Kernel::new("matmul_sg", "matmul_sg").with("HAS_BIAS", f(bias.is_some())).with("GELU", f(opts.gelu));
        let (m, k, n) = (g.m as u32, g.k as u32, g.n as u32);
        for (i, pc) in pieces(&g, s).into_iter().enumerate() {
            let r = piece_ranges(&g, pc, a, b, out, align);
            let pmp = pc.nr.div_ceil(SG_ROWS) * SG_ROWS;
            let p = SgParams {
                m: pc.nr as u32,
                k,
                n,
                kp: kp as u32,
                a_off: r.a.1,
                b_off: r.b.1,
                c_off: r.c.1,
                mp: pmp as u32,
                np: np as u32,
                a_bstride: m * k,
                b_bstride: if g.b_batched { k * n } else { 0 },
                c_bstride: m * n,
                _pad: [0; 4],
            };
            let pb = bytemuck::bytes_of(&p);
            let qx = (kp / 4).div_ceil(8) as u32;
            record(
                ctx,
                &mut encoder,
                &mut keep,
                &k_pack_a,
                pb,
                vec![entry(1, &r.a.0), (2, wgpu::BindingResource::TextureView(&tex_a.view))],
                [qx, pmp.div_ceil(8) as u32, pc.nb as u32],
            )?;
            if g.b_batched || i == 0 {
                let nbb = if g.b_batched { pc.nb } else { 1 };
                record(
                    ctx,
                    &mut encoder,
                    &mut keep,
                    &k_pack_b,
                    pb,
                    vec![entry(3, &r.b.0), (4, wgpu::BindingResource::TextureView(&tex_b.view))],
                    [qx, np.div_ceil(8) as u32, nbb as u32],
                )?;
            }
            let groups = [(np / SG_COLS) as u32, (pmp / SG_ROWS) as u32, pc.nb as u32];
            record(
                ctx,
                &mut encoder,
                &mut keep,
                &k_mm,
                pb,
                vec![
                    (5, wgpu::BindingResource::TextureView(&tex_a.view)),
                    (6, wgpu::BindingResource::TextureView(&tex_b.view)),
                    entry(7, &rbias),
                    entry(8, &r.c.0),
                ],
                groups,
            )?;
        }
        ctx.queue().submit([encoder.finish()]);
        return Ok(());
    }

    let (tile_m, tile_n, entry_name) = kernel_tile(variant);
    let kernel = Kernel::new("matmul", entry_name)
        .with("TRANS_B", f(opts.trans_b))
        .with("B_F16", f(g.b_dtype == DType::F16))
        .with("HAS_BIAS", f(bias.is_some()))
        .with("GELU", f(opts.gelu));
    let s = split(&g, room, b.shape(), a.shape(), max_groups * tile_m, max_groups)?;
    let groups_x = g.n.div_ceil(tile_n) as u32;
    for pc in pieces(&g, s) {
        let r = piece_ranges(&g, pc, a, b, out, align);
        let p = MatmulParams {
            m: pc.nr as u32,
            k: g.k as u32,
            n: g.n as u32,
            batch: pc.nb as u32,
            a_off: r.a.1,
            b_off: r.b.1,
            c_off: r.c.1,
            bias_off: 0,
            a_bstride: (g.m * g.k) as u32,
            b_bstride: if g.b_batched { (g.k * g.n) as u32 } else { 0 },
            c_bstride: (g.m * g.n) as u32,
            _pad: 0,
        };
        let groups = [groups_x, pc.nr.div_ceil(tile_m) as u32, pc.nb as u32];
        record(
            ctx,
            &mut encoder,
            &mut keep,
            &kernel,
            bytemuck::bytes_of(&p),
            vec![entry(1, &r.a.0), entry(2, &r.b.0), entry(3, &rbias), entry(4, &r.c.0)],
            groups,
        )?;
    }
    ctx.queue().submit([encoder.finish()]);
    Ok(())
}
