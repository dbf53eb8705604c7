//! Image loading and the DINOv2 preprocessing of queries and map tiles.
//!
//! [`load_image`] decodes PNG / JPEG / TIFF (8- or 16-bit, grey, grey+alpha, RGB, RGBA, or
//! float RGB) into an [`ImageF32`]: planar `[C, H, W]` f32, values in [0, 1] (8-bit / 255,
//! 16-bit / 65535), `C` = 1 (grey) or 3 (RGB); alpha is dropped, as PIL's `convert("RGB")` does.
//!
//! The authors' retrieval pipeline (SCC-Loc code, `Retrieval_Models/`):
//! - query: PIL `Image.resize(size, BICUBIC)` (antialiased, a = −0.5) on the 8-bit frame, then
//!   `ToTensor` + ImageNet `Normalize` → [`prepare_query`];
//! - tiles: `cv2.resize(tile, (s, s))` (INTER_LINEAR: half-pixel bilinear, no antialias), then
//!   the same `ToTensor` + `Normalize` → [`prepare_tile`] / [`prepare_tiles`].
//!
//! Both run on the GPU (`shaders/resample.wgsl`) and return `[B, 3, H, W]` tensors ready for the
//! ViT. Differences from the 8-bit originals: we resample in f32 without rounding to 8 bits
//! between or after the passes (≤ 0.5/255 per pass); PIL's saturation to [0, 255] is kept as a
//! clamp to [0, 1] before normalising.

use std::path::{Path, PathBuf};

use thiserror::Error;

use crate::gpu::{resample, DType, GpuContext, GpuError, Tensor};

mod gray;

pub use gray::{GrayImage, ImageError};

/// ImageNet channel means (R, G, B) of torchvision's `Normalize`, used by DINOv2 and the
/// authors' `get_MINIMA_Roma_DINOv2_transform`.
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet channel standard deviations (R, G, B).
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];
/// ITU-R BT.601 luma weights (R, G, B) of PIL's `convert("L")` and OpenCV's `COLOR_RGB2GRAY`
/// (the authors' grey conversion for the texture map).
pub const LUMA_WEIGHTS: [f32; 3] = [0.299, 0.587, 0.114];

/// BT.601 luma in [0, 1] of a packed RGBA8 word (R in the low byte).
pub fn rgba_luma(p: u32) -> f32 {
    let c = |k: u32| ((p >> (8 * k)) & 0xff) as f32 / 255.0;
    let [r, g, b] = LUMA_WEIGHTS;
    r * c(0) + g * c(1) + b * c(2)
}

/// Everything that can go wrong loading or preparing an image.
#[derive(Debug, Error)]
pub enum ImagingError {
    /// The file could not be opened or read.
    #[error("cannot open image {path}: {source}")]
    Open {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not a decodable image (corrupt, truncated, unknown format).
    #[error("cannot decode image {path}: {message}")]
    Decode {
        /// The file.
        path: PathBuf,
        /// The decoder's message.
        message: String,
    },
    /// A pixel layout this loader does not handle.
    #[error("image {path}: unsupported pixel layout {layout}")]
    UnsupportedLayout {
        /// The file.
        path: PathBuf,
        /// The decoder's colour type.
        layout: String,
    },
    /// Sizes or channel counts that do not fit together.
    #[error("{what}: expected {expected}, found {found}")]
    Shape {
        /// Which image or parameter.
        what: String,
        /// What was needed.
        expected: String,
        /// What was given.
        found: String,
    },
    /// The GPU failed.
    #[error(transparent)]
    Gpu(#[from] GpuError),
}

/// Result alias of this module.
pub type ImagingResult<T> = Result<T, ImagingError>;

/// A planar float image: `data[(c * height + y) * width + x]`, values nominally in [0, 1].
/// Pixel (x, y) covers [x, x+1) × [y, y+1).
#[derive(Clone, Debug, PartialEq)]
pub struct ImageF32 {
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Channels: 1 (grey) or 3 (R, G, B).
    pub channels: usize,
    /// `channels` planes of `height × width`, row-major.
    pub data: Vec<f32>,
}

fn shape_err(what: impl Into<String>, expected: impl Into<String>, found: impl Into<String>) -> ImagingError {
    ImagingError::Shape { what: what.into(), expected: expected.into(), found: found.into() }
}

impl ImageF32 {
    /// An image from planar data; errors unless `data.len() == channels·height·width`,
    /// `channels` is 1 or 3 and both sides are > 0.
    pub fn new(width: usize, height: usize, channels: usize, data: Vec<f32>) -> ImagingResult<Self> {
        if channels != 1 && channels != 3 {
            return Err(shape_err("ImageF32 channels", "1 or 3", channels.to_string()));
        }
        if width == 0 || height == 0 {
            return Err(shape_err("ImageF32 size", "width and height > 0", format!("{width}x{height}")));
        }
        if data.len() != channels * height * width {
            return Err(shape_err("ImageF32 data", format!("{channels}x{height}x{width} = {} values", channels * height * width), data.len().to_string()));
        }
        Ok(Self { width, height, channels, data })
    }

    /// Channel `c` as a `height × width` row-major slice.
    pub fn plane(&self, c: usize) -> &[f32] {
        let n = self.width * self.height;
        &self.data[c * n..(c + 1) * n]
    }

    /// Grey version: unchanged if already grey, else BT.601 luma ([`LUMA_WEIGHTS`]).
    pub fn to_grey(&self) -> ImageF32 {
        if self.channels == 1 {
            return self.clone();
        }
        let (r, g, b) = (self.plane(0), self.plane(1), self.plane(2));
        let data = r.iter().zip(g).zip(b).map(|((r, g), b)| LUMA_WEIGHTS[0] * r + LUMA_WEIGHTS[1] * g + LUMA_WEIGHTS[2] * b).collect();
        ImageF32 { width: self.width, height: self.height, channels: 1, data }
    }

    /// Three-channel version: unchanged if RGB, else the grey plane repeated (PIL
    /// `convert("RGB")` of an "L" image).
    pub fn to_rgb(&self) -> ImageF32 {
        if self.channels == 3 {
            return self.clone();
        }
        ImageF32 { width: self.width, height: self.height, channels: 3, data: self.data.repeat(3) }
    }

    /// The `w × h` window whose top-left pixel is `(x0, y0)`; errors if it leaves the image.
    pub fn crop(&self, x0: usize, y0: usize, w: usize, h: usize) -> ImagingResult<ImageF32> {
        if w == 0 || h == 0 || x0 + w > self.width || y0 + h > self.height {
            return Err(shape_err("crop window", format!("a non-empty window inside {}x{}", self.width, self.height), format!("{w}x{h} at ({x0}, {y0})")));
        }
        let mut data = Vec::with_capacity(self.channels * w * h);
        for c in 0..self.channels {
            let p = self.plane(c);
            for y in y0..y0 + h {
                data.extend_from_slice(&p[y * self.width + x0..y * self.width + x0 + w]);
            }
        }
        Ok(ImageF32 { width: w, height: h, channels: self.channels, data })
    }

    /// The largest centred square (the authors' query crop for retrieval): side
    /// `min(width, height)`, offset `(width − side) / 2`, `(height − side) / 2` (rounded down).
    pub fn center_square_crop(&self) -> ImageF32 {
        let s = self.width.min(self.height);
        // Inside by construction.
        self.crop((self.width - s) / 2, (self.height - s) / 2, s, s).unwrap_or_else(|_| self.clone())
    }

    /// Linear stretch of all channels together so the smallest finite value maps to 0 and the
    /// largest to 1 (OpenCV `NORM_MINMAX`); a constant image becomes all zeros. Not part of the
    /// authors' pipeline (their thermal frames are 8-bit); useful for 16-bit radiometric frames
    /// that occupy a narrow band of [0, 1].
    pub fn stretch_minmax(&self) -> ImageF32 {
        let (lo, hi) = self.data.iter().filter(|v| v.is_finite()).fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), &v| (l.min(v), h.max(v)));
        let range = hi - lo;
        let data = self.data.iter().map(|&v| if range > 0.0 && v.is_finite() { (v - lo) / range } else { 0.0 }).collect();
        ImageF32 { data, ..*self }
    }

    /// Uploads the image as a `[1, C, H, W]` f32 tensor.
    pub fn to_tensor(&self, ctx: &GpuContext) -> ImagingResult<Tensor> {
        Ok(Tensor::from_f32(ctx, "image", &[1, self.channels, self.height, self.width], &self.data)?)
    }
}

fn planar<const N: usize, T: Copy>(px: &[T], w: usize, h: usize, keep: usize, scale: impl Fn(T) -> f32) -> Vec<f32> {
    let n = w * h;
    let mut data = vec![0f32; keep * n];
    for (i, p) in px.chunks_exact(N).enumerate() {
        for c in 0..keep {
            data[c * n + i] = scale(p[c]);
        }
    }
    data
}

/// Decodes an image file (format guessed from its content, then its extension) into an
/// [`ImageF32`] in [0, 1]: grey (+alpha) → 1 channel, RGB(A) → 3 channels, alpha dropped.
/// A missing file is [`ImagingError::Open`], a corrupt one [`ImagingError::Decode`], both naming
/// the path.
pub fn load_image(path: impl AsRef<Path>) -> ImagingResult<ImageF32> {
    let path = path.as_ref();
    let (img, format) = decode_file(path)?;
    let (w, h) = (img.width() as usize, img.height() as usize);
    const U8: f32 = 255.0;
    const U16: f32 = 65535.0;
    use image::DynamicImage as D;
    let (channels, data) = match &img {
        D::ImageLuma8(b) => (1, planar::<1, u8>(b.as_raw(), w, h, 1, |v| v as f32 / U8)),
        D::ImageLumaA8(b) => (1, planar::<2, u8>(b.as_raw(), w, h, 1, |v| v as f32 / U8)),
        D::ImageRgb8(b) => (3, planar::<3, u8>(b.as_raw(), w, h, 3, |v| v as f32 / U8)),
        D::ImageRgba8(b) => (3, planar::<4, u8>(b.as_raw(), w, h, 3, |v| v as f32 / U8)),
        D::ImageLuma16(b) => (1, planar::<1, u16>(b.as_raw(), w, h, 1, |v| v as f32 / U16)),
        D::ImageLumaA16(b) => (1, planar::<2, u16>(b.as_raw(), w, h, 1, |v| v as f32 / U16)),
        D::ImageRgb16(b) => (3, planar::<3, u16>(b.as_raw(), w, h, 3, |v| v as f32 / U16)),
        D::ImageRgba16(b) => (3, planar::<4, u16>(b.as_raw(), w, h, 3, |v| v as f32 / U16)),
        D::ImageRgb32F(b) => (3, planar::<3, f32>(b.as_raw(), w, h, 3, |v| v)),
        D::ImageRgba32F(b) => (3, planar::<4, f32>(b.as_raw(), w, h, 3, |v| v)),
        other => return Err(ImagingError::UnsupportedLayout { path: path.to_path_buf(), layout: format!("{:?} ({format:?})", other.color()) }),
    };
    ImageF32::new(w, h, channels, data).map_err(|e| ImagingError::Decode { path: path.to_path_buf(), message: e.to_string() })
}

/// Decodes an image file as the `image` crate's [`image::DynamicImage`], its format recognised
/// by content (a PNG named `.JPG` is read as the PNG it is), under the decode limits; an empty
/// file, an unknown format and a truncated JPEG are [`ImagingError::Decode`] naming the path.
pub fn decode_file(path: &Path) -> ImagingResult<(image::DynamicImage, image::ImageFormat)> {
    let open = |source| ImagingError::Open { path: path.to_path_buf(), source };
    let decode = |message: String| ImagingError::Decode { path: path.to_path_buf(), message };
    // Said plainly: the decoders' own word for a zero-byte file is an unknown format or EOF.
    if std::fs::metadata(path).map_err(open)?.len() == 0 {
        return Err(decode("the file is empty (0 bytes)".into()));
    }
    let mut reader = image::ImageReader::open(path).map_err(open)?.with_guessed_format().map_err(open)?;
    let format = reader.format().ok_or_else(|| decode("not a PNG, JPEG or TIFF file (recognised by content, not by extension)".into()))?;
    // Bounded before decoding: a small compressed file can claim a huge frame.
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(MAX_DECODE_SIDE_PX);
    limits.max_image_height = Some(MAX_DECODE_SIDE_PX);
    limits.max_alloc = Some(MAX_DECODE_BYTES);
    reader.limits(limits);
    if format == image::ImageFormat::Jpeg {
        check_jpeg_complete(path)?;
    }
    let img = reader.decode().map_err(|e| match e {
        image::ImageError::IoError(source) => ImagingError::Open { path: path.to_path_buf(), source },
        e => ImagingError::Decode { path: path.to_path_buf(), message: e.to_string() },
    })?;
    Ok((img, format))
}

/// Largest image side the decoder accepts, pixels (the query frames' limit, and far above any
/// thermal core).
pub const MAX_DECODE_SIDE_PX: u32 = 16_384;
/// Largest allocation the decoder may make for one image, bytes.
pub const MAX_DECODE_BYTES: u64 = 1 << 30;
/// How far from the end of a JPEG file its end-of-image marker may lie, bytes (some writers
/// pad after it).
const JPEG_TAIL_BYTES: u64 = 4096;

/// A JPEG whose entropy-coded data was cut short decodes without complaint (the decoder fills
/// the rest in grey), so a truncated file is refused here: its end-of-image marker (FF D9) must
/// lie in the file's last [`JPEG_TAIL_BYTES`]. Within scan data an FF byte is always followed by
/// 00 or a restart marker, so a cut file has no FF D9 near its end.
fn check_jpeg_complete(path: &Path) -> ImagingResult<()> {
    use std::io::{Read, Seek, SeekFrom};
    let open = |source| ImagingError::Open { path: path.to_path_buf(), source };
    let mut f = std::fs::File::open(path).map_err(open)?;
    let len = f.metadata().map_err(open)?.len();
    let start = len.saturating_sub(JPEG_TAIL_BYTES);
    f.seek(SeekFrom::Start(start)).map_err(open)?;
    let mut tail = Vec::with_capacity((len - start) as usize);
    f.read_to_end(&mut tail).map_err(open)?;
    if tail.windows(2).any(|w| w == [0xFF, 0xD9]) {
        Ok(())
    } else {
        Err(ImagingError::Decode {
            path: path.to_path_buf(),
            message: format!("truncated JPEG: no end-of-image marker in the last {} bytes of {len}", len - start),
        })
    }
}

/// ImageNet normalisation (`ToTensor` + `Normalize(IMAGENET_MEAN, IMAGENET_STD)`) of an image,
/// grey replicated to RGB, without resizing: a `[1, 3, H, W]` tensor.
pub fn imagenet_tensor(ctx: &GpuContext, img: &ImageF32) -> ImagingResult<Tensor> {
    let t = img.to_rgb().to_tensor(ctx)?;
    Ok(resample::normalize_channels(ctx, &t, &IMAGENET_MEAN, &IMAGENET_STD, f32::NEG_INFINITY, f32::INFINITY)?)
}

fn check_target(what: &str, out_h: usize, out_w: usize) -> ImagingResult<()> {
    if out_h == 0 || out_w == 0 {
        return Err(shape_err(what, "a target size > 0", format!("{out_h}x{out_w}")));
    }
    Ok(())
}

/// The query as the authors feed it to DINOv2: RGB (grey replicated), PIL-style antialiased
/// bicubic resize to `out_h × out_w` ([`resample::resize_antialias_bicubic`]; skipped when the
/// size already matches), clamp to [0, 1] (PIL's 8-bit saturation), ImageNet normalisation.
/// Returns `[1, 3, out_h, out_w]`. Crop first (e.g. [`ImageF32::center_square_crop`]) if the
/// aspect ratio should be kept.
pub fn prepare_query(ctx: &GpuContext, img: &ImageF32, out_h: usize, out_w: usize) -> ImagingResult<Tensor> {
    check_target("prepare_query target", out_h, out_w)?;
    let t = img.to_rgb().to_tensor(ctx)?;
    let t = if (img.height, img.width) == (out_h, out_w) { t } else { resample::resize_antialias_bicubic(ctx, &t, out_h, out_w)? };
    Ok(resample::normalize_channels(ctx, &t, &IMAGENET_MEAN, &IMAGENET_STD, 0.0, 1.0)?)
}

/// A map tile as the authors feed it to DINOv2: RGB (grey replicated), bilinear resize without
/// antialias to `out_h × out_w` ([`resample::bilinear`], the half-pixel mapping of
/// `cv2.resize(INTER_LINEAR)`; skipped when the size already matches), ImageNet normalisation.
/// Returns `[1, 3, out_h, out_w]`.
pub fn prepare_tile(ctx: &GpuContext, img: &ImageF32, out_h: usize, out_w: usize) -> ImagingResult<Tensor> {
    prepare_tiles(ctx, &[img], out_h, out_w)
}

/// [`prepare_tile`] for several tiles (any sizes) into one `[B, 3, out_h, out_w]` batch.
pub fn prepare_tiles(ctx: &GpuContext, tiles: &[&ImageF32], out_h: usize, out_w: usize) -> ImagingResult<Tensor> {
    check_target("prepare_tiles target", out_h, out_w)?;
    if tiles.is_empty() {
        return Err(shape_err("prepare_tiles", "at least one tile", "none"));
    }
    let per = 3 * out_h * out_w;
    let batch = Tensor::empty(ctx, "tiles", &[tiles.len(), 3, out_h, out_w], DType::F32)?;
    for (i, img) in tiles.iter().enumerate() {
        let t = img.to_rgb().to_tensor(ctx)?;
        let t = if (img.height, img.width) == (out_h, out_w) { t } else { resample::bilinear(ctx, &t, out_h, out_w)? };
        // wgpu keeps `t` alive until the copy has run, so one tile's temporaries at a time.
        let mut b = ctx.batch();
        b.copy(t.buffer(), 0, batch.buffer(), (i * per * 4) as u64, (per * 4) as u64);
        b.submit();
    }
    Ok(resample::normalize_channels(ctx, &batch, &IMAGENET_MEAN, &IMAGENET_STD, f32::NEG_INFINITY, f32::INFINITY)?)
}
