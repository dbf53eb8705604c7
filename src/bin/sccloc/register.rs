//! `sccloc register`: weight-free registration of an image pair, or of every pair of a
//! dataset laid out like data/mmim (CATEGORY/PAIR/{fixed.png, moving.png, gt.json}), with per-category scores.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context};
use clap::{Args, ValueEnum};
use scc_loc::gpu::GpuContext;
use scc_loc::imaging::GrayImage;
use scc_loc::matching::mmim;
use scc_loc::matching::structural::register::{register, Features, RegisterParams, Registration};
use scc_loc::viz::{draw_matches, Canvas};

use crate::gpu_args::GpuArgs;

/// Registered means landmark RMSE at most this many pixels (the database's usual score).
const REGISTERED_RMSE_PX: f64 = 5.0;
/// Matches drawn by `--viz` (evenly taken from the confidence-sorted list): more is clutter.
const VIZ_MATCHES: usize = 200;

/// Feature family of the matcher.
#[derive(Clone, Copy, Debug, ValueEnum, PartialEq, Eq)]
pub enum Baseline {
    /// Structural oriented-gradient features (default; no baseline).
    Structural,
    /// Plain standardised intensity patches correlated by NCC.
    Intensity,
}

/// Arguments of `sccloc register`.
#[derive(Args)]
pub struct RegisterArgs {
    /// Fixed image (the map side).
    #[arg(long, required_unless_present = "dataset")]
    pub fixed: Option<PathBuf>,
    /// Moving image (the query side).
    #[arg(long, required_unless_present = "dataset")]
    pub moving: Option<PathBuf>,
    /// Register every CATEGORY/PAIR/{fixed.png,moving.png,gt.json} under this folder.
    #[arg(long, conflicts_with_all = ["fixed", "moving"])]
    pub dataset: Option<PathBuf>,
    /// Features to match with (`intensity` runs the plain-intensity baseline).
    #[arg(long, value_enum, default_value = "structural")]
    pub baseline: Baseline,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
    /// Draw the matches (moving left, fixed right; green inliers) to this PNG.
    #[arg(long)]
    pub viz: Option<PathBuf>,
    #[command(flatten)]
    pub gpu: GpuArgs,
}

fn params(a: &RegisterArgs) -> RegisterParams {
    let mut p = RegisterParams::default();
    if a.baseline == Baseline::Intensity {
        p.features = Features::Intensity;
    }
    p
}

fn canvas(img: &GrayImage) -> Canvas {
    Canvas::from_grey(img.w as u32, img.h as u32, &img.data)
}

fn draw(path: &Path, fixed: &GrayImage, moving: &GrayImage, r: &Registration) -> anyhow::Result<()> {
    let n = r.matches.len();
    let step = n.div_ceil(VIZ_MATCHES).max(1);
    let idx: Vec<usize> = (0..n).step_by(step).collect();
    let pairs: Vec<([f32; 2], [f32; 2])> = idx.iter().map(|&i| (r.matches[i].query, r.matches[i].map)).collect();
    let kept: Vec<bool> = idx.iter().map(|&i| r.inliers[i]).collect();
    let title = format!("{} inliers of {} matches", r.num_inliers, n);
    draw_matches(&canvas(moving), &canvas(fixed), &pairs, &kept, &title).save_png(path).with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

pub fn run(a: RegisterArgs) -> anyhow::Result<()> {
    let p = params(&a);
    if let Some(dir) = &a.dataset {
        let ctx = a.gpu.open()?;
        return run_dataset(&ctx, dir, &p, &a);
    }
    let (Some(fp), Some(mp)) = (&a.fixed, &a.moving) else { bail!("--fixed and --moving are both required without --dataset") };
    // Before the GPU opens: a bad image fails at once. Formats are recognised by content.
    let fixed = GrayImage::load(fp).context("--fixed")?;
    let moving = GrayImage::load(mp).context("--moving")?;
    let ctx = a.gpu.open()?;
    let t = Instant::now();
    let r = register(&ctx, &fixed, &moving, &p)?;
    let secs = t.elapsed().as_secs_f64();
    let h = mmim::to_gt_convention(&r.homography);
    let h = h.map(|row| row.map(|v| v / h[2][2]));
    if let Some(v) = &a.viz {
        draw(v, &fixed, &moving, &r)?;
    }
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "homography_moving_to_fixed": h,
                "convention": "column vectors, 0-based pixel coordinates with pixel (0,0) centred at (0,0)",
                "matches": r.matches.len(),
                "inliers": r.num_inliers,
                "global_hypothesis_deg_scale": [r.hypothesis.0, r.hypothesis.1],
                "seconds": secs,
                "adapter": ctx.adapter_label(),
            }))?
        );
    } else {
        println!("homography moving->fixed (column vectors, 0-based pixel centres):");
        for row in h {
            println!("  [{:>14.8} {:>14.8} {:>14.8}]", row[0], row[1], row[2]);
        }
        println!(
            "matches {}  inliers {}  global hypothesis {}° x{}  {:.2} s on {}",
            r.matches.len(),
            r.num_inliers,
            r.hypothesis.0,
            r.hypothesis.1,
            secs,
            ctx.adapter_label()
        );
    }
    Ok(())
}

fn run_dataset(ctx: &GpuContext, dir: &Path, p: &RegisterParams, a: &RegisterArgs) -> anyhow::Result<()> {
    let pairs = mmim::read_dataset(dir)?;
    if pairs.is_empty() {
        bail!("no CATEGORY/PAIR/gt.json under {}", dir.display());
    }
    let mut rows = Vec::new();
    for pair in &pairs {
        let fixed = GrayImage::load(&pair.fixed)?;
        let moving = GrayImage::load(&pair.moving)?;
        let t = Instant::now();
        let r = register(ctx, &fixed, &moving, p);
        let secs = t.elapsed().as_secs_f64();
        let (rmse, matches, inliers, note) = match &r {
            Ok(r) => (mmim::landmark_rmse(&pair.gt, &mmim::to_gt_convention(&r.homography)), r.matches.len(), r.num_inliers, String::new()),
            Err(e) => (f64::INFINITY, 0, 0, e.to_string()),
        };
        if !a.json {
            println!("{:16} {:12} rmse {:>9.2} px  matches {:>5}  inliers {:>5}  {:.2} s {}", pair.category, pair.name, rmse, matches, inliers, secs, note);
        }
        rows.push((pair.category.clone(), pair.name.clone(), rmse, matches, inliers, secs));
    }
    let mut cats: Vec<String> = rows.iter().map(|r| r.0.clone()).collect();
    cats.dedup();
    let mut summary = Vec::new();
    for c in &cats {
        let rs: Vec<_> = rows.iter().filter(|r| &r.0 == c).collect();
        let ok = rs.iter().filter(|r| r.2 <= REGISTERED_RMSE_PX).count();
        let mut rm: Vec<f64> = rs.iter().map(|r| r.2).collect();
        let mut ts: Vec<f64> = rs.iter().map(|r| r.5).collect();
        summary.push((c.clone(), ok, rs.len(), median(&mut rm), median(&mut ts)));
    }
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "adapter": ctx.adapter_label(),
                "features": format!("{:?}", p.features),
                "pairs": rows.iter().map(|r| serde_json::json!({"category": r.0, "pair": r.1, "rmse_px": if r.2.is_finite() { serde_json::json!(r.2) } else { serde_json::Value::Null }, "matches": r.3, "inliers": r.4, "seconds": r.5})).collect::<Vec<_>>(),
                "categories": summary.iter().map(|s| serde_json::json!({"category": s.0, "registered": s.1, "pairs": s.2, "median_rmse_px": s.3, "median_seconds": s.4})).collect::<Vec<_>>(),
            }))?
        );
    } else {
        println!("\n{:16} {:>10} {:>8} {:>14} {:>12}", "category", "registered", "share", "median RMSE", "median s");
        for s in &summary {
            println!("{:16} {:>6}/{:<3} {:>7.0}% {:>11.2} px {:>10.2} s", s.0, s.1, s.2, 100.0 * s.1 as f64 / s.2 as f64, s.3, s.4);
        }
        println!("features {:?}, adapter {}, registered = landmark RMSE <= {REGISTERED_RMSE_PX} px", p.features, ctx.adapter_label());
    }
    Ok(())
}
