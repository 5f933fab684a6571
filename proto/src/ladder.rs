//! The shipped ladder of learned guards (`assets/guards/<scenario>.json`): each level's guard
//! pair, the recipe that trains it bit for bit (`territory guards build`) and the figures it was
//! measured with (`territory guards check` recomputes them).

use serde::{Deserialize, Serialize};

use crate::api::GuardsPanel;
use crate::policy::PolicyFile;
use crate::train::TrainPlan;

/// The value of [`GuardLadder::format`].
pub const LADDER_FORMAT: &str = "territory-guard-ladder";
/// The current version of the ladder file.
pub const LADDER_VERSION: u32 = 1;

/// A scenario's ladder of learned guard pairs, the strongest first.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GuardLadder {
    /// Always [`LADDER_FORMAT`].
    pub format: String,
    /// Always [`LADDER_VERSION`].
    pub version: u32,
    /// The scenario the pairs were trained in and play.
    pub scenario: String,
    /// What made it.
    pub made_by: MadeBy,
    /// The levels, the strongest first.
    pub levels: Vec<LadderLevel>,
}

/// The program that made a ladder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MadeBy {
    /// The binary and its version (`territory 0.1.0`).
    pub binary: String,
    /// The command that makes it again.
    pub command: String,
}

/// How one level is trained and chosen.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LevelRecipe {
    /// `path=value` edits of the scenario.
    #[serde(default)]
    pub overrides: Vec<String>,
    pub trials: usize,
    pub epochs: usize,
    pub seed: u64,
    pub plan: TrainPlan,
    /// The seed of the panel the pair is chosen by among the trials (its starts are not the
    /// ones the recorded figures are measured from).
    pub choose_seed: u64,
}

/// One level: its pair, how it was made and how it fares.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LadderLevel {
    /// Unique in the ladder: what games name.
    pub name: String,
    /// How it was trained, in a few words.
    pub title: String,
    pub recipe: LevelRecipe,
    /// The trial whose pair was chosen.
    pub trial: usize,
    /// The pair on the panel (seed and starts in it).
    pub panel: GuardsPanel,
    /// The guards (only), as a policy file.
    pub policies: PolicyFile,
}
