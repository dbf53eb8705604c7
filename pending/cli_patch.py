import sys
root=sys.argv[1]
def patch(p, pairs):
    s=open(root+'/'+p).read()
    for old,new in pairs:
        assert s.count(old)==1, (p, old)
        s=s.replace(old,new,1)
    open(root+'/'+p,'w').write(s)
patch('src/pipeline.rs', [
('''    /// Seed of RoMa's match sampling.
    pub roma_seed: u64,
}''','''    /// Seed of RoMa's match sampling.
    pub roma_seed: u64,
    /// RoMa's coarse resolution (h, w), pixels, multiples of 56 (reference: 560²).
    pub roma_coarse: [usize; 2],
    /// RoMa's fine resolution (h, w), pixels, multiples of 8 (reference: 864²); `None` skips
    /// the fine pass.
    pub roma_fine: Option<[usize; 2]>,
}'''),
('''            roma_seed: ROMA_SAMPLE_SEED,
        }''','''            roma_seed: ROMA_SAMPLE_SEED,
            roma_coarse: crate::matching::roma::model::DEFAULT_COARSE,
            roma_fine: Some(crate::matching::roma::model::DEFAULT_FINE),
        }'''),
('''    /// Gives the backbone back''','''    /// The RoMa matcher's configuration from `matching` (symmetric, attenuated: the reference's).
    pub fn roma_config(m: &MatchingConfig) -> crate::matching::roma::model::RomaConfig {
        crate::matching::roma::model::RomaConfig { coarse: m.roma_coarse, fine: m.roma_fine, ..Default::default() }
    }

    /// Gives the backbone back'''),
])
patch('src/bin/sccloc/common.rs', [
('''use scc_loc::pipeline::{LocalizerConfig, RetrievalBackend};''','''use scc_loc::matching::roma::model::RomaMatcher;
use scc_loc::pipeline::{Localizer, LocalizerConfig, MatcherKind, RetrievalBackend};'''),
('''    /// Keep the DINOv2 matmul weights in f16 on the device.''','''    /// MINIMA-RoMa weights (converted by weights-tools/convert_roma.py); selects the RoMa
    /// matcher (shorthand for --set matching.matcher=roma), which needs --weights (DINOv2).
    #[arg(long)]
    pub roma_weights: Option<PathBuf>,
    /// Keep the DINOv2 matmul weights in f16 on the device.'''),
('''        if self.weights.is_some() {
            cfg.retrieval.backend = RetrievalBackend::Dinov2;
        }''','''        if self.weights.is_some() {
            cfg.retrieval.backend = RetrievalBackend::Dinov2;
        }
        if self.roma_weights.is_some() {
            cfg.matching.matcher = MatcherKind::Roma;
        }'''),
('''    /// The DINOv2 backbone when `--weights` is given.''','''    /// The localizer for `cfg`: with the RoMa matcher (loaded from `--roma-weights`) when
    /// `matching.matcher` is `roma`.
    pub fn localizer<'a>(&self, ctx: &'a GpuContext, cfg: LocalizerConfig, backbone: Option<DinoV2>) -> anyhow::Result<Localizer<'a>> {
        if cfg.matching.matcher != MatcherKind::Roma {
            return Ok(Localizer::new(ctx, cfg, backbone)?);
        }
        let path = self.roma_weights.as_ref().context("matching.matcher = roma needs --roma-weights R.safetensors")?;
        let backbone = backbone.context("matching.matcher = roma needs the DINOv2 backbone: --weights D.safetensors")?;
        let roma = RomaMatcher::load(ctx, path, Localizer::roma_config(&cfg.matching)).with_context(|| format!("loading RoMa weights {}", path.display()))?;
        Ok(Localizer::new(ctx, cfg, Some(backbone))?.with_roma(roma)?)
    }

    /// The DINOv2 backbone when `--weights` is given.'''),
])
patch('src/bin/sccloc/localize.rs', [('''    let mut loc = Localizer::new(&ctx, cfg, backbone)?;''','''    let mut loc = a.pipeline.localizer(&ctx, cfg, backbone)?;''')])
patch('src/bin/sccloc/eval.rs', [('''        let mut loc = Localizer::new(&ctx, cfg, backbone)?;''','''        let mut loc = a.pipeline.localizer(&ctx, cfg, backbone)?;'''),
('''        let mut loc = Localizer::new(&ctx, c, backbone.take())?;''','''        let mut loc = a.pipeline.localizer(&ctx, c, backbone.take())?;''')])
