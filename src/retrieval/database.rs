//! The tile database of `sccloc build-db`: DINOv2 GeM descriptors of map tiles precomputed once
//! per region and reused by every query whose inputs match.
//!
//! # The approximation, and why it is needed
//! The authors tile the search area *after* rotating it by the query's yaw about the prior
//! (docs/architecture.md §7), so the exact tiles depend on the query's prior position and heading
//! and cannot be precomputed. The database is instead *map-fixed*, as in visual place
//! recognition: tile centres on a grid over the whole ortho-photo with the stride the pipeline's
//! tiling would use (tile side × (1 − cover)), each tile rendered at a set of heading bins
//! (north-up rotated by the bin's heading, the same warp kernel and preprocessing as the
//! pipeline's rotated canvas), for a set of tile sides. At query time the database ranks the
//! entries whose centres lie in the query's search area, at the heading bin nearest the yaw
//! prior and the side nearest the side the pipeline would use. Errors this introduces:
//! - heading: at most half the bin step ([`DEFAULT_HEADING_STEP_DEG`] = 10° → ≤ 5°), well
//!   inside the yaw-prior noise (up to 20°) the paper's robustness table shows the DINOv2
//!   pipeline to tolerate with marginal change;
//! - tile side: at most [`DEFAULT_SIDE_TOLERANCE`] (relative); a query needing a side outside the
//!   bins' tolerance falls back to live retrieval (the report says so);
//! - tile centres: a map-fixed grid with the pipeline's stride instead of the canvas grid, so the
//!   distance from any point to the nearest centre is bounded as in the live tiling.
//!
//! Only the *shortlist* comes from the database. The top-N tiles are then cut out of the query's
//! own rotated canvas (at the canvas position of the entry's centre, the prior heading, the live
//! side) and run through DINOv2 live: that gives the patch tokens SGVA needs (tokens are far too
//! large to cache: 576 × 1024 floats per tile for ViT-L at 336²) and the exact live cosine
//! score, so SGVA, matching and pose run unchanged in the pipeline's frame.
//!
//! The weight-free structural backend has no database: it describes the whole rotated canvas
//! (CFOG orientation channels, which depend on the rotation, pooled per canvas cell) and spends
//! its time on the per-hypothesis template correlation over that canvas, which depends on the
//! query; neither part is a per-tile descriptor that a map-fixed grid could hold.
//!
//! # File
//! One safetensors file: `descriptors` `[n, D]` f16 (unit vectors; f16 keeps cosine errors below
//! 1e-3 at half the size), `centres_utm` `[n, 2]` f64 (E, N), `entry_bins` `[n, 2]` i32 (heading
//! bin, side index), `heading_bins_deg` `[H]` f64, `sides_m` `[S]` f64, `sides_px` `[S]` i32; JSON
//! metadata `fingerprint` ([`DatabaseFingerprint`]) and `format_version`. Loading checks the
//! fingerprint against the current inputs; a mismatch names every field that differs.

use std::collections::HashMap;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use thiserror::Error;

use crate::geo::region::Region;
use crate::geo::search::{Affine2, TileParams, VALID_ALPHA};
use crate::geo::GeoError;
use crate::gpu::{warp, GpuContext, GpuError, Tensor};
use crate::imaging::{self, ImageF32, ImagingError};
use crate::model::weights::{TensorSource, WeightError};
use crate::model::{DinoV2, ForwardOptions, ModelError};

/// Whether and how the tile database served retrieval for one query.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DatabaseUse {
    /// The database file configured.
    pub path: String,
    /// Whether its tiles made the shortlist (false: live retrieval, `note` says why).
    pub used: bool,
    /// Why it was not used (stale, missing, side out of tolerance, …).
    pub note: Option<String>,
    /// Heading bin ranked, degrees clockwise from north.
    pub heading_bin_deg: Option<f64>,
    /// Yaw prior minus that bin, degrees.
    pub heading_error_deg: Option<f64>,
    /// Database tile side ranked, metres.
    pub side_m: Option<f64>,
    /// Tile side the live tiling would use, metres.
    pub live_side_m: Option<f64>,
    /// Entries ranked (inside the search area).
    pub ranked: usize,
}

/// Version of the file layout and of the rendering recipe; bump when either changes.
pub const FORMAT_VERSION: u32 = 1;
/// The backend whose descriptors the file holds.
pub const BACKEND: &str = "dinov2-gem";
/// Default heading-bin step, degrees: a query is ranked at the nearest bin, so the heading error
/// is at most half of it (5°), a quarter of the yaw-prior noise (up to 20°) under which the
/// paper's robustness table (viewpoint robustness, Top-5) shows Recall@5 and Acc@R changing
/// only marginally.
pub const DEFAULT_HEADING_STEP_DEG: f64 = 10.0;
/// Largest relative difference between the tile side a query needs and the nearest database
/// side for the database to be used: half the 10 % scale step with which the structural
/// backend covers ±5 % height errors (an error retrieval is known to absorb).
pub const DEFAULT_SIDE_TOLERANCE: f64 = 0.05;
/// Files up to this size get a full content hash in their fingerprint; larger ones a header
/// hash and an evenly spread sample (a full hash of a multi-gigabyte ortho costs seconds).
pub const FULL_HASH_MAX_BYTES: u64 = 256 << 20;
/// Bytes of the file's start hashed (TIFF header and IFDs: size, tiling, georeference tags).
pub const HEADER_HASH_BYTES: u64 = 64 << 10;
/// Sampled blocks of a large file, and their size.
pub const SAMPLE_BLOCKS: u64 = 256;
/// Size of one sampled block, bytes.
pub const SAMPLE_BLOCK_BYTES: u64 = 4096;
/// Sample points per axis for the share of a rotated tile inside the search area.
pub const COVERAGE_SAMPLES: usize = 16;
/// Tiles rendered per DINOv2 forward while building.
pub const BUILD_BATCH: usize = 8;
/// Tile centres per side of one windowed read while building (bounds host memory).
pub const CHUNK_CENTRES: usize = 8;

/// Why a database could not be built, read, or used.
#[derive(Debug, Error)]
pub enum DatabaseError {
    /// The file could not be read or written.
    #[error("tile database {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
    /// The file is not a tile database of this format (truncated, another file, a tensor missing).
    #[error("tile database {path} is corrupt or not a tile database: {why}")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        why: String,
    },
    /// The database was built from other inputs.
    #[error("tile database {path} is stale: {}", mismatches.iter().map(|m| m.to_string()).collect::<Vec<_>>().join("; "))]
    Stale {
        /// The file.
        path: PathBuf,
        /// Every input that differs.
        mismatches: Vec<Mismatch>,
    },
    /// A build parameter is unusable.
    #[error("build-db: {field} = {value}: {why}")]
    BadParam {
        /// The parameter.
        field: &'static str,
        /// Its value.
        value: String,
        /// What is wrong.
        why: &'static str,
    },
    /// Reading the map.
    #[error("tile database: {0}")]
    Geo(#[from] GeoError),
    /// GPU work.
    #[error("tile database: GPU: {0}")]
    Gpu(#[from] GpuError),
    /// Tile preparation.
    #[error("tile database: image: {0}")]
    Imaging(#[from] ImagingError),
    /// The backbone.
    #[error("tile database: DINOv2: {0}")]
    Model(#[from] ModelError),
    /// Reading the weights for their fingerprint.
    #[error("tile database: weights: {0}")]
    Weights(#[from] WeightError),
}

/// One input that differs between a database and the current run.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Mismatch {
    /// The input (e.g. `ortho.sample_hash`, `weights`).
    pub field: String,
    /// Value stored in the database.
    pub stored: String,
    /// Value of the current run.
    pub current: String,
}

impl std::fmt::Display for Mismatch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} differs (database {}, now {})", self.field, self.stored, self.current)
    }
}

/// 64-bit FNV-1a style hash over 8-byte words (fast enough for gigabytes; not cryptographic:
/// it guards against stale caches, not against adversaries).
#[derive(Clone, Copy)]
struct Hash64(u64);

impl Hash64 {
    fn new() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
    fn word(&mut self, w: u64) {
        self.0 = (self.0 ^ w).wrapping_mul(0x0000_0100_0000_01b3);
        self.0 ^= self.0 >> 29;
    }
    fn bytes(&mut self, b: &[u8]) {
        let mut it = b.chunks_exact(8);
        for c in &mut it {
            self.word(u64::from_le_bytes(c.try_into().expect("8 bytes")));
        }
        let r = it.remainder();
        let mut last = [0u8; 8];
        last[..r.len()].copy_from_slice(r);
        self.word(u64::from_le_bytes(last) ^ ((r.len() as u64) << 56));
    }
    fn hex(&self) -> String {
        format!("{:016x}", self.0)
    }
}

/// Fingerprint of a file's content.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FileFingerprint {
    /// Size, bytes.
    pub size: u64,
    /// Modification time, seconds since the Unix epoch (compared only when there is no full
    /// hash: a copied but identical file keeps matching).
    pub mtime_s: Option<i64>,
    /// Hash of the first [`HEADER_HASH_BYTES`].
    pub header_hash: String,
    /// Hash of [`SAMPLE_BLOCKS`] blocks spread evenly over the file.
    pub sample_hash: String,
    /// Hash of the whole file, when it is at most [`FULL_HASH_MAX_BYTES`].
    pub full_hash: Option<String>,
}

impl FileFingerprint {
    /// Fingerprints `path`.
    pub fn of(path: &Path) -> std::io::Result<Self> {
        let mut f = std::fs::File::open(path)?;
        let md = f.metadata()?;
        let size = md.len();
        let mtime_s = md.modified().ok().and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok()).map(|d| d.as_secs() as i64);
        let mut buf = vec![0u8; HEADER_HASH_BYTES.min(size) as usize];
        f.read_exact(&mut buf)?;
        let mut h = Hash64::new();
        h.bytes(&buf);
        let header_hash = h.hex();
        let mut s = Hash64::new();
        let mut block = vec![0u8; SAMPLE_BLOCK_BYTES as usize];
        for i in 0..SAMPLE_BLOCKS {
            let at = (size.saturating_sub(SAMPLE_BLOCK_BYTES)) * i / (SAMPLE_BLOCKS - 1).max(1);
            f.seek(SeekFrom::Start(at))?;
            let n = SAMPLE_BLOCK_BYTES.min(size - at.min(size)) as usize;
            f.read_exact(&mut block[..n])?;
            s.bytes(&block[..n]);
        }
        let full_hash = if size <= FULL_HASH_MAX_BYTES {
            f.seek(SeekFrom::Start(0))?;
            let mut all = Vec::with_capacity(size as usize);
            f.read_to_end(&mut all)?;
            let mut h = Hash64::new();
            h.bytes(&all);
            Some(h.hex())
        } else {
            None
        };
        Ok(Self { size, mtime_s, header_hash, sample_hash: s.hex(), full_hash })
    }

    fn diff(&self, now: &Self, prefix: &str, out: &mut Vec<Mismatch>) {
        let mut push = |f: &str, a: String, b: String| {
            if a != b {
                out.push(Mismatch { field: format!("{prefix}.{f}"), stored: a, current: b });
            }
        };
        push("size", self.size.to_string(), now.size.to_string());
        push("header_hash", self.header_hash.clone(), now.header_hash.clone());
        push("sample_hash", self.sample_hash.clone(), now.sample_hash.clone());
        match (&self.full_hash, &now.full_hash) {
            (Some(a), Some(b)) => push("full_hash", a.clone(), b.clone()),
            _ => push("mtime_s", format!("{:?}", self.mtime_s), format!("{:?}", now.mtime_s)),
        }
    }
}

/// Fingerprint of backbone weights: every tensor's name, shape and f32 values (so the same
/// weights match whatever file or container they come from).
pub fn weights_fingerprint(src: &dyn TensorSource) -> Result<String, WeightError> {
    let mut names = src.names();
    names.sort();
    let mut h = Hash64::new();
    for n in &names {
        h.bytes(n.as_bytes());
        for d in src.shape(n).unwrap_or_default() {
            h.word(d as u64);
        }
        let v = src.read_f32(n)?;
        h.bytes(bytemuck::cast_slice(&v));
    }
    Ok(format!("fnv64:{}:{}", names.len(), h.hex()))
}

/// Identity of a loaded backbone: its weights' fingerprint and the storage the matmul weights
/// were kept in on the device (f16 storage changes the descriptors slightly).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BackboneId {
    /// [`weights_fingerprint`] of the tensors loaded.
    pub weights: String,
    /// `"f32"` or `"f16"`.
    pub storage: String,
}

/// Every input that affects the stored descriptors.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DatabaseFingerprint {
    /// [`FORMAT_VERSION`].
    pub format_version: u32,
    /// [`BACKEND`].
    pub backend: String,
    /// The ortho-photo as built from (informational; not compared, the content is).
    pub ortho_path: String,
    /// The ortho-photo's content.
    pub ortho: FileFingerprint,
    /// Ortho georeference `[X0, Y0, res]` (UTM metres, metres per pixel).
    pub georef: [f64; 3],
    /// Ortho size, pixels (width, height).
    pub map_size: (u32, u32),
    /// The backbone.
    pub backbone: BackboneId,
    /// DINOv2 input side, pixels.
    pub dinov2_size: usize,
    /// Tile overlap, percent (sets the stride).
    pub cover_percent: f64,
    /// Least share of valid pixels of a tile.
    pub min_valid: f64,
}

impl DatabaseFingerprint {
    /// The fingerprint of the current inputs.
    pub fn current(region: &Region, backbone: &BackboneId, dinov2_size: usize, tiles: &TileParams) -> Result<Self, DatabaseError> {
        if region.is_in_memory() {
            // The fingerprint ties a database to an ortho file; rasters in memory have none.
            let source = std::io::Error::new(
                std::io::ErrorKind::Unsupported,
                "a tile database needs a region whose ortho-photo is a file (Region::load), not rasters in memory",
            );
            return Err(DatabaseError::Io { path: region.ref_path.clone(), source });
        }
        let ortho = FileFingerprint::of(&region.ref_path).map_err(|source| DatabaseError::Io { path: region.ref_path.clone(), source })?;
        let t = region.ref_transform;
        Ok(Self {
            format_version: FORMAT_VERSION,
            backend: BACKEND.into(),
            ortho_path: region.ref_path.display().to_string(),
            ortho,
            georef: [t.x0, t.y0, t.res],
            map_size: region.ref_size,
            backbone: backbone.clone(),
            dinov2_size,
            cover_percent: tiles.cover_percent,
            min_valid: tiles.min_valid,
        })
    }

    /// Every field of `self` (stored) that differs from `now`.
    pub fn mismatches(&self, now: &Self) -> Vec<Mismatch> {
        let mut out = Vec::new();
        let mut push = |f: &str, a: String, b: String| {
            if a != b {
                out.push(Mismatch { field: f.into(), stored: a, current: b });
            }
        };
        push("format_version", self.format_version.to_string(), now.format_version.to_string());
        push("backend", self.backend.clone(), now.backend.clone());
        push("georef", format!("{:?}", self.georef), format!("{:?}", now.georef));
        push("map_size", format!("{:?}", self.map_size), format!("{:?}", now.map_size));
        push("weights", self.backbone.weights.clone(), now.backbone.weights.clone());
        push("weight_storage", self.backbone.storage.clone(), now.backbone.storage.clone());
        push("dinov2_size", self.dinov2_size.to_string(), now.dinov2_size.to_string());
        push("tiles.cover_percent", self.cover_percent.to_string(), now.cover_percent.to_string());
        push("tiles.min_valid", self.min_valid.to_string(), now.min_valid.to_string());
        self.ortho.diff(&now.ortho, "ortho", &mut out);
        out
    }
}

/// Build settings of [`build_database`].
#[derive(Clone, Debug)]
pub struct BuildParams {
    /// Tile sides, map pixels (even, as the pipeline's block size).
    pub sides_px: Vec<usize>,
    /// Heading-bin step, degrees (bins at 0, step, 2·step, … < 360).
    pub heading_step_deg: f64,
    /// Tiling (overlap → stride, validity share).
    pub tiles: TileParams,
    /// DINOv2 input side, pixels.
    pub dinov2_size: usize,
    /// Only centres inside this UTM box `[E0, N0, E1, N1]` (any corner order).
    pub limit_area: Option<[f64; 4]>,
}

impl Default for BuildParams {
    fn default() -> Self {
        Self {
            sides_px: Vec::new(),
            heading_step_deg: DEFAULT_HEADING_STEP_DEG,
            tiles: TileParams::default(),
            dinov2_size: super::DINOV2_RETRIEVAL_SIZE,
            limit_area: None,
        }
    }
}

/// One database entry.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DbEntry {
    /// Tile centre, UTM (E, N).
    pub centre_utm: (f64, f64),
    /// Index into [`TileDatabase::heading_bins_deg`].
    pub heading: usize,
    /// Index into [`TileDatabase::sides_px`].
    pub side: usize,
}

/// A loaded or freshly built tile database.
#[derive(Clone, Debug)]
pub struct TileDatabase {
    /// Where it was read from or written to.
    pub path: Option<PathBuf>,
    /// The inputs it was built from.
    pub fingerprint: DatabaseFingerprint,
    /// Heading bins, degrees clockwise from north.
    pub heading_bins_deg: Vec<f64>,
    /// Tile sides, map pixels.
    pub sides_px: Vec<usize>,
    /// The same sides, metres.
    pub sides_m: Vec<f64>,
    /// The UTM box the centres were limited to, if any.
    pub limit_area: Option<[f64; 4]>,
    /// Entries.
    pub entries: Vec<DbEntry>,
    /// Descriptor length D.
    pub dim: usize,
    /// `entries.len() × dim` unit-norm GeM descriptors.
    pub descriptors: Vec<f32>,
}

/// Map pixel → window pixel affine of a `side × side` tile centred at map pixel `centre`,
/// north-up rotated by `heading_deg` (the same map as a tile cut from the search area rotated by
/// that heading, [`crate::geo::search::rotate_geometry`]: `p = m + Rᵀ(q − r)`), for a window
/// whose top-left is map pixel `(col, row)`.
pub fn tile_affine(centre: (f64, f64), heading_deg: f64, side: usize, col: i64, row: i64) -> Affine2 {
    let (s, c) = heading_deg.to_radians().sin_cos();
    let r = side as f64 / 2.0;
    let (mx, my) = (centre.0 - col as f64, centre.1 - row as f64);
    Affine2([[c, -s, mx - (c * r - s * r)], [s, c, my - (s * r + c * r)]])
}

/// A packed RGBA8 tile (alpha = validity) as the 3-channel [0, 1] image the pipeline feeds
/// [`imaging::prepare_tiles`].
pub fn rgba_to_image(rgba: &[u32], w: usize, h: usize) -> Result<ImageF32, ImagingError> {
    let mut data = Vec::with_capacity(3 * w * h);
    for c in 0..3 {
        data.extend(rgba.iter().map(|&p| ((p >> (8 * c)) & 0xff) as f32 / 255.0));
    }
    ImageF32::new(w, h, 3, data)
}

/// Share of a `side`-pixel square centred at map pixel `centre`, rotated by `heading_deg`, that
/// lies inside the map window `[col, col + width) × [row, row + height)` (sampled on a
/// [`COVERAGE_SAMPLES`]² grid).
pub fn coverage(centre: (f64, f64), heading_deg: f64, side: usize, window: (i64, i64, usize, usize)) -> f64 {
    let (s, c) = heading_deg.to_radians().sin_cos();
    let n = COVERAGE_SAMPLES;
    let (x0, y0, x1, y1) = (window.0 as f64, window.1 as f64, window.0 as f64 + window.2 as f64, window.1 as f64 + window.3 as f64);
    let mut inside = 0;
    for j in 0..n {
        for i in 0..n {
            let u = ((i as f64 + 0.5) / n as f64 - 0.5) * side as f64;
            let v = ((j as f64 + 0.5) / n as f64 - 0.5) * side as f64;
            let (x, y) = (centre.0 + c * u - s * v, centre.1 + s * u + c * v);
            inside += (x >= x0 && x < x1 && y >= y0 && y < y1) as usize;
        }
    }
    inside as f64 / (n * n) as f64
}

/// Map-fixed centres (map pixels) of one side: `side/2 + k·stride` on both axes, stride =
/// `int(side·(100 − cover)/100)` as the pipeline's tiling.
pub fn grid_centres(map_size: (u32, u32), side: usize, tiles: &TileParams) -> Vec<(f64, f64)> {
    let stride = ((side as f64 * (100.0 - tiles.cover_percent) / 100.0) as usize).max(1) as f64;
    let axis = |len: u32| -> Vec<f64> {
        let mut v = Vec::new();
        let mut x = side as f64 / 2.0;
        while x <= len as f64 - side as f64 / 2.0 + 1e-9 {
            v.push(x);
            x += stride;
        }
        if v.is_empty() {
            v.push(len as f64 / 2.0);
        }
        v
    };
    let (xs, ys) = (axis(map_size.0), axis(map_size.1));
    ys.iter().flat_map(|&y| xs.iter().map(move |&x| (x, y))).collect()
}

fn in_box(b: &[f64; 4], e: f64, n: f64) -> bool {
    e >= b[0].min(b[2]) && e <= b[0].max(b[2]) && n >= b[1].min(b[3]) && n <= b[1].max(b[3])
}

/// Number of tiles [`build_database`] renders (before the validity filter).
pub fn planned_tiles(region: &Region, p: &BuildParams) -> usize {
    let bins = heading_bins(p.heading_step_deg).len();
    p.sides_px
        .iter()
        .map(|&b| {
            grid_centres(region.ref_size, b, &p.tiles)
                .into_iter()
                .filter(|&(x, y)| {
                    p.limit_area.is_none_or(|a| {
                        let (e, n) = region.map_pixel_to_utm(x, y);
                        in_box(&a, e, n)
                    })
                })
                .count()
                * bins
        })
        .sum()
}

/// Heading bins for a step: `0, step, …` below 360°.
pub fn heading_bins(step_deg: f64) -> Vec<f64> {
    let n = (360.0 / step_deg).round().max(1.0) as usize;
    (0..n).map(|k| k as f64 * 360.0 / n as f64).collect()
}

/// Renders one batch and appends its descriptors.
fn flush(ctx: &GpuContext, model: &DinoV2, size: usize, imgs: &mut Vec<ImageF32>, out: &mut Vec<f32>) -> Result<usize, DatabaseError> {
    if imgs.is_empty() {
        return Ok(0);
    }
    let refs: Vec<&ImageF32> = imgs.iter().collect();
    let batch = imaging::prepare_tiles(ctx, &refs, size, size)?;
    let o = model.forward(ctx, &batch, &ForwardOptions::default())?;
    let d = model.descriptors(ctx, &o)?;
    let g = d.gem.to_f32(ctx)?;
    out.extend_from_slice(&g);
    let dim = g.len() / imgs.len();
    imgs.clear();
    Ok(dim)
}

/// Builds the database of `region`: for every side, every map-fixed centre (inside
/// `limit_area`), every heading bin, the tile rendered from a windowed read of the ortho with the
/// pipeline's warp kernel, kept when at least `tiles.min_valid` of it is valid, described by
/// DINOv2 GeM. `progress(done, total)` is called after each rendered tile (total from
/// [`planned_tiles`]).
pub fn build_database(
    ctx: &GpuContext,
    region: &Region,
    model: &DinoV2,
    backbone: &BackboneId,
    p: &BuildParams,
    mut progress: impl FnMut(usize, usize),
) -> Result<TileDatabase, DatabaseError> {
    if p.sides_px.is_empty() {
        return Err(DatabaseError::BadParam { field: "sides", value: "[]".into(), why: "give at least one tile side" });
    }
    if let Some(&b) = p.sides_px.iter().find(|&&b| b < p.tiles.min_block || b % 2 != 0) {
        return Err(DatabaseError::BadParam { field: "sides_px", value: b.to_string(), why: "a tile side must be even and at least the smallest block" });
    }
    if !(p.heading_step_deg > 0.0 && p.heading_step_deg <= 180.0) {
        return Err(DatabaseError::BadParam { field: "heading_step_deg", value: p.heading_step_deg.to_string(), why: "must be in (0, 180]" });
    }
    let fingerprint = DatabaseFingerprint::current(region, backbone, p.dinov2_size, &p.tiles)?;
    let bins = heading_bins(p.heading_step_deg);
    let total = planned_tiles(region, p);
    let (mw, mh) = (region.ref_size.0 as i64, region.ref_size.1 as i64);
    let mut entries = Vec::new();
    let mut descriptors = Vec::new();
    let mut dim = 0;
    let mut done = 0;
    let mut pending: Vec<ImageF32> = Vec::new();
    let mut pending_entries: Vec<DbEntry> = Vec::new();
    for (si, &b) in p.sides_px.iter().enumerate() {
        let centres: Vec<(f64, f64)> = grid_centres(region.ref_size, b, &p.tiles)
            .into_iter()
            .filter(|&(x, y)| {
                p.limit_area.is_none_or(|a| {
                    let (e, n) = region.map_pixel_to_utm(x, y);
                    in_box(&a, e, n)
                })
            })
            .collect();
        // Chunks of nearby centres share one windowed read (the map is never loaded whole).
        let mut chunks: HashMap<(i64, i64), Vec<(f64, f64)>> = HashMap::new();
        let chunk_px = (CHUNK_CENTRES as f64 * (b as f64 * (100.0 - p.tiles.cover_percent) / 100.0).max(1.0)) as i64;
        for c in centres {
            chunks.entry(((c.0 as i64) / chunk_px.max(1), (c.1 as i64) / chunk_px.max(1))).or_default().push(c);
        }
        let mut keys: Vec<_> = chunks.keys().copied().collect();
        keys.sort_by_key(|k| (k.1, k.0));
        let margin = (b as f64 * std::f64::consts::FRAC_1_SQRT_2).ceil() + 2.0;
        for k in keys {
            let cs = &chunks[&k];
            let x0 = cs.iter().map(|c| c.0).fold(f64::INFINITY, f64::min) - margin;
            let x1 = cs.iter().map(|c| c.0).fold(f64::NEG_INFINITY, f64::max) + margin;
            let y0 = cs.iter().map(|c| c.1).fold(f64::INFINITY, f64::min) - margin;
            let y1 = cs.iter().map(|c| c.1).fold(f64::NEG_INFINITY, f64::max) + margin;
            let (c0, r0) = ((x0.floor() as i64).max(0), (y0.floor() as i64).max(0));
            let (c1, r1) = ((x1.ceil() as i64).min(mw), (y1.ceil() as i64).min(mh));
            let window = region.read_ortho(c0, r0, (c1 - c0).max(1) as usize, (r1 - r0).max(1) as usize)?;
            let src = Tensor::from_u32(ctx, "database window", &[window.height, window.width], &window.to_rgba8())?;
            for &c in cs {
                for (hi, &h) in bins.iter().enumerate() {
                    let m = tile_affine(c, h, b, window.col, window.row);
                    let t = warp::warp_rgba8(ctx, &src, &m.to_f32(), b, b)?;
                    let px = t.to_u32(ctx)?;
                    let valid = px.iter().filter(|&&v| (v >> 24) >= VALID_ALPHA).count() as f64 / (b * b) as f64;
                    done += 1;
                    if valid >= p.tiles.min_valid {
                        pending.push(rgba_to_image(&px, b, b)?);
                        pending_entries.push(DbEntry { centre_utm: region.map_pixel_to_utm(c.0, c.1), heading: hi, side: si });
                        if pending.len() >= BUILD_BATCH {
                            dim = flush(ctx, model, p.dinov2_size, &mut pending, &mut descriptors)?;
                            entries.append(&mut pending_entries);
                        }
                    }
                    progress(done, total);
                }
            }
        }
    }
    if !pending.is_empty() {
        dim = flush(ctx, model, p.dinov2_size, &mut pending, &mut descriptors)?;
        entries.append(&mut pending_entries);
    }
    let res = region.ref_transform.res;
    Ok(TileDatabase {
        path: None,
        fingerprint,
        heading_bins_deg: bins,
        sides_px: p.sides_px.clone(),
        sides_m: p.sides_px.iter().map(|&b| b as f64 * res).collect(),
        limit_area: p.limit_area,
        entries,
        dim,
        descriptors,
    })
}

/// Tile-side bins (even map pixels) covering needed sides `needed_px` (the pipeline's block
/// size of each query, pixels): greedily from the smallest uncovered need, a bin a little above
/// it (so it reaches furthest up) that is within `tolerance` (relative) of it; every need within
/// `tolerance` of a bin is covered.
pub fn side_bins_px(needed_px: &[usize], tolerance: f64, min_block: usize) -> Vec<usize> {
    let mut v: Vec<usize> = needed_px.iter().copied().filter(|&s| s > 0).collect();
    v.sort_unstable();
    let even = |x: f64| -> usize {
        let p = x.round() as usize;
        (p + p % 2).max(min_block)
    };
    let near = |bin: usize, need: usize| (bin as f64 / need as f64 - 1.0).abs() <= tolerance;
    let mut bins: Vec<usize> = Vec::new();
    let mut i = 0;
    while i < v.len() {
        let mut bin = even(v[i] as f64 * (1.0 + 0.9 * tolerance));
        if !near(bin, v[i]) {
            bin = even(v[i] as f64);
        }
        bins.push(bin);
        i += 1;
        while i < v.len() && near(bin, v[i]) {
            i += 1;
        }
    }
    bins.dedup();
    bins
}

fn corrupt(path: &Path, why: impl Into<String>) -> DatabaseError {
    DatabaseError::Corrupt { path: path.to_path_buf(), why: why.into() }
}

impl TileDatabase {
    /// Number of entries.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// Whether it holds no entry.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Descriptor of entry `i`.
    pub fn descriptor(&self, i: usize) -> &[f32] {
        &self.descriptors[i * self.dim..(i + 1) * self.dim]
    }

    /// Writes the database as safetensors (descriptors in f16).
    pub fn save(&mut self, path: &Path) -> Result<(), DatabaseError> {
        use safetensors::tensor::TensorView;
        use safetensors::Dtype;
        let n = self.entries.len();
        let io = |source: std::io::Error| DatabaseError::Io { path: path.to_path_buf(), source };
        let desc: Vec<u8> = self.descriptors.iter().flat_map(|&v| half::f16::from_f32(v).to_le_bytes()).collect();
        let centres: Vec<u8> = self.entries.iter().flat_map(|e| [e.centre_utm.0, e.centre_utm.1]).flat_map(|v| v.to_le_bytes()).collect();
        let bins: Vec<u8> = self.entries.iter().flat_map(|e| [e.heading as i32, e.side as i32]).flat_map(|v| v.to_le_bytes()).collect();
        let headings: Vec<u8> = self.heading_bins_deg.iter().flat_map(|v| v.to_le_bytes()).collect();
        let sides_m: Vec<u8> = self.sides_m.iter().flat_map(|v| v.to_le_bytes()).collect();
        let sides_px: Vec<u8> = self.sides_px.iter().flat_map(|&v| (v as i32).to_le_bytes()).collect();
        let bad = |e: safetensors::SafeTensorError| corrupt(path, format!("cannot serialise: {e}"));
        let views = vec![
            ("descriptors", TensorView::new(Dtype::F16, vec![n, self.dim], &desc).map_err(bad)?),
            ("centres_utm", TensorView::new(Dtype::F64, vec![n, 2], &centres).map_err(bad)?),
            ("entry_bins", TensorView::new(Dtype::I32, vec![n, 2], &bins).map_err(bad)?),
            ("heading_bins_deg", TensorView::new(Dtype::F64, vec![self.heading_bins_deg.len()], &headings).map_err(bad)?),
            ("sides_m", TensorView::new(Dtype::F64, vec![self.sides_m.len()], &sides_m).map_err(bad)?),
            ("sides_px", TensorView::new(Dtype::I32, vec![self.sides_px.len()], &sides_px).map_err(bad)?),
        ];
        let mut meta = HashMap::new();
        meta.insert("format_version".to_string(), FORMAT_VERSION.to_string());
        meta.insert("fingerprint".to_string(), serde_json::to_string(&self.fingerprint).expect("plain data serialises"));
        meta.insert("limit_area".to_string(), serde_json::to_string(&self.limit_area).expect("plain data serialises"));
        let bytes = safetensors::serialize(views, &Some(meta)).map_err(bad)?;
        std::fs::write(path, bytes).map_err(io)?;
        self.path = Some(path.to_path_buf());
        Ok(())
    }

    /// Reads a database written by [`TileDatabase::save`] (no fingerprint check: see
    /// [`TileDatabase::check`]). A missing, truncated or foreign file is an error naming it.
    pub fn load(path: &Path) -> Result<Self, DatabaseError> {
        let bytes = std::fs::read(path).map_err(|source| DatabaseError::Io { path: path.to_path_buf(), source })?;
        let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| corrupt(path, format!("not a safetensors file ({e})")))?;
        let meta = header.metadata().clone().unwrap_or_default();
        let version = meta.get("format_version").ok_or_else(|| corrupt(path, "no format_version in the metadata"))?;
        if version != &FORMAT_VERSION.to_string() {
            return Err(DatabaseError::Stale {
                path: path.to_path_buf(),
                mismatches: vec![Mismatch { field: "format_version".into(), stored: version.clone(), current: FORMAT_VERSION.to_string() }],
            });
        }
        let fingerprint: DatabaseFingerprint = serde_json::from_str(meta.get("fingerprint").ok_or_else(|| corrupt(path, "no fingerprint in the metadata"))?)
            .map_err(|e| corrupt(path, format!("fingerprint: {e}")))?;
        let limit_area: Option<[f64; 4]> =
            meta.get("limit_area").map(|s| serde_json::from_str(s)).transpose().map_err(|e| corrupt(path, format!("limit_area: {e}")))?.flatten();
        let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| corrupt(path, e.to_string()))?;
        let get = |name: &str, dtype: safetensors::Dtype| -> Result<(Vec<usize>, Vec<u8>), DatabaseError> {
            let t = st.tensor(name).map_err(|_| corrupt(path, format!("tensor {name} missing")))?;
            if t.dtype() != dtype {
                return Err(corrupt(path, format!("tensor {name} is {:?}, expected {dtype:?}", t.dtype())));
            }
            Ok((t.shape().to_vec(), t.data().to_vec()))
        };
        use safetensors::Dtype;
        let f64s = |b: &[u8]| -> Vec<f64> { b.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes"))).collect() };
        let i32s = |b: &[u8]| -> Vec<i32> { b.chunks_exact(4).map(|c| i32::from_le_bytes(c.try_into().expect("4 bytes"))).collect() };
        let (ds, db) = get("descriptors", Dtype::F16)?;
        let (cs, cb) = get("centres_utm", Dtype::F64)?;
        let (bs, bb) = get("entry_bins", Dtype::I32)?;
        let (_, hb) = get("heading_bins_deg", Dtype::F64)?;
        let (_, smb) = get("sides_m", Dtype::F64)?;
        let (_, spb) = get("sides_px", Dtype::I32)?;
        let [n, dim] = ds[..] else { return Err(corrupt(path, format!("descriptors shape {ds:?}, expected [n, D]"))) };
        if cs != [n, 2] || bs != [n, 2] {
            return Err(corrupt(path, format!("centres_utm {cs:?} / entry_bins {bs:?} do not match {n} descriptors")));
        }
        let heading_bins_deg = f64s(&hb);
        let sides_m = f64s(&smb);
        let sides_px: Vec<usize> = i32s(&spb).into_iter().map(|v| v.max(0) as usize).collect();
        if sides_m.len() != sides_px.len() || heading_bins_deg.is_empty() || sides_px.is_empty() {
            return Err(corrupt(path, "heading_bins_deg / sides_m / sides_px are empty or disagree"));
        }
        let c = f64s(&cb);
        let b = i32s(&bb);
        let mut entries = Vec::with_capacity(n);
        for i in 0..n {
            let (h, s) = (b[2 * i], b[2 * i + 1]);
            if h < 0 || h as usize >= heading_bins_deg.len() || s < 0 || s as usize >= sides_px.len() {
                return Err(corrupt(
                    path,
                    format!("entry {i} has bins ({h}, {s}) outside the {} headings and {} sides", heading_bins_deg.len(), sides_px.len()),
                ));
            }
            entries.push(DbEntry { centre_utm: (c[2 * i], c[2 * i + 1]), heading: h as usize, side: s as usize });
        }
        let descriptors: Vec<f32> = db.chunks_exact(2).map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f32()).collect();
        Ok(Self { path: Some(path.to_path_buf()), fingerprint, heading_bins_deg, sides_px, sides_m, limit_area, entries, dim, descriptors })
    }

    /// Checks the stored fingerprint against `now` (from [`DatabaseFingerprint::current`]).
    pub fn check(&self, now: &DatabaseFingerprint) -> Result<(), DatabaseError> {
        let m = self.fingerprint.mismatches(now);
        if m.is_empty() {
            Ok(())
        } else {
            Err(DatabaseError::Stale { path: self.path.clone().unwrap_or_default(), mismatches: m })
        }
    }

    /// Index of the heading bin nearest `yaw_deg` (any angle) and its heading error, degrees.
    pub fn nearest_heading(&self, yaw_deg: f64) -> (usize, f64) {
        let mut best = (0, f64::INFINITY);
        for (i, &h) in self.heading_bins_deg.iter().enumerate() {
            let d = (yaw_deg - h + 540.0).rem_euclid(360.0) - 180.0;
            if d.abs() < best.1.abs() {
                best = (i, d);
            }
        }
        best
    }

    /// Index of the side nearest `side_m` (relative) and the relative difference.
    pub fn nearest_side(&self, side_m: f64) -> (usize, f64) {
        let mut best = (0, f64::INFINITY);
        for (i, &s) in self.sides_m.iter().enumerate() {
            let d = s / side_m - 1.0;
            if d.abs() < best.1.abs() {
                best = (i, d);
            }
        }
        best
    }

    /// Ranks the entries of heading bin `heading` and side `side` whose centres lie in the map
    /// window `(col, row, width, height)` and whose rotated square lies in it by at least
    /// `min_valid`, by cosine with the unit query descriptor `query`; best first, at most `n`.
    /// Returns `(entry index, score)` and how many entries were ranked.
    pub fn rank(
        &self,
        region: &Region,
        query: &[f32],
        heading: usize,
        side: usize,
        window: (i64, i64, usize, usize),
        min_valid: f64,
        n: usize,
    ) -> (Vec<(usize, f64)>, usize) {
        let (c0, r0, w, h) = window;
        let b = self.sides_px[side];
        let hd = self.heading_bins_deg[heading];
        let mut scored: Vec<(usize, f64)> = Vec::new();
        for (i, e) in self.entries.iter().enumerate() {
            if e.heading != heading || e.side != side {
                continue;
            }
            let (x, y) = region.ref_transform.utm_to_pixel(e.centre_utm.0, e.centre_utm.1);
            if !(x >= c0 as f64 && y >= r0 as f64 && x < (c0 + w as i64) as f64 && y < (r0 + h as i64) as f64) {
                continue;
            }
            if coverage((x, y), hd, b, window) < min_valid {
                continue;
            }
            let s: f32 = self.descriptor(i).iter().zip(query).map(|(a, q)| a * q).sum();
            scored.push((i, s as f64));
        }
        let ranked = scored.len();
        scored.sort_by(|a, b| b.1.total_cmp(&a.1));
        scored.truncate(n);
        (scored, ranked)
    }
}
