//! What every matcher shares: the correspondence type, the pair handed to a matcher, and the
//! [`PairMatcher`] trait (one seam: the pipeline calls matchers only through it).

use crate::gpu::GpuContext;
use crate::imaging::GrayImage;

/// One tentative correspondence between the query image and a map crop.
/// Both positions are continuous pixel coordinates (x = column, y = row, pixel centres at +0.5)
/// in their own image.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Match {
    /// Position in the query (UAV) image, pixels.
    pub query: [f32; 2],
    /// Position in the map image (crop or search area, as the producer states), pixels.
    pub map: [f32; 2],
    /// Matcher confidence in [0, 1].
    pub confidence: f32,
}

/// The moving image's placement in the fixed image known before matching (for example from
/// retrieval): a moving → fixed homography in the original images' pixels (centres at +0.5)
/// and how far it may be off, pixels of the fixed image.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AlignmentPrior {
    /// Moving → fixed homography (column vectors, row-major rows).
    pub homography: [[f64; 3]; 3],
    /// Largest expected error of the prior at the moving image's points, fixed-image pixels.
    pub uncertainty_px: f32,
}

/// One query–crop pair as the pipeline hands it to a [`PairMatcher`].
#[derive(Clone, Copy, Debug)]
pub struct PairInput<'a> {
    /// The query frame in grey, resampled to the crop's ground sampling (its pixels are the
    /// `query` positions of the returned matches).
    pub query: &'a GrayImage,
    /// The map crop in grey luma, [0, 1] (its pixels are the `map` positions).
    pub crop: &'a GrayImage,
    /// The same crop as packed RGBA8 words (R in the low byte, alpha = validity), row-major,
    /// for matchers that see colour.
    pub crop_rgba: &'a [u32],
    /// Where upstream stages put the query in the crop (query → crop pixels), if they did.
    pub prior: Option<&'a AlignmentPrior>,
}

/// Why a matcher produced no matches for a pair: the matcher's own error, whose message is
/// shown as it is.
#[derive(Debug, thiserror::Error)]
#[error("{cause}")]
pub struct PairMatchError {
    /// Which matcher failed ([`PairMatcher::name`]).
    pub matcher: &'static str,
    /// Its error.
    pub cause: Box<dyn std::error::Error + Send + Sync>,
}

impl PairMatchError {
    /// Wraps a matcher's error.
    pub fn new(matcher: &'static str, cause: impl std::error::Error + Send + Sync + 'static) -> Self {
        Self { matcher, cause: Box::new(cause) }
    }
}

/// A dense matcher between the query frame and one map crop: the pipeline's one matching seam.
/// The weight-free [`crate::matching::structural::StructuralMatcher`] and MINIMA-RoMa
/// ([`crate::matching::roma::RomaPairMatcher`]) implement it.
pub trait PairMatcher {
    /// Short name for reports and errors.
    fn name(&self) -> &'static str;
    /// Correspondences between `pair.query` (query positions) and `pair.crop` (map positions),
    /// pixels of those two images (centres at +0.5).
    fn match_pair(&self, ctx: &GpuContext, pair: &PairInput<'_>) -> Result<Vec<Match>, PairMatchError>;
    /// Whether [`PairInput::prior`] seeds the matching (a matcher that ignores it needs the
    /// crop cut at the retrieval hypothesis itself).
    fn uses_prior(&self) -> bool {
        false
    }
}
