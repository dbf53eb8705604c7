//! Sparse matches from RoMa's dense warp: the reference's `RegressionMatcher.sample` in its
//! default "threshold_balanced" mode (romatch/models/matcher.py, romatch/utils/kde.py, the
//! RoMa_minima copy SCC-Loc runs), and `to_pixel_coordinates`.
//!
//! Steps, as the reference:
//! 1. certainties above [`SAMPLE_THRESH`] are set to 1 (every confident match is equally good);
//! 2. `min(4·num, n)` candidates are drawn by certainty, multinomial *without* replacement;
//! 3. the Gaussian kernel density (std [`KDE_STD`]) of every candidate among the candidates is
//!    computed in the 4-d normalised match space `(xA, yA, xB, yB)` — on the GPU
//!    ([`crate::gpu::kde`], f32; the reference casts to f16 first);
//! 4. `num` of the candidates are drawn without replacement with weight `1 / (density + 1)`,
//!    and weight [`SPARSE_WEIGHT`] where the density is below [`MIN_DENSITY`] (isolated
//!    matches are almost never taken), which flattens the spatial density of the result.
//!
//! Weighted sampling without replacement is exact (Efraimidis–Spirakis keys `ln(u) / w`,
//! the `k` largest), with the crate's seeded [`Rng`]: the same seed gives the same matches.
//! It cannot reproduce torch's random stream; the distribution is the same as
//! `torch.multinomial(w, k, replacement=False)` (successive draws proportional to the remaining
//! weights). Like torch, when fewer than `k` weights are positive, the zero-weight entries fill
//! the rest (here in uniformly random order).

use thiserror::Error;

use crate::cpu;
use crate::gpu::{kde, GpuContext, GpuError, Tensor};
use crate::matching::Match;
use crate::util::rng::Rng;

/// Matches SCC-Loc samples per image pair (FloralHercules/SCC-Loc
/// Matching_Models/MINIMA/MINIMA_match1.py: `roma_model.sample(warp, certainty, num=3000)`).
pub const SCC_LOC_NUM_MATCHES: usize = 3000;
/// Certainty above which a match counts as certain (set to 1) before sampling
/// (matcher.py `RegressionMatcher.__init__`: `self.sample_thresh = 0.05`).
pub const SAMPLE_THRESH: f32 = 0.05;
/// Candidates drawn per requested match in balanced mode (matcher.py `sample`:
/// `expansion_factor = 4 if "balanced" in self.sample_mode else 1`).
pub const BALANCED_EXPANSION: usize = 4;
/// Standard deviation of the Gaussian density kernel, in normalised coordinates (matcher.py
/// `sample`: `kde(good_matches, std=0.1)`).
pub const KDE_STD: f32 = 0.1;
/// Density below which a candidate is treated as isolated (matcher.py `sample`:
/// `p[density < 10] = 1e-7`, "should have at least 10 perfect neighbours").
pub const MIN_DENSITY: f32 = 10.0;
/// Balancing weight of isolated candidates (matcher.py `sample`: `1e-7`).
pub const SPARSE_WEIGHT: f64 = 1e-7;

/// Parameters of [`sample`]; `Default` is the reference's "threshold_balanced" mode with
/// SCC-Loc's 3000 matches.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct SampleParams {
    /// Matches to return ([`SCC_LOC_NUM_MATCHES`]; the reference's own default is 10000).
    pub num: usize,
    /// Certainties above this are set to 1 first ([`SAMPLE_THRESH`]); `None` keeps them
    /// (a sample mode without "threshold").
    pub threshold: Option<f32>,
    /// Density balancing (mode "balanced"); without it the first draw of `num` candidates by
    /// certainty is the result.
    pub balanced: bool,
    /// Candidates per requested match when balanced ([`BALANCED_EXPANSION`]).
    pub expansion: usize,
    /// Density kernel std, normalised coordinates ([`KDE_STD`]).
    pub kde_std: f32,
    /// Density under which a candidate gets [`SampleParams::sparse_weight`] ([`MIN_DENSITY`]).
    pub min_density: f32,
    /// Weight of the isolated candidates ([`SPARSE_WEIGHT`]).
    pub sparse_weight: f64,
}

impl Default for SampleParams {
    fn default() -> Self {
        Self {
            num: SCC_LOC_NUM_MATCHES,
            threshold: Some(SAMPLE_THRESH),
            balanced: true,
            expansion: BALANCED_EXPANSION,
            kde_std: KDE_STD,
            min_density: MIN_DENSITY,
            sparse_weight: SPARSE_WEIGHT,
        }
    }
}

/// The sampled matches, in draw order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SampledMatches {
    /// `(xA, yA, xB, yB)` in normalised coordinates ([−1, 1], align_corners = false: −1 is the
    /// left/top edge of the image, +1 the right/bottom edge).
    pub matches: Vec<[f32; 4]>,
    /// Certainty of each match *after* the threshold (1 for every certainty above it), as the
    /// reference returns it.
    pub certainty: Vec<f32>,
    /// Index of each match in the input (row of the flattened warp).
    pub index: Vec<usize>,
}

impl SampledMatches {
    /// Number of matches.
    pub fn len(&self) -> usize {
        self.matches.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.matches.is_empty()
    }

    /// The matches in pixel coordinates of the original images ([`to_pixel_coordinates`]):
    /// `query` in image A (`size_a` = width, height in pixels), `map` in image B.
    pub fn to_matches(&self, size_a: [usize; 2], size_b: [usize; 2]) -> Vec<Match> {
        self.matches
            .iter()
            .zip(&self.certainty)
            .map(|(m, &c)| {
                let p = to_pixel_coordinates(*m, size_a, size_b);
                Match { query: [p[0], p[1]], map: [p[2], p[3]], confidence: c }
            })
            .collect()
    }
}

/// What can be wrong with the input of [`sample`].
#[derive(Debug, Error)]
pub enum SampleError {
    /// The warp and the certainty have different lengths.
    #[error("warp has {warp_values} values ({matches} matches of 4), certainty has {certainty} values; expected one certainty per match")]
    Shape {
        /// Values in the warp.
        warp_values: usize,
        /// Whole matches in the warp (`warp_values / 4`).
        matches: usize,
        /// Values in the certainty.
        certainty: usize,
    },
    /// Nothing to sample from.
    #[error("empty warp: no matches to sample from")]
    Empty,
    /// A certainty that is negative or not finite.
    #[error("certainty[{index}] = {value} is not a finite value >= 0")]
    InvalidCertainty {
        /// Position in the flattened certainty.
        index: usize,
        /// The value.
        value: f32,
    },
    /// A warp coordinate that is not finite.
    #[error("warp[{index}] coordinate {coord} = {value} is not finite")]
    InvalidMatch {
        /// Match (row of the flattened warp).
        index: usize,
        /// Coordinate 0..4 (xA, yA, xB, yB).
        coord: usize,
        /// The value.
        value: f32,
    },
    /// Every certainty is zero: there is no distribution to draw from.
    #[error("all {n} certainties are zero: nothing to sample (the images do not match)")]
    NoCertainty {
        /// Number of matches.
        n: usize,
    },
    /// A parameter out of range.
    #[error("sampling parameter {field} = {value}: {expected}")]
    Params {
        /// Field of [`SampleParams`].
        field: &'static str,
        /// Its value.
        value: String,
        /// What it must be.
        expected: &'static str,
    },
    /// The density function returned the wrong number of values.
    #[error("density returned {found} values for {expected} candidates")]
    Density {
        /// Candidates.
        expected: usize,
        /// Values returned.
        found: usize,
    },
    /// The GPU density failed.
    #[error("match-sampling density on the GPU: {0}")]
    Gpu(#[from] GpuError),
}

/// Balanced sampling of `params.num` matches from a dense warp, with the density on the GPU.
///
/// `warp` holds `(xA, yA, xB, yB)` per match, normalised (the reference's `[H, W, 4]` or
/// symmetric `[H, 2W, 4]` warp, flattened row-major); `certainty` one value ≥ 0 per match (the
/// reference's sigmoid certainty, flattened the same way). Returns `min(num, n)` distinct
/// matches. `num = 0` gives an empty result; an empty warp or an all-zero certainty is an error.
pub fn sample(ctx: &GpuContext, warp: &[f32], certainty: &[f32], params: &SampleParams, rng: &mut Rng) -> Result<SampledMatches, SampleError> {
    sample_with(warp, certainty, params, rng, |pts, std| {
        let x = Tensor::from_f32(ctx, "sample candidates", &[pts.len() / 4, 4], pts)?;
        Ok(kde::kde(ctx, &x, std)?.to_f32(ctx)?)
    })
}

/// [`sample`] with the density from the CPU reference ([`crate::cpu::kde`], f64
/// accumulation): no GPU, quadratic in the candidates on one core.
pub fn sample_cpu(warp: &[f32], certainty: &[f32], params: &SampleParams, rng: &mut Rng) -> Result<SampledMatches, SampleError> {
    sample_with(warp, certainty, params, rng, |pts, std| Ok(cpu::kde::kde(pts, 4, std)))
}

fn check_params(p: &SampleParams) -> Result<(), SampleError> {
    let bad = |field, value: String, expected| Err(SampleError::Params { field, value, expected });
    if p.expansion == 0 {
        return bad("expansion", p.expansion.to_string(), "at least 1");
    }
    if !(p.kde_std.is_finite() && p.kde_std > 0.0) {
        return bad("kde_std", p.kde_std.to_string(), "finite and > 0");
    }
    if p.min_density.is_nan() {
        return bad("min_density", p.min_density.to_string(), "a number");
    }
    if !(p.sparse_weight.is_finite() && p.sparse_weight >= 0.0) {
        return bad("sparse_weight", p.sparse_weight.to_string(), "finite and >= 0");
    }
    if let Some(t) = p.threshold {
        if t.is_nan() {
            return bad("threshold", t.to_string(), "a number");
        }
    }
    Ok(())
}

/// [`sample`] with the density computed by `density(points [m·4], std) -> [m]`.
pub fn sample_with(
    warp: &[f32],
    certainty: &[f32],
    params: &SampleParams,
    rng: &mut Rng,
    density: impl FnOnce(&[f32], f32) -> Result<Vec<f32>, SampleError>,
) -> Result<SampledMatches, SampleError> {
    check_params(params)?;
    let n = certainty.len();
    if warp.len() != 4 * n {
        return Err(SampleError::Shape { warp_values: warp.len(), matches: warp.len() / 4, certainty: n });
    }
    if n == 0 {
        return Err(SampleError::Empty);
    }
    if let Some((index, &value)) = certainty.iter().enumerate().find(|(_, c)| !(c.is_finite() && **c >= 0.0)) {
        return Err(SampleError::InvalidCertainty { index, value });
    }
    if let Some(i) = warp.iter().position(|v| !v.is_finite()) {
        return Err(SampleError::InvalidMatch { index: i / 4, coord: i % 4, value: warp[i] });
    }
    if certainty.iter().all(|&c| c == 0.0) {
        return Err(SampleError::NoCertainty { n });
    }
    if params.num == 0 {
        return Ok(SampledMatches::default());
    }
    let cert: Vec<f32> = match params.threshold {
        Some(t) => certainty.iter().map(|&c| if c > t { 1.0 } else { c }).collect(),
        None => certainty.to_vec(),
    };
    let expansion = if params.balanced { params.expansion } else { 1 };
    let weights: Vec<f64> = cert.iter().map(|&c| c as f64).collect();
    let good = weighted_sample_without_replacement(&weights, params.num.saturating_mul(expansion).min(n), rng);
    if !params.balanced {
        return Ok(gather(warp, &cert, &good));
    }
    let pts: Vec<f32> = good.iter().flat_map(|&i| warp[4 * i..4 * i + 4].iter().copied()).collect();
    let dens = density(&pts, params.kde_std)?;
    if dens.len() != good.len() {
        return Err(SampleError::Density { expected: good.len(), found: dens.len() });
    }
    let p: Vec<f64> = dens.iter().map(|&d| if d < params.min_density { params.sparse_weight } else { 1.0 / (d as f64 + 1.0) }).collect();
    let chosen = weighted_sample_without_replacement(&p, params.num.min(good.len()), rng);
    let idx: Vec<usize> = chosen.iter().map(|&j| good[j]).collect();
    Ok(gather(warp, &cert, &idx))
}

fn gather(warp: &[f32], cert: &[f32], idx: &[usize]) -> SampledMatches {
    SampledMatches {
        matches: idx.iter().map(|&i| [warp[4 * i], warp[4 * i + 1], warp[4 * i + 2], warp[4 * i + 3]]).collect(),
        certainty: idx.iter().map(|&i| cert[i]).collect(),
        index: idx.to_vec(),
    }
}

/// `k` distinct indices of `weights` (clamped to its length) drawn without replacement, each
/// draw proportional to the weights not yet drawn (Efraimidis–Spirakis: the `k` largest keys
/// `ln(u) / w`, `u` uniform in (0, 1]), in draw order. Entries with weight 0 come only after
/// every positive one, in uniformly random order (torch.multinomial also fills with them).
/// Weights must be finite and ≥ 0 (others are treated as 0).
pub fn weighted_sample_without_replacement(weights: &[f64], k: usize, rng: &mut Rng) -> Vec<usize> {
    let k = k.min(weights.len());
    if k == 0 {
        return Vec::new();
    }
    let mut keyed: Vec<(f64, usize)> = Vec::with_capacity(weights.len());
    let mut zeros = Vec::new();
    for (i, &w) in weights.iter().enumerate() {
        if w > 0.0 && w.is_finite() {
            let u = 1.0 - rng.next_f64(); // (0, 1]
            keyed.push((u.ln() / w, i));
        } else {
            zeros.push(i);
        }
    }
    let desc = |a: &(f64, usize), b: &(f64, usize)| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1));
    if keyed.len() > k {
        keyed.select_nth_unstable_by(k - 1, desc);
        keyed.truncate(k);
    }
    keyed.sort_unstable_by(desc);
    let mut out: Vec<usize> = keyed.into_iter().map(|(_, i)| i).collect();
    if out.len() < k {
        let fill = rng.sample_indices(zeros.len(), k - out.len());
        out.extend(fill.into_iter().map(|j| zeros[j]));
    }
    out
}

/// Normalised match `(xA, yA, xB, yB)` to pixels of the original images, as the reference's
/// `to_pixel_coordinates`: `x_px = W/2·(x + 1)`, `y_px = H/2·(y + 1)` with `size_a` =
/// (W_A, H_A) for A and `size_b` = (W_B, H_B) for B. With align_corners = false, −1 maps to the
/// image edge 0 and pixel `c`'s centre `c + 0.5` to `(2c + 1)/W − 1`, so the result is in the
/// crate's convention (pixel centres at +0.5).
pub fn to_pixel_coordinates(m: [f32; 4], size_a: [usize; 2], size_b: [usize; 2]) -> [f32; 4] {
    let half = |s: usize| s as f32 / 2.0;
    [half(size_a[0]) * (m[0] + 1.0), half(size_a[1]) * (m[1] + 1.0), half(size_b[0]) * (m[2] + 1.0), half(size_b[1]) * (m[3] + 1.0)]
}
