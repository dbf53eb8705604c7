//! The position prior of the evaluation: by default the truth plus a uniform offset in
//! ±120 m per axis (the authors' `crop_geo_images_with_offset`: `random.uniform(-120, 120)` for
//! easting and northing), drawn from a fixed seed; or given per query.
//!
//! Each query draws from its own generator, seeded by the run seed and a hash of the query name,
//! so a query's prior does not change when others are added, removed or reordered.

use std::collections::HashMap;

use crate::util::rng::Rng;

/// Half-width of the uniform prior offset per axis, metres (authors' code).
pub const PRIOR_OFFSET_M: f64 = 120.0;
/// Default seed of the evaluation prior.
pub const DEFAULT_PRIOR_SEED: u64 = 0x5cc_10c;

/// How the prior is produced.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PriorSource {
    /// Truth + U(−max_offset_m, max_offset_m) per axis from `seed`.
    Offset {
        /// Half-width per axis, metres.
        max_offset_m: f64,
        /// Run seed.
        seed: u64,
    },
    /// Given per query name: UTM (E, N), metres. Queries not listed fall back to the truth.
    Given(HashMap<String, (f64, f64)>),
}

impl Default for PriorSource {
    fn default() -> Self {
        PriorSource::Offset { max_offset_m: PRIOR_OFFSET_M, seed: DEFAULT_PRIOR_SEED }
    }
}

/// The prior UTM (E, N) of query `name` whose true camera position is (`truth_e`, `truth_n`).
pub fn evaluation_prior(src: &PriorSource, name: &str, truth_e: f64, truth_n: f64) -> (f64, f64) {
    match src {
        PriorSource::Offset { max_offset_m, seed } => {
            let mut r = Rng::new(seed ^ crate::util::rng::fnv1a(crate::util::rng::FNV1A_BASIS, name.as_bytes()));
            let de = r.uniform(-max_offset_m, *max_offset_m);
            let dn = r.uniform(-max_offset_m, *max_offset_m);
            (truth_e + de, truth_n + dn)
        }
        PriorSource::Given(m) => m.get(name).copied().unwrap_or((truth_e, truth_n)),
    }
}
