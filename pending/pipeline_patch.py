import sys
p=sys.argv[1]
s=open(p).read()
def rep(old,new):
    global s
    assert s.count(old)==1, old
    s=s.replace(old,new,1)
rep('''use crate::matching::register::{register, RegisterParams};''','''use crate::matching::register::{register, RegisterParams};
use crate::matching::roma::model::RomaMatcher;
use crate::matching::roma::sampling::{sample, SampleParams};''')
rep('''/// Which retrieval backend runs.''','''/// Seed of RoMa's match sampling (the reference draws with torch's global generator; any fixed
/// seed makes a run reproducible).
pub const ROMA_SAMPLE_SEED: u64 = 0;

/// Which dense matcher runs between the query and each candidate crop.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum MatcherKind {
    /// Weight-free structural (CFOG) registration (no checkpoint needed).
    #[default]
    Structural,
    /// MINIMA-RoMa (the paper's matcher; needs `--roma-weights` and the DINOv2 `--weights`):
    /// dense warp, then the reference's threshold-balanced sample of `num_matches`.
    Roma,
}

/// Which retrieval backend runs.''')
rep('''    /// residual of retrieval's hypothesis grid (±half its 5° heading step, ±half its 0.1 scale
    /// step).
    pub residual_hypotheses: Vec<(f32, f32)>,
}''','''    /// residual of retrieval's hypothesis grid (±half its 5° heading step, ±half its 0.1 scale
    /// step). Structural matcher only.
    pub residual_hypotheses: Vec<(f32, f32)>,
    /// The dense matcher: `structural` or `roma`.
    pub matcher: MatcherKind,
    /// Seed of RoMa's match sampling.
    pub roma_seed: u64,
}''')
rep('''min_side: MATCH_MIN_SIDE, residual_hypotheses: RESIDUAL_HYPOTHESES.to_vec() }''','''min_side: MATCH_MIN_SIDE,
            residual_hypotheses: RESIDUAL_HYPOTHESES.to_vec(),
            matcher: MatcherKind::Structural,
            roma_seed: ROMA_SAMPLE_SEED,
        }''')
rep('''    #[error("retrieval backend dinov2 needs weights (--weights W.safetensors)")]
    NoBackbone,''','''    #[error("retrieval backend dinov2 needs weights (--weights W.safetensors)")]
    NoBackbone,
    /// The RoMa matcher was asked for without its weights or without the DINOv2 backbone.
    #[error("matching.matcher = roma needs the RoMa weights (--roma-weights R.safetensors) and the DINOv2 backbone (--weights D.safetensors): {missing}")]
    NoRoma {
        /// Which of the two is missing.
        missing: &'static str,
    },''')
rep('''    database: Mutex<Option<DbSlot>>,
}''','''    database: Mutex<Option<DbSlot>>,
    /// The RoMa matcher (`matching.matcher = roma`), see [`Localizer::with_roma`].
    roma: Option<RomaMatcher>,
}''')
rep('''        if config.retrieval.backend == RetrievalBackend::Dinov2 && backbone.is_none() {
            return Err(PipelineError::NoBackbone);
        }
        Ok(Self { ctx, config, backbone, backbone_id: None, database: Mutex::new(None) })
    }''','''        if config.retrieval.backend == RetrievalBackend::Dinov2 && backbone.is_none() {
            return Err(PipelineError::NoBackbone);
        }
        if config.matching.matcher == MatcherKind::Roma && backbone.is_none() {
            return Err(PipelineError::NoRoma { missing: "the DINOv2 backbone is missing" });
        }
        Ok(Self { ctx, config, backbone, backbone_id: None, database: Mutex::new(None), roma: None })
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
    }''')
rep('''                let crop = warp::warp_rgba8(ctx, &prep.image.tensor, &c2c.to_f32(), crop_w, crop_h).map_err(gpu)?;
                let grey: Vec<f32> = crop.to_u32(ctx).map_err(gpu)?.into_iter().map(rgba_luma).collect();
                let crop_img = GrayImage { w: crop_w, h: crop_h, data: grey };
                let (qw, qh) = (((query_grey.w as f64 * s * f).round() as usize).max(8), ((query_grey.h as f64 * s * f).round() as usize).max(8));
                let q_s = query_grey.resized(qw, qh);
                // Retrieval already aligned heading and scale to within half a hypothesis step, so
                // the matcher's global stage tries only that residual around the identity.
                let mut rp = RegisterParams { max_side: cfg.matching.max_side, hypotheses: cfg.matching.residual_hypotheses.clone(), ..RegisterParams::default() };
                rp.dense.count = cfg.matching.num_matches;
                let reg = register(ctx, &crop_img, &q_s, &rp);
                Ok((crop_img, q_s, reg))''','''                let crop = warp::warp_rgba8(ctx, &prep.image.tensor, &c2c.to_f32(), crop_w, crop_h).map_err(gpu)?;
                let rgba = crop.to_u32(ctx).map_err(gpu)?;
                let grey: Vec<f32> = rgba.iter().copied().map(rgba_luma).collect();
                let crop_img = GrayImage { w: crop_w, h: crop_h, data: grey };
                let (qw, qh) = (((query_grey.w as f64 * s * f).round() as usize).max(8), ((query_grey.h as f64 * s * f).round() as usize).max(8));
                let q_s = query_grey.resized(qw, qh);
                let reg = match cfg.matching.matcher {
                    MatcherKind::Structural => {
                        // Retrieval already aligned heading and scale to within half a hypothesis
                        // step, so the matcher's global stage tries only that residual around the
                        // identity.
                        let mut rp = RegisterParams { max_side: cfg.matching.max_side, hypotheses: cfg.matching.residual_hypotheses.clone(), ..RegisterParams::default() };
                        rp.dense.count = cfg.matching.num_matches;
                        register(ctx, &crop_img, &q_s, &rp).map(|r| r.matches).map_err(|e| e.to_string())
                    }
                    MatcherKind::Roma => self.match_roma(&q_s, &rgba, crop_w, crop_h),
                };
                Ok((crop_img, q_s, reg))''')
rep('''        let raw = match reg {
                Ok(r) => r.matches,''','''        let raw = match reg {
                Ok(m) => m,''')
rep('''    /// Gives the backbone back''','''    /// MINIMA-RoMa between the scaled query (image A, grey replicated to RGB as PIL's
    /// `convert("RGB")`) and the RGBA crop (image B): dense warp, then the reference's
    /// threshold-balanced sample of `num_matches`, in `q_s` and crop pixels.
    fn match_roma(&self, q_s: &GrayImage, crop_rgba: &[u32], crop_w: usize, crop_h: usize) -> Result<Vec<Match>, String> {
        let (Some(roma), Some(dino)) = (&self.roma, &self.backbone) else {
            return Err(PipelineError::NoRoma { missing: "no RoMa matcher attached (Localizer::with_roma)" }.to_string());
        };
        let a = ImageF32::new(q_s.w, q_s.h, 1, q_s.data.clone()).map_err(|e| e.to_string())?;
        let n = crop_w * crop_h;
        let mut rgb = vec![0f32; 3 * n];
        for (i, &p) in crop_rgba.iter().enumerate() {
            for c in 0..3 {
                rgb[c * n + i] = ((p >> (8 * c)) & 0xff) as f32 / 255.0;
            }
        }
        let b = ImageF32::new(crop_w, crop_h, 3, rgb).map_err(|e| e.to_string())?;
        let warp = roma.match_images(self.ctx, dino, &a, &b).map_err(|e| e.to_string())?;
        let params = SampleParams { num: self.config.matching.num_matches, ..SampleParams::default() };
        let mut rng = crate::util::rng::Rng::new(self.config.matching.roma_seed);
        let s = sample(self.ctx, &warp.warp, &warp.certainty, &params, &mut rng).map_err(|e| e.to_string())?;
        Ok(s.to_matches([q_s.w, q_s.h], [crop_w, crop_h]))
    }

    /// Gives the backbone back''')
open(p,'w').write(s)
