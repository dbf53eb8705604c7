//! The search area (a square of `side_m` around the position prior, clamped to the map), its
//! rotation by the query's yaw (rotating the north-up map counter-clockwise by yaw brings it into
//! the query's orientation), with exact forward and inverse pixel maps, and the sliding-window
//! tiles of docs/architecture.md §7.
//!
//! Coordinates: map pixels are continuous ortho pixel positions (section 5). The search area is
//! the integer window `[col, col+width) × [row, row+height)` of the map. The rotated search area
//! is a canvas of `width × height` pixels whose centre is the rotation centre; the maps
//! [`RotatedArea::to_rotated`] and [`RotatedArea::to_map`] are exact inverses between map pixel
//! positions and rotated-canvas pixel positions (both continuous).

use super::error::{GeoError, GeoResult};
use super::raster::{GeoTransform, OrthoWindow};
use crate::cpu::warp::AffineF32;
use crate::gpu::{GpuContext, Tensor};

/// Side of the search area, metres (paper, hyperparameter table: 600 × 600 m).
pub const SEARCH_SIDE_M: f64 = 600.0;
/// Scale of the tile over the query footprint (paper: s_gsd = 1.5).
pub const TILE_S_GSD: f64 = 1.5;
/// Tile overlap, percent (paper: 60 %; authors' `RETRIEVAL_COVER: 60`).
pub const TILE_COVER_PERCENT: f64 = 60.0;
/// Smallest tile side, pixels (authors' `max(10, block_size)`).
pub const TILE_MIN_BLOCK: usize = 10;
/// Share of valid pixels a tile needs (authors' `compute_block_mid_wo_black`, 0.9).
pub const TILE_MIN_VALID: f64 = 0.9;
/// Alpha above which a rotated pixel counts as valid (half of 255: the bilinear edge).
pub const VALID_ALPHA: u32 = 128;

/// Search-area parameters.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct SearchParams {
    /// Side of the square, metres.
    pub side_m: f64,
}

impl Default for SearchParams {
    fn default() -> Self {
        Self { side_m: SEARCH_SIDE_M }
    }
}

/// The search area: an integer window of the map.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SearchArea {
    /// Left column, map pixels.
    pub col: i64,
    /// Top row, map pixels.
    pub row: i64,
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// The prior it was centred on, UTM (E, N).
    pub prior_utm: (f64, f64),
}

/// Places the search area: a `side_m` square centred on the prior (UTM E, N), the window of
/// the map it covers (the authors' integer rounding: top-left floor, side `floor(side/res)`),
/// clamped to the map (it shrinks at the map's edge). A prior off the map is an error.
pub fn search_area(map: &GeoTransform, map_size: (u32, u32), prior_e: f64, prior_n: f64, params: &SearchParams) -> GeoResult<SearchArea> {
    let (px, py) = map.utm_to_pixel(prior_e, prior_n);
    let (mw, mh) = (map_size.0 as i64, map_size.1 as i64);
    if !(px >= 0.0 && py >= 0.0 && px < mw as f64 && py < mh as f64) {
        return Err(GeoError::OutsideMap { what: "position prior".into(), x: px, y: py, width: map_size.0, height: map_size.1 });
    }
    if !(params.side_m > 0.0 && params.side_m.is_finite()) {
        return Err(GeoError::bad("SearchParams", "side_m", "a positive side in metres", params.side_m));
    }
    let half = params.side_m / 2.0;
    let (x0, y0) = map.utm_to_pixel(prior_e - half, prior_n + half);
    let side = ((params.side_m / map.res).floor() as i64).max(1);
    let (c0, r0) = (x0.floor() as i64, y0.floor() as i64);
    let (c1, r1) = ((c0 + side).min(mw), (r0 + side).min(mh));
    let (c0, r0) = (c0.max(0), r0.max(0));
    Ok(SearchArea { col: c0, row: r0, width: (c1 - c0) as usize, height: (r1 - r0) as usize, prior_utm: (prior_e, prior_n) })
}

/// A 2×3 affine map of continuous pixel positions, f64.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Affine2(pub [[f64; 3]; 2]);

impl Affine2 {
    /// Applies the map to (x, y).
    pub fn apply(&self, x: f64, y: f64) -> (f64, f64) {
        let m = &self.0;
        (m[0][0] * x + m[0][1] * y + m[0][2], m[1][0] * x + m[1][1] * y + m[1][2])
    }
    /// The inverse map (`None` if singular).
    pub fn inverse(&self) -> Option<Self> {
        let m = &self.0;
        let det = m[0][0] * m[1][1] - m[0][1] * m[1][0];
        if det.abs() < 1e-300 {
            return None;
        }
        let (a, b, c, d) = (m[1][1] / det, -m[0][1] / det, -m[1][0] / det, m[0][0] / det);
        Some(Affine2([[a, b, -(a * m[0][2] + b * m[1][2])], [c, d, -(c * m[0][2] + d * m[1][2])]]))
    }
    /// `self ∘ other` (apply `other` first).
    pub fn then_after(&self, other: &Affine2) -> Affine2 {
        let (a, b) = (&self.0, &other.0);
        let mut r = [[0.0; 3]; 2];
        for i in 0..2 {
            for j in 0..3 {
                r[i][j] = a[i][0] * b[0][j] + a[i][1] * b[1][j] + if j == 2 { a[i][2] } else { 0.0 };
            }
        }
        Affine2(r)
    }
    /// The same map in f32 for the warp kernel.
    pub fn to_f32(&self) -> AffineF32 {
        let m = &self.0;
        [[m[0][0] as f32, m[0][1] as f32, m[0][2] as f32], [m[1][0] as f32, m[1][1] as f32, m[1][2] as f32]]
    }
}

/// The search area rotated by yaw.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RotatedArea {
    /// The unrotated window.
    pub area: SearchArea,
    /// Yaw used, degrees clockwise from north.
    pub yaw_deg: f64,
    /// Canvas width, pixels.
    pub width: usize,
    /// Canvas height, pixels.
    pub height: usize,
    /// Map pixel position → rotated-canvas pixel position.
    pub to_rotated: Affine2,
    /// Rotated-canvas pixel position → map pixel position (exact inverse of `to_rotated`).
    pub to_map: Affine2,
}

/// The rotation geometry: the search-area content rotated counter-clockwise on screen by
/// `yaw_deg` about its centre, on a canvas enlarged to hold all of it (size
/// `ceil(w·|cos| + h·|sin|) × ceil(w·|sin| + h·|cos|)`, as the authors' `dumpRotateImage` with
/// `expand=True`), the centres of window and canvas coinciding. After it, the query's heading
/// points up: a map offset `d` from the centre goes to `R d` with `R = [[cos ψ, sin ψ],
/// [−sin ψ, cos ψ]]` (y down), which sends the heading `(sin ψ, −cos ψ)` to `(0, −1)`.
pub fn rotate_geometry(area: &SearchArea, yaw_deg: f64) -> RotatedArea {
    let (s, c) = yaw_deg.to_radians().sin_cos();
    let (w, h) = (area.width as f64, area.height as f64);
    // 1e-9: keep exact multiples of 90° from gaining a pixel through rounding noise.
    let cw = ((w * c.abs() + h * s.abs()) - 1e-9).ceil().max(1.0);
    let ch = ((w * s.abs() + h * c.abs()) - 1e-9).ceil().max(1.0);
    let (mx, my) = (area.col as f64 + w / 2.0, area.row as f64 + h / 2.0);
    let (rx, ry) = (cw / 2.0, ch / 2.0);
    let to_rotated = Affine2([[c, s, rx - (c * mx + s * my)], [-s, c, ry - (-s * mx + c * my)]]);
    // Exact inverse by construction (R orthonormal): p = m + Rᵀ (q − r).
    let to_map = Affine2([[c, -s, mx - (c * rx - s * ry)], [s, c, my - (s * rx + c * ry)]]);
    RotatedArea { area: *area, yaw_deg, width: cw as usize, height: ch as usize, to_rotated, to_map }
}

/// A rotated search area on the device: packed RGBA8 (alpha = validity), `[height, width]`.
pub struct RotatedImage {
    /// Geometry.
    pub geometry: RotatedArea,
    /// The pixels on the device.
    pub tensor: Tensor,
}

/// Rotates the search area on the GPU with the warp kernel. `window` is the ortho window read
/// for the area (any window containing it: its own `col`/`row` place it in the map).
pub fn rotate_gpu(ctx: &GpuContext, window: &OrthoWindow, rot: &RotatedArea) -> GeoResult<RotatedImage> {
    let src = Tensor::from_u32(ctx, "search area", &[window.height, window.width], &window.to_rgba8())?;
    let m = window_affine(window, rot);
    let tensor = crate::gpu::warp::warp_rgba8(ctx, &src, &m.to_f32(), rot.width, rot.height)?;
    Ok(RotatedImage { geometry: *rot, tensor })
}

/// CPU twin of [`rotate_gpu`] (same kernel reference), returning the packed RGBA8 canvas.
pub fn rotate_cpu(window: &OrthoWindow, rot: &RotatedArea) -> Vec<u32> {
    let m = window_affine(window, rot);
    crate::cpu::warp::warp_rgba8(&window.to_rgba8(), window.width, window.height, &m.to_f32(), rot.width, rot.height)
}

/// Canvas pixel → window pixel: `to_map` followed by the shift to the window's corner.
fn window_affine(window: &OrthoWindow, rot: &RotatedArea) -> Affine2 {
    let shift = Affine2([[1.0, 0.0, -(window.col as f64)], [0.0, 1.0, -(window.row as f64)]]);
    shift.then_after(&rot.to_map)
}

/// Tiling parameters (docs/architecture.md §7).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct TileParams {
    /// Tile side over the query's ground footprint (s_gsd).
    pub s_gsd: f64,
    /// Overlap, percent; the step is `int(block·(100 − cover)/100)`.
    pub cover_percent: f64,
    /// Smallest tile side, pixels.
    pub min_block: usize,
    /// Share of valid pixels a tile needs.
    pub min_valid: f64,
}

impl Default for TileParams {
    fn default() -> Self {
        Self { s_gsd: TILE_S_GSD, cover_percent: TILE_COVER_PERCENT, min_block: TILE_MIN_BLOCK, min_valid: TILE_MIN_VALID }
    }
}

/// One tile of the rotated search area.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tile {
    /// Left column on the rotated canvas, pixels.
    pub x0: usize,
    /// Top row on the rotated canvas, pixels.
    pub y0: usize,
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Centre on the rotated canvas (continuous pixels).
    pub centre_rotated: (f64, f64),
    /// Centre in map pixels.
    pub centre_map: (f64, f64),
    /// Centre, UTM (E, N).
    pub centre_utm: (f64, f64),
    /// Share of valid pixels.
    pub valid_fraction: f64,
}

/// Tile side in map pixels (authors' code): `ceil(min(W, H)·gsd·s_gsd / res)` rounded up to
/// even, shrunk to `dim − 2` where it would not fit the canvas, at least `min_block`. Returns
/// (width, height) — equal unless the canvas is narrower than the block.
pub fn block_size(query_w: u32, query_h: u32, gsd_m: f64, map_res_m: f64, canvas: (usize, usize), params: &TileParams) -> (usize, usize) {
    let view = query_w.min(query_h) as f64 * gsd_m * params.s_gsd;
    let mut b = (view / map_res_m).ceil().max(0.0) as usize;
    b += b % 2;
    let fit = |dim: usize| -> usize {
        let mut v = b;
        if v >= dim {
            v = dim.saturating_sub(2);
        }
        v.max(params.min_block)
    };
    (fit(canvas.0), fit(canvas.1))
}

/// Window starts along one axis: every `step` from 0, plus one flush with the far edge
/// (authors' `get_clean_starts`).
pub fn tile_starts(length: usize, block: usize, step: usize) -> Vec<usize> {
    if block > length {
        return vec![0];
    }
    let last = length - block;
    let mut v: Vec<usize> = (0..=last).step_by(step.max(1)).collect();
    if v.last() != Some(&last) {
        v.push(last);
    }
    v
}

/// The sliding-window tiles over a rotated search area whose validity is `valid` (row-major,
/// canvas-sized, true = valid pixel; from [`valid_mask`]). Tiles with less than
/// `params.min_valid` valid pixels are dropped; when none remains, a single tile at the canvas
/// centre is returned (the authors' fallback). Each tile carries its centre in canvas pixels, map
/// pixels and UTM (`map` is the ortho's georeference).
pub fn tiles(rot: &RotatedArea, valid: &[bool], block: (usize, usize), map: &GeoTransform, params: &TileParams) -> Vec<Tile> {
    let (w, h) = (rot.width, rot.height);
    // Integral image of validity for O(1) tile sums.
    let mut integral = vec![0u32; (w + 1) * (h + 1)];
    for y in 0..h {
        let mut row = 0u32;
        for x in 0..w {
            row += valid.get(y * w + x).copied().unwrap_or(false) as u32;
            integral[(y + 1) * (w + 1) + x + 1] = integral[y * (w + 1) + x + 1] + row;
        }
    }
    let count = |x0: usize, y0: usize, x1: usize, y1: usize| -> u32 {
        integral[y1 * (w + 1) + x1] + integral[y0 * (w + 1) + x0] - integral[y0 * (w + 1) + x1] - integral[y1 * (w + 1) + x0]
    };
    let step_f = (100.0 - params.cover_percent) / 100.0;
    let (bw, bh) = (block.0.min(w).max(1), block.1.min(h).max(1));
    let (sx, sy) = (((bw as f64 * step_f) as usize).max(1), ((bh as f64 * step_f) as usize).max(1));
    let make = |x0: usize, y0: usize| -> Tile {
        let n = count(x0, y0, x0 + bw, y0 + bh);
        let c = (x0 as f64 + bw as f64 / 2.0, y0 as f64 + bh as f64 / 2.0);
        let cm = rot.to_map.apply(c.0, c.1);
        Tile {
            x0,
            y0,
            width: bw,
            height: bh,
            centre_rotated: c,
            centre_map: cm,
            centre_utm: map.pixel_to_utm(cm.0, cm.1),
            valid_fraction: n as f64 / (bw * bh) as f64,
        }
    };
    let mut out = Vec::new();
    for &y0 in &tile_starts(h, bh, sy) {
        for &x0 in &tile_starts(w, bw, sx) {
            let t = make(x0, y0);
            if t.valid_fraction >= params.min_valid {
                out.push(t);
            }
        }
    }
    if out.is_empty() {
        out.push(make((w - bw) / 2, (h - bh) / 2));
    }
    out
}

/// Validity of a rotated RGBA8 canvas: alpha ≥ [`VALID_ALPHA`].
pub fn valid_mask(rgba: &[u32]) -> Vec<bool> {
    rgba.iter().map(|&p| (p >> 24) >= VALID_ALPHA).collect()
}

/// Cuts tile `t` out of a canvas of packed RGBA8 words (row-major, `canvas_w` wide).
pub fn crop_rgba8(rgba: &[u32], canvas_w: usize, t: &Tile) -> Vec<u32> {
    let mut out = Vec::with_capacity(t.width * t.height);
    for y in t.y0..t.y0 + t.height {
        out.extend_from_slice(&rgba[y * canvas_w + t.x0..y * canvas_w + t.x0 + t.width]);
    }
    out
}

/// Everything retrieval needs for one query: the search area rotated into the query's
/// orientation (on the device and downloaded), its tiles, and the DSM under it.
pub struct PreparedSearch {
    /// Rotation geometry (with the unrotated window).
    pub geometry: RotatedArea,
    /// The rotated canvas on the device (packed RGBA8, alpha = validity).
    pub image: RotatedImage,
    /// The same canvas on the host.
    pub canvas: Vec<u32>,
    /// Tile side, pixels (width, height).
    pub block: (usize, usize),
    /// The tiles (docs/architecture.md §7).
    pub tiles: Vec<Tile>,
    /// The DSM under the search area (plus margin), in map pixels.
    pub dsm: super::raster::MapDsm,
}

/// Margin of DSM read around the search area, metres: lets PnP lift map points at the area's
/// edge and rays leave it slightly.
pub const DSM_MARGIN_M: f64 = 50.0;

/// Places the search area around `prior` (UTM E, N), reads its ortho window and DSM from the
/// region's files (windowed: the map is never loaded whole), rotates it by the query's yaw on the
/// GPU, and cuts the tiles for the query's GSD.
pub fn prepare_search(
    ctx: &GpuContext,
    region: &super::region::Region,
    prior: (f64, f64),
    meta: &super::query::QueryMeta,
    search: &SearchParams,
    tiling: &TileParams,
) -> GeoResult<PreparedSearch> {
    let area = search_area(&region.ref_transform, region.ref_size, prior.0, prior.1, search)?;
    let window = region.read_ortho(area.col, area.row, area.width, area.height)?;
    // Checked before the GPU work: without a height under the area no match can be lifted, and
    // PnP would only report zero correspondences.
    let dsm = region.read_dsm_for_map_window(area.col, area.row, area.width, area.height, DSM_MARGIN_M)?;
    if dsm.range().is_none() {
        let (e, n) = region.map_pixel_to_utm(area.col as f64 + area.width as f64 / 2.0, area.row as f64 + area.height as f64 / 2.0);
        return Err(GeoError::NoHeight {
            dsm: region.dsm_path.clone(),
            what: format!("the search area around E {e:.1}, N {n:.1}"),
            reason: format!("all {}×{} cells there are no-data (NaN, GDAL_NODATA) or outside the DSM", dsm.width, dsm.height),
        });
    }
    let geometry = rotate_geometry(&area, meta.yaw);
    let image = rotate_gpu(ctx, &window, &geometry)?;
    let canvas = image.tensor.to_u32(ctx)?;
    let block = block_size(meta.width, meta.height, meta.gsd(), region.ref_transform.res, (geometry.width, geometry.height), tiling);
    let tiles = tiles(&geometry, &valid_mask(&canvas), block, &region.ref_transform, tiling);
    Ok(PreparedSearch { geometry, image, canvas, block, tiles, dsm: super::raster::MapDsm { map: region.ref_transform, dsm } })
}

/// A crop in some image's pixel frame (continuous coordinates, centre and size in pixels).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Viewport {
    /// Centre x (column), pixels.
    pub cx: f64,
    /// Centre y (row), pixels.
    pub cy: f64,
    /// Width, pixels.
    pub w: f64,
    /// Height, pixels.
    pub h: f64,
}

/// Crop pixel → canvas pixel for a viewport (`v`, canvas pixels) rotated clockwise by `deg`
/// about its centre and rasterised at `f` crop pixels per canvas pixel.
pub fn crop_to_canvas(v: &Viewport, deg: f64, f: f64) -> Affine2 {
    let (s, c) = deg.to_radians().sin_cos();
    // canvas = centre + R_cw(δ)·((u, v) / f − (w/2, h/2)), R_cw = [[c, −s], [s, c]] (y down).
    let (hw, hh) = (v.w / 2.0, v.h / 2.0);
    Affine2([[c / f, -s / f, v.cx - (c * hw - s * hh)], [s / f, c / f, v.cy - (s * hw + c * hh)]])
}

impl PreparedSearch {
    /// The rotated search area as grey luma in [0, 1] and validity (1 where the map covers it).
    pub fn canvas_planes(&self) -> (Vec<f32>, Vec<f32>) {
        let grey = self.canvas.iter().map(|&p| crate::imaging::rgba_luma(p)).collect();
        let valid = self.canvas.iter().map(|&p| if (p >> 24) >= VALID_ALPHA { 1.0 } else { 0.0 }).collect();
        (grey, valid)
    }
}
