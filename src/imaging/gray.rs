//! Gray images on the host: loading, normalisation and resizing before upload.

use std::path::Path;

/// Errors reading an image.
#[derive(Debug, thiserror::Error)]
pub enum ImageError {
    /// The file could not be read or decoded.
    #[error("cannot read image {path}: {message}")]
    Read {
        /// The file.
        path: String,
        /// The decoder's message.
        message: String,
    },
    /// The image has no pixels.
    #[error("image {what} is empty ({w}x{h})")]
    Empty {
        /// Which image.
        what: String,
        /// Width.
        w: usize,
        /// Height.
        h: usize,
    },
}

/// A single-channel f32 image, row-major, `data[y·w + x]`.
#[derive(Clone, Debug, PartialEq)]
pub struct GrayImage {
    /// Width, pixels.
    pub w: usize,
    /// Height, pixels.
    pub h: usize,
    /// Intensities.
    pub data: Vec<f32>,
}

impl GrayImage {
    /// Reads a PNG, JPEG or TIFF (recognised by content, not by extension; see
    /// [`super::decode_file`]) and converts it to luminance in [0, 1] (`image`'s `to_luma32f`).
    pub fn load(path: &Path) -> Result<Self, ImageError> {
        let (img, _) = super::decode_file(path).map_err(|e| {
            // The path is this error's own; keep the cause alone.
            let message = match e {
                super::ImagingError::Open { source, .. } => source.to_string(),
                super::ImagingError::Decode { message, .. } => message,
                other => other.to_string(),
            };
            ImageError::Read { path: path.display().to_string(), message }
        })?;
        let l = img.to_luma32f();
        let (w, h) = (l.width() as usize, l.height() as usize);
        if w == 0 || h == 0 {
            return Err(ImageError::Empty { what: path.display().to_string(), w, h });
        }
        Ok(Self { w, h, data: l.into_raw() })
    }

    /// Mean and (population) standard deviation of the pixel values, in the image's units
    /// (f64 sums); (0, 0) for an empty image.
    pub fn mean_sd(&self) -> (f64, f64) {
        let n = self.data.len().max(1) as f64;
        let mean = self.data.iter().map(|&v| v as f64).sum::<f64>() / n;
        let var = self.data.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n;
        (mean, var.sqrt())
    }

    /// Zero mean and unit standard deviation over the image, so gradient magnitudes (and the
    /// normalisation floors applied to them) mean the same for dim and bright frames.
    pub fn standardized(&self) -> Self {
        let (mean, sd) = self.mean_sd();
        let inv = 1.0 / sd.max(1e-6);
        Self { w: self.w, h: self.h, data: self.data.iter().map(|&v| ((v as f64 - mean) * inv) as f32).collect() }
    }

    /// Bilinear resize to `w × h` (pixel centres at +0.5, area-averaged by a box pre-filter
    /// when shrinking by more than 2, so thin structures do not alias away).
    pub fn resized(&self, w: usize, h: usize) -> Self {
        let (sx, sy) = (self.w as f32 / w as f32, self.h as f32 / h as f32);
        let mut data = vec![0.0f32; w * h];
        let (kx, ky) = ((sx.floor() as usize).max(1), (sy.floor() as usize).max(1));
        for y in 0..h {
            for x in 0..w {
                let cx = (x as f32 + 0.5) * sx;
                let cy = (y as f32 + 0.5) * sy;
                let mut acc = 0.0;
                let mut n = 0.0;
                for j in 0..ky {
                    for i in 0..kx {
                        let px = cx + (i as f32 + 0.5 - kx as f32 / 2.0) * (sx / kx as f32);
                        let py = cy + (j as f32 + 0.5 - ky as f32 / 2.0) * (sy / ky as f32);
                        acc += self.bilinear(px, py);
                        n += 1.0;
                    }
                }
                data[y * w + x] = acc / n;
            }
        }
        Self { w, h, data }
    }

    /// Bilinear sample at continuous (x, y), pixel centres at +0.5, border replicated.
    pub fn bilinear(&self, x: f32, y: f32) -> f32 {
        let fx = (x - 0.5).clamp(0.0, (self.w - 1) as f32);
        let fy = (y - 0.5).clamp(0.0, (self.h - 1) as f32);
        let (x0, y0) = (fx.floor() as usize, fy.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(self.w - 1), (y0 + 1).min(self.h - 1));
        let (ax, ay) = (fx - x0 as f32, fy - y0 as f32);
        let p = |xx: usize, yy: usize| self.data[yy * self.w + xx];
        (1.0 - ay) * ((1.0 - ax) * p(x0, y0) + ax * p(x1, y0)) + ay * ((1.0 - ax) * p(x0, y1) + ax * p(x1, y1))
    }
}
