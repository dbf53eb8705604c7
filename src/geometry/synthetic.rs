//! Synthetic geometry scenes with known truth, for the tests, the benchmarks and the OpenCV
//! peer check (`examples/geometry_dump.rs` writes them to JSON): a camera over a synthetic
//! DSM (rolling terrain with buildings) in a UTM-like frame, matches between the query image
//! and the ortho-photo with pixel noise, uniform outliers and a repetitive decoy (the true
//! matches shifted by one building period, as identical rooftops produce).

use nalgebra::Vector3;

use crate::geo::camera::Intrinsics;
use crate::matching::Match;
use crate::pose::dsm::{ElevationModel, SyntheticDsm};
use crate::pose::se3::CameraPose;
use crate::util::rng::Rng;

/// Easting of the synthetic ortho-photo's top-left corner (a UTM-sized value, so the local
/// origin matters), metres.
pub const SCENE_X0: f64 = 500_000.0;
/// Northing of the synthetic ortho-photo's top-left corner, metres.
pub const SCENE_Y0: f64 = 3_100_000.0;
/// Side of the synthetic region, metres.
pub const SCENE_SIDE_M: f64 = 800.0;
/// Ortho-photo resolution, metres per pixel.
pub const SCENE_MAP_RES: f64 = 0.5;
/// DSM resolution, metres per cell.
pub const SCENE_DSM_RES: f64 = 1.0;
/// Building period of the synthetic town, metres (the decoy shift).
pub const BUILDING_PERIOD_M: f64 = 40.0;

/// What a synthetic match is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum MatchKind {
    /// Consistent with the true pose (up to the pixel noise).
    Inlier,
    /// Query and map positions drawn independently.
    Outlier,
    /// Consistent with the true pose shifted by one building period (repetitive structure).
    Decoy,
}

/// Settings of [`scene`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SceneParams {
    /// Number of matches.
    pub n_matches: usize,
    /// Share of uniform outliers in [0, 1].
    pub outlier_ratio: f64,
    /// Share of repetitive decoys in [0, 1].
    pub decoy_ratio: f64,
    /// Gaussian noise on the query pixels of inliers and decoys, pixels (σ).
    pub noise_px: f64,
    /// Camera height above the terrain base level, metres.
    pub height_m: f64,
    /// Gimbal pitch, degrees (−90 = nadir).
    pub pitch_deg: f64,
    /// Heading of the image's up side, degrees clockwise from north.
    pub yaw_deg: f64,
    /// Seed.
    pub seed: u64,
}

impl Default for SceneParams {
    fn default() -> Self {
        Self { n_matches: 500, outlier_ratio: 0.5, decoy_ratio: 0.0, noise_px: 0.0, height_m: 150.0, pitch_deg: -80.0, yaw_deg: 30.0, seed: 1 }
    }
}

/// A synthetic scene.
#[derive(Clone, Debug)]
pub struct Scene {
    /// Camera intrinsics (640 × 512, f = 800 px).
    pub k: Intrinsics,
    /// True world → camera pose (world = UTM-like E, N, h; no local origin).
    pub truth: CameraPose,
    /// True camera centre `[E, N, h]`, metres.
    pub centre: [f64; 3],
    /// The DSM (also the ortho-photo's georeference).
    pub dsm: SyntheticDsm,
    /// Matches: `query` in the query image, `map` in the ortho-photo (pixels).
    pub matches: Vec<Match>,
    /// What each match is.
    pub kinds: Vec<MatchKind>,
    /// World point of each match's map pixel, `[E, N, h]` metres.
    pub world: Vec<[f64; 3]>,
}

/// Terrain height of the synthetic region at (E, N), metres: rolling ground plus flat-roofed
/// buildings on a regular grid (the repetitive structure decoys exploit).
pub fn terrain_height(e: f64, n: f64) -> f64 {
    let (x, y) = (e - SCENE_X0, SCENE_Y0 - n);
    let ground = 40.0 + 6.0 * (x / 90.0).sin() * (y / 70.0).cos() + 0.01 * x;
    let (bx, by) = (x.rem_euclid(BUILDING_PERIOD_M), y.rem_euclid(BUILDING_PERIOD_M));
    let (ix, iy) = ((x / BUILDING_PERIOD_M).floor() as i64, (y / BUILDING_PERIOD_M).floor() as i64);
    let roof = 8.0 + ((ix * 7 + iy * 13).rem_euclid(5)) as f64 * 3.0;
    if (8.0..32.0).contains(&bx) && (8.0..32.0).contains(&by) {
        ground + roof
    } else {
        ground
    }
}

/// The synthetic region's DSM.
pub fn scene_dsm() -> SyntheticDsm {
    let cells = (SCENE_SIDE_M / SCENE_DSM_RES) as usize;
    SyntheticDsm::from_fn(SCENE_X0, SCENE_Y0, SCENE_MAP_RES, SCENE_DSM_RES, cells, cells, terrain_height)
}

fn project(k: &Intrinsics, pose: &CameraPose, w: &[f64; 3]) -> Option<[f64; 2]> {
    let x = pose.transform(&Vector3::from(*w));
    if x.z <= 0.0 {
        return None;
    }
    Some([k.fx * x.x / x.z + k.cx, k.fy * x.y / x.z + k.cy])
}

/// Where the ray from the camera through query pixel `q` meets the DSM (march then bisect).
fn ray_hit(k: &Intrinsics, pose: &CameraPose, dsm: &SyntheticDsm, q: [f64; 2]) -> Option<[f64; 3]> {
    let c = pose.centre();
    let d = pose.r.transpose() * Vector3::new((q[0] - k.cx) / k.fx, (q[1] - k.cy) / k.fy, 1.0).normalize();
    let above = |s: f64| -> Option<bool> {
        let p = c + d * s;
        let px = dsm.map_px(p.x, p.y);
        dsm.world_at(px).map(|w| p.z > w[2])
    };
    let step = 0.5;
    let mut s = 0.0;
    let mut prev = s;
    loop {
        s += step;
        if s > 2000.0 {
            return None;
        }
        match above(s)? {
            true => prev = s,
            false => break,
        }
    }
    let (mut lo, mut hi) = (prev, s);
    for _ in 0..50 {
        let mid = 0.5 * (lo + hi);
        if above(mid)? {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let p = c + d * hi;
    Some([p.x, p.y, p.z])
}

/// A synthetic scene. The camera looks at the middle of the region; inlier query pixels are
/// the exact projections of the lifted map pixels (so the lifting is exact), plus noise.
pub fn scene(p: &SceneParams) -> Scene {
    let mut rng = Rng::new(p.seed);
    let dsm = scene_dsm();
    let k = Intrinsics { fx: 800.0, fy: 800.0, cx: 320.0, cy: 256.0, width: 640, height: 512 };
    let r = CameraPose::rotation_from_attitude(p.yaw_deg, p.pitch_deg, 0.0);
    // Centre of the view on the ground near the middle, camera placed back along the heading.
    let mid_e = SCENE_X0 + SCENE_SIDE_M / 2.0 + rng.uniform(-20.0, 20.0);
    let mid_n = SCENE_Y0 - SCENE_SIDE_M / 2.0 + rng.uniform(-20.0, 20.0);
    let back = p.height_m / (-p.pitch_deg).to_radians().tan();
    let yaw = p.yaw_deg.to_radians();
    let ce = mid_e - back * yaw.sin();
    let cn = mid_n - back * yaw.cos();
    let cz = 40.0 + p.height_m;
    let truth = CameraPose::from_centre(r, Vector3::new(ce, cn, cz));
    let (mut matches, mut kinds, mut world) = (Vec::new(), Vec::new(), Vec::new());
    let shift_px = BUILDING_PERIOD_M / SCENE_MAP_RES;
    let mut tries = 0;
    while matches.len() < p.n_matches && tries < 100 * p.n_matches.max(1) {
        tries += 1;
        let q = [rng.uniform(0.0, k.width as f64), rng.uniform(0.0, k.height as f64)];
        let Some(hit) = ray_hit(&k, &truth, &dsm, q) else { continue };
        let px = dsm.map_px(hit[0], hit[1]);
        let u = rng.next_f64();
        let kind = if u < p.outlier_ratio {
            MatchKind::Outlier
        } else if u < p.outlier_ratio + p.decoy_ratio {
            MatchKind::Decoy
        } else {
            MatchKind::Inlier
        };
        let (qpx, mpx) = match kind {
            MatchKind::Inlier | MatchKind::Decoy => {
                let Some(w) = dsm.world_at(px) else { continue };
                let Some(qq) = project(&k, &truth, &w) else { continue };
                let m = if kind == MatchKind::Decoy { [px[0] + shift_px, px[1]] } else { px };
                ([qq[0] + p.noise_px * rng.normal(), qq[1] + p.noise_px * rng.normal()], m)
            }
            MatchKind::Outlier => {
                // Map side anywhere within ±150 m of the true footprint point.
                let m = [px[0] + rng.uniform(-300.0, 300.0), px[1] + rng.uniform(-300.0, 300.0)];
                ([rng.uniform(0.0, k.width as f64), rng.uniform(0.0, k.height as f64)], m)
            }
        };
        let Some(w) = dsm.world_at(mpx) else { continue };
        matches.push(Match { query: [qpx[0] as f32, qpx[1] as f32], map: [mpx[0] as f32, mpx[1] as f32], confidence: rng.uniform_f32(0.2, 1.0) });
        kinds.push(kind);
        world.push(w);
    }
    Scene { k, truth, centre: [ce, cn, cz], dsm, matches, kinds, world }
}

/// Homography test pairs: query points in 640 × 512 mapped by the returned homography
/// (row-major, query → map) with Gaussian noise `noise_px`, a share `outlier_ratio` replaced
/// by uniform map points. Returns (query, map, is_inlier, H).
pub fn homography_pairs(seed: u64, n: usize, outlier_ratio: f64, noise_px: f64) -> (Vec<[f64; 2]>, Vec<[f64; 2]>, Vec<bool>, [[f64; 3]; 3]) {
    let h = [[0.9, -0.25, 40.0], [0.22, 0.95, 25.0], [1.5e-4, -1.0e-4, 1.0]];
    let mut rng = Rng::new(seed);
    let (mut s, mut d, mut truth) = (vec![], vec![], vec![]);
    for _ in 0..n {
        let q = [rng.uniform(0.0, 640.0), rng.uniform(0.0, 512.0)];
        let out = rng.next_f64() < outlier_ratio;
        let m = if out {
            [rng.uniform(0.0, 800.0), rng.uniform(0.0, 700.0)]
        } else {
            let w = h[2][0] * q[0] + h[2][1] * q[1] + h[2][2];
            let u = (h[0][0] * q[0] + h[0][1] * q[1] + h[0][2]) / w;
            let v = (h[1][0] * q[0] + h[1][1] * q[1] + h[1][2]) / w;
            [u + noise_px * rng.normal(), v + noise_px * rng.normal()]
        };
        s.push(q);
        d.push(m);
        truth.push(!out);
    }
    (s, d, truth, h)
}
