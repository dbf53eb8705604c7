//! C-SATSF part 3a: Delaunay topology voting (paper eqs. 8–9).
//!
//! The query points are triangulated (spade); every triangle's area ratio map/query
//! `ρ_t` is compared with the median ratio, `δ_t = |ρ_t − med ρ| / med ρ`, and a triangle with
//! `δ_t > ε_topo` casts a negative vote on its three vertices. A match whose negative-vote
//! rate κ exceeds 0.5 is dropped.

use spade::{DelaunayTriangulation, HasPosition, Point2, Triangulation};

use crate::matching::Match;

/// ε_topo, topological tolerance (paper table: 0.4).
pub const EPS_TOPO: f64 = 0.4;
/// Keep a match when κ ≤ this (paper eq. 9).
pub const KAPPA_MAX: f64 = 0.5;
/// The stage runs only on more than this many matches (authors: `> 30`).
pub const TOPOLOGY_MIN_MATCHES: usize = 30;
/// Fewer points than this are returned unchanged (authors: `n_points < 6`).
pub const TOPOLOGY_MIN_POINTS: usize = 6;
/// Triangles with an area at or below this in either image (pixels²) do not vote (authors).
pub const MIN_TRIANGLE_AREA: f64 = 1e-4;
/// If fewer than this many matches survive, drop only the worst share instead (authors).
pub const FALLBACK_MIN_KEPT: usize = 8;
/// The share dropped by the fallback (authors: `int(n_points * 0.1)`).
pub const FALLBACK_DROP_SHARE: f64 = 0.1;
/// Added to the vote count before dividing (authors' `point_total_votes + 1e-6`), which makes
/// `κ < 0.5` of the code equal to the paper's `κ ≤ 0.5` for small counts.
const VOTE_EPS: f64 = 1e-6;

/// Settings of [`topology_vote`].
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TopologyParams {
    /// Run the stage.
    pub enabled: bool,
    /// ε_topo.
    pub eps_topo: f64,
    /// Skip the stage on this many matches or fewer.
    pub min_matches: usize,
}

impl Default for TopologyParams {
    fn default() -> Self {
        Self { enabled: true, eps_topo: EPS_TOPO, min_matches: TOPOLOGY_MIN_MATCHES }
    }
}

struct Vtx {
    pos: Point2<f64>,
    idx: usize,
}

impl HasPosition for Vtx {
    type Scalar = f64;
    fn position(&self) -> Point2<f64> {
        self.pos
    }
}

fn area(a: [f32; 2], b: [f32; 2], c: [f32; 2]) -> f64 {
    let (a, b, c) = ([a[0] as f64, a[1] as f64], [b[0] as f64, b[1] as f64], [c[0] as f64, c[1] as f64]);
    0.5 * (a[0] * (b[1] - c[1]) + b[0] * (c[1] - a[1]) + c[0] * (a[1] - b[1])).abs()
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Negative-vote rate κ per match (`None` for a match in no voting triangle: a duplicate
/// position or a point of degenerate triangles only), or `None` overall when no triangle
/// votes or the triangulation fails (non-finite coordinates).
pub fn negative_vote_rates(matches: &[Match], eps_topo: f64) -> Option<Vec<Option<f64>>> {
    let n = matches.len();
    let verts: Vec<Vtx> = matches.iter().enumerate().map(|(idx, m)| Vtx { pos: Point2::new(m.query[0] as f64, m.query[1] as f64), idx }).collect();
    let tri: DelaunayTriangulation<Vtx> = DelaunayTriangulation::bulk_load(verts).ok()?;
    let mut faces = Vec::new();
    let mut ratios = Vec::new();
    for f in tri.inner_faces() {
        let [a, b, c] = f.vertices().map(|v| v.data().idx);
        let aq = area(matches[a].query, matches[b].query, matches[c].query);
        let am = area(matches[a].map, matches[b].map, matches[c].map);
        if aq > MIN_TRIANGLE_AREA && am > MIN_TRIANGLE_AREA {
            faces.push([a, b, c]);
            ratios.push(am / aq);
        }
    }
    if faces.is_empty() {
        return None;
    }
    let med = median(&mut ratios.clone());
    let mut bad = vec![0u32; n];
    let mut total = vec![0u32; n];
    for (f, r) in faces.iter().zip(&ratios) {
        let is_bad = (r - med).abs() / med > eps_topo;
        for &v in f {
            total[v] += 1;
            if is_bad {
                bad[v] += 1;
            }
        }
    }
    Some((0..n).map(|i| (total[i] > 0).then(|| bad[i] as f64 / (total[i] as f64 + VOTE_EPS))).collect())
}

/// Keep flags of the topology vote (no gate): κ < 0.5 (with the authors' ε in the
/// denominator, i.e. κ ≤ 0.5 of the paper), matches without votes kept; when fewer than
/// [`FALLBACK_MIN_KEPT`] survive, only the worst 10 % by κ are dropped (ties: later index
/// first, a stable order).
pub fn topology_keep(matches: &[Match], p: &TopologyParams) -> Vec<bool> {
    let n = matches.len();
    if n < TOPOLOGY_MIN_POINTS {
        return vec![true; n];
    }
    let Some(kappa) = negative_vote_rates(matches, p.eps_topo) else { return vec![true; n] };
    let keep: Vec<bool> = kappa.iter().map(|k| k.is_none_or(|k| k < KAPPA_MAX)).collect();
    if keep.iter().filter(|&&k| k).count() >= FALLBACK_MIN_KEPT {
        return keep;
    }
    let mut order: Vec<usize> = (0..n).collect();
    let rate = |i: usize| kappa[i].unwrap_or(0.0);
    order.sort_by(|&a, &b| rate(b).total_cmp(&rate(a)).then(b.cmp(&a)));
    let drop = (n as f64 * FALLBACK_DROP_SHARE) as usize;
    let mut keep = vec![true; n];
    for &i in order.iter().take(drop) {
        keep[i] = false;
    }
    keep
}

/// Topology voting with its gate (more than `min_matches` matches).
pub fn topology_vote(matches: &[Match], p: &TopologyParams) -> Vec<Match> {
    if !p.enabled || matches.len() <= p.min_matches {
        return matches.to_vec();
    }
    let keep = topology_keep(matches, p);
    matches.iter().zip(&keep).filter(|(_, &k)| k).map(|(m, _)| *m).collect()
}
