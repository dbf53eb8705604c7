//! `sccloc localize`: one frame.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use clap::Args;
use scc_loc::geo::camera::CameraCalibration;
use scc_loc::geo::frame_tags::read_frame_telemetry;
use scc_loc::geo::prior::{evaluation_prior, PriorSource};
use scc_loc::geo::query::{load_queries, QueryMeta, METADATA_DIR, QUERY_MODALITY};
use scc_loc::geo::region::Region;
use scc_loc::geo::telemetry::{FrameTelemetry, PositionPrior};
use scc_loc::geo::utm::utm_distance;
use scc_loc::imaging::load_image;
use scc_loc::pipeline::{HeightReference, QueryInput};

use crate::common::{absolute_when_only_abs_height, PipelineArgs};

fn parse_pair(s: &str, what: [&str; 2]) -> Result<(f64, f64), String> {
    let (a, b) = s.split_once(',').ok_or(format!("expected {},{}", what[0], what[1]))?;
    let num = |t: &str, w: &str| t.trim().parse::<f64>().map_err(|_| format!("bad {w}: {:?}", t.trim()));
    Ok((num(a, what[0])?, num(b, what[1])?))
}

fn parse_en(s: &str) -> Result<(f64, f64), String> {
    parse_pair(s, ["E", "N"])
}

fn parse_latlon(s: &str) -> Result<(f64, f64), String> {
    parse_pair(s, ["LAT", "LON"])
}

fn parse_sensor(s: &str) -> Result<(f64, f64), String> {
    parse_pair(s, ["W", "H"])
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
    /// `./Data/Thermal-UAV/test/...`). Telemetry, field by field, from (later wins): the frame's
    /// own XMP/EXIF tags, the split's metadata entry for it (matched by file name; the
    /// metadata is optional), the command line.
    #[arg(long)]
    pub image: PathBuf,
    /// Split whose metadata may hold the frame's telemetry.
    #[arg(long, default_value = "test")]
    pub split: String,
    /// Position prior "E,N" (the map CRS's grid, metres: UTM for a UTM map). Without it (and without
    /// --prior-latlon): the frame's GPS tags, or for a metadata frame the evaluation prior (the
    /// metadata's position plus the authors' seeded ±120 m offset).
    #[arg(long, value_parser = parse_en, allow_hyphen_values = true, conflicts_with = "prior_latlon")]
    pub prior: Option<(f64, f64)>,
    /// Position prior "LAT,LON" (WGS84 degrees).
    #[arg(long, value_parser = parse_latlon, allow_hyphen_values = true)]
    pub prior_latlon: Option<(f64, f64)>,
    /// Yaw: heading of the image's up direction, degrees clockwise from north.
    #[arg(long, allow_hyphen_values = true)]
    pub yaw: Option<f64>,
    /// Gimbal pitch, degrees (−90 = nadir).
    #[arg(long, allow_hyphen_values = true)]
    pub pitch: Option<f64>,
    /// Roll, degrees (default 0).
    #[arg(long, allow_hyphen_values = true)]
    pub roll: Option<f64>,
    /// Height, metres: above the view-centre ground (telemetry.height_reference = "ground", the
    /// default) or above the take-off point ("take_off").
    #[arg(long, visible_alias = "rel-height", allow_hyphen_values = true)]
    pub height_agl: Option<f64>,
    /// Camera height in the DSM's height system, metres. Given without a height above the
    /// ground, the height above the view-centre ground comes from the DSM
    /// (telemetry.height_reference = "absolute").
    #[arg(long, allow_hyphen_values = true)]
    pub abs_height: Option<f64>,
    /// Calibrated camera "fx,fy,cx,cy[,k1,k2,p1,p2,k3]": pixels of the full frame, then OpenCV's
    /// distortion coefficients.
    #[arg(long, value_parser = CameraCalibration::parse, allow_hyphen_values = true)]
    pub camera: Option<CameraCalibration>,
    /// Focal length, millimetres (with --sensor-mm: the pinhole camera).
    #[arg(long)]
    pub focal_mm: Option<f64>,
    /// Sensor size "W,H", millimetres.
    #[arg(long, value_parser = parse_sensor)]
    pub sensor_mm: Option<(f64, f64)>,
    /// Print the result as JSON.
    #[arg(long)]
    pub json: bool,
    /// Write pictures into this folder.
    #[arg(long)]
    pub viz: Option<PathBuf>,
    #[command(flatten)]
    pub pipeline: PipelineArgs,
}

impl LocalizeArgs {
    /// The command line's telemetry, the top layer.
    fn telemetry(&self) -> FrameTelemetry {
        let prior = match (self.prior, self.prior_latlon) {
            (Some((e, n)), _) => Some(PositionPrior::Utm { e, n }),
            (None, Some((lat, lon))) => Some(PositionPrior::LatLon { lat, lon }),
            (None, None) => None,
        };
        FrameTelemetry {
            yaw_deg: self.yaw,
            pitch_deg: self.pitch,
            roll_deg: self.roll,
            rel_height_m: self.height_agl,
            abs_height_m: self.abs_height,
            prior,
            camera: self.camera,
            focal_mm: self.focal_mm,
            sensor_diagonal_mm: self.sensor_mm.map(|(w, h)| w.hypot(h)),
            // The σs come from `--set telemetry.sigma_*` or the metadata entry.
            ..FrameTelemetry::default()
        }
    }
}

/// The frame's metadata entry, when the split's metadata file exists and lists it.
fn metadata_entry(a: &LocalizeArgs, file: &str) -> anyhow::Result<Option<(QueryMeta, PathBuf)>> {
    let path = a.root.join(METADATA_DIR).join(format!("{}_{QUERY_MODALITY}.json", a.split));
    if !path.is_file() {
        return Ok(None);
    }
    let queries = load_queries(&a.root, &a.split, &a.region)?;
    let file_of = |name: &str| Path::new(name).file_name().and_then(|f| f.to_str()).map(str::to_string);
    // An entry for this frame that failed to load is reported as `eval` reports it (naming the
    // field), not taken as an unlisted frame.
    let found = queries.iter().find(|q| match q {
        Ok(q) => q.image_path.file_name().and_then(|f| f.to_str()) == Some(file),
        Err(scc_loc::geo::GeoError::Query { query, .. }) => file_of(query).as_deref() == Some(file),
        Err(_) => false,
    });
    match found {
        Some(Err(e)) => bail!("telemetry of {file} in {}: {e}", path.display()),
        Some(Ok(q)) => Ok(Some((q.meta.clone(), q.image_path.clone()))),
        None => Ok(None),
    }
}

pub fn run(a: LocalizeArgs) -> anyhow::Result<()> {
    let region = Region::load(&a.root, &a.region)?;
    let file = a.image.file_name().and_then(|f| f.to_str()).context("--image has no file name")?.to_string();
    let entry = metadata_entry(&a, &file)?;
    // A path, a path relative to the dataset root (the metadata's form), or the name of a frame
    // the metadata lists.
    let image_path = match &entry {
        _ if a.image.exists() || a.image.is_absolute() => a.image.clone(),
        Some((_, listed)) if !a.root.join(&a.image).exists() => listed.clone(),
        _ => a.root.join(&a.image),
    };
    let image = load_image(&image_path).with_context(|| format!("--image {} (also looked under --root {})", a.image.display(), a.root.display()))?;
    let (iw, ih) = (image.width as u32, image.height as u32);
    let frame = read_frame_telemetry(&image_path, iw, ih)?;
    let frame_rel = frame.rel_height_m;
    let listed = entry.map(|(m, _)| m);
    let truth = match &listed {
        Some(m) => Some((region.from_wgs84(m.lat, m.lon).with_context(|| format!("the metadata position of {}", m.name))?, m.clone())),
        None => None,
    };
    let base = match &truth {
        Some(((te, tn), m)) => FrameTelemetry::from_meta(m, evaluation_prior(&PriorSource::default(), &m.name, *te, *tn)).over(&frame),
        None => frame,
    };
    let (name, (w, h)) = match &listed {
        Some(m) => (m.name.clone(), (m.width, m.height)),
        None => (image_path.display().to_string(), (iw, ih)),
    };
    let mut cfg = a.pipeline.config()?;
    let (meta, prior) = a.telemetry().over(&base).to_query(&name, w, h, &region.crs).map_err(|e| {
        let place = format!("{}/{METADATA_DIR}/{}_{QUERY_MODALITY}.json", a.root.display(), a.split);
        anyhow::anyhow!(
            "{e} (the frame's XMP/EXIF tags were read{})",
            if listed.is_some() { format!(", and {place}") } else { format!("; it is not listed in {place}") }
        )
    })?;
    let rel_from_frame_only = a.height_agl.is_none() && listed.is_none() && frame_rel.is_some();
    if rel_from_frame_only && cfg.telemetry.height_reference == HeightReference::Ground {
        eprintln!(
            "telemetry: the height {:.1} m is the frame's XMP RelativeAltitude (DJI: above the take-off point), used as the height above the view-centre ground; set telemetry.height_reference = \"take_off\" where the ground differs",
            meta.rel_height
        );
    }
    if absolute_when_only_abs_height(&mut cfg, &meta) {
        eprintln!("telemetry: no height above the ground, only abs_height {:.1} m: telemetry.height_reference = \"absolute\"", meta.abs_height);
    }
    if !a.json {
        let cam = match &meta.camera {
            Some(c) => format!("calibrated fx {:.1} fy {:.1} cx {:.1} cy {:.1}, distortion {:?}", c.fx, c.fy, c.cx, c.cy, c.distortion.coefficients()),
            None => format!("focal {:.2} mm, sensor diagonal {:.2} mm", meta.focal_len, meta.cam_size),
        };
        let metres = |h: f64| if h.is_nan() { "not given".to_string() } else { format!("{h:.1} m") };
        println!(
            "telemetry yaw {:.2}°  pitch {:.2}°  roll {:.2}°  height {} ({:?})  abs {}  prior E {:.1} N {:.1}  {cam}",
            meta.yaw,
            meta.pitch,
            meta.roll,
            metres(meta.rel_height),
            cfg.telemetry.height_reference,
            metres(meta.abs_height),
            prior.0,
            prior.1
        );
    }
    let ctx = a.pipeline.gpu.open()?;
    let loc = a.pipeline.open_localizer_with(&ctx, cfg)?;
    let l = loc.localize(&region, &QueryInput { name: meta.name.clone(), image, meta: meta.clone(), prior }, a.viz.is_some());
    let truth_point = truth.as_ref().map(|((te, tn), m)| scc_loc::geo::GeoPoint { e: *te, n: *tn, lat: m.lat, lon: m.lon, alt: m.abs_height, map: None });
    if a.json {
        println!("{}", serde_json::to_string_pretty(&l)?);
    } else {
        match (&l.position, &l.error) {
            (Some(p), _) => {
                println!("position  E {:.2}  N {:.2}  (lat {:.7}, lon {:.7})  alt {:.1} m", p.e, p.n, p.lat, p.lon, p.alt);
                if let Some(m) = p.map.filter(|m| region.crs.utm_zone().is_none() || m.x != p.e || m.y != p.n) {
                    println!("map CRS   EPSG:{}  x {:.2}  y {:.2}", m.epsg, m.x, m.y);
                }
                println!("attitude  yaw {:.2}°  pitch {:.2}°", l.yaw_deg.unwrap_or(f64::NAN), l.pitch_deg.unwrap_or(f64::NAN));
                println!(
                    "selected  candidate {} of {}, reliability {:.3}",
                    l.selected_rank.map_or(0, |r| r + 1),
                    l.candidates.len(),
                    l.reliability.unwrap_or(f64::NAN)
                );
                if let Some(t) = truth_point {
                    println!("metadata position is {:.2} m away", utm_distance((p.e, p.n), (t.e, t.n)));
                }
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
        if let Some(h) = l.height_above_ground_m {
            println!("height    {h:.1} m above the view-centre ground (used for GSD, footprint and tiles)");
        }
        let t: Vec<String> = l.stage_time_s.iter().map(|(k, v)| format!("{k} {v:.2}s")).collect();
        println!("time      {:.2} s ({})", l.time_s, t.join(", "));
    }
    if let Some(dir) = &a.viz {
        let rec = scc_loc::eval::QueryRecord {
            name: meta.name.clone(),
            truth: truth_point,
            predicted: l.position,
            error_m: l.position.zip(truth_point).map(|(p, t)| utm_distance((p.e, p.n), (t.e, t.n))),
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
