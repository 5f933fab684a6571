//! Territory's wire types: everything that crosses the REST API, the WebSocket or a file.
//!
//! This crate knows JSON shapes and nothing else: no game logic, no I/O. Every closed set that
//! crosses the wire (controllers, outcomes, overlay shapes, policy sources, error codes) is an
//! enum here. The core converts between these types and its own in one place per module
//! (`game::scenario` for scenarios, `facl` for policy files, `train` for controllers and
//! summaries).

pub mod api;
pub mod codes;
pub mod eval;
pub mod frame;
pub mod json;
pub mod overrides;
pub mod policy;
pub mod scenario;
pub mod train;
pub mod ws;

pub use codes::ErrorCode;
pub use eval::{EvalReport, PanelReport, PanelRow, StartResult, StartsFrom, Unstoppable};
pub use policy::{InputPartition, PlayerPolicy, PolicyFile, PolicyOrigin};
pub use scenario::{
    AnglePartition, ApolloniusBoundary, ApolloniusSpec, ArenaRule, ArenaSpec, FaclSpec, Frame,
    FrameLengths, GuardInputs, PlayerSpec, Pose, RegionSpec, RewardSpec, Role, ScenarioSpec,
    TerminalValue, TerritoryFrame, TerritorySpec,
};
pub use train::{Opponent, Outcome, OutcomeCounts, TrainPlan, TrainStarts, TrainSummary};
