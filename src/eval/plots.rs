//! Curves written beside summary.json: Acc@R as a function of R (`acc_vs_radius.png`: the
//! share of all queries, failures included, within R metres) and the cumulative distribution of
//! the absolute yaw, pitch and altitude errors (`error_cdf.png`). Drawn on [`Canvas`] by hand:
//! axes, ticks, one polyline per curve.

use std::path::Path;

use super::metrics::charged_errors;
use super::{EvalParams, QueryRecord};
use crate::viz::{Canvas, Rgb, VizError};

/// File name of the Acc@R curve.
pub const ACC_CURVE_PNG: &str = "acc_vs_radius.png";
/// File name of the attitude/altitude error CDF.
pub const ERROR_CDF_PNG: &str = "error_cdf.png";

const W: u32 = 720;
const H: u32 = 480;
/// Plot area margins, pixels: left, right, top, bottom.
const MARGIN: (f64, f64, f64, f64) = (70.0, 20.0, 40.0, 50.0);
const GRID: Rgb = [70, 70, 70];
const AXIS: Rgb = [200, 200, 200];
const CURVES: [Rgb; 3] = [[255, 200, 0], [0, 200, 255], [230, 60, 90]];

/// Axes from 0 to `xmax` and 0 to 100 % with five grid steps each, and a title.
struct Plot {
    c: Canvas,
    xmax: f64,
}

impl Plot {
    fn new(title: &str, xlabel: &str, xmax: f64) -> Self {
        let mut c = Canvas::new(W, H, [24, 24, 28]);
        let xmax = if xmax.is_finite() && xmax > 0.0 { xmax } else { 1.0 };
        let mut p = Plot { c: Canvas::new(1, 1, [0, 0, 0]), xmax };
        for k in 0..=5 {
            let f = k as f64 / 5.0;
            let (x, _) = p.at(f * xmax, 0.0);
            let (_, y) = p.at(0.0, 100.0 * f);
            let (l, r, t, b) = (MARGIN.0, W as f64 - MARGIN.1, MARGIN.2, H as f64 - MARGIN.3);
            c.line([x, t], [x, b], GRID, 1);
            c.line([l, y], [r, y], GRID, 1);
            c.text(x as i64 - 12, b as i64 + 6, &tick(f * xmax), AXIS, 1);
            c.text(8, y as i64 - 5, &format!("{:.0}%", 100.0 * f), AXIS, 1);
        }
        let (l, r, t, b) = (MARGIN.0, W as f64 - MARGIN.1, MARGIN.2, H as f64 - MARGIN.3);
        c.line([l, b], [r, b], AXIS, 2);
        c.line([l, t], [l, b], AXIS, 2);
        c.text(l as i64, 10, title, AXIS, 2);
        c.text((l + r) as i64 / 2 - 60, H as i64 - 20, xlabel, AXIS, 1);
        p.c = c;
        p
    }

    /// Canvas position of the data point (x, percent).
    fn at(&self, x: f64, pct: f64) -> (f64, f64) {
        let (l, r, t, b) = (MARGIN.0, W as f64 - MARGIN.1, MARGIN.2, H as f64 - MARGIN.3);
        (l + (x / self.xmax).clamp(0.0, 1.0) * (r - l), b - (pct / 100.0).clamp(0.0, 1.0) * (b - t))
    }

    fn polyline(&mut self, pts: &[(f64, f64)], c: Rgb) {
        for w in pts.windows(2) {
            let (a, b) = (self.at(w[0].0, w[0].1), self.at(w[1].0, w[1].1));
            self.c.line([a.0, a.1], [b.0, b.1], c, 2);
        }
    }
}

fn tick(v: f64) -> String {
    if v >= 10.0 || v == 0.0 {
        format!("{v:.0}")
    } else {
        format!("{v:.1}")
    }
}

/// The empirical CDF of `v` (sorted ascending) as a staircase from (0, 0) to `xmax`, in
/// percent of all of `v`: values beyond `xmax` are off the chart, so the curve ends below 100 %
/// by their share (not in a jump at the edge).
fn staircase(v: &[f64], xmax: f64) -> Vec<(f64, f64)> {
    let n = v.len().max(1) as f64;
    let mut pts = vec![(0.0, 0.0)];
    let mut k = 0;
    for (i, &x) in v.iter().enumerate().take_while(|(_, &x)| x <= xmax) {
        pts.push((x, 100.0 * i as f64 / n));
        pts.push((x, 100.0 * (i + 1) as f64 / n));
        k = i + 1;
    }
    pts.push((xmax, 100.0 * k as f64 / n));
    pts
}

/// Writes [`ACC_CURVE_PNG`] (R from 0 to twice the largest Acc@R radius, the radii marked) and,
/// when some query has an attitude or altitude error, [`ERROR_CDF_PNG`] into `dir`.
pub fn write_plots(dir: &Path, records: &[QueryRecord], params: &EvalParams) -> Result<(), VizError> {
    let errs = charged_errors(records);
    let rmax = 2.0 * params.acc_radii_m.iter().copied().fold(0.0, f64::max);
    let mut p = Plot::new("ACC@R: QUERIES WITHIN R", "RADIUS R (M)", rmax);
    let curve = staircase(&errs, p.xmax);
    p.polyline(&curve, CURVES[0]);
    let n = errs.len().max(1) as f64;
    for &r in &params.acc_radii_m {
        let pct = 100.0 * errs.iter().filter(|&&e| e <= r).count() as f64 / n;
        let (x, y) = p.at(r, pct);
        p.c.circle([x, y], 4.0, CURVES[0], true);
        p.c.text(x as i64 + 6, y as i64 - 14, &format!("{pct:.0}%"), CURVES[0], 1);
    }
    p.c.save_png(&dir.join(ACC_CURVE_PNG))?;
    let sorted_abs = |f: fn(&QueryRecord) -> Option<f64>| {
        let mut v: Vec<f64> = records.iter().filter_map(f).filter(|x| x.is_finite()).map(f64::abs).collect();
        v.sort_by(|a, b| a.total_cmp(b));
        v
    };
    let series =
        [("YAW (DEG)", sorted_abs(|r| r.yaw_error_deg)), ("PITCH (DEG)", sorted_abs(|r| r.pitch_error_deg)), ("ALTITUDE (M)", sorted_abs(|r| r.alt_error_m))];
    if series.iter().all(|(_, v)| v.is_empty()) {
        return Ok(());
    }
    // The x range is twice the largest 80th percentile: a wrong candidate's tens of degrees or
    // metres do not squash the rest; such outliers are off the chart (the curve ends below 100 %).
    let p80 = |v: &[f64]| v.get(((v.len() as f64 * 0.8).ceil() as usize).saturating_sub(1)).copied().unwrap_or(0.0);
    let xmax = series.iter().map(|(_, v)| p80(v)).fold(0.0, f64::max) * 2.0;
    let mut p = Plot::new("ATTITUDE AND ALTITUDE ERROR CDF", "ABS ERROR (DEG OR M)", xmax);
    for (k, (label, v)) in series.iter().enumerate().filter(|(_, (_, v))| !v.is_empty()) {
        let curve = staircase(v, p.xmax);
        p.polyline(&curve, CURVES[k]);
        p.c.text(W as i64 - 170, MARGIN.2 as i64 + 10 + 18 * k as i64, &format!("{label} N={}", v.len()), CURVES[k], 1);
    }
    p.c.save_png(&dir.join(ERROR_CDF_PNG))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn curves_are_written_and_coloured() {
        let dir = std::env::temp_dir().join(format!("sccloc_plots_{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let p = crate::geo::GeoPoint { e: 0.0, n: 0.0, lat: 0.0, lon: 0.0, alt: 0.0, map: None };
        let recs: Vec<QueryRecord> = (0..5)
            .map(|i| QueryRecord {
                name: format!("q{i}"),
                truth: Some(p),
                predicted: Some(p),
                error_m: Some(2.0 * i as f64),
                yaw_error_deg: Some(0.5 * i as f64),
                ..Default::default()
            })
            .collect();
        write_plots(&dir, &recs, &EvalParams::default()).unwrap();
        for f in [ACC_CURVE_PNG, ERROR_CDF_PNG] {
            let img = image::open(dir.join(f)).unwrap().to_rgb8();
            assert_eq!(img.dimensions(), (W, H));
            assert!(img.pixels().any(|px| px.0 == CURVES[0]), "{f}: no curve drawn");
        }
        // Beyond the range the curve stops short of 100 %: no jump at the right edge.
        let st = staircase(&[1.0, 2.0, 50.0, 60.0], 10.0);
        assert_eq!(st.last(), Some(&(10.0, 50.0)));
        // Without attitude errors only the Acc@R curve is written.
        let _ = std::fs::remove_file(dir.join(ERROR_CDF_PNG));
        let plain: Vec<QueryRecord> = recs.into_iter().map(|r| QueryRecord { yaw_error_deg: None, ..r }).collect();
        write_plots(&dir, &plain, &EvalParams::default()).unwrap();
        assert!(!dir.join(ERROR_CDF_PNG).exists());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
