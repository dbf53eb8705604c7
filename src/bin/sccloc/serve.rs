//! `sccloc serve --stdio`: one warm localizer (GPU context, region, configuration and weights
//! loaded once) answering JSON lines.
//!
//! Request, one JSON object per line: `{"id": any (echoed), "image": "path", "name": "optional",
//! "telemetry": {...}, "set": ["key.path=value", ...]}`. `telemetry` has the keys of
//! `geo::telemetry::FrameTelemetry` (`yaw_deg`, `pitch_deg`, `roll_deg`, `rel_height_m`,
//! `abs_height_m`, `prior` as `{"utm": {"e": E, "n": N}}` or `{"lat_lon": {"lat": .., "lon": ..}}`,
//! `camera` as `{"fx", "fy", "cx", "cy", "distortion": {"k1", ...}}`, `focal_mm`,
//! `sensor_diagonal_mm`) and overrides the frame's XMP/EXIF field by field, as `localize`'s
//! command line does; `set` overrides the server's configuration for this request only.
//!
//! Answer, one line per request: the record `sccloc eval` writes to results.jsonl (no truth, so
//! no error or PDE), with `id`; a localization that fails is such a record with its `error`. A
//! request that cannot be run is `{"id", "error", "field"}` naming the field at fault, and the
//! server goes on with the next line.

use std::io::{BufRead, Write};
use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use scc_loc::config::apply_overrides;
use scc_loc::eval::{QueryRecord, Telemetry};
use scc_loc::geo::frame_tags::read_frame_telemetry;
use scc_loc::geo::region::Region;
use scc_loc::geo::telemetry::FrameTelemetry;
use scc_loc::geo::GeoError;
use scc_loc::imaging::load_image;
use scc_loc::pipeline::{Localizer, LocalizerConfig, QueryInput};
use serde_json::{json, Value};

use crate::common::{absolute_when_only_abs_height, PipelineArgs};

/// Arguments of `sccloc serve`.
#[derive(Args)]
pub struct ServeArgs {
    /// Dataset root (holds Regions_params/ and Data/).
    #[arg(long)]
    pub root: PathBuf,
    /// Region name.
    #[arg(long)]
    pub region: String,
    /// Serve JSON lines on stdin/stdout (the only transport so far).
    #[arg(long)]
    pub stdio: bool,
    #[command(flatten)]
    pub pipeline: PipelineArgs,
}

/// One request line.
#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Request {
    /// Echoed in the answer (also read from a request that does not parse, when it has one).
    #[serde(default)]
    id: Option<Value>,
    /// The frame (a path; relative to the server's working directory).
    image: PathBuf,
    /// Name in the record (default: the image path).
    #[serde(default)]
    name: Option<String>,
    /// Telemetry over the frame's own tags.
    #[serde(default)]
    telemetry: FrameTelemetry,
    /// Configuration overrides for this request, `key.path=value`.
    #[serde(default)]
    set: Vec<String>,
}

/// A request that cannot be run: the field at fault (when one is) and why.
struct BadRequest {
    field: Option<String>,
    message: String,
}

impl BadRequest {
    fn new(field: impl Into<String>, message: impl std::fmt::Display) -> Self {
        Self { field: Some(field.into()), message: message.to_string() }
    }
}

/// The field serde names in its message (`unknown field `x``, `missing field `x``), if any.
fn serde_field(message: &str) -> Option<String> {
    let start = message.find('`')? + 1;
    let len = message[start..].find('`')?;
    Some(message[start..start + len].to_string())
}

/// The warm state: the localizer and the configuration requests start from.
struct Server<'a> {
    region: Region,
    loc: Localizer<'a>,
    base: LocalizerConfig,
}

impl Server<'_> {
    /// The answer line to one request line.
    fn answer(&mut self, line: &str) -> Value {
        match self.run(line) {
            Ok((id, record)) => {
                let mut v = serde_json::to_value(&record).unwrap_or_else(|e| json!({ "error": format!("serialising the record: {e}") }));
                // The two derived fields eval's results.jsonl carries.
                v["retrieval_hit"] = Value::Bool(record.retrieval_hit(5));
                v["best_pde"] = json!(record.best_pde());
                v["id"] = id.unwrap_or(Value::Null);
                v
            }
            Err(b) => {
                let id = serde_json::from_str::<Value>(line).ok().and_then(|v| v.get("id").cloned());
                json!({ "id": id, "error": b.message, "field": b.field })
            }
        }
    }

    /// The request's id and its record.
    fn run(&mut self, line: &str) -> Result<(Option<Value>, QueryRecord), BadRequest> {
        let req: Request = serde_json::from_str(line).map_err(|e| {
            let message = e.to_string();
            BadRequest { field: serde_field(&message), message }
        })?;
        let mut cfg = apply_overrides(&self.base, &req.set).map_err(|e| BadRequest::new("set", e))?;
        cfg.validate().map_err(|e| BadRequest::new(e.key, &e))?;
        let image = load_image(&req.image).map_err(|e| BadRequest::new("image", e))?;
        let (iw, ih) = (image.width as u32, image.height as u32);
        let frame = read_frame_telemetry(&req.image, iw, ih).map_err(|e| BadRequest::new("image", e))?;
        let name = req.name.clone().unwrap_or_else(|| req.image.display().to_string());
        let (meta, prior) = req.telemetry.over(&frame).to_query(&name, iw, ih, self.region.zone).map_err(|e| match &e {
            GeoError::Query { field, .. } => BadRequest::new(format!("telemetry.{field}"), &e),
            _ => BadRequest { field: None, message: e.to_string() },
        })?;
        absolute_when_only_abs_height(&mut cfg, &meta);
        self.loc.config = cfg;
        let l = self.loc.localize(&self.region, &QueryInput { name: name.clone(), image, meta: meta.clone(), prior }, false);
        self.loc.config = self.base.clone();
        let record = QueryRecord {
            name,
            predicted: l.position,
            selected_rank: l.selected_rank,
            reliability: l.reliability,
            yaw_deg: l.yaw_deg,
            pitch_deg: l.pitch_deg,
            stage_time_s: l.stage_time_s.clone(),
            time_s: l.time_s,
            error: l.error.clone(),
            candidates: l.candidates.clone(),
            database: l.database.clone(),
            telemetry: Some(Telemetry { yaw_deg: meta.yaw, pitch_deg: meta.pitch, rel_height_m: l.height_above_ground_m.unwrap_or(meta.rel_height) }),
            ..Default::default()
        };
        Ok((req.id, record))
    }
}

pub fn run(a: ServeArgs) -> anyhow::Result<()> {
    anyhow::ensure!(a.stdio, "sccloc serve needs a transport: --stdio (JSON lines on stdin/stdout)");
    let region = Region::load(&a.root, &a.region)?;
    let ctx = a.pipeline.gpu.open()?;
    let base = a.pipeline.config()?;
    let loc = a.pipeline.open_localizer_with(&ctx, base.clone())?;
    let mut server = Server { region, loc, base };
    eprintln!("sccloc serve: ready (region {}, adapter {})", a.region, ctx.adapter_label());
    let stdin = std::io::stdin();
    let mut out = std::io::stdout().lock();
    for line in stdin.lock().lines() {
        let line = line.context("reading stdin")?;
        if line.trim().is_empty() {
            continue;
        }
        writeln!(out, "{}", server.answer(&line)).context("writing stdout")?;
        out.flush().context("writing stdout")?;
    }
    Ok(())
}
