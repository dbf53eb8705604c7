//! Dense correlation kernels (`shaders/correlation.wgsl`): all-pairs correlation between two
//! feature maps, best-along-lines reduction (argmax, second best, softmax mass) and local
//! correlation in a (2r+1)² window with bilinear taps. CPU reference in
//! [`crate::cpu::correlation`].

use bytemuck::{Pod, Zeroable};

use super::check::{self, shape_err};
use super::encode::{record, whole_buffer, CountedTexture};
use super::matmul::{matmul_into, MatmulOpts};
use super::transpose;
use super::{groups_2d, groups_exact, groups_for, DType, GpuContext, GpuError, GpuResult, Kernel, Tensor};

/// Uniform of `correlation.wgsl` (field meaning per entry point in the shader).
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, Debug, Default)]
pub struct CorrelationParams {
    /// Channels.
    pub c: u32,
    /// Lines / points.
    pub na: u32,
    /// Line length.
    pub nb: u32,
    /// Map 1 width.
    pub w1: u32,
    /// Map 1 height.
    pub h1: u32,
    /// Map 2 width / grid width of a line.
    pub w2: u32,
    /// Map 2 height.
    pub h2: u32,
    /// Window radius / exclusion radius.
    pub r: u32,
    /// Offset between lines.
    pub line_stride: u32,
    /// Offset between elements of a line.
    pub elem_stride: u32,
    /// Softmax temperature.
    pub tau: f32,
    /// Template radius P (taps) of `corr_patch`.
    pub patch: u32,
    /// Template tap spacing (cells) of `corr_patch`.
    pub patch_step: u32,
    /// `template_ncc`: first placement x (cells); `corr_patch`: first point of the chunk.
    pub win_x0: u32,
    /// `template_ncc`: first placement y (cells).
    pub win_y0: u32,
    /// `template_ncc`: placements along x.
    pub win_w: u32,
    /// `template_ncc`: placements along y.
    pub win_h: u32,
    /// Padding to 80 bytes.
    pub _pad0: u32,
    /// Padding.
    pub _pad1: u32,
}

/// All-pairs correlation `S[i, j] = Σ_c A[c, i] B[c, j]` of two feature maps `[C, Ha, Wa]`,
/// `[C, Hb, Wb]`: `S` is `[Ha·Wa, Hb·Wb]` (rows: positions of A, row-major).
pub fn corr_all(ctx: &GpuContext, a: &Tensor, b: &Tensor) -> GpuResult<Tensor> {
    let [ca, ha, wa] = check::chw("corr_all", a)?;
    let [cb, hb, wb] = check::chw("corr_all", b)?;
    if ca != cb {
        return Err(shape_err("corr_all", format!("channel counts differ: A has {ca}, B has {cb}")));
    }
    let out = Tensor::empty(ctx, "corr_all", &[ha * wa, hb * wb], DType::F32)?;
    corr_all_into(ctx, a, b, &out)?;
    Ok(out)
}

/// [`corr_all`] into a caller's `[Ha·Wa, Hb·Wb]` tensor.
pub fn corr_all_into(ctx: &GpuContext, a: &Tensor, b: &Tensor, out: &Tensor) -> GpuResult<()> {
    let [ca, ha, wa] = check::chw("corr_all", a)?;
    let [cb, hb, wb] = check::chw("corr_all", b)?;
    if ca != cb {
        return Err(shape_err("corr_all", format!("channel counts differ: A has {ca}, B has {cb}")));
    }
    let (na, nb) = (ha * wa, hb * wb);
    check::out("corr_all", out, &[na, nb])?;
    // A matmul Aᵀ·B over the channels: the adapter's best product kernel (on CPU adapters the
    // texture-fed `matmul_sg`, 3× the storage-buffer loop this used to be at the demo's
    // 1296 × 1296 × 81; docs/benchmarks.md, session 4). Aᵀ is the token layout [Na, C] of A.
    let at = transpose::nchw_to_tokens(ctx, &a.reshape(&[1, ca, ha, wa])?)?;
    matmul_into(ctx, &at, &b.reshape(&[1, cb, nb])?, None, &MatmulOpts::default(), &out.reshape(&[1, na, nb])?)
}

/// Which lines of a score matrix `[rows, cols]` to reduce.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Along {
    /// Every row (best B position for each A position).
    Rows,
    /// Every column (best A position for each B position).
    Cols,
}

/// Per line of `s` (`[rows, cols]`): `[lines, 4]` = (argmax as f32, max, best outside the
/// (2·excl+1)² neighbourhood of the argmax on a grid of width `grid_w`, softmax mass at
/// temperature `tau`). See [`crate::cpu::correlation::best_along`].
pub fn best_along(ctx: &GpuContext, s: &Tensor, along: Along, grid_w: usize, excl: usize, tau: f32) -> GpuResult<Tensor> {
    let lines = match (s.shape(), along) {
        ([r, _], Along::Rows) | ([_, r], Along::Cols) => *r,
        (sh, _) => return Err(shape_err("best_along", format!("expected an f32 [rows, cols] matrix, got {sh:?}"))),
    };
    let out = Tensor::empty(ctx, "best_along", &[lines, 4], DType::F32)?;
    best_along_into(ctx, s, along, grid_w, excl, tau, &out)?;
    Ok(out)
}

/// [`best_along`] into a caller's `[lines, 4]` tensor. A matrix whose rows are whole vec4s
/// (`cols % 4 == 0`) is read four elements per load (same results).
pub fn best_along_into(ctx: &GpuContext, s: &Tensor, along: Along, grid_w: usize, excl: usize, tau: f32, out: &Tensor) -> GpuResult<()> {
    best_along_into_as(ctx, s, along, grid_w, excl, tau, out, false)
}

/// [`best_along_into`], with the one-element-per-load kernel forced when `force_scalar` (the
/// tests compare the two).
#[allow(clippy::too_many_arguments)]
pub fn best_along_into_as(ctx: &GpuContext, s: &Tensor, along: Along, grid_w: usize, excl: usize, tau: f32, out: &Tensor, force_scalar: bool) -> GpuResult<()> {
    let (rows, cols) = match s.shape() {
        [r, c] if s.dtype() == DType::F32 => (*r, *c),
        sh => return Err(shape_err("best_along", format!("expected an f32 [rows, cols] matrix, got {sh:?}"))),
    };
    if tau.is_nan() || tau <= 0.0 {
        return Err(shape_err("best_along", format!("tau must be > 0, got {tau}")));
    }
    let (lines, len, ls, es) = match along {
        Along::Rows => (rows, cols, cols, 1),
        Along::Cols => (cols, rows, 1, cols),
    };
    if grid_w == 0 || len % grid_w != 0 {
        return Err(shape_err("best_along", format!("grid width {grid_w} does not divide the line length {len}")));
    }
    check::out("best_along", out, &[lines, 4])?;
    let p = CorrelationParams {
        na: lines as u32,
        nb: len as u32,
        w2: grid_w as u32,
        r: excl as u32,
        line_stride: ls as u32,
        elem_stride: es as u32,
        tau,
        ..Default::default()
    };
    let wg = ctx.limits().max_compute_workgroups_per_dimension;
    if cols % 4 == 0 && !force_scalar {
        // Whole vec4 rows: four elements per load (rows), or four columns per invocation.
        let (entry, threads) = match along {
            Along::Rows => ("best_rows4", lines),
            Along::Cols => ("best_cols4", lines / 4),
        };
        let mut encoder = ctx.device().create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some(entry) });
        let mut keep = Vec::new();
        record(
            ctx,
            &mut encoder,
            &mut keep,
            &Kernel::new("correlation", entry),
            bytemuck::bytes_of(&p),
            vec![(3, whole_buffer(out)), (9, whole_buffer(s))],
            groups_2d(groups_for(threads, 64), wg),
        )?;
        ctx.queue().submit([encoder.finish()]);
        return Ok(());
    }
    let groups = groups_2d(groups_for(lines, 64), wg);
    ctx.dispatch(&Kernel::new("correlation", "best_along"), bytemuck::bytes_of(&p), &[s.buffer(), s.buffer(), out.buffer()], groups)
}

/// Local correlation of `f1` `[C, H1, W1]` at `pts[n].0..2` against `f2` `[C, H2, W2]` in a
/// (2r+1)² window of integer offsets around `pts[n].2..4` (feature-map pixel coordinates,
/// centres at +0.5, bilinear taps, zero outside): `[N, (2r+1)²]`, offsets row-major (dy outer).
pub fn corr_local(ctx: &GpuContext, f1: &Tensor, f2: &Tensor, pts: &[[f32; 4]], r: usize) -> GpuResult<Tensor> {
    let k = 2 * r + 1;
    let out = Tensor::empty(ctx, "corr_local", &[pts.len(), k * k], DType::F32)?;
    corr_local_into(ctx, f1, f2, pts, r, &out)?;
    Ok(out)
}

/// [`corr_local`] into a caller's `[N, (2r+1)²]` tensor.
pub fn corr_local_into(ctx: &GpuContext, f1: &Tensor, f2: &Tensor, pts: &[[f32; 4]], r: usize, out: &Tensor) -> GpuResult<()> {
    let [c1, h1, w1] = check::chw("corr_local", f1)?;
    let [c2, h2, w2] = check::chw("corr_local", f2)?;
    if c1 != c2 {
        return Err(shape_err("corr_local", format!("channel counts differ: map 1 has {c1}, map 2 has {c2}")));
    }
    let k = 2 * r + 1;
    check::out("corr_local", out, &[pts.len(), k * k])?;
    if pts.is_empty() {
        return Ok(());
    }
    let flat: Vec<f32> = pts.iter().flatten().copied().collect();
    let pt = Tensor::from_f32(ctx, "corr_local points", &[pts.len(), 4], &flat)?;
    let p =
        CorrelationParams { c: c1 as u32, na: pts.len() as u32, w1: w1 as u32, h1: h1 as u32, w2: w2 as u32, h2: h2 as u32, r: r as u32, ..Default::default() };
    let groups = groups_2d(groups_for(pts.len() * k * k, 64), ctx.limits().max_compute_workgroups_per_dimension);
    ctx.dispatch(&Kernel::new("correlation", "corr_local"), bytemuck::bytes_of(&p), &[f1.buffer(), f2.buffer(), out.buffer(), pt.buffer()], groups)
}

pub use crate::cpu::correlation::TemplateFrame;

/// Template matching by ZNCC: for point n, the (2P+1)² template of `f1` around
/// `pts[n].0..2` (taps `step` cells apart, bilinear) against `f2` around the cell containing
/// `pts[n].2..4` shifted by each integer offset of the (2r+1)² window (taps at cell centres;
/// taps falling outside `f2` are dropped from both sides). Output `[N, (2r+1)²]` in [−1, 1],
/// offsets row-major (dy outer). See [`crate::cpu::correlation::corr_patch`].
pub fn corr_patch(ctx: &GpuContext, f1: &Tensor, f2: &Tensor, pts: &[[f32; 4]], r: usize, patch: usize, step: usize) -> GpuResult<Tensor> {
    let k = 2 * r + 1;
    let out = Tensor::empty(ctx, "corr_patch", &[pts.len(), k * k], DType::F32)?;
    corr_patch_into(ctx, f1, f2, pts, r, patch, step, &out)?;
    Ok(out)
}

/// [`corr_patch`] into a caller's `[N, (2r+1)²]` tensor. Map 2 and the gathered templates
/// go through rgba32f textures: maps or templates past `max_texture_dimension_2d` (or
/// `max_texture_array_layers` channel groups) are refused with `LimitExceeded`; points are
/// processed in chunks of at most one texture height.
#[allow(clippy::too_many_arguments)]
pub fn corr_patch_into(ctx: &GpuContext, f1: &Tensor, f2: &Tensor, pts: &[[f32; 4]], r: usize, patch: usize, step: usize, out: &Tensor) -> GpuResult<()> {
    corr_patch_into_chunked(ctx, f1, f2, pts, r, patch, step, out, None)
}

/// [`corr_patch_into`] with the points per chunk capped at `max_chunk` as well (tests exercise
/// the chunking with it).
#[allow(clippy::too_many_arguments)]
pub fn corr_patch_into_chunked(
    ctx: &GpuContext,
    f1: &Tensor,
    f2: &Tensor,
    pts: &[[f32; 4]],
    r: usize,
    patch: usize,
    step: usize,
    out: &Tensor,
    max_chunk: Option<usize>,
) -> GpuResult<()> {
    let (map1, map2) = (pack_map(ctx, f1)?, pack_map(ctx, f2)?);
    let opts = CorrPatchOpts { max_chunk, ..CorrPatchOpts::default() };
    corr_patch_packed_into(ctx, &map1, &map2, &TemplateFrame::IDENTITY, pts, r, patch, step, out, &opts)
}

/// Map 2 of [`corr_patch`] packed into an rgba32f texture array (layer l = channels 4l..4l+3)
/// once, for any number of [`corr_patch_packed`] calls against it (the matcher searches the
/// same map level for every hypothesis and pass). Counted in the device-memory counter.
pub struct PackedMap<'a> {
    tex: CountedTexture<'a>,
    /// The map itself (template gathers from maps past [`TEXTURE_GATHER_CHANNELS`] read it).
    tensor: Tensor,
    c: usize,
    h: usize,
    w: usize,
}

/// Most channels a template is gathered for from a packed map 1 (three rgba texel layers, the
/// shader's unrolling); maps with more are gathered from their storage buffer.
pub const TEXTURE_GATHER_CHANNELS: usize = 12;

/// Uniform of `template_gather_tex`: the channel mixing matrix, row c at `m[3c..3c+3]`
/// (12 × 12, zero beyond the channels).
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct MixParams {
    m: [[f32; 4]; 36],
}

/// The template channel mixing of `frame` for `c` channels (c ≤ 12): identity, or each
/// orientation channel the linear interpolation of two bins (see [`TemplateFrame`]).
fn mix_params(frame: &TemplateFrame, c: usize) -> MixParams {
    let mut m = [[0.0f32; 4]; 36];
    let mut set = |row: usize, col: usize, v: f32| m[3 * row + col / 4][col % 4] += v;
    for ch in 0..c {
        if frame.bins >= 2 {
            let b = frame.bins;
            let g0 = ch / b * b;
            let kf = (ch - g0) as f32 + frame.bin_shift;
            let lo = kf.floor();
            let a = kf - lo;
            let k0 = (lo as i64).rem_euclid(b as i64) as usize;
            set(ch, g0 + k0, 1.0 - a);
            set(ch, g0 + (k0 + 1) % b, a);
        } else {
            set(ch, ch, 1.0);
        }
    }
    MixParams { m }
}

impl PackedMap<'_> {
    /// (channels, height, width) of the packed map.
    pub fn shape(&self) -> (usize, usize, usize) {
        (self.c, self.h, self.w)
    }
}

/// Packs `f2` (`[C, H, W]` f32) for [`corr_patch_packed`]; `LimitExceeded` past
/// `max_texture_dimension_2d` or `max_texture_array_layers` (channel groups of 4).
pub fn pack_map<'a>(ctx: &'a GpuContext, f2: &Tensor) -> GpuResult<PackedMap<'a>> {
    let [c, h, w] = check::chw("corr_patch", f2)?;
    let layers = c.div_ceil(4);
    let lim = ctx.limits();
    let max_tex = lim.max_texture_dimension_2d as usize;
    for (what, n, limit, name) in [
        ("corr_patch map 2 width", w, max_tex, "max_texture_dimension_2d"),
        ("corr_patch map 2 height", h, max_tex, "max_texture_dimension_2d"),
        ("corr_patch map 2 layers (channels / 4)", layers, lim.max_texture_array_layers as usize, "max_texture_array_layers"),
    ] {
        if n > limit {
            return Err(GpuError::LimitExceeded { what: what.into(), requested: n as u64, limit: limit as u64, limit_name: name });
        }
    }
    let tex = CountedTexture::rgba32f_layers(ctx, "corr_patch map 2", w.max(1), h.max(1), Some(layers.max(1)));
    if c * h * w > 0 {
        let p = CorrelationParams { c: c as u32, w2: w as u32, h2: h as u32, ..Default::default() };
        let mut encoder = ctx.device().create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("corr_patch pack") });
        let mut keep = Vec::new();
        record(
            ctx,
            &mut encoder,
            &mut keep,
            &Kernel::new("correlation", "pack_map"),
            bytemuck::bytes_of(&p),
            vec![(2, whole_buffer(f2)), (5, tex.binding())],
            [groups_for(w, 64), groups_exact(h), groups_exact(layers)],
        )?;
        ctx.queue().submit([encoder.finish()]);
    }
    Ok(PackedMap { tex, tensor: f2.clone(), c, h, w })
}

/// Options of [`corr_patch_packed_into`].
#[derive(Clone, Copy, Debug, Default)]
pub struct CorrPatchOpts {
    /// Points per chunk at most (besides the texture height); tests exercise the chunking.
    pub max_chunk: Option<usize>,
    /// Use the generic kernels (templates gathered from map 1's buffer, the one-offset-per-
    /// invocation ZNCC) even where the texture gather and a row kernel of
    /// `corr_patch_rows.wgsl` fit (tests compare the two).
    pub generic: bool,
}

/// The unrolled kernels of `shaders/corr_patch_rows.wgsl` (scripts/gen_corr_patch_rows.py):
/// (largest window radius, template radius, tap step, entry point). A call whose template
/// radius and step match one, and whose radius is at most its largest, takes the smallest such.
pub const ROW_KERNELS: &[(usize, usize, usize, &str)] = &[
    (2, 4, 3, "corr_patch_r2_p4_s3"),
    (3, 4, 3, "corr_patch_r3_p4_s3"),
    (4, 4, 3, "corr_patch_r4_p4_s3"),
    (3, 3, 2, "corr_patch_r3_p3_s2"),
    (4, 3, 2, "corr_patch_r4_p3_s2"),
    (8, 3, 2, "corr_patch_r8_p3_s2"),
    (12, 3, 2, "corr_patch_r12_p3_s2"),
    (16, 3, 2, "corr_patch_r16_p3_s2"),
    (24, 3, 2, "corr_patch_r24_p3_s2"),
];

/// The row kernel for (r, patch, step), if one fits: (largest radius, entry point).
pub fn row_kernel(r: usize, patch: usize, step: usize) -> Option<(usize, &'static str)> {
    ROW_KERNELS.iter().filter(|k| k.1 == patch && k.2 == step && r <= k.0).min_by_key(|k| k.0).map(|k| (k.0, k.3))
}

/// [`corr_patch`] between packed maps (pack each once for many calls), with the templates
/// sampled through `frame` (see [`TemplateFrame`]): `pts[n].0..2` are template-frame cell
/// coordinates. See [`crate::cpu::correlation::corr_patch_framed`].
#[allow(clippy::too_many_arguments)]
pub fn corr_patch_packed(
    ctx: &GpuContext,
    f1: &PackedMap<'_>,
    map: &PackedMap<'_>,
    frame: &TemplateFrame,
    pts: &[[f32; 4]],
    r: usize,
    patch: usize,
    step: usize,
) -> GpuResult<Tensor> {
    let k = 2 * r + 1;
    let out = Tensor::empty(ctx, "corr_patch", &[pts.len(), k * k], DType::F32)?;
    corr_patch_packed_into(ctx, f1, map, frame, pts, r, patch, step, &out, &CorrPatchOpts::default())?;
    Ok(out)
}

/// [`corr_patch_packed`] into a caller's `[N, (2r+1)²]` tensor.
#[allow(clippy::too_many_arguments)]
pub fn corr_patch_packed_into(
    ctx: &GpuContext,
    f1: &PackedMap<'_>,
    map: &PackedMap<'_>,
    frame: &TemplateFrame,
    pts: &[[f32; 4]],
    r: usize,
    patch: usize,
    step: usize,
    out: &Tensor,
    opts: &CorrPatchOpts,
) -> GpuResult<()> {
    let (c1, h1, w1) = f1.shape();
    let (c2, h2, w2) = map.shape();
    if c1 != c2 {
        return Err(shape_err("corr_patch", format!("channel counts differ: map 1 has {c1}, map 2 has {c2}")));
    }
    if step == 0 {
        return Err(shape_err("corr_patch", "template tap spacing must be >= 1".into()));
    }
    if !frame.homography.iter().all(|v| v.is_finite()) || !frame.bin_shift.is_finite() {
        return Err(shape_err("corr_patch", format!("template frame must be finite, got {:?} shift {}", frame.homography, frame.bin_shift)));
    }
    if frame.bins >= 2 && c1 % frame.bins != 0 {
        return Err(shape_err("corr_patch", format!("{c1} channels are not whole groups of {} orientation bins", frame.bins)));
    }
    let k = 2 * r + 1;
    check::out("corr_patch", out, &[pts.len(), k * k])?;
    if pts.is_empty() {
        return Ok(());
    }
    let kt = 2 * patch + 1;
    let layers = c1.div_ceil(4);
    let lim = ctx.limits();
    let max_tex = lim.max_texture_dimension_2d as usize;
    if kt * kt * layers > max_tex {
        return Err(GpuError::LimitExceeded {
            what: "corr_patch template texels (taps × channels / 4)".into(),
            requested: (kt * kt * layers) as u64,
            limit: max_tex as u64,
            limit_name: "max_texture_dimension_2d",
        });
    }
    let flat: Vec<f32> = pts.iter().flatten().copied().collect();
    let pt = Tensor::from_f32(ctx, "corr_patch points", &[pts.len(), 4], &flat)?;
    let mut g = frame.homography.to_vec();
    g.extend_from_slice(&[frame.bin_shift, frame.bins as f32, 0.0]);
    let gt = Tensor::from_f32(ctx, "corr_patch template frame", &[g.len()], &g)?;
    let p = CorrelationParams {
        c: c1 as u32,
        na: pts.len() as u32,
        w1: w1 as u32,
        h1: h1 as u32,
        w2: w2 as u32,
        h2: h2 as u32,
        r: r as u32,
        patch: patch as u32,
        patch_step: step as u32,
        ..Default::default()
    };
    let rows = if opts.generic { None } else { row_kernel(r, patch, step) };
    // Map 1 from its texture when it fits the gather's unrolling, else from its buffer.
    let mix = (c1 <= TEXTURE_GATHER_CHANNELS && !opts.generic).then(|| ctx.uniform_buffer(bytemuck::bytes_of(&mix_params(frame, c1))));
    let mut encoder = ctx.device().create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("corr_patch") });
    let mut keep = Vec::new();
    // Points in chunks of at most one texture's height of templates.
    let mut textures = Vec::new();
    let mut n0 = 0;
    let wg = lim.max_compute_workgroups_per_dimension;
    while n0 < pts.len() {
        let n = (pts.len() - n0).min(max_tex).min(opts.max_chunk.unwrap_or(usize::MAX).max(1));
        let pc = CorrelationParams { na: n as u32, win_x0: n0 as u32, ..p };
        let pcb = bytemuck::bytes_of(&pc);
        let tpl_tex = CountedTexture::rgba32f(ctx, "corr_patch templates", kt * kt * layers, n);
        let gather_groups = groups_2d(groups_for(n * kt * kt, 64), wg);
        match &mix {
            Some(mix) => record(
                ctx,
                &mut encoder,
                &mut keep,
                &Kernel::new("correlation", "template_gather_tex"),
                pcb,
                vec![(4, whole_buffer(&pt)), (6, tpl_tex.binding()), (10, whole_buffer(&gt)), (11, f1.tex.binding()), (12, mix.raw().as_entire_binding())],
                gather_groups,
            )?,
            None => record(
                ctx,
                &mut encoder,
                &mut keep,
                &Kernel::new("correlation", "template_gather"),
                pcb,
                vec![(1, whole_buffer(&f1.tensor)), (4, whole_buffer(&pt)), (6, tpl_tex.binding()), (10, whole_buffer(&gt))],
                gather_groups,
            )?,
        }
        let binds = vec![(3, whole_buffer(out)), (4, whole_buffer(&pt)), (7, map.tex.binding()), (8, tpl_tex.binding())];
        match rows {
            // One invocation per (point, window row of the kernel's largest radius).
            Some((rmax, entry)) => {
                record(ctx, &mut encoder, &mut keep, &Kernel::new("corr_patch_rows", entry), pcb, binds, groups_2d(groups_for(n * (2 * rmax + 1), 64), wg))?
            }
            None => record(ctx, &mut encoder, &mut keep, &Kernel::new("correlation", "corr_patch"), pcb, binds, groups_2d(groups_for(n * k * k, 64), wg))?,
        }
        textures.push(tpl_tex);
        n0 += n;
    }
    ctx.queue().submit([encoder.finish()]);
    drop((keep, textures, gt, pt, mix));
    Ok(())
}

/// Masked template matching: ZNCC over channels and the masked-in taps of `template`
/// `[C, th, tw]` (mask `[th, tw]`, 1 = use) against `map` `[C, H, W]`, for the placements whose
/// top-left cell is `(x0 + i, y0 + j)`, i < `win[0]`, j < `win[1]`; taps beyond the map are
/// dropped. Output `[win[1], win[0]]` in [−1, 1]. See [`crate::cpu::correlation::template_ncc`].
pub fn template_ncc(ctx: &GpuContext, template: &Tensor, mask: &Tensor, map: &Tensor, origin: [usize; 2], win: [usize; 2]) -> GpuResult<Tensor> {
    let out = Tensor::empty(ctx, "template_ncc", &[win[1], win[0]], DType::F32)?;
    template_ncc_into(ctx, template, mask, map, origin, &out)?;
    Ok(out)
}

/// [`template_ncc`] into a caller's `[win_h, win_w]` tensor (the window size is its shape).
pub fn template_ncc_into(ctx: &GpuContext, template: &Tensor, mask: &Tensor, map: &Tensor, origin: [usize; 2], out: &Tensor) -> GpuResult<()> {
    let [c1, h1, w1] = check::chw("template_ncc", template)?;
    let [c2, h2, w2] = check::chw("template_ncc", map)?;
    if c1 != c2 {
        return Err(shape_err("template_ncc", format!("channel counts differ: template has {c1}, map has {c2}")));
    }
    check::exact("template_ncc", "mask", mask, DType::F32, &[h1, w1])?;
    let (wh, ww) = match out.shape() {
        [a, b] if out.dtype() == DType::F32 => (*a, *b),
        s => return Err(shape_err("template_ncc", format!("output must be f32 [win_h, win_w], got {s:?}"))),
    };
    let p = CorrelationParams {
        c: c1 as u32,
        w1: w1 as u32,
        h1: h1 as u32,
        w2: w2 as u32,
        h2: h2 as u32,
        win_x0: origin[0] as u32,
        win_y0: origin[1] as u32,
        win_w: ww as u32,
        win_h: wh as u32,
        ..Default::default()
    };
    let groups = groups_2d(groups_for(ww * wh, 64), ctx.limits().max_compute_workgroups_per_dimension);
    ctx.dispatch(&Kernel::new("correlation", "template_ncc"), bytemuck::bytes_of(&p), &[template.buffer(), map.buffer(), out.buffer(), mask.buffer()], groups)
}
