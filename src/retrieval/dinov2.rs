//! The paper's retrieval: the rotated search area cut into GSD-scaled tiles, DINOv2 GeM
//! descriptors (ψ = 4), cosine top-N against the query's, and per tile the SGVA heatmap (the
//! query's class token against the tile's patch tokens). With a tile database
//! ([`super::database`], `sccloc build-db`) the map-fixed cached descriptors shortlist the
//! top-N, which are then described live.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use thiserror::Error;

use crate::geo::region::Region;
use crate::geo::search::{PreparedSearch, TileParams, Viewport};
use crate::gpu::{pool, GpuContext, GpuError, Tensor};
use crate::imaging::{self, ImageF32, ImagingError};
use crate::model::{DinoV2, ForwardOptions, ModelError};

use super::database::{rgba_to_image, BackboneId, DatabaseFingerprint, DatabaseUse, TileDatabase};
use super::{Candidate, Heatmap};

/// Tiles per DINOv2 forward batch (bounded device memory).
pub const DINOV2_BATCH: usize = 8;

/// Why DINOv2 retrieval failed.
#[derive(Debug, Error)]
pub enum Dinov2RetrievalError {
    /// GPU work failed.
    #[error("GPU: {0}")]
    Gpu(#[from] GpuError),
    /// Image preparation failed.
    #[error("image: {0}")]
    Imaging(#[from] ImagingError),
    /// The backbone failed.
    #[error("DINOv2: {0}")]
    Model(#[from] ModelError),
}

/// Settings of DINOv2 retrieval (the pipeline's `retrieval` section).
#[derive(Clone, Debug)]
pub struct Dinov2RetrievalParams {
    /// Candidates kept (Top-N).
    pub top_n: usize,
    /// DINOv2 input side, pixels (multiple of 14).
    pub size: usize,
    /// Largest relative difference between the tile side a query needs and the database's
    /// nearest side for the database to be used.
    pub database_side_tolerance: f64,
    /// The tiling (its `min_valid` filters database entries).
    pub tiles: TileParams,
}

/// The tile database of one (database file, ortho file) pair, loaded and checked once, or why
/// it cannot be used.
struct LoadedDatabase {
    database: PathBuf,
    ortho: PathBuf,
    loaded: Result<Arc<TileDatabase>, String>,
}

/// The last loaded tile database, kept across queries (a localizer serves one region at a time).
#[derive(Default)]
pub struct DatabaseCache(Mutex<Option<LoadedDatabase>>);

impl DatabaseCache {
    /// The database at `path` for `region`, loaded and fingerprint-checked once per (file,
    /// ortho); `Err` says why it cannot be used (then retrieval runs live).
    pub fn get(&self, path: &Path, region: &Region, backbone: Option<&BackboneId>, size: usize, tiles: &TileParams) -> Result<Arc<TileDatabase>, String> {
        let mut slot = self.0.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(l) = slot.as_ref() {
            if l.database == path && l.ortho == region.ref_path {
                return l.loaded.clone();
            }
        }
        let loaded = (|| -> Result<Arc<TileDatabase>, String> {
            let id = backbone.ok_or("the backbone's weights fingerprint is unknown (Localizer::with_backbone_id), so the database cannot be checked")?;
            let db = TileDatabase::load(path).map_err(|e| e.to_string())?;
            let now = DatabaseFingerprint::current(region, id, size, tiles).map_err(|e| e.to_string())?;
            db.check(&now).map_err(|e| e.to_string())?;
            Ok(Arc::new(db))
        })();
        *slot = Some(LoadedDatabase { database: path.to_path_buf(), ortho: region.ref_path.clone(), loaded: loaded.clone() });
        loaded
    }
}

/// DINOv2 retrieval for one query: through `database` (its path and what loading it gave) when
/// one is configured and serves this query, live otherwise. Returns the top-N candidates, best
/// first, and the database's part (`None` when none is configured).
pub fn candidates(
    ctx: &GpuContext,
    model: &DinoV2,
    region: &Region,
    image: &ImageF32,
    yaw_deg: f64,
    prep: &PreparedSearch,
    p: &Dinov2RetrievalParams,
    database: Option<(&Path, Result<Arc<TileDatabase>, String>)>,
) -> Result<(Vec<Candidate>, Option<DatabaseUse>), Dinov2RetrievalError> {
    let (qgem, qcls) = query_descriptors(ctx, model, image, p.size)?;
    let mut used = None;
    if let Some((path, db)) = database {
        let mut u = DatabaseUse { path: path.display().to_string(), ..Default::default() };
        let r = match db {
            Ok(db) => retrieve_database(ctx, model, region, yaw_deg, prep, &db, &qgem, &qcls, p, &mut u)?,
            Err(e) => {
                u.note = Some(e);
                None
            }
        };
        used = Some(u);
        if let Some(r) = r {
            return Ok((r, used));
        }
    }
    Ok((retrieve_live(ctx, model, prep, &qgem, &qcls, p)?, used))
}

/// The query's unit GeM descriptor (host) and L2-normalised class token (device): the authors'
/// centre square crop at the retrieval input size.
fn query_descriptors(ctx: &GpuContext, model: &DinoV2, image: &ImageF32, size: usize) -> Result<(Vec<f32>, Tensor), Dinov2RetrievalError> {
    let qimg = image.center_square_crop();
    let qt = imaging::prepare_query(ctx, &qimg, size, size)?;
    let qo = model.forward(ctx, &qt, &ForwardOptions::default())?;
    let qd = model.descriptors(ctx, &qo)?;
    Ok((qd.gem.to_f32(ctx)?, qd.cls_l2))
}

/// A tile's cosine score and SGVA heatmap.
type Scored = (f64, Heatmap);

/// Cuts the canvas rectangles `(x0, y0, w, h)` (canvas pixels), runs DINOv2 on them in batches
/// and returns per rectangle the cosine of its GeM with `qgem` and the SGVA heatmap (query class
/// token against its patch tokens).
fn score_canvas_tiles(
    ctx: &GpuContext,
    model: &DinoV2,
    prep: &PreparedSearch,
    qgem: &[f32],
    qcls: &Tensor,
    rects: &[(usize, usize, usize, usize)],
    size: usize,
) -> Result<Vec<Scored>, Dinov2RetrievalError> {
    let cw = prep.geometry.width;
    let mut out = Vec::with_capacity(rects.len());
    for ts in rects.chunks(DINOV2_BATCH) {
        let imgs: Vec<ImageF32> = ts
            .iter()
            .map(|&(x0, y0, w, h)| {
                let mut px = Vec::with_capacity(w * h);
                for y in y0..y0 + h {
                    px.extend_from_slice(&prep.canvas[y * cw + x0..y * cw + x0 + w]);
                }
                rgba_to_image(&px, w, h)
            })
            .collect::<Result<_, _>>()?;
        let refs: Vec<&ImageF32> = imgs.iter().collect();
        let batch = imaging::prepare_tiles(ctx, &refs, size, size)?;
        let o = model.forward(ctx, &batch, &ForwardOptions::default())?;
        let d = model.descriptors(ctx, &o)?;
        let gem = d.gem.to_f32(ctx)?;
        let heat = pool::cosine_heatmap(ctx, qcls, &o.x_norm_patchtokens)?.to_f32(ctx)?;
        let dim = qgem.len();
        let per = o.grid.0 * o.grid.1;
        for j in 0..ts.len() {
            let s: f32 = gem[j * dim..(j + 1) * dim].iter().zip(qgem).map(|(a, b)| a * b).sum();
            out.push((s as f64, Heatmap { data: heat[j * per..(j + 1) * per].to_vec(), width: o.grid.1, height: o.grid.0 }));
        }
    }
    Ok(out)
}

/// Live retrieval: every tile of the canvas described, cosine top-N.
fn retrieve_live(
    ctx: &GpuContext,
    model: &DinoV2,
    prep: &PreparedSearch,
    qgem: &[f32],
    qcls: &Tensor,
    p: &Dinov2RetrievalParams,
) -> Result<Vec<Candidate>, Dinov2RetrievalError> {
    let tiles = &prep.tiles;
    let rects: Vec<_> = tiles.iter().map(|t| (t.x0, t.y0, t.width, t.height)).collect();
    let scored = score_canvas_tiles(ctx, model, prep, qgem, qcls, &rects, p.size)?;
    let mut order: Vec<usize> = (0..scored.len()).collect();
    order.sort_by(|&a, &b| scored[b].0.total_cmp(&scored[a].0));
    Ok(order
        .into_iter()
        .take(p.top_n)
        .map(|i| {
            let t = &tiles[i];
            let (s, h) = &scored[i];
            Candidate {
                score: *s,
                tile: Viewport { cx: t.centre_rotated.0, cy: t.centre_rotated.1, w: t.width as f64, h: t.height as f64 },
                heading_offset_deg: 0.0,
                scale: 1.0,
                heatmap: Some(h.clone()),
                database_score: None,
                footprint_uncertainty_px: None,
            }
        })
        .collect())
}

/// Retrieval through the tile database: the entries in the search area at the heading bin
/// nearest the yaw prior and the side nearest the live tile side are ranked by their cached
/// GeM; the top-N are then cut from this query's rotated canvas (their centre's canvas
/// position, the live side, the prior heading) and described live, which gives the SGVA
/// heatmaps and the exact live scores (the order within the top-N follows them). `None` (with
/// `u.note` saying why) when the database cannot serve this query.
#[allow(clippy::too_many_arguments)]
fn retrieve_database(
    ctx: &GpuContext,
    model: &DinoV2,
    region: &Region,
    yaw_deg: f64,
    prep: &PreparedSearch,
    db: &TileDatabase,
    qgem: &[f32],
    qcls: &Tensor,
    p: &Dinov2RetrievalParams,
    u: &mut DatabaseUse,
) -> Result<Option<Vec<Candidate>>, Dinov2RetrievalError> {
    let res = region.ref_transform.res;
    let (bw, bh) = prep.block;
    let live_side_m = bw.min(bh) as f64 * res;
    u.live_side_m = Some(live_side_m);
    if db.dim != qgem.len() {
        u.note = Some(format!("database descriptors have {} dimensions, the backbone gives {}", db.dim, qgem.len()));
        return Ok(None);
    }
    let (si, rel) = db.nearest_side(live_side_m);
    let tol = p.database_side_tolerance;
    if rel.abs() > tol {
        u.note = Some(format!("tile side {live_side_m:.1} m is not within ±{:.0} % of the database's sides {:?} m", tol * 100.0, db.sides_m));
        return Ok(None);
    }
    let a = prep.geometry.area;
    if let Some(b) = db.limit_area {
        let t = &region.ref_transform;
        let corners = [t.pixel_to_utm(a.col as f64, a.row as f64), t.pixel_to_utm((a.col + a.width as i64) as f64, (a.row + a.height as i64) as f64)];
        let inside = |e: f64, n: f64| e >= b[0].min(b[2]) && e <= b[0].max(b[2]) && n >= b[1].min(b[3]) && n <= b[1].max(b[3]);
        if !corners.iter().all(|&(e, n)| inside(e, n)) {
            u.note = Some(format!("the search area is not inside the database's area {b:?}"));
            return Ok(None);
        }
    }
    let (hi, herr) = db.nearest_heading(yaw_deg);
    u.heading_bin_deg = Some(db.heading_bins_deg[hi]);
    u.heading_error_deg = Some(herr);
    u.side_m = Some(db.sides_m[si]);
    let window = (a.col, a.row, a.width, a.height);
    let (top, ranked) = db.rank(region, qgem, hi, si, window, p.tiles.min_valid, p.top_n);
    u.ranked = ranked;
    if top.is_empty() {
        u.note = Some("no database tile lies in the search area".into());
        return Ok(None);
    }
    // The shortlisted tiles on this query's canvas, at the live side, clamped inside it.
    let (cw, ch) = (prep.geometry.width, prep.geometry.height);
    let (tw, th) = (bw.min(cw), bh.min(ch));
    let rects: Vec<(usize, usize, usize, usize)> = top
        .iter()
        .map(|&(i, _)| {
            let e = db.entries[i].centre_utm;
            let (mx, my) = region.ref_transform.utm_to_pixel(e.0, e.1);
            let (cx, cy) = prep.geometry.to_rotated.apply(mx, my);
            let x0 = (cx - tw as f64 / 2.0).round().clamp(0.0, (cw - tw) as f64) as usize;
            let y0 = (cy - th as f64 / 2.0).round().clamp(0.0, (ch - th) as f64) as usize;
            (x0, y0, tw, th)
        })
        .collect();
    let scored = score_canvas_tiles(ctx, model, prep, qgem, qcls, &rects, p.size)?;
    let mut order: Vec<usize> = (0..scored.len()).collect();
    order.sort_by(|&a, &b| scored[b].0.total_cmp(&scored[a].0));
    u.used = true;
    Ok(Some(
        order
            .into_iter()
            .map(|i| {
                let (x0, y0, w, h) = rects[i];
                let (s, hm) = &scored[i];
                Candidate {
                    score: *s,
                    tile: Viewport { cx: x0 as f64 + w as f64 / 2.0, cy: y0 as f64 + h as f64 / 2.0, w: w as f64, h: h as f64 },
                    heading_offset_deg: 0.0,
                    scale: 1.0,
                    heatmap: Some(hm.clone()),
                    database_score: Some(top[i].1),
                    footprint_uncertainty_px: None,
                }
            })
            .collect(),
    ))
}
