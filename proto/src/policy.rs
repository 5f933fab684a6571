//! The learned-policy file: what `territory train` writes, `territory eval --invader facl:FILE`
//! reads, and the server's policy API downloads and accepts.
//!
//! A file holds one or more players' fuzzy controllers. Each entry carries the layout of its
//! inputs, so a loader can refuse a policy whose rule base does not fit the scenario it is asked
//! to play in instead of silently misreading the weights.

use serde::{Deserialize, Serialize};

use crate::scenario::{AnglePartition, Role, TerritoryFrame};

/// The value of [`PolicyFile::format`].
pub const POLICY_FORMAT: &str = "territory-policy";
/// The current version of the policy file format.
pub const POLICY_VERSION: u32 = 1;

/// A set of learned controllers, one per player that learned.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct PolicyFile {
    /// Always [`POLICY_FORMAT`].
    pub format: String,
    /// Always [`POLICY_VERSION`] for files this version writes.
    pub version: u32,
    /// Name of the scenario the policies were trained in.
    pub scenario: String,
    /// Where the policies came from, when they were learned by a training run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub origin: Option<PolicyOrigin>,
    /// The players' controllers, in slot order.
    pub players: Vec<PlayerPolicy>,
}

/// Provenance of a learned policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct PolicyOrigin {
    /// Training job id, when trained by the server.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub job: Option<String>,
    /// Trial index within the run.
    pub trial: usize,
    /// The run's seed.
    pub seed: u64,
    /// Epochs trained.
    pub epochs: usize,
    /// Test payoff of the trial's last epoch.
    pub final_payoff: f64,
}

/// One player's fuzzy actor (W) and critic (zeta) over its rule base.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct PlayerPolicy {
    /// Slot index in the scenario it was trained in.
    pub slot: usize,
    pub role: Role,
    /// The fuzzy partitions of the inputs, in input order.
    pub inputs: Vec<InputPartition>,
    /// The frame it observes and steers in: absent, the paper's world frame; present, the
    /// territory's, with what it observes there (its inputs then play in any scenario).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frame: Option<TerritoryFrame>,
    /// Trained with a teacher: the initial weight of the Apollonius heading blended into its
    /// actions (decayed to zero over the run; the policy plays alone).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub teacher: Option<f64>,
    /// Actor consequents W, one per rule (mixed radix over the inputs, first input slowest).
    pub actor: Vec<f64>,
    /// Critic consequents zeta, one per rule.
    pub critic: Vec<f64>,
}

/// The triangular partition of one input.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum InputPartition {
    /// An angle on [-pi, pi].
    Angle { sets: usize, layout: AnglePartition },
    /// An offset on [-range, range], clamped outside.
    Offset { sets: usize, range: f64 },
    /// A distance on [0, range], clamped outside.
    Distance { sets: usize, range: f64 },
    /// An unsigned angle on [0, pi] (the territory frame's angle from the invader's bearing),
    /// with sets at both ends.
    Bearing { sets: usize },
}
