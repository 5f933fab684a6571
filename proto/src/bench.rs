//! The figures `territory bench --json` prints: game steps per second with every player
//! learning, the paper's full reproduction, and the cost per step by the number of players.
//!
//! A game step is one dt of the whole game: every player chooses, moves and (when learning)
//! updates; steps of training and test episodes both count, as in `summary.json`.

use serde::{Deserialize, Serialize};

/// Everything one run of `territory bench` measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Figures {
    /// The threads the reproduction ran on (the machine's available parallelism).
    pub threads: usize,
    /// The median, over the repetitions, of one learning trial's game steps per second on one
    /// thread (paper-two-guards, every player learning).
    pub single_core_steps_per_second: f64,
    /// The paper's full reproduction (10 trials of 500 epochs on every thread); absent with
    /// `--quick`.
    pub reproduction: Option<Reproduction>,
    /// The cost per step for each number of guards and invaders measured, in the order run.
    pub scaling: Vec<Scaling>,
}

/// The paper's full reproduction, timed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Reproduction {
    /// Wall time of the whole run, in seconds.
    pub wall_seconds: f64,
    /// Game steps simulated by every trial and the optimal episode.
    pub steps: u64,
    /// `steps / wall_seconds`.
    pub steps_per_second: f64,
    /// `steps_per_second` divided by the threads.
    pub steps_per_second_per_core: f64,
}

/// One learning trial on one thread, with so many guards and invaders.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scaling {
    /// Guards in the game.
    pub guards: usize,
    /// Invaders in the game.
    pub invaders: usize,
    /// Wall time per game step, in nanoseconds.
    pub ns_per_step: f64,
    /// Game steps per second.
    pub steps_per_second: f64,
}
