//! A streaming writer of **tiled, Deflate-compressed GeoTIFFs** (BigTIFF when the file could pass
//! 4 GiB): the caller hands it one row of tiles at a time (`tile` rows × the full width), so a
//! 20 000 × 20 000 px map costs one row of tiles in memory, never the raster. The tags are the
//! ones [`super::raster::write_geotiff`] writes (ModelPixelScale, ModelTiepoint at the top-left
//! corner, PixelIsArea, the UTM zone's EPSG code, GDAL_NODATA if given), so
//! [`super::raster::RasterFile`] and GDAL read both alike.
//!
//! Layout: header, the tiles in row-major order, then the IFD and its out-of-line values; the
//! header's first-IFD offset is patched last. Tiles are always full `tile × tile` (TIFF 6 §15:
//! edge tiles are padded; the padding is zero and never read). Each tile's rows carry the TIFF
//! predictor before compression: horizontal differencing (Predictor 2) for 8-bit samples, the
//! floating-point predictor (Predictor 3, Adobe Photoshop TIFF technical note 3) for f32, as
//! libtiff and GDAL write them (`PREDICTOR=2/3`).

use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use flate2::write::ZlibEncoder;
use flate2::Compression;

use super::error::{GeoError, GeoResult};
use super::raster::{geokey_directory, GeoTransform, RasterData, TiffCrs};
use super::utm::UtmZone;

/// TIFF Compression value of Deflate (Adobe, zlib stream): TIFF Technical Note 2 / GDAL
/// `COMPRESS=DEFLATE`.
pub const COMPRESSION_DEFLATE: u16 = 8;
/// TIFF Predictor value of horizontal differencing (TIFF 6 §14).
pub const PREDICTOR_HORIZONTAL: u16 = 2;
/// TIFF Predictor value of the floating-point predictor (Adobe TIFF technical note 3).
pub const PREDICTOR_FLOATING_POINT: u16 = 3;
/// Default tile side, pixels (GDAL's default `BLOCKXSIZE`/`BLOCKYSIZE` for tiled GeoTIFFs).
pub const DEFAULT_TILE_PX: u32 = 256;
/// Default Deflate level: 6 is zlib's default (its speed/size balance).
pub const DEFAULT_DEFLATE_LEVEL: u32 = 6;
/// Tile sides must be multiples of 16 (TIFF 6 §15, "TileWidth must be a multiple of 16").
pub const TILE_MULTIPLE: u32 = 16;

// TIFF 6 field types.
const TYPE_ASCII: u16 = 2;
const TYPE_SHORT: u16 = 3;
const TYPE_LONG: u16 = 4;
const TYPE_DOUBLE: u16 = 12;
/// BigTIFF's 8-byte unsigned integer.
const TYPE_LONG8: u16 = 16;

// TIFF 6 / GeoTIFF 1.1 / GDAL tag numbers.
const TAG_IMAGE_WIDTH: u16 = 256;
const TAG_IMAGE_LENGTH: u16 = 257;
const TAG_BITS_PER_SAMPLE: u16 = 258;
const TAG_COMPRESSION: u16 = 259;
const TAG_PHOTOMETRIC: u16 = 262;
const TAG_SAMPLES_PER_PIXEL: u16 = 277;
const TAG_PLANAR_CONFIGURATION: u16 = 284;
const TAG_PREDICTOR: u16 = 317;
const TAG_TILE_WIDTH: u16 = 322;
const TAG_TILE_LENGTH: u16 = 323;
const TAG_TILE_OFFSETS: u16 = 324;
const TAG_TILE_BYTE_COUNTS: u16 = 325;
const TAG_EXTRA_SAMPLES: u16 = 338;
const TAG_SAMPLE_FORMAT: u16 = 339;
const TAG_MODEL_PIXEL_SCALE: u16 = 33550;
const TAG_MODEL_TIEPOINT: u16 = 33922;
const TAG_GEO_KEY_DIRECTORY: u16 = 34735;
const TAG_GDAL_NODATA: u16 = 42113;

/// Classic TIFF holds offsets of 32 bits; a file whose worst-case size passes this (with
/// [`BIGTIFF_HEADROOM`] for the IFD) is written as BigTIFF.
const CLASSIC_LIMIT: u64 = u32::MAX as u64;
/// Bytes kept free below [`CLASSIC_LIMIT`] for the header, IFD and tag values.
const BIGTIFF_HEADROOM: u64 = 1 << 20;
/// Deflate's worst-case growth of incompressible data: 5 bytes per stored block of at most
/// 16 383 bytes (zlib's `deflateBound`), plus the zlib header and Adler-32 trailer.
const DEFLATE_STORED_BLOCK: u64 = 16_383;
const DEFLATE_BLOCK_OVERHEAD: u64 = 5;
const ZLIB_WRAPPER: u64 = 6 + 4;

/// When the writer uses BigTIFF.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum BigTiff {
    /// BigTIFF only when the file could exceed 4 GiB (the worst-case Deflate size).
    #[default]
    Auto,
    /// Always BigTIFF (for tests, or tools that append).
    Always,
}

/// Options of [`TiledGeoTiffWriter`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TiledOptions {
    /// Tile side, pixels (a multiple of [`TILE_MULTIPLE`]).
    pub tile_px: u32,
    /// Deflate level, 0 (stored) ..= 9 (smallest).
    pub deflate_level: u32,
    /// When to write BigTIFF.
    pub bigtiff: BigTiff,
    /// GDAL_NODATA value written into the file (NaN as `nan`), if any.
    pub nodata: Option<f64>,
}

impl Default for TiledOptions {
    fn default() -> Self {
        Self { tile_px: DEFAULT_TILE_PX, deflate_level: DEFAULT_DEFLATE_LEVEL, bigtiff: BigTiff::Auto, nodata: None }
    }
}

/// The pixel type of a tiled file: samples per pixel and bytes per sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TiledKind {
    /// 8-bit grey.
    Gray8,
    /// 8-bit RGB, interleaved.
    Rgb8,
    /// 8-bit RGBA, interleaved (unassociated alpha).
    Rgba8,
    /// 32-bit float, one band.
    F32,
}

impl TiledKind {
    /// Samples per pixel.
    pub fn samples(self) -> usize {
        match self {
            Self::Gray8 | Self::F32 => 1,
            Self::Rgb8 => 3,
            Self::Rgba8 => 4,
        }
    }
    /// Bytes per sample.
    pub fn sample_bytes(self) -> usize {
        match self {
            Self::F32 => 4,
            _ => 1,
        }
    }
    fn name(self) -> &'static str {
        match self {
            Self::Gray8 => "Gray8",
            Self::Rgb8 => "Rgb8",
            Self::Rgba8 => "Rgba8",
            Self::F32 => "F32",
        }
    }
}

/// What [`TiledGeoTiffWriter::finish`] wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct TiledSummary {
    /// The file.
    pub path: PathBuf,
    /// Tiles across × down.
    pub tiles: (u32, u32),
    /// Whether the file is BigTIFF.
    pub bigtiff: bool,
    /// Uncompressed bytes of the (padded) tiles.
    pub raw_bytes: u64,
    /// File size, bytes.
    pub file_bytes: u64,
}

/// Streams a tiled, Deflate-compressed GeoTIFF to disk one row of tiles at a time (see the
/// module notes). Rows of tiles are given top to bottom by [`Self::write_tile_row`]; the
/// file is complete after [`Self::finish`].
pub struct TiledGeoTiffWriter {
    path: PathBuf,
    out: BufWriter<File>,
    width: u32,
    height: u32,
    kind: TiledKind,
    opts: TiledOptions,
    transform: GeoTransform,
    zone: UtmZone,
    big: bool,
    pos: u64,
    next_row: u32,
    offsets: Vec<u64>,
    counts: Vec<u64>,
    tile_buf: Vec<u8>,
    row_buf: Vec<u8>,
}

fn bad(path: &Path, what: &str, expected: impl std::fmt::Display, got: impl std::fmt::Display) -> GeoError {
    GeoError::bad(path.display(), what, expected.to_string(), got)
}

impl TiledGeoTiffWriter {
    /// Creates `path` for a `width × height` px raster of `kind` with georeference `transform`
    /// (top-left corner, metres) in `zone`. Errors on a zero size, a tile side that is not a
    /// positive multiple of [`TILE_MULTIPLE`], or a Deflate level above 9.
    pub fn create(path: &Path, width: u32, height: u32, kind: TiledKind, transform: &GeoTransform, zone: UtmZone, opts: TiledOptions) -> GeoResult<Self> {
        if width == 0 || height == 0 {
            return Err(bad(path, "size", "at least 1×1 px", format!("{width}×{height}")));
        }
        if opts.tile_px == 0 || !opts.tile_px.is_multiple_of(TILE_MULTIPLE) {
            return Err(bad(path, "tile side", format!("a positive multiple of {TILE_MULTIPLE} px"), opts.tile_px));
        }
        if opts.deflate_level > 9 {
            return Err(bad(path, "Deflate level", "0..=9", opts.deflate_level));
        }
        if !(transform.res > 0.0 && transform.res.is_finite() && transform.x0.is_finite() && transform.y0.is_finite()) {
            return Err(bad(path, "georeference", "a finite corner and a resolution > 0 m", format!("{transform:?}")));
        }
        let t = opts.tile_px as u64;
        let (across, down) = (width.div_ceil(opts.tile_px), height.div_ceil(opts.tile_px));
        let tile_bytes = t * t * (kind.samples() * kind.sample_bytes()) as u64;
        let raw = tile_bytes * across as u64 * down as u64;
        let per_tile = tile_bytes.div_ceil(DEFLATE_STORED_BLOCK) * DEFLATE_BLOCK_OVERHEAD + ZLIB_WRAPPER;
        let worst = raw + per_tile * across as u64 * down as u64 + BIGTIFF_HEADROOM;
        let big = opts.bigtiff == BigTiff::Always || worst > CLASSIC_LIMIT;
        let f = File::create(path).map_err(|e| GeoError::io(path, e))?;
        let mut out = BufWriter::new(f);
        // Header; the first-IFD offset (0 here) is patched by `finish`.
        let header: Vec<u8> = if big {
            let mut h = b"II".to_vec();
            h.extend_from_slice(&43u16.to_le_bytes());
            h.extend_from_slice(&8u16.to_le_bytes()); // bytes per offset
            h.extend_from_slice(&0u16.to_le_bytes());
            h.extend_from_slice(&0u64.to_le_bytes());
            h
        } else {
            let mut h = b"II".to_vec();
            h.extend_from_slice(&42u16.to_le_bytes());
            h.extend_from_slice(&0u32.to_le_bytes());
            h
        };
        out.write_all(&header).map_err(|e| GeoError::io(path, e))?;
        let n = (across as usize) * (down as usize);
        Ok(Self {
            path: path.to_path_buf(),
            out,
            width,
            height,
            kind,
            opts,
            transform: *transform,
            zone,
            big,
            pos: header.len() as u64,
            next_row: 0,
            offsets: Vec::with_capacity(n),
            counts: Vec::with_capacity(n),
            tile_buf: Vec::new(),
            row_buf: Vec::new(),
        })
    }

    /// Rows of tiles the file has.
    pub fn tile_rows(&self) -> u32 {
        self.height.div_ceil(self.opts.tile_px)
    }

    /// Image rows of tile row `ty` (the last one may be short), pixels.
    pub fn rows_in(&self, ty: u32) -> u32 {
        self.opts.tile_px.min(self.height.saturating_sub(ty * self.opts.tile_px))
    }

    /// Whether the file is BigTIFF.
    pub fn is_bigtiff(&self) -> bool {
        self.big
    }

    /// Writes the next row of tiles: `data` holds [`Self::rows_in`] image rows of the full width,
    /// pixel-interleaved, row-major, of the writer's kind.
    pub fn write_tile_row(&mut self, data: RasterData<'_>) -> GeoResult<()> {
        let ty = self.next_row;
        if ty >= self.tile_rows() {
            return Err(bad(&self.path, "tile row", format!("at most {} rows of tiles", self.tile_rows()), ty + 1));
        }
        let rows = self.rows_in(ty) as usize;
        let (w, s) = (self.width as usize, self.kind.samples());
        let expected = rows * w * s;
        let (kind, len) = match data {
            RasterData::Gray8(b) => (TiledKind::Gray8, b.len()),
            RasterData::Rgb8(b) => (TiledKind::Rgb8, b.len()),
            RasterData::Rgba8(b) => (TiledKind::Rgba8, b.len()),
            RasterData::F32(b) => (TiledKind::F32, b.len()),
        };
        if kind != self.kind {
            return Err(bad(&self.path, "tile row data", self.kind.name(), kind.name()));
        }
        if len != expected {
            return Err(bad(&self.path, "tile row data", format!("{expected} samples ({rows} rows × {w} px × {s})"), len));
        }
        // Row bytes in file order (little-endian samples).
        let bytes: &[u8] = match data {
            RasterData::Gray8(b) | RasterData::Rgb8(b) | RasterData::Rgba8(b) => b,
            RasterData::F32(v) => {
                self.row_buf.clear();
                self.row_buf.extend(v.iter().flat_map(|x| x.to_le_bytes()));
                &self.row_buf
            }
        };
        let t = self.opts.tile_px as usize;
        let px = s * self.kind.sample_bytes();
        let across = self.width.div_ceil(self.opts.tile_px) as usize;
        let mut tile = std::mem::take(&mut self.tile_buf);
        for tx in 0..across {
            tile.clear();
            tile.resize(t * t * px, 0);
            let c0 = tx * t;
            let cols = t.min(w - c0);
            for r in 0..rows {
                let src = &bytes[(r * w + c0) * px..(r * w + c0 + cols) * px];
                tile[r * t * px..r * t * px + cols * px].copy_from_slice(src);
            }
            for r in 0..t {
                predict_row(&mut tile[r * t * px..(r + 1) * t * px], self.kind);
            }
            let mut z = ZlibEncoder::new(Vec::with_capacity(tile.len() / 2), Compression::new(self.opts.deflate_level));
            z.write_all(&tile).map_err(|e| GeoError::io(&self.path, e))?;
            let packed = z.finish().map_err(|e| GeoError::io(&self.path, e))?;
            self.out.write_all(&packed).map_err(|e| GeoError::io(&self.path, e))?;
            self.offsets.push(self.pos);
            self.counts.push(packed.len() as u64);
            self.pos += packed.len() as u64;
        }
        self.tile_buf = tile;
        self.next_row += 1;
        Ok(())
    }

    /// Writes the IFD after the last row of tiles and patches the header. Errors when rows of
    /// tiles are missing or the file outgrew classic TIFF (not possible under [`BigTiff::Auto`]).
    pub fn finish(mut self) -> GeoResult<TiledSummary> {
        if self.next_row != self.tile_rows() {
            return Err(bad(&self.path, "rows of tiles written", self.tile_rows(), self.next_row));
        }
        let s = self.kind.samples() as u16;
        let bits = (self.kind.sample_bytes() * 8) as u16;
        let float = self.kind == TiledKind::F32;
        let mut e: Vec<Entry> = vec![
            Entry::long(TAG_IMAGE_WIDTH, &[self.width]),
            Entry::long(TAG_IMAGE_LENGTH, &[self.height]),
            Entry::short(TAG_BITS_PER_SAMPLE, &vec![bits; s as usize]),
            Entry::short(TAG_COMPRESSION, &[COMPRESSION_DEFLATE]),
            // PhotometricInterpretation: BlackIsZero (1) for grey and DSM, RGB (2).
            Entry::short(TAG_PHOTOMETRIC, &[if s >= 3 { 2 } else { 1 }]),
            Entry::short(TAG_SAMPLES_PER_PIXEL, &[s]),
            Entry::short(TAG_PLANAR_CONFIGURATION, &[1]),
            Entry::short(TAG_PREDICTOR, &[if float { PREDICTOR_FLOATING_POINT } else { PREDICTOR_HORIZONTAL }]),
            Entry::long(TAG_TILE_WIDTH, &[self.opts.tile_px]),
            Entry::long(TAG_TILE_LENGTH, &[self.opts.tile_px]),
            self.offsets_entry(TAG_TILE_OFFSETS, &self.offsets)?,
            self.offsets_entry(TAG_TILE_BYTE_COUNTS, &self.counts)?,
        ];
        if self.kind == TiledKind::Rgba8 {
            e.push(Entry::short(TAG_EXTRA_SAMPLES, &[2])); // unassociated alpha
        }
        // SampleFormat: unsigned integer (1), IEEE float (3).
        e.push(Entry::short(TAG_SAMPLE_FORMAT, &vec![if float { 3 } else { 1 }; s as usize]));
        let t = &self.transform;
        e.push(Entry::double(TAG_MODEL_PIXEL_SCALE, &[t.res, t.res, 0.0]));
        e.push(Entry::double(TAG_MODEL_TIEPOINT, &[0.0, 0.0, 0.0, t.x0, t.y0, 0.0]));
        e.push(Entry::short(TAG_GEO_KEY_DIRECTORY, &geokey_directory(TiffCrs::Projected(self.zone.epsg() as u16))));
        if let Some(v) = self.opts.nodata {
            let mut text = if v.is_nan() { "nan".to_string() } else { format!("{v}") }.into_bytes();
            text.push(0);
            e.push(Entry { tag: TAG_GDAL_NODATA, kind: TYPE_ASCII, count: text.len() as u64, bytes: text });
        }
        e.sort_by_key(|x| x.tag);
        let summary = self.write_ifd(&e)?;
        Ok(summary)
    }

    fn offsets_entry(&self, tag: u16, v: &[u64]) -> GeoResult<Entry> {
        if self.big {
            return Ok(Entry { tag, kind: TYPE_LONG8, count: v.len() as u64, bytes: v.iter().flat_map(|x| x.to_le_bytes()).collect() });
        }
        let mut bytes = Vec::with_capacity(v.len() * 4);
        for &x in v {
            let x32 = u32::try_from(x).map_err(|_| bad(&self.path, "tile offset", "below 4 GiB in a classic TIFF", x))?;
            bytes.extend_from_slice(&x32.to_le_bytes());
        }
        Ok(Entry { tag, kind: TYPE_LONG, count: v.len() as u64, bytes })
    }

    fn write_ifd(&mut self, entries: &[Entry]) -> GeoResult<TiledSummary> {
        let io = |p: &Path, e| GeoError::io(p, e);
        // Word-align the IFD (8 bytes suits both TIFF and BigTIFF).
        let pad = (8 - self.pos % 8) % 8;
        self.out.write_all(&vec![0u8; pad as usize]).map_err(|e| io(&self.path, e))?;
        self.pos += pad;
        let ifd = self.pos;
        let (count_len, entry_len, next_len, inline) = if self.big { (8u64, 20u64, 8u64, 8usize) } else { (2, 12, 4, 4) };
        let mut data_pos = ifd + count_len + entry_len * entries.len() as u64 + next_len;
        let mut table = Vec::new();
        let mut blobs = Vec::new();
        if self.big {
            table.extend_from_slice(&(entries.len() as u64).to_le_bytes());
        } else {
            table.extend_from_slice(&(entries.len() as u16).to_le_bytes());
        }
        for en in entries {
            table.extend_from_slice(&en.tag.to_le_bytes());
            table.extend_from_slice(&en.kind.to_le_bytes());
            if self.big {
                table.extend_from_slice(&en.count.to_le_bytes());
            } else {
                let c = u32::try_from(en.count).map_err(|_| bad(&self.path, "tag value count", "below 2^32", en.count))?;
                table.extend_from_slice(&c.to_le_bytes());
            }
            if en.bytes.len() <= inline {
                let mut v = en.bytes.clone();
                v.resize(inline, 0);
                table.extend_from_slice(&v);
            } else {
                if self.big {
                    table.extend_from_slice(&data_pos.to_le_bytes());
                } else {
                    let off = u32::try_from(data_pos).map_err(|_| bad(&self.path, "tag value offset", "below 4 GiB in a classic TIFF", data_pos))?;
                    table.extend_from_slice(&off.to_le_bytes());
                }
                let mut b = en.bytes.clone();
                b.resize(b.len().next_multiple_of(2), 0); // values start on a word boundary
                data_pos += b.len() as u64;
                blobs.push(b);
            }
        }
        table.extend_from_slice(&vec![0u8; next_len as usize]); // no next IFD
        self.out.write_all(&table).map_err(|e| io(&self.path, e))?;
        for b in &blobs {
            self.out.write_all(b).map_err(|e| io(&self.path, e))?;
        }
        if !self.big && data_pos > CLASSIC_LIMIT {
            return Err(bad(&self.path, "file size", "below 4 GiB in a classic TIFF", data_pos));
        }
        // Patch the first-IFD offset in the header.
        self.out.seek(SeekFrom::Start(if self.big { 8 } else { 4 })).map_err(|e| io(&self.path, e))?;
        if self.big {
            self.out.write_all(&ifd.to_le_bytes()).map_err(|e| io(&self.path, e))?;
        } else {
            self.out.write_all(&(ifd as u32).to_le_bytes()).map_err(|e| io(&self.path, e))?;
        }
        self.out.flush().map_err(|e| io(&self.path, e))?;
        let across = self.width.div_ceil(self.opts.tile_px);
        let t = self.opts.tile_px as u64;
        let raw = t * t * (self.kind.samples() * self.kind.sample_bytes()) as u64 * self.offsets.len() as u64;
        Ok(TiledSummary { path: self.path.clone(), tiles: (across, self.tile_rows()), bigtiff: self.big, raw_bytes: raw, file_bytes: data_pos })
    }
}

/// One IFD entry: its values already in file byte order.
struct Entry {
    tag: u16,
    kind: u16,
    count: u64,
    bytes: Vec<u8>,
}

impl Entry {
    fn short(tag: u16, v: &[u16]) -> Self {
        Self { tag, kind: TYPE_SHORT, count: v.len() as u64, bytes: v.iter().flat_map(|x| x.to_le_bytes()).collect() }
    }
    fn long(tag: u16, v: &[u32]) -> Self {
        Self { tag, kind: TYPE_LONG, count: v.len() as u64, bytes: v.iter().flat_map(|x| x.to_le_bytes()).collect() }
    }
    fn double(tag: u16, v: &[f64]) -> Self {
        Self { tag, kind: TYPE_DOUBLE, count: v.len() as u64, bytes: v.iter().flat_map(|x| x.to_le_bytes()).collect() }
    }
}

/// Applies the file's predictor to one tile row of little-endian samples in place: horizontal
/// differencing of 8-bit samples per channel, or the floating-point predictor for f32 (bytes
/// regrouped most significant first, one plane per byte, then byte-wise differencing).
fn predict_row(row: &mut [u8], kind: TiledKind) {
    let s = kind.samples();
    match kind {
        TiledKind::F32 => {
            let wc = row.len() / 4;
            let src = row.to_vec();
            for i in 0..wc {
                let be = [src[4 * i + 3], src[4 * i + 2], src[4 * i + 1], src[4 * i]];
                for (b, &v) in be.iter().enumerate() {
                    row[b * wc + i] = v;
                }
            }
            hdiff(row, s);
        }
        _ => hdiff(row, s),
    }
}

/// Horizontal differencing with `stride` samples, from the end so each uses the original left
/// neighbour.
fn hdiff(row: &mut [u8], stride: usize) {
    for i in (stride..row.len()).rev() {
        row[i] = row[i].wrapping_sub(row[i - stride]);
    }
}
