//! A live session as a value: everything a node needs to go on with a game another node (or
//! this one before a restart) was playing, at the tick it was taken. The store keeps it as the
//! JSON of [`SessionSnapshot`]; `SNAPSHOT_VERSION` says which shape a stored one has, and a
//! node refuses one it does not read rather than guess.
//!
//! A game is deterministic: the state at a tick, each controller's weights and the random
//! generators' positions give the same trajectory, bit for bit, as the uninterrupted game
//! (`f64`s round-trip exactly through serde_json's `float_roundtrip`).

use serde::{Deserialize, Serialize};

use crate::Pose;
use crate::api::{Controller, SessionStatus};
use crate::policy::PlayerPolicy;
use crate::scenario::{Role, ScenarioSpec};

/// The shape of [`SessionSnapshot`] this build writes and reads.
pub const SNAPSHOT_VERSION: u32 = 1;

/// A ChaCha generator's position: its seed, stream and word position (a `u128` as decimal
/// text, which JSON numbers cannot hold).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RngSnapshot {
    /// The 32-byte seed in hex.
    pub seed: String,
    pub stream: u64,
    pub word_pos: String,
}

/// One player at the tick: where it is, where it heads, whether it still plays.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlayerSnapshot {
    pub x: f64,
    pub y: f64,
    pub heading: f64,
    pub active: bool,
}

/// How one slot's game ended so far (guards are always `active`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum FateSnapshot {
    Active,
    Reached { step: u64 },
    Captured { step: u64, by: usize },
}

/// What steers a slot, with what it has learned.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ControllerSnapshot {
    /// A FACL controller: its rule base's weights as they are now, and whether it learns.
    Facl {
        learn: bool,
        policy: Box<PlayerPolicy>,
    },
    /// A FACL controller that only plays the stored policy `policy`, unchanged since it was
    /// read: its weights are the store's (a checkpoint does not copy them every second).
    Stored {
        policy: String,
    },
    Apollonius,
    Straight,
    /// A heading set from outside (a person): it holds until the next input.
    External {
        heading: f64,
    },
}

/// A game and its controllers between two steps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MatchSnapshot {
    /// Steps taken in this game.
    pub step: u64,
    pub players: Vec<PlayerSnapshot>,
    pub fates: Vec<FateSnapshot>,
    pub controllers: Vec<ControllerSnapshot>,
    /// The heading each slot asked for at the last step.
    pub headings: Vec<f64>,
    /// The Apollonius planner's warm-start directions, per slot (where its next search
    /// starts: part of what makes the next step the same, bit for bit).
    pub hints: Vec<Option<[f64; 2]>>,
    /// The teacher's weight (0: none).
    pub teacher: f64,
}

/// A human slot's keys: the hashes of its current token and of the replaced ones still
/// recognised as used. Whether someone holds it is not kept: after a move every player
/// reconnects.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct KeysSnapshot {
    pub current: String,
    pub used: Vec<String>,
}

/// A slot as the session was created with it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SlotSnapshot {
    pub role: Role,
    pub controller: Controller,
    pub rules: Option<usize>,
    /// Its keys, for a human slot.
    #[serde(default)]
    pub keys: Option<KeysSnapshot>,
    /// The ladder level of the policy it plays, for a default guard.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub level: Option<String>,
}

/// Where the session's lifecycle stands (the idle clock starts again where it is resumed).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LifeSnapshot {
    pub status: SessionStatus,
    /// Ticks of countdown a game starts with, and those left.
    pub countdown_ticks: u64,
    pub countdown_left: u64,
}

/// The game so far, as its replay will store it: frames of `[x, y, heading, active]` per slot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordingSnapshot {
    /// The frames kept, a row per slot each, flattened.
    pub rows: Vec<[f32; 4]>,
    pub stride: usize,
    pub skipped: usize,
    /// The newest frame offered and not recorded.
    pub pending: Vec<[f32; 4]>,
    /// Ticks of the game from which it went on after a crash, from the last checkpoint: the
    /// replay's frames after each were played again.
    #[serde(default)]
    pub rewinds: Vec<u64>,
}

/// The game that ended and whose `ended` message was not out yet.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EndingSnapshot {
    /// The game as it will be stored, its id chosen when it ended (its `optimal_payoff` is the
    /// session's `optimal` once known).
    pub info: crate::api::GameInfo,
    /// Its recording, until it was handed to the storage writer (then none: the restored
    /// session looks the game up in the store).
    pub recording: Option<RecordingSnapshot>,
}

/// A live session at a tick.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionSnapshot {
    pub version: u32,
    pub id: String,
    /// The session's scenario (its test start the scenario's own) and the current game's.
    pub scenario: ScenarioSpec,
    pub game_starts: Vec<Pose>,
    pub slots: Vec<SlotSnapshot>,
    pub speed: f64,
    pub start: crate::Start,
    pub start_seed: Option<u64>,
    pub created_ms: i64,
    /// The hash of the owner token and the address that created it.
    pub owner: String,
    pub address: String,
    pub memory: u64,
    pub life: LifeSnapshot,
    /// The game's generator, and the one that draws the next games' starts.
    pub rng: RngSnapshot,
    pub starts_rng: RngSnapshot,
    #[serde(rename = "match")]
    pub game: MatchSnapshot,
    /// Fractional steps owed at a speed that is not a whole number.
    pub carry: f64,
    pub games: usize,
    /// The payoff of optimal play from this game's start, once known.
    pub optimal: Option<f64>,
    pub recording: RecordingSnapshot,
    pub ending: Option<EndingSnapshot>,
    /// The last game's `ended` message while the session is ended (for late joiners).
    #[serde(default)]
    pub ended: Option<crate::ws::EndedMessage>,
}
