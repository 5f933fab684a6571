//! Territory's wire types: everything that crosses the REST API, the WebSocket or a file.
//!
//! This crate knows JSON shapes and nothing else: no game logic, no I/O. The server converts
//! between these types and its core types in one place per module (`game::scenario` for
//! scenarios, `policies` for policy files).

pub mod api;
pub mod json;
pub mod overrides;
pub mod policy;
pub mod scenario;
pub mod train;
pub mod ws;

pub use policy::{InputPartition, PlayerPolicy, PolicyFile, PolicyOrigin};
pub use scenario::{
    AnglePartition, ApolloniusBoundary, ApolloniusSpec, ArenaRule, ArenaSpec, FaclSpec, PlayerSpec,
    Pose, RegionSpec, RewardSpec, Role, ScenarioSpec, TerminalValue, TerritorySpec,
};
pub use train::{OutcomeCounts, TrainSummary};
