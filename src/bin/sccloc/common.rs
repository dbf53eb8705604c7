//! Shared command-line pieces of the pipeline commands: the configuration (file + `--set`), the
//! backbone, the matcher, and the device options ([`GpuArgs`]).

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use scc_loc::config::{apply_overrides, load_file};
use scc_loc::geo::query::QueryMeta;
use scc_loc::gpu::GpuContext;
use scc_loc::matching::roma::model::RomaMatcher;
use scc_loc::model::{DinoV2, LoadOptions, SafetensorsFile, WeightStorage};
use scc_loc::pipeline::{HeightReference, Localizer, LocalizerConfig, MatcherKind, RetrievalBackend};
use scc_loc::retrieval::database::{weights_fingerprint, BackboneId};

use crate::gpu_args::GpuArgs;

/// The dataset a command runs over: a root in the authors' layout, a region, a split and how
/// many of its queries.
#[derive(Args, Clone, Debug)]
pub struct DatasetArgs {
    /// Dataset root (holds Regions_params/ and Data/).
    #[arg(long)]
    pub root: PathBuf,
    /// Region name (Regions_params/REGION.yaml).
    #[arg(long)]
    pub region: String,
    /// Split (Data/metadata/SPLIT_Thermal.json).
    #[arg(long, default_value = "test")]
    pub split: String,
    /// At most K queries (in metadata order).
    #[arg(long)]
    pub limit: Option<usize>,
}

/// Options every pipeline command takes.
#[derive(Args, Clone, Debug)]
pub struct PipelineArgs {
    /// Configuration file (TOML or YAML); defaults are the paper's.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override one field, e.g. `--set sgva.alpha=0.3 --set csatsf.enabled=false` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Seed of every random choice of the run (RANSAC samplers, RoMa's match sampling; shorthand
    /// for --set seed=K); the same seed gives the same result. Default 0.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Retrieval Top-N (shorthand for --set retrieval.top_n=N).
    #[arg(long)]
    pub topn: Option<usize>,
    /// DINOv2 weights (safetensors, official names); selects the DINOv2 retrieval backend.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// MINIMA-RoMa weights (converted by weights-tools/convert_roma.py); selects the RoMa
    /// matcher (shorthand for --set matching.matcher=roma), which needs --weights (DINOv2).
    #[arg(long)]
    pub roma_weights: Option<PathBuf>,
    /// Keep the DINOv2 matmul weights (and, with --roma-weights, the RoMa conv and linear
    /// weights) in f16 on the device.
    #[arg(long)]
    pub f16: bool,
    #[command(flatten)]
    pub gpu: GpuArgs,
    /// Tile database of `sccloc build-db` (shorthand for --set retrieval.database=PATH); used
    /// when it matches the map, the weights and the tiling, live retrieval otherwise.
    #[arg(long, value_name = "PATH")]
    pub db: Option<PathBuf>,
}

impl PipelineArgs {
    /// The configuration: defaults, then the file, then `--seed` and `--topn`, then `--set`.
    pub fn config(&self) -> anyhow::Result<LocalizerConfig> {
        let mut cfg: LocalizerConfig = match &self.config {
            Some(p) => load_file(p)?,
            None => LocalizerConfig::default(),
        };
        if let Some(k) = self.seed {
            cfg.seed = k;
        }
        if let Some(n) = self.topn {
            anyhow::ensure!(n > 0, "--topn must be at least 1");
            cfg.retrieval.top_n = n;
        }
        if self.weights.is_some() {
            cfg.retrieval.backend = RetrievalBackend::Dinov2;
        }
        if self.roma_weights.is_some() {
            cfg.matching.matcher = MatcherKind::Roma;
        }
        if let Some(d) = &self.db {
            cfg.retrieval.database = Some(d.clone());
        }
        Ok(apply_overrides(&cfg, &self.set)?)
    }

    /// The backbone's identity for the tile database check: computed (a full read of the
    /// weights) only when `--weights` is given and `cfg` names a database.
    pub fn backbone_id(&self, cfg: &LocalizerConfig) -> anyhow::Result<Option<BackboneId>> {
        let (Some(w), Some(_)) = (&self.weights, &cfg.retrieval.database) else { return Ok(None) };
        let f = SafetensorsFile::open(w).with_context(|| format!("opening weights {}", w.display()))?;
        let weights = weights_fingerprint(&f).with_context(|| format!("fingerprinting weights {}", w.display()))?;
        Ok(Some(BackboneId { weights, storage: if self.f16 { "f16" } else { "f32" }.into() }))
    }

    /// The localizer for `cfg`: with the RoMa matcher (loaded from `--roma-weights`) when
    /// `matching.matcher` is `roma`.
    pub fn localizer<'a>(&self, ctx: &'a GpuContext, cfg: LocalizerConfig, backbone: Option<DinoV2>) -> anyhow::Result<Localizer<'a>> {
        if cfg.matching.matcher != MatcherKind::Roma {
            return Ok(Localizer::new(ctx, cfg, backbone)?);
        }
        let path = self.roma_weights.as_ref().context("matching.matcher = roma needs --roma-weights R.safetensors")?;
        let backbone = backbone.context("matching.matcher = roma needs the DINOv2 backbone: --weights D.safetensors")?;
        // --f16: the RoMa conv and linear weights f16 too; else as the file stores them.
        let storage = if self.f16 { WeightStorage::F16 } else { scc_loc::matching::roma::model::DEFAULT_WEIGHT_STORAGE };
        let roma = RomaMatcher::load_with(ctx, path, Localizer::roma_config(&cfg.matching), storage)
            .with_context(|| format!("loading RoMa weights {}", path.display()))?;
        Ok(Localizer::new(ctx, cfg, Some(backbone))?.with_roma(roma)?)
    }

    /// The localizer these options describe, on `ctx`: the configuration, the backbone, the
    /// matcher and the backbone's identity for the tile database.
    pub fn open_localizer<'a>(&self, ctx: &'a GpuContext) -> anyhow::Result<Localizer<'a>> {
        self.open_localizer_with(ctx, self.config()?)
    }

    /// [`PipelineArgs::open_localizer`] with the configuration `cfg` (these options' own,
    /// adjusted by the caller).
    pub fn open_localizer_with<'a>(&self, ctx: &'a GpuContext, cfg: LocalizerConfig) -> anyhow::Result<Localizer<'a>> {
        let backbone = self.backbone(ctx)?;
        let id = self.backbone_id(&cfg)?;
        let loc = self.localizer(ctx, cfg, backbone)?;
        Ok(match id {
            Some(id) => loc.with_backbone_id(id),
            None => loc,
        })
    }

    /// The DINOv2 backbone when `--weights` is given.
    pub fn backbone(&self, ctx: &GpuContext) -> anyhow::Result<Option<DinoV2>> {
        let Some(w) = &self.weights else { return Ok(None) };
        let f = SafetensorsFile::open(w).with_context(|| format!("opening weights {}", w.display()))?;
        let opts = LoadOptions { storage: if self.f16 { WeightStorage::F16 } else { WeightStorage::F32 }, ..Default::default() };
        Ok(Some(DinoV2::load(ctx, &f, &opts).with_context(|| format!("loading DINOv2 from {}", w.display()))?))
    }
}

/// Telemetry with an absolute height and no height above the ground can only be read with
/// `telemetry.height_reference = "absolute"` (the height above the view-centre ground then comes
/// from the DSM): switches `cfg` to it from the default `ground` and says whether it did.
pub fn absolute_when_only_abs_height(cfg: &mut LocalizerConfig, meta: &QueryMeta) -> bool {
    let switch = meta.rel_height.is_nan() && !meta.abs_height.is_nan() && cfg.telemetry.height_reference == HeightReference::Ground;
    if switch {
        cfg.telemetry.height_reference = HeightReference::Absolute;
    }
    switch
}
