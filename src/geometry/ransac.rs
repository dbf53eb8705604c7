//! A seeded RANSAC framework with MSAC scoring and local optimisation (LO-RANSAC).
//!
//! The hypothesis loop draws minimal samples with [`crate::util::rng::Rng`], so a run is
//! reproducible from [`RansacParams::seed`]. Hypotheses are scored with the MSAC cost
//! `Σ min(r², t²)` (Torr & Zisserman 2000): unlike plain inlier counting it prefers the model
//! that fits its inliers tighter. Whenever a hypothesis beats the best so far, a local
//! optimisation runs (Chum, Matas & Kittler 2003, "LO-RANSAC"): an inner RANSAC over
//! non-minimal samples of the current inliers, each followed by iterative least squares with a
//! threshold shrinking from `lo_threshold_factor · t` to `t`. The final model is refit on its
//! inliers until the inlier set stops changing.

use crate::util::rng::Rng;

/// Iterations of the LO inner RANSAC (Chum et al. 2003 use 10).
pub const LO_INNER_ITERATIONS: usize = 10;
/// Inner-sample size cap of LO, in multiples of the minimal sample (Chum et al. 2003: 12 data
/// for 4-point problems, i.e. 3 minimal samples) — larger samples average the noise better.
pub const LO_SAMPLE_FACTOR: usize = 3;
/// Steps of the iterative least squares inside LO (Chum et al. 2003: 4).
pub const LO_ILS_STEPS: usize = 4;
/// Threshold multiplier at the first step of the iterative least squares (Chum et al. 2003).
pub const LO_THRESHOLD_FACTOR: f64 = 2.0;
/// Cap on the data of one least-squares fit inside LO, in multiples of the minimal sample
/// (Lebeda, Matas & Chum 2012, "Fixing the locally optimized RANSAC": 7·m random inliers);
/// LO only has to find the inlier set, the final refit uses all inliers.
pub const LO_FIT_CAP_FACTOR: usize = 7;
/// Final refits on the inlier set; it settles in one or two on real data.
pub const FINAL_REFITS: usize = 3;
/// Seed of the local optimisation that follows each caller start ([`ransac_from`]): fixed, so
/// a start's refinement does not depend on the run's seed.
pub const START_LO_SEED: u64 = 0x5EED_57A7;
/// Cap on draws that hit a degenerate sample, as a multiple of `max_iterations`, so an input
/// that is degenerate everywhere terminates.
pub const DEGENERATE_DRAW_FACTOR: usize = 10;

/// A model family that RANSAC can estimate.
///
/// Indices passed in refer to the estimator's own data (`0..num_data()`).
pub trait Estimator {
    /// The estimated model.
    type Model: Clone;
    /// Minimal sample size (4 for a homography, 3 for P3P).
    fn sample_size(&self) -> usize;
    /// Number of data (correspondences).
    fn num_data(&self) -> usize;
    /// Models through a minimal sample, pushed onto `out` (P3P can give up to 4).
    fn fit_minimal(&self, sample: &[usize], out: &mut Vec<Self::Model>);
    /// A least-squares model through `data` (at least `sample_size()` indices), starting from
    /// `init` where the fit is iterative. `None` when the data do not determine a model.
    fn fit_nonminimal(&self, data: &[usize], init: &Self::Model) -> Option<Self::Model>;
    /// Squared residual of datum `i` under `model`, in the units of the threshold squared
    /// (pixels² for both estimators here). Infinite where the model cannot explain the datum
    /// (a point behind the camera).
    fn residual_sq(&self, model: &Self::Model, i: usize) -> f64;
    /// Cost of one minimal fit in units of one residual evaluation (for the SPRT threshold;
    /// only its order of magnitude matters).
    fn model_cost(&self) -> f64 {
        200.0
    }
    /// Prior probability that a datum agrees with a random model within `threshold` (the
    /// initial SPRT δ): for image-space residuals the area of the threshold disc over the area
    /// the residual target spreads over.
    fn random_consistency(&self, _threshold: f64) -> f64 {
        SPRT_DELTA0
    }
    /// Average number of models per minimal sample (for the SPRT threshold).
    fn models_per_sample(&self) -> f64 {
        1.0
    }
    /// Cheap test that rejects a minimal sample before fitting (collinear points, ...).
    fn sample_is_degenerate(&self, _sample: &[usize]) -> bool {
        false
    }
}

/// RANSAC settings.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RansacParams {
    /// Inlier threshold on the residual (pixels).
    pub threshold: f64,
    /// Upper bound on hypothesis iterations.
    pub max_iterations: usize,
    /// Probability of having drawn at least one all-inlier sample when the adaptive stopping
    /// rule ends the loop, in (0, 1).
    pub confidence: f64,
    /// Seed of the sampler.
    pub seed: u64,
    /// Run the local optimisation on every new best hypothesis.
    pub local_optimisation: bool,
    /// Verify hypotheses with Wald's sequential probability ratio test (Chum & Matas 2008,
    /// "Optimal randomized RANSAC"): a hypothesis is abandoned as soon as the data seen so far
    /// make it unlikely to be good, so bad hypotheses cost a few residuals instead of all. The
    /// stopping rule accounts for the good hypotheses the test may reject.
    pub sprt: bool,
    /// Fewest inliers a model needs to be returned (raised to the minimal sample size): a
    /// hypothesis always explains its own sample, so the sample size alone proves nothing.
    pub min_inliers: usize,
    /// Draw random minimal samples after the caller's starts ([`ransac_from`]); off: only the
    /// starts and their local optimisation (deterministic, no use of `seed` but LO's fixed one).
    #[serde(default = "crate::util::default_true")]
    pub random_samples: bool,
}

impl Default for RansacParams {
    fn default() -> Self {
        Self { threshold: 3.0, max_iterations: 2000, confidence: 0.999, seed: 0, local_optimisation: true, sprt: true, min_inliers: 0, random_samples: true }
    }
}

/// Why RANSAC found no model.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RansacError {
    /// Fewer data than a minimal sample.
    #[error("RANSAC needs at least {needed} data, found {found}")]
    TooFewData {
        /// Minimal sample size.
        needed: usize,
        /// Data given.
        found: usize,
    },
    /// A parameter is out of range.
    #[error("RANSAC parameter {field} = {value} is out of range ({expected})")]
    InvalidParams {
        /// Field name in [`RansacParams`].
        field: &'static str,
        /// Value found.
        value: f64,
        /// The valid range.
        expected: &'static str,
    },
    /// Every drawn sample was degenerate.
    #[error("all {draws} drawn samples were degenerate (collinear or duplicate data)")]
    AllSamplesDegenerate {
        /// Samples drawn.
        draws: usize,
    },
    /// No hypothesis had enough inliers.
    #[error("no model with at least {needed} inliers after {iterations} iterations")]
    NoModel {
        /// Hypothesis iterations run.
        iterations: usize,
        /// Inliers required (`max(min_inliers, sample size)`).
        needed: usize,
    },
}

/// The best model and its support.
#[derive(Clone, Debug)]
pub struct RansacResult<M> {
    /// The model, refit on its inliers.
    pub model: M,
    /// Inlier flag per datum (residual below the threshold).
    pub inliers: Vec<bool>,
    /// Number of inliers.
    pub num_inliers: usize,
    /// MSAC cost of the model, `Σ min(r², t²)` (pixels²).
    pub cost: f64,
    /// Hypothesis iterations run.
    pub iterations: usize,
}

/// MSAC cost and inlier count of `model` at squared threshold `t2`.
fn score<E: Estimator>(est: &E, model: &E::Model, t2: f64) -> (f64, usize) {
    let mut cost = 0.0;
    let mut n = 0;
    for i in 0..est.num_data() {
        let r = est.residual_sq(model, i);
        if r < t2 {
            cost += r;
            n += 1;
        } else {
            cost += t2;
        }
    }
    (cost, n)
}

fn inlier_indices<E: Estimator>(est: &E, model: &E::Model, t2: f64, out: &mut Vec<usize>) {
    out.clear();
    for i in 0..est.num_data() {
        if est.residual_sq(model, i) < t2 {
            out.push(i);
        }
    }
}

/// `k` distinct indices from `0..n` by rejection (k is tiny next to n).
fn draw_sample(rng: &mut Rng, n: usize, k: usize, out: &mut Vec<usize>) {
    out.clear();
    while out.len() < k {
        let j = rng.below(n);
        if !out.contains(&j) {
            out.push(j);
        }
    }
}

/// Iterations needed for `confidence` at inlier ratio `w` with samples of size `m`, when a
/// good model survives verification with probability `pass`.
fn needed_iterations_sprt(confidence: f64, w: f64, m: usize, pass: f64, cap: usize) -> usize {
    let p_good = w.powi(m as i32) * pass;
    if p_good <= 0.0 {
        return cap;
    }
    if p_good >= 1.0 {
        return 1;
    }
    let n = (1.0 - confidence).ln() / (1.0 - p_good).ln();
    if !n.is_finite() || n > cap as f64 {
        cap
    } else {
        n.ceil().max(1.0) as usize
    }
}

/// Default initial SPRT estimate of δ, the share of data consistent with a bad model (Chum &
/// Matas 2008 start from a small value and re-estimate it from the rejected models; an
/// underestimate only makes the test slower, never wrong).
pub const SPRT_DELTA0: f64 = 0.01;
/// Initial SPRT ε, the inlier share of a good model, before any model is verified (the USAC
/// framework of Raguram et al. 2013 starts at 0.1); replaced by the best model's share.
pub const SPRT_EPS0: f64 = 0.1;
/// Floor of the ε and δ estimates, keeping the logarithms finite.
const SPRT_MIN_RATE: f64 = 1e-4;

/// Wald's SPRT state: ε (inlier share of a good model, from the best model so far), δ (share
/// consistent with a bad model, from the rejected ones) and the decision threshold A.
struct Sprt {
    enabled: bool,
    eps: f64,
    delta: f64,
    ln_a: f64,
    a: f64,
    log_consistent: f64,
    log_inconsistent: f64,
    /// Running totals over rejected models, for δ.
    bad_tested: f64,
    bad_consistent: f64,
    t_m: f64,
    m_s: f64,
}

impl Sprt {
    fn new(enabled: bool, eps: f64, delta: f64, t_m: f64, m_s: f64) -> Self {
        let mut s = Self {
            enabled,
            eps,
            delta,
            ln_a: f64::INFINITY,
            a: f64::INFINITY,
            log_consistent: 0.0,
            log_inconsistent: 0.0,
            bad_tested: 0.0,
            bad_consistent: 0.0,
            t_m,
            m_s,
        };
        s.update(eps, delta);
        s
    }

    /// Recompute A from ε and δ (A* = t_M·C/m_S + 1 + ln A*, by fixed-point iteration).
    fn update(&mut self, eps: f64, delta: f64) {
        self.eps = eps.clamp(SPRT_MIN_RATE, 1.0 - SPRT_MIN_RATE);
        self.delta = delta.clamp(SPRT_MIN_RATE, 1.0 - SPRT_MIN_RATE);
        if !self.enabled || self.delta >= self.eps {
            // The test cannot tell good from bad models: verify everything fully.
            self.ln_a = f64::INFINITY;
            self.a = f64::INFINITY;
            return;
        }
        let (e, d) = (self.eps, self.delta);
        let c = (1.0 - d) * ((1.0 - d) / (1.0 - e)).ln() + d * (d / e).ln();
        let k = self.t_m * c / self.m_s + 1.0;
        let mut a = k;
        for _ in 0..10 {
            a = k + a.ln();
        }
        self.a = a;
        self.ln_a = a.ln();
        self.log_consistent = (d / e).ln();
        self.log_inconsistent = ((1.0 - d) / (1.0 - e)).ln();
    }

    /// Probability that a good model passes the test (≈ 1 − 1/A).
    fn pass_probability(&self) -> f64 {
        if self.a.is_finite() {
            (1.0 - 1.0 / self.a).max(0.0)
        } else {
            1.0
        }
    }
}

enum Verdict {
    /// Rejected by the SPRT.
    Rejected,
    /// Its MSAC cost already exceeds the best one.
    NotBetter,
    /// Fully scored: MSAC cost and inlier count.
    Scored(f64, usize),
}

/// Score `model` over the data in `order`, stopping early when the SPRT rejects it or its
/// partial MSAC cost passes `best_cost` (which makes the early stop exact).
fn verify<E: Estimator>(est: &E, model: &E::Model, t2: f64, order: &[usize], best_cost: f64, sprt: &mut Sprt) -> Verdict {
    let mut cost = 0.0;
    let mut n = 0usize;
    let mut log_lambda = 0.0;
    for (tested, &i) in order.iter().enumerate() {
        let r = est.residual_sq(model, i);
        if r < t2 {
            cost += r;
            n += 1;
            log_lambda += sprt.log_consistent;
        } else {
            cost += t2;
            log_lambda += sprt.log_inconsistent;
        }
        if log_lambda > sprt.ln_a {
            sprt.bad_tested += (tested + 1) as f64;
            sprt.bad_consistent += n as f64;
            return Verdict::Rejected;
        }
        if cost > best_cost {
            return Verdict::NotBetter;
        }
    }
    Verdict::Scored(cost, n)
}

struct Best<M> {
    model: M,
    cost: f64,
    n: usize,
}

/// Local optimisation: inner RANSAC on non-minimal samples of the inliers, each followed by
/// iterative least squares with a shrinking threshold. Returns an improved model, if any.
fn local_optimisation<E: Estimator>(est: &E, best: &Best<E::Model>, t: f64, rng: &mut Rng) -> Option<Best<E::Model>> {
    let m = est.sample_size();
    let t2 = t * t;
    let mut inl = Vec::new();
    inlier_indices(est, &best.model, t2, &mut inl);
    if inl.len() <= m {
        return None;
    }
    let mut out: Option<Best<E::Model>> = None;
    let mut cur_cost = best.cost;
    let mut sample = Vec::new();
    let s_lo = (inl.len() / 2).min(LO_SAMPLE_FACTOR * m).max(m);
    for _ in 0..LO_INNER_ITERATIONS {
        draw_sample(rng, inl.len(), s_lo, &mut sample);
        let data: Vec<usize> = sample.iter().map(|&j| inl[j]).collect();
        let Some(mut model) = est.fit_nonminimal(&data, &best.model) else { continue };
        // Iterative least squares, threshold from LO_THRESHOLD_FACTOR·t down to t.
        let mut set = Vec::new();
        for step in 0..LO_ILS_STEPS {
            let f = LO_THRESHOLD_FACTOR - (LO_THRESHOLD_FACTOR - 1.0) * step as f64 / (LO_ILS_STEPS - 1) as f64;
            inlier_indices(est, &model, (f * t) * (f * t), &mut set);
            if set.len() < m {
                break;
            }
            let cap = LO_FIT_CAP_FACTOR * m;
            if set.len() > cap {
                // Partial Fisher–Yates: a random `cap`-subset at the front.
                for i in 0..cap {
                    let j = i + rng.below(set.len() - i);
                    set.swap(i, j);
                }
                set.truncate(cap);
            }
            match est.fit_nonminimal(&set, &model) {
                Some(next) => model = next,
                None => break,
            }
        }
        let (c, n) = score(est, &model, t2);
        if c < cur_cost && n >= m {
            cur_cost = c;
            out = Some(Best { model, cost: c, n });
        }
    }
    out
}

/// A hypothesis that beat the best so far (a caller's start or a random sample's model): its
/// local optimisation when on, then the SPRT's ε and δ and the adaptive iteration limit from
/// it. Returns the new best and the limit.
fn adopt<E: Estimator>(est: &E, cand: Best<E::Model>, params: &RansacParams, sprt: &mut Sprt, rng: &mut Rng) -> (Best<E::Model>, usize) {
    let (m, n) = (est.sample_size(), est.num_data());
    let mut cand = cand;
    if params.local_optimisation {
        if let Some(lo) = local_optimisation(est, &cand, params.threshold, rng) {
            cand = lo;
        }
    }
    // New ε from the best model, δ from the rejected ones so far.
    let delta = if sprt.bad_tested > 0.0 { sprt.bad_consistent / sprt.bad_tested } else { sprt.delta };
    // ε never drops below ε₀: a chance model with a handful of inliers would otherwise
    // make the test toothless until the good model turns up. The test still passes
    // good models down to about a third of ε₀ inliers (the log-likelihood drift
    // `w·ln(δ/ε) + (1−w)·ln((1−δ)/(1−ε))` stays negative), and below that share RANSAC's
    // iteration budget would not find the model anyway.
    sprt.update((cand.n as f64 / n as f64).max(SPRT_EPS0), delta);
    let limit = needed_iterations_sprt(params.confidence, cand.n as f64 / n as f64, m, sprt.pass_probability(), params.max_iterations);
    (cand, limit)
}

/// Robustly estimate a model from the estimator's data.
///
/// Deterministic given `params.seed`. Errors: fewer data than a minimal sample, parameters out
/// of range, every sample degenerate, or no hypothesis with a minimal set of inliers.
pub fn ransac<E: Estimator>(est: &E, params: &RansacParams) -> Result<RansacResult<E::Model>, RansacError> {
    ransac_from(est, params, &[])
}

/// [`ransac`] that scores `starts` (models from the caller: an upstream estimate, or models
/// the data vote for) before drawing any sample, each followed by the local optimisation with
/// a fixed sampler ([`START_LO_SEED`]), so a start that is the best model makes the result
/// independent of `params.seed`; a good start also lowers the adaptive iteration limit.
/// Random samples still run and replace a start that they beat.
pub fn ransac_from<E: Estimator>(est: &E, params: &RansacParams, starts: &[E::Model]) -> Result<RansacResult<E::Model>, RansacError> {
    let m = est.sample_size();
    let n = est.num_data();
    if !(params.threshold.is_finite() && params.threshold > 0.0) {
        return Err(RansacError::InvalidParams { field: "threshold", value: params.threshold, expected: "finite and > 0" });
    }
    if !(params.confidence > 0.0 && params.confidence < 1.0) {
        return Err(RansacError::InvalidParams { field: "confidence", value: params.confidence, expected: "in (0, 1)" });
    }
    if params.max_iterations == 0 {
        return Err(RansacError::InvalidParams { field: "max_iterations", value: 0.0, expected: ">= 1" });
    }
    if n < m {
        return Err(RansacError::TooFewData { needed: m, found: n });
    }
    let t = params.threshold;
    let t2 = t * t;
    let need = params.min_inliers.max(m);
    let mut rng = Rng::new(params.seed);
    let mut best: Option<Best<E::Model>> = None;
    let mut sample = Vec::with_capacity(m);
    let mut models = Vec::new();
    let mut limit = params.max_iterations;
    let mut iterations = 0;
    let mut draws = 0;
    let max_draws = params.max_iterations.saturating_mul(DEGENERATE_DRAW_FACTOR);
    // Verification order: one random permutation, so data sorted by the caller (by
    // confidence, say) do not bias the sequential test.
    let order = {
        let mut o: Vec<usize> = (0..n).collect();
        for i in (1..n).rev() {
            o.swap(i, rng.below(i + 1));
        }
        o
    };
    let mut sprt = Sprt::new(params.sprt, SPRT_EPS0, est.random_consistency(t), est.model_cost(), est.models_per_sample());
    let mut start_rng = Rng::new(START_LO_SEED);
    for model in starts {
        // Scored in full (no sequential test): a start is one model, not one of many draws.
        let (c, k) = score(est, model, t2);
        let best_cost = best.as_ref().map_or(f64::INFINITY, |b| b.cost);
        if k < need || c >= best_cost {
            continue;
        }
        let (cand, l) = adopt(est, Best { model: model.clone(), cost: c, n: k }, params, &mut sprt, &mut start_rng);
        limit = l;
        best = Some(cand);
    }
    if !params.random_samples {
        limit = 0;
    }
    while iterations < limit {
        if draws >= max_draws {
            break;
        }
        draws += 1;
        draw_sample(&mut rng, n, m, &mut sample);
        if est.sample_is_degenerate(&sample) {
            continue;
        }
        iterations += 1;
        models.clear();
        est.fit_minimal(&sample, &mut models);
        for model in models.drain(..) {
            let best_cost = best.as_ref().map_or(f64::INFINITY, |b| b.cost);
            let (c, k) = match verify(est, &model, t2, &order, best_cost, &mut sprt) {
                Verdict::Scored(c, k) => (c, k),
                Verdict::Rejected | Verdict::NotBetter => continue,
            };
            if k < need || c >= best_cost {
                continue;
            }
            let (cand, l) = adopt(est, Best { model, cost: c, n: k }, params, &mut sprt, &mut rng);
            limit = l;
            best = Some(cand);
        }
    }
    let Some(mut best) = best else {
        if iterations == 0 && params.random_samples {
            return Err(RansacError::AllSamplesDegenerate { draws });
        }
        return Err(RansacError::NoModel { iterations, needed: need });
    };
    // Final refits on the inlier set (kept only when the MSAC cost does not grow).
    let mut inl = Vec::new();
    for _ in 0..FINAL_REFITS {
        inlier_indices(est, &best.model, t2, &mut inl);
        if inl.len() < m {
            break;
        }
        let Some(model) = est.fit_nonminimal(&inl, &best.model) else { break };
        let (c, k) = score(est, &model, t2);
        if k < need || c > best.cost {
            break;
        }
        let same = k == inl.len() && c == best.cost;
        best = Best { model, cost: c, n: k };
        if same {
            break;
        }
    }
    let inliers: Vec<bool> = (0..n).map(|i| est.residual_sq(&best.model, i) < t2).collect();
    let num_inliers = inliers.iter().filter(|&&b| b).count();
    if num_inliers < need {
        return Err(RansacError::NoModel { iterations, needed: need });
    }
    Ok(RansacResult { model: best.model, inliers, num_inliers, cost: best.cost, iterations })
}

/// Iterations needed for `confidence` at inlier ratio `w` with samples of size `m`.
#[cfg(test)]
fn needed_iterations(confidence: f64, w: f64, m: usize, cap: usize) -> usize {
    needed_iterations_sprt(confidence, w, m, 1.0, cap)
}

#[cfg(test)]
mod tests {
    use super::needed_iterations;
    #[test]
    fn adaptive_iterations() {
        assert_eq!(needed_iterations(0.99, 1.0, 4, 1000), 1);
        assert_eq!(needed_iterations(0.99, 0.0, 4, 1000), 1000);
        // 50 % inliers, 4-point samples, 99 %: ln(0.01)/ln(1-1/16) = 71.4
        assert_eq!(needed_iterations(0.99, 0.5, 4, 1000), 72);
    }
}
