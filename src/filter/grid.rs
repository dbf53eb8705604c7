//! C-SATSF part 1: density-aware spatial equalisation (paper eq. 5).
//!
//! The query image is cut into G × G cells; a cell holding c matches keeps its
//! `Q = min(Q_base + ⌊log₂(c + 1)⌋, Q_max)` most confident ones.

use crate::matching::Match;

/// G, cells per side (paper table: 8 × 8).
pub const GRID_SIZE: usize = 8;
/// Q_base, minimum reservation per cell (paper table: 3).
pub const Q_BASE: usize = 3;
/// Q_max as a multiple of Q_base (paper: "empirically set to 3 Q_base").
pub const Q_MAX_FACTOR: usize = 3;
/// The stage runs only on more than this many matches (authors' Match2Pos_all: `> 50`).
pub const GRID_MIN_MATCHES: usize = 50;

/// Settings of [`grid_equalise`].
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GridParams {
    /// Run the stage.
    pub enabled: bool,
    /// G.
    pub grid_size: usize,
    /// Q_base.
    pub q_base: usize,
    /// Q_max.
    pub q_max: usize,
    /// Skip the stage on this many matches or fewer.
    pub min_matches: usize,
}

impl Default for GridParams {
    fn default() -> Self {
        Self { enabled: true, grid_size: GRID_SIZE, q_base: Q_BASE, q_max: Q_MAX_FACTOR * Q_BASE, min_matches: GRID_MIN_MATCHES }
    }
}

/// Per-cell quota for a cell holding `count` matches.
pub fn cell_quota(count: usize, q_base: usize, q_max: usize) -> usize {
    let extra = (usize::BITS - 1 - (count + 1).leading_zeros()) as usize; // ⌊log₂(count + 1)⌋
    (q_base + extra).min(q_max)
}

/// Keep flags of the equalisation over `matches`, `query_size = [width, height]` of the query
/// image in the pixels of `Match::query`. Cells are `⌊x / (W/G)⌋`, `⌊y / (H/G)⌋` clamped to
/// the grid (points on or past the border fall into the edge cells, as in the authors' code);
/// ties in confidence keep the earlier match. Returns the flags only; the gate is the
/// caller's (see [`grid_equalise`]).
pub fn grid_keep(matches: &[Match], query_size: [u32; 2], p: &GridParams) -> Vec<bool> {
    let g = p.grid_size.max(1);
    let cw = query_size[0].max(1) as f64 / g as f64;
    let ch = query_size[1].max(1) as f64 / g as f64;
    let mut cells: Vec<Vec<usize>> = vec![Vec::new(); g * g];
    for (i, m) in matches.iter().enumerate() {
        // `as` saturates (NaN → 0), so odd input lands in a cell rather than panicking.
        let c = ((m.query[0] as f64 / cw) as i64).clamp(0, g as i64 - 1) as usize;
        let r = ((m.query[1] as f64 / ch) as i64).clamp(0, g as i64 - 1) as usize;
        cells[r * g + c].push(i);
    }
    let mut keep = vec![false; matches.len()];
    for cell in &mut cells {
        let q = cell_quota(cell.len(), p.q_base, p.q_max);
        cell.sort_by(|&a, &b| matches[b].confidence.total_cmp(&matches[a].confidence));
        for &i in cell.iter().take(q) {
            keep[i] = true;
        }
    }
    keep
}

/// Density-aware grid equalisation with its gate: on more than `min_matches` matches keep
/// the top-Q of every cell (input order preserved), else return the matches unchanged.
pub fn grid_equalise(matches: &[Match], query_size: [u32; 2], p: &GridParams) -> Vec<Match> {
    if !p.enabled || matches.len() <= p.min_matches {
        return matches.to_vec();
    }
    let keep = grid_keep(matches, query_size, p);
    matches.iter().zip(&keep).filter(|(_, &k)| k).map(|(m, _)| *m).collect()
}
