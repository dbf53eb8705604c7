//! CD-RAPS parts 2–3 (paper section III-E, Algorithm 2): reliability scoring of the Top-N
//! candidates, geographic consensus voting and the selection; plus the plain "most inliers"
//! selector of the ablation baseline.
//!
//! Positions are UTM `[E, N, h]` metres; consensus distances are horizontal (E, N).

use crate::pose::{PoseError, PoseEstimate};

/// Reliability weights (w_ret, w_in, w_err, w_unc) for (A_ret, N_in, E_err, U_unc) (paper
/// table and authors' code).
pub const WEIGHTS: [f64; 4] = [0.1, 0.2, 0.35, 0.35];
/// Reliability weights when A_ret is the weight-free backend's structural NCC: uniform, the
/// first setting of the paper's weight-sensitivity table (its Acc@20 there 89.23 % against the
/// default's 89.87 %). The paper's 0.1 on A_ret suits DINOv2 cosines, which differ little
/// between tiles of one search area; the NCC separates the true tile from decoys far more
/// (docs/benchmarks.md, session 8: on the 31 simulated scenes Acc@20 84.4 → 89.8 % exact and
/// 84.9 → 88.7 % noisy, replaying the selection over the same candidates).
pub const WEIGHTS_STRUCTURAL: [f64; 4] = [0.25, 0.25, 0.25, 0.25];
/// d_max, metres (paper table; authors' `voting_radius=20.0`).
pub const D_MAX_M: f64 = 20.0;
/// τ, minimum base reliability of a voter (paper table; authors' `neighbor_quality < 0.3`).
pub const TAU: f64 = 0.3;
/// ω_geo (paper table; authors' `current_bonus * 0.2`).
pub const OMEGA_GEO: f64 = 0.2;
/// ω_base (paper table; authors' `base_scores * 0.5`).
pub const OMEGA_BASE: f64 = 0.5;
/// At most this many voters count per candidate, in candidate (retrieval) order (authors'
/// `vote_count >= 5: break`).
pub const MAX_VOTERS: usize = 5;
/// Ranges below this count as all-equal in the min–max normalisation; every valid candidate
/// then scores 1 on that cue (authors' `d_range < 1e-6`).
pub const RANGE_EPS: f64 = 1e-6;

/// One Top-N candidate: a retrieved tile and what the pose stage made of it.
#[derive(Clone, Debug)]
pub struct Candidate {
    /// Index of the tile (retrieval rank or database index; only reported).
    pub tile: usize,
    /// A_ret: cosine similarity of the query and tile descriptors from retrieval.
    pub retrieval_score: f64,
    /// The refined pose with its cues (position, N_in, E_err, U_unc), or the gate it failed.
    pub outcome: Result<PoseEstimate, PoseError>,
}

impl Candidate {
    /// Camera centre `[E, N, h]` (metres) when the candidate passed the gates.
    pub fn position(&self) -> Option<[f64; 3]> {
        self.outcome.as_ref().ok().map(|e| e.centre)
    }

    /// The four raw cues (A_ret, N_in, E_err px, U_unc m) when the candidate passed the gates
    /// and all are finite.
    pub fn cues(&self) -> Option<[f64; 4]> {
        let e = self.outcome.as_ref().ok()?;
        let c = [self.retrieval_score, e.num_inliers as f64, e.reprojection_error_px, e.uncertainty_m];
        c.iter().all(|v| v.is_finite()).then_some(c)
    }
}

/// CD-RAPS settings. Defaults: the paper's table and the authors' code.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CdRapsParams {
    /// Use CD-RAPS; off: the candidate with the most PnP inliers (ablation baseline).
    pub enabled: bool,
    /// Weights of (A_ret, N_in, E_err, U_unc) with DINOv2 retrieval (the paper's).
    pub weights: [f64; 4],
    /// Weights of (A_ret, N_in, E_err, U_unc) with the weight-free retrieval backend, whose A_ret
    /// is a structural NCC ([`WEIGHTS_STRUCTURAL`]).
    pub weights_structural: [f64; 4],
    /// d_max, metres.
    pub d_max_m: f64,
    /// τ.
    pub tau: f64,
    /// ω_geo.
    pub omega_geo: f64,
    /// ω_base.
    pub omega_base: f64,
    /// Voters counted per candidate.
    pub max_voters: usize,
}

impl Default for CdRapsParams {
    fn default() -> Self {
        Self {
            enabled: true,
            weights: WEIGHTS,
            weights_structural: WEIGHTS_STRUCTURAL,
            d_max_m: D_MAX_M,
            tau: TAU,
            omega_geo: OMEGA_GEO,
            omega_base: OMEGA_BASE,
            max_voters: MAX_VOTERS,
        }
    }
}

/// Scores of one candidate (all `None`/0 for a candidate that failed a gate).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CandidateScore {
    /// Normalised cues in [0, 1], higher = more reliable (errors inverted).
    pub normalised: Option<[f64; 4]>,
    /// R_base.
    pub base: Option<f64>,
    /// C_geo, the distance-weighted sum of the voters' R_base.
    pub consensus: f64,
    /// Voters counted.
    pub voters: usize,
    /// R_total = R_base + min(ω_geo·C_geo, ω_base·R_base).
    pub total: Option<f64>,
}

/// The selected candidate.
#[derive(Clone, Debug, PartialEq)]
pub struct Selection {
    /// Index into the candidate slice.
    pub best: usize,
    /// Its camera centre `[E, N, h]`, metres.
    pub position: [f64; 3],
    /// Scores of every candidate (CD-RAPS; the baseline leaves them default).
    pub scores: Vec<CandidateScore>,
}

/// Min–max normalisation over the valid entries; inverted for errors; all-equal → 1.
fn normalise(vals: &[Option<f64>], invert: bool) -> Vec<Option<f64>> {
    let valid: Vec<f64> = vals.iter().flatten().copied().collect();
    if valid.is_empty() {
        return vec![None; vals.len()];
    }
    let lo = valid.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = valid.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let range = hi - lo;
    vals.iter()
        .map(|v| {
            v.map(|x| {
                if range < RANGE_EPS {
                    1.0
                } else if invert {
                    1.0 - (x - lo) / range
                } else {
                    (x - lo) / range
                }
            })
        })
        .collect()
}

/// Reliability scores and geographic consensus of every candidate (paper eqs. 13–15).
///
/// Cues are min–max normalised over the candidates that passed the gates (the authors
/// normalise A_ret over all candidates and skip values ≤ 0, which would score an exactly
/// zero error as the worst; we follow the paper). A voter is any other valid candidate within
/// `d_max` horizontally with R_base ≥ τ, the first `max_voters` in candidate order.
pub fn reliability_scores(candidates: &[Candidate], p: &CdRapsParams) -> Vec<CandidateScore> {
    let cues: Vec<Option<[f64; 4]>> = candidates.iter().map(|c| c.cues()).collect();
    let cols: Vec<Vec<Option<f64>>> = (0..4).map(|j| normalise(&cues.iter().map(|c| c.map(|c| c[j])).collect::<Vec<_>>(), j >= 2)).collect();
    let mut out: Vec<CandidateScore> = (0..candidates.len())
        .map(|i| {
            let n = cues[i].map(|_| [cols[0][i].unwrap_or(0.0), cols[1][i].unwrap_or(0.0), cols[2][i].unwrap_or(0.0), cols[3][i].unwrap_or(0.0)]);
            let base = n.map(|n| (0..4).map(|j| p.weights[j] * n[j]).sum::<f64>());
            CandidateScore { normalised: n, base, ..Default::default() }
        })
        .collect();
    for k in 0..candidates.len() {
        let (Some(bk), Some(lk)) = (out[k].base, candidates[k].position()) else { continue };
        let mut c_geo = 0.0;
        let mut voters = 0;
        for j in 0..candidates.len() {
            if voters >= p.max_voters {
                break;
            }
            if j == k {
                continue;
            }
            let (Some(bj), Some(lj)) = (out[j].base, candidates[j].position()) else { continue };
            let d = (lk[0] - lj[0]).hypot(lk[1] - lj[1]);
            if d < p.d_max_m && bj >= p.tau {
                c_geo += bj * (1.0 - d / p.d_max_m);
                voters += 1;
            }
        }
        out[k].consensus = c_geo;
        out[k].voters = voters;
        out[k].total = Some(bk + (p.omega_geo * c_geo).min(p.omega_base * bk));
    }
    out
}

/// CD-RAPS selection: the valid candidate with the highest R_total (first on ties). `None`
/// when no candidate passed the gates.
pub fn cd_raps(candidates: &[Candidate], p: &CdRapsParams) -> Option<Selection> {
    let scores = reliability_scores(candidates, p);
    let mut best: Option<(usize, f64)> = None;
    for (i, s) in scores.iter().enumerate() {
        if let Some(t) = s.total {
            if best.is_none_or(|(_, b)| t > b) {
                best = Some((i, t));
            }
        }
    }
    let (i, _) = best?;
    Some(Selection { best: i, position: candidates[i].position()?, scores })
}

/// Baseline: the valid candidate with the most PnP inliers (first on ties). `None` when no
/// candidate passed the gates.
pub fn most_inliers(candidates: &[Candidate]) -> Option<Selection> {
    let mut best: Option<(usize, usize)> = None;
    for (i, c) in candidates.iter().enumerate() {
        if let Ok(e) = &c.outcome {
            if best.is_none_or(|(_, b)| e.num_inliers > b) {
                best = Some((i, e.num_inliers));
            }
        }
    }
    let (i, _) = best?;
    Some(Selection { best: i, position: candidates[i].position()?, scores: vec![CandidateScore::default(); candidates.len()] })
}

/// CD-RAPS when `p.enabled`, else [`most_inliers`].
pub fn select(candidates: &[Candidate], p: &CdRapsParams) -> Option<Selection> {
    if p.enabled {
        cd_raps(candidates, p)
    } else {
        most_inliers(candidates)
    }
}
