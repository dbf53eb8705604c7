//! Weight-free retrieval by rotation/scale template search (the `wfree` variant, beside
//! [`super::structural`]): the query frame (already rotated into the map's orientation at the
//! map's GSD by the telemetry prior) is matched over the whole search area by masked template
//! ZNCC of structural (CFOG) channels, under a grid of heading and scale hypotheses around
//! the prior, coarse to fine:
//! 1. coarse: every hypothesis over the whole search area at `2·fine_stride`; the heatmap is
//!    the best score over hypotheses per placement;
//! 2. top-N peaks with non-maximum suppression;
//! 3. fine: around each peak, the best hypothesis and its neighbours re-scored at
//!    `fine_stride` in a small window, the peak refined to sub-cell by a parabola.
//!
//! Positions are search-area pixels (x = column, y = row, centres at +0.5), the point under
//! the query image's centre, so the pipeline maps them to UTM like any tile centre.

use crate::gpu::correlation::template_ncc;
use crate::gpu::{structural, GpuContext, GpuError, Tensor};
use crate::matching::dense::parabolic_offset;
use crate::matching::image::GrayImage;

/// Parameters of [`retrieve`].
#[derive(Clone, Debug, PartialEq)]
pub struct RetrievalParams {
    /// Heading offsets tried, degrees clockwise in the image, relative to the prior
    /// (heading errors of ±10° are normal; design.md §11: one angle collapses beyond ±5°).
    pub heading_offsets_deg: Vec<f32>,
    /// Scale factors tried on the query (height ±5 % and pitch ±3° errors scale the GSD).
    pub scales: Vec<f32>,
    /// Stride of the fine stage, search-area pixels; the coarse stage uses twice this.
    pub fine_stride: usize,
    /// Orientation bins over 0–180° (design.md §11: 9).
    pub bins: usize,
    /// Gaussian σ of the channel smoothing, pixels (design.md §11: 2).
    pub sigma: f32,
    /// Per-pixel normalisation floor, gradient units of the standardised image.
    pub eps: f32,
    /// Candidates returned (the paper's top-N retrieval; its evaluation uses N = 5).
    pub top_n: usize,
    /// Peaks closer than this fraction of the query footprint's shorter side are suppressed.
    pub nms_fraction: f32,
    /// Fine-stage search radius around each coarse peak, fine cells.
    pub fine_radius: usize,
    /// A template cell counts as inside the query when this share of its pixels is.
    pub min_cell_coverage: f32,
}

impl Default for RetrievalParams {
    fn default() -> Self {
        Self {
            heading_offsets_deg: vec![-10.0, -5.0, 0.0, 5.0, 10.0],
            scales: vec![0.95, 1.0, 1.05],
            fine_stride: 4,
            bins: 9,
            sigma: 2.0,
            eps: 0.05,
            top_n: 5,
            nms_fraction: 0.5,
            fine_radius: 3,
            min_cell_coverage: 0.99,
        }
    }
}

/// Errors of [`retrieve`].
#[derive(Debug, thiserror::Error)]
pub enum RetrievalError {
    /// A GPU operation failed.
    #[error(transparent)]
    Gpu(#[from] GpuError),
    /// The query does not fit the search area at some hypothesis, or a parameter is empty.
    #[error("retrieval input: {0}")]
    Input(String),
}

/// One retrieval candidate.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Candidate {
    /// Search-area pixel under the query image's centre (x, y; centres at +0.5).
    pub position: [f32; 2],
    /// Template ZNCC at the fine stage, in [−1, 1].
    pub score: f32,
    /// Heading correction, degrees clockwise in the image: the query matched best after
    /// rotating it (about its centre) clockwise by this much.
    pub heading_offset_deg: f32,
    /// Scale correction: the query matched best after scaling it by this factor (true GSD ≈
    /// prior GSD × this).
    pub scale: f32,
}

/// Candidates and the coarse heatmap.
#[derive(Clone, Debug)]
pub struct Retrieval {
    /// Best first.
    pub candidates: Vec<Candidate>,
    /// Coarse heatmap: best ZNCC over hypotheses for the query centre at cell (i, j), row-major
    /// `[heatmap_size[1], heatmap_size[0]]`; cell (i, j) is centred on search-area pixel
    /// `((i + 0.5)·heatmap_stride, (j + 0.5)·heatmap_stride)`; −1 where the query does not fit.
    pub heatmap: Vec<f32>,
    /// Heatmap width and height, cells.
    pub heatmap_size: [usize; 2],
    /// Search-area pixels per heatmap cell.
    pub heatmap_stride: usize,
}

/// CFOG channels of a standardised gray image at `stride`: `[bins, H/stride, W/stride]`.
fn cfog_at(ctx: &GpuContext, img: &Tensor, p: &RetrievalParams, stride: usize) -> Result<Tensor, GpuError> {
    let g = structural::gradient_bins(ctx, img, p.bins)?;
    let base = if stride > 1 { structural::pool(ctx, &g, stride)? } else { g };
    let b = structural::blur(ctx, &base, (p.sigma / stride as f32).max(0.5))?;
    structural::orient_norm(ctx, &b, true, p.eps)
}

/// One hypothesis' template at two strides: (features, mask, size in cells) per stride.
struct Template {
    coarse: (Tensor, Tensor, [usize; 2]),
    fine: (Tensor, Tensor, [usize; 2]),
    /// Template canvas centre, canvas pixels (where the query centre lands).
    centre: [f32; 2],
}

fn template(ctx: &GpuContext, q: &GrayImage, qt: &Tensor, deg: f32, scale: f32, p: &RetrievalParams) -> Result<Template, RetrievalError> {
    // Canvas holding the rotated, scaled query; canvas pixel u samples the query at
    // A⁻¹ (u − c_canvas) + c_query.
    let (sn, cs) = deg.to_radians().sin_cos();
    let (hw, hh) = (q.w as f32 * 0.5 * scale, q.h as f32 * 0.5 * scale);
    let ext_x = (hw * cs).abs() + (hh * sn).abs();
    let ext_y = (hw * sn).abs() + (hh * cs).abs();
    let fs = p.fine_stride.max(1);
    let cs2 = 2 * fs;
    let cw = ((2.0 * ext_x / cs2 as f32).ceil() as usize).max(1) * cs2;
    let ch = ((2.0 * ext_y / cs2 as f32).ceil() as usize).max(1) * cs2;
    let centre = [cw as f32 * 0.5, ch as f32 * 0.5];
    let inv = 1.0 / scale;
    // Inverse rotation by deg (clockwise in y-down coordinates) and inverse scale.
    let m = [
        inv * cs, inv * sn, 0.0,
        -inv * sn, inv * cs, 0.0,
        0.0, 0.0, 1.0,
    ];
    let tx = q.w as f32 * 0.5 - (m[0] * centre[0] + m[1] * centre[1]);
    let ty = q.h as f32 * 0.5 - (m[3] * centre[0] + m[4] * centre[1]);
    let hm = [m[0], m[1], tx, m[3], m[4], ty, 0.0, 0.0, 1.0];
    let warped = structural::warp(ctx, qt, &hm, cw, ch)?;
    let planes = warped.to_f32(ctx)?;
    let n = cw * ch;
    let img = Tensor::from_f32(ctx, "query canvas", &[ch, cw], &planes[..n])?;
    let mask = Tensor::from_f32(ctx, "query mask", &[1, ch, cw], &planes[n..])?;
    let level = |stride: usize| -> Result<(Tensor, Tensor, [usize; 2]), RetrievalError> {
        let f = cfog_at(ctx, &img, p, stride)?;
        let mp = structural::pool(ctx, &mask, stride)?.to_f32(ctx)?;
        let bin: Vec<f32> = mp.iter().map(|&v| if v >= p.min_cell_coverage { 1.0 } else { 0.0 }).collect();
        let (h, w) = (ch / stride, cw / stride);
        Ok((f, Tensor::from_f32(ctx, "template mask", &[h, w], &bin)?, [w, h]))
    };
    Ok(Template { coarse: level(cs2)?, fine: level(fs)?, centre })
}

/// Runs the weight-free retrieval of `query` (rotated into the map's orientation at the map's
/// GSD) over `search_area` (see the module docs).
pub fn retrieve(ctx: &GpuContext, query: &GrayImage, search_area: &GrayImage, p: &RetrievalParams) -> Result<Retrieval, RetrievalError> {
    if p.heading_offsets_deg.is_empty() || p.scales.is_empty() || p.top_n == 0 {
        return Err(RetrievalError::Input("heading offsets, scales and top_n must be non-empty".into()));
    }
    let fs = p.fine_stride.max(1);
    let cs2 = 2 * fs;
    let q = query.standardized();
    let qt = Tensor::from_f32(ctx, "query", &[q.h, q.w], &q.data)?;
    let m = search_area.standardized();
    let mt = Tensor::from_f32(ctx, "search area", &[m.h, m.w], &m.data)?;
    let map_c = cfog_at(ctx, &mt, p, cs2)?;
    let map_f = cfog_at(ctx, &mt, p, fs)?;
    let (mcw, mch) = (m.w / cs2, m.h / cs2);
    let (mfw, mfh) = (m.w / fs, m.h / fs);

    // 1. Coarse: every hypothesis over the whole search area.
    let mut hyps = Vec::new();
    for &s in &p.scales {
        for &d in &p.heading_offsets_deg {
            hyps.push((d, s));
        }
    }
    let mut heat = vec![-1.0f32; mcw * mch];
    let mut which = vec![usize::MAX; mcw * mch];
    let mut templates = Vec::with_capacity(hyps.len());
    for (hi, &(d, s)) in hyps.iter().enumerate() {
        let t = template(ctx, &q, &qt, d, s, p)?;
        let [tw, th] = t.coarse.2;
        if tw > mcw || th > mch {
            return Err(RetrievalError::Input(format!("query at heading {d}° scale {s} needs {tw}x{th} cells, the search area has {mcw}x{mch}")));
        }
        let (ww, wh) = (mcw - tw + 1, mch - th + 1);
        let z = template_ncc(ctx, &t.coarse.0, &t.coarse.1, &map_c, [0, 0], [ww, wh])?.to_f32(ctx)?;
        // Placement (i, j) puts the template centre at map cell (i + cx, j + cy).
        let (cx, cy) = ((t.centre[0] / cs2 as f32) as usize, (t.centre[1] / cs2 as f32) as usize);
        for j in 0..wh {
            for i in 0..ww {
                let k = (j + cy) * mcw + (i + cx);
                if z[j * ww + i] > heat[k] {
                    heat[k] = z[j * ww + i];
                    which[k] = hi;
                }
            }
        }
        templates.push(t);
    }

    // 2. Peaks with non-maximum suppression.
    let short = (q.w.min(q.h) as f32) * p.nms_fraction;
    let mut order: Vec<usize> = (0..heat.len()).filter(|&k| which[k] != usize::MAX).collect();
    order.sort_by(|&a, &b| heat[b].total_cmp(&heat[a]));
    let centre_px = |k: usize| [((k % mcw) as f32 + 0.5) * cs2 as f32, ((k / mcw) as f32 + 0.5) * cs2 as f32];
    let mut peaks: Vec<usize> = Vec::new();
    for &k in &order {
        if peaks.len() >= 2 * p.top_n {
            break;
        }
        let c = centre_px(k);
        if peaks.iter().all(|&o| {
            let d = centre_px(o);
            (c[0] - d[0]).hypot(c[1] - d[1]) >= short
        }) {
            peaks.push(k);
        }
    }

    // 3. Fine: the peak's hypothesis and its neighbours in the grid, at the fine stride.
    let nd = p.heading_offsets_deg.len();
    let mut cands = Vec::new();
    for &k in &peaks {
        let hi = which[k];
        let (si, di) = (hi / nd, hi % nd);
        let mut best: Option<Candidate> = None;
        for dsi in -1i64..=1 {
            for ddi in -1i64..=1 {
                let (s2, d2) = (si as i64 + dsi, di as i64 + ddi);
                if s2 < 0 || d2 < 0 || s2 >= p.scales.len() as i64 || d2 >= nd as i64 {
                    continue;
                }
                let h2 = s2 as usize * nd + d2 as usize;
                let t = &templates[h2];
                let [tw, th] = t.fine.2;
                if tw > mfw || th > mfh {
                    continue;
                }
                // Placement whose template centre sits on the coarse peak, in fine cells.
                let c = centre_px(k);
                let (cx, cy) = (t.centre[0] / fs as f32, t.centre[1] / fs as f32);
                let px0 = (c[0] / fs as f32 - cx).round() as i64;
                let py0 = (c[1] / fs as f32 - cy).round() as i64;
                let r = p.fine_radius as i64;
                let x0 = (px0 - r).clamp(0, (mfw - tw) as i64) as usize;
                let y0 = (py0 - r).clamp(0, (mfh - th) as i64) as usize;
                let x1 = ((px0 + r) as usize).min(mfw - tw);
                let y1 = ((py0 + r) as usize).min(mfh - th);
                if x1 < x0 || y1 < y0 {
                    continue;
                }
                let (ww, wh) = (x1 - x0 + 1, y1 - y0 + 1);
                let z = template_ncc(ctx, &t.fine.0, &t.fine.1, &map_f, [x0, y0], [ww, wh])?.to_f32(ctx)?;
                let (arg, val) = z.iter().enumerate().fold((0, f32::MIN), |b, (i, &v)| if v > b.1 { (i, v) } else { b });
                let (ax, ay) = (arg % ww, arg / ww);
                let at = |x: usize, y: usize| z[y * ww + x];
                let ox = if ax > 0 && ax + 1 < ww { parabolic_offset(at(ax - 1, ay), at(ax, ay), at(ax + 1, ay)) } else { 0.0 };
                let oy = if ay > 0 && ay + 1 < wh { parabolic_offset(at(ax, ay - 1), at(ax, ay), at(ax, ay + 1)) } else { 0.0 };
                // Template top-left cell at (x0 + ax + ox); its centre is `centre` canvas px on.
                let pos = [((x0 + ax) as f32 + ox) * fs as f32 + t.centre[0], ((y0 + ay) as f32 + oy) * fs as f32 + t.centre[1]];
                if best.is_none_or(|b| val > b.score) {
                    best = Some(Candidate { position: pos, score: val, heading_offset_deg: p.heading_offsets_deg[d2 as usize], scale: p.scales[s2 as usize] });
                }
            }
        }
        if let Some(b) = best {
            cands.push(b);
        }
    }
    cands.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut out: Vec<Candidate> = Vec::new();
    for c in cands {
        if out.iter().all(|o| (o.position[0] - c.position[0]).hypot(o.position[1] - c.position[1]) >= short) {
            out.push(c);
        }
        if out.len() >= p.top_n {
            break;
        }
    }
    Ok(Retrieval { candidates: out, heatmap: heat, heatmap_size: [mcw, mch], heatmap_stride: cs2 })
}
