//! How exploitable a set of controllers is: `territory eval --starts N`, `territory panel` and
//! `GET /api/policies/panel` report these shapes.

use serde::{Deserialize, Serialize};

use crate::controller::ControllerLabel;
use crate::scenario::{Pose, Role};
use crate::start::Start;
use crate::train::{Outcome, OutcomeCounts};

/// `territory eval`'s result: one episode from the test starts beside optimal play.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeResult {
    pub scenario: String,
    pub outcome: Outcome,
    pub payoff: f64,
    /// Game seconds.
    pub time: f64,
    pub steps: u64,
    /// The payoff when every slot plays optimally from the same starts.
    pub optimal_payoff: f64,
    /// payoff - optimal_payoff: positive is good for the guards.
    pub gap_to_optimal: f64,
    pub players: Vec<FinalPlayer>,
}

/// One player's state at the end of an episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FinalPlayer {
    pub slot: usize,
    pub role: Role,
    pub controller: ControllerLabel,
    pub x: f64,
    pub y: f64,
    pub heading: f64,
    pub active: bool,
    /// For invaders.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fate: Option<Fate>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub captured_by: Option<usize>,
}

wire_words! {
/// Where an invader is at the end of an episode.
pub enum Fate as "snake_case" {
    /// Still in play (the time limit came first).
    Active,
    Reached,
    /// Captured, by the guard `captured_by`.
    Captured,
}
}

/// One start played twice: by the controllers under test, and with every slot optimal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct StartResult {
    /// Its place among the drawn starts (0 for the first).
    pub index: usize,
    /// One pose per slot, in the form `Game::reset` (and a scenario's `start`) takes.
    pub starts: Vec<Pose>,
    pub outcome: Outcome,
    pub payoff: f64,
    /// Every slot Apollonius from the same starts.
    pub optimal_outcome: Outcome,
    pub optimal_payoff: f64,
}

/// The starts from which optimal guards cannot stop the invader (the optimal episode ends
/// `reached`, or at payoff 0): counted apart and left out of every ratio, since no guard can
/// do well there and a ratio to 0 means nothing.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Unstoppable {
    pub n: usize,
    /// Mean payoff of the controllers under test over these starts (null when there are none).
    pub mean_payoff: Option<f64>,
    pub outcomes: OutcomeCounts,
}

/// N starts played by the controllers under test and by optimal play.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct EvalReport {
    pub scenario: String,
    pub starts_from: Start,
    pub seed: u64,
    /// Starts drawn.
    pub n: usize,
    /// Starts the means and the ratio are over: `n` less the unstoppable ones.
    pub counted: usize,
    /// Mean payoff of the controllers under test over the counted starts.
    pub mean_payoff: Option<f64>,
    /// Mean optimal payoff over the counted starts.
    pub mean_optimal_payoff: Option<f64>,
    /// `mean_payoff / mean_optimal_payoff` (null when no start counts).
    pub ratio: Option<f64>,
    /// How the counted starts ended for the controllers under test.
    pub outcomes: OutcomeCounts,
    pub unstoppable: Unstoppable,
    /// The counted start with the lowest payoff / optimal payoff, to replay.
    pub worst: Option<StartResult>,
    /// The mean of payoff / optimal payoff over the worst tenth of the counted starts (the
    /// tenth, rounded up, with the lowest such ratios): how the guards fare where they fare
    /// worst (null when no start counts).
    #[serde(default)]
    pub worst_tenth: Option<f64>,
}

/// One invader of a panel against the guards under test.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct PanelRow {
    /// `apollonius`, `straight`, or the learned invader's name (its file or policy id).
    pub invader: String,
    /// From the scenario's test starts.
    pub test: StartResult,
    /// `test.payoff / test.optimal_payoff` (null when optimal guards cannot stop the invader).
    pub test_ratio: Option<f64>,
    /// From N seeded starts (absent when N is 0).
    pub starts: Option<EvalReport>,
}

/// A guard set against a panel of invaders.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct PanelReport {
    pub scenario: String,
    /// Who plays each guard slot.
    pub guards: Vec<String>,
    pub rows: Vec<PanelRow>,
    /// The smallest ratio to optimal over every row, test start and N starts alike: the guards'
    /// robustness (null when no ratio is defined).
    pub robustness: Option<f64>,
}
