//! Masked template NCC through the frequency domain (`shaders/template_fft.wgsl` with the FFT
//! of `shaders/fft.wgsl`): the scores of [`super::template`] for many templates (hypotheses)
//! over one map, whose spectra are computed once and shared. CPU reference in
//! [`crate::cpu::template_fft`] (the derivation: 2C + 4 cross-correlations per hypothesis).
//!
//! Cost: the direct kernel spends `C · template cells` multiply-adds per map cell and
//! hypothesis; here each hypothesis costs C + 2 forward and C + 2 inverse 2-D transforms of
//! the grid (real planes paired into complex ones), whatever the template's size.
//!
//! All templates sit in one common box (the largest width and height), each with its centre
//! cell `(tw/2, th/2)` on the box centre `(box_w/2, box_h/2)`; the box centre is the cell placed
//! on the scored map cell, so every template scores as in [`super::template`].

use bytemuck::{Pod, Zeroable};

use super::check::{self, shape_err};
use super::fft::{fft_pass, twiddles, FftAxis, MAX_FFT_LEN};
use super::template::MAX_CHANNELS;
use super::{groups_for, Batch, DType, GpuContext, GpuError, GpuResult, Kernel, Tensor};
pub use crate::cpu::template::ChannelMeans;
use crate::cpu::template_fft::fft_grid;

/// Workgroup size (x) of every entry point.
const WG: usize = 64;

/// Uniform of `template_fft.wgsl` (field meanings per entry point in the shader).
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable, Debug, Default)]
pub struct TemplateFftParams {
    /// Map cells along x.
    pub map_w: u32,
    /// Map cells along y.
    pub map_h: u32,
    /// Transform grid along x (an FFT length, `2^a · 3^b`).
    pub grid_w: u32,
    /// Transform grid along y (an FFT length).
    pub grid_h: u32,
    /// `pack_template`: this template's width, cells.
    pub t_w: u32,
    /// `pack_template`: this template's height, cells.
    pub t_h: u32,
    /// Common template box width, cells.
    pub box_w: u32,
    /// Common template box height, cells.
    pub box_h: u32,
    /// Box cell on the scored map cell, x (`box_w / 2`).
    pub cx: u32,
    /// Box cell on the scored map cell, y (`box_h / 2`).
    pub cy: u32,
    /// Channels (also the pipeline constant `CHANNELS`).
    pub channels: u32,
    /// `pack_template`: hypothesis written (index in its chunk); `spectra`/`ncc`: hypotheses
    /// in the chunk.
    pub hyp: u32,
    /// Indicator threshold of masks and validity.
    pub threshold: f32,
    /// Least overlap as a share of the template's mask cells.
    pub min_share: f32,
    /// Least overlap, cells (floor).
    pub min_weight: f32,
    /// Index of the chunk's first hypothesis.
    pub first_hyp: u32,
    /// Hypotheses of the whole call.
    pub total_hyps: u32,
    /// Padding to 16-byte multiples.
    pub _pad: [u32; 3],
}

/// The transform grid of one call: map cells, the common template box and the `2^a · 3^b`
/// grid on which the circular correlation equals the linear one.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FftGrid {
    /// Map cells along x.
    pub map_w: usize,
    /// Map cells along y.
    pub map_h: usize,
    /// Common template box width, cells.
    pub box_w: usize,
    /// Common template box height, cells.
    pub box_h: usize,
    /// Grid along x (an FFT length, `2^a · 3^b`, at most [`MAX_FFT_LEN`]).
    pub grid_w: usize,
    /// Grid along y.
    pub grid_h: usize,
    /// Channels of map and templates.
    pub channels: usize,
    /// Which means the NCC subtracts (sets the product planes).
    pub means: ChannelMeans,
}

impl FftGrid {
    /// The grid for a `map_w × map_h` map and templates of at most `box_w × box_h` cells.
    pub fn new(map_w: usize, map_h: usize, box_w: usize, box_h: usize, channels: usize, means: ChannelMeans) -> GpuResult<Self> {
        let op = "template_ncc_fft";
        if map_w == 0 || map_h == 0 || box_w == 0 || box_h == 0 {
            return Err(shape_err(op, format!("empty map {map_w}x{map_h} or template box {box_w}x{box_h}")));
        }
        if channels == 0 || channels > MAX_CHANNELS {
            return Err(shape_err(op, format!("{channels} channels; 1..={MAX_CHANNELS} supported")));
        }
        let (grid_w, grid_h) = (fft_grid(map_w, box_w, box_w / 2), fft_grid(map_h, box_h, box_h / 2));
        if grid_w > MAX_FFT_LEN || grid_h > MAX_FFT_LEN {
            return Err(shape_err(
                op,
                format!("map {map_w}x{map_h} with template box {box_w}x{box_h} needs a {grid_w}x{grid_h} grid; at most {MAX_FFT_LEN} per side"),
            ));
        }
        Ok(Self { map_w, map_h, box_w, box_h, grid_w, grid_h, channels, means })
    }

    /// Complex planes per side (the C + 2 real planes in pairs).
    pub fn side_planes(&self) -> usize {
        (self.channels + 3) / 2
    }

    /// Complex product planes per hypothesis: the 2C + 4 correlations in pairs, or the 6 of
    /// [`ChannelMeans::Joint`].
    pub fn product_planes(&self) -> usize {
        match self.means {
            ChannelMeans::PerChannel => self.channels + 2,
            ChannelMeans::Joint => 3,
        }
    }

    fn params(&self) -> TemplateFftParams {
        TemplateFftParams {
            map_w: self.map_w as u32,
            map_h: self.map_h as u32,
            grid_w: self.grid_w as u32,
            grid_h: self.grid_h as u32,
            box_w: self.box_w as u32,
            box_h: self.box_h as u32,
            cx: (self.box_w / 2) as u32,
            cy: (self.box_h / 2) as u32,
            channels: self.channels as u32,
            ..Default::default()
        }
    }
}

/// How [`template_ncc_fft`] scores: indicator threshold, least overlap and means.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NccScoring {
    /// Masks and validity count as 1 at or above this value, else 0.
    pub threshold: f32,
    /// Least overlap as a share of the template's mask cells.
    pub min_share: f32,
    /// Least overlap, cells (floor).
    pub min_weight: f32,
    /// Which means the NCC subtracts.
    pub means: ChannelMeans,
}

/// One hypothesis: its template `[C, th, tw]` and mask `[th, tw]` (or `[1, th, tw]`), f32.
#[derive(Clone, Copy)]
pub struct TemplateInput<'a> {
    /// Template descriptor.
    pub template: &'a Tensor,
    /// Mask (indicator after the call's threshold).
    pub mask: &'a Tensor,
}

/// The scores of every hypothesis and its mask's cell count, in one buffer (one readback):
/// `[hyps, map_h, map_w]` scores, then `hyps` counts (f32).
pub struct TemplateScores {
    /// The buffer, `[hyps · map_h · map_w + hyps]` f32.
    pub tensor: Tensor,
    /// Hypotheses.
    pub hyps: usize,
    /// Map cells along x.
    pub map_w: usize,
    /// Map cells along y.
    pub map_h: usize,
}

impl TemplateScores {
    /// Reads the buffer back (one queue sync): the score surfaces per hypothesis (`[map_h,
    /// map_w]` each, −1 = no score) and the mask cells per hypothesis.
    pub fn read(&self, ctx: &GpuContext) -> GpuResult<(Vec<Vec<f32>>, Vec<f32>)> {
        let v = self.tensor.to_f32(ctx)?;
        let pm = self.map_w * self.map_h;
        let surfaces = (0..self.hyps).map(|h| v[h * pm..(h + 1) * pm].to_vec()).collect();
        Ok((surfaces, v[self.hyps * pm..].to_vec()))
    }
}

fn check_plane(op: &'static str, what: &str, t: &Tensor, h: usize, w: usize) -> GpuResult<()> {
    if t.dtype() != DType::F32 || t.numel() != h * w {
        return Err(shape_err(op, format!("{what} must be f32 with {h}x{w} elements, got {:?} {:?}", t.shape(), t.dtype())));
    }
    Ok(())
}

/// Masked NCC of every template in `templates` centred at every cell of `map` (`[C, H, W]`,
/// validity `valid` with `H·W` elements): the scores of
/// [`crate::cpu::template::template_ncc`] with the masks and the validity taken as indicators
/// (value ≥ `scoring.threshold`), the least overlap per hypothesis `max(cells · min_share,
/// min_weight)` (`cells`: its mask's indicator cells), the means subtracted per
/// `scoring.means`. The map's spectra are computed once;
/// hypotheses are chunked so that no buffer exceeds the storage binding limit, one submission
/// per chunk and no readback.
pub fn template_ncc_fft(ctx: &GpuContext, map: &Tensor, valid: &Tensor, templates: &[TemplateInput<'_>], scoring: NccScoring) -> GpuResult<TemplateScores> {
    let op = "template_ncc_fft";
    let NccScoring { threshold, min_share, min_weight, means } = scoring;
    let [c, h, w] = check::chw(op, map)?;
    check_plane(op, "map validity", valid, h, w)?;
    if templates.is_empty() {
        return Err(shape_err(op, "no templates".into()));
    }
    if !(threshold.is_finite() && min_share.is_finite() && min_weight.is_finite()) {
        return Err(shape_err(op, format!("threshold {threshold}, min_share {min_share} and min_weight {min_weight} must be finite")));
    }
    let mut dims = Vec::with_capacity(templates.len());
    for (i, t) in templates.iter().enumerate() {
        let [tc, th, tw] = check::chw(op, t.template)?;
        if tc != c {
            return Err(shape_err(op, format!("template {i} has {tc} channels, the map {c}")));
        }
        check_plane(op, "template mask", t.mask, th, tw)?;
        dims.push((th, tw));
    }
    let box_h = dims.iter().map(|d| d.0).max().unwrap_or(1);
    let box_w = dims.iter().map(|d| d.1).max().unwrap_or(1);
    let grid = FftGrid::new(w, h, box_w, box_h, c, means)?;
    let base = grid.params();
    let plane_bytes = (grid.grid_w * grid.grid_h * 2 * 4) as u64;
    let max_binding = ctx.limits().max_storage_buffer_binding_size;
    let per_hyp = plane_bytes * grid.product_planes() as u64;
    let chunk = ((max_binding / per_hyp.max(1)) as usize).clamp(1, templates.len());
    if per_hyp > max_binding {
        return Err(GpuError::LimitExceeded {
            what: format!("{op} product planes of one hypothesis"),
            requested: per_hyp,
            limit: max_binding,
            limit_name: "max_storage_buffer_binding_size",
        });
    }
    let nh = templates.len();
    let out = Tensor::empty(ctx, "template fft scores", &[nh * h * w + nh], DType::F32)?;
    let cells = Tensor::empty(ctx, "template fft cells", &[nh], DType::F32)?;
    cells.fill_u32(ctx, 0);
    let (tw_rows, tw_cols) = (twiddles(ctx, grid.grid_w)?, twiddles(ctx, grid.grid_h)?);
    let map_spec = Tensor::empty(ctx, "map spectra", &[grid.side_planes(), grid.grid_h, grid.grid_w, 2], DType::F32)?;
    let cell_groups = [groups_for(grid.grid_w, WG), grid.grid_h as u32, 1];
    let kernel = |entry| Kernel::new("template_fft", entry).with("CHANNELS", c as f64);
    // Only the products and the score depend on the means (one pipeline of each packer).
    let joint = f64::from(u8::from(means == ChannelMeans::Joint));
    let scoring = |entry| kernel(entry).with("JOINT_MEANS", joint);
    let mut b = ctx.batch();
    // The map side, once: pack, rows holding map cells, then every column.
    b.dispatch(
        &kernel("pack_map"),
        bytemuck::bytes_of(&TemplateFftParams { threshold, ..base }),
        &[map.buffer(), valid.buffer(), map_spec.buffer()],
        cell_groups,
    )?;
    fft_pass(&mut b, &map_spec, &tw_rows, FftAxis::Rows, 0, h, false)?;
    fft_pass(&mut b, &map_spec, &tw_cols, FftAxis::Cols, 0, grid.grid_w, false)?;
    for first in (0..nh).step_by(chunk) {
        let n = chunk.min(nh - first);
        // Fresh (zeroed) buffers: the grid outside the box stays 0 in the template planes.
        let tspec = Tensor::empty(ctx, "template spectra", &[n * grid.side_planes(), grid.grid_h, grid.grid_w, 2], DType::F32)?;
        let prod = Tensor::empty(ctx, "product spectra", &[n * grid.product_planes(), grid.grid_h, grid.grid_w, 2], DType::F32)?;
        for (j, t) in templates[first..first + n].iter().enumerate() {
            let (th, tw) = dims[first + j];
            let p = TemplateFftParams { t_w: tw as u32, t_h: th as u32, hyp: j as u32, threshold, first_hyp: first as u32, total_hyps: nh as u32, ..base };
            b.dispatch(
                &kernel("pack_template"),
                bytemuck::bytes_of(&p),
                &[t.template.buffer(), t.mask.buffer(), tspec.buffer(), cells.buffer()],
                [groups_for(box_w, WG), box_h as u32, 1],
            )?;
        }
        fft_pass(&mut b, &tspec, &tw_rows, FftAxis::Rows, 0, box_h, false)?;
        fft_pass(&mut b, &tspec, &tw_cols, FftAxis::Cols, 0, grid.grid_w, false)?;
        let p = TemplateFftParams { hyp: n as u32, first_hyp: first as u32, total_hyps: nh as u32, min_share, min_weight, ..base };
        b.dispatch(
            &scoring("spectra"),
            bytemuck::bytes_of(&p),
            &[map_spec.buffer(), tspec.buffer(), prod.buffer()],
            // Rows 0..=grid_h/2: each invocation writes a frequency and its mirror.
            [groups_for(grid.grid_w, WG), (grid.grid_h / 2 + 1) as u32, n as u32],
        )?;
        // Inverse: every column, then only the rows that hold map cells (from −cy, wrapped).
        fft_pass(&mut b, &prod, &tw_cols, FftAxis::Cols, 0, grid.grid_w, true)?;
        fft_pass(&mut b, &prod, &tw_rows, FftAxis::Rows, grid.grid_h - box_h / 2, h, true)?;
        b.dispatch(&scoring("ncc"), bytemuck::bytes_of(&p), &[prod.buffer(), cells.buffer(), out.buffer()], [groups_for(w, WG), h as u32, n as u32])?;
        submit_keeping(b, &[&tspec, &prod]);
        b = ctx.batch();
    }
    drop(b);
    // The map spectra and the twiddles must outlive the submissions that read them.
    drop((map_spec, tw_rows, tw_cols, cells));
    Ok(TemplateScores { tensor: out, hyps: nh, map_w: w, map_h: h })
}

/// Submits `b`; `_keep` documents the tensors its dispatches read, alive until queued (wgpu
/// holds the buffers of submitted work itself from then on).
fn submit_keeping(b: Batch<'_>, _keep: &[&Tensor]) {
    b.submit();
}
