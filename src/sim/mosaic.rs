//! Large simulated regions: mmim pairs tiled into a square region of any size (10 km × 10 km at
//! 0.5 m/px is 20 000 × 20 000 px), written as tiled, Deflate-compressed GeoTIFFs (ortho and
//! synthetic DSM) one row of tiles at a time, with queries spread across the whole region whose
//! rendering reads only a window around each query. Memory stays that of one row of TIFF tiles
//! plus one query window, whatever the region's size.
//!
//! Content: the region is cut into square cells of the largest side every pair's map image
//! holds (e.g. 500 px for the DayNight pairs). Each cell shows a crop of one pair, drawn per
//! cell from the seed: which pair, where in its image the crop starts, and one of the eight
//! rotations/mirrors of the square (the dihedral group D4). Neighbouring cells thus differ and
//! the pattern does not repeat with a period; the seams between cells are visible edges, as in
//! a patchwork. What the camera sees is each cell's other modality transformed the same way, so
//! map and frames stay co-registered everywhere.

use std::path::{Path, PathBuf};

use super::{
    pair_images, pose_at_target, synthetic_dsm_grid, Layout, PairImages, Scene, SimOutput, SimParams, SyntheticTerrain, TerrainParams, TruePose, POSE_TRIES,
};
use super::{PITCH_RANGE_DEG, SIM_ORIGIN_E, SIM_ORIGIN_N, SIM_ZONE};
use crate::geo::camera::{Camera, Intrinsics, Pose};
use crate::geo::error::{GeoError, GeoResult};
use crate::geo::raster::{Dsm, GeoTransform, RasterData, RasterFile};
use crate::geo::tiff_write::{TiledGeoTiffWriter, TiledKind, TiledOptions, TiledSummary};
use crate::util::rng::Rng;

/// Mixed into the seed of the cell layout (an arbitrary constant: the layout's stream differs
/// from the poses' for the same seed).
const CELL_STREAM: u64 = 0x5851_F42D_4C95_7F2D;
/// Largest region side, pixels: 200 000 px (100 km at 0.5 m/px) keeps tile offsets, the cell
/// table and a row of tiles small; beyond it a size is a unit error.
pub const MAX_REGION_SIDE_PX: u64 = 200_000;
/// Furthest a query window reaches from its view centre, metres: frames that see further
/// (shallow pitches from high up) are redrawn, their footprint leaving the window.
pub const MAX_QUERY_REACH_M: f64 = 1000.0;
/// View angle from nadir up to which the window is sized to hold a frame corner's ground point,
/// degrees (beyond it the reach is [`MAX_QUERY_REACH_M`]).
const MAX_SIZED_VIEW_ANGLE_DEG: f64 = 80.0;
/// DSM cells added around a query window (bilinear lookups at its edge need both neighbours).
const DSM_WINDOW_MARGIN_CELLS: f64 = 2.0;

/// Settings of a mosaicked region.
#[derive(Clone, Debug, PartialEq)]
pub struct MosaicParams {
    /// Side of the square region, metres.
    pub region_size_m: f64,
    /// Ground sample distance of the ortho-photo, metres per pixel.
    pub gsd_m: f64,
    /// Synthetic terrain (its `res_m` is the DSM's cell size).
    pub terrain: TerrainParams,
    /// TIFF tiling and compression of both rasters (the DSM's GDAL_NODATA is always NaN).
    pub tiff: TiledOptions,
    /// Seed of the cell layout.
    pub seed: u64,
}

impl Default for MosaicParams {
    fn default() -> Self {
        Self { region_size_m: 10_000.0, gsd_m: super::SIM_MAP_RES_M, terrain: TerrainParams::default(), tiff: TiledOptions::default(), seed: 1 }
    }
}

/// One cell of the mosaic: which pair, the crop's top-left pixel in it, and the D4 element
/// (bit 2: mirror left–right first; bits 0–1: quarter turns clockwise).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Cell {
    pair: usize,
    ox: usize,
    oy: usize,
    d4: u8,
}

/// The region as a function of its pixels: each pixel maps to a pixel of one pair (see the
/// module notes). Holds the pairs (a few hundred kB each) and the cell table, never the region.
pub struct Mosaic {
    pairs: Vec<PairImages>,
    cell_px: usize,
    across: usize,
    cells: Vec<Cell>,
    width: usize,
    height: usize,
    transform: GeoTransform,
}

/// Maps a pixel (u, v) of an `s × s` square through the D4 element `d` (see [`Cell`]).
fn d4(d: u8, u: usize, v: usize, s: usize) -> (usize, usize) {
    let (u, v) = if d & 4 != 0 { (s - 1 - u, v) } else { (u, v) };
    match d & 3 {
        0 => (u, v),
        1 => (s - 1 - v, u),
        2 => (s - 1 - u, s - 1 - v),
        _ => (v, s - 1 - u),
    }
}

impl Mosaic {
    /// Lays out a region of `p.region_size_m` at `p.gsd_m` from `pairs` (at least one), its
    /// top-left corner at [`SIM_ORIGIN_E`], [`SIM_ORIGIN_N`] in [`super::SIM_ZONE`].
    pub fn new(pairs: Vec<PairImages>, p: &MosaicParams) -> GeoResult<Self> {
        let what = "mosaic settings";
        if pairs.is_empty() {
            return Err(GeoError::bad(what, "pairs", "at least one pair folder", 0));
        }
        if !(p.gsd_m.is_finite() && crate::geo::region::RESOLUTION_RANGE_M.contains(&p.gsd_m)) {
            return Err(GeoError::bad(what, "gsd_m", "a resolution in 0.01..=1000 m/px", p.gsd_m));
        }
        if !(p.terrain.res_m.is_finite() && crate::geo::region::RESOLUTION_RANGE_M.contains(&p.terrain.res_m)) {
            return Err(GeoError::bad(what, "terrain.res_m", "a DSM resolution in 0.01..=1000 m/px", p.terrain.res_m));
        }
        let side = p.region_size_m / p.gsd_m;
        if !(side.is_finite() && side >= 1.0 && side.ceil() <= MAX_REGION_SIDE_PX as f64) {
            return Err(GeoError::bad(what, "region_size_m", format!("a side of 1 to {MAX_REGION_SIDE_PX} px at {} m/px", p.gsd_m), p.region_size_m));
        }
        let side = side.round().max(1.0) as usize;
        let cell_px = pairs.iter().map(|q| q.width.min(q.height)).min().unwrap_or(0);
        if cell_px == 0 {
            return Err(GeoError::bad(what, "pairs", "images of at least 1×1 px", 0));
        }
        let across = side.div_ceil(cell_px);
        let mut r = Rng::new(p.seed ^ CELL_STREAM);
        let cells = (0..across * across)
            .map(|_| {
                let pair = r.below(pairs.len());
                let q = &pairs[pair];
                let ox = r.below(q.width - cell_px + 1);
                let oy = r.below(q.height - cell_px + 1);
                let d4 = r.below(8) as u8;
                Cell { pair, ox, oy, d4 }
            })
            .collect();
        let transform = GeoTransform { x0: SIM_ORIGIN_E, y0: SIM_ORIGIN_N, res: p.gsd_m };
        Ok(Self { pairs, cell_px, across, cells, width: side, height: side, transform })
    }

    /// Region width, pixels.
    pub fn width(&self) -> usize {
        self.width
    }
    /// Region height, pixels.
    pub fn height(&self) -> usize {
        self.height
    }
    /// Region georeference (top-left corner, metres; metres per pixel).
    pub fn transform(&self) -> GeoTransform {
        self.transform
    }
    /// Cell side, pixels.
    pub fn cell_px(&self) -> usize {
        self.cell_px
    }

    /// The pair and the index into its arrays that region pixel (x, y) shows.
    fn source(&self, x: usize, y: usize) -> (&PairImages, usize) {
        let s = self.cell_px;
        let c = self.cells[(y / s) * self.across + x / s];
        let (u, v) = d4(c.d4, x % s, y % s, s);
        let q = &self.pairs[c.pair];
        (q, (c.oy + v) * q.width + c.ox + u)
    }

    /// RGB of region pixel (x, y) (inside the region).
    pub fn rgb_at(&self, x: usize, y: usize) -> [u8; 3] {
        let (q, i) = self.source(x, y);
        [q.map_rgb[3 * i], q.map_rgb[3 * i + 1], q.map_rgb[3 * i + 2]]
    }

    /// The other modality at region pixel (x, y), `None` where its pair's other image does not
    /// cover it.
    pub fn other_at(&self, x: usize, y: usize) -> Option<f32> {
        let (q, i) = self.source(x, y);
        q.covered[i].then(|| q.other[i])
    }

    /// Rows `row0 .. row0 + rows` of the ortho-photo, RGB interleaved.
    pub fn ortho_rows(&self, row0: usize, rows: usize, out: &mut Vec<u8>) {
        out.clear();
        out.reserve(rows * self.width * 3);
        for y in row0..row0 + rows {
            for x in 0..self.width {
                out.extend_from_slice(&self.rgb_at(x, y));
            }
        }
    }

    /// The scene of the map window (col, row, width, height) (inside the region) with `dsm`:
    /// what [`Scene::render`] needs for a query seen inside it.
    pub fn window_scene(&self, col: usize, row: usize, width: usize, height: usize, dsm: Dsm) -> Scene {
        let n = width * height;
        let (mut map_rgb, mut other, mut covered) = (Vec::with_capacity(3 * n), vec![0.0f32; n], vec![false; n]);
        for y in 0..height {
            for x in 0..width {
                map_rgb.extend_from_slice(&self.rgb_at(col + x, row + y));
                if let Some(v) = self.other_at(col + x, row + y) {
                    other[y * width + x] = v;
                    covered[y * width + x] = true;
                }
            }
        }
        let transform = self.transform.window(col as i64, row as i64);
        Scene { width, height, map_rgb, other, covered, transform, zone: SIM_ZONE, dsm }
    }
}

/// How far from its view centre a frame's ground footprint can reach, metres, at the settings'
/// steepest-to-shallowest pitch and highest height (the camera's offset from the view centre
/// plus a corner ray's ground distance from under the camera), capped at [`MAX_QUERY_REACH_M`].
pub fn query_reach_m(p: &SimParams, k: &Intrinsics, relief_m: f64) -> f64 {
    let half_diag = ((k.width as f64 / k.fx).hypot(k.height as f64 / k.fy) / 2.0).atan().to_degrees();
    let pitch = p.pitch_deg.1.clamp(PITCH_RANGE_DEG.0, PITCH_RANGE_DEG.1);
    let tilt = 90.0 + pitch; // degrees from nadir of the optical axis
    let angle = tilt + half_diag;
    if angle >= MAX_SIZED_VIEW_ANGLE_DEG {
        return MAX_QUERY_REACH_M;
    }
    let rel = p.rel_height_m.1;
    let offset = rel * tilt.to_radians().tan();
    let far = (rel + relief_m.abs()) * angle.to_radians().tan();
    (offset + far).min(MAX_QUERY_REACH_M)
}

/// What [`simulate_mosaic`] wrote.
#[derive(Clone, Debug)]
pub struct MosaicOutput {
    /// The dataset files and records.
    pub sim: SimOutput,
    /// The ortho-photo file.
    pub ortho: TiledSummary,
    /// The DSM file.
    pub dsm: TiledSummary,
    /// Region size, pixels (width, height).
    pub size_px: (usize, usize),
    /// Cell side, pixels.
    pub cell_px: usize,
}

/// Writes a mosaicked region dataset under `root` (the layout of [`super::simulate`]): ortho and
/// DSM as tiled, compressed GeoTIFFs streamed one row of tiles at a time, the region YAML, and
/// `p.queries` random queries spread over the whole region (given poses are not supported here:
/// `p.poses` must be `None`), each rendered from a window of the mosaic and of the written DSM
/// around it.
pub fn simulate_mosaic(pairs: &[PathBuf], mp: &MosaicParams, p: &SimParams, root: &Path) -> GeoResult<MosaicOutput> {
    p.validate()?;
    if p.poses.is_some() {
        return Err(GeoError::bad("mosaic settings", "poses", "random poses (given poses are for single-pair scenes)", "a list of poses"));
    }
    let images = pairs.iter().map(|d| pair_images(d)).collect::<GeoResult<Vec<_>>>()?;
    let mosaic = Mosaic::new(images, mp)?;
    let layout = Layout::create(root, p)?;
    let (w, h) = (mosaic.width(), mosaic.height());
    let t = mosaic.transform();

    // The ortho, one row of tiles at a time.
    let mut ortho = TiledGeoTiffWriter::create(&layout.ref_path, w as u32, h as u32, TiledKind::Rgb8, &t, SIM_ZONE, TiledOptions { nodata: None, ..mp.tiff })?;
    let mut rows = Vec::new();
    for ty in 0..ortho.tile_rows() {
        let r0 = (ty * mp.tiff.tile_px) as usize;
        mosaic.ortho_rows(r0, ortho.rows_in(ty) as usize, &mut rows);
        ortho.write_tile_row(RasterData::Rgb8(&rows))?;
    }
    drop(rows);
    let ortho = ortho.finish()?;

    // The DSM, likewise, from the terrain function.
    let terrain = SyntheticTerrain::new(&t, w, h, &mp.terrain);
    let (dt, dw, dh) = synthetic_dsm_grid(&t, w, h, mp.terrain.res_m);
    let mut dsm =
        TiledGeoTiffWriter::create(&layout.dsm_path, dw as u32, dh as u32, TiledKind::F32, &dt, SIM_ZONE, TiledOptions { nodata: Some(f64::NAN), ..mp.tiff })?;
    let mut heights = Vec::new();
    for ty in 0..dsm.tile_rows() {
        let r0 = (ty * mp.tiff.tile_px) as usize;
        heights.clear();
        for row in r0..r0 + dsm.rows_in(ty) as usize {
            for col in 0..dw {
                let (e, n) = dt.pixel_to_utm(col as f64 + 0.5, row as f64 + 0.5);
                heights.push(terrain.height_at(e, n));
            }
        }
        dsm.write_tile_row(RasterData::F32(&heights))?;
    }
    drop(heights);
    let dsm = dsm.finish()?;
    let region_yaml = layout.write_region_yaml(p, SIM_ZONE, &t, &dt)?;

    // Queries: each from a window around its view centre, the DSM read back from the file.
    let k = Intrinsics::from_sensor(p.cam_size_mm, p.focal_len_mm, p.width, p.height);
    let reach_px = (query_reach_m(p, &k, mp.terrain.relief_m) / t.res).ceil() as i64 + 1;
    let mut dsm_file = RasterFile::open(&layout.dsm_path)?;
    let mut rng = Rng::new(p.seed);
    let mut records = Vec::with_capacity(p.queries);
    for i in 0..p.queries {
        let mut last: Option<(Scene, TruePose)> = None;
        for _ in 0..POSE_TRIES {
            // Drawn in the order of the single-scene simulator: yaw, pitch, height, target.
            let yaw = rng.uniform(p.yaw_deg.0, p.yaw_deg.1).rem_euclid(360.0);
            let pitch = rng.uniform(p.pitch_deg.0, p.pitch_deg.1).clamp(PITCH_RANGE_DEG.0, PITCH_RANGE_DEG.1);
            let rel = rng.uniform(p.rel_height_m.0, p.rel_height_m.1);
            let tx = rng.uniform(0.0, w as f64);
            let ty = rng.uniform(0.0, h as f64);
            // A view centre the other modality does not cover cannot give a covered frame.
            if last.is_some() && mosaic.other_at(tx as usize, ty as usize).is_none() {
                continue;
            }
            let (c0, r0) = ((tx as i64 - reach_px).max(0), (ty as i64 - reach_px).max(0));
            let (c1, r1) = ((tx as i64 + reach_px).min(w as i64), (ty as i64 + reach_px).min(h as i64));
            let (ww, wh) = ((c1 - c0) as usize, (r1 - r0) as usize);
            let window_dsm = read_dsm_for(&mut dsm_file, &t.window(c0, r0), ww, wh, &dt)?;
            let scene = mosaic.window_scene(c0 as usize, r0 as usize, ww, wh, window_dsm);
            let Some((pose, target)) = pose_at_target(&scene, tx - c0 as f64, ty - r0 as f64, rel, yaw, pitch) else { continue };
            let truth = TruePose { centre: pose.centre, yaw, pitch, rel, target };
            let cam = Camera { intrinsics: k, pose };
            let params = scene.ray_params();
            let height = |e: f64, n: f64| scene.dsm.height_at_utm(e, n);
            let ok = cam.footprint_on_dsm(&height, &params).is_some_and(|c| c.iter().all(|q| scene.other_at_utm(q.x, q.y).is_some()));
            last = Some((scene, truth));
            if ok {
                break;
            }
        }
        let (scene, truth) = last.ok_or_else(|| GeoError::bad("mosaic", "query pose", "a view centre on the DSM", format!("none in {POSE_TRIES} tries")))?;
        let cam = Camera { intrinsics: k, pose: Pose::from_attitude(truth.centre, truth.yaw, truth.pitch, 0.0) };
        let frame = scene.render(&cam);
        records.push(layout.write_query(p, i, SIM_ZONE, &truth, &frame, &mut rng)?);
    }
    let sim = layout.finish(p, region_yaml, records)?;
    Ok(MosaicOutput { sim, ortho, dsm, size_px: (w, h), cell_px: mosaic.cell_px() })
}

/// Reads the DSM cells under the map window `map` × (`width`, `height`) px from the DSM file
/// whose georeference is `dt`, with [`DSM_WINDOW_MARGIN_CELLS`] around it.
fn read_dsm_for(f: &mut RasterFile, map: &GeoTransform, width: usize, height: usize, dt: &GeoTransform) -> GeoResult<Dsm> {
    let bottom_right = map.pixel_to_utm(width as f64, height as f64);
    let (c0, r0, w, h) = dt.pixels_covering((map.x0, map.y0), bottom_right, DSM_WINDOW_MARGIN_CELLS * dt.res);
    Dsm::read(f, *dt, c0, r0, w, h)
}
