//! Pictures of one localization (`--viz DIR`): the retrieval heatmap over the rotated search area
//! with the Top-N tiles, their SGVA re-crops and the truth; matches before and after C-SATSF per
//! candidate; the final estimate against the truth.

use std::path::Path;

use scc_loc::eval::QueryRecord;
use scc_loc::geo::region::Region;
use scc_loc::geo::search::crop_to_canvas;
use scc_loc::matching::Match;
use scc_loc::pipeline::Localization;
use scc_loc::retrieval::sgva::Viewport;
use scc_loc::viz::{colors, draw_matches, Canvas};

/// File-name stem of a query's pictures: its path in the dataset without the parts every query
/// shares (`./Data/Thermal-UAV/`, the `Thermal` folder, the extension), e.g.
/// `./Data/Thermal-UAV/test/sim/p1/Thermal/SIM_0006.JPG` → `test_sim_p1_SIM_0006`; split,
/// region and place stay so two places' frames of the same name do not overwrite each other.
fn safe(name: &str) -> String {
    let p = name.trim_start_matches("./");
    let p = p.strip_prefix("Data/Thermal-UAV/").unwrap_or(p);
    let p = match p.rfind('.') {
        Some(i) if !p[i..].contains('/') => &p[..i],
        _ => p,
    };
    let parts: Vec<&str> = p.split('/').filter(|s| !s.is_empty() && *s != "Thermal").collect();
    let s: String = parts.join("_").chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' { c } else { '_' }).collect();
    if s.is_empty() {
        "query".into()
    } else {
        s
    }
}

fn corners(v: &Viewport, deg: f64) -> Vec<[f64; 2]> {
    let a = crop_to_canvas(v, deg, 1.0);
    [(0.0, 0.0), (v.w, 0.0), (v.w, v.h), (0.0, v.h)]
        .iter()
        .map(|&(x, y)| {
            let (u, w) = a.apply(x, y);
            [u, w]
        })
        .collect()
}

/// Writes the pictures of one query into `dir`.
pub fn write_query_pictures(dir: &Path, region: &Region, rec: &QueryRecord, l: &Localization) -> anyhow::Result<()> {
    let Some(v) = &l.viz else { return Ok(()) };
    let base = safe(&rec.name);
    let rot = &v.rotation;
    let to_canvas = |e: f64, n: f64| -> [f64; 2] {
        let (x, y) = region.ref_transform.utm_to_pixel(e, n);
        let (u, w) = rot.to_rotated.apply(x, y);
        [u, w]
    };
    // 1. Retrieval.
    let mut c = Canvas::from_grey(v.canvas.w as u32, v.canvas.h as u32, &v.canvas.data);
    if let Some(heat) = &v.heat {
        let shown: Vec<f32> = heat.data.iter().map(|&s| if s <= -1.0 { f32::NAN } else { s.max(0.0) }).collect();
        c.overlay_heatmap(&shown, heat.width, heat.height, 0.45);
    }
    for cand in l.candidates.iter().rev() {
        let tile = Viewport { cx: cand.viewport.cx, cy: cand.viewport.cy, w: cand.viewport.w, h: cand.viewport.h };
        c.polygon(&corners(&tile, cand.heading_offset_deg), if Some(cand.rank) == l.selected_rank { colors::PREDICTION } else { colors::BOX2 }, 2);
        let t = to_canvas(cand.tile_centre_utm.0, cand.tile_centre_utm.1);
        let side = cand.tile_side_m / region.ref_transform.res;
        c.rect_centered(t[0], t[1], side, side, colors::BOX, 1);
        c.text(t[0] as i64 - 6, t[1] as i64 - 6, &format!("{}", cand.rank + 1), colors::TEXT, 2);
    }
    if let Some(t) = rec.truth {
        let p = to_canvas(t.e, t.n);
        c.cross(p, 10.0, colors::TRUTH, 2);
    }
    c.text(4, 4, &format!("{} RETRIEVAL TOP-{} (YELLOW TILE, BLUE SGVA CROP, RED SELECTED)", rec.name, l.candidates.len()), colors::TEXT, 1);
    c.fit(1600).0.save_png(&dir.join(format!("{base}_retrieval.png")))?;
    // 2. Matches per candidate.
    let q = Canvas::from_grey(v.query.w as u32, v.query.h as u32, &stretch(&v.query.data));
    for (i, (crop, raw, kept)) in v.crops.iter().enumerate() {
        let m = Canvas::from_grey(crop.w as u32, crop.h as u32, &stretch(&crop.data));
        let key = |x: &Match| (x.query[0].to_bits(), x.query[1].to_bits(), x.map[0].to_bits(), x.map[1].to_bits());
        let keep: std::collections::HashSet<_> = kept.iter().map(key).collect();
        let flags: Vec<bool> = raw.iter().map(|x| keep.contains(&key(x))).collect();
        let pairs: Vec<([f32; 2], [f32; 2])> = raw.iter().map(|x| (x.query, x.map)).collect();
        let pic = draw_matches(&q, &m, &pairs, &flags, &format!("CANDIDATE {} RAW {} KEPT {}", i + 1, raw.len(), kept.len()));
        pic.save_png(&dir.join(format!("{base}_matches_{}.png", i + 1)))?;
    }
    // 3. Estimate against truth.
    let mut c = Canvas::from_grey(v.canvas.w as u32, v.canvas.h as u32, &v.canvas.data);
    if let Some(t) = rec.truth {
        let p = to_canvas(t.e, t.n);
        c.circle(p, 8.0, colors::TRUTH, false);
        c.cross(p, 10.0, colors::TRUTH, 2);
        if let Some(pr) = rec.predicted {
            let q = to_canvas(pr.e, pr.n);
            c.line(p, q, colors::BOX, 1);
            c.circle(q, 5.0, colors::PREDICTION, true);
        }
    }
    let label = match (rec.error_m, &rec.error) {
        (Some(e), _) => format!("{} ERROR {:.2} M  RELIABILITY {:.2}", rec.name, e, rec.reliability.unwrap_or(f64::NAN)),
        (None, Some(err)) => format!("{} FAILED: {}", rec.name, err.chars().take(80).collect::<String>()),
        _ => rec.name.clone(),
    };
    c.text(4, 4, &label, colors::TEXT, 1);
    c.fit(1600).0.save_png(&dir.join(format!("{base}_estimate.png")))?;
    Ok(())
}

/// Min–max stretch of a grey image to [0, 1] for display.
fn stretch(v: &[f32]) -> Vec<f32> {
    let (lo, hi) = v.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), &x| (l.min(x), h.max(x)));
    let r = if hi > lo { hi - lo } else { 1.0 };
    v.iter().map(|&x| (x - lo) / r).collect()
}

#[cfg(test)]
mod tests {
    #[test]
    fn picture_names_keep_what_tells_queries_apart() {
        assert_eq!(super::safe("./Data/Thermal-UAV/test/sim/p1/Thermal/SIM_0006.JPG"), "test_sim_p1_SIM_0006");
        assert_eq!(super::safe("frames/a b.png"), "frames_a_b");
        assert_eq!(super::safe("x.v1/img"), "x_v1_img");
        assert_eq!(super::safe("./"), "query");
    }
}
