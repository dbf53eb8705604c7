//! The weight-free structural matcher: CFOG-family oriented-gradient features ([`features`]),
//! a dense correlation matcher over them ([`dense`]), spatially balanced sampling
//! ([`sampling`]) and the coarse-to-fine registration that the pipeline runs per candidate
//! ([`register`]); [`StructuralMatcher`] is its [`PairMatcher`].

pub mod dense;
pub mod features;
pub mod register;
pub mod sampling;

pub use dense::{Confidence, DenseCorrelationMatcher, DenseParams, MatchError};
pub use features::{FeatureMap, MatchInput};

use crate::gpu::GpuContext;
use crate::matching::{Match, PairInput, PairMatchError, PairMatcher};
use register::{register_with_prior, RegisterParams};

/// The weight-free registration ([`register::register_with_prior`]) as a [`PairMatcher`]: the
/// crop is the fixed image, the query the moving one, and the pair's prior seeds the guided
/// stage.
#[derive(Clone, Debug)]
pub struct StructuralMatcher {
    /// Registration parameters (its `dense.count` is the number of matches returned).
    pub params: RegisterParams,
}

impl PairMatcher for StructuralMatcher {
    fn name(&self) -> &'static str {
        "structural"
    }

    fn match_pair(&self, ctx: &GpuContext, pair: &PairInput<'_>) -> Result<Vec<Match>, PairMatchError> {
        register_with_prior(ctx, pair.crop, pair.query, &self.params, pair.prior).map(|r| r.matches).map_err(|e| PairMatchError::new(self.name(), e))
    }
}
