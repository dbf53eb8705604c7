//! C-SATSF part 2: adaptive texture saliency verification (paper eqs. 6–7).
//!
//! A match survives when the normalised local standard deviation exceeds `γ·E[V]` in both
//! images. The σ maps come from the GPU texture-variance kernel (15 × 15 box window in the
//! authors' code), min–max normalised to [0, 1]; E\[V\] is the mean over the whole map (authors'
//! `np.mean(s_map) * 0.5`).

use crate::matching::Match;

/// γ, saliency threshold scalar (paper table: 0.5).
pub const GAMMA: f64 = 0.5;
/// The stage runs only on more than this many matches (authors: `> 40`).
pub const TEXTURE_MIN_MATCHES: usize = 40;

/// A normalised local-σ map V of one image, row-major `[height, width]`, values in [0, 1],
/// in the same pixel frame as the match coordinates it is sampled at.
#[derive(Clone, Debug, PartialEq)]
pub struct SigmaMap {
    width: usize,
    height: usize,
    data: Vec<f32>,
    /// E\[V\], computed once at construction (the stage reads it per candidate).
    mean: f64,
}

/// Mean of `v` with eight partial sums per 4096-value block (vectorisable, and accurate: the
/// blocks are summed in f64).
fn block_mean(v: &[f32]) -> f64 {
    let mut total = 0.0f64;
    for block in v.chunks(4096) {
        let mut acc = [0.0f32; 8];
        let mut it = block.chunks_exact(8);
        for c in &mut it {
            for j in 0..8 {
                acc[j] += c[j];
            }
        }
        let rest: f32 = it.remainder().iter().sum();
        total += acc.iter().map(|&a| a as f64).sum::<f64>() + rest as f64;
    }
    total / v.len().max(1) as f64
}

/// Why a σ map was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SigmaMapError {
    /// `data.len() != width·height` or an empty map.
    #[error("σ map of {width}×{height} needs {} values, got {len}", width * height)]
    Shape {
        /// Columns.
        width: usize,
        /// Rows.
        height: usize,
        /// Values given.
        len: usize,
    },
}

impl SigmaMap {
    /// Wrap an already normalised map.
    pub fn new(width: usize, height: usize, data: Vec<f32>) -> Result<Self, SigmaMapError> {
        if width == 0 || height == 0 || data.len() != width * height {
            return Err(SigmaMapError::Shape { width, height, len: data.len() });
        }
        let mean = block_mean(&data);
        Ok(Self { width, height, data, mean })
    }

    /// Columns.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Rows.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Values, row-major.
    pub fn data(&self) -> &[f32] {
        &self.data
    }

    /// Min–max normalise raw local σ values (paper eq. 6); a constant map becomes all zeros
    /// (as OpenCV's NORM_MINMAX does), non-finite values become 0.
    pub fn normalised(width: usize, height: usize, sigma: &[f32]) -> Result<Self, SigmaMapError> {
        if width == 0 || height == 0 || sigma.len() != width * height {
            return Err(SigmaMapError::Shape { width, height, len: sigma.len() });
        }
        let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
        for &s in sigma.iter().filter(|s| s.is_finite()) {
            lo = lo.min(s);
            hi = hi.max(s);
        }
        let range = hi - lo;
        let data = sigma.iter().map(|&s| if s.is_finite() && range > 0.0 { (s - lo) / range } else { 0.0 }).collect();
        Self::new(width, height, data)
    }

    /// Mean value E\[V\].
    pub fn mean(&self) -> f64 {
        self.mean
    }

    /// Value at the pixel containing `(x, y)` (truncation, clamped to the map, as the
    /// authors sample it).
    pub fn at(&self, x: f32, y: f32) -> f32 {
        let c = (x as i64).clamp(0, self.width as i64 - 1) as usize;
        let r = (y as i64).clamp(0, self.height as i64 - 1) as usize;
        self.data[r * self.width + c]
    }
}

/// The σ maps of the two images of a match set.
#[derive(Clone, Copy, Debug)]
pub struct TextureMaps<'a> {
    /// V_q, sampled at `Match::query`.
    pub query: &'a SigmaMap,
    /// V_db, sampled at `Match::map`.
    pub map: &'a SigmaMap,
}

/// Settings of [`texture_verify`].
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TextureParams {
    /// Run the stage.
    pub enabled: bool,
    /// γ.
    pub gamma: f64,
    /// Skip the stage on this many matches or fewer.
    pub min_matches: usize,
}

impl Default for TextureParams {
    fn default() -> Self {
        Self { enabled: true, gamma: GAMMA, min_matches: TEXTURE_MIN_MATCHES }
    }
}

/// Keep flags: `V_q(p_q) > γ·E[V_q]` and `V_db(p_db) > γ·E[V_db]`. When no match passes all
/// are kept (authors' fallback).
pub fn texture_keep(matches: &[Match], maps: &TextureMaps<'_>, p: &TextureParams) -> Vec<bool> {
    let eq = (p.gamma * maps.query.mean()) as f32;
    let em = (p.gamma * maps.map.mean()) as f32;
    let keep: Vec<bool> = matches.iter().map(|m| maps.query.at(m.query[0], m.query[1]) > eq && maps.map.at(m.map[0], m.map[1]) > em).collect();
    if keep.iter().any(|&k| k) {
        keep
    } else {
        vec![true; matches.len()]
    }
}

/// Texture verification with its gate (more than `min_matches` matches).
pub fn texture_verify(matches: &[Match], maps: &TextureMaps<'_>, p: &TextureParams) -> Vec<Match> {
    if !p.enabled || matches.len() <= p.min_matches {
        return matches.to_vec();
    }
    let keep = texture_keep(matches, maps, p);
    matches.iter().zip(&keep).filter(|(_, &k)| k).map(|(m, _)| *m).collect()
}

/// The normalised texture map of a grey image ([`SigmaMap::normalised`] of the standard
/// deviation over the authors' box window, [`crate::gpu::texture::TEXTURE_WINDOW`]), computed
/// on the GPU.
pub fn sigma_map(ctx: &crate::gpu::GpuContext, img: &crate::imaging::GrayImage) -> Result<SigmaMap, crate::gpu::GpuError> {
    use crate::gpu::{texture, GpuError, Tensor};
    let t = Tensor::from_f32(ctx, "texture input", &[img.h, img.w], &img.data)?;
    let (_, sd) = texture::local_mean_std(ctx, &t, texture::TEXTURE_WINDOW)?;
    let v = sd.to_f32(ctx)?;
    SigmaMap::normalised(img.w, img.h, &v).map_err(|e| GpuError::Shape { op: "sigma map", message: e.to_string() })
}
