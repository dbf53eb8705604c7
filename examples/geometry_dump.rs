//! Writes the synthetic geometry data of the OpenCV peer check (weights-tools/peer_opencv.py)
//! to a JSON file, with our own estimates and timings (thread CPU time, median of REPEATS) on
//! the same data, and a per-stage CPU-time breakdown of one whole candidate (3000 matches).
//!
//! `cargo run --release --example geometry_dump -- OUT.json`

use scc_loc::filter::{consistency_check, csatsf, grid_equalise, texture_verify, topology_vote, CsatsfParams, SigmaMap, TextureMaps};
use scc_loc::geometry::synthetic::{homography_pairs, scene, MatchKind, SceneParams, SCENE_MAP_RES, SCENE_SIDE_M};
use scc_loc::geometry::{estimate_homography, estimate_homography_points, HomographyParams};
use scc_loc::matching::Match;
use scc_loc::pose::{estimate_pose, lift_matches, PoseParams};
use scc_loc::util::rng::Rng;
use serde_json::json;

/// Timed repetitions per call; the median is reported.
const REPEATS: usize = 5;

#[repr(C)]
struct Timespec {
    tv_sec: i64,
    tv_nsec: i64,
}

extern "C" {
    fn clock_gettime(clock: i32, ts: *mut Timespec) -> i32;
}

/// Linux CLOCK_THREAD_CPUTIME_ID.
const CLOCK_THREAD_CPUTIME_ID: i32 = 3;

/// CPU time of this thread, nanoseconds (the clock Python's `time.thread_time_ns` reads):
/// immune to the other processes that share the cores, unlike wall time.
fn cpu_ns() -> u64 {
    let mut ts = Timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes one timespec through a valid pointer.
    let rc = unsafe { clock_gettime(CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    if rc != 0 {
        return 0;
    }
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Median thread CPU time over REPEATS runs, milliseconds.
fn median_ms(mut f: impl FnMut()) -> f64 {
    let mut t: Vec<f64> = (0..REPEATS)
        .map(|_| {
            let c = cpu_ns();
            f();
            (cpu_ns() - c) as f64 * 1e-6
        })
        .collect();
    t.sort_by(|a, b| a.total_cmp(b));
    t[REPEATS / 2]
}

fn main() -> anyhow::Result<()> {
    let out = std::env::args().nth(1).unwrap_or_else(|| "geometry_peer.json".into());
    let mut rng = Rng::new(2026);
    let mut pnp = Vec::new();
    for &ratio in &[0.3, 0.5, 0.7, 0.8] {
        for _ in 0..5 {
            let p = SceneParams {
                n_matches: 500,
                outlier_ratio: ratio,
                noise_px: 1.0,
                pitch_deg: rng.uniform(-90.0, -65.0),
                yaw_deg: rng.uniform(-180.0, 180.0),
                seed: rng.next_u64(),
                ..Default::default()
            };
            let s = scene(&p);
            let l = lift_matches(&s.matches, 1.0, |px| px, &s.dsm);
            let corr = &l.correspondences;
            let inlier: Vec<bool> = l.source.iter().map(|&i| s.kinds[i] == MatchKind::Inlier).collect();
            // Local origin, as our estimator uses internally; OpenCV gets the same local points.
            let n = corr.len() as f64;
            let o = [0, 1, 2].map(|j| corr.iter().map(|c| c.world[j]).sum::<f64>() / n);
            let mut ours = serde_json::Map::new();
            for (name, constrained) in [("ours_constrained", true), ("ours_plain", false)] {
                let pp = PoseParams { constrained_refinement: constrained, ..Default::default() };
                let est = estimate_pose(corr, &s.k, Some(p.pitch_deg), &pp);
                let ms = median_ms(|| {
                    let _ = estimate_pose(corr, &s.k, Some(p.pitch_deg), &pp);
                });
                let v = match est {
                    Ok(e) => json!({
                        "centre": [e.centre[0] - o[0], e.centre[1] - o[1], e.centre[2] - o[2]],
                        "inliers": e.inliers, "ms": ms, "uncertainty_m": e.uncertainty_m,
                    }),
                    Err(e) => json!({ "error": e.to_string(), "ms": ms }),
                };
                ours.insert(name.into(), v);
            }
            pnp.push(json!({
                "outlier_ratio": ratio,
                "pitch_deg": p.pitch_deg,
                "K": [[s.k.fx, 0.0, s.k.cx], [0.0, s.k.fy, s.k.cy], [0.0, 0.0, 1.0]],
                "image": corr.iter().map(|c| c.query).collect::<Vec<_>>(),
                "world": corr.iter().map(|c| [c.world[0] - o[0], c.world[1] - o[1], c.world[2] - o[2]]).collect::<Vec<_>>(),
                "is_inlier": inlier,
                "true_centre": [s.centre[0] - o[0], s.centre[1] - o[1], s.centre[2] - o[2]],
                "ours": ours,
            }));
        }
    }
    let mut homog = Vec::new();
    for &(n, ratio) in &[(1000usize, 0.3), (1000, 0.5), (1000, 0.8), (3000, 0.3), (3000, 0.5), (3000, 0.8)] {
        for _ in 0..3 {
            let (src, dst, truth, h) = homography_pairs(rng.next_u64(), n, ratio, 1.0);
            let hp = HomographyParams::default();
            let fit = estimate_homography_points(&src, &dst, &hp);
            let ms = median_ms(|| {
                let _ = estimate_homography_points(&src, &dst, &hp);
            });
            let ours = match fit {
                Ok(f) => json!({ "H": f.homography.to_rows(), "inliers": f.inliers, "ms": ms }),
                Err(e) => json!({ "error": e.to_string(), "ms": ms }),
            };
            homog.push(json!({ "n": n, "outlier_ratio": ratio, "src": src, "dst": dst, "is_inlier": truth, "true_H": h, "ours": ours }));
        }
    }
    // One whole candidate, 3000 matches in: per-stage CPU time.
    let mut cand = Vec::new();
    let mut srng = Rng::new(99);
    let qmap = SigmaMap::new(640, 512, (0..640 * 512).map(|_| srng.uniform_f32(0.2, 1.0)).collect())?;
    let side = (SCENE_SIDE_M / SCENE_MAP_RES) as usize;
    let mmap = SigmaMap::new(side, side, (0..side * side).map(|_| srng.uniform_f32(0.2, 1.0)).collect())?;
    let maps = TextureMaps { query: &qmap, map: &mmap };
    let cp = CsatsfParams::default();
    for &ratio in &[0.3, 0.5, 0.8] {
        for _ in 0..3 {
            let p = SceneParams {
                n_matches: 3000,
                outlier_ratio: ratio,
                decoy_ratio: 0.05,
                noise_px: 1.0,
                pitch_deg: rng.uniform(-90.0, -70.0),
                yaw_deg: rng.uniform(-180.0, 180.0),
                seed: rng.next_u64(),
                ..Default::default()
            };
            let s = scene(&p);
            let m = &s.matches;
            let keep = |v: &[Match], k: &[bool]| -> Vec<Match> { v.iter().zip(k).filter(|(_, &b)| b).map(|(x, _)| *x).collect() };
            let pre = estimate_homography(m, &cp.prefilter_params).map(|f| keep(m, &f.inliers)).unwrap_or_else(|_| m.clone());
            let t_pre = median_ms(|| {
                let _ = estimate_homography(m, &cp.prefilter_params);
            });
            let g = grid_equalise(&pre, [640, 512], &cp.grid);
            let t_grid = median_ms(|| {
                let _ = grid_equalise(&pre, [640, 512], &cp.grid);
            });
            let tx = texture_verify(&g, &maps, &cp.texture);
            let t_tex = median_ms(|| {
                let _ = texture_verify(&g, &maps, &cp.texture);
            });
            let to = topology_vote(&tx, &cp.topology);
            let t_topo = median_ms(|| {
                let _ = topology_vote(&tx, &cp.topology);
            });
            let co = consistency_check(&to, &cp.consistency);
            let t_cons = median_ms(|| {
                let _ = consistency_check(&to, &cp.consistency);
            });
            let post = estimate_homography(&co, &cp.postfilter_params).map(|f| keep(&co, &f.inliers)).unwrap_or_default();
            let t_post = median_ms(|| {
                let _ = estimate_homography(&co, &cp.postfilter_params);
            });
            let l = lift_matches(&post, 1.0, |px| px, &s.dsm);
            let t_lift = median_ms(|| {
                let _ = lift_matches(&post, 1.0, |px| px, &s.dsm);
            });
            let est = estimate_pose(&l.correspondences, &s.k, Some(p.pitch_deg), &PoseParams::default());
            let t_pose = median_ms(|| {
                let _ = estimate_pose(&l.correspondences, &s.k, Some(p.pitch_deg), &PoseParams::default());
            });
            let t_total = median_ms(|| {
                let out = csatsf(m, [640, 512], Some(&maps), &cp).unwrap();
                let l = lift_matches(&out.matches, 1.0, |px| px, &s.dsm);
                let _ = estimate_pose(&l.correspondences, &s.k, Some(p.pitch_deg), &PoseParams::default());
            });
            let err = est
                .as_ref()
                .map(|e| ((e.centre[0] - s.centre[0]).powi(2) + (e.centre[1] - s.centre[1]).powi(2) + (e.centre[2] - s.centre[2]).powi(2)).sqrt())
                .unwrap_or(f64::NAN);
            cand.push(json!({
                "outlier_ratio": ratio,
                "counts": [m.len(), pre.len(), g.len(), tx.len(), to.len(), co.len(), post.len()],
                "ms": { "prefilter": t_pre, "grid": t_grid, "texture": t_tex, "topology": t_topo, "consistency": t_cons,
                        "postfilter": t_post, "lift": t_lift, "pose": t_pose, "total": t_total },
                "centre_error_m": err,
            }));
        }
    }
    let doc = json!({ "pnp": pnp, "homography": homog, "candidate": cand, "repeats": REPEATS, "timing": "thread CPU ms" });
    std::fs::write(&out, serde_json::to_string(&doc)?)?;
    eprintln!("wrote {out}: {} PnP scenes, {} homography sets", pnp.len(), homog.len());
    Ok(())
}
