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
use crate::geo::camera::{ground_rectification, GroundRectification, Intrinsics};
use crate::geo::query::{QueryMeta, MAX_ANGLE_DEG, MAX_REL_HEIGHT_M};
use crate::geo::region::Region;
use crate::geo::search::{self, crop_to_canvas, SearchParams, Viewport};
use crate::geo::utm::utm_to_wgs84;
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
use crate::pose::estimate_pose;
use crate::retrieval::database::BackboneId;
use crate::retrieval::dinov2::{self, DatabaseCache, Dinov2RetrievalParams};
use crate::retrieval::{self, sgva, structural, DatabaseUse, Heatmap};
use crate::select::{self, CdRapsParams};

/// Largest relative difference between the frame's aspect ratio and the metadata's.
const ASPECT_TOLERANCE: f64 = 0.01;
/// The frame's top edge must look at least this far below the horizon, degrees: the ground
/// footprint (and every size computed from it) is finite only below it.
const MIN_TOP_DEPRESSION_DEG: f64 = 1.0;

/// The telemetry checks every localization starts with, and what they give: the frame's
/// intrinsics and its ground sample distance at the centre (metres per pixel).
fn telemetry_camera(q: &QueryInput) -> Result<(Intrinsics, f64), StageError> {
    let m = &q.meta;
    let tel = |field: &'static str, value: f64, ok: bool, why: &str| -> Result<(), StageError> {
        if ok {
            Ok(())
        } else {
            Err(StageError::Telemetry { field, value, why: why.to_string() })
        }
    };
    let (iw, ih) = (q.image.width, q.image.height);
    let aspect = |w: f64, h: f64| w / h;
    if iw > m.width as usize
        || ih > m.height as usize
        || (aspect(iw as f64, ih as f64) / aspect(m.width as f64, m.height as f64) - 1.0).abs() > ASPECT_TOLERANCE
    {
        return Err(StageError::FrameSize { image_w: iw, image_h: ih, meta_w: m.width, meta_h: m.height });
    }
    tel("yaw", m.yaw, m.yaw.is_finite() && m.yaw.abs() <= MAX_ANGLE_DEG, &format!("must be finite, within ±{MAX_ANGLE_DEG}°"))?;
    tel("pitch", m.pitch, m.pitch.is_finite() && m.pitch < 0.0 && m.pitch >= -90.0, "must be in [-90, 0)")?;
    tel(
        "rel_height",
        m.rel_height,
        m.rel_height.is_finite() && m.rel_height > 0.0 && m.rel_height <= MAX_REL_HEIGHT_M,
        &format!("must be in (0, {MAX_REL_HEIGHT_M}] m"),
    )?;
    let k = Intrinsics::from_sensor(m.cam_size, m.focal_len, iw as u32, ih as u32);
    let half_vfov = (k.cy / k.fy).atan().to_degrees();
    let top = m.pitch + half_vfov;
    tel(
        "pitch",
        m.pitch,
        top <= -MIN_TOP_DEPRESSION_DEG,
        &format!("the frame's top edge looks {top:.1}° from the horizon (half the vertical field of view is {half_vfov:.1}°); the ground footprint is finite only with pitch ≤ {:.1}°", -MIN_TOP_DEPRESSION_DEG - half_vfov),
    )?;
    let gsd = k.gsd(m.rel_height, m.pitch);
    tel("focal_len", m.focal_len, gsd.is_finite() && gsd > 0.0, "gives no finite ground sample distance")?;
    Ok((k, gsd))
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
            selected_rank: None,
            reliability: None,
            candidates: Vec::new(),
            stage_time_s: BTreeMap::new(),
            time_s: 0.0,
            error: None,
            failure: None,
            database: None,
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
        let (k, gsd) = telemetry_camera(q).map_err(|e| e.of(&q.name))?;
        let prep = self.search_area(region, q).map_err(|e| e.of(&q.name))?;
        let q2c = gsd / region.ref_transform.res;
        let (cands, _, used) = self.retrieval(region, q, &grey_of(&q.image), &k, &prep, q2c)?;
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
        let (k, gsd) = telemetry_camera(q).map_err(stage)?;
        let ortho = &region.ref_transform;
        let res = ortho.res;
        let times = &mut out.stage_time_s;

        // 1. Search area, rotated by the yaw prior (windowed reads, GPU rotation, tiles, DSM).
        let prep = timed(times, "search_area", || self.search_area(region, q)).map_err(stage)?;
        let rot = prep.geometry;
        // Prior query → canvas scale (query GSD over map resolution).
        let q2c = gsd / res;

        // 2. Retrieval.
        let query_grey = grey_of(&q.image);
        let (retrieved, heat_canvas, used) = timed(times, "retrieval", || self.retrieval(region, q, &query_grey, &k, &prep, q2c))?;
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
            // the candidate's scale; `f`: the common upsampling that gives the matcher enough
            // cells.
            let s = q2c * r.scale;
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
                // perspective as well was measured and lost (docs/benchmarks.md).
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
                let lifted = lift_matches(&filtered.matches, to_query, to_map, &prep.dsm);
                let lost = filtered.matches.len() - lifted.correspondences.len();
                (estimate_pose(&lifted.correspondences, &k, Some(q.meta.pitch), &cfg.pose), lost)
            });
            let (outcome, no_height) = outcome;
            match &outcome {
                Ok(e) => {
                    report.position = Some(e.centre);
                    report.inliers = Some(e.num_inliers);
                    report.reprojection_error_px = Some(e.reprojection_error_px);
                    report.uncertainty_m = Some(e.uncertainty_m);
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
        let (lat, lon) = utm_to_wgs84(e, n, region.zone);
        out.position = Some(GeoPoint { e, n, lat, lon, alt: h });
        out.selected_rank = Some(best.tile);
        out.reliability = sel.scores.get(sel.best).and_then(|s| s.total);
        out.yaw_deg = est.map(|e| e.attitude.yaw);
        out.pitch_deg = est.map(|e| e.attitude.pitch);
        Ok(())
    }

    /// Stage 1: the search area around the prior, rotated by the yaw prior, with its tiles and
    /// DSM ([`search::prepare_search`]).
    fn search_area(&self, region: &Region, q: &QueryInput) -> Result<search::PreparedSearch, StageError> {
        let cfg = &self.config;
        Ok(search::prepare_search(self.ctx, region, q.prior, &q.meta, &SearchParams { side_m: cfg.search.side_m }, &cfg.tiles.params())?)
    }

    /// Stage 2: the configured retrieval backend over the prepared search area: the candidates,
    /// the canvas heat (structural backend) and the tile database's part (`None` when none is
    /// configured).
    fn retrieval(
        &self,
        region: &Region,
        q: &QueryInput,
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
                let rect = self.query_rectification(k, &q.meta);
                let (c, heat) = structural::candidates(self.ctx, query_grey, rect.as_ref(), prep, q2c, cfg.top_n, &cfg.structural)
                    .map_err(|e| StageError::from(e).of(&q.name))?;
                Ok((c, Some(heat), used))
            }
            RetrievalBackend::Dinov2 => {
                let model = self.backbone.as_ref().ok_or(PipelineError::NoBackbone)?;
                let tiles = self.config.tiles.params();
                let p = Dinov2RetrievalParams { top_n: cfg.top_n, size: cfg.dinov2_size, database_side_tolerance: cfg.database_side_tolerance, tiles };
                let db = cfg.database.as_deref().map(|path| (path, self.database.get(path, region, self.backbone_id.as_ref(), cfg.dinov2_size, &tiles)));
                let (c, used) = dinov2::candidates(self.ctx, model, region, &q.image, q.meta.yaw, prep, &p, db).map_err(|e| StageError::from(e).of(&q.name))?;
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
                // Retrieval already aligned heading and scale to within half a hypothesis step, so
                // the matcher's global stage tries only that residual around the identity.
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
