//! Weight-free retrieval: the query's structural (CFOG) descriptor, warped by rotation and scale
//! hypotheses around the telemetry prior, scored by masked NCC at every cell of the rotated
//! search area's descriptor (GPU, every hypothesis at once in the frequency domain:
//! [`crate::gpu::template_fft`], the canvas spectra computed once), then top-N peaks with
//! non-maximum suppression.
//!
//! Why this design (docs/architecture.md §11): the thermal–visible gap inverts contrast, so the
//! descriptor must be sign-invariant (orientation folded to 0–180°), and one template at one
//! angle and one scale collapses under normal heading (±10°) and height (±5 %) errors, so the
//! search covers rotation and scale, coarse to fine; PnP later recovers the exact heading.
//!
//! The pipeline hands in the query resampled onto the ground plane by its pitch and height priors
//! ([`crate::geo::camera::ground_rectification`], `rectify`), with its validity mask: an oblique
//! frame's keystone would otherwise stretch the template against the ortho-photo. Measured on the
//! 31 simulated scenes (docs/benchmarks.md, session 8): Recall@5 95.2 → 96.2 % with exact
//! telemetry and 94.6 → 96.8 % with noisy telemetry.
//!
//! Frames: the search area is the rotated canvas of [`crate::geo::search::RotatedArea`] (the
//! prior heading points up, map GSD). A hypothesis δ rotates the query clockwise on screen by δ:
//! the true yaw is `prior + δ`. Scale `m` multiplies the prior's query-to-map scale: the true
//! footprint is `m` times the prior's.

use crate::geo::camera::GroundRectification;
use crate::geo::search::{PreparedSearch, Viewport};
use crate::gpu::template_fft::{self, ChannelMeans, NccScoring, TemplateInput};
use crate::gpu::{resample, structural, warp, DType, GpuContext, GpuError, GpuResult, Tensor};
use crate::imaging::GrayImage;

use super::{Candidate, Heatmap};

/// Descriptor cell, canvas pixels: coarse enough for a fast exhaustive search, fine enough that
/// the peak lands within a fraction of a tile.
pub const RETRIEVAL_STRIDE: usize = 8;
/// The descriptor's channels are pooled to this stride (canvas pixels) before the smoothing and
/// normalisation, as the matcher's are (`StructuralParams::base_stride`): a quarter of the pixels
/// and half the blur radius for those passes, which were a third of a demo query's retrieval
/// time at the full resolution (docs/benchmarks.md, session 12). 1: the full-resolution CFOG.
pub const RETRIEVAL_BASE_STRIDE: usize = 2;
/// Orientation bins over 0–180° (docs/architecture.md §11 prototype: 9).
pub const RETRIEVAL_BINS: usize = 9;
/// Gaussian σ of the channel smoothing, canvas pixels (docs/architecture.md §11: 2 px).
pub const RETRIEVAL_SIGMA_PX: f32 = 2.0;
/// Per-pixel normalisation floor of the CFOG channels (standardised-image gradient units).
pub const RETRIEVAL_EPS: f32 = 0.05;
/// Heading hypotheses around the prior, degrees (covers the ±10° heading errors of issue 6).
pub const HEADING_OFFSETS_DEG: [f64; 5] = [-10.0, -5.0, 0.0, 5.0, 10.0];
/// Scale hypotheses: the prior's only. The NCC of a smaller template peaks higher by chance, so
/// 0.9 and 1.1 beside 1.0 mostly added decoys: with the prior's scale alone, Recall@1 / @5 over
/// the dev scenes, the suite and the held-out pairs (384 queries, under exact telemetry and
/// ±5 % height with ±1–3° pitch errors) went 263 / 340 → 283 / 345, the localization within
/// 5 / 10 / 20 m stayed within the seeds' spread, and the search took a third of the
/// hypotheses (docs/benchmarks.md, "One scale"); with ±15 % height errors as well (72 queries)
/// the grid 0.9 / 1.0 / 1.1 ranked no better (Recall@5 61 against 62).
pub const SCALES: [f64; 1] = [1.0];
/// Exponent γ of the template-size normalisation (see [`StructuralRetrievalParams::size_exponent`]):
/// 0, raw NCC. Measured on the 31 simulated scenes (docs/benchmarks.md, session 9): γ = 0.25
/// balances the scales decoys pick (64 % took 0.9 with raw NCC) and lifts exact-telemetry
/// Acc@20 from 89.2 to 91.9 %, but lowers it under heading/pitch/height noise from 88.7 to
/// 86.6 %, so the default stays raw NCC (`--set retrieval.structural.size_exponent=0.25`
/// where the telemetry is known to be good).
pub const SIZE_EXPONENT: f64 = 0.0;
/// Largest shorter side of the query footprint on the canvas the search runs on, pixels: a map
/// finer than this needs is searched on a canvas resampled down so the footprint spans this
/// (the descriptor's cells, blur and stride are in canvas pixels, so a fine map would otherwise
/// cost as its pixel count: 10.3 s of retrieval per 640 × 512 query at 250–350 m on a 0.3 m/px
/// map, 1.9 s when resampled; docs/benchmarks.md, "Fine maps"). 20 cells of
/// [`RETRIEVAL_STRIDE`]: above every footprint of the dev scenes and the suite (49–143 px, 6–18
/// cells), which are never resampled; 13 cells (stride 16) lost 11 of 96 dev queries at 20 m.
pub const RETRIEVAL_MAX_FOOTPRINT_PX: f64 = 160.0;
/// Least shorter side of the query footprint on the canvas the search runs on, pixels: a map
/// coarser than the frame (a footprint of a few dozen map pixels, e.g. 2 m/px under a frame
/// 150 m above the ground) is searched on the canvas resampled up so the footprint spans this,
/// 12 cells of [`RETRIEVAL_STRIDE`] instead of 3–8: the resampling adds no detail, but the
/// cells, the blur and the stride, all in canvas pixels, then describe the footprint as finely
/// as a larger one's. Below every footprint of the dev scenes and the demo (111–153 px), so
/// only coarser maps are resampled; on the suite (footprints 26–143 px) it lifted Recall@5
/// (see docs/benchmarks.md, "Coarse maps").
pub const RETRIEVAL_MIN_FOOTPRINT_PX: f64 = 96.0;
/// Largest factor the canvas is resampled up by for a small footprint (bounds the search's
/// cost, which grows with the square of it).
pub const RETRIEVAL_MAX_UPSAMPLE: f64 = 4.0;
/// Largest canvas an enlargement may make, pixels (2048²: its base-stride CFOG channels take
/// 38 MB, within every storage binding; the suite's and the held-out pairs' enlarged canvases
/// are at most 1.64 Mpx). A wider search area on a coarse map is enlarged less, never shrunk.
pub const RETRIEVAL_MAX_ENLARGED_PX: f64 = 2048.0 * 2048.0;
/// The means the descriptor NCC subtracts (see [`ChannelMeans`]): each channel's own. The
/// joint mean (the flattened descriptor's NCC, 6 instead of 2C + 4 correlations) took 0.88× the
/// CPU time on the 320 × 256 dev scenes but lost 4 of 96 queries at Recall@1 there and 5 of 96
/// on the 640 × 512 suite scenes, and 2 queries per seed at 20 m on one dev scene
/// (docs/benchmarks.md, "Cheaper settings, measured"), so it is an option
/// (`retrieval.structural.channel_means = "joint"`).
pub const CHANNEL_MEANS: ChannelMeans = ChannelMeans::PerChannel;
/// A cell counts as covered when this share of its pixels is valid (excludes rotation borders).
pub const COVERED: f32 = 0.99;
/// Least share of the template's cells that must overlap valid map cells for a score.
pub const MIN_OVERLAP: f32 = 0.5;
/// Least overlap for a score whatever the template's size, cells (one: a score needs a cell).
const MIN_OVERLAP_CELLS: f32 = 1.0;
/// Peaks closer than this share of the tile side suppress each other.
pub const NMS_TILE_SHARE: f64 = 0.5;

/// Parameters of [`retrieve`].
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct StructuralRetrievalParams {
    /// Descriptor cell, canvas pixels.
    pub stride: usize,
    /// Stride the channels are pooled to before smoothing, canvas pixels (divides `stride`).
    pub base_stride: usize,
    /// Orientation bins.
    pub bins: usize,
    /// Channel smoothing σ, canvas pixels.
    pub sigma_px: f32,
    /// Normalisation floor.
    pub eps: f32,
    /// Heading offsets searched, degrees (clockwise).
    pub heading_offsets_deg: Vec<f64>,
    /// Scale factors searched.
    pub scales: Vec<f64>,
    /// Least template overlap for a score, share of the template's cells.
    pub min_overlap: f32,
    /// NMS radius as a share of the tile side.
    pub nms_tile_share: f64,
    /// Resample the query onto the ground plane (pitch and height priors, flat ground) before
    /// searching, so an oblique frame's template has the map's geometry rather than a keystone.
    pub rectify: bool,
    /// Compare hypotheses of different template sizes fairly: each score is multiplied by
    /// `(cells / largest template's cells)^γ`. Under no match the NCC of n independent cells
    /// spreads as 1/√n (γ = 0.5, a z-score), so a smaller template's chance peaks are higher;
    /// 0 compares raw NCC.
    pub size_exponent: f64,
    /// Which means the descriptor NCC subtracts: `per_channel` (each orientation channel's
    /// own) or `joint` (one over the flattened descriptor).
    pub channel_means: ChannelMeans,
    /// Largest shorter side of the query footprint on the searched canvas, canvas pixels: a
    /// larger footprint (a map finer than the frame needs) is searched on the canvas resampled
    /// down by `max_footprint_px / footprint` (see [`RETRIEVAL_MAX_FOOTPRINT_PX`]).
    pub max_footprint_px: f64,
    /// Least shorter side of the query footprint on the searched canvas, canvas pixels: a
    /// smaller footprint (a map coarser than the frame) is searched on the canvas resampled up
    /// by `min_footprint_px / footprint` (at most [`RETRIEVAL_MAX_UPSAMPLE`]), so the template
    /// keeps enough descriptor cells; 0: never upsampled; above `max_footprint_px`: that.
    pub min_footprint_px: f64,
}

impl Default for StructuralRetrievalParams {
    fn default() -> Self {
        Self {
            stride: RETRIEVAL_STRIDE,
            base_stride: RETRIEVAL_BASE_STRIDE,
            bins: RETRIEVAL_BINS,
            sigma_px: RETRIEVAL_SIGMA_PX,
            eps: RETRIEVAL_EPS,
            heading_offsets_deg: HEADING_OFFSETS_DEG.to_vec(),
            scales: SCALES.to_vec(),
            min_overlap: MIN_OVERLAP,
            nms_tile_share: NMS_TILE_SHARE,
            rectify: true,
            size_exponent: SIZE_EXPONENT,
            channel_means: CHANNEL_MEANS,
            max_footprint_px: RETRIEVAL_MAX_FOOTPRINT_PX,
            min_footprint_px: RETRIEVAL_MIN_FOOTPRINT_PX,
        }
    }
}

/// The outcome of [`retrieve`]: the candidates and the best-of-hypotheses score per cell.
#[derive(Clone, Debug)]
pub struct RetrievalOutput {
    /// Candidates, best first.
    pub candidates: Vec<StructuralCandidate>,
    /// Best score over all hypotheses per canvas cell (NCC, size-normalised when
    /// [`StructuralRetrievalParams::size_exponent`] is not 0), row-major `cells_h × cells_w`
    /// (−1: no score).
    pub heat: Vec<f32>,
    /// Cells along x.
    pub cells_w: usize,
    /// Cells along y.
    pub cells_h: usize,
}

/// One retrieved candidate on the rotated canvas.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct StructuralCandidate {
    /// Centre of the query footprint on the canvas, pixels (continuous).
    pub centre: [f64; 2],
    /// Retrieval score: the NCC of the best hypothesis in [−1, 1] (size-normalised when
    /// [`StructuralRetrievalParams::size_exponent`] is not 0).
    pub score: f64,
    /// Heading offset δ of the best hypothesis, degrees clockwise (true yaw ≈ prior + δ).
    pub heading_offset_deg: f64,
    /// Scale factor of the best hypothesis.
    pub scale: f64,
    /// NCC surface of the best hypothesis over the tile around the peak, row-major
    /// `heat_h × heat_w` cells (the SGVA heatmap of the weight-free backend).
    pub heatmap: Vec<f32>,
    /// Heatmap width, cells.
    pub heat_w: usize,
    /// Heatmap height, cells.
    pub heat_h: usize,
}

/// The canvas side of retrieval: its pooled descriptor and the valid share of each cell
/// (covered at [`COVERED`]), computed once per query and reused by every hypothesis.
pub struct CanvasDescriptor {
    feat: Tensor,
    valid: Tensor,
    /// Cells along x.
    pub cells_w: usize,
    /// Cells along y.
    pub cells_h: usize,
    stride: usize,
}

/// Descriptor of the rotated search area. `grey` is `[H, W]` standardised over its valid pixels
/// (invalid pixels 0), `valid` `[1, H, W]` in [0, 1].
pub fn describe_canvas(ctx: &GpuContext, grey: &Tensor, valid: &Tensor, p: &StructuralRetrievalParams) -> GpuResult<CanvasDescriptor> {
    let feat = structural::cfog_pooled_base(ctx, grey, p.bins, p.sigma_px, true, p.eps, p.base_stride, p.stride)?;
    // The valid share of each cell; a cell counts as covered at COVERED (in the NCC).
    let valid = structural::pool(ctx, valid, p.stride)?;
    let s = feat.shape();
    Ok(CanvasDescriptor { cells_w: s[2], cells_h: s[1], feat, valid, stride: p.stride })
}

/// Affine (output pixel → source pixel) that rotates a `w × h` image clockwise by `deg` about its
/// centre onto a canvas of `ow × oh` with the same centre.
fn rotation_affine(w: usize, h: usize, ow: usize, oh: usize, deg: f64) -> [[f32; 3]; 2] {
    let (s, c) = deg.to_radians().sin_cos();
    // q = c_q + R_cw(δ)ᵀ (t − c_t), R_cw = [[c, −s], [s, c]] in y-down pixels.
    let (cqx, cqy, ctx_, cty) = (w as f64 / 2.0, h as f64 / 2.0, ow as f64 / 2.0, oh as f64 / 2.0);
    [[c as f32, s as f32, (cqx - (c * ctx_ + s * cty)) as f32], [(-s) as f32, c as f32, (cqy - (-s * ctx_ + c * cty)) as f32]]
}

/// Searches the query over the canvas. `query` is `[h, w]` grey, standardised, and
/// `query_valid` (`[h, w]` or `[1, h, w]` in [0, 1], `None`: all valid) marks the pixels that
/// show the scene (a rectified frame covers only part of its output); `query_to_canvas`
/// is the prior's scale from query pixels to canvas pixels (query GSD / map resolution);
/// `tile_side_px` the tile side on the canvas (NMS radius and heatmap window). Returns at most
/// `top_n` candidates, best first.
pub fn retrieve(
    ctx: &GpuContext,
    canvas: &CanvasDescriptor,
    query: &Tensor,
    query_valid: Option<&Tensor>,
    query_to_canvas: f64,
    tile_side_px: f64,
    top_n: usize,
    p: &StructuralRetrievalParams,
) -> GpuResult<RetrievalOutput> {
    let (qh, qw) = match query.shape() {
        [h, w] => (*h, *w),
        s => return Err(GpuError::Shape { op: "retrieve", message: format!("query must be [H, W], got {s:?}") }),
    };
    if !(query_to_canvas.is_finite() && query_to_canvas > 0.0) || p.scales.is_empty() || p.heading_offsets_deg.is_empty() {
        return Err(GpuError::Shape { op: "retrieve", message: format!("bad scale {query_to_canvas} or empty hypothesis lists") });
    }
    if !p.size_exponent.is_finite() {
        return Err(GpuError::Shape { op: "retrieve", message: format!("size_exponent must be finite, got {}", p.size_exponent) });
    }
    let (cw, ch) = (canvas.cells_w, canvas.cells_h);
    let mut best = vec![-1.0f32; cw * ch];
    let mut best_h = vec![0usize; cw * ch];
    let mut hyps: Vec<(f64, f64)> = Vec::new();
    // Per hypothesis: the pooled template descriptor and its mask (covered share per cell).
    let mut descriptors: Vec<(Tensor, Tensor)> = Vec::new();
    let q1 = query.reshape(&[1, qh, qw])?;
    let ones = match query_valid {
        Some(v) if v.numel() == qh * qw && v.dtype() == DType::F32 => v.reshape(&[1, qh, qw])?,
        Some(v) => {
            return Err(GpuError::Shape {
                op: "retrieve",
                message: format!("query validity must be f32 with {} elements, got {:?} {:?}", qh * qw, v.dtype(), v.shape()),
            })
        }
        None => Tensor::from_f32(ctx, "query ones", &[1, qh, qw], &vec![1.0; qh * qw])?,
    };
    for &m in &p.scales {
        let k = query_to_canvas * m;
        let (sw, sh) = (((qw as f64 * k).round() as usize).max(8), ((qh as f64 * k).round() as usize).max(8));
        // Antialiased shrink first (PIL-style), so rotation afterwards resamples at ~1:1.
        let qs = resample::resize_antialias_bicubic(ctx, &q1, sh, sw)?;
        let os = resample::resize_antialias_bicubic(ctx, &ones, sh, sw)?;
        for &d in &p.heading_offsets_deg {
            let (s, c) = d.to_radians().sin_cos();
            let ow = (sw as f64 * c.abs() + sh as f64 * s.abs()).ceil() as usize;
            let oh = (sw as f64 * s.abs() + sh as f64 * c.abs()).ceil() as usize;
            let a = rotation_affine(sw, sh, ow, oh, d);
            let t = warp::warp_f32(ctx, &qs, &a, ow, oh)?;
            let mask = warp::warp_f32(ctx, &os, &a, ow, oh)?;
            if ow / canvas.stride == 0 || oh / canvas.stride == 0 {
                continue;
            }
            let tp = structural::cfog_pooled_base(ctx, &t.reshape(&[oh, ow])?, p.bins, p.sigma_px, true, p.eps, p.base_stride, canvas.stride)?;
            let tm = structural::pool(ctx, &mask, canvas.stride)?;
            descriptors.push((tp, tm));
            hyps.push((d, m));
        }
    }
    // Every hypothesis against the canvas at once (masks covered at COVERED, least overlap
    // max(cells · min_overlap, 1)); one readback of all score surfaces and mask cell counts.
    let (mut surfaces, template_cells): (Vec<Vec<f32>>, Vec<f64>) = if descriptors.is_empty() {
        (Vec::new(), Vec::new())
    } else {
        let inputs: Vec<TemplateInput<'_>> = descriptors.iter().map(|(t, m)| TemplateInput { template: t, mask: m }).collect();
        let scores = template_fft::template_ncc_fft(
            ctx,
            &canvas.feat,
            &canvas.valid,
            &inputs,
            NccScoring { threshold: COVERED, min_share: p.min_overlap, min_weight: MIN_OVERLAP_CELLS, means: p.channel_means },
        )?;
        let (surfaces, cells) = scores.read(ctx)?;
        (surfaces, cells.into_iter().map(f64::from).collect())
    };
    normalise_template_sizes(&mut surfaces, &template_cells, p.size_exponent);
    for (hi, sv) in surfaces.iter().enumerate() {
        for (i, &v) in sv.iter().enumerate() {
            if v > best[i] {
                best[i] = v;
                best_h[i] = hi;
            }
        }
    }
    // Non-maximum suppression over the best-of-hypotheses map.
    let stride = canvas.stride as f64;
    let radius = (p.nms_tile_share * tile_side_px / stride).max(1.0);
    let mut order: Vec<usize> = (0..best.len()).filter(|&i| best[i] > -1.0).collect();
    order.sort_by(|&a, &b| best[b].total_cmp(&best[a]));
    let mut picked: Vec<usize> = Vec::new();
    for i in order {
        if picked.len() >= top_n {
            break;
        }
        let (x, y) = ((i % cw) as f64, (i / cw) as f64);
        if picked.iter().all(|&j| (((j % cw) as f64 - x).powi(2) + ((j / cw) as f64 - y).powi(2)).sqrt() > radius) {
            picked.push(i);
        }
    }
    let half = ((tile_side_px / stride) / 2.0).round().max(1.0) as i64;
    let mut out = Vec::with_capacity(picked.len());
    for i in picked {
        let h = best_h[i];
        let surf = &surfaces[h];
        let (x, y) = ((i % cw) as i64, (i / cw) as i64);
        let at = |xx: i64, yy: i64| -> Option<f32> { (xx >= 0 && yy >= 0 && xx < cw as i64 && yy < ch as i64).then(|| surf[yy as usize * cw + xx as usize]) };
        // Sub-cell peak: a parabola through the neighbours on each axis.
        let sub = |l: Option<f32>, c: f32, r: Option<f32>| -> f64 {
            match (l, r) {
                (Some(l), Some(r)) if l > -1.0 && r > -1.0 => {
                    let den = (l - 2.0 * c + r) as f64;
                    if den < -1e-9 {
                        (0.5 * (l - r) as f64 / den).clamp(-0.5, 0.5)
                    } else {
                        0.0
                    }
                }
                _ => 0.0,
            }
        };
        let c0 = surf[i];
        let dx = sub(at(x - 1, y), c0, at(x + 1, y));
        let dy = sub(at(x, y - 1), c0, at(x, y + 1));
        let centre = [(x as f64 + 0.5 + dx) * stride, (y as f64 + 0.5 + dy) * stride];
        let n = (2 * half + 1) as usize;
        let mut heat = Vec::with_capacity(n * n);
        for yy in (y - half)..=(y + half) {
            for xx in (x - half)..=(x + half) {
                heat.push(at(xx, yy).unwrap_or(-1.0));
            }
        }
        out.push(StructuralCandidate { centre, score: c0 as f64, heading_offset_deg: hyps[h].0, scale: hyps[h].1, heatmap: heat, heat_w: n, heat_h: n });
    }
    Ok(RetrievalOutput { candidates: out, heat: best, cells_w: cw, cells_h: ch })
}

/// Multiplies each hypothesis's scores (`surfaces[h]`, −1 = no score, kept) by
/// `(cells[h] / max cells)^exponent`. Under no match the NCC of n independent cells spreads as
/// 1/√n, so a smaller template's best chance peak is higher; this puts templates of different
/// sizes on one footing (exponent 0.5: z-scores up to a common factor; 0: raw NCC), and the
/// largest template's scores stay NCC.
fn normalise_template_sizes(surfaces: &mut [Vec<f32>], cells: &[f64], exponent: f64) {
    let n_ref = cells.iter().copied().fold(0.0f64, f64::max);
    if exponent == 0.0 || !(n_ref > 0.0) {
        return;
    }
    for (surf, &n) in surfaces.iter_mut().zip(cells) {
        let f = (n.max(0.0) / n_ref).powf(exponent) as f32;
        for v in surf.iter_mut().filter(|v| **v > -1.0) {
            *v = (*v * f).max(-1.0 + f32::EPSILON);
        }
    }
}

/// Standardises a grey image over its valid pixels (`valid > 0.5`), sets invalid pixels to 0,
/// and uploads it as `[H, W]` with its validity as `[1, H, W]`.
pub fn upload_standardised(ctx: &GpuContext, name: &str, w: usize, h: usize, grey: &[f32], valid: Option<&[f32]>) -> GpuResult<(Tensor, Tensor)> {
    let n = w * h;
    let is_valid = |i: usize| valid.is_none_or(|v| v[i] > 0.5);
    let (mut s, mut ss, mut c) = (0.0f64, 0.0f64, 0usize);
    for (i, &g) in grey.iter().enumerate().take(n) {
        if is_valid(i) {
            s += g as f64;
            ss += (g as f64).powi(2);
            c += 1;
        }
    }
    let mean = if c > 0 { s / c as f64 } else { 0.0 };
    let sd = if c > 1 { (ss / c as f64 - mean * mean).max(0.0).sqrt() } else { 1.0 };
    let inv = 1.0 / sd.max(1e-6);
    let data: Vec<f32> = (0..n).map(|i| if is_valid(i) { ((grey[i] as f64 - mean) * inv) as f32 } else { 0.0 }).collect();
    let v: Vec<f32> = (0..n).map(|i| if is_valid(i) { 1.0 } else { 0.0 }).collect();
    let t = Tensor::from_f32(ctx, name, &[h, w], &data)?;
    let tv = Tensor::empty(ctx, "validity", &[1, h, w], DType::F32)?;
    ctx.write(tv.buffer(), 0, bytemuck::cast_slice(&v));
    Ok((t, tv))
}

/// The structural retrieval peak (sub-cell parabola on its descriptor grid) is taken to be
/// within this many descriptor cells of the footprint's true centre: the guided matching
/// stage's search radius from that placement (two cells: the peak's own cell and its
/// neighbour).
pub const FOOTPRINT_PRIOR_CELLS: f64 = 2.0;

/// The weight-free backend over a prepared search area: the candidates and the
/// best-of-hypotheses heat over the canvas cells. `query_grey` is the frame in grey,
/// `rectification` its ground-plane resampling when used (see
/// [`crate::geo::camera::ground_rectification`]), `query_to_canvas` the prior's query → canvas
/// scale (query GSD over map resolution).
pub fn candidates(
    ctx: &GpuContext,
    query_grey: &GrayImage,
    rectification: Option<&GroundRectification>,
    prep: &PreparedSearch,
    query_to_canvas: f64,
    top_n: usize,
    p: &StructuralRetrievalParams,
) -> GpuResult<(Vec<Candidate>, Heatmap)> {
    let (cw, ch) = (prep.geometry.width, prep.geometry.height);
    let (canvas_grey, canvas_valid) = prep.canvas_planes();
    let tile_side = prep.block.0.min(prep.block.1) as f64;
    let (cg, cv) = upload_standardised(ctx, "canvas", cw, ch, &canvas_grey, Some(&canvas_valid))?;
    // The template the search slides (the rectified frame when there is one) at the prior scale.
    let (tw, th) = rectification.map_or((query_grey.w, query_grey.h), |r| (r.width, r.height));
    let k = working_scale(tw.min(th) as f64 * query_to_canvas, p.max_footprint_px, p.min_footprint_px, (cw, ch), p.stride);
    // The searched canvas's size; its axes' own factors map positions back exactly (rounding
    // the size moves them slightly off k).
    let (ww, wh) = if k != 1.0 { (((cw as f64 * k).round() as usize).max(1), ((ch as f64 * k).round() as usize).max(1)) } else { (cw, ch) };
    let (kx, ky) = (ww as f64 / cw as f64, wh as f64 / ch as f64);
    let (cg, cv) = if k != 1.0 {
        // Antialiased, so the coarser cells average the fine map rather than sample it (an
        // enlargement is plain bicubic).
        let g = resample::resize_antialias_bicubic(ctx, &cg.reshape(&[1, ch, cw])?, wh, ww)?;
        (g.reshape(&[wh, ww])?, resample::resize_antialias_bicubic(ctx, &cv, wh, ww)?)
    } else {
        (cg, cv)
    };
    let desc = describe_canvas(ctx, &cg, &cv, p)?;
    let (qg, _) = upload_standardised(ctx, "query", query_grey.w, query_grey.h, &query_grey.data, None)?;
    // The bird's-eye view of the frame: the template's pixels keep the query → canvas scale,
    // and its centre stays the view centre, so candidates mean the same as without it.
    let r = match rectification {
        Some(rect) => {
            let h = rect.homography.map(|row| row.map(|v| v as f32));
            let src = qg.reshape(&[1, query_grey.h, query_grey.w])?;
            let ones = Tensor::from_f32(ctx, "query ones", &[1, query_grey.h, query_grey.w], &vec![1.0; query_grey.w * query_grey.h])?;
            let rq = warp::warp_f32_projective(ctx, &src, &h, rect.width, rect.height)?;
            let rv = warp::warp_f32_projective(ctx, &ones, &h, rect.width, rect.height)?;
            let rq = rq.reshape(&[rect.height, rect.width])?;
            retrieve(ctx, &desc, &rq, Some(&rv), query_to_canvas * k, tile_side * k, top_n, p)?
        }
        None => retrieve(ctx, &desc, &qg, None, query_to_canvas * k, tile_side * k, top_n, p)?,
    };
    let cands = r
        .candidates
        .into_iter()
        .map(|c| Candidate {
            score: c.score,
            // Back to the canvas's own pixels.
            tile: Viewport { cx: c.centre[0] / kx, cy: c.centre[1] / ky, w: tile_side * c.scale, h: tile_side * c.scale },
            heading_offset_deg: c.heading_offset_deg,
            scale: c.scale,
            heatmap: Some(Heatmap { data: c.heatmap, width: c.heat_w, height: c.heat_h }),
            database_score: None,
            footprint_uncertainty_px: Some(FOOTPRINT_PRIOR_CELLS * p.stride as f64 / k),
        })
        .collect();
    Ok((cands, Heatmap { data: r.heat, width: r.cells_w, height: r.cells_h }))
}

/// The factor the canvas is resampled by before the search: the footprint's shorter side
/// (`footprint_px`, canvas pixels) brought up to `min_footprint_px` (at most
/// [`RETRIEVAL_MAX_UPSAMPLE`]× and [`RETRIEVAL_MAX_ENLARGED_PX`]) or down to
/// `max_footprint_px`, but never so far down that the `canvas` (width, height) keeps fewer than
/// four cells of `stride` per side; 1 in between (a `min_footprint_px` above
/// `max_footprint_px` counts as `max_footprint_px`).
pub fn working_scale(footprint_px: f64, max_footprint_px: f64, min_footprint_px: f64, canvas: (usize, usize), stride: usize) -> f64 {
    // A least side above the largest yields to it.
    let least = if max_footprint_px > 0.0 { min_footprint_px.min(max_footprint_px) } else { min_footprint_px };
    if footprint_px.is_finite() && footprint_px > 0.0 && footprint_px < least {
        // Nor past the enlarged canvas's pixel budget (a wide search area on a coarse map).
        let budget = (RETRIEVAL_MAX_ENLARGED_PX / (canvas.0.max(1) * canvas.1.max(1)) as f64).sqrt();
        return (least / footprint_px).min(RETRIEVAL_MAX_UPSAMPLE).min(budget).max(1.0);
    }
    if !(footprint_px.is_finite() && footprint_px > max_footprint_px && max_footprint_px > 0.0) {
        return 1.0;
    }
    let floor = (4 * stride.max(1)) as f64 / canvas.0.min(canvas.1).max(1) as f64;
    (max_footprint_px / footprint_px).max(floor).min(1.0)
}

#[cfg(test)]
mod tests {
    use super::{normalise_template_sizes, working_scale};

    #[test]
    fn working_scale_shrinks_only_large_footprints_and_keeps_cells() {
        assert_eq!(working_scale(200.0, 320.0, 0.0, (700, 700), 8), 1.0);
        assert_eq!(working_scale(320.0, 320.0, 0.0, (700, 700), 8), 1.0);
        assert!((working_scale(640.0, 320.0, 0.0, (3000, 2800), 8) - 0.5).abs() < 1e-12);
        // At least four cells of the stride remain along the canvas's shorter side.
        assert!((working_scale(10_000.0, 320.0, 0.0, (400, 320), 8) - 0.1).abs() < 1e-12);
        assert_eq!(working_scale(f64::NAN, 320.0, 0.0, (700, 700), 8), 1.0);
    }

    #[test]
    fn working_scale_enlarges_small_footprints_up_to_its_cap() {
        // Between the two bounds: unchanged.
        assert_eq!(working_scale(100.0, 160.0, 96.0, (300, 300), 8), 1.0);
        assert_eq!(working_scale(96.0, 160.0, 96.0, (300, 300), 8), 1.0);
        assert!((working_scale(48.0, 160.0, 96.0, (300, 300), 8) - 2.0).abs() < 1e-12);
        // At most RETRIEVAL_MAX_UPSAMPLE.
        assert_eq!(working_scale(6.0, 160.0, 96.0, (300, 300), 8), super::RETRIEVAL_MAX_UPSAMPLE);
        // 0 turns it off; a footprint without a size is never resampled.
        assert_eq!(working_scale(48.0, 160.0, 0.0, (300, 300), 8), 1.0);
        assert_eq!(working_scale(0.0, 160.0, 96.0, (300, 300), 8), 1.0);
        assert_eq!(working_scale(f64::NAN, 160.0, 96.0, (300, 300), 8), 1.0);
        // A least side above the largest yields to the largest.
        assert!((working_scale(32.0, 64.0, 96.0, (300, 300), 8) - 2.0).abs() < 1e-12);
        // A wide canvas is enlarged only up to the pixel budget, and never shrunk by it.
        assert!((working_scale(24.0, 160.0, 96.0, (1024, 1024), 8) - 2.0).abs() < 1e-12);
        assert_eq!(working_scale(24.0, 160.0, 96.0, (4096, 4096), 8), 1.0);
    }

    #[test]
    fn template_size_normalisation_scales_smaller_templates_and_keeps_no_score() {
        let mut s = vec![vec![0.5, -1.0, -0.2], vec![0.5, 0.8, -1.0]];
        normalise_template_sizes(&mut s, &[100.0, 81.0], 0.5);
        assert_eq!(s[0], vec![0.5, -1.0, -0.2]);
        assert!((s[1][0] - 0.45).abs() < 1e-6 && (s[1][1] - 0.72).abs() < 1e-6, "{:?}", s[1]);
        assert_eq!(s[1][2], -1.0);
        // Exponent 0 leaves raw NCC.
        let mut t = vec![vec![0.3f32], vec![0.4]];
        normalise_template_sizes(&mut t, &[10.0, 5.0], 0.0);
        assert_eq!(t, vec![vec![0.3], vec![0.4]]);
        // γ = 0.25: factor (0.81)^0.25 ≈ 0.9487.
        let mut u = vec![vec![1.0f32], vec![1.0]];
        normalise_template_sizes(&mut u, &[100.0, 81.0], 0.25);
        assert!((u[1][0] - 0.81f32.powf(0.25)).abs() < 1e-6);
    }
}
