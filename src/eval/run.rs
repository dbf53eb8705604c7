//! Runs the Localizer over a dataset in the authors' layout and turns each result into a
//! [`QueryRecord`] (docs/architecture.md §8). A query that fails to load or to localize is a
//! failure record with its reason; the run goes on. The loop over the queries, with its
//! output folder, resume and shards, is the caller's (`sccloc eval`, [`super::store`]).

use std::collections::HashMap;
use std::path::Path;

use super::{FailureReason, QueryRecord};
use crate::geo::camera::view_centre_flat;
use crate::geo::prior::{evaluation_prior, PriorSource};
use crate::geo::query::{load_queries, Query, METADATA_DIR, QUERY_MODALITY};
use crate::geo::region::Region;
use crate::geo::utm::utm_distance;
use crate::geo::GeoPoint;
use crate::geo::{GeoError, GeoResult};
use crate::imaging::load_image;
use crate::pipeline::{CandidateReport, Localization, Localizer, QueryInput};
use crate::util::rng::Rng;

/// Mixed into the noise seed for the height-noise draws (an arbitrary odd constant).
const HEIGHT_NOISE_STREAM: u64 = 0x9E37_79B9_7F4A_7C15;

/// Options of [`evaluate_query`].
#[derive(Clone, Debug, Default)]
pub struct EvalOptions {
    /// Evaluate at most this many queries (in metadata order).
    pub limit: Option<usize>,
    /// Where the position prior comes from (default: truth + U(±120 m) per axis, fixed seed).
    pub prior: PriorSource,
    /// Uniform yaw noise added to the telemetry, ± degrees (the paper's robustness table).
    pub noise_yaw_deg: f64,
    /// Uniform pitch noise added to the telemetry, ± degrees.
    pub noise_pitch_deg: f64,
    /// Uniform height noise, ± percent of the metadata's height above the view centre (applied
    /// to rel_height and abs_height alike).
    pub noise_height_percent: f64,
    /// Seed of the telemetry noise.
    pub noise_seed: u64,
    /// Keep picture data for `--viz`.
    pub viz: bool,
    /// Stop after retrieval: records carry the candidates' PDE (Recall@N) and no position.
    pub retrieval_only: bool,
    /// True attitude and altitude per query name ([`load_truth_poses`]); queries not listed
    /// take the metadata's recorded values.
    pub truth_poses: HashMap<String, TruthPose>,
}

/// A query's true attitude and altitude, for the attitude and altitude errors.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TruthPose {
    /// Yaw, degrees clockwise from north.
    pub yaw_deg: f64,
    /// Gimbal pitch, degrees (−90 = nadir).
    pub pitch_deg: f64,
    /// Camera altitude (the DSM's datum), metres.
    pub alt_m: f64,
}

/// The simulator's ground truth of `split`/`region` (`ROOT/GroundTruth/SPLIT_REGION.json`,
/// [`crate::sim::TruthRecord`]) by query name; empty when the dataset has none (the authors'
/// data, whose metadata is the reference).
pub fn load_truth_poses(root: &Path, split: &str, region: &str) -> GeoResult<HashMap<String, TruthPose>> {
    let path = root.join(crate::sim::TRUTH_DIR).join(format!("{split}_{region}.json"));
    if !path.is_file() {
        return Ok(HashMap::new());
    }
    let text = std::fs::read_to_string(&path).map_err(|e| GeoError::io(&path, e))?;
    let recs: Vec<crate::sim::TruthRecord> = serde_json::from_str(&text).map_err(|e| GeoError::Parse { path: path.clone(), message: e.to_string() })?;
    Ok(recs.into_iter().map(|t| (t.name, TruthPose { yaw_deg: t.yaw, pitch_deg: t.pitch, alt_m: t.abs_height })).collect())
}

/// One evaluated query: the record and (when it ran) the full localization (with picture data
/// when [`EvalOptions::viz`] is set: write it and drop it, a run does not keep it).
pub struct Evaluated {
    /// Metrics record.
    pub record: QueryRecord,
    /// The pipeline's output, when the query loaded.
    pub localization: Option<Localization>,
}

fn seeded(name: &str, seed: u64) -> Rng {
    // The seed enters the hash state (not XORed after it as in `geo::prior`): the noise draws
    // stay those of the figures already reported.
    Rng::new(crate::util::rng::fnv1a(seed ^ crate::util::rng::FNV1A_BASIS, name.as_bytes()))
}

/// The region of `region_name` and its queries of `split` (at most `limit`, in metadata order),
/// each loaded or the reason it could not be. Two entries of one name are an error naming it:
/// their records, pictures and resume state could not be told apart.
pub fn load_dataset(root: &Path, region_name: &str, split: &str, limit: Option<usize>) -> GeoResult<(Region, Vec<GeoResult<Query>>)> {
    let region = Region::load(root, region_name)?;
    let mut queries = load_queries(root, split, region_name)?;
    let mut seen: HashMap<String, usize> = HashMap::new();
    for (i, q) in queries.iter().enumerate() {
        let name = query_name(q, i);
        if let Some(j) = seen.insert(name.clone(), i) {
            return Err(GeoError::BadValue {
                what: root.join(METADATA_DIR).join(format!("{split}_{QUERY_MODALITY}.json")).display().to_string(),
                field: "name".into(),
                expected: "each query name once".into(),
                found: format!("{name} twice (entries {j} and {i} of region {region_name})"),
            });
        }
    }
    if let Some(l) = limit {
        queries.truncate(l);
    }
    Ok((region, queries))
}

/// The name a query's record goes under: the metadata's name, or for an entry that could not
/// be read, the name its error gives (`#I` when the entry has none; `#index` otherwise).
pub fn query_name(q: &GeoResult<Query>, index: usize) -> String {
    match q {
        Ok(q) => q.meta.name.clone(),
        Err(GeoError::Query { query, .. }) => query.clone(),
        Err(_) => format!("#{index}"),
    }
}

/// [`evaluate_query`] for entry `index` of [`load_dataset`]'s list: the record carries the
/// index and [`query_name`]'s name.
pub fn evaluate_entry(loc: &Localizer<'_>, region: &Region, index: usize, q: GeoResult<Query>, opts: &EvalOptions) -> Evaluated {
    let name = query_name(&q, index);
    let mut ev = evaluate_query(loc, region, q, opts);
    ev.record.index = Some(index);
    ev.record.name = name;
    ev
}

/// Keeps an evaluation prior on the map. The authors' protocol offsets the truth by up to
/// ±120 m and clamps the 600 m search area to the map; on a map smaller than the offset the
/// prior itself could fall off it, which `localize` rightly rejects for a user's prior. Clamping
/// the prior keeps the protocol's search area (it still covers the map) on small maps.
fn clamp_to_map(region: &Region, prior: (f64, f64)) -> (f64, f64) {
    let t = &region.ref_transform;
    let (w, h) = (region.ref_size.0 as f64, region.ref_size.1 as f64);
    let (x, y) = t.utm_to_pixel(prior.0, prior.1);
    let (x, y) = (x.clamp(0.5, (w - 0.5).max(0.5)), y.clamp(0.5, (h - 0.5).max(0.5)));
    t.pixel_to_utm(x, y)
}

fn failure(name: String, truth: Option<GeoPoint>, e: impl std::fmt::Display, reason: FailureReason) -> Evaluated {
    Evaluated { record: QueryRecord { name, truth, error: Some(e.to_string()), failure_reason: Some(reason), ..Default::default() }, localization: None }
}

/// Evaluates one query of [`load_dataset`]: its image decoded, telemetry noise and the
/// evaluation prior applied, localized (or retrieved only), and its record. A query that cannot
/// load is a failure record with its reason.
pub fn evaluate_query(loc: &Localizer<'_>, region: &Region, q: GeoResult<Query>, opts: &EvalOptions) -> Evaluated {
    let q = match q {
        Ok(q) => q,
        Err(e) => {
            let name = match &e {
                GeoError::Query { query, .. } => query.clone(),
                _ => "?".into(),
            };
            let reason = FailureReason::of_geo(&e);
            return failure(name, None, e, reason);
        }
    };
    let m = &q.meta;
    let (te, tn) = match region.from_wgs84(m.lat, m.lon) {
        Ok(p) => p,
        Err(e) => return failure(m.name.clone(), None, e, FailureReason::BadTelemetry),
    };
    let pose = opts.truth_poses.get(&m.name).copied().unwrap_or(TruthPose { yaw_deg: m.yaw, pitch_deg: m.pitch, alt_m: m.abs_height });
    let truth = GeoPoint { e: te, n: tn, lat: m.lat, lon: m.lon, alt: pose.alt_m, map: Some(region.to_map_crs(te, tn)) };
    let image = match load_image(&q.image_path) {
        Ok(i) => i,
        Err(e) => return failure(m.name.clone(), Some(truth), e, FailureReason::ImageUnreadable),
    };
    let mut meta = m.clone();
    if opts.noise_yaw_deg > 0.0 || opts.noise_pitch_deg > 0.0 {
        let mut r = seeded(&m.name, opts.noise_seed);
        meta.yaw += r.uniform(-opts.noise_yaw_deg, opts.noise_yaw_deg);
        meta.pitch = (meta.pitch + r.uniform(-opts.noise_pitch_deg, opts.noise_pitch_deg)).clamp(-90.0, -1e-3);
    }
    if opts.noise_height_percent > 0.0 {
        // Its own stream, so yaw/pitch draws do not change when height noise is added.
        let mut r = seeded(&m.name, opts.noise_seed ^ HEIGHT_NOISE_STREAM);
        let dh = meta.rel_height * r.uniform(-opts.noise_height_percent, opts.noise_height_percent) / 100.0;
        meta.rel_height = (meta.rel_height + dh).max(1.0);
        meta.abs_height += dh;
    }
    let (truth_yaw_deg, truth_pitch_deg) = (Some(pose.yaw_deg), Some(pose.pitch_deg));
    let telemetry = super::Telemetry { yaw_deg: meta.yaw, pitch_deg: meta.pitch, rel_height_m: meta.rel_height };
    let prior = clamp_to_map(region, evaluation_prior(&opts.prior, &m.name, te, tn));
    let input = QueryInput { name: m.name.clone(), image, meta, prior };
    // PDE of each candidate: distance from the true view centre to the tile centre over the side.
    let vc = view_centre_flat(te, tn, m.rel_height, m.yaw, m.pitch);
    if opts.retrieval_only {
        let t0 = std::time::Instant::now();
        let r = loc.retrieve(region, &input);
        let time_s = t0.elapsed().as_secs_f64();
        let mut record =
            QueryRecord { name: m.name.clone(), truth: Some(truth), truth_yaw_deg, truth_pitch_deg, time_s, telemetry: Some(telemetry), ..Default::default() };
        match r {
            Ok((tiles, database)) => {
                record.pde_ranked = tiles.iter().map(|t| utm_distance(vc, t.tile_centre_utm) / t.tile_side_m.max(1e-9)).collect();
                record.candidates = tiles
                    .iter()
                    .enumerate()
                    .map(|(rank, t)| CandidateReport::unposed(rank, t.score, t.tile_centre_utm, t.tile_side_m, t.heading_offset_deg, t.scale, t.viewport))
                    .collect();
                record.stage_time_s.insert("retrieval".into(), time_s);
                record.database = database;
                record.failure_reason = Some(FailureReason::RetrievalOnly);
            }
            Err(e) => {
                record.error = Some(e.to_string());
                record.failure_reason = Some(e.reason());
            }
        }
        return Evaluated { record, localization: None };
    }
    let l = loc.localize(region, &input, opts.viz);
    let pde_ranked = l.candidates.iter().map(|c| utm_distance(vc, c.tile_centre_utm) / c.tile_side_m.max(1e-9)).collect();
    let error_m = l.position.map(|p| utm_distance((p.e, p.n), (te, tn)));
    let mut record = QueryRecord {
        index: None,
        truth: Some(truth),
        error_m,
        pde_ranked,
        truth_yaw_deg,
        truth_pitch_deg,
        yaw_error_deg: None,
        pitch_error_deg: None,
        alt_error_m: None,
        peak_device_bytes: 0,
        ..QueryRecord::from_localization(m.name.clone(), &l, telemetry)
    };
    record.set_pose_errors();
    Evaluated { record, localization: Some(l) }
}
