//! GeoTIFF rasters: the ortho-photo (8/16-bit grey, RGB, RGBA) and the DSM (f32, f64, int16,
//! and the other integer types), read **window by window**, so a map of several GB costs its
//! header plus the window in memory: uncompressed strip files are read row by row straight from
//! the file (only the window's bytes); compressed or tiled files chunk by chunk through the
//! `tiff` crate's chunk API (only the strips/tiles that intersect the window, one at a time).
//! A file stored as a single huge *compressed* strip still has to be decoded whole; GDAL's
//! default layouts (strips of a few rows, or 256×256 tiles) never are. Also the georeference tags (ModelTiepoint,
//! ModelPixelScale, ModelTransformation, GeoKeys) and GDAL_NODATA, and a writer for the
//! simulator.

use std::fs::File;
use std::io::{BufReader, BufWriter};
use std::path::{Path, PathBuf};

use tiff::decoder::{ChunkType, Decoder, DecodingResult, Limits};
use tiff::tags::Tag;

use super::error::{GeoError, GeoResult};
use super::utm::UtmZone;

/// GeoKey of the raster type (PixelIsArea = 1, PixelIsPoint = 2).
const GEOKEY_RASTER_TYPE: u16 = 1025;
/// GeoKey of the projected CRS (EPSG code).
const GEOKEY_PROJECTED_CRS: u16 = 3072;
/// GeoKey of the model type (projected = 1, geographic = 2).
const GEOKEY_MODEL_TYPE: u16 = 1024;
/// GeoKey of the geographic CRS (EPSG code).
const GEOKEY_GEOGRAPHIC_CRS: u16 = 2048;
/// GTModelTypeGeoKey value of a geographic (latitude/longitude) raster.
const MODEL_TYPE_GEOGRAPHIC: u16 = 2;
/// EPSG 4326 (WGS84 geographic), assumed when a geographic raster names no CRS.
const EPSG_WGS84_GEOGRAPHIC: u32 = 4326;
/// Largest window one read may allocate, samples (1 GiB of f32): a window sized from a bad
/// resolution or tie point is an error, never an allocation failure.
pub const MAX_WINDOW_SAMPLES: usize = 1 << 28;
/// PixelIsPoint: the tie point refers to a pixel centre instead of its corner.
const RASTER_PIXEL_IS_POINT: u16 = 2;

/// North-up georeference of a raster: `E = x0 + x·res`, `N = y0 − y·res` for continuous pixel
/// coordinates (x = column, y = row; pixel (c, r) covers [c, c+1) × [r, r+1), so (x0, y0) is
/// the top-left corner of the top-left pixel).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GeoTransform {
    /// Easting of the top-left corner, metres.
    pub x0: f64,
    /// Northing of the top-left corner, metres.
    pub y0: f64,
    /// Pixel size, metres (square pixels).
    pub res: f64,
}

impl GeoTransform {
    /// UTM (E, N) of the continuous pixel position (x, y).
    pub fn pixel_to_utm(&self, x: f64, y: f64) -> (f64, f64) {
        (self.x0 + x * self.res, self.y0 - y * self.res)
    }
    /// Continuous pixel position of UTM (E, N).
    pub fn utm_to_pixel(&self, e: f64, n: f64) -> (f64, f64) {
        ((e - self.x0) / self.res, (self.y0 - n) / self.res)
    }
    /// The transform of a sub-window whose top-left pixel is (col, row) of this raster.
    pub fn window(&self, col: i64, row: i64) -> Self {
        Self { x0: self.x0 + col as f64 * self.res, y0: self.y0 - row as f64 * self.res, res: self.res }
    }
    /// The pixels (col, row, width, height) of this raster that cover the rectangle from
    /// (E, N) `top_left` to `bottom_right`, metres, widened by `margin_m` on every side (whole
    /// pixels, at least one each way).
    pub fn pixels_covering(&self, top_left: (f64, f64), bottom_right: (f64, f64), margin_m: f64) -> (i64, i64, usize, usize) {
        let (x0, y0) = self.utm_to_pixel(top_left.0 - margin_m, top_left.1 + margin_m);
        let (x1, y1) = self.utm_to_pixel(bottom_right.0 + margin_m, bottom_right.1 - margin_m);
        let (c0, r0) = (x0.floor() as i64, y0.floor() as i64);
        let (c1, r1) = (x1.ceil() as i64, y1.ceil() as i64);
        (c0, r0, (c1 - c0).max(1) as usize, (r1 - r0).max(1) as usize)
    }
}

/// Sample type of a raster band.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SampleType {
    /// Unsigned 8-bit.
    U8,
    /// Unsigned 16-bit.
    U16,
    /// Unsigned 32-bit.
    U32,
    /// Signed 8-bit.
    I8,
    /// Signed 16-bit.
    I16,
    /// Signed 32-bit.
    I32,
    /// IEEE float 32.
    F32,
    /// IEEE float 64.
    F64,
}

/// What the header of a GeoTIFF says.
#[derive(Clone, Debug)]
pub struct RasterInfo {
    /// The file.
    pub path: PathBuf,
    /// Width, pixels (of the square grid where the file's pixels are not square: see
    /// [`RasterFile::read_window`]).
    pub width: u32,
    /// Height, pixels (idem).
    pub height: u32,
    /// Samples per pixel (1 grey / DSM, 2 grey+alpha, 3 RGB, 4 RGBA).
    pub samples: usize,
    /// Sample type.
    pub sample_type: SampleType,
    /// Bits per sample.
    pub bits: u8,
    /// Whether the last sample is alpha (GrayA, RGBA).
    pub alpha: bool,
    /// Georeference from the GeoTIFF tags, if present and north-up.
    pub transform: Option<GeoTransform>,
    /// UTM zone from the GeoKeys (ProjectedCSTypeGeoKey 326zz / 327zz), if present.
    pub zone: Option<UtmZone>,
    /// EPSG code of the projected CRS from ProjectedCSTypeGeoKey (any code, UTM or not), if
    /// present.
    pub projected_epsg: Option<u32>,
    /// EPSG code of a geographic CRS (degrees, e.g. 4326) when the GeoKeys declare the raster
    /// geographic (GTModelTypeGeoKey 2, or a GeographicTypeGeoKey without a projected CRS).
    pub geographic_epsg: Option<u32>,
    /// The GDAL_NODATA value, if the tag is present.
    pub nodata: Option<f64>,
}

/// A decoded window: `channels` planes of `width × height` f32 samples (planar, row-major),
/// raw values (no scaling). Pixels of the window outside the raster are NaN.
#[derive(Clone, Debug, PartialEq)]
pub struct Window {
    /// Column of the window's top-left pixel in the raster (may be negative).
    pub col: i64,
    /// Row of the window's top-left pixel in the raster (may be negative).
    pub row: i64,
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Number of planes.
    pub channels: usize,
    /// Planar data, `channels × height × width`.
    pub data: Vec<f32>,
}

/// An open GeoTIFF from which windows can be read.
pub struct RasterFile {
    info: RasterInfo,
    /// Where the file's pixels are not square: the file's own size and how many grid pixels one
    /// file pixel spans along x and y (≥ 1); `info` then describes the square grid.
    stretch: Option<Stretch>,
    decoder: Decoder<BufReader<File>>,
    chunk: (u32, u32),
    chunk_type: ChunkType,
    raw: Option<RawStrips>,
    chunks_decoded: u64,
}

/// A file of non-square pixels read on the square grid of its finer pixel size.
#[derive(Clone, Copy, Debug)]
struct Stretch {
    file_width: u32,
    file_height: u32,
    /// Grid pixels per file pixel, x and y.
    fx: f64,
    fy: f64,
}

/// Uncompressed, pixel-interleaved strips: rows are read straight from the file, only the
/// window's bytes of each row.
struct RawStrips {
    file: File,
    offsets: Vec<u64>,
    rows_per_strip: u64,
    little_endian: bool,
}

/// The largest strip or tile the reader decodes, bytes (a window's worth of f32 samples).
pub const MAX_CHUNK_BYTES: usize = MAX_WINDOW_SAMPLES * 4;

/// Checks every entry of the first IFD against the file's length before the decoder sees it:
/// the `tiff` crate (0.9) allocates a tag's values by the count the entry claims, so a forged
/// count in a small file would abort the process on the allocation. Headers that are not TIFF
/// are left for the decoder to reject.
fn check_first_ifd(path: &Path) -> GeoResult<()> {
    use std::io::{Read, Seek, SeekFrom};
    let io = |e| GeoError::io(path, e);
    let mut f = File::open(path).map_err(io)?;
    let len = f.metadata().map_err(io)?.len();
    let mut head = Vec::with_capacity(16);
    (&mut f).take(16).read_to_end(&mut head).map_err(io)?;
    let le = match head.get(..2) {
        Some(b"II") => true,
        Some(b"MM") => false,
        _ => return Ok(()),
    };
    let uint = |b: &[u8]| -> u64 {
        let mut v = 0u64;
        for i in 0..b.len() {
            let byte = if le { b[b.len() - 1 - i] } else { b[i] };
            v = (v << 8) | byte as u64;
        }
        v
    };
    let (big, ifd) = match (head.get(2..4).map(uint), head.len()) {
        (Some(42), 8..) => (false, uint(&head[4..8])),
        (Some(43), 16..) => (true, uint(&head[8..16])),
        _ => return Ok(()),
    };
    let bad = |message: String| GeoError::Tiff { path: path.to_path_buf(), message };
    let (count_len, entry_len) = if big { (8u64, 20u64) } else { (2, 12) };
    if ifd.checked_add(count_len).is_none_or(|end| end > len) {
        return Err(bad(format!("the first IFD offset {ifd} lies beyond the file's {len} bytes")));
    }
    f.seek(SeekFrom::Start(ifd)).map_err(io)?;
    let mut buf = vec![0u8; count_len as usize];
    f.read_exact(&mut buf).map_err(io)?;
    let n = uint(&buf);
    let table = n.checked_mul(entry_len).filter(|&b| b <= len - ifd - count_len);
    let Some(table) = table else {
        return Err(bad(format!("the first IFD claims {n} entries, more than the file's {len} bytes hold")));
    };
    let mut entries = vec![0u8; table as usize];
    f.read_exact(&mut entries).map_err(io)?;
    for e in entries.chunks_exact(entry_len as usize) {
        let (tag, kind) = (uint(&e[0..2]), uint(&e[2..4]));
        let count = if big { uint(&e[4..12]) } else { uint(&e[4..8]) };
        // TIFF 6 / BigTIFF field types: BYTE ASCII SBYTE UNDEFINED 1, SHORT SSHORT 2, LONG SLONG
        // FLOAT IFD 4, RATIONAL SRATIONAL DOUBLE LONG8 SLONG8 IFD8 8; unknown types count 1.
        let size: u64 = match kind {
            3 | 8 => 2,
            4 | 9 | 11 | 13 => 4,
            5 | 10 | 12 | 16 | 17 | 18 => 8,
            _ => 1,
        };
        if count.checked_mul(size).is_none_or(|b| b > len) {
            return Err(bad(format!("tag {tag} claims {count} values of {size} bytes, more than the file's {len} bytes")));
        }
    }
    Ok(())
}

fn tiff_err(path: &Path, e: impl std::fmt::Display) -> GeoError {
    GeoError::Tiff { path: path.to_path_buf(), message: e.to_string() }
}

impl RasterFile {
    /// Opens `path` and reads its header and georeference tags (no pixel data).
    pub fn open(path: &Path) -> GeoResult<Self> {
        check_first_ifd(path)?;
        let f = File::open(path).map_err(|e| GeoError::io(path, e))?;
        // Limits: the chunk, not the image, is what gets decoded: the whole-image default is
        // raised to the largest window, not lifted (a forged strip size must not abort).
        let mut limits = Limits::unlimited();
        limits.decoding_buffer_size = MAX_CHUNK_BYTES;
        limits.intermediate_buffer_size = MAX_CHUNK_BYTES;
        let mut d = Decoder::new(BufReader::new(f)).map_err(|e| tiff_err(path, e))?.with_limits(limits);
        let (width, height) = d.dimensions().map_err(|e| tiff_err(path, e))?;
        let ct = d.colortype().map_err(|e| tiff_err(path, e))?;
        use tiff::ColorType as C;
        let (samples, bits, alpha) = match ct {
            C::Gray(b) => (1, b, false),
            C::GrayA(b) => (2, b, true),
            C::RGB(b) => (3, b, false),
            C::RGBA(b) => (4, b, true),
            other => {
                return Err(GeoError::Unsupported { path: path.into(), message: format!("colour type {other:?} (grey, grey+alpha, RGB or RGBA expected)") })
            }
        };
        let planar = d.find_tag_unsigned::<u16>(Tag::PlanarConfiguration).map_err(|e| tiff_err(path, e))?.unwrap_or(1);
        if planar != 1 && samples > 1 {
            return Err(GeoError::Unsupported {
                path: path.into(),
                message: "planar (band-sequential) layout; rewrite with PLANARCONFIG=CONTIG (gdal_translate -co INTERLEAVE=PIXEL)".into(),
            });
        }
        // One SampleFormat value per sample; the reader needs them all equal.
        let fmts: Vec<u16> = match d.find_tag(Tag::SampleFormat).map_err(|e| tiff_err(path, e))? {
            Some(v) => v.into_u32_vec().map_err(|e| tiff_err(path, e))?.into_iter().map(|x| x as u16).collect(),
            None => vec![1],
        };
        if fmts.windows(2).any(|w| w[0] != w[1]) {
            return Err(GeoError::Unsupported { path: path.into(), message: format!("mixed sample formats {fmts:?}") });
        }
        let fmt = fmts.first().copied().unwrap_or(1);
        let sample_type = match (fmt, bits) {
            (1, 8) => SampleType::U8,
            (1, 16) => SampleType::U16,
            (1, 32) => SampleType::U32,
            (2, 8) => SampleType::I8,
            (2, 16) => SampleType::I16,
            (2, 32) => SampleType::I32,
            (3, 32) => SampleType::F32,
            (3, 64) => SampleType::F64,
            _ => return Err(GeoError::Unsupported { path: path.into(), message: format!("sample format {fmt} with {bits} bits") }),
        };
        let (transform, projected_epsg, geographic_epsg, file_pixel) = read_georef(&mut d, path)?;
        let zone = projected_epsg.and_then(|c| UtmZone::from_epsg(c).ok());
        let nodata = match d.find_tag(Tag::GdalNodata).map_err(|e| tiff_err(path, e))? {
            Some(v) => {
                let s = v.into_string().map_err(|e| tiff_err(path, e))?;
                let s = s.trim_matches(|c: char| c == '\0' || c.is_whitespace());
                match s.to_ascii_lowercase().as_str() {
                    "nan" | "-nan" => Some(f64::NAN),
                    t => Some(t.parse::<f64>().map_err(|_| GeoError::bad(path.display(), "GDAL_NODATA", "a number", format!("{s:?}")))?),
                }
            }
            None => None,
        };
        let chunk_type = d.get_chunk_type();
        let chunk = d.chunk_dimensions();
        let compression = d.find_tag_unsigned::<u16>(Tag::Compression).map_err(|e| tiff_err(path, e))?.unwrap_or(1);
        let predictor = d.find_tag_unsigned::<u16>(Tag::Predictor).map_err(|e| tiff_err(path, e))?.unwrap_or(1);
        let raw = if compression == 1 && predictor == 1 && chunk_type == ChunkType::Strip {
            let offsets = d.get_tag_u64_vec(Tag::StripOffsets).map_err(|e| tiff_err(path, e))?;
            let mut file = File::open(path).map_err(|e| GeoError::io(path, e))?;
            let mut magic = [0u8; 2];
            std::io::Read::read_exact(&mut file, &mut magic).map_err(|e| GeoError::io(path, e))?;
            Some(RawStrips { file, offsets, rows_per_strip: chunk.1.max(1) as u64, little_endian: &magic == b"II" })
        } else {
            None
        };
        // Non-square pixels: the header describes the square grid at the finer size, covering
        // the file's extent (rounded to whole grid pixels).
        let stretch = match (file_pixel, transform) {
            (Some((sx, sy)), Some(t)) => Some(Stretch { file_width: width, file_height: height, fx: sx / t.res, fy: sy / t.res }),
            _ => None,
        };
        let (width, height) = match stretch {
            Some(st) => ((width as f64 * st.fx).round().max(1.0) as u32, (height as f64 * st.fy).round().max(1.0) as u32),
            None => (width, height),
        };
        let info =
            RasterInfo { path: path.to_path_buf(), width, height, samples, sample_type, bits, alpha, transform, zone, projected_epsg, geographic_epsg, nodata };
        Ok(Self { info, stretch, decoder: d, chunk, chunk_type, raw, chunks_decoded: 0 })
    }

    /// The header.
    pub fn info(&self) -> &RasterInfo {
        &self.info
    }

    /// Strips or tiles decoded through the chunk API since the file was opened (uncompressed
    /// strip files read rows directly and count none): a window's cost, independent of the
    /// file's size.
    pub fn chunks_decoded(&self) -> u64 {
        self.chunks_decoded
    }

    /// Reads the window of `width × height` pixels whose top-left pixel is (col, row); parts
    /// outside the raster come back as NaN. Only intersecting strips/tiles are decoded. For a
    /// file of non-square pixels, (col, row) and the sizes are on the square grid of `info()`,
    /// resampled from the file: bilinear where all four file pixels hold data, the nearest one
    /// elsewhere (no-data and edges stay no-data, not blends with it), the alpha plane nearest.
    pub fn read_window(&mut self, col: i64, row: i64, width: usize, height: usize) -> GeoResult<Window> {
        let Some(st) = self.stretch else {
            let (w, h) = (self.info.width, self.info.height);
            return self.read_file_window((w, h), col, row, width, height);
        };
        let s = self.info.samples;
        let n = self.window_samples(width, height)?;
        // Grid pixel centre x + 0.5 lies at file position (x + 0.5)/fx − 0.5 (pixel centres).
        let to_file = |x: f64, f: f64| (x + 0.5) / f - 0.5;
        let fc0 = to_file(col as f64, st.fx).floor() as i64;
        let fc1 = to_file((col + width as i64 - 1) as f64, st.fx).floor() as i64 + 1;
        let fr0 = to_file(row as f64, st.fy).floor() as i64;
        let fr1 = to_file((row + height as i64 - 1) as f64, st.fy).floor() as i64 + 1;
        let (fw, fh) = ((fc1 - fc0 + 1) as usize, (fr1 - fr0 + 1) as usize);
        let src = self.read_file_window((st.file_width, st.file_height), fc0, fr0, fw, fh)?;
        let nodata = self.info.nodata.filter(|v| !v.is_nan()).map(|v| v as f32);
        let holds = |v: f32| !v.is_nan() && Some(v) != nodata;
        let mut data = vec![f32::NAN; n];
        for y in 0..height {
            let v = to_file((row + y as i64) as f64, st.fy) - fr0 as f64;
            let (j, ty) = (v.floor(), v - v.floor());
            let j = j as usize;
            for x in 0..width {
                let u = to_file((col + x as i64) as f64, st.fx) - fc0 as f64;
                let (i, tx) = (u.floor(), u - u.floor());
                let i = i as usize;
                let (ni, nj) = (if tx < 0.5 { i } else { i + 1 }, if ty < 0.5 { j } else { j + 1 });
                for k in 0..s {
                    let plane = &src.data[k * fw * fh..(k + 1) * fw * fh];
                    let at = |c: usize, r: usize| plane[r * fw + c];
                    let q = [at(i, j), at(i + 1, j), at(i, j + 1), at(i + 1, j + 1)];
                    let alpha_plane = self.info.alpha && k == s - 1;
                    data[k * width * height + y * width + x] = if !alpha_plane && q.iter().all(|&v| holds(v)) {
                        let (tx, ty) = (tx as f32, ty as f32);
                        (q[0] * (1.0 - tx) + q[1] * tx) * (1.0 - ty) + (q[2] * (1.0 - tx) + q[3] * tx) * ty
                    } else {
                        at(ni, nj)
                    };
                }
            }
        }
        Ok(Window { col, row, width, height, channels: s, data })
    }

    /// Samples of a `width × height` window of every band, or the error when it exceeds
    /// [`MAX_WINDOW_SAMPLES`].
    fn window_samples(&self, width: usize, height: usize) -> GeoResult<usize> {
        let s = self.info.samples;
        s.checked_mul(width).and_then(|v| v.checked_mul(height)).filter(|&n| n <= MAX_WINDOW_SAMPLES).ok_or_else(|| {
            GeoError::bad(
                self.info.path.display(),
                "window",
                format!("at most {MAX_WINDOW_SAMPLES} samples (check the region's resolution and tie-point keys)"),
                format!("{width}×{height} px × {s} bands"),
            )
        })
    }

    /// [`Self::read_window`] in the file's own pixels (`size`: the file's width and height).
    fn read_file_window(&mut self, size: (u32, u32), col: i64, row: i64, width: usize, height: usize) -> GeoResult<Window> {
        let s = self.info.samples;
        let n = self.window_samples(width, height)?;
        let mut data = vec![f32::NAN; n];
        let (iw, ih) = (size.0 as i64, size.1 as i64);
        let c0 = col.max(0);
        let r0 = row.max(0);
        let c1 = (col + width as i64).min(iw);
        let r1 = (row + height as i64).min(ih);
        if c0 < c1 && r0 < r1 {
            let (cw, ch) = (self.chunk.0.max(1) as i64, self.chunk.1.max(1) as i64);
            let path = self.info.path.clone();
            if let Some(raw) = &mut self.raw {
                read_raw_rows(raw, &self.info, size.0, &mut data, (col, row, width, height), (c0, r0, c1, r1))?;
                return Ok(Window { col, row, width, height, channels: s, data });
            }
            match self.chunk_type {
                ChunkType::Strip => {
                    for strip in (r0 / ch)..=((r1 - 1) / ch) {
                        let buf = self.decoder.read_chunk(strip as u32).map_err(|e| tiff_err(&path, e))?;
                        self.chunks_decoded += 1;
                        let vals = to_f32(buf);
                        let sr0 = strip * ch;
                        let rows = vals.len() as i64 / (iw * s as i64).max(1);
                        for r in r0.max(sr0)..r1.min(sr0 + rows) {
                            for c in c0..c1 {
                                let src = (((r - sr0) * iw + c) as usize) * s;
                                let dst = ((r - row) as usize) * width + (c - col) as usize;
                                for k in 0..s {
                                    data[k * width * height + dst] = vals[src + k];
                                }
                            }
                        }
                    }
                }
                ChunkType::Tile => {
                    let across = (iw + cw - 1) / cw;
                    for ty in (r0 / ch)..=((r1 - 1) / ch) {
                        for tx in (c0 / cw)..=((c1 - 1) / cw) {
                            let idx = (ty * across + tx) as u32;
                            let buf = self.decoder.read_chunk(idx).map_err(|e| tiff_err(&path, e))?;
                            self.chunks_decoded += 1;
                            let vals = to_f32(buf);
                            // read_chunk returns the tile cropped to the image (data dimensions).
                            let dw = cw.min(iw - tx * cw);
                            let (tc0, tr0) = (tx * cw, ty * ch);
                            let dh = ch.min(ih - tr0);
                            for r in r0.max(tr0)..r1.min(tr0 + dh) {
                                for c in c0.max(tc0)..c1.min(tc0 + dw) {
                                    let src = (((r - tr0) * dw + (c - tc0)) as usize) * s;
                                    let dst = ((r - row) as usize) * width + (c - col) as usize;
                                    for k in 0..s {
                                        data[k * width * height + dst] = vals[src + k];
                                    }
                                }
                            }
                        }
                    }
                }
            }
        }
        Ok(Window { col, row, width, height, channels: s, data })
    }
}

/// Reads rows r0..r1, columns c0..c1 of an uncompressed strip file into the planar window.
fn read_raw_rows(
    raw: &mut RawStrips,
    info: &RasterInfo,
    file_width: u32,
    data: &mut [f32],
    win: (i64, i64, usize, usize),
    clip: (i64, i64, i64, i64),
) -> GeoResult<()> {
    use std::io::{Read, Seek, SeekFrom};
    let (col, row, width, height) = win;
    let (c0, r0, c1, r1) = clip;
    let s = info.samples;
    let bps = (info.bits / 8) as usize;
    let px = s * bps;
    let row_bytes = file_width as u64 * px as u64;
    let n = (c1 - c0) as usize;
    let mut buf = vec![0u8; n * px];
    for r in r0..r1 {
        let strip = (r as u64 / raw.rows_per_strip) as usize;
        let base =
            *raw.offsets.get(strip).ok_or_else(|| GeoError::Tiff { path: info.path.clone(), message: format!("strip {strip} missing from StripOffsets") })?;
        let off = base + (r as u64 % raw.rows_per_strip) * row_bytes + c0 as u64 * px as u64;
        raw.file.seek(SeekFrom::Start(off)).map_err(|e| GeoError::io(&info.path, e))?;
        raw.file.read_exact(&mut buf).map_err(|e| GeoError::io(&info.path, e))?;
        for i in 0..n {
            let dst = ((r - row) as usize) * width + (c0 - col) as usize + i;
            for k in 0..s {
                let b = &buf[(i * s + k) * bps..(i * s + k + 1) * bps];
                data[k * width * height + dst] = decode_sample(b, info.sample_type, raw.little_endian);
            }
        }
    }
    Ok(())
}

fn decode_sample(b: &[u8], t: SampleType, le: bool) -> f32 {
    macro_rules! num {
        ($ty:ty, $n:expr) => {{
            let mut a = [0u8; $n];
            a.copy_from_slice(&b[..$n]);
            if le {
                <$ty>::from_le_bytes(a)
            } else {
                <$ty>::from_be_bytes(a)
            }
        }};
    }
    match t {
        SampleType::U8 => b[0] as f32,
        SampleType::I8 => b[0] as i8 as f32,
        SampleType::U16 => num!(u16, 2) as f32,
        SampleType::I16 => num!(i16, 2) as f32,
        SampleType::U32 => num!(u32, 4) as f32,
        SampleType::I32 => num!(i32, 4) as f32,
        SampleType::F32 => num!(f32, 4),
        SampleType::F64 => num!(f64, 8) as f32,
    }
}

fn to_f32(b: DecodingResult) -> Vec<f32> {
    match b {
        DecodingResult::U8(v) => v.into_iter().map(|x| x as f32).collect(),
        DecodingResult::U16(v) => v.into_iter().map(|x| x as f32).collect(),
        DecodingResult::U32(v) => v.into_iter().map(|x| x as f32).collect(),
        DecodingResult::U64(v) => v.into_iter().map(|x| x as f32).collect(),
        DecodingResult::I8(v) => v.into_iter().map(|x| x as f32).collect(),
        DecodingResult::I16(v) => v.into_iter().map(|x| x as f32).collect(),
        DecodingResult::I32(v) => v.into_iter().map(|x| x as f32).collect(),
        DecodingResult::I64(v) => v.into_iter().map(|x| x as f32).collect(),
        DecodingResult::F32(v) => v,
        DecodingResult::F64(v) => v.into_iter().map(|x| x as f32).collect(),
    }
}

/// The file name `PATH` would get with `suffix` before its extension: the output of the
/// `gdalwarp` command an error suggests.
pub(crate) fn fixed_name(path: &Path, suffix: &str) -> String {
    let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "map".into());
    path.with_file_name(format!("{stem}_{suffix}.tif")).display().to_string()
}

/// The `gdalwarp` command that resamples `path` to square `res × res` pixels (bilinear, the
/// same CRS): the fix for non-square pixels.
pub fn gdalwarp_square(path: &Path, res: f64) -> String {
    format!("gdalwarp -tr {res} {res} -r bilinear {} {}", path.display(), fixed_name(path, "square"))
}

/// Relative difference of the two pixel sizes up to which pixels count as square (their
/// geometric mean is the pixel size): tags written through decimal text or a reprojection carry
/// differences of 1e-8..1e-7, and 1e-6 moves the far corner of a 10 000-pixel map by 0.005 px.
/// Real anisotropy (0.5 × 0.6 m) is far above it.
pub const SQUARE_TOLERANCE: f64 = 1e-6;
/// Largest ratio of a file's two pixel sizes that [`RasterFile`] resamples to square pixels
/// (ours): real anisotropic products (scanned maps, some DSMs: 0.5 × 0.6 m, 1 × 2 m) stay far
/// below it; beyond it the tags are more likely wrong than the grid, and the resampled raster
/// would grow by that factor.
pub const MAX_PIXEL_ASPECT: f64 = 4.0;
/// Largest rotation/shear term of a ModelTransformation, relative to the pixel size, still read
/// as north-up (f64 noise of written matrices).
const NORTH_UP_TOLERANCE: f64 = 1e-12;

/// The pixel size of pixels square within [`SQUARE_TOLERANCE`]: exactly `sx` when equal.
fn square_size(sx: f64, sy: f64) -> f64 {
    if sx == sy {
        sx
    } else {
        (sx * sy).sqrt()
    }
}

/// The georeference, the projected EPSG code and the geographic EPSG code (degrees) of a
/// GeoTIFF, and the file's pixel size (x, y) where its pixels are not square. The georeference
/// of non-square pixels is that of the square grid at the finer size ([`RasterFile`] resamples
/// to it); rotated georeferences and an aspect beyond [`MAX_PIXEL_ASPECT`] are refused with the
/// `gdalwarp` command that makes the file north-up with square pixels.
#[allow(clippy::type_complexity)]
fn read_georef(d: &mut Decoder<BufReader<File>>, path: &Path) -> GeoResult<(Option<GeoTransform>, Option<u32>, Option<u32>, Option<(f64, f64)>)> {
    let f64s = |d: &mut Decoder<BufReader<File>>, tag: Tag| -> GeoResult<Option<Vec<f64>>> {
        match d.find_tag(tag).map_err(|e| tiff_err(path, e))? {
            Some(v) => Ok(Some(v.into_f64_vec().map_err(|e| tiff_err(path, e))?)),
            None => Ok(None),
        }
    };
    let scale = f64s(d, Tag::ModelPixelScaleTag)?;
    let tie = f64s(d, Tag::ModelTiepointTag)?;
    let mtx = f64s(d, Tag::ModelTransformationTag)?;
    let keys: Option<Vec<u16>> = match d.find_tag(Tag::GeoKeyDirectoryTag).map_err(|e| tiff_err(path, e))? {
        // into_u32_vec accepts both a SHORT list and a widened single value.
        Some(v) => Some(v.into_u32_vec().map_err(|e| tiff_err(path, e))?.into_iter().map(|x| x as u16).collect()),
        None => None,
    };
    let mut raster_type = 1u16;
    let mut epsg: Option<u32> = None;
    let mut model_type: Option<u16> = None;
    let mut geographic: Option<u32> = None;
    if let Some(k) = &keys {
        // Header: version, revision, minor, count; then (id, location, count, value) quads.
        let n = k.get(3).copied().unwrap_or(0) as usize;
        for i in 0..n {
            let q = &k.get(4 + 4 * i..8 + 4 * i);
            let Some(q) = q else { break };
            if q[1] != 0 {
                continue; // value stored in another tag: none of the keys we need
            }
            match q[0] {
                GEOKEY_RASTER_TYPE => raster_type = q[3],
                GEOKEY_PROJECTED_CRS => epsg = Some(q[3] as u32),
                GEOKEY_MODEL_TYPE => model_type = Some(q[3]),
                GEOKEY_GEOGRAPHIC_CRS => geographic = Some(q[3] as u32),
                _ => {}
            }
        }
    }
    let geographic_epsg =
        (model_type == Some(MODEL_TYPE_GEOGRAPHIC) || (epsg.is_none() && geographic.is_some())).then(|| geographic.unwrap_or(EPSG_WGS84_GEOGRAPHIC));
    let epsg = if geographic_epsg.is_some() { None } else { epsg };
    // PixelIsPoint ties refer to pixel centres: shift by half a pixel to the corner convention.
    let half = if raster_type == RASTER_PIXEL_IS_POINT { 0.5 } else { 0.0 };
    let not_square = |sx: f64, sy: f64| {
        GeoError::Unsupported {
        path: path.into(),
        message: format!(
            "pixels of {sx} × {sy}: an aspect of {:.2}, beyond the {MAX_PIXEL_ASPECT} the reader resamples (a mis-tagged file?); resample it to square pixels with `{}`",
            sx.max(sy) / sx.min(sy),
            gdalwarp_square(path, sx.min(sy))
        ),
    }
    };
    // Square within the tolerance: one size. Otherwise the finer size, and the file's two.
    let grid = |sx: f64, sy: f64| -> GeoResult<(f64, Option<(f64, f64)>)> {
        if (sx - sy).abs() <= SQUARE_TOLERANCE * sx.max(sy) {
            Ok((square_size(sx, sy), None))
        } else if sx.max(sy) > MAX_PIXEL_ASPECT * sx.min(sy) {
            Err(not_square(sx, sy))
        } else {
            Ok((sx.min(sy), Some((sx, sy))))
        }
    };
    let mut file_pixel = None;
    let transform = match (scale, tie, mtx) {
        (Some(s), Some(t), _) if s.len() >= 2 && t.len() >= 6 => {
            let (sx, sy) = (s[0], s[1]);
            if !(sx > 0.0 && sy > 0.0 && sx.is_finite() && sy.is_finite()) {
                return Err(GeoError::Unsupported { path: path.into(), message: format!("pixel scale ({sx}, {sy}): positive pixel sizes expected") });
            }
            let (res, fp) = grid(sx, sy)?;
            file_pixel = fp;
            let (i, j, x, y) = (t[0] - half, t[1] - half, t[3], t[4]);
            Some(GeoTransform { x0: x - i * sx, y0: y + j * sy, res })
        }
        (_, _, Some(m)) if m.len() >= 16 => {
            let size = m[0].abs().max(m[5].abs());
            if m[1].abs() > NORTH_UP_TOLERANCE * size || m[4].abs() > NORTH_UP_TOLERANCE * size || !(m[0] > 0.0 && m[5] < 0.0) {
                return Err(GeoError::Unsupported {
                    path: path.into(),
                    message: format!(
                        "ModelTransformation [{}, {}; {}, {}] is rotated, sheared or flipped; the map grid needs north-up pixels: warp it north-up with `gdalwarp -r bilinear {} {}`",
                        m[0],
                        m[1],
                        m[4],
                        m[5],
                        path.display(),
                        fixed_name(path, "northup")
                    ),
                });
            }
            let (res, fp) = grid(m[0], -m[5])?;
            file_pixel = fp;
            Some(GeoTransform { x0: m[3] - half * m[0], y0: m[7] - half * m[5], res })
        }
        _ => None,
    };
    Ok((transform, epsg, geographic_epsg, file_pixel))
}

/// A window of the ortho-photo: colour planes scaled to 0..255 (16-bit maps divided by 257) and
/// a validity plane (1 inside the map where alpha ≠ 0 and the pixel is not GDAL_NODATA in every
/// band, 0 elsewhere).
#[derive(Clone, Debug, PartialEq)]
pub struct OrthoWindow {
    /// Column of the window's top-left pixel in the map (may be negative).
    pub col: i64,
    /// Row of the window's top-left pixel in the map.
    pub row: i64,
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Colour planes: 1 (grey) or 3 (RGB).
    pub channels: usize,
    /// Planar colour data, `channels × height × width`, 0..255.
    pub data: Vec<f32>,
    /// Validity, `height × width`, 0 or 1.
    pub valid: Vec<f32>,
}

impl OrthoWindow {
    /// A whole map from 8-bit pixels already in memory: `channels` = 1 (grey) or 3 (RGB)
    /// interleaved, or 4 (RGBA: alpha 0 marks no-data), row-major, `width × height` pixels. The
    /// window's corner is the map's (col = row = 0).
    pub fn from_u8(width: usize, height: usize, channels: usize, pixels: &[u8]) -> GeoResult<Self> {
        if !matches!(channels, 1 | 3 | 4) {
            return Err(GeoError::bad("ortho pixels", "channels", "1 (grey), 3 (RGB) or 4 (RGBA)", channels));
        }
        let n = width.checked_mul(height).filter(|&n| n > 0 && n <= MAX_WINDOW_SAMPLES);
        let Some(n) = n else {
            return Err(GeoError::bad("ortho pixels", "size", format!("1 to {MAX_WINDOW_SAMPLES} pixels"), format!("{width}×{height}")));
        };
        if pixels.len() != n * channels {
            return Err(GeoError::bad("ortho pixels", "pixels", format!("{} bytes ({width}×{height}×{channels})", n * channels), pixels.len()));
        }
        let colour = if channels == 4 { 3 } else { channels };
        let mut data = vec![0.0f32; colour * n];
        let mut valid = vec![0.0f32; n];
        for i in 0..n {
            let px = &pixels[i * channels..(i + 1) * channels];
            if channels == 4 && px[3] == 0 {
                continue;
            }
            valid[i] = 1.0;
            for k in 0..colour {
                data[k * n + i] = px[k] as f32;
            }
        }
        Ok(Self { col: 0, row: 0, width, height, channels: colour, data, valid })
    }

    /// The window (col, row, width, height) of this one, in the same pixel frame as `self.col`
    /// and `self.row`; pixels outside this window come back invalid (0, valid 0), as
    /// [`read_ortho_window`] gives pixels outside the file.
    pub fn crop(&self, col: i64, row: i64, width: usize, height: usize) -> GeoResult<Self> {
        let n = width.checked_mul(height).filter(|&n| n.saturating_mul(self.channels) <= MAX_WINDOW_SAMPLES);
        let Some(n) = n else {
            return Err(GeoError::bad("in-memory ortho", "window", format!("at most {MAX_WINDOW_SAMPLES} samples"), format!("{width}×{height} px")));
        };
        let (sn, sw) = (self.width * self.height, self.width as i64);
        let mut data = vec![0.0f32; self.channels * n];
        let mut valid = vec![0.0f32; n];
        for r in 0..height {
            let sr = row + r as i64 - self.row;
            if sr < 0 || sr >= self.height as i64 {
                continue;
            }
            for c in 0..width {
                let sc = col + c as i64 - self.col;
                if sc < 0 || sc >= sw {
                    continue;
                }
                let (i, j) = (r * width + c, sr as usize * self.width + sc as usize);
                valid[i] = self.valid[j];
                for k in 0..self.channels {
                    data[k * n + i] = self.data[k * sn + j];
                }
            }
        }
        Ok(Self { col, row, width, height, channels: self.channels, data, valid })
    }

    /// Packs the window as RGBA8 words (R | G<<8 | B<<16 | A<<24, grey replicated to R, G, B;
    /// alpha 255 for valid pixels, 0 otherwise) for the GPU warp kernel.
    pub fn to_rgba8(&self) -> Vec<u32> {
        let n = self.width * self.height;
        (0..n)
            .map(|i| {
                let ch = |k: usize| self.data[k.min(self.channels - 1) * n + i].round().clamp(0.0, 255.0) as u32;
                let a = if self.valid[i] > 0.5 { 255 } else { 0 };
                ch(0) | ch(1) << 8 | ch(2) << 16 | a << 24
            })
            .collect()
    }
}

/// Reads an ortho window from an open raster (see [`OrthoWindow`]).
pub fn read_ortho_window(f: &mut RasterFile, col: i64, row: i64, width: usize, height: usize) -> GeoResult<OrthoWindow> {
    let info = f.info().clone();
    let w = f.read_window(col, row, width, height)?;
    let n = width * height;
    let colour = if info.alpha { info.samples - 1 } else { info.samples };
    let scale = match info.sample_type {
        SampleType::U8 => 1.0,
        SampleType::U16 => 255.0 / 65535.0,
        other => {
            return Err(GeoError::Unsupported { path: info.path.clone(), message: format!("ortho sample type {other:?} (8- or 16-bit unsigned expected)") })
        }
    };
    let mut data = vec![0.0f32; colour * n];
    let mut valid = vec![0.0f32; n];
    for i in 0..n {
        let inside = !w.data[i].is_nan();
        let alpha_ok = !info.alpha || w.data[(info.samples - 1) * n + i] > 0.0;
        let nodata = match info.nodata {
            Some(nd) if !nd.is_nan() => (0..colour).all(|k| w.data[k * n + i] as f64 == nd),
            _ => false,
        };
        if inside && alpha_ok && !nodata {
            valid[i] = 1.0;
            for k in 0..colour {
                data[k * n + i] = w.data[k * n + i] * scale;
            }
        }
    }
    Ok(OrthoWindow { col, row, width, height, channels: colour, data, valid })
}

/// A window of the DSM: heights in metres (f32), NaN where there is no data (GDAL_NODATA, NaN,
/// outside the file), with its own georeference.
#[derive(Clone, Debug, PartialEq)]
pub struct Dsm {
    /// Georeference of this window (top-left corner of its top-left pixel).
    pub transform: GeoTransform,
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Heights, row-major, metres; NaN = no data.
    pub data: Vec<f32>,
}

impl Dsm {
    /// A DSM from heights already in memory (row-major, NaN = no data).
    pub fn new(transform: GeoTransform, width: usize, height: usize, data: Vec<f32>) -> GeoResult<Self> {
        if data.len() != width * height {
            return Err(GeoError::bad("Dsm", "data", format!("{} values ({width}×{height})", width * height), data.len()));
        }
        Ok(Self { transform, width, height, data })
    }

    /// Reads the window (col, row, width, height) of the DSM file; the georeference of the whole
    /// file is `file_transform`. GDAL_NODATA values and NaN become no-data.
    pub fn read(f: &mut RasterFile, file_transform: GeoTransform, col: i64, row: i64, width: usize, height: usize) -> GeoResult<Self> {
        let info = f.info().clone();
        let mut w = f.read_window(col, row, width, height)?;
        w.data.truncate(width * height); // band 1
        if let Some(nd) = info.nodata {
            if !nd.is_nan() {
                let nd32 = nd as f32;
                for v in &mut w.data {
                    if *v == nd32 {
                        *v = f32::NAN;
                    }
                }
            }
        }
        Ok(Self { transform: file_transform.window(col, row), width, height, data: w.data })
    }

    /// The window (col, row, width, height) of this DSM, in its own pixels; cells outside it
    /// are no-data (NaN), as [`Dsm::read`] gives cells outside the file.
    pub fn crop(&self, col: i64, row: i64, width: usize, height: usize) -> GeoResult<Self> {
        let n = width.checked_mul(height).filter(|&n| n <= MAX_WINDOW_SAMPLES);
        let Some(n) = n else {
            return Err(GeoError::bad("in-memory DSM", "window", format!("at most {MAX_WINDOW_SAMPLES} samples"), format!("{width}×{height} px")));
        };
        let mut data = vec![f32::NAN; n];
        for r in 0..height {
            for c in 0..width {
                if let Some(h) = self.at(col + c as i64, row + r as i64) {
                    data[r * width + c] = h;
                }
            }
        }
        Ok(Self { transform: self.transform.window(col, row), width, height, data })
    }

    /// Height at the centre of pixel (c, r) of this window, `None` outside or no-data.
    pub fn at(&self, c: i64, r: i64) -> Option<f32> {
        if c < 0 || r < 0 || c >= self.width as i64 || r >= self.height as i64 {
            return None;
        }
        let v = self.data[r as usize * self.width + c as usize];
        (!v.is_nan()).then_some(v)
    }

    /// Bilinear height at UTM (E, N), metres, between pixel centres; `None` if any of the four
    /// neighbours is no-data or outside the window (no extrapolation across holes).
    pub fn height_at_utm(&self, e: f64, n: f64) -> Option<f64> {
        let (x, y) = self.transform.utm_to_pixel(e, n);
        let (u, v) = (x - 0.5, y - 0.5);
        if !(u.is_finite() && v.is_finite()) {
            return None;
        }
        let (c, r) = (u.floor() as i64, v.floor() as i64);
        let (fu, fv) = (u - c as f64, v - r as f64);
        // On the last row/column centre exactly, the far neighbour carries zero weight.
        let get = |dc: i64, dr: i64, w: f64| -> Option<f64> {
            if w == 0.0 {
                return Some(0.0);
            }
            self.at(c + dc, r + dr).map(|h| h as f64 * w)
        };
        Some(get(0, 0, (1.0 - fu) * (1.0 - fv))? + get(1, 0, fu * (1.0 - fv))? + get(0, 1, (1.0 - fu) * fv)? + get(1, 1, fu * fv)?)
    }

    /// Minimum and maximum valid height, metres (`None` when all no-data).
    pub fn range(&self) -> Option<(f64, f64)> {
        let mut it = self.data.iter().filter(|v| !v.is_nan());
        let first = *it.next()? as f64;
        Some(it.fold((first, first), |(lo, hi), &v| (lo.min(v as f64), hi.max(v as f64))))
    }
}

/// Pixel data for [`write_geotiff`].
pub enum RasterData<'a> {
    /// 8-bit grey.
    Gray8(&'a [u8]),
    /// 8-bit RGB, interleaved.
    Rgb8(&'a [u8]),
    /// 8-bit RGBA, interleaved.
    Rgba8(&'a [u8]),
    /// 32-bit float, one band.
    F32(&'a [f32]),
}

/// The CRS a written GeoTIFF declares in its GeoKeys.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TiffCrs {
    /// A projected CRS (GTModelType 1, ProjectedCSTypeGeoKey = the EPSG code, linear unit metre).
    Projected(u16),
    /// A geographic CRS (GTModelType 2, GeographicTypeGeoKey = the EPSG code, degrees).
    Geographic(u16),
}

/// The georeference tags [`write_geotiff_tagged`] writes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GeoTags {
    /// Grid x of the top-left corner of the top-left pixel (the CRS's units).
    pub x0: f64,
    /// Grid y of that corner.
    pub y0: f64,
    /// Pixel width, the CRS's units (ModelPixelScale x).
    pub sx: f64,
    /// Pixel height, the CRS's units (ModelPixelScale y).
    pub sy: f64,
    /// The CRS.
    pub crs: TiffCrs,
    /// A full ModelTransformation (row-major 4×4) written instead of ModelPixelScale +
    /// ModelTiepoint (rotated or sheared grids); `x0 .. sy` are then unused.
    pub matrix: Option<[f64; 16]>,
}

/// GeoKey of the projected linear unit.
const GEOKEY_PROJ_LINEAR_UNITS: u16 = 3076;
/// GeoKey of the geographic angular unit.
const GEOKEY_GEOG_ANGULAR_UNITS: u16 = 2054;
/// EPSG unit code of the metre.
const EPSG_UNIT_METRE: u16 = 9001;
/// EPSG unit code of the degree.
const EPSG_UNIT_DEGREE: u16 = 9102;

/// Writes a strip-organised GeoTIFF with ModelPixelScale, ModelTiepoint (PixelIsArea, tie at
/// the top-left corner), GeoKeys naming the UTM zone's EPSG code, and GDAL_NODATA if given.
/// Strips of `rows_per_strip` rows keep window reads cheap.
pub fn write_geotiff(
    path: &Path,
    width: u32,
    height: u32,
    data: RasterData<'_>,
    t: &GeoTransform,
    zone: UtmZone,
    nodata: Option<f64>,
    rows_per_strip: u32,
) -> GeoResult<()> {
    let tags = GeoTags { x0: t.x0, y0: t.y0, sx: t.res, sy: t.res, crs: TiffCrs::Projected(zone.epsg() as u16), matrix: None };
    write_geotiff_tagged(path, width, height, data, &tags, nodata, rows_per_strip)
}

/// The GeoKeyDirectory every writer here puts in a file of `crs`: v1.1.0, GTModelType
/// (projected 1 / geographic 2), GTRasterType = PixelIsArea (1), the CRS key and its unit key
/// (metre / degree).
pub(crate) fn geokey_directory(crs: TiffCrs) -> [u16; 20] {
    let (model, crs_key, code, unit_key, unit) = match crs {
        TiffCrs::Projected(c) => (1, GEOKEY_PROJECTED_CRS, c, GEOKEY_PROJ_LINEAR_UNITS, EPSG_UNIT_METRE),
        TiffCrs::Geographic(c) => (MODEL_TYPE_GEOGRAPHIC, GEOKEY_GEOGRAPHIC_CRS, c, GEOKEY_GEOG_ANGULAR_UNITS, EPSG_UNIT_DEGREE),
    };
    [1, 1, 0, 4, GEOKEY_MODEL_TYPE, 0, 1, model, GEOKEY_RASTER_TYPE, 0, 1, 1, crs_key, 0, 1, code, unit_key, 0, 1, unit]
}

/// Writes a strip-organised GeoTIFF in any CRS: the georeference of `tags` (PixelIsArea),
/// GeoKeys naming its EPSG code, and GDAL_NODATA if given.
pub fn write_geotiff_tagged(
    path: &Path,
    width: u32,
    height: u32,
    data: RasterData<'_>,
    tags: &GeoTags,
    nodata: Option<f64>,
    rows_per_strip: u32,
) -> GeoResult<()> {
    use tiff::encoder::{colortype, TiffEncoder};
    let f = File::create(path).map_err(|e| GeoError::io(path, e))?;
    let mut enc = TiffEncoder::new(BufWriter::new(f)).map_err(|e| tiff_err(path, e))?;
    let scale = [tags.sx, tags.sy, 0.0];
    let tie = [0.0, 0.0, 0.0, tags.x0, tags.y0, 0.0];
    let keys = geokey_directory(tags.crs);
    let nd = nodata.map(|v| if v.is_nan() { "nan".to_string() } else { format!("{v}") });
    macro_rules! write {
        ($ct:ty, $buf:expr) => {{
            let mut img = enc.new_image::<$ct>(width, height).map_err(|e| tiff_err(path, e))?;
            img.rows_per_strip(rows_per_strip.max(1)).map_err(|e| tiff_err(path, e))?;
            let d = img.encoder();
            match &tags.matrix {
                Some(m) => d.write_tag(Tag::ModelTransformationTag, &m[..]).map_err(|e| tiff_err(path, e))?,
                None => {
                    d.write_tag(Tag::ModelPixelScaleTag, &scale[..]).map_err(|e| tiff_err(path, e))?;
                    d.write_tag(Tag::ModelTiepointTag, &tie[..]).map_err(|e| tiff_err(path, e))?;
                }
            }
            d.write_tag(Tag::GeoKeyDirectoryTag, &keys[..]).map_err(|e| tiff_err(path, e))?;
            if let Some(s) = &nd {
                d.write_tag(Tag::GdalNodata, s.as_str()).map_err(|e| tiff_err(path, e))?;
            }
            img.write_data($buf).map_err(|e| tiff_err(path, e))?;
        }};
    }
    let n = width as usize * height as usize;
    let check = |len: usize, per: usize| -> GeoResult<()> {
        if len != n * per {
            return Err(GeoError::bad(path.display(), "data", format!("{} samples", n * per), len));
        }
        Ok(())
    };
    match data {
        RasterData::Gray8(b) => {
            check(b.len(), 1)?;
            write!(colortype::Gray8, b)
        }
        RasterData::Rgb8(b) => {
            check(b.len(), 3)?;
            write!(colortype::RGB8, b)
        }
        RasterData::Rgba8(b) => {
            check(b.len(), 4)?;
            write!(colortype::RGBA8, b)
        }
        RasterData::F32(b) => {
            check(b.len(), 1)?;
            write!(colortype::Gray32Float, b)
        }
    }
    Ok(())
}

/// A DSM seen through the ortho-photo's pixel frame: the elevation lookup of the pose stage
/// (map pixel → height → world point).
#[derive(Clone, Debug, PartialEq)]
pub struct MapDsm {
    /// Georeference of the ortho-photo (map pixels).
    pub map: GeoTransform,
    /// The DSM (any window of it, with its own georeference).
    pub dsm: Dsm,
}

impl MapDsm {
    /// Bilinear height (metres) at the continuous map pixel (x, y); `None` outside the DSM window
    /// or where any of the four neighbouring DSM cells is no-data.
    pub fn height_at_map_pixel(&self, x: f64, y: f64) -> Option<f64> {
        let (e, n) = self.map.pixel_to_utm(x, y);
        self.dsm.height_at_utm(e, n)
    }

    /// World point `[E, N, height]` (metres) at the continuous map pixel (x, y).
    pub fn world_at_map_pixel(&self, x: f64, y: f64) -> Option<[f64; 3]> {
        let (e, n) = self.map.pixel_to_utm(x, y);
        self.dsm.height_at_utm(e, n).map(|h| [e, n, h])
    }
}

impl crate::pose::ElevationModel for MapDsm {
    /// World point at the continuous ortho pixel, bilinear between DSM cell centres, `None`
    /// outside the DSM window or next to no-data (see [`MapDsm::world_at_map_pixel`]).
    fn world_at(&self, map_px: [f64; 2]) -> Option<[f64; 3]> {
        self.world_at_map_pixel(map_px[0], map_px[1])
    }
}
