//! C-SATSF, the cascaded spatial-adaptive texture-structure filter (paper section III-D,
//! Algorithm 1): grid equalisation → texture verification → Delaunay topology voting →
//! rotation/scale consistency, framed by the robust-homography pre- and post-filters of the
//! authors' code.
//!
//! Every stage is a plain function from matches to matches with its own gate (it runs only on
//! more than a minimum number of matches, as in the authors' code) and can be switched off.
//! Coordinates: `Match::query` in query-image pixels, `Match::map` in map-crop pixels
//! (continuous, pixel centres at +0.5).

pub mod consistency;
pub mod grid;
pub mod texture;
pub mod topology;

pub use consistency::{consistency_check, consistency_keep, ConsistencyParams};
pub use grid::{grid_equalise, grid_keep, GridParams};
pub use texture::{texture_keep, texture_verify, SigmaMap, SigmaMapError, TextureMaps, TextureParams};
pub use topology::{topology_keep, topology_vote, TopologyParams};

use crate::geometry::homography::{estimate_homography, HomographyParams, MIN_POINTS};
use crate::matching::Match;

/// The post-filter runs only on more than this many matches; fewer leave the candidate with
/// none (authors' Match2Pos_all: `if len(pts_uav) > 8`, else empty).
pub const POSTFILTER_MIN_MATCHES: usize = 8;

/// All C-SATSF settings. Defaults: the paper's table and the authors' code.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CsatsfParams {
    /// Run the four C-SATSF stages (off: the ablation without C-SATSF; the homography pre- and
    /// post-filters keep their own switches).
    pub enabled: bool,
    /// Homography RANSAC on the raw matches (the authors' matcher wrapper, `need_ransac`).
    pub prefilter: bool,
    /// Its settings (3 px, 2000 iterations, 0.999).
    pub prefilter_params: HomographyParams,
    /// Spatial equalisation.
    pub grid: GridParams,
    /// Texture verification.
    pub texture: TextureParams,
    /// Delaunay topology voting.
    pub topology: TopologyParams,
    /// Rotation and scale consistency.
    pub consistency: ConsistencyParams,
    /// Homography RANSAC after the cascade (authors' Match2Pos_all).
    pub postfilter: bool,
    /// Its settings (3 px, 5000 iterations, 0.9999).
    pub postfilter_params: HomographyParams,
}

impl Default for CsatsfParams {
    fn default() -> Self {
        Self {
            enabled: true,
            prefilter: true,
            prefilter_params: HomographyParams::prefilter(),
            grid: GridParams::default(),
            texture: TextureParams::default(),
            topology: TopologyParams::default(),
            consistency: ConsistencyParams::default(),
            postfilter: true,
            postfilter_params: HomographyParams::postfilter(),
        }
    }
}

/// Why the cascade refused its input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FilterError {
    /// A match has a NaN or infinite coordinate or confidence.
    #[error("match {index} is not finite: query {query:?}, map {map:?}, confidence {confidence}")]
    NonFinite {
        /// Index of the match.
        index: usize,
        /// Query pixel.
        query: [f32; 2],
        /// Map pixel.
        map: [f32; 2],
        /// Confidence.
        confidence: f32,
    },
    /// The query image size is zero.
    #[error("query image size {width}×{height} is empty")]
    EmptyQuery {
        /// Width, pixels.
        width: u32,
        /// Height, pixels.
        height: u32,
    },
}

/// Match counts after each step (for reports and the ablation tables).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CsatsfCounts {
    /// Raw matches in.
    pub input: usize,
    /// After the homography pre-filter.
    pub prefilter: usize,
    /// After grid equalisation.
    pub grid: usize,
    /// After texture verification (equal to `grid` when no σ maps were given).
    pub texture: usize,
    /// After topology voting.
    pub topology: usize,
    /// After rotation/scale consistency.
    pub consistency: usize,
    /// After the homography post-filter: the output.
    pub output: usize,
}

/// Output of [`csatsf`].
#[derive(Clone, Debug)]
pub struct CsatsfOutput {
    /// The surviving matches, S_final.
    pub matches: Vec<Match>,
    /// Counts per step.
    pub counts: CsatsfCounts,
}

/// The whole cascade on one candidate's matches. `query_size = [width, height]` of the query
/// image in the pixels of `Match::query`; `textures` the σ maps of the query and the map crop
/// (texture verification is skipped when `None`). A failed pre-filter homography keeps all
/// matches (authors: the mask is applied only when one was found); a failed post-filter, or
/// at most [`POSTFILTER_MIN_MATCHES`] matches before it, leaves none.
pub fn csatsf(matches: &[Match], query_size: [u32; 2], textures: Option<&TextureMaps<'_>>, p: &CsatsfParams) -> Result<CsatsfOutput, FilterError> {
    if query_size[0] == 0 || query_size[1] == 0 {
        return Err(FilterError::EmptyQuery { width: query_size[0], height: query_size[1] });
    }
    for (index, m) in matches.iter().enumerate() {
        let ok = m.query.iter().chain(&m.map).all(|v| v.is_finite()) && m.confidence.is_finite();
        if !ok {
            return Err(FilterError::NonFinite { index, query: m.query, map: m.map, confidence: m.confidence });
        }
    }
    let mut c = CsatsfCounts { input: matches.len(), ..Default::default() };
    let mut cur = matches.to_vec();
    if p.prefilter && cur.len() >= MIN_POINTS {
        if let Ok(fit) = estimate_homography(&cur, &p.prefilter_params) {
            cur = cur.iter().zip(&fit.inliers).filter(|(_, &k)| k).map(|(m, _)| *m).collect();
        }
    }
    c.prefilter = cur.len();
    if p.enabled {
        cur = grid_equalise(&cur, query_size, &p.grid);
        c.grid = cur.len();
        if let Some(t) = textures {
            cur = texture_verify(&cur, t, &p.texture);
        }
        c.texture = cur.len();
        cur = topology_vote(&cur, &p.topology);
        c.topology = cur.len();
        cur = consistency_check(&cur, &p.consistency);
        c.consistency = cur.len();
    } else {
        (c.grid, c.texture, c.topology, c.consistency) = (cur.len(), cur.len(), cur.len(), cur.len());
    }
    if p.postfilter {
        cur = if cur.len() > POSTFILTER_MIN_MATCHES {
            match estimate_homography(&cur, &p.postfilter_params) {
                Ok(fit) => cur.iter().zip(&fit.inliers).filter(|(_, &k)| k).map(|(m, _)| *m).collect(),
                Err(_) => Vec::new(),
            }
        } else {
            Vec::new()
        };
    }
    c.output = cur.len();
    Ok(CsatsfOutput { matches: cur, counts: c })
}
