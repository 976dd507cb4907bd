//! Shared pieces of mimic that every other crate uses.
//!
//! For now: the experiment config ([`config`]), read from TOML with unknown keys rejected,
//! `--set` overrides applied and every value validated; and the location of the native
//! dependencies fetched by `scripts/bootstrap.sh` ([`third_party`]).
#![warn(missing_docs)]

pub mod chunking;
pub mod config;
pub mod dist;
pub mod fsutil;
pub mod normalize;
pub mod panic_guard;
pub mod policy;
pub mod rng;
pub mod text;
pub mod tfevents;
pub mod third_party;

/// Whether `path` is there and is not an empty folder (an unreadable folder counts as taken):
/// the test before writing a run, checkpoint or export folder that must not overwrite anything.
pub fn occupied(path: &std::path::Path) -> bool {
    path.exists() && std::fs::read_dir(path).map(|mut d| d.next().is_some()).unwrap_or(true)
}
