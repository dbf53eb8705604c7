//! MINIMA-RoMa as the pipeline's [`PairMatcher`]: the dense warp between the query and the
//! crop, then the reference's threshold-balanced sample of matches.

use crate::gpu::GpuContext;
use crate::imaging::ImageF32;
use crate::matching::{Match, PairInput, PairMatchError, PairMatcher};
use crate::model::DinoV2;
use crate::util::rng::Rng;

use super::model::RomaMatcher;
use super::sampling::{sample, SampleParams};

/// RoMa between the scaled query (image A, grey replicated to RGB as PIL's `convert("RGB")`)
/// and the RGBA crop (image B), with the DINOv2 backbone that retrieval uses (one backbone for
/// both, as in the paper). The sample is drawn with a fresh generator seeded by `seed` per pair,
/// so a pair's matches do not depend on the pairs before it.
pub struct RomaPairMatcher<'a> {
    /// The loaded matcher.
    pub roma: &'a RomaMatcher,
    /// Its DINOv2 ViT-L/14 (stride-16 features).
    pub dino: &'a DinoV2,
    /// The match sample (count and thresholds; SCC-Loc's count is 3000).
    pub sample: SampleParams,
    /// Seed of the sample.
    pub seed: u64,
}

impl PairMatcher for RomaPairMatcher<'_> {
    fn name(&self) -> &'static str {
        "roma"
    }

    fn match_pair(&self, ctx: &GpuContext, pair: &PairInput<'_>) -> Result<Vec<Match>, PairMatchError> {
        let err = |e: Box<dyn std::error::Error + Send + Sync>| PairMatchError { matcher: "roma", cause: e };
        let q = pair.query;
        let (cw, ch) = (pair.crop.w, pair.crop.h);
        let a = ImageF32::new(q.w, q.h, 1, q.data.clone()).map_err(|e| err(e.into()))?;
        let n = cw * ch;
        let mut rgb = vec![0f32; 3 * n];
        for (i, &p) in pair.crop_rgba.iter().take(n).enumerate() {
            for c in 0..3 {
                rgb[c * n + i] = ((p >> (8 * c)) & 0xff) as f32 / 255.0;
            }
        }
        let b = ImageF32::new(cw, ch, 3, rgb).map_err(|e| err(e.into()))?;
        let warp = self.roma.match_images(ctx, self.dino, &a, &b).map_err(|e| err(e.into()))?;
        let mut rng = Rng::new(self.seed);
        let s = sample(ctx, &warp.warp, &warp.certainty, &self.sample, &mut rng).map_err(|e| err(e.into()))?;
        Ok(s.to_matches([q.w, q.h], [cw, ch]))
    }
}
