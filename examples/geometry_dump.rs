//! Writes the synthetic geometry data of the OpenCV peer check (weights-tools/peer_opencv.py)
//! to a JSON file, with our own estimates and timings on the same data.
//!
//! `cargo run --release --example geometry_dump -- OUT.json`

use std::time::Instant;

use scc_loc::geometry::synthetic::{homography_pairs, scene, MatchKind, SceneParams};
use scc_loc::geometry::{estimate_homography_points, HomographyParams};
use scc_loc::pose::{estimate_pose, lift_matches, PoseParams};
use scc_loc::util::rng::Rng;
use serde_json::json;

/// Timed repetitions per call; the median is reported.
const REPEATS: usize = 5;

fn median_ms(mut f: impl FnMut()) -> f64 {
    let mut t: Vec<f64> = (0..REPEATS)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e3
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
    let doc = json!({ "pnp": pnp, "homography": homog, "repeats": REPEATS });
    std::fs::write(&out, serde_json::to_string(&doc)?)?;
    eprintln!("wrote {out}: {} PnP scenes, {} homography sets", pnp.len(), homog.len());
    Ok(())
}
