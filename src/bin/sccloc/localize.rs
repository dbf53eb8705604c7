//! `sccloc localize`: one frame.

use std::path::PathBuf;

use anyhow::{bail, Context};
use clap::Args;
use scc_loc::geo::prior::{evaluation_prior, PriorSource};
use scc_loc::geo::query::load_queries;
use scc_loc::geo::region::Region;
use scc_loc::geo::utm::{utm_distance, wgs84_to_utm};
use scc_loc::imaging::load_image;
use scc_loc::pipeline::QueryInput;

use crate::common::PipelineArgs;

fn parse_en(s: &str) -> Result<(f64, f64), String> {
    let (e, n) = s.split_once(',').ok_or("expected E,N")?;
    Ok((e.trim().parse().map_err(|_| "bad easting")?, n.trim().parse().map_err(|_| "bad northing")?))
}

/// Arguments of `sccloc localize`.
#[derive(Args)]
pub struct LocalizeArgs {
    /// Dataset root (holds Regions_params/ and Data/).
    #[arg(long)]
    pub root: PathBuf,
    /// Region name.
    #[arg(long)]
    pub region: String,
    /// The query frame: a path, or the metadata's name relative to `--root` (e.g.
    /// `./Data/Thermal-UAV/test/...`). Its telemetry comes from the split's metadata (matched by
    /// file name).
    #[arg(long)]
    pub image: PathBuf,
    /// Split whose metadata holds the frame's telemetry.
    #[arg(long, default_value = "test")]
    pub split: String,
    /// Position prior "E,N" (UTM metres). Without it the evaluation prior is used: the
    /// metadata's position plus the authors' seeded ±120 m offset.
    #[arg(long, value_parser = parse_en, allow_hyphen_values = true)]
    pub prior: Option<(f64, f64)>,
    /// Override the yaw prior, degrees clockwise from north.
    #[arg(long, allow_hyphen_values = true)]
    pub yaw: Option<f64>,
    /// Override the pitch prior, degrees (−90 = nadir).
    #[arg(long, allow_hyphen_values = true)]
    pub pitch: Option<f64>,
    /// Override the height above the view-centre ground, metres.
    #[arg(long)]
    pub rel_height: Option<f64>,
    /// Print the result as JSON.
    #[arg(long)]
    pub json: bool,
    /// Write pictures into this folder.
    #[arg(long)]
    pub viz: Option<PathBuf>,
    #[command(flatten)]
    pub pipeline: PipelineArgs,
}

pub fn run(a: LocalizeArgs) -> anyhow::Result<()> {
    let region = Region::load(&a.root, &a.region)?;
    let file = a.image.file_name().and_then(|f| f.to_str()).context("--image has no file name")?.to_string();
    let queries = load_queries(&a.root, &a.split, &a.region)?;
    let file_of = |name: &str| std::path::Path::new(name).file_name().and_then(|f| f.to_str()).map(str::to_string);
    // An entry for this frame that failed to load is reported as `eval` reports it (naming the
    // field), not as missing telemetry.
    let found = queries.iter().find(|q| match q {
        Ok(q) => q.image_path.file_name().and_then(|f| f.to_str()) == Some(file.as_str()),
        Err(scc_loc::geo::GeoError::Query { query, .. }) => file_of(query).as_deref() == Some(file.as_str()),
        Err(_) => false,
    });
    if let Some(Err(e)) = found {
        bail!("telemetry of {file} in {}/Data/metadata/{}_Thermal.json: {e}", a.root.display(), a.split);
    }
    let Some(Ok(q)) = found else {
        bail!("no telemetry for {file} in {}/Data/metadata/{}_Thermal.json (region {})", a.root.display(), a.split, a.region);
    };
    let mut meta = q.meta.clone();
    if let Some(y) = a.yaw {
        meta.yaw = y;
    }
    if let Some(p) = a.pitch {
        meta.pitch = p;
    }
    if let Some(h) = a.rel_height {
        meta.rel_height = h;
    }
    // The metadata names frames relative to the dataset root; accept that form as well.
    let image_path = if a.image.exists() || a.image.is_absolute() { a.image.clone() } else { a.root.join(&a.image) };
    let image = load_image(&image_path).with_context(|| format!("--image {} (also looked under --root {})", a.image.display(), a.root.display()))?;
    let (te, tn) = wgs84_to_utm(meta.lat, meta.lon, region.zone);
    let prior = a.prior.unwrap_or_else(|| evaluation_prior(&PriorSource::default(), &meta.name, te, tn));
    let ctx = a.pipeline.gpu.open()?;
    let loc = a.pipeline.open_localizer(&ctx)?;
    let l = loc.localize(&region, &QueryInput { name: meta.name.clone(), image, meta: meta.clone(), prior }, a.viz.is_some());
    if a.json {
        println!("{}", serde_json::to_string_pretty(&l)?);
    } else {
        match (&l.position, &l.error) {
            (Some(p), _) => {
                println!("position  E {:.2}  N {:.2}  (lat {:.7}, lon {:.7})  alt {:.1} m", p.e, p.n, p.lat, p.lon, p.alt);
                println!("attitude  yaw {:.2}°  pitch {:.2}°", l.yaw_deg.unwrap_or(f64::NAN), l.pitch_deg.unwrap_or(f64::NAN));
                println!(
                    "selected  candidate {} of {}, reliability {:.3}",
                    l.selected_rank.map_or(0, |r| r + 1),
                    l.candidates.len(),
                    l.reliability.unwrap_or(f64::NAN)
                );
                println!("metadata position is {:.2} m away", utm_distance((p.e, p.n), (te, tn)));
            }
            (None, Some(e)) => println!("failed: {e}"),
            _ => println!("no estimate"),
        }
        if let Some(u) = &l.database {
            match (u.used, &u.note) {
                (true, _) => println!(
                    "database  {} used: heading bin {:.0}°, side {:.1} m, {} tiles ranked",
                    u.path,
                    u.heading_bin_deg.unwrap_or(f64::NAN),
                    u.side_m.unwrap_or(f64::NAN),
                    u.ranked
                ),
                (false, note) => println!("database  {} not used: {}", u.path, note.as_deref().unwrap_or("?")),
            }
        }
        let t: Vec<String> = l.stage_time_s.iter().map(|(k, v)| format!("{k} {v:.2}s")).collect();
        println!("time      {:.2} s ({})", l.time_s, t.join(", "));
    }
    if let Some(dir) = &a.viz {
        let rec = scc_loc::eval::QueryRecord {
            name: meta.name.clone(),
            truth: Some(scc_loc::geo::GeoPoint { e: te, n: tn, lat: meta.lat, lon: meta.lon, alt: meta.abs_height }),
            predicted: l.position,
            error_m: l.position.map(|p| utm_distance((p.e, p.n), (te, tn))),
            reliability: l.reliability,
            error: l.error.clone(),
            ..Default::default()
        };
        // After the result is printed: a picture that cannot be written does not hide the position.
        crate::viz::write_query_pictures(dir, &region, &rec, &l).with_context(|| format!("--viz {}", dir.display()))?;
    }
    if l.position.is_none() {
        std::process::exit(2);
    }
    Ok(())
}
