//! Territory: the guarding-a-territory game, fuzzy actor-critic learners, the Apollonius optimal
//! policy, and the server and CLI around them.
//!
//! The core folders (`game`, `fuzzy`, `facl`, `apollonius`, `policies`, `train`) are pure: they
//! take time steps and random generators as arguments and never touch tokio, axum, storage, the
//! clock or the terminal. The shell (`cli`, `plots`, `storage`, `sessions`, `jobs`, `http`, `serve`) does
//! the I/O. See ARCHITECTURE.md.

pub mod apollonius;
pub mod facl;
pub mod fuzzy;
pub mod game;
pub mod policies;
pub mod train;

#[cfg(test)]
mod fuzz_tests;

pub mod budget;
pub mod cli;
pub mod http;
pub mod ids;
pub mod jobs;
pub mod plots;
pub mod serve;
pub mod sessions;
pub mod storage;
