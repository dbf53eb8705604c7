//! `sccloc simulate`: a dataset in the authors' layout from an mmim pair (or any folder with
//! fixed.png, moving.png, gt.json), with rendered query frames and a separate ground truth;
//! with `--mosaic`, a large region tiled from one or more pairs, written as tiled, compressed
//! GeoTIFFs row of tiles by row of tiles (scc_loc::sim::mosaic).

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use scc_loc::geo::query::load_queries;
use scc_loc::geo::region::Region;
use scc_loc::geo::tiff_write::{BigTiff, TiledOptions, DEFAULT_DEFLATE_LEVEL, DEFAULT_TILE_PX};
use scc_loc::sim::mosaic::{simulate_mosaic, MosaicParams};
use scc_loc::sim::{scene_from_pair, simulate, DsmSource, FrameFormat, GivenPose, SimParams, TerrainParams, PITCH_RANGE_DEG, SIM_MAP_RES_M};
use scc_loc::util::lock::OutLock;

/// Arguments of `sccloc simulate`.
#[derive(Args)]
pub struct SimulateArgs {
    /// Pair folder with fixed.png, moving.png and gt.json (e.g. data/mmim/VIS_IR/VIS_IR_2);
    /// with --mosaic it may be given several times (the region draws its cells from them all).
    #[arg(long, required = true)]
    pub pair: Vec<PathBuf>,
    /// Tile the pairs into a square region of --region-size-m at --gsd (rotated and mirrored
    /// crops per cell), written as tiled, Deflate-compressed GeoTIFFs, with the queries spread
    /// across it.
    #[arg(long, conflicts_with_all = ["poses", "dsm"])]
    pub mosaic: bool,
    /// Side of the mosaicked region, metres.
    #[arg(long, default_value_t = MosaicParams::default().region_size_m, requires = "mosaic")]
    pub region_size_m: f64,
    /// Ground sample distance of the mosaicked ortho-photo and DSM, metres per pixel.
    #[arg(long, default_value_t = MosaicParams::default().gsd_m, requires = "mosaic")]
    pub gsd: f64,
    /// TIFF tile side of the mosaicked rasters, pixels (a multiple of 16).
    #[arg(long, default_value_t = DEFAULT_TILE_PX, requires = "mosaic")]
    pub tiff_tile: u32,
    /// Deflate level of the mosaicked rasters, 0 (stored) to 9 (smallest).
    #[arg(long, default_value_t = DEFAULT_DEFLATE_LEVEL, requires = "mosaic")]
    pub deflate_level: u32,
    /// Write the mosaicked rasters as BigTIFF even when they would fit 4 GiB.
    #[arg(long, requires = "mosaic")]
    pub bigtiff: bool,
    /// Dataset root to write (created).
    #[arg(long)]
    pub out: PathBuf,
    /// Region name.
    #[arg(long, default_value = "sim")]
    pub region: String,
    /// Split.
    #[arg(long, default_value = "test")]
    pub split: String,
    /// Place folder.
    #[arg(long, default_value = "p1")]
    pub place: String,
    /// Number of random queries.
    #[arg(long, default_value_t = 10)]
    pub queries: usize,
    /// JSON list of given poses ({target_x, target_y, rel_height, yaw, pitch}; target in map
    /// pixels) instead of random ones.
    #[arg(long)]
    pub poses: Option<PathBuf>,
    /// DSM GeoTIFF co-registered with the map (default: smooth synthetic terrain).
    #[arg(long)]
    pub dsm: Option<PathBuf>,
    /// Synthetic terrain relief, metres.
    #[arg(long, default_value_t = TerrainParams::default().relief_m)]
    pub relief: f64,
    /// Frame width, pixels.
    #[arg(long, default_value_t = 320)]
    pub width: u32,
    /// Frame height, pixels.
    #[arg(long, default_value_t = 256)]
    pub height: u32,
    /// Height range above the view centre, metres, "lo,hi".
    #[arg(long, default_value = "100,160", value_parser = parse_heights)]
    pub rel_height: (f64, f64),
    /// Pitch range, degrees, "lo,hi" (−90 = nadir).
    #[arg(long, default_value = "-90,-60", value_parser = parse_pitch, allow_hyphen_values = true)]
    pub pitch: (f64, f64),
    /// Yaw range, degrees, "lo,hi".
    #[arg(long, default_value = "0,360", value_parser = parse_range)]
    pub yaw: (f64, f64),
    /// Uniform yaw error of the metadata, ± degrees.
    #[arg(long, default_value_t = 0.0)]
    pub yaw_error: f64,
    /// Uniform pitch error of the metadata, ± degrees.
    #[arg(long, default_value_t = 0.0)]
    pub pitch_error: f64,
    /// Uniform height error of the metadata, ± metres.
    #[arg(long, default_value_t = 0.0)]
    pub height_error: f64,
    /// Further uniform height error, ± percent of the true height above the view centre.
    #[arg(long, default_value_t = 0.0)]
    pub height_error_percent: f64,
    /// Seed of poses, errors and terrain.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Write PNG frames instead of JPG.
    #[arg(long)]
    pub png: bool,
    /// Map resolution, metres per pixel (a pair's pixels are this wide on the ground; coarser
    /// than the default gives a larger map).
    #[arg(long, default_value_t = SIM_MAP_RES_M)]
    pub map_res: f64,
}

fn parse_range(s: &str) -> Result<(f64, f64), String> {
    let v: Vec<&str> = s.split(',').collect();
    if v.len() != 2 {
        return Err(format!("expected lo,hi, got {s:?}"));
    }
    let a: f64 = v[0].trim().parse().map_err(|e| format!("{s:?}: {e}"))?;
    let b: f64 = v[1].trim().parse().map_err(|e| format!("{s:?}: {e}"))?;
    if !(a.is_finite() && b.is_finite()) {
        return Err(format!("{s:?}: both ends must be finite numbers"));
    }
    if a > b {
        return Err(format!("{s:?}: lo > hi"));
    }
    Ok((a, b))
}

/// `--pitch`: a range inside the simulator's [`PITCH_RANGE_DEG`] (clap names the flag).
fn parse_pitch(s: &str) -> Result<(f64, f64), String> {
    let (a, b) = parse_range(s)?;
    let (lo, hi) = PITCH_RANGE_DEG;
    if a < lo || b > hi {
        return Err(format!("{s:?}: the pitch range must lie inside [{lo}, {hi}] degrees (-90 = nadir, 0 = horizon)"));
    }
    Ok((a, b))
}

/// `--rel-height`: heights above the view centre, positive metres.
fn parse_heights(s: &str) -> Result<(f64, f64), String> {
    let (a, b) = parse_range(s)?;
    if !(a > 0.0 && b.is_finite()) {
        return Err(format!("{s:?}: heights above the view centre must be finite and > 0 m"));
    }
    Ok((a, b))
}

pub fn run(a: SimulateArgs) -> anyhow::Result<()> {
    let dsm = match &a.dsm {
        Some(p) => DsmSource::File(p.clone()),
        None => DsmSource::Synthetic(TerrainParams { relief_m: a.relief, seed: a.seed, ..TerrainParams::default() }),
    };
    // One simulation at a time writes a dataset folder (held until this returns).
    let lock = OutLock::acquire(&a.out).with_context(|| format!("--out {}", a.out.display()))?;
    if let Some(note) = &lock.note {
        eprintln!("note: {note}");
    }
    let t0 = std::time::Instant::now();
    let poses: Option<Vec<GivenPose>> = match &a.poses {
        Some(p) => Some(
            serde_json::from_str(&std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?)
                .with_context(|| format!("parsing {}", p.display()))?,
        ),
        None => None,
    };
    let params = SimParams {
        region: a.region.clone(),
        split: a.split.clone(),
        place: a.place,
        queries: a.queries,
        poses,
        width: a.width,
        height: a.height,
        rel_height_m: a.rel_height,
        pitch_deg: a.pitch,
        yaw_deg: a.yaw,
        yaw_error_deg: a.yaw_error,
        pitch_error_deg: a.pitch_error,
        height_error_m: a.height_error,
        height_error_percent: a.height_error_percent,
        seed: a.seed,
        format: if a.png { FrameFormat::Png } else { FrameFormat::Jpg },
        ..SimParams::default()
    };
    let out = if a.mosaic {
        // A mosaic has its own map GSD (--gsd).
        anyhow::ensure!(a.map_res == SIM_MAP_RES_M, "--map-res applies to a single pair; a mosaic's map resolution is --gsd");
        let mp = MosaicParams {
            region_size_m: a.region_size_m,
            gsd_m: a.gsd,
            terrain: TerrainParams { relief_m: a.relief, seed: a.seed, res_m: a.gsd, ..TerrainParams::default() },
            tiff: TiledOptions {
                tile_px: a.tiff_tile,
                deflate_level: a.deflate_level,
                bigtiff: if a.bigtiff { BigTiff::Always } else { BigTiff::Auto },
                nodata: None,
            },
            seed: a.seed,
        };
        let m = simulate_mosaic(&a.pair, &mp, &params, &a.out).context("writing the mosaicked dataset")?;
        let mb = |b: u64| b as f64 / (1 << 20) as f64;
        for (what, f) in [("ortho", &m.ortho), ("dsm", &m.dsm)] {
            println!(
                "{what:<11} {} ({}×{} tiles of {} px, Deflate, {}{:.1} MiB of {:.1} MiB raw)",
                f.path.display(),
                f.tiles.0,
                f.tiles.1,
                a.tiff_tile,
                if f.bigtiff { "BigTIFF, " } else { "" },
                mb(f.file_bytes),
                mb(f.raw_bytes)
            );
        }
        println!("mosaic      {}×{} px from {} pair(s) in cells of {} px", m.size_px.0, m.size_px.1, a.pair.len(), m.cell_px);
        m.sim
    } else {
        anyhow::ensure!(a.pair.len() == 1, "--pair is given {} times: several pairs need --mosaic", a.pair.len());
        let pair = &a.pair[0];
        let mut scene = scene_from_pair(pair, &dsm).with_context(|| format!("building the scene from {}", pair.display()))?;
        if a.map_res != SIM_MAP_RES_M {
            scene = scene.at_map_resolution(a.map_res, &dsm).context("--map-res")?;
        }
        simulate(&scene, &params, &a.out).context("writing the dataset")?
    };
    let dt = t0.elapsed();
    // Read it back through the same loaders the evaluation uses.
    let region = Region::load(&a.out, &a.region).context("reading the region back")?;
    let queries = load_queries(&a.out, &a.split, &a.region).context("reading the metadata back")?;
    let ok = queries.iter().filter(|q| q.is_ok()).count();
    for q in queries.iter().filter_map(|q| q.as_ref().err()) {
        eprintln!("warning: {q}");
    }
    println!(
        "map         {}×{} px at {} m/px, EPSG:{} (E {:.1}, N {:.1})",
        region.ref_size.0,
        region.ref_size.1,
        region.ref_transform.res,
        region.crs.epsg(),
        region.ref_transform.x0,
        region.ref_transform.y0
    );
    println!("dsm         {}×{} px at {} m/px", region.dsm_size.0, region.dsm_size.1, region.dsm_transform.res);
    println!("queries     {ok} of {} load back", out.metadata.len());
    println!("region      {}", out.region_yaml.display());
    println!("metadata    {}", out.metadata_json.display());
    println!("csv         {}", out.metadata_csv.display());
    println!("truth       {}", out.truth_json.display());
    println!("time        {:.2} s", dt.as_secs_f64());
    anyhow::ensure!(ok == out.metadata.len(), "only {ok} of {} queries load back", out.metadata.len());
    Ok(())
}
