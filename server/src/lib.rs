//! Territory's shell: the server and the CLI around the pure core (`territory-core`: `game`,
//! `fuzzy`, `facl`, `apollonius`, `policies`, `train`, re-exported here under the same names).
//! The shell (`cli`, `plots`, `storage`, `sessions`, `jobs`, `http`, `serve`) does the I/O. See
//! ARCHITECTURE.md.

pub use territory_core::{apollonius, facl, fuzzy, game, policies, train};

#[cfg(test)]
mod fuzz_tests;

pub mod budget;
pub mod cli;
pub mod cluster;
pub mod host;
pub mod http;
pub mod ids;
pub mod jobs;
pub mod library;
pub mod metrics;
pub mod node;
pub mod owner;
pub mod plots;
pub mod refusals;
pub mod serve;
pub mod sessions;
pub mod slots;
pub mod storage;
