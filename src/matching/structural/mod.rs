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

use std::sync::{Arc, Mutex};

use crate::gpu::GpuContext;
use crate::imaging::GrayImage;
use crate::matching::{Match, PairInput, PairMatchError, PairMatcher};
use register::{register_side, MovingSide, RegisterParams};

/// The weight-free registration ([`register::register_with_prior`]) as a [`PairMatcher`]: the
/// crop is the fixed image, the query the moving one, and the pair's prior seeds the guided
/// stage. The query's side of the registration ([`MovingSide`]: its features and the global
/// hypotheses') is kept from one pair to the next while the query image stays the same (the
/// pipeline matches one query against each of its candidates), so it is computed once per
/// query.
pub struct StructuralMatcher {
    /// Registration parameters (its `dense.count` is the number of matches returned).
    pub params: RegisterParams,
    /// The last query image and its side.
    moving: Mutex<Option<(GrayImage, Arc<MovingSide>)>>,
}

impl StructuralMatcher {
    /// A matcher with `params` and nothing cached.
    pub fn new(params: RegisterParams) -> Self {
        Self { params, moving: Mutex::new(None) }
    }

    /// The moving side of `query`: the cached one when the image is the same.
    fn side(&self, ctx: &GpuContext, query: &GrayImage) -> Result<Arc<MovingSide>, register::RegisterError> {
        let mut cache = self.moving.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((img, side)) = cache.as_ref() {
            if img.w == query.w && img.h == query.h && img.data == query.data && side.fits(&self.params) {
                return Ok(side.clone());
            }
        }
        let side = Arc::new(MovingSide::new(ctx, query, &self.params)?);
        *cache = Some((query.clone(), side.clone()));
        Ok(side)
    }
}

impl Clone for StructuralMatcher {
    /// The same parameters, nothing cached.
    fn clone(&self) -> Self {
        Self::new(self.params.clone())
    }
}

impl std::fmt::Debug for StructuralMatcher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StructuralMatcher").field("params", &self.params).finish_non_exhaustive()
    }
}

impl PairMatcher for StructuralMatcher {
    fn name(&self) -> &'static str {
        "structural"
    }

    fn uses_prior(&self) -> bool {
        true
    }

    fn match_pair(&self, ctx: &GpuContext, pair: &PairInput<'_>) -> Result<Vec<Match>, PairMatchError> {
        let side = self.side(ctx, pair.query).map_err(|e| PairMatchError::new(self.name(), e))?;
        register_side(ctx, pair.crop, &side, &self.params, pair.prior).map(|r| r.matches).map_err(|e| PairMatchError::new(self.name(), e))
    }
}
