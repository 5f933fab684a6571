//! Territory's core: the guarding-a-territory game, fuzzy actor-critic learners, the Apollonius
//! optimal policy, and the Train-Test algorithm.
//!
//! Pure code: everything takes time steps and random generators as arguments; nothing here
//! touches tokio, axum, storage, the clock or the terminal. This crate's dependencies are
//! `proto` and pure libraries, so the compiler keeps it that way. See ARCHITECTURE.md.

pub mod apollonius;
pub mod env;
pub mod facl;
pub mod fuzzy;
pub mod game;
pub mod policies;
pub mod train;
