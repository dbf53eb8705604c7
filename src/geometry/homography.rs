//! Robust homography between the query image and a map image: normalised DLT (Hartley 1997)
//! inside the seeded LO-RANSAC of [`super::ransac`](mod@super::ransac) with MSAC scoring, refit on the inliers,
//! then a deterministic robust refit: iteratively reweighted Levenberg–Marquardt of the forward
//! transfer error over all points with Tukey's biweight at the inlier threshold, started from
//! RANSAC's model. RANSAC's sample path (and so its seed) only picks the basin; the refit's fixed
//! point inside it does not depend on which sample found it. OpenCV's `USAC_MAGSAC`, which the
//! authors call, ends with MAGSAC++'s σ-consensus reweighted fit for the same reason; the
//! biweight is its closed-form stand-in (both down-weight smoothly to zero at the threshold).
//!
//! Frames: the homography maps continuous query pixel coordinates (x = column, y = row, pixel
//! centres at +0.5) to continuous map pixel coordinates, acting on column vectors
//! `[x, y, 1]ᵀ`.

use nalgebra::{Matrix3, SMatrix, SVector, SymmetricEigen, Vector3};

use super::ransac::{ransac_from, Estimator, RansacError, RansacParams};
use crate::matching::Match;

/// Minimal sample of a homography.
pub const MIN_POINTS: usize = 4;
/// Twice the triangle area (in Hartley-normalised units, mean distance √2 from the centroid)
/// below which three sample points count as collinear.
pub const COLLINEAR_EPS: f64 = 1e-6;
/// Ratio of the smaller to the larger eigenvalue of the normalised point scatter below which
/// the whole input is taken as collinear.
pub const SCATTER_RATIO_EPS: f64 = 1e-10;
/// Fewest inliers of an accepted homography: twice the minimal sample, so a random
/// hypothesis that only explains its own four points plus a chance hit or two is rejected
/// (ours; the authors run the post-filter only on more than 8 matches).
pub const MIN_INLIERS: usize = 8;
/// Levenberg–Marquardt iterations of the final transfer-error polish (per reweighting).
pub const POLISH_ITERATIONS: usize = 10;
/// Reweightings of the robust refit at most; it stops earlier when the inlier set and the
/// weights settle (a handful of rounds from a RANSAC start).
pub const REFIT_ROUNDS: usize = 8;
/// The refit replaces RANSAC's model unless it keeps fewer than this share of RANSAC's inliers
/// (it slid into another basin). Not "no fewer at all": a refit that trades a borderline point
/// or two for a model every seed agrees on is the point of it.
pub const REFIT_KEEP_SHARE: f64 = 0.95;

/// Authors' pre-filter (MINIMA_match: `findHomography(USAC_MAGSAC, 3.0, maxIters=2000,
/// confidence=0.999)` on the raw matches).
pub const PREFILTER: (f64, usize, f64) = (3.0, 2000, 0.999);
/// Authors' post-filter after C-SATSF (Match2Pos_all: `findHomography(USAC_MAGSAC, 3.0,
/// maxIters=5000, confidence=0.9999)`, run only on more than 8 matches).
pub const POSTFILTER: (f64, usize, f64) = (3.0, 5000, 0.9999);

/// A 3×3 homography acting on column vectors of continuous pixel coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Homography(pub Matrix3<f64>);

impl Homography {
    /// The matrix, row-major, scaled so that its Frobenius norm is 1 and `h[2][2] >= 0`.
    pub fn to_rows(&self) -> [[f64; 3]; 3] {
        let mut h = self.0 / self.0.norm();
        if h[(2, 2)] < 0.0 {
            h = -h;
        }
        [[h[(0, 0)], h[(0, 1)], h[(0, 2)]], [h[(1, 0)], h[(1, 1)], h[(1, 2)]], [h[(2, 0)], h[(2, 1)], h[(2, 2)]]]
    }

    /// Map a point (pixels in the source image) to the destination image (pixels).
    /// `None` when the point maps to infinity.
    pub fn apply(&self, p: [f64; 2]) -> Option<[f64; 2]> {
        let v = self.0 * Vector3::new(p[0], p[1], 1.0);
        if v.z.abs() < 1e-300 || !v.z.is_finite() {
            return None;
        }
        Some([v.x / v.z, v.y / v.z])
    }
}

/// Settings of [`estimate_homography`]. Default: the authors' pre-filter values.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HomographyParams {
    /// Inlier threshold on the forward transfer error `‖H·q − m‖`, map pixels.
    pub threshold_px: f64,
    /// Upper bound on RANSAC iterations.
    pub max_iterations: usize,
    /// RANSAC confidence in (0, 1).
    pub confidence: f64,
    /// Seed of the sampler (same seed, same result).
    pub seed: u64,
    /// Local optimisation on every new best hypothesis.
    pub local_optimisation: bool,
    /// Final Levenberg–Marquardt polish of the transfer error on the inliers.
    pub polish: bool,
    /// Make the polish the deterministic robust refit over all points (module docs); off: the
    /// plain polish on RANSAC's inliers, kept only if it loses none (seed-dependent).
    #[serde(default = "crate::util::default_true")]
    pub robust_refit: bool,
    /// SPRT verification of hypotheses (see [`RansacParams::sprt`]).
    pub sprt: bool,
    /// Score the translations most matches agree on ([`translation_starts`]) before any random
    /// sample: deterministic starts, so where one of them leads to the best model the result
    /// does not depend on the seed (a departure from the authors' plain RANSAC; off: theirs).
    #[serde(default = "crate::util::default_true")]
    pub translation_starts: bool,
    /// Random minimal samples after the starts ([`RansacParams::random_samples`]); off: the
    /// fit comes from the starts alone (the translation starts and the caller's), so it does
    /// not depend on the seed at all.
    #[serde(default = "crate::util::default_true")]
    pub random_samples: bool,
    /// Fewest inliers for a model to count ([`MIN_INLIERS`]).
    pub min_inliers: usize,
}

impl Default for HomographyParams {
    fn default() -> Self {
        Self::prefilter()
    }
}

impl HomographyParams {
    /// The authors' raw-match pre-filter: 3 px, 2000 iterations, 0.999.
    pub fn prefilter() -> Self {
        Self {
            threshold_px: PREFILTER.0,
            max_iterations: PREFILTER.1,
            confidence: PREFILTER.2,
            seed: 0,
            local_optimisation: true,
            polish: true,
            robust_refit: true,
            sprt: true,
            translation_starts: true,
            random_samples: true,
            min_inliers: MIN_INLIERS,
        }
    }
    /// The authors' post-C-SATSF filter: 3 px, 5000 iterations, 0.9999.
    pub fn postfilter() -> Self {
        Self { threshold_px: POSTFILTER.0, max_iterations: POSTFILTER.1, confidence: POSTFILTER.2, ..Self::prefilter() }
    }
}

/// A robust homography and its support.
#[derive(Clone, Debug)]
pub struct HomographyFit {
    /// Query → map homography (pixels, column vectors).
    pub homography: Homography,
    /// Inlier flag per input correspondence.
    pub inliers: Vec<bool>,
    /// Number of inliers.
    pub num_inliers: usize,
    /// RMS forward transfer error over the inliers, map pixels.
    pub rms_px: f64,
    /// RANSAC iterations run.
    pub iterations: usize,
}

/// Why no homography was estimated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HomographyError {
    /// Fewer than 4 correspondences.
    #[error("a homography needs at least {needed} correspondences, found {found}")]
    TooFewPoints {
        /// 4.
        needed: usize,
        /// Correspondences given.
        found: usize,
    },
    /// Source and destination lists differ in length.
    #[error("{src} source points but {dst} destination points")]
    LengthMismatch {
        /// Source points.
        src: usize,
        /// Destination points.
        dst: usize,
    },
    /// A coordinate is NaN or infinite.
    #[error("correspondence {index}: {side} point {value:?} is not finite")]
    NonFinite {
        /// Index of the correspondence.
        index: usize,
        /// "query" (source) or "map" (destination).
        side: &'static str,
        /// The offending point.
        value: [f64; 2],
    },
    /// The points are collinear or (nearly) all coincide in one image.
    #[error("the {side} points are degenerate (collinear or coincident): scatter ratio {ratio:e}")]
    Degenerate {
        /// "query" or "map".
        side: &'static str,
        /// Smaller over larger eigenvalue of the point scatter.
        ratio: f64,
    },
    /// RANSAC failed.
    #[error("robust estimation failed: {0}")]
    Ransac(#[from] RansacError),
}

/// Similarity that moves the centroid to the origin and the mean distance to √2 (Hartley).
fn normaliser(pts: &[[f64; 2]]) -> Matrix3<f64> {
    let n = pts.len() as f64;
    let (mut cx, mut cy) = (0.0, 0.0);
    for p in pts {
        cx += p[0];
        cy += p[1];
    }
    cx /= n;
    cy /= n;
    let mut d = 0.0;
    for p in pts {
        d += ((p[0] - cx).powi(2) + (p[1] - cy).powi(2)).sqrt();
    }
    d /= n;
    let s = if d > 0.0 { std::f64::consts::SQRT_2 / d } else { 1.0 };
    Matrix3::new(s, 0.0, -s * cx, 0.0, s, -s * cy, 0.0, 0.0, 1.0)
}

fn transform(t: &Matrix3<f64>, p: [f64; 2]) -> [f64; 2] {
    [t[(0, 0)] * p[0] + t[(0, 2)], t[(1, 1)] * p[1] + t[(1, 2)]]
}

/// Smaller over larger eigenvalue of the scatter of normalised points.
fn scatter_ratio(pts: &[[f64; 2]]) -> f64 {
    let n = pts.len() as f64;
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for p in pts {
        sxx += p[0] * p[0];
        sxy += p[0] * p[1];
        syy += p[1] * p[1];
    }
    let (a, b, c) = (sxx / n, sxy / n, syy / n);
    let tr = a + c;
    let disc = ((a - c).powi(2) + 4.0 * b * b).sqrt();
    let hi = 0.5 * (tr + disc);
    let lo = 0.5 * (tr - disc);
    if hi <= 0.0 {
        0.0
    } else {
        (lo / hi).max(0.0)
    }
}

/// Adjugate of a 3 × 3 matrix (its rows are the cross products of column pairs), so that
/// `adj(M)·M = det(M)·I`.
fn adjugate(m: &Matrix3<f64>) -> Matrix3<f64> {
    let (a, b, c) = (m.column(0).into_owned(), m.column(1).into_owned(), m.column(2).into_owned());
    Matrix3::from_rows(&[b.cross(&c).transpose(), c.cross(&a).transpose(), a.cross(&b).transpose()])
}

fn cross(a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> f64 {
    (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
}

/// Homography estimator over normalised points; models are returned in pixel space.
struct HomographyEstimator<'a> {
    src: &'a [[f64; 2]],
    dst: &'a [[f64; 2]],
    /// Normalised copies.
    ns: Vec<[f64; 2]>,
    nd: Vec<[f64; 2]>,
    ts: Matrix3<f64>,
    td_inv: Matrix3<f64>,
}

impl HomographyEstimator<'_> {
    /// Pixel-space homography from one in normalised coordinates.
    fn denormalise(&self, hn: &Matrix3<f64>) -> Option<Matrix3<f64>> {
        let h = self.td_inv * hn * self.ts;
        let nrm = h.norm();
        if !nrm.is_finite() || nrm == 0.0 {
            return None;
        }
        let h = h / nrm;
        // A rank-deficient matrix maps the plane onto a line or point.
        if h.determinant().abs() < 1e-14 {
            return None;
        }
        Some(h)
    }
}

impl Estimator for HomographyEstimator<'_> {
    type Model = Matrix3<f64>;

    fn sample_size(&self) -> usize {
        MIN_POINTS
    }

    fn num_data(&self) -> usize {
        self.src.len()
    }

    fn random_consistency(&self, threshold: f64) -> f64 {
        // Threshold disc over the bounding box of the destination points.
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for p in self.dst {
            for j in 0..2 {
                lo[j] = lo[j].min(p[j]);
                hi[j] = hi[j].max(p[j]);
            }
        }
        let area = ((hi[0] - lo[0]) * (hi[1] - lo[1])).max(1.0);
        (std::f64::consts::PI * threshold * threshold / area).min(super::ransac::SPRT_DELTA0)
    }

    fn sample_is_degenerate(&self, s: &[usize]) -> bool {
        // Collinear triples in either image, or an orientation flip between the images that no
        // homography of points in front of both views produces (cf. OpenCV USAC's
        // minimal-sample check).
        let tri = [(0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3)];
        let mut sign = 0.0f64;
        for &(a, b, c) in &tri {
            let cs = cross(self.ns[s[a]], self.ns[s[b]], self.ns[s[c]]);
            let cd = cross(self.nd[s[a]], self.nd[s[b]], self.nd[s[c]]);
            if cs.abs() < COLLINEAR_EPS || cd.abs() < COLLINEAR_EPS {
                return true;
            }
            let p = (cs * cd).signum();
            if sign == 0.0 {
                sign = p;
            } else if p != sign {
                return true;
            }
        }
        false
    }

    fn fit_minimal(&self, s: &[usize], out: &mut Vec<Matrix3<f64>>) {
        // Four points in general position fix a homography in closed form (Heckbert 1989):
        // A = [p1 p2 p3]·diag(adj[p1 p2 p3]·p4) sends the projective basis e1, e2, e3, (1,1,1)
        // to the source points, B likewise to the destination points, and H = B·adj(A)
        // (adjugates stand in for inverses: the overall scale is free). About 150 flops,
        // several times cheaper than an 8 × 8 LU; the sample check has already excluded
        // collinear triples.
        let h = |p: [f64; 2]| Vector3::new(p[0], p[1], 1.0);
        let basis = |q: [Vector3<f64>; 4]| -> Matrix3<f64> {
            let m = Matrix3::from_columns(&[q[0], q[1], q[2]]);
            let l = adjugate(&m) * q[3];
            Matrix3::from_columns(&[q[0] * l.x, q[1] * l.y, q[2] * l.z])
        };
        let a = basis([h(self.ns[s[0]]), h(self.ns[s[1]]), h(self.ns[s[2]]), h(self.ns[s[3]])]);
        let b = basis([h(self.nd[s[0]]), h(self.nd[s[1]]), h(self.nd[s[2]]), h(self.nd[s[3]])]);
        let hn = b * adjugate(&a);
        if let Some(m) = self.denormalise(&hn) {
            out.push(m);
        }
    }

    fn fit_nonminimal(&self, data: &[usize], _init: &Matrix3<f64>) -> Option<Matrix3<f64>> {
        // DLT: the eigenvector of AᵀA with the smallest eigenvalue, accumulated row by row.
        let mut ata = SMatrix::<f64, 9, 9>::zeros();
        for &i in data {
            let [x, y] = self.ns[i];
            let [u, v] = self.nd[i];
            let r1 = [-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u];
            let r2 = [0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v];
            for p in 0..9 {
                for q in p..9 {
                    ata[(p, q)] += r1[p] * r1[q] + r2[p] * r2[q];
                }
            }
        }
        for p in 0..9 {
            for q in 0..p {
                ata[(p, q)] = ata[(q, p)];
            }
        }
        let eig = SymmetricEigen::new(ata);
        let (mut k, mut lo) = (0, f64::INFINITY);
        for j in 0..9 {
            if eig.eigenvalues[j] < lo {
                lo = eig.eigenvalues[j];
                k = j;
            }
        }
        let h = eig.eigenvectors.column(k);
        let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
        self.denormalise(&hn)
    }

    fn residual_sq(&self, h: &Matrix3<f64>, i: usize) -> f64 {
        let [x, y] = self.src[i];
        let w = h[(2, 0)] * x + h[(2, 1)] * y + h[(2, 2)];
        if w.abs() < 1e-300 {
            return f64::INFINITY;
        }
        let u = (h[(0, 0)] * x + h[(0, 1)] * y + h[(0, 2)]) / w;
        let v = (h[(1, 0)] * x + h[(1, 1)] * y + h[(1, 2)]) / w;
        let r = (u - self.dst[i][0]).powi(2) + (v - self.dst[i][1]).powi(2);
        if r.is_finite() {
            r
        } else {
            f64::INFINITY
        }
    }
}

/// Tukey's biweight IRLS weight of a squared residual `r2` at squared cut-off `c2`:
/// `(1 − r²/c²)²` inside, 0 outside.
fn biweight(r2: f64, c2: f64) -> f64 {
    if r2 < c2 {
        let u = 1.0 - r2 / c2;
        u * u
    } else {
        0.0
    }
}

/// The deterministic robust refit (see the module docs): reweights every point by Tukey's
/// biweight of its transfer error at `threshold` px and re-polishes, until the weights settle or
/// after [`REFIT_ROUNDS`].
fn robust_refit(est: &HomographyEstimator<'_>, h0: &Matrix3<f64>, threshold: f64) -> Matrix3<f64> {
    let c2 = threshold * threshold;
    let n = est.src.len();
    let mut h = *h0;
    let mut prev: Vec<f64> = Vec::new();
    for _ in 0..REFIT_ROUNDS {
        let w: Vec<f64> = (0..n).map(|i| biweight(est.residual_sq(&h, i), c2)).collect();
        let idx: Vec<usize> = (0..n).filter(|&i| w[i] > 0.0).collect();
        if idx.len() < MIN_POINTS {
            break;
        }
        // Settled: no weight moved by more than 1e-6 since the last round.
        if prev.len() == n && prev.iter().zip(&w).all(|(a, b)| (a - b).abs() < 1e-6) {
            break;
        }
        h = polish_weighted(est, &h, &idx, &w);
        prev = w;
    }
    h
}

/// Levenberg–Marquardt on the weighted forward transfer error `Σ wᵢ rᵢ²` over `idx` (`wt`
/// indexed by point), 9 parameters with the scale fixed by renormalising after every step (the
/// damping handles the gauge direction).
fn polish_weighted(est: &HomographyEstimator<'_>, h0: &Matrix3<f64>, idx: &[usize], wt: &[f64]) -> Matrix3<f64> {
    let cost = |h: &Matrix3<f64>| idx.iter().map(|&i| wt[i] * est.residual_sq(h, i)).sum::<f64>();
    let mut h = *h0;
    let mut c = cost(&h);
    let mut lambda = 1e-3;
    for _ in 0..POLISH_ITERATIONS {
        let mut jtj = SMatrix::<f64, 9, 9>::zeros();
        let mut jtr = SVector::<f64, 9>::zeros();
        for &i in idx {
            let [x, y] = est.src[i];
            let w = h[(2, 0)] * x + h[(2, 1)] * y + h[(2, 2)];
            let u = (h[(0, 0)] * x + h[(0, 1)] * y + h[(0, 2)]) / w;
            let v = (h[(1, 0)] * x + h[(1, 1)] * y + h[(1, 2)]) / w;
            let ru = u - est.dst[i][0];
            let rv = v - est.dst[i][1];
            let iw = 1.0 / w;
            let ju = [x * iw, y * iw, iw, 0.0, 0.0, 0.0, -u * x * iw, -u * y * iw, -u * iw];
            let jv = [0.0, 0.0, 0.0, x * iw, y * iw, iw, -v * x * iw, -v * y * iw, -v * iw];
            let wi = wt[i];
            for p in 0..9 {
                jtr[p] += wi * (ju[p] * ru + jv[p] * rv);
                for q in 0..9 {
                    jtj[(p, q)] += wi * (ju[p] * ju[q] + jv[p] * jv[q]);
                }
            }
        }
        let mut improved = false;
        for _ in 0..6 {
            let mut a = jtj;
            for d in 0..9 {
                a[(d, d)] += lambda * (jtj[(d, d)] + 1e-12);
            }
            let Some(step) = a.cholesky().map(|ch| ch.solve(&(-jtr))) else {
                lambda *= 10.0;
                continue;
            };
            let mut hn = h;
            for p in 0..9 {
                hn[(p / 3, p % 3)] += step[p];
            }
            hn /= hn.norm();
            let cn = cost(&hn);
            if cn.is_finite() && cn < c {
                let rel = (c - cn) / c.max(1e-300);
                h = hn;
                c = cn;
                lambda = (lambda * 0.1).max(1e-12);
                improved = rel > 1e-12;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    h
}

fn check_points(pts: &[[f64; 2]], side: &'static str) -> Result<(), HomographyError> {
    for (index, p) in pts.iter().enumerate() {
        if !(p[0].is_finite() && p[1].is_finite()) {
            return Err(HomographyError::NonFinite { index, side, value: *p });
        }
    }
    Ok(())
}

/// Robust query → map homography from point pairs (`src[i]` in the query image, `dst[i]` in the
/// map image, both continuous pixel coordinates).
///
/// Errors: fewer than 4 pairs, mismatched lengths, a non-finite coordinate, collinear or
/// coincident points in either image, or RANSAC finding no model.
pub fn estimate_homography_points(src: &[[f64; 2]], dst: &[[f64; 2]], params: &HomographyParams) -> Result<HomographyFit, HomographyError> {
    estimate_homography_points_from(src, dst, params, &[])
}

/// [`estimate_homography_points`] that also scores `starts` (query → map homographies from
/// upstream, pixels) before any random sample ([`crate::geometry::ransac::ransac_from`]), after
/// the [`translation_starts`] when [`HomographyParams::translation_starts`] is on.
pub fn estimate_homography_points_from(
    src: &[[f64; 2]],
    dst: &[[f64; 2]],
    params: &HomographyParams,
    starts: &[Homography],
) -> Result<HomographyFit, HomographyError> {
    if src.len() != dst.len() {
        return Err(HomographyError::LengthMismatch { src: src.len(), dst: dst.len() });
    }
    if src.len() < MIN_POINTS {
        return Err(HomographyError::TooFewPoints { needed: MIN_POINTS, found: src.len() });
    }
    check_points(src, "query")?;
    check_points(dst, "map")?;
    let ts = normaliser(src);
    let td = normaliser(dst);
    let ns: Vec<[f64; 2]> = src.iter().map(|&p| transform(&ts, p)).collect();
    let nd: Vec<[f64; 2]> = dst.iter().map(|&p| transform(&td, p)).collect();
    for (side, pts) in [("query", &ns), ("map", &nd)] {
        let ratio = scatter_ratio(pts);
        if ratio < SCATTER_RATIO_EPS {
            return Err(HomographyError::Degenerate { side, ratio });
        }
    }
    let td_inv = td.try_inverse().unwrap_or_else(Matrix3::identity);
    let est = HomographyEstimator { src, dst, ns, nd, ts, td_inv };
    let rp = RansacParams {
        threshold: params.threshold_px,
        max_iterations: params.max_iterations,
        confidence: params.confidence,
        seed: params.seed,
        local_optimisation: params.local_optimisation,
        sprt: params.sprt,
        min_inliers: params.min_inliers,
        random_samples: params.random_samples,
    };
    let mut models: Vec<Matrix3<f64>> = starts.iter().map(|h| h.0).filter(|h| h.iter().all(|v| v.is_finite())).collect();
    if params.translation_starts {
        models.extend(translation_starts(src, dst, TRANSLATION_CELL_FACTOR * params.threshold_px, TRANSLATION_STARTS));
    }
    let res = ransac_from(&est, &rp, &models)?;
    let t2 = params.threshold_px * params.threshold_px;
    let mut h = res.model;
    let mut inliers = res.inliers;
    if params.polish {
        let hp = if params.robust_refit {
            robust_refit(&est, &h, params.threshold_px)
        } else {
            let idx: Vec<usize> = (0..src.len()).filter(|&i| inliers[i]).collect();
            polish_weighted(&est, &h, &idx, &vec![1.0; src.len()])
        };
        let new_inl: Vec<bool> = (0..src.len()).map(|i| est.residual_sq(&hp, i) < t2).collect();
        let kept = new_inl.iter().filter(|&&b| b).count();
        // The refit may trade a few borderline points (REFIT_KEEP_SHARE); the plain polish is
        // kept only if it loses no support.
        let keep = if params.robust_refit {
            kept >= MIN_INLIERS.min(res.num_inliers) && kept as f64 >= REFIT_KEEP_SHARE * res.num_inliers as f64
        } else {
            kept >= res.num_inliers
        };
        if keep {
            h = hp;
            inliers = new_inl;
        }
    }
    let num_inliers = inliers.iter().filter(|&&b| b).count();
    let sse: f64 = (0..src.len()).filter(|&i| inliers[i]).map(|i| est.residual_sq(&h, i)).sum();
    let rms_px = (sse / num_inliers.max(1) as f64).sqrt();
    Ok(HomographyFit { homography: Homography(h), inliers, num_inliers, rms_px, iterations: res.iterations })
}

/// Robust query → map homography from matches (`Match::query` → `Match::map`, pixels).
/// See [`estimate_homography_points`] for the errors.
pub fn estimate_homography(matches: &[Match], params: &HomographyParams) -> Result<HomographyFit, HomographyError> {
    estimate_homography_from(matches, params, &[])
}

/// [`estimate_homography`] with upstream starts (see [`estimate_homography_points_from`]).
pub fn estimate_homography_from(matches: &[Match], params: &HomographyParams, starts: &[Homography]) -> Result<HomographyFit, HomographyError> {
    let src: Vec<[f64; 2]> = matches.iter().map(|m| [m.query[0] as f64, m.query[1] as f64]).collect();
    let dst: Vec<[f64; 2]> = matches.iter().map(|m| [m.map[0] as f64, m.map[1] as f64]).collect();
    estimate_homography_points_from(&src, &dst, params, starts)
}

/// Translation starts per estimate ([`translation_starts`]): the best-supported few; the
/// second and third cover a repeated structure that outvotes the true offset.
pub const TRANSLATION_STARTS: usize = 3;
/// Vote cell of the translation starts, in multiples of the inlier threshold: coarse enough
/// that a pre-aligned pair's residual rotation, scale and perspective (offsets drifting by a
/// few threshold widths across the image) keep most true matches in one cell's neighbourhood.
pub const TRANSLATION_CELL_FACTOR: f64 = 2.0;

/// Pure translations `dst − src` that most correspondences agree on, best first: the offsets
/// are binned into `cell`-pixel cells and each cell scores the matches in it and its eight
/// neighbours; a start is the mean offset of its best cell's neighbourhood. At most `k` starts,
/// none from a cell next to a better one's; deterministic (ties to the lower cell). Every
/// stage that estimates a homography here does so on pre-aligned images (the crop is cut at
/// the retrieval's heading and scale, the guided matches around a homography), so the true
/// offsets cluster and a start through them is the consensus a random sampler may not draw
/// when inliers are few.
pub fn translation_starts(src: &[[f64; 2]], dst: &[[f64; 2]], cell: f64, k: usize) -> Vec<Matrix3<f64>> {
    use std::collections::BTreeMap;
    if !(cell.is_finite() && cell > 0.0) || k == 0 {
        return Vec::new();
    }
    let offsets: Vec<[f64; 2]> = src
        .iter()
        .zip(dst)
        .map(|(s, d)| [d[0] - s[0], d[1] - s[1]])
        .filter(|o| o[0].is_finite() && o[1].is_finite() && o[0].abs() < 1e12 && o[1].abs() < 1e12)
        .collect();
    // Per cell: count and offset sums.
    let mut cells: BTreeMap<(i64, i64), (usize, f64, f64)> = BTreeMap::new();
    for o in &offsets {
        let e = cells.entry(((o[0] / cell).floor() as i64, (o[1] / cell).floor() as i64)).or_insert((0, 0.0, 0.0));
        *e = (e.0 + 1, e.1 + o[0], e.2 + o[1]);
    }
    let hood = |c: (i64, i64)| -> (usize, f64, f64) {
        let mut acc = (0usize, 0.0, 0.0);
        for dy in -1..=1 {
            for dx in -1..=1 {
                if let Some(v) = cells.get(&(c.0 + dx, c.1 + dy)) {
                    acc = (acc.0 + v.0, acc.1 + v.1, acc.2 + v.2);
                }
            }
        }
        acc
    };
    let mut ranked: Vec<((i64, i64), (usize, f64, f64))> = cells.keys().map(|&c| (c, hood(c))).collect();
    // Most support first; the BTreeMap order breaks ties (stable sort).
    ranked.sort_by_key(|r| std::cmp::Reverse(r.1 .0));
    let mut out: Vec<Matrix3<f64>> = Vec::new();
    let mut used: Vec<(i64, i64)> = Vec::new();
    for (c, (n, sx, sy)) in ranked {
        if out.len() >= k {
            break;
        }
        if n < MIN_POINTS || used.iter().any(|u| (u.0 - c.0).abs() <= 2 && (u.1 - c.1).abs() <= 2) {
            continue;
        }
        used.push(c);
        let (tx, ty) = (sx / n as f64, sy / n as f64);
        out.push(Matrix3::new(1.0, 0.0, tx, 0.0, 1.0, ty, 0.0, 0.0, 1.0));
    }
    out
}
