//! SGVA: Semantic-Guided Viewport Alignment (paper section "Semantic-Guided Viewport Alignment
//! Module", Algorithm 1). The query's \[CLS\] token against a candidate tile's patch tokens gives
//! a cosine heatmap M (computed on the GPU by `gpu::pool::cosine_heatmap`); its ReLU-normalised
//! mass gives a centroid μ, and the crop is shifted toward μ and enlarged.

use thiserror::Error;

/// Expansion rate α: s = 1 + α (paper hyperparameter table).
pub const ALPHA: f64 = 0.2;
/// Centre-shift strength β: o = (μ − 0.5)·β (paper hyperparameter table).
pub const BETA: f64 = 1.0;
/// Largest normalised shift per axis (authors' code, `compute_shift_from_heatmap`).
pub const MAX_SHIFT: f64 = 0.6;
/// Adaptive variant: uncertainty sensitivity λ in η = clamp(λ·σ, 0, 1) (authors' code, earlier
/// version of the paper).
pub const ADAPTIVE_LAMBDA: f64 = 5.0;
/// Adaptive variant: confidence boost in g = 1 + 0.5·(1 − η) (authors' code).
pub const ADAPTIVE_BOOST: f64 = 0.5;
/// Adaptive variant: expansion in s = 1 + 0.2·η (authors' code).
pub const ADAPTIVE_EXPANSION: f64 = 0.2;
/// Guards the normalisation of an all-zero heatmap (authors' code adds 1e-6).
const MASS_EPS: f64 = 1e-6;

/// Which form of SGVA to apply.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum SgvaMode {
    /// The paper's form: s = 1 + α, o = (μ − 0.5)·β.
    #[default]
    Paper,
    /// The authors' earlier adaptive form: η = clamp(λσ, 0, 1), g = 1 + 0.5(1 − η),
    /// s = 1 + 0.2η, o = (μ − 0.5)·g.
    Adaptive,
}

/// SGVA parameters (defaults: the paper's table; the shift clamp from the authors' code).
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct SgvaParams {
    /// Paper or adaptive form.
    pub mode: SgvaMode,
    /// Expansion rate α.
    pub alpha: f64,
    /// Centre-shift strength β.
    pub beta: f64,
    /// Clamp of each normalised shift component.
    pub max_shift: f64,
}

impl Default for SgvaParams {
    fn default() -> Self {
        Self { mode: SgvaMode::Paper, alpha: ALPHA, beta: BETA, max_shift: MAX_SHIFT }
    }
}

pub use crate::geo::search::Viewport;

/// The outcome of SGVA for one candidate.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Alignment {
    /// Semantic centroid μ in normalised grid coordinates (x = column, y = row; 0..1, grid cell
    /// j at j/(G−1), as the authors' code).
    pub centroid: [f64; 2],
    /// Normalised shift o (fractions of the tile width/height).
    pub shift: [f64; 2],
    /// Scale s applied to the tile size.
    pub scale: f64,
    /// Spread σ of the heatmap mass about μ (normalised units).
    pub spread: f64,
    /// The aligned viewport.
    pub viewport: Viewport,
}

/// SGVA input errors.
#[derive(Debug, Error, PartialEq)]
pub enum SgvaError {
    /// The heatmap does not have grid_h × grid_w values.
    #[error("SGVA heatmap has {len} values, expected {grid_h}×{grid_w}")]
    HeatmapShape {
        /// Values given.
        len: usize,
        /// Grid rows.
        grid_h: usize,
        /// Grid columns.
        grid_w: usize,
    },
    /// A heatmap value is NaN or infinite.
    #[error("SGVA heatmap value {index} is not finite ({value})")]
    NonFinite {
        /// Index in the heatmap.
        index: usize,
        /// The value.
        value: f32,
    },
}

/// Normalised grid coordinate of cell `j` of `n` (authors' `j/(G−1)`; a single cell is 0.5).
fn grid_coord(j: usize, n: usize) -> f64 {
    if n <= 1 {
        0.5
    } else {
        j as f64 / (n - 1) as f64
    }
}

/// Applies SGVA to `tile` given the cosine heatmap `heatmap` (row-major, `grid_h × grid_w`,
/// one value per patch token of the tile). An all-non-positive heatmap leaves the centre
/// unshifted (μ = 0.5) but still scales the viewport.
pub fn align(heatmap: &[f32], grid_h: usize, grid_w: usize, tile: Viewport, p: &SgvaParams) -> Result<Alignment, SgvaError> {
    if heatmap.len() != grid_h * grid_w || heatmap.is_empty() {
        return Err(SgvaError::HeatmapShape { len: heatmap.len(), grid_h, grid_w });
    }
    if let Some((index, &value)) = heatmap.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(SgvaError::NonFinite { index, value });
    }
    // P = ReLU(M) / Σ ReLU(M)  (paper eq. 3)
    let mass: f64 = heatmap.iter().map(|&v| (v as f64).max(0.0)).sum();
    let (mut mx, mut my) = (0.5, 0.5);
    let mut spread = 0.0;
    if mass > MASS_EPS {
        let (mut sx, mut sy) = (0.0, 0.0);
        for r in 0..grid_h {
            for c in 0..grid_w {
                let w = (heatmap[r * grid_w + c] as f64).max(0.0) / mass;
                sx += w * grid_coord(c, grid_w);
                sy += w * grid_coord(r, grid_h);
            }
        }
        mx = sx;
        my = sy;
        let mut var = 0.0;
        for r in 0..grid_h {
            for c in 0..grid_w {
                let w = (heatmap[r * grid_w + c] as f64).max(0.0) / mass;
                var += w * ((grid_coord(c, grid_w) - mx).powi(2) + (grid_coord(r, grid_h) - my).powi(2));
            }
        }
        spread = var.sqrt();
    }
    let (gain, scale) = match p.mode {
        SgvaMode::Paper => (p.beta, 1.0 + p.alpha),
        SgvaMode::Adaptive => {
            let eta = (ADAPTIVE_LAMBDA * spread).clamp(0.0, 1.0);
            (p.beta * (1.0 + ADAPTIVE_BOOST * (1.0 - eta)), 1.0 + ADAPTIVE_EXPANSION * eta)
        }
    };
    let ox = ((mx - 0.5) * gain).clamp(-p.max_shift, p.max_shift);
    let oy = ((my - 0.5) * gain).clamp(-p.max_shift, p.max_shift);
    // c' = c + o·(w, h), (w', h') = s·(w, h)  (paper eq. 6)
    let viewport = Viewport { cx: tile.cx + ox * tile.w, cy: tile.cy + oy * tile.h, w: scale * tile.w, h: scale * tile.h };
    Ok(Alignment { centroid: [mx, my], shift: [ox, oy], scale, spread, viewport })
}

#[cfg(test)]
mod tests {
    use super::*;

    const TILE: Viewport = Viewport { cx: 100.0, cy: 200.0, w: 50.0, h: 40.0 };

    #[test]
    fn uniform_heatmap_only_scales() {
        let a = align(&[0.3; 16], 4, 4, TILE, &SgvaParams::default()).unwrap();
        assert!((a.centroid[0] - 0.5).abs() < 1e-12 && (a.centroid[1] - 0.5).abs() < 1e-12);
        assert_eq!(a.viewport.cx, 100.0);
        assert_eq!(a.viewport.cy, 200.0);
        assert!((a.viewport.w - 60.0).abs() < 1e-12 && (a.viewport.h - 48.0).abs() < 1e-12);
    }

    #[test]
    fn mass_in_one_corner_shifts_toward_it_and_clamps() {
        let mut m = vec![-0.2f32; 25];
        m[5 * 5 - 1] = 0.9; // bottom-right cell: μ = (1, 1)
        let a = align(&m, 5, 5, TILE, &SgvaParams::default()).unwrap();
        assert!((a.centroid[0] - 1.0).abs() < 1e-12 && (a.centroid[1] - 1.0).abs() < 1e-12);
        assert!((a.shift[0] - 0.5).abs() < 1e-12); // (1 − 0.5)·β, inside the clamp
        assert!((a.viewport.cx - 125.0).abs() < 1e-12 && (a.viewport.cy - 220.0).abs() < 1e-12);
        let strong = SgvaParams { beta: 3.0, ..Default::default() };
        let b = align(&m, 5, 5, TILE, &strong).unwrap();
        assert!((b.shift[0] - MAX_SHIFT).abs() < 1e-12);
    }

    #[test]
    fn adaptive_spread_controls_scale() {
        let mut peaked = vec![0.0f32; 64];
        peaked[3 * 8 + 4] = 1.0;
        let a = align(&peaked, 8, 8, TILE, &SgvaParams { mode: SgvaMode::Adaptive, ..Default::default() }).unwrap();
        assert!(a.spread < 1e-12);
        assert!((a.scale - 1.0).abs() < 1e-12); // η = 0: no expansion, full gain 1.5
        let flat = align(&[1.0; 64], 8, 8, TILE, &SgvaParams { mode: SgvaMode::Adaptive, ..Default::default() }).unwrap();
        assert!((flat.scale - 1.2).abs() < 1e-12); // η saturates at 1
    }

    #[test]
    fn bad_heatmaps_are_errors() {
        assert_eq!(align(&[0.0; 5], 2, 3, TILE, &SgvaParams::default()).unwrap_err(), SgvaError::HeatmapShape { len: 5, grid_h: 2, grid_w: 3 });
        assert!(matches!(align(&[0.0, f32::NAN, 0.0, 0.0], 2, 2, TILE, &SgvaParams::default()), Err(SgvaError::NonFinite { index: 1, .. })));
        let a = align(&[-1.0; 4], 2, 2, TILE, &SgvaParams::default()).unwrap();
        assert_eq!(a.centroid, [0.5, 0.5]);
    }
}
