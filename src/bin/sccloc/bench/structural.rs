//! `sccloc bench structural`: the weight-free (structural) matcher's kernels at the shapes one
//! demo query gives them, and one whole registration of a synthetic pair. The shapes: a map crop
//! of 580² px (`matching.min_side` upsampling of an 80 m tile) gives 290² cells of 9 orientation
//! bins at the base stride 2, 145² at the stride-4 refinement level, and 36² coarse cells of
//! 9 × 3² stacked channels; the guided stage refines ~900 seeds, the prior's wide pass ~250.
//! The template matches run as the matcher runs them: both maps packed once per registration
//! (`pack_map`, its own row), templates read through a 2° rotation with turned orientation
//! channels (`corr_patch_packed`).

use clap::Args;
use scc_loc::gpu::correlation::{self, Along};
use scc_loc::gpu::template_fft::{template_ncc_fft, ChannelMeans, NccScoring, TemplateInput};
use scc_loc::gpu::{fft, structural, template, GpuContext, Tensor};
use scc_loc::imaging::GrayImage;
use scc_loc::matching::structural::register::{register, register_side, MovingSide, RegisterParams};
use scc_loc::util::rng::Rng;

use super::timing::{time_calls, BenchRow};
use crate::gpu_args::GpuArgs;

/// Arguments of `sccloc bench structural`.
#[derive(Args)]
pub struct StructuralArgs {
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Timed runs per case (after one untimed warm-up run that includes the LLVM compile).
    #[arg(long, default_value_t = 5)]
    pub iters: usize,
    /// Only the retrieval rows (canvas and template CFOG, FFT, masked NCC direct and through
    /// the FFT, at a demo query's shapes).
    #[arg(long)]
    pub retrieval: bool,
    #[command(flatten)]
    pub gpu: GpuArgs,
}

/// Orientation bins (`StructuralParams::default().bins`).
const BINS: usize = 9;
/// Map crop side of a demo query, pixels (prepared image of the fixed side).
const CROP_SIDE: usize = 580;
/// Cells per side at the base stride 2.
const BASE_SIDE: usize = CROP_SIDE / 2;
/// Coarse cells per side (stride 16) and their stacked channels (9 bins × 3²).
const COARSE_SIDE: usize = 36;
const COARSE_CHANNELS: usize = BINS * 9;
/// Guided seeds (10-px grid over the overlap) and the prior's wide-pass seeds (20-px grid).
const GUIDED_SEEDS: usize = 900;
const WIDE_SEEDS: usize = 250;

fn row(kernel: &str, shape: String, (median_ms, min_ms, cpu_ms, peak_bytes): (f64, f64, Option<f64>, u64), macs: f64) -> BenchRow {
    BenchRow { kernel: kernel.into(), shape, median_ms, min_ms, gflops: 2.0 * macs / (median_ms * 1e-3) / 1e9, cpu_ms, peak_bytes, io_bytes: 0 }
}

/// Retrieval shapes of a demo query: a 704² px canvas (88² cells at stride 8), 15 hypotheses
/// (5 headings × 3 scales) of up to 30 × 26 cells from ~240 × 208 px rotated templates; the
/// FFT grid is then 128² with 6 complex planes per side.
const CANVAS_SIDE: usize = 704;
const CANVAS_CELLS: usize = CANVAS_SIDE / 8;
const TEMPLATE_PX: (usize, usize) = (208, 240);
const TEMPLATE_CELLS: (usize, usize) = (26, 30);
const HYPOTHESES: usize = 15;
const FFT_SIDE: usize = 128;

fn retrieval_rows(ctx: &GpuContext, it: usize, r: &mut Rng) -> anyhow::Result<Vec<BenchRow>> {
    let mut rows = Vec::new();
    let canvas = Tensor::from_f32(ctx, "canvas", &[CANVAS_SIDE, CANVAS_SIDE], &r.vec_f32(CANVAS_SIDE * CANVAS_SIDE, -1.0, 1.0))?;
    let px = (CANVAS_SIDE * CANVAS_SIDE) as f64;
    rows.push(row(
        "cfog (canvas)",
        format!("{CANVAS_SIDE}²"),
        time_calls(ctx, it, || {
            drop(structural::cfog(ctx, &canvas, BINS, 2.0, true, 0.05)?);
            Ok(())
        })?,
        px * BINS as f64 * 30.0,
    ));
    let (th, tw) = TEMPLATE_PX;
    let tmpl = Tensor::from_f32(ctx, "template", &[th, tw], &r.vec_f32(th * tw, -1.0, 1.0))?;
    rows.push(row(
        "cfog_pooled /8 (canvas)",
        format!("{CANVAS_SIDE}²"),
        time_calls(ctx, it, || {
            drop(structural::cfog_pooled(ctx, &canvas, BINS, 2.0, true, 0.05, 8)?);
            Ok(())
        })?,
        px * BINS as f64 * 30.0,
    ));
    rows.push(row(
        "cfog (template)",
        format!("{tw}x{th}"),
        time_calls(ctx, it, || {
            drop(structural::cfog(ctx, &tmpl, BINS, 2.0, true, 0.05)?);
            Ok(())
        })?,
        (th * tw * BINS) as f64 * 30.0,
    ));
    rows.push(row(
        "cfog_pooled /8 (template)",
        format!("{tw}x{th}"),
        time_calls(ctx, it, || {
            drop(structural::cfog_pooled(ctx, &tmpl, BINS, 2.0, true, 0.05, 8)?);
            Ok(())
        })?,
        (th * tw * BINS) as f64 * 30.0,
    ));
    let planes = HYPOTHESES * (BINS + 3) / 2;
    let n = FFT_SIDE * FFT_SIDE;
    let data = Tensor::from_f32(ctx, "fft planes", &[planes, FFT_SIDE, FFT_SIDE, 2], &r.vec_f32(planes * n * 2, -1.0, 1.0))?;
    // A 2-D transform of n points: ~5 n log2 n flops (2.5 n log2 n multiply-adds).
    let fft_macs = planes as f64 * 2.5 * n as f64 * (n as f64).log2();
    rows.push(row("fft2 forward", format!("{planes}x{FFT_SIDE}²"), time_calls(ctx, it, || Ok(fft::fft2(ctx, &data, false)?))?, fft_macs));
    // The two passes apart: rows read contiguous points, columns points a plane row apart.
    let twiddles = fft::twiddles(ctx, FFT_SIDE)?;
    for (name, axis) in [("fft rows", fft::FftAxis::Rows), ("fft columns", fft::FftAxis::Cols)] {
        let pass = || -> anyhow::Result<()> {
            let mut b = ctx.batch();
            fft::fft_pass(&mut b, &data, &twiddles, axis, 0, FFT_SIDE, false)?;
            b.submit();
            Ok(())
        };
        rows.push(row(name, format!("{planes}x{FFT_SIDE}²"), time_calls(ctx, it, pass)?, fft_macs / 2.0));
    }
    let c = CANVAS_CELLS;
    let map = Tensor::from_f32(ctx, "map", &[BINS, c, c], &r.vec_f32(BINS * c * c, 0.1, 0.6))?;
    let valid = Tensor::from_f32(ctx, "valid", &[c, c], &vec![1.0; c * c])?;
    let (ch, cw) = TEMPLATE_CELLS;
    let templates: Vec<(Tensor, Tensor)> = (0..HYPOTHESES)
        .map(|_| {
            Ok((
                Tensor::from_f32(ctx, "t", &[BINS, ch, cw], &r.vec_f32(BINS * ch * cw, 0.1, 0.6))?,
                Tensor::from_f32(ctx, "m", &[ch, cw], &vec![1.0; ch * cw])?,
            ))
        })
        .collect::<anyhow::Result<_>>()?;
    let macs = (HYPOTHESES * c * c * ch * cw * BINS * 5) as f64;
    rows.push(row(
        "template_ncc direct",
        format!("{HYPOTHESES}x {c}² vs {cw}x{ch}"),
        time_calls(ctx, it, || {
            for (t, m) in &templates {
                drop(template::template_ncc(ctx, &map, &valid, t, m, 1.0)?.to_f32(ctx)?);
            }
            Ok(())
        })?,
        macs,
    ));
    let inputs: Vec<TemplateInput<'_>> = templates.iter().map(|(t, m)| TemplateInput { template: t, mask: m }).collect();
    for (name, means) in [("template_ncc_fft", ChannelMeans::PerChannel), ("template_ncc_fft joint", ChannelMeans::Joint)] {
        rows.push(row(
            name,
            format!("{HYPOTHESES}x {c}² vs {cw}x{ch}"),
            time_calls(ctx, it, || {
                drop(template_ncc_fft(ctx, &map, &valid, &inputs, NccScoring { threshold: 0.5, min_share: 0.5, min_weight: 1.0, means })?.read(ctx)?);
                Ok(())
            })?,
            macs,
        ));
    }
    Ok(rows)
}

/// Random blobs and bars on a gradient: structure at all orientations.
fn scene(w: usize, h: usize, r: &mut Rng) -> Vec<f32> {
    let mut img: Vec<f32> = (0..w * h).map(|i| 0.3 + 0.2 * ((i % w) as f32 / w as f32)).collect();
    for _ in 0..80 {
        let (cx, cy, rad, v) = (r.uniform_f32(0.0, w as f32), r.uniform_f32(0.0, h as f32), r.uniform_f32(4.0, 30.0), r.uniform_f32(0.0, 1.0));
        for y in 0..h {
            for x in 0..w {
                if (x as f32 - cx).abs().max((y as f32 - cy).abs() * 0.5) < rad {
                    img[y * w + x] = v;
                }
            }
        }
    }
    img
}

/// Runs `sccloc bench structural`: prints one row per case (table or JSON).
pub fn run(a: StructuralArgs) -> anyhow::Result<()> {
    let ctx = a.gpu.open()?;
    let summary = ctx.summary();
    let mut r = Rng::new(0x7374_7275);
    let ctx = &ctx;
    if a.retrieval {
        let rows = retrieval_rows(ctx, a.iters, &mut r)?;
        return print_rows(&a, &summary, &rows);
    }
    let img = Tensor::from_f32(ctx, "crop", &[CROP_SIDE, CROP_SIDE], &r.vec_f32(CROP_SIDE * CROP_SIDE, 0.0, 1.0))?;
    let base = Tensor::from_f32(ctx, "base", &[BINS, BASE_SIDE, BASE_SIDE], &r.vec_f32(BINS * BASE_SIDE * BASE_SIDE, 0.0, 1.0))?;
    let half = BASE_SIDE / 2;
    let lvl4 = Tensor::from_f32(ctx, "stride 4", &[BINS, half, half], &r.vec_f32(BINS * half * half, 0.0, 1.0))?;
    let coarse =
        Tensor::from_f32(ctx, "coarse", &[COARSE_CHANNELS, COARSE_SIDE, COARSE_SIDE], &r.vec_f32(COARSE_CHANNELS * COARSE_SIDE * COARSE_SIDE, -1.0, 1.0))?;
    let seeds = |n: usize, side: usize, r: &mut Rng| -> Vec<[f32; 4]> {
        (0..n)
            .map(|_| {
                let (x, y) = (r.uniform_f32(8.0, side as f32 - 8.0), r.uniform_f32(8.0, side as f32 - 8.0));
                [x, y, x + r.uniform_f32(-2.0, 2.0), y + r.uniform_f32(-2.0, 2.0)]
            })
            .collect()
    };
    let (p2, p4, pw) = (seeds(GUIDED_SEEDS, BASE_SIDE, &mut r), seeds(GUIDED_SEEDS, half, &mut r), seeds(WIDE_SEEDS, half, &mut r));
    let n = (COARSE_SIDE * COARSE_SIDE) as f64;
    let mut rows = Vec::new();
    let it = a.iters;
    let px = (CROP_SIDE * CROP_SIDE) as f64;
    rows.push(row(
        "gradient_bins_pooled",
        format!("{CROP_SIDE}² /2"),
        time_calls(ctx, it, || {
            drop(structural::gradient_bins_pooled(ctx, &img, BINS, 2)?);
            Ok(())
        })?,
        px * 16.0,
    ));
    let cells = (BINS * BASE_SIDE * BASE_SIDE) as f64;
    rows.push(row(
        "blur σ=1 (r=3)",
        format!("{BINS}x{BASE_SIDE}²"),
        time_calls(ctx, it, || {
            drop(structural::blur(ctx, &base, 1.0)?);
            Ok(())
        })?,
        cells * 14.0,
    ));
    rows.push(row(
        "orient_norm",
        format!("{BINS}x{BASE_SIDE}²"),
        time_calls(ctx, it, || {
            drop(structural::orient_norm(ctx, &base, true, 0.05)?);
            Ok(())
        })?,
        cells * 4.0,
    ));
    rows.push(row(
        "pool /8",
        format!("{BINS}x{BASE_SIDE}²"),
        time_calls(ctx, it, || {
            drop(structural::pool(ctx, &base, 8)?);
            Ok(())
        })?,
        cells,
    ));
    rows.push(row(
        "corr_all",
        format!("{}x{}x{COARSE_CHANNELS}", n, n),
        time_calls(ctx, it, || {
            drop(correlation::corr_all(ctx, &coarse, &coarse)?);
            Ok(())
        })?,
        n * n * COARSE_CHANNELS as f64,
    ));
    let s = correlation::corr_all(ctx, &coarse, &coarse)?;
    rows.push(row(
        "best_along rows+cols",
        format!("{n}x{n}"),
        time_calls(ctx, it, || {
            drop(correlation::best_along(ctx, &s, Along::Rows, COARSE_SIDE, 1, 0.1)?);
            drop(correlation::best_along(ctx, &s, Along::Cols, COARSE_SIDE, 1, 0.1)?);
            Ok(())
        })?,
        2.0 * n * n,
    ));
    // corr_patch MACs: points × offsets × taps × channels.
    let cp = |pts: usize, rad: usize, patch: usize| (pts * (2 * rad + 1).pow(2) * (2 * patch + 1).pow(2) * BINS) as f64;
    rows.push(row(
        "pack_map",
        format!("{BINS}x{BASE_SIDE}²"),
        time_calls(ctx, it, || {
            drop(correlation::pack_map(ctx, &base)?);
            Ok(())
        })?,
        0.0,
    ));
    let (m2, m4) = (correlation::pack_map(ctx, &base)?, correlation::pack_map(ctx, &lvl4)?);
    // A 2° rotation about the map centre (cells) with its orientation turn (bins of 20°).
    let frame = |side: usize| {
        let (sn, cs) = 2f32.to_radians().sin_cos();
        let c = side as f32 / 2.0;
        correlation::TemplateFrame { homography: [cs, -sn, c - cs * c + sn * c, sn, cs, c - sn * c - cs * c, 0.0, 0.0, 1.0], bins: BINS, bin_shift: 2.0 / 20.0 }
    };
    let (f2, f4) = (frame(BASE_SIDE), frame(half));
    rows.push(row(
        "corr_patch r=3 P=4 s=3",
        format!("{GUIDED_SEEDS} pts, {BASE_SIDE}²"),
        time_calls(ctx, it, || {
            drop(correlation::corr_patch_packed(ctx, &m2, &m2, &f2, &p2, 3, 4, 3)?);
            Ok(())
        })?,
        cp(GUIDED_SEEDS, 3, 4),
    ));
    rows.push(row(
        "corr_patch r=4 P=3 s=2",
        format!("{GUIDED_SEEDS} pts, {half}²"),
        time_calls(ctx, it, || {
            drop(correlation::corr_patch_packed(ctx, &m4, &m4, &f4, &p4, 4, 3, 2)?);
            Ok(())
        })?,
        cp(GUIDED_SEEDS, 4, 3),
    ));
    rows.push(row(
        "corr_patch r=16 P=3 s=2",
        format!("{WIDE_SEEDS} pts, {half}²"),
        time_calls(ctx, it, || {
            drop(correlation::corr_patch_packed(ctx, &m4, &m4, &f4, &pw, 16, 3, 2)?);
            Ok(())
        })?,
        cp(WIDE_SEEDS, 16, 3),
    ));
    // One whole registration: a 580² crop against a 320×256 query cut from it (shifted).
    let scene = scene(CROP_SIDE, CROP_SIDE, &mut r);
    let (qw, qh, ox, oy) = (320usize, 256usize, 131usize, 97usize);
    let q: Vec<f32> = (0..qw * qh).map(|i| 1.0 - scene[(oy + i / qw) * CROP_SIDE + ox + i % qw]).collect();
    let (fixed, moving) = (GrayImage { w: CROP_SIDE, h: CROP_SIDE, data: scene }, GrayImage { w: qw, h: qh, data: q });
    let params = RegisterParams::default();
    let mut inliers = 0;
    let t = time_calls(ctx, it.min(3), || {
        inliers = register(ctx, &fixed, &moving, &params)?.num_inliers;
        Ok(())
    })?;
    rows.push(row("register (global + guided)", format!("{CROP_SIDE}² vs {qw}x{qh}, {inliers} inliers"), t, 0.0));
    // The pipeline's per-candidate cost: the query's side (features, hypotheses) prepared once.
    let side = MovingSide::new(ctx, &moving, &params)?;
    let t = time_calls(ctx, it.min(3), || {
        inliers = register_side(ctx, &fixed, &side, &params, None)?.num_inliers;
        Ok(())
    })?;
    rows.push(row("register_side (query side kept)", format!("{CROP_SIDE}² vs {qw}x{qh}, {inliers} inliers"), t, 0.0));

    print_rows(&a, &summary, &rows)
}

fn print_rows(a: &StructuralArgs, summary: &scc_loc::gpu::AdapterSummary, rows: &[BenchRow]) -> anyhow::Result<()> {
    let load = std::fs::read_to_string("/proc/loadavg").ok().map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "));
    if a.json {
        println!("{}", serde_json::to_string_pretty(&serde_json::json!({ "adapter": summary, "iters": a.iters, "load_average": load, "rows": rows }))?);
    } else {
        println!("adapter {} ({}, {}), kernel variant {}", summary.name, summary.backend, summary.device_type, summary.variant);
        if let Some(l) = &load {
            println!("load average {l}; {} timed runs per case after a warm-up (register: at most 3)", a.iters);
        }
        println!("{:<28} {:>34} {:>10} {:>10} {:>8} {:>9}", "kernel", "shape", "median ms", "min ms", "GFLOP/s", "cpu ms");
        for r in rows {
            let cpu = r.cpu_ms.map(|c| format!("{c:.0}")).unwrap_or_else(|| "-".into());
            let gf = if r.gflops > 0.0 { format!("{:.2}", r.gflops) } else { "-".into() };
            println!("{:<28} {:>34} {:>10.1} {:>10.1} {:>8} {:>9}", r.kernel, r.shape, r.median_ms, r.min_ms, gf, cpu);
        }
    }
    Ok(())
}
