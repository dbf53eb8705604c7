//! `sccloc serve`: one warm localizer (GPU context, region, configuration and weights loaded
//! once) answering requests: `--stdio` (JSON lines on stdin/stdout) or `--listen ADDR` (HTTP:
//! `POST /v1/localize` with one request object, `GET /v1/health`, `GET /metrics` in Prometheus'
//! text format). Over HTTP, requests wait in a bounded queue (`--queue N`) for the one worker
//! that owns the GPU; a request arriving at a full queue gets 503 with `Retry-After`.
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
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::TrySendError;
use std::sync::Arc;
use std::time::Instant;

use anyhow::Context;
use axum::extract::State;
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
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
    /// Serve JSON lines on stdin/stdout.
    #[arg(long, conflicts_with = "listen")]
    pub stdio: bool,
    /// Serve HTTP on this address (e.g. 127.0.0.1:8080; port 0 picks a free one, printed on
    /// stderr as "listening on ADDR").
    #[arg(long)]
    pub listen: Option<String>,
    /// Requests that may wait for the worker over HTTP (beyond the one it is running).
    #[arg(long, default_value_t = DEFAULT_QUEUE)]
    pub queue: usize,
    #[command(flatten)]
    pub pipeline: PipelineArgs,
}

/// Default `--queue`: a few requests' worth of waiting (a demo-scene localization takes 2–6 s on
/// a CPU adapter), so a client learns of an overload within seconds instead of timing out.
pub const DEFAULT_QUEUE: usize = 4;
/// `Retry-After` of a 503, seconds: about one localization on a CPU adapter.
pub const RETRY_AFTER_S: u32 = 5;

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
    /// The answer to one request line, and whether it is a bad request (not run).
    fn answer(&mut self, line: &str) -> (Value, bool) {
        match self.run(line) {
            Ok((id, record)) => {
                let mut v = serde_json::to_value(&record).unwrap_or_else(|e| json!({ "error": format!("serialising the record: {e}") }));
                // The two derived fields eval's results.jsonl carries.
                v["retrieval_hit"] = Value::Bool(record.retrieval_hit(5));
                v["best_pde"] = json!(record.best_pde());
                v["id"] = id.unwrap_or(Value::Null);
                (v, false)
            }
            Err(b) => {
                let id = serde_json::from_str::<Value>(line).ok().and_then(|v| v.get("id").cloned());
                (json!({ "id": id, "error": b.message, "field": b.field }), true)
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
        let (meta, prior) = req.telemetry.over(&frame).to_query(&name, iw, ih, &self.region.crs).map_err(|e| match &e {
            GeoError::Query { field, .. } => BadRequest::new(format!("telemetry.{field}"), &e),
            _ => BadRequest { field: None, message: e.to_string() },
        })?;
        absolute_when_only_abs_height(&mut cfg, &meta);
        self.loc.config = cfg;
        let l = self.loc.localize(&self.region, &QueryInput { name: name.clone(), image, meta: meta.clone(), prior }, false);
        self.loc.config = self.base.clone();
        let telemetry = Telemetry { yaw_deg: meta.yaw, pitch_deg: meta.pitch, rel_height_m: l.height_above_ground_m.unwrap_or(meta.rel_height) };
        let record = QueryRecord::from_localization(name, &l, telemetry);
        Ok((req.id, record))
    }
}

pub fn run(a: ServeArgs) -> anyhow::Result<()> {
    match (&a.listen, a.stdio) {
        (Some(addr), _) => serve_http(&a, addr),
        (None, true) => serve_stdio(&a),
        (None, false) => anyhow::bail!("sccloc serve needs a transport: --stdio (JSON lines on stdin/stdout) or --listen ADDR (HTTP)"),
    }
}

fn serve_stdio(a: &ServeArgs) -> anyhow::Result<()> {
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
        writeln!(out, "{}", server.answer(&line).0).context("writing stdout")?;
        out.flush().context("writing stdout")?;
    }
    Ok(())
}

/// One HTTP request for the worker: its body and where the answer goes.
struct Job {
    body: String,
    reply: tokio::sync::oneshot::Sender<(Value, bool)>,
}

/// Counters of `/metrics` and the queue state of `/v1/health`.
#[derive(Default)]
struct Metrics {
    waiting: AtomicUsize,
    running: AtomicUsize,
    localized: AtomicU64,
    failed: AtomicU64,
    bad_request: AtomicU64,
    rejected: AtomicU64,
    /// Total worker time, microseconds.
    busy_us: AtomicU64,
}

/// What the HTTP handlers share.
struct HttpState {
    jobs: std::sync::mpsc::SyncSender<Job>,
    metrics: Arc<Metrics>,
    capacity: usize,
    region: String,
    adapter: String,
}

/// The worker: builds the localizer on its own thread (it owns the GPU context) and answers jobs
/// in order. Says on `ready` whether it started (with the adapter's name).
fn worker(a: ServeArgs, ready: std::sync::mpsc::Sender<anyhow::Result<String>>, jobs: std::sync::mpsc::Receiver<Job>, metrics: Arc<Metrics>) {
    let start = || -> anyhow::Result<(Region, scc_loc::gpu::GpuContext, LocalizerConfig)> {
        Ok((Region::load(&a.root, &a.region)?, a.pipeline.gpu.open()?, a.pipeline.config()?))
    };
    let (region, ctx, base) = match start() {
        Ok(x) => x,
        Err(e) => {
            let _ = ready.send(Err(e));
            return;
        }
    };
    let loc = match a.pipeline.open_localizer_with(&ctx, base.clone()) {
        Ok(l) => l,
        Err(e) => {
            let _ = ready.send(Err(e));
            return;
        }
    };
    let mut server = Server { region, loc, base };
    let _ = ready.send(Ok(ctx.adapter_label()));
    for job in jobs {
        metrics.waiting.fetch_sub(1, Ordering::SeqCst);
        metrics.running.fetch_add(1, Ordering::SeqCst);
        let t = Instant::now();
        let (v, bad) = server.answer(&job.body);
        metrics.busy_us.fetch_add(t.elapsed().as_micros() as u64, Ordering::SeqCst);
        let counter = match (bad, v.get("error").is_some_and(|e| !e.is_null())) {
            (true, _) => &metrics.bad_request,
            (false, true) => &metrics.failed,
            (false, false) => &metrics.localized,
        };
        counter.fetch_add(1, Ordering::SeqCst);
        metrics.running.fetch_sub(1, Ordering::SeqCst);
        // The client may have gone; its answer is then dropped.
        let _ = job.reply.send((v, bad));
    }
}

fn serve_http(a: &ServeArgs, addr: &str) -> anyhow::Result<()> {
    anyhow::ensure!(a.queue >= 1, "--queue must be at least 1");
    let metrics = Arc::new(Metrics::default());
    let (jobs, queue) = std::sync::mpsc::sync_channel::<Job>(a.queue);
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let worker_args = ServeArgs { root: a.root.clone(), region: a.region.clone(), stdio: false, listen: None, queue: a.queue, pipeline: a.pipeline.clone() };
    let m = metrics.clone();
    std::thread::spawn(move || worker(worker_args, ready_tx, queue, m));
    let adapter = ready_rx.recv().context("the localizer's worker ended before it started")??;
    let state = Arc::new(HttpState { jobs, metrics, capacity: a.queue, region: a.region.clone(), adapter });
    let rt = tokio::runtime::Builder::new_multi_thread().enable_all().build().context("starting the async runtime")?;
    rt.block_on(async move {
        let listener = tokio::net::TcpListener::bind(addr).await.with_context(|| format!("binding --listen {addr}"))?;
        eprintln!("sccloc serve: listening on {} (region {}, adapter {})", listener.local_addr()?, state.region, state.adapter);
        let app = Router::new().route("/v1/localize", post(localize)).route("/v1/health", get(health)).route("/metrics", get(prometheus)).with_state(state);
        axum::serve(listener, app).await.context("serving HTTP")
    })
}

async fn localize(State(s): State<Arc<HttpState>>, body: String) -> Response {
    let (reply, answer) = tokio::sync::oneshot::channel();
    s.metrics.waiting.fetch_add(1, Ordering::SeqCst);
    if let Err(e) = s.jobs.try_send(Job { body, reply }) {
        s.metrics.waiting.fetch_sub(1, Ordering::SeqCst);
        let (status, why) = match e {
            TrySendError::Full(_) => {
                s.metrics.rejected.fetch_add(1, Ordering::SeqCst);
                (StatusCode::SERVICE_UNAVAILABLE, format!("the queue is full ({} waiting); retry after {RETRY_AFTER_S} s", s.capacity))
            }
            TrySendError::Disconnected(_) => (StatusCode::INTERNAL_SERVER_ERROR, "the localizer's worker has stopped".to_string()),
        };
        return (status, [(header::RETRY_AFTER, RETRY_AFTER_S.to_string())], Json(json!({ "error": why }))).into_response();
    }
    match answer.await {
        Ok((v, bad)) => (if bad { StatusCode::BAD_REQUEST } else { StatusCode::OK }, Json(v)).into_response(),
        Err(_) => (StatusCode::INTERNAL_SERVER_ERROR, Json(json!({ "error": "the localizer's worker stopped during the request" }))).into_response(),
    }
}

async fn health(State(s): State<Arc<HttpState>>) -> Json<Value> {
    let m = &s.metrics;
    Json(json!({
        "status": "ok",
        "region": s.region,
        "adapter": s.adapter,
        "queue_waiting": m.waiting.load(Ordering::SeqCst),
        "queue_capacity": s.capacity,
        "running": m.running.load(Ordering::SeqCst),
    }))
}

async fn prometheus(State(s): State<Arc<HttpState>>) -> Response {
    let m = &s.metrics;
    let l = |a: &AtomicU64| a.load(Ordering::SeqCst);
    let done = l(&m.localized) + l(&m.failed) + l(&m.bad_request);
    let text = format!(
        "# HELP sccloc_requests_total Localization requests by outcome.\n# TYPE sccloc_requests_total counter\n\
         sccloc_requests_total{{outcome=\"localized\"}} {}\nsccloc_requests_total{{outcome=\"failed\"}} {}\n\
         sccloc_requests_total{{outcome=\"bad_request\"}} {}\nsccloc_requests_total{{outcome=\"rejected\"}} {}\n\
         # HELP sccloc_queue_waiting Requests waiting for the worker.\n# TYPE sccloc_queue_waiting gauge\nsccloc_queue_waiting {}\n\
         # HELP sccloc_queue_capacity Requests that may wait.\n# TYPE sccloc_queue_capacity gauge\nsccloc_queue_capacity {}\n\
         # HELP sccloc_running Requests the worker is running.\n# TYPE sccloc_running gauge\nsccloc_running {}\n\
         # HELP sccloc_worker_seconds Worker time per answered request.\n# TYPE sccloc_worker_seconds summary\n\
         sccloc_worker_seconds_sum {}\nsccloc_worker_seconds_count {}\n",
        l(&m.localized),
        l(&m.failed),
        l(&m.bad_request),
        l(&m.rejected),
        m.waiting.load(Ordering::SeqCst),
        s.capacity,
        m.running.load(Ordering::SeqCst),
        l(&m.busy_us) as f64 / 1e6,
        done
    );
    ([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], text).into_response()
}
