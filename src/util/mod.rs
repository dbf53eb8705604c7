//! Small shared utilities.

pub mod fs;
pub mod lock;
pub mod rng;
pub mod time;

/// `true`: the serde default of a switch that is on unless a config turns it off.
pub(crate) fn default_true() -> bool {
    true
}
