//! `sccloc build-db`: precompute the map-fixed tile database of a region (DINOv2 GeM at every
//! grid centre, heading bin and tile side), reused by `eval` and `localize` through `--db`.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use scc_loc::geo::query::load_queries;
use scc_loc::geo::region::Region;
use scc_loc::geo::search::{block_size, rotate_geometry, search_area, SearchParams};
use scc_loc::model::SafetensorsFile;
use scc_loc::retrieval::database::{build_database, planned_tiles, side_bins_px, weights_fingerprint, BackboneId, BuildParams, DEFAULT_HEADING_STEP_DEG};

use crate::common::PipelineArgs;

fn parse_box(s: &str) -> Result<[f64; 4], String> {
    let v: Vec<f64> = s.split(',').map(|x| x.trim().parse::<f64>().map_err(|_| format!("bad number {x:?}"))).collect::<Result<_, _>>()?;
    v.try_into().map_err(|_| "expected E0,N0,E1,N1".to_string())
}

/// Arguments of `sccloc build-db`.
#[derive(Args)]
#[command(
    after_help = "Example:\n  sccloc build-db --root data --region demo --weights dinov2_vitl14.safetensors \\\n      --out demo.db.safetensors --heading-step 10\n  sccloc eval --root data --region demo --weights dinov2_vitl14.safetensors --db demo.db.safetensors"
)]
pub struct BuildDbArgs {
    /// Dataset root (holds Regions_params/ and Data/).
    #[arg(long)]
    pub root: PathBuf,
    /// Region name (Regions_params/REGION.yaml).
    #[arg(long)]
    pub region: String,
    /// Output database (safetensors).
    #[arg(long)]
    pub out: PathBuf,
    /// Split whose query metadata gives the tile sides (when --tile-sides-m is not given).
    #[arg(long, default_value = "test")]
    pub split: String,
    /// Tile sides, metres, comma-separated (default: the sides the pipeline would use for the
    /// split's queries, in bins within retrieval.database_side_tolerance).
    #[arg(long, value_delimiter = ',')]
    pub tile_sides_m: Vec<f64>,
    /// Heading-bin step, degrees (a query is ranked at the nearest bin: error ≤ step/2).
    #[arg(long, default_value_t = DEFAULT_HEADING_STEP_DEG)]
    pub heading_step: f64,
    /// Only tile centres inside this UTM box "E0,N0,E1,N1".
    #[arg(long, value_parser = parse_box, allow_hyphen_values = true)]
    pub limit_area: Option<[f64; 4]>,
    /// Print no progress bar.
    #[arg(long, short)]
    pub quiet: bool,
    #[command(flatten)]
    pub pipeline: PipelineArgs,
}

pub fn run(a: BuildDbArgs) -> anyhow::Result<()> {
    let Some(wpath) = a.pipeline.weights.clone() else { bail!("build-db needs --weights W.safetensors (the database holds DINOv2 descriptors)") };
    let cfg = a.pipeline.config()?;
    let region = Region::load(&a.root, &a.region)?;
    let res = region.ref_transform.res;
    let tiling = scc_loc::geo::search::TileParams {
        s_gsd: cfg.tiles.s_gsd,
        cover_percent: cfg.tiles.cover_percent,
        min_block: cfg.tiles.min_block,
        min_valid: cfg.tiles.min_valid,
    };
    let sides_px: Vec<usize> = if !a.tile_sides_m.is_empty() {
        let px: Vec<usize> = a
            .tile_sides_m
            .iter()
            .map(|&m| {
                let p = (m / res).round().max(0.0) as usize;
                (p + p % 2).max(tiling.min_block)
            })
            .collect();
        side_bins_px(&px, 0.0, tiling.min_block)
    } else {
        // The block the pipeline would use for each query (at its true position's search area).
        let queries = load_queries(&a.root, &a.split, &a.region)
            .with_context(|| format!("reading the {} queries to derive tile sides (or give --tile-sides-m)", a.split))?;
        let mut need = Vec::new();
        for q in queries.into_iter().flatten() {
            let m = &q.meta;
            let Ok((e, n)) = region.from_wgs84(m.lat, m.lon) else { continue };
            let Ok(area) = search_area(&region.ref_transform, region.ref_size, e, n, &SearchParams { side_m: cfg.search.side_m }) else { continue };
            let g = rotate_geometry(&area, m.yaw);
            let b = block_size(m.width, m.height, m.gsd(), res, (g.width, g.height), &tiling);
            need.push(b.0.min(b.1));
        }
        if need.is_empty() {
            bail!("no usable query in {}/Data/metadata/{}_Thermal.json for region {}: give --tile-sides-m", a.root.display(), a.split, a.region);
        }
        side_bins_px(&need, cfg.retrieval.database_side_tolerance, tiling.min_block)
    };
    let params = BuildParams {
        sides_px: sides_px.clone(),
        heading_step_deg: a.heading_step,
        tiles: tiling,
        dinov2_size: cfg.retrieval.dinov2_size,
        limit_area: a.limit_area,
    };
    let ctx = a.pipeline.gpu.open()?;
    let model = a.pipeline.backbone(&ctx)?.context("loading the backbone")?;
    let f = SafetensorsFile::open(&wpath).with_context(|| format!("opening weights {}", wpath.display()))?;
    let id = BackboneId { weights: weights_fingerprint(&f)?, storage: if a.pipeline.f16 { "f16" } else { "f32" }.into() };
    let total = planned_tiles(&region, &params);
    let sides_m: Vec<String> = sides_px.iter().map(|&b| format!("{:.1}", b as f64 * res)).collect();
    eprintln!("region {}: sides {} m, heading step {}°, {} tiles to render on {}", a.region, sides_m.join(", "), a.heading_step, total, ctx.adapter_label());
    let bar = if a.quiet { ProgressBar::hidden() } else { ProgressBar::new(total as u64) };
    bar.set_style(ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} tiles, eta {eta}").unwrap_or_else(|_| ProgressStyle::default_bar()));
    let t0 = Instant::now();
    let mut db = build_database(&ctx, &region, &model, &id, &params, |done, _| bar.set_position(done as u64))?;
    bar.finish_and_clear();
    let build_s = t0.elapsed().as_secs_f64();
    db.save(&a.out)?;
    let size = std::fs::metadata(&a.out).map(|m| m.len()).unwrap_or(0);
    println!(
        "wrote {}: {} entries ({} rendered), D = {}, {:.2} MiB, built in {:.1} s",
        a.out.display(),
        db.len(),
        total,
        db.dim,
        size as f64 / (1 << 20) as f64,
        build_s
    );
    Ok(())
}
