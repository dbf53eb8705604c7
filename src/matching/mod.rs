//! Dense matching between the query frame and a map crop.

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

pub mod dense;
pub mod features;
pub mod image;
pub mod sampling;

pub use dense::{Confidence, DenseCorrelationMatcher, DenseParams, MatchError, Matcher};
pub use features::{FeatureMap, MatchInput};
pub mod mmim;
pub mod register;
pub mod roma;
