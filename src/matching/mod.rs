//! Dense matching between the query frame and a map crop: the [`PairMatcher`] seam the
//! pipeline calls, the weight-free structural (CFOG) matcher ([`structural`]) and MINIMA-RoMa
//! ([`roma`]), each implementing it, and the mmim pair reader ([`mmim`]).

mod pair;

pub mod mmim;
pub mod roma;
pub mod structural;

pub use pair::{AlignmentPrior, Match, PairInput, PairMatchError, PairMatcher};
