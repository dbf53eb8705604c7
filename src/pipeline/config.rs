//! The pipeline's configuration: every threshold of every stage, in one struct settable from a
//! TOML/YAML file and `--set key.path=value`. Defaults: the paper's hyperparameter table; where
//! it is silent, the authors' code (docs/architecture.md §7).

use std::path::PathBuf;

use crate::filter::CsatsfParams;
use crate::geo::search::{self, TileParams};
use crate::matching::structural::register::RegisterParams;
use crate::pose::PoseParams;
use crate::retrieval::database::DEFAULT_SIDE_TOLERANCE;
use crate::retrieval::sgva::SgvaParams;
use crate::retrieval::structural::StructuralRetrievalParams;
use crate::retrieval::DINOV2_RETRIEVAL_SIZE;
use crate::select::CdRapsParams;

/// Retrieval top-N (the paper's main setting, Top-5).
pub const TOP_N: usize = 5;
/// Shorter query side the matcher works at, pixels (see [`MatchingConfig::min_side`]).
pub const MATCH_MIN_SIDE: usize = 320;
/// Residual (rotation°, scale) hypotheses of the matcher after retrieval's alignment.
pub const RESIDUAL_HYPOTHESES: [(f32, f32); 4] = [(-2.5, 1.0), (2.5, 1.0), (0.0, 0.95), (0.0, 1.05)];

/// Seed of RoMa's match sampling (the reference draws with torch's global generator; any fixed
/// seed makes a run reproducible).
pub const ROMA_SAMPLE_SEED: u64 = 0;

/// Which dense matcher runs between the query and each candidate crop.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum MatcherKind {
    /// Weight-free structural (CFOG) registration (no checkpoint needed).
    #[default]
    Structural,
    /// MINIMA-RoMa (the paper's matcher; needs `--roma-weights` and the DINOv2 `--weights`):
    /// dense warp, then the reference's threshold-balanced sample of `num_matches`.
    Roma,
}

/// Which retrieval backend runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum RetrievalBackend {
    /// Weight-free structural (CFOG) rotation/scale search (no checkpoint needed).
    #[default]
    Structural,
    /// DINOv2 tiles + GeM (needs `--weights`).
    Dinov2,
}

/// Search-area settings (paper: 600 × 600 m).
#[derive(Clone, Copy, Debug, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct SearchConfig {
    /// Side of the square search area, metres.
    pub side_m: f64,
}

impl Default for SearchConfig {
    fn default() -> Self {
        Self { side_m: search::SEARCH_SIDE_M }
    }
}

/// Tiling settings (design.md section 7).
#[derive(Clone, Copy, Debug, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct TileConfig {
    /// s_gsd: tile side over the query footprint.
    pub s_gsd: f64,
    /// Overlap, percent.
    pub cover_percent: f64,
    /// Smallest tile side, pixels.
    pub min_block: usize,
    /// Share of valid pixels a DINOv2 tile needs.
    pub min_valid: f64,
}

impl Default for TileConfig {
    fn default() -> Self {
        let t = TileParams::default();
        Self { s_gsd: t.s_gsd, cover_percent: t.cover_percent, min_block: t.min_block, min_valid: t.min_valid }
    }
}

impl TileConfig {
    /// The tiling parameters of [`crate::geo::search`].
    pub fn params(&self) -> TileParams {
        TileParams { s_gsd: self.s_gsd, cover_percent: self.cover_percent, min_block: self.min_block, min_valid: self.min_valid }
    }
}

/// Retrieval settings.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct RetrievalConfig {
    /// Backend.
    pub backend: RetrievalBackend,
    /// Candidates kept (Top-N).
    pub top_n: usize,
    /// Weight-free search settings.
    pub structural: StructuralRetrievalParams,
    /// DINOv2 input side, pixels (multiple of 14).
    pub dinov2_size: usize,
    /// Tile database of `sccloc build-db` (DINOv2 backend only): when its fingerprint matches
    /// the inputs, its map-fixed tiles shortlist the top-N instead of describing every tile of
    /// the rotated search area live (see [`crate::retrieval::database`]).
    pub database: Option<PathBuf>,
    /// Largest relative difference between the tile side a query needs and the database's
    /// nearest side for the database to be used (otherwise: live retrieval).
    pub database_side_tolerance: f64,
}

impl Default for RetrievalConfig {
    fn default() -> Self {
        Self {
            backend: RetrievalBackend::Structural,
            top_n: TOP_N,
            structural: StructuralRetrievalParams::default(),
            dinov2_size: DINOV2_RETRIEVAL_SIZE,
            database: None,
            database_side_tolerance: DEFAULT_SIDE_TOLERANCE,
        }
    }
}

/// SGVA settings with its switch.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct SgvaConfig {
    /// Run SGVA (off: the ablation without it; the crop is the tile).
    pub enabled: bool,
    /// Its parameters.
    #[serde(flatten)]
    pub params: SgvaParams,
}

impl Default for SgvaConfig {
    fn default() -> Self {
        Self { enabled: true, params: SgvaParams::default() }
    }
}

/// Dense-matching settings.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct MatchingConfig {
    /// Matches sampled per candidate (authors: 3000).
    pub num_matches: usize,
    /// Both images are upsampled together until the query's shorter side reaches this many
    /// pixels: at map GSD a small footprint leaves the matcher's stride-16 coarse level only a
    /// handful of cells.
    pub min_side: usize,
    /// The weight-free (structural) matcher: features, dense matching, global hypotheses and
    /// guided stage (`matching::register`). Its `hypotheses` default to the residual of
    /// retrieval's hypothesis grid ([`RESIDUAL_HYPOTHESES`]); its match count is `num_matches`.
    pub register: RegisterParams,
    /// The dense matcher: `structural` or `roma`.
    pub matcher: MatcherKind,
    /// Seed of RoMa's match sampling.
    pub roma_seed: u64,
    /// RoMa's coarse resolution (h, w), pixels, multiples of 56 (reference: 560²).
    pub roma_coarse: [usize; 2],
    /// RoMa's fine resolution (h, w), pixels, multiples of 8 (reference: 864²); `None` skips
    /// the fine pass.
    pub roma_fine: Option<[usize; 2]>,
}

impl Default for MatchingConfig {
    fn default() -> Self {
        Self { num_matches: RegisterParams::default().dense.count, min_side: MATCH_MIN_SIDE,
            register: RegisterParams { hypotheses: RESIDUAL_HYPOTHESES.to_vec(), ..RegisterParams::default() },
            matcher: MatcherKind::Structural,
            roma_seed: ROMA_SAMPLE_SEED,
            roma_coarse: crate::matching::roma::model::DEFAULT_COARSE,
            roma_fine: Some(crate::matching::roma::model::DEFAULT_FINE),
        }
    }
}

/// The whole pipeline's configuration. Defaults: the paper's hyperparameter table; where it is
/// silent, the authors' code.
#[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct LocalizerConfig {
    /// Search area.
    pub search: SearchConfig,
    /// Tiles.
    pub tiles: TileConfig,
    /// Retrieval.
    pub retrieval: RetrievalConfig,
    /// SGVA.
    pub sgva: SgvaConfig,
    /// Dense matching.
    pub matching: MatchingConfig,
    /// C-SATSF.
    pub csatsf: CsatsfParams,
    /// PnP and constrained refinement.
    pub pose: PoseParams,
    /// CD-RAPS.
    pub cd_raps: CdRapsParams,
}

#[cfg(test)]
mod config_tests {
    use super::*;
    use crate::config::apply_overrides;

    #[test]
    fn the_structural_matcher_is_configurable_and_its_count_comes_from_num_matches() {
        let d = LocalizerConfig::default();
        assert_eq!(d.matching.register.hypotheses, RESIDUAL_HYPOTHESES.to_vec());
        let c = apply_overrides(
            &d,
            &["matching.register.dense.template_px=32".into(), "matching.register.structural.sigmas=[2,4]".into(), "matching.register.max_side=512".into()],
        )
        .unwrap();
        assert_eq!(c.matching.register.dense.template_px, 32.0);
        assert_eq!(c.matching.register.structural.sigmas, vec![2.0, 4.0]);
        assert_eq!(c.matching.register.max_side, 512);
        // The untouched fields keep their defaults.
        assert_eq!(c.matching.register.dense.template_taps, d.matching.register.dense.template_taps);
        // One way to set the match count: `matching.num_matches`.
        assert!(apply_overrides(&d, &["matching.register.dense.count=10".into()]).is_err());
    }
}
