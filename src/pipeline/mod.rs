//! The Localizer: config in, stages in order, result and per-stage times out.
//!
//! ```text
//! search area ─► rotate by yaw (GPU warp) ─► retrieval (weight-free structural search, or
//! DINOv2 tiles + GeM) ─► SGVA ─► dense matching per candidate ─► C-SATSF ─► DSM lifting ─►
//! PnP + constrained refinement ─► CD-RAPS ─► position, attitude, reliability
//! ```
//!
//! [`Localizer::localize`] calls each stage's module in this order and nowhere else; each stage's
//! wall time is recorded under its paper name. Frames: *map pixels* are continuous ortho-photo
//! pixels; the *canvas* is the search area rotated so the prior heading points up (map GSD); a
//! candidate's *crop* is the canvas window it matches in, rotated by the candidate's heading
//! offset.

mod config;
mod error;
mod report;

pub use config::*;
pub use error::{ConfigRangeError, FailureReason, PipelineError, StageError};
pub use report::{CandidateReport, Localization, QueryInput, RetrievedTile, VizData};

use std::collections::BTreeMap;
use std::time::Instant;

use crate::filter::csatsf;
use crate::filter::texture::{sigma_map, SigmaMap, TextureMaps};
use crate::geo::camera::{ground_rectification, Distortion, GroundRectification, Intrinsics};
use crate::geo::height::{height_above_view_centre, HeightError};
use crate::geo::query::{QueryMeta, MAX_ANGLE_DEG, MAX_REL_HEIGHT_M};
use crate::geo::region::Region;
use crate::geo::search::{self, crop_to_canvas, SearchParams, Viewport};
use crate::geo::GeoPoint;
use crate::gpu::{warp, GpuContext};
use crate::imaging::{rgba_luma, GrayImage, ImageF32};
use crate::matching::roma::model::{RomaConfig, RomaMatcher};
use crate::matching::roma::sampling::SampleParams;
use crate::matching::roma::RomaPairMatcher;
use crate::matching::structural::StructuralMatcher;
use crate::matching::{AlignmentPrior, PairInput, PairMatcher};
use crate::model::DinoV2;
use crate::pose::dsm::lift_matches;
use crate::pose::{estimate_pose_map, PriorSigmas, TelemetryPrior};
use crate::retrieval::database::BackboneId;
use crate::retrieval::dinov2::{self, DatabaseCache, Dinov2RetrievalParams};
use crate::retrieval::{self, sgva, structural, DatabaseUse, Heatmap};
use crate::select::{self, CdRapsParams};

/// Largest relative difference between the frame's aspect ratio and the metadata's.
const ASPECT_TOLERANCE: f64 = 0.01;
/// The frame's top edge must look at least this far below the horizon, degrees: the ground
/// footprint (and every size computed from it) is finite only below it.
const MIN_TOP_DEPRESSION_DEG: f64 = 1.0;
/// A frame whose grey levels vary less than this (standard deviation, levels of 255) has
/// nothing to match: a blank map rendering, a lens cap, a saturated or uniform frame. Every stage
/// standardises its images, which would only amplify compression noise into texture (a blank
/// frame of σ 0.24 among the simulated scenes went through every stage to no pose). One level:
/// the least σ of the 390 other simulated frames is 2.55 (posed 25 m off), JPEG's quantisation
/// noise lies below it.
pub const MIN_FRAME_GREY_SIGMA: f64 = 1.0;

/// [`StageError::FeaturelessFrame`] when the frame's grey levels (nominally in [0, 1]) vary less
/// than [`MIN_FRAME_GREY_SIGMA`] levels of 255 (a non-finite σ, from non-finite pixels, counts
/// as featureless).
fn check_frame(g: &GrayImage) -> Result<(), StageError> {
    let sigma = 255.0 * g.mean_sd().1;
    if sigma >= MIN_FRAME_GREY_SIGMA {
        Ok(())
    } else {
        Err(StageError::FeaturelessFrame { sigma_levels: sigma, min_levels: MIN_FRAME_GREY_SIGMA })
    }
}

/// The telemetry checks every localization starts with, and what they give: the frame's
/// intrinsics (the calibration's when `m` has one, scaled to the decoded frame, else the pinhole
/// from the sensor), its lens distortion (`None`: a pinhole) and its ground sample distance at
/// the centre (metres per pixel). `m.rel_height` is the height above the view-centre ground
/// ([`Localizer::resolve_telemetry`]).
fn telemetry_camera(iw: usize, ih: usize, m: &QueryMeta) -> Result<(Intrinsics, Option<Distortion>, f64), StageError> {
    let aspect = |w: f64, h: f64| w / h;
    if iw > m.width as usize
        || ih > m.height as usize
        || (aspect(iw as f64, ih as f64) / aspect(m.width as f64, m.height as f64) - 1.0).abs() > ASPECT_TOLERANCE
    {
        return Err(StageError::FrameSize { image_w: iw, image_h: ih, meta_w: m.width, meta_h: m.height });
    }
    check_attitude(m)?;
    let rel_why = if m.rel_height.is_nan() {
        "was not measured: give the height above the ground (localize --height-agl), or an absolute height with telemetry.height_reference = \"absolute\""
            .to_string()
    } else {
        format!("must be in (0, {MAX_REL_HEIGHT_M}] m")
    };
    tel("rel_height", m.rel_height, m.rel_height.is_finite() && m.rel_height > 0.0 && m.rel_height <= MAX_REL_HEIGHT_M, &rel_why)?;
    let (k, distortion) = match &m.camera {
        Some(c) => {
            if let Some((field, value, why)) = c.invalid_field(m.width, m.height) {
                return Err(StageError::Telemetry { field, value, why });
            }
            // The calibration is for the metadata's full frame; a smaller decoded frame (same
            // aspect) sees it scaled per axis.
            let (sx, sy) = (iw as f64 / m.width as f64, ih as f64 / m.height as f64);
            let k = Intrinsics { fx: c.fx * sx, fy: c.fy * sy, cx: c.cx * sx, cy: c.cy * sy, width: iw as u32, height: ih as u32 };
            (k, (!c.distortion.is_zero()).then_some(c.distortion))
        }
        None => (Intrinsics::from_sensor(m.cam_size, m.focal_len, iw as u32, ih as u32), None),
    };
    let half_vfov = (k.cy / k.fy).atan().to_degrees();
    let top = m.pitch + half_vfov;
    tel(
        "pitch",
        m.pitch,
        top <= -MIN_TOP_DEPRESSION_DEG,
        &format!("the frame's top edge looks {top:.1}° from the horizon (half the vertical field of view is {half_vfov:.1}°); the ground footprint is finite only with pitch ≤ {:.1}°", -MIN_TOP_DEPRESSION_DEG - half_vfov),
    )?;
    let gsd = k.gsd(m.rel_height, m.pitch);
    let focal_field = if m.camera.is_some() { "fx" } else { "focal_len" };
    tel(focal_field, if m.camera.is_some() { k.fx } else { m.focal_len }, gsd.is_finite() && gsd > 0.0, "gives no finite ground sample distance")?;
    Ok((k, distortion, gsd))
}

/// One telemetry check: `Ok` when `ok`, else [`StageError::Telemetry`] naming the field and value.
fn tel(field: &'static str, value: f64, ok: bool, why: &str) -> Result<(), StageError> {
    if ok {
        Ok(())
    } else {
        Err(StageError::Telemetry { field, value, why: why.to_string() })
    }
}

/// Yaw and pitch in range (needed before anything is placed with them).
fn check_attitude(m: &QueryMeta) -> Result<(), StageError> {
    tel("yaw", m.yaw, m.yaw.is_finite() && m.yaw.abs() <= MAX_ANGLE_DEG, &format!("must be finite, within ±{MAX_ANGLE_DEG}°"))?;
    tel("pitch", m.pitch, m.pitch.is_finite() && m.pitch < 0.0 && m.pitch >= -90.0, "must be in [-90, 0)")
}

/// A query's telemetry as the stages use it ([`Localizer::query_camera`]).
#[derive(Clone, Debug)]
pub struct QueryCamera {
    /// The metadata with the calibration filled in from `camera.*` (when it has none) and
    /// `rel_height` the height above the view-centre ground, metres.
    pub meta: QueryMeta,
    /// Intrinsics of the decoded frame, pixels.
    pub k: Intrinsics,
    /// Lens distortion; `None` for a pinhole.
    pub distortion: Option<Distortion>,
    /// Ground sample distance at the centre, metres per pixel.
    pub gsd: f64,
}

fn timed<T>(times: &mut BTreeMap<String, f64>, stage: &str, f: impl FnOnce() -> T) -> T {
    let t = Instant::now();
    let r = f();
    *times.entry(stage.to_string()).or_default() += t.elapsed().as_secs_f64();
    r
}

fn grey_of(img: &ImageF32) -> GrayImage {
    let g = img.to_grey();
    GrayImage { w: g.width, h: g.height, data: g.data }
}

/// The localizer: a GPU context, the configuration and (optionally) a DINOv2 backbone loaded
/// once for retrieval (and RoMa's stride-16 features).
pub struct Localizer<'a> {
    ctx: &'a GpuContext,
    /// Configuration.
    pub config: LocalizerConfig,
    backbone: Option<DinoV2>,
    backbone_id: Option<BackboneId>,
    /// The tile database, loaded once per (database file, ortho file).
    database: DatabaseCache,
    /// The RoMa matcher (`matching.matcher = roma`), see [`Localizer::with_roma`].
    roma: Option<RomaMatcher>,
}

impl<'a> Localizer<'a> {
    /// A localizer; `backbone` is required for [`RetrievalBackend::Dinov2`].
    pub fn new(ctx: &'a GpuContext, config: LocalizerConfig, backbone: Option<DinoV2>) -> Result<Self, PipelineError> {
        config.validate()?;
        if config.retrieval.backend == RetrievalBackend::Dinov2 && backbone.is_none() {
            return Err(PipelineError::NoBackbone);
        }
        if config.matching.matcher == MatcherKind::Roma && backbone.is_none() {
            return Err(PipelineError::NoRoma { missing: "the DINOv2 backbone is missing" });
        }
        Ok(Self { ctx, config, backbone, backbone_id: None, database: DatabaseCache::default(), roma: None })
    }

    /// Matches with MINIMA-RoMa (sets `matching.matcher` to `roma`); RoMa's stride-16 features
    /// come from this localizer's DINOv2 backbone, the one retrieval uses (as in the paper).
    pub fn with_roma(mut self, roma: RomaMatcher) -> Result<Self, PipelineError> {
        if self.backbone.is_none() {
            return Err(PipelineError::NoRoma { missing: "the DINOv2 backbone is missing" });
        }
        self.config.matching.matcher = MatcherKind::Roma;
        self.roma = Some(roma);
        Ok(self)
    }

    /// Declares the backbone's identity (weights fingerprint and storage), which a tile database
    /// must match to be used. Without it a configured database is never used (live retrieval,
    /// with a note), since its descriptors could come from other weights.
    pub fn with_backbone_id(mut self, id: BackboneId) -> Self {
        self.backbone_id = Some(id);
        self
    }

    /// The RoMa matcher's configuration from `matching` (symmetric, attenuated: the reference's).
    pub fn roma_config(m: &MatchingConfig) -> RomaConfig {
        RomaConfig { coarse: m.roma_coarse, fine: m.roma_fine, ..Default::default() }
    }

    /// Gives the backbone back (to reuse it in another localizer, e.g. across an ablation grid).
    pub fn into_backbone(self) -> Option<DinoV2> {
        self.backbone
    }

    /// Localizes one query against `region`. Never panics on bad input: every failure is a
    /// [`PipelineError`] (as text in [`Localization::error`]), and a failure after candidates were
    /// computed still returns them in [`Localization::candidates`].
    pub fn localize(&self, region: &Region, q: &QueryInput, want_viz: bool) -> Localization {
        let t0 = Instant::now();
        let mut out = Localization {
            name: q.name.clone(),
            position: None,
            yaw_deg: None,
            pitch_deg: None,
            yaw_sigma_deg: None,
            pitch_sigma_deg: None,
            uncertainty_m: None,
            selected_rank: None,
            reliability: None,
            candidates: Vec::new(),
            stage_time_s: BTreeMap::new(),
            time_s: 0.0,
            error: None,
            failure: None,
            database: None,
            height_above_ground_m: None,
            viz: None,
        };
        if let Err(e) = self.run(region, q, want_viz, &mut out) {
            out.error = Some(e.to_string());
            out.failure = Some(e.reason());
        }
        out.time_s = t0.elapsed().as_secs_f64();
        out
    }

    /// Retrieval alone (search area and the configured backend; DINOv2 through the tile database
    /// when one is configured): the top-N tiles, best first, and the database's part. For
    /// measuring and testing retrieval without matching and pose ([`Localization`]'s candidates
    /// carry the same tiles). [`PipelineError::NoBackbone`] for the DINOv2 backend without a
    /// backbone.
    pub fn retrieve(&self, region: &Region, q: &QueryInput) -> Result<(Vec<RetrievedTile>, Option<DatabaseUse>), PipelineError> {
        if self.config.retrieval.backend == RetrievalBackend::Dinov2 && self.backbone.is_none() {
            return Err(PipelineError::NoBackbone);
        }
        let cam = self.resolve_telemetry(region, q).map_err(|e| e.of(&q.name))?;
        let query_grey = grey_of(&q.image);
        check_frame(&query_grey).map_err(|e| e.of(&q.name))?;
        let prep = self.search_area(region, q, &cam.meta).map_err(|e| e.of(&q.name))?;
        let q2c = cam.gsd / region.ref_transform.res;
        let (cands, _, used) = self.retrieval(region, q, &cam.meta, &query_grey, &cam.k, &prep, q2c)?;
        let res = region.ref_transform.res;
        let tiles = cands
            .into_iter()
            .map(|r| {
                let (mx, my) = prep.geometry.to_map.apply(r.tile.cx, r.tile.cy);
                RetrievedTile {
                    score: r.score,
                    heading_offset_deg: r.heading_offset_deg,
                    scale: r.scale,
                    tile_centre_utm: region.ref_transform.pixel_to_utm(mx, my),
                    tile_side_m: r.tile.w.min(r.tile.h) * res,
                    viewport: r.tile,
                    database_score: r.database_score,
                }
            })
            .collect();
        Ok((tiles, used))
    }

    fn run(&self, region: &Region, q: &QueryInput, want_viz: bool, out: &mut Localization) -> Result<(), PipelineError> {
        let ctx = self.ctx;
        let seeded = self.config.seeded();
        let cfg = &seeded;
        let stage = |e: StageError| e.of(&q.name);
        let ortho = &region.ref_transform;
        let res = ortho.res;
        let times = &mut out.stage_time_s;
        // 0. Telemetry: checks, the camera model, the height above the view-centre ground (from
        // the DSM unless the height is given so; timed with the search area, whose DSM it reads).
        let cam = timed(times, "search_area", || self.resolve_telemetry(region, q)).map_err(stage)?;
        // A frame without texture ends here, before the map is read.
        let query_grey = grey_of(&q.image);
        check_frame(&query_grey).map_err(stage)?;
        let (k, gsd, meta) = (cam.k, cam.gsd, &cam.meta);
        out.height_above_ground_m = Some(meta.rel_height);
        // The telemetry as the refinement's measurements: the query's own σs over the config's.
        let telemetry_prior = TelemetryPrior {
            pitch_deg: Some(meta.pitch),
            yaw_deg: Some(meta.yaw),
            height_above_ground_m: Some(meta.rel_height),
            sigmas: query_sigmas(&cfg.telemetry.sigmas(), &meta.sigmas),
        };

        // 1. Search area, rotated by the yaw prior (windowed reads, GPU rotation, tiles, DSM).
        let prep = timed(times, "search_area", || self.search_area(region, q, meta)).map_err(stage)?;
        let rot = prep.geometry;
        // Prior query → canvas scale (query GSD over map resolution).
        let q2c = gsd / res;

        // 2. Retrieval.
        let (retrieved, heat_canvas, used) = timed(times, "retrieval", || self.retrieval(region, q, meta, &query_grey, &k, &prep, q2c))?;
        out.database = used;
        if retrieved.is_empty() {
            return Err(stage(StageError::NoCandidates));
        }

        // 3..6 per candidate: SGVA, matching, C-SATSF, pose.
        let matcher = self.pair_matcher(&cfg.matching)?;
        let mut viz_crops = Vec::new();
        let mut cands: Vec<select::Candidate> = Vec::new();
        let mut query_scaled_for_viz = None;
        let mut query_sigma: Vec<((usize, usize), std::sync::Arc<SigmaMap>)> = Vec::new();
        for (rank, r) in retrieved.iter().enumerate() {
            let viewport = timed(times, "sgva", || match (&r.heatmap, cfg.sgva.enabled) {
                (Some(h), true) => sgva::align(&h.data, h.height, h.width, r.tile, &cfg.sgva.params).map(|a| a.viewport).unwrap_or(r.tile),
                _ => r.tile,
            });
            let c_map = rot.to_map.apply(r.tile.cx, r.tile.cy);
            let mut report =
                CandidateReport::unposed(rank, r.score, ortho.pixel_to_utm(c_map.0, c_map.1), r.tile.w * res, r.heading_offset_deg, r.scale, viewport);
            // Matching: the crop (canvas rotated by the heading offset) against the query at the
            // crop's ground sampling. `s`: query pixels per canvas pixel at the prior scale times
            // `m`, the telemetry's 1 (`matching.query_scale`, where the matcher searches from
            // retrieval's placement itself) or the candidate's scale; `f`: the common upsampling
            // that gives the matcher enough cells.
            let m = if cfg.matching.query_scale == QueryScale::Telemetry && matcher.uses_prior() { 1.0 } else { r.scale };
            let s = q2c * m;
            let q_min = (query_grey.w.min(query_grey.h) as f64 * s).max(1.0);
            let f = (cfg.matching.min_side as f64 / q_min).max(1.0);
            let crop_w = (viewport.w * f).round().max(8.0) as usize;
            let crop_h = (viewport.h * f).round().max(8.0) as usize;
            let vp = Viewport { w: crop_w as f64 / f, h: crop_h as f64 / f, ..viewport };
            let c2c = crop_to_canvas(&vp, r.heading_offset_deg, f);
            let (crop_img, q_s, reg) = timed(times, "matching", || -> Result<_, PipelineError> {
                let crop = warp::warp_rgba8(ctx, &prep.image.tensor, &c2c.to_f32(), crop_w, crop_h).map_err(|e| stage(e.into()))?;
                let rgba = crop.to_u32(ctx).map_err(|e| stage(e.into()))?;
                let crop_img = GrayImage { w: crop_w, h: crop_h, data: rgba.iter().copied().map(rgba_luma).collect() };
                let (qw, qh) = (((query_grey.w as f64 * s * f).round() as usize).max(8), ((query_grey.h as f64 * s * f).round() as usize).max(8));
                let q_s = query_grey.resized(qw, qh);
                // Where retrieval put the footprint: its centre in crop pixels. A translation: the
                // query's own (unrectified) frame is matched; giving it the rectification's
                // perspective as well was measured and lost, and so was the hypothesis's scale
                // where the query is matched at the telemetry's (docs/benchmarks.md).
                let prior = r.footprint_uncertainty_px.zip(c2c.inverse()).map(|(u, inv)| {
                    let (x, y) = inv.apply(r.tile.cx, r.tile.cy);
                    let (tx, ty) = (x - q_s.w as f64 / 2.0, y - q_s.h as f64 / 2.0);
                    AlignmentPrior { homography: [[1.0, 0.0, tx], [0.0, 1.0, ty], [0.0, 0.0, 1.0]], uncertainty_px: (u * f) as f32 }
                });
                let pair = PairInput { query: &q_s, crop: &crop_img, crop_rgba: &rgba, prior: prior.as_ref() };
                let reg = matcher.match_pair(ctx, &pair);
                Ok((crop_img, q_s, reg))
            })?;
            let raw = match reg {
                Ok(m) => m,
                Err(e) => {
                    // Reported with its reason; like a C-SATSF refusal it has no pose, so it
                    // neither scores nor votes in CD-RAPS.
                    report.failure = Some(format!("matching: {e}"));
                    out.candidates.push(report);
                    continue;
                }
            };
            report.raw_matches = raw.len();
            // C-SATSF with the texture-variance maps of both images (GPU box filter).
            let filtered = timed(times, "csatsf", || -> Result<_, PipelineError> {
                // The query's map depends only on its resampled size (candidates of one scale
                // share it), so it is made once per size.
                let sq = match query_sigma.iter().find(|(wh, _)| *wh == (q_s.w, q_s.h)) {
                    Some((_, m)) => m.clone(),
                    None => {
                        let m = std::sync::Arc::new(sigma_map(ctx, &q_s).map_err(|e| stage(e.into()))?);
                        query_sigma.push(((q_s.w, q_s.h), m.clone()));
                        m
                    }
                };
                let sm = sigma_map(ctx, &crop_img).map_err(|e| stage(e.into()))?;
                let maps = TextureMaps { query: &sq, map: &sm };
                Ok(csatsf(&raw, [q_s.w as u32, q_s.h as u32], Some(&maps), &cfg.csatsf))
            })?;
            let filtered = match filtered {
                Ok(f) => f,
                Err(e) => {
                    report.failure = Some(format!("C-SATSF: {e}"));
                    out.candidates.push(report);
                    continue;
                }
            };
            report.csatsf = Some(filtered.counts);
            if want_viz {
                viz_crops.push((crop_img.clone(), raw.clone(), filtered.matches.clone()));
                if query_scaled_for_viz.is_none() {
                    query_scaled_for_viz = Some(q_s.clone());
                }
            }
            // Lifting and pose.
            let outcome = timed(times, "pose", || {
                let to_query = query_grey.w as f64 / q_s.w as f64;
                let to_map = |p: [f64; 2]| {
                    let (x, y) = c2c.apply(p[0], p[1]);
                    let (mx, my) = rot.to_map.apply(x, y);
                    [mx, my]
                };
                let mut lifted = lift_matches(&filtered.matches, to_query, to_map, &prep.dsm);
                let lost = filtered.matches.len() - lifted.correspondences.len();
                if let Some(d) = &cam.distortion {
                    // PnP's model is the pinhole: observed (distorted) query pixels become the
                    // ideal pixels of the same intrinsics (OpenCV's undistortPoints with P = K).
                    // A match whose undistortion does not converge lies where the model folds
                    // back (beyond the calibrated field) and is dropped.
                    lifted.correspondences.retain_mut(|c| match d.undistort_pixel(&k, c.query[0], c.query[1]) {
                        Some((u, v)) => {
                            c.query = [u, v];
                            true
                        }
                        None => false,
                    });
                }
                (estimate_pose_map(&lifted.correspondences, &k, &telemetry_prior, &cfg.pose), lost)
            });
            let (outcome, no_height) = outcome;
            match &outcome {
                Ok(e) => {
                    report.position = Some(e.centre);
                    report.inliers = Some(e.num_inliers);
                    report.reprojection_error_px = Some(e.reprojection_error_px);
                    report.uncertainty_m = Some(e.uncertainty_m);
                    report.pitch_sigma_deg = e.pitch_sigma_deg;
                    report.yaw_sigma_deg = e.yaw_sigma_deg;
                    report.pixel_noise_px = Some(e.pixel_noise_px);
                    report.attitude_deg = Some([e.attitude.yaw, e.attitude.pitch, e.attitude.roll]);
                    report.height_above_ground_m = Some(e.centre[2] - e.inlier_ground_elevation_m);
                }
                // Say when the DSM is why: no-data cells (NaN, GDAL_NODATA) or a DSM that does
                // not cover the crop leave matches without a height.
                Err(e) if no_height > 0 => {
                    report.failure = Some(format!(
                        "pose: {e} (the DSM {} has no height under {no_height} of the {} matches)",
                        region.dsm_path.display(),
                        filtered.matches.len()
                    ))
                }
                Err(e) => report.failure = Some(format!("pose: {e}")),
            }
            cands.push(select::Candidate { tile: rank, retrieval_score: r.score, outcome });
            out.candidates.push(report);
        }

        // 7. CD-RAPS (or the most-inliers baseline when switched off), with the reliability
        // weights that suit the backend's A_ret (select::WEIGHTS_STRUCTURAL).
        let cd_raps = match cfg.retrieval.backend {
            RetrievalBackend::Structural => CdRapsParams { weights: cfg.cd_raps.weights_structural, ..cfg.cd_raps },
            RetrievalBackend::Dinov2 => cfg.cd_raps,
        };
        let sel = timed(times, "cd_raps", || select::select(&cands, &cd_raps));
        if want_viz {
            let cg = GrayImage { w: rot.width, h: rot.height, data: prep.canvas_planes().0 };
            out.viz = Some(VizData {
                canvas: cg,
                rotation: rot,
                heat: heat_canvas,
                crops: viz_crops,
                query: query_scaled_for_viz.unwrap_or_else(|| query_grey.clone()),
            });
        }
        let Some(sel) = sel else {
            let reasons: Vec<String> = out.candidates.iter().map(|c| format!("{}: {}", c.rank, c.failure.as_deref().unwrap_or("no pose"))).collect();
            return Err(stage(StageError::NoValidPose { reasons: reasons.join("; ") }));
        };
        for (i, s) in sel.scores.iter().enumerate() {
            if let Some(rep) = out.candidates.iter_mut().find(|c| c.rank == cands[i].tile) {
                rep.reliability = s.total;
            }
        }
        let best = &cands[sel.best];
        let est = best.outcome.as_ref().ok();
        let [e, n, h] = sel.position;
        let (lat, lon) = region.to_wgs84(e, n).map_err(|g| stage(g.into()))?;
        out.position = Some(GeoPoint { e, n, lat, lon, alt: h, map: Some(region.to_map_crs(e, n)) });
        out.selected_rank = Some(best.tile);
        out.reliability = sel.scores.get(sel.best).and_then(|s| s.total);
        out.yaw_deg = est.map(|e| e.attitude.yaw);
        out.pitch_deg = est.map(|e| e.attitude.pitch);
        out.yaw_sigma_deg = est.and_then(|e| e.yaw_sigma_deg);
        out.pitch_sigma_deg = est.and_then(|e| e.pitch_sigma_deg);
        out.uncertainty_m = est.map(|e| e.uncertainty_m);
        Ok(())
    }

    /// Stage 1: the search area around the prior, rotated by the yaw prior, with its tiles and
    /// DSM ([`search::prepare_search`]).
    fn search_area(&self, region: &Region, q: &QueryInput, meta: &QueryMeta) -> Result<search::PreparedSearch, StageError> {
        let cfg = &self.config;
        Ok(search::prepare_search(self.ctx, region, q.prior, meta, &SearchParams { side_m: cfg.search.side_m }, &cfg.tiles.params())?)
    }

    /// The query's telemetry as every stage will use it, without running any stage: checked, the
    /// camera model chosen (the query's calibration, else `camera.*`, else the sensor pinhole) and
    /// the height above the view-centre ground found (`telemetry.height_reference`).
    pub fn query_camera(&self, region: &Region, q: &QueryInput) -> Result<QueryCamera, PipelineError> {
        self.resolve_telemetry(region, q).map_err(|e| e.of(&q.name))
    }

    /// Stage 0: the query's telemetry checked and resolved: the calibration (the query's own, else
    /// `camera.*`, else the sensor pinhole) and `rel_height` as the height above the view-centre
    /// ground (`telemetry.height_reference`: as given for `ground`; from the DSM for `take_off`
    /// and `absolute`, [`Localizer::height_above_ground`]).
    fn resolve_telemetry(&self, region: &Region, q: &QueryInput) -> Result<QueryCamera, StageError> {
        let mut meta = q.meta.clone();
        if meta.camera.is_none() {
            meta.camera = self.config.camera.calibration();
        }
        check_attitude(&meta)?;
        meta.rel_height = self.height_above_ground(region, q.prior, &meta)?;
        let (k, distortion, gsd) = telemetry_camera(q.image.width, q.image.height, &meta)?;
        Ok(QueryCamera { meta, k, distortion, gsd })
    }

    /// The camera's height above the view-centre ground, metres, by `telemetry.height_reference`:
    /// `ground`: `rel_height` as it is (the authors'); `take_off`: the camera at the take-off
    /// ground (`telemetry.take_off_ground_m`, else the DSM under the prior) plus `rel_height`;
    /// `absolute`: the camera at `abs_height`. For the last two the camera is placed at the
    /// position prior and the height found by [`height_above_view_centre`] over the DSM of the
    /// search area (plus [`search::DSM_MARGIN_M`]).
    fn height_above_ground(&self, region: &Region, prior: (f64, f64), m: &QueryMeta) -> Result<f64, StageError> {
        let t = &self.config.telemetry;
        let need = |field: &'static str, v: f64, why: &str| tel(field, v, v.is_finite(), why);
        let read_dsm = || -> Result<_, StageError> {
            let area = search::search_area(&region.ref_transform, region.ref_size, prior.0, prior.1, &SearchParams { side_m: self.config.search.side_m })?;
            Ok(region.read_dsm_for_map_window(area.col, area.row, area.width, area.height, search::DSM_MARGIN_M)?)
        };
        let (camera_height, dsm) = match t.height_reference {
            HeightReference::Ground => return Ok(m.rel_height),
            HeightReference::TakeOff => {
                need("rel_height", m.rel_height, "telemetry.height_reference = \"take_off\" needs the height above the take-off point")?;
                let dsm = read_dsm()?;
                let take_off = match t.take_off_ground_m {
                    Some(h) => h,
                    None => dsm.height_at_utm(prior.0, prior.1).ok_or(HeightError::NoData {
                        what: "position prior (the take-off ground)",
                        e: prior.0,
                        n: prior.1,
                    })?,
                };
                (take_off + m.rel_height, dsm)
            }
            HeightReference::Absolute => {
                need("abs_height", m.abs_height, "telemetry.height_reference = \"absolute\" needs the camera's absolute height")?;
                (m.abs_height, read_dsm()?)
            }
        };
        let ground = |e: f64, n: f64| dsm.height_at_utm(e, n);
        Ok(height_above_view_centre(prior.0, prior.1, camera_height, m.yaw, m.pitch, &ground)?.above_ground_m)
    }

    /// Stage 2: the configured retrieval backend over the prepared search area: the candidates,
    /// the canvas heat (structural backend) and the tile database's part (`None` when none is
    /// configured).
    fn retrieval(
        &self,
        region: &Region,
        q: &QueryInput,
        meta: &QueryMeta,
        query_grey: &GrayImage,
        k: &Intrinsics,
        prep: &search::PreparedSearch,
        q2c: f64,
    ) -> Result<(Vec<retrieval::Candidate>, Option<Heatmap>, Option<DatabaseUse>), PipelineError> {
        let cfg = &self.config.retrieval;
        match cfg.backend {
            RetrievalBackend::Structural => {
                let used = cfg.database.as_ref().map(|path| DatabaseUse {
                    path: path.display().to_string(),
                    note: Some("the structural backend has no tile database (it describes the whole rotated canvas per query)".into()),
                    ..Default::default()
                });
                let rect = self.query_rectification(k, meta);
                let (c, heat) = structural::candidates(self.ctx, query_grey, rect.as_ref(), prep, q2c, cfg.top_n, &cfg.structural)
                    .map_err(|e| StageError::from(e).of(&q.name))?;
                Ok((c, Some(heat), used))
            }
            RetrievalBackend::Dinov2 => {
                let model = self.backbone.as_ref().ok_or(PipelineError::NoBackbone)?;
                let tiles = self.config.tiles.params();
                let p = Dinov2RetrievalParams { top_n: cfg.top_n, size: cfg.dinov2_size, database_side_tolerance: cfg.database_side_tolerance, tiles };
                let db = cfg.database.as_deref().map(|path| (path, self.database.get(path, region, self.backbone_id.as_ref(), cfg.dinov2_size, &tiles)));
                let (c, used) = dinov2::candidates(self.ctx, model, region, &q.image, meta.yaw, prep, &p, db).map_err(|e| StageError::from(e).of(&q.name))?;
                Ok((c, None, used))
            }
        }
    }

    /// The query's ground-plane rectification for the weight-free backend (its pitch and height
    /// priors, flat ground, centre GSD; [`ground_rectification`]), when
    /// `retrieval.structural.rectify` is on and the telemetry allows one.
    fn query_rectification(&self, k: &Intrinsics, m: &QueryMeta) -> Option<GroundRectification> {
        if self.config.retrieval.backend != RetrievalBackend::Structural || !self.config.retrieval.structural.rectify {
            return None;
        }
        ground_rectification(k, m.pitch, m.rel_height, k.gsd(m.rel_height, m.pitch))
    }

    /// The configured dense matcher (stage 4) behind the one [`PairMatcher`] seam.
    fn pair_matcher(&self, m: &MatchingConfig) -> Result<Box<dyn PairMatcher + '_>, PipelineError> {
        Ok(match m.matcher {
            MatcherKind::Structural => {
                // Retrieval already aligned the heading to within half a hypothesis step, so
                // the matcher's global stage tries the identity ([`RESIDUAL_HYPOTHESES`]).
                let mut params = m.register.clone();
                params.dense.count = m.num_matches;
                Box::new(StructuralMatcher::new(params))
            }
            MatcherKind::Roma => {
                let (Some(roma), Some(dino)) = (&self.roma, &self.backbone) else {
                    return Err(PipelineError::NoRoma { missing: "no RoMa matcher attached (Localizer::with_roma)" });
                };
                Box::new(RomaPairMatcher { roma, dino, sample: SampleParams { num: m.num_matches, ..SampleParams::default() }, seed: m.roma_seed })
            }
        })
    }
}

/// The refinement's σs for one query: each of the query's own ([`crate::geo::query::SIGMA_FIELDS`])
/// where its metadata gives one, else the configuration's.
pub fn query_sigmas(config: &PriorSigmas, own: &crate::geo::query::TelemetrySigmas) -> PriorSigmas {
    PriorSigmas {
        roll_deg: own.sigma_roll_deg.unwrap_or(config.roll_deg),
        pitch_deg: own.sigma_pitch_deg.unwrap_or(config.pitch_deg),
        yaw_deg: own.sigma_yaw_deg.or(config.yaw_deg),
        height_frac: own.sigma_height_frac.or(config.height_frac),
    }
}
