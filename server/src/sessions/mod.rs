//! Live game sessions: each session's actor, ticked by its shard at 100 Hz, steps its [`Match`]
//! and hands each tick's state, serialized once, to every connection's [`Outlet`].
//!
//! A [`SessionHandle`] is what the HTTP layer holds: the session's fixed facts (scenario, slots),
//! the slots' keys ([`keys`]: who controls which slot), the latest human inputs (one atomic per
//! slot, read at each tick), and the channels to the actor. The actor owns the game; nothing
//! else touches it.

mod actor;
mod checkpoint;
mod encode;
mod ending;
mod keys;
mod lifecycle;
pub mod memory;
mod optimal;
mod priority;
mod recording;
mod registry;
mod resume;
mod shard;

pub use checkpoint::Stats as CheckpointStats;
pub use encode::{moved, welcome};
pub use registry::{NewSession, Sessions, Tokens};

use proto::ErrorCode;
use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, RwLock};
use std::time::{Duration, Instant};

use axum::body::Bytes;
use axum::extract::ws::Utf8Bytes;
use proto::Role;
use proto::api::{
    Controller as ProtoController, GameInfo, GamePlayer, GameRecord, PolicyInfo, SessionInfo,
    SessionStatus, SlotInfo, TrajectoryData,
};
use proto::ws::{
    EndedMessage, Overlay, OverlayCircle, OverlayPoint, PlayerState, ServerMessage, StateMessage,
    StatusMessage,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tokio::sync::{mpsc, oneshot};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

use crate::apollonius::{Boundary, Planner, apollonius_circle};
use crate::budget::{ScenarioBudget, SlidingCount, TokenBucket};
use crate::facl::Rates;
use crate::game::{Game, Scenario};
use crate::ids::{new_id, now_ms, random_seed};
use crate::policies::{Controller, Match};
use crate::storage::{StorageError, Store};

pub use keys::ClaimError;
use keys::SlotKeys;

/// Limits and timings of live sessions.
#[derive(Debug, Clone)]
pub struct SessionConfig {
    /// At most this many live sessions.
    pub max_sessions: usize,
    /// At most this many live sessions created by one address.
    pub max_sessions_per_address: usize,
    /// Player-steps a second the sessions faster than real time (machines only) may take: in
    /// all, and those of one address. Past it each is slowed in proportion; a session with a
    /// person in it is never slowed, and never shares a tick loop with them.
    pub machine_steps_per_second: u64,
    pub machine_steps_per_second_per_address: u64,
    /// The scheduling priority (nice, 0 to 19) of the machine shard's thread and of the thread
    /// that computes those sessions' optimal payoffs: 19, the lowest, so that they take only
    /// what every other thread leaves; 0 leaves them at the normal priority.
    pub machine_nice: i32,
    /// A stored recording holds at most this many player-frames (frames x players): a longer
    /// game is stored at a coarser step.
    pub max_recording_points: usize,
    /// Bytes the live sessions may hold ([`memory::session_bytes`], counted at admission): in
    /// all, and those of one address.
    pub memory: memory::MemoryBudget,
    /// A session with no connection that is not running is removed after this long.
    pub idle_timeout: Duration,
    /// Real time per tick at speed 1 (the scenario's dt; 10 ms for the paper).
    pub tick: Duration,
    /// The fastest a machine-only session may run.
    pub max_speed: f64,
    /// How long a human slot's last token reclaims it after its connection closed.
    pub reclaim: Duration,
    /// Steps per episode and players a session's scenario may have.
    pub budget: ScenarioBudget,
    /// Rematches of one session a second, and the burst allowed (more are refused with 429).
    pub rematch_rate: f64,
    pub rematch_burst: f64,
    /// Games a session without a human slot stores a minute, at most (the others are played
    /// and reported, not stored).
    pub machine_games_per_minute: usize,
    /// Optimal payoffs computed at once, at most (each is one episode on the blocking pool).
    pub optimal_workers: usize,
    /// Finished games and saved policies waiting for the storage writer, at most.
    pub store_queue: usize,
    /// A delay before every write of the storage writer, for tests; `None` in service.
    pub store_delay: Option<Duration>,
    /// Tick loops, each ticking its share of the sessions from one timer (default: one per
    /// core).
    pub shards: usize,
    /// How often a live session is checkpointed to the store (when it changed), for another
    /// node (or this one, started again) to resume it from after a crash; zero: never (a
    /// drain still hands its sessions over).
    pub checkpoint_every: Duration,
    /// How long a resumed session with people in it waits for them to reconnect before it
    /// goes on without them.
    pub resume_wait: Duration,
    /// How long a drain lets the games in progress run before it hands them over.
    pub drain: Duration,
}

impl Default for SessionConfig {
    fn default() -> Self {
        Self {
            max_sessions: 2000,
            max_sessions_per_address: 64,
            machine_steps_per_second: 400_000,
            machine_steps_per_second_per_address: 200_000,
            machine_nice: 19,
            max_recording_points: 60_000,
            // A quarter of the machine's memory in all, 256 MiB (about 180 of the paper's
            // learning sessions) an address.
            memory: memory::MemoryBudget {
                total: crate::host::memory_bytes() / 4,
                per_address: 256 << 20,
            },
            idle_timeout: Duration::from_secs(300),
            tick: Duration::from_millis(10),
            max_speed: 100.0,
            reclaim: Duration::from_secs(60),
            budget: ScenarioBudget::default(),
            rematch_rate: 1.0,
            rematch_burst: 5.0,
            machine_games_per_minute: 6,
            optimal_workers: 2,
            store_queue: 4096,
            store_delay: None,
            shards: std::thread::available_parallelism().map_or(1, |n| n.get()),
            checkpoint_every: Duration::from_secs(1),
            resume_wait: Duration::from_secs(10),
            drain: Duration::from_secs(20),
        }
    }
}

/// Why a session could not be created or a request to it failed.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// The slot list does not fit the scenario.
    #[error("{0}")]
    InvalidSlots(String),
    /// The scenario asks for more than this server allows.
    #[error("the scenario is not valid: {0}")]
    Scenario(#[from] crate::game::InvalidScenario),
    /// A rematch was asked before the game ended.
    #[error("the game has not ended")]
    NotEnded,
    /// Rematches come faster than the session's budget; retry after the duration.
    #[error("at most {rate} rematches a second (bursts of {burst}) per session")]
    RematchRate {
        rate: f64,
        burst: f64,
        retry: Duration,
    },
    /// The controllers do not fit the scenario's slots.
    #[error(transparent)]
    Slots(#[from] crate::slots::SlotsError),
    /// The server already hosts its maximum number of sessions.
    #[error("the server already hosts {0} sessions; try again later")]
    Full(usize),
    /// The address already holds as many sessions as one address may.
    #[error(
        "{address} already holds {max} live sessions, the most one address may; delete one (DELETE /api/sessions/ID with its owner token) or wait for one to end"
    )]
    FullForAddress {
        address: std::net::IpAddr,
        max: usize,
    },
    /// The session would hold more memory than its address's share leaves.
    #[error(
        "this session needs {} of memory; {address} already holds {} of its {} share; delete a session (DELETE /api/sessions/ID with its owner token), or ask for smaller rule bases",
        memory::mib(*.cost), memory::mib(*.used), memory::mib(*.limit)
    )]
    MemoryPerAddress {
        address: std::net::IpAddr,
        cost: u64,
        used: u64,
        limit: u64,
    },
    /// The node's sessions hold as much memory as they may.
    #[error(
        "this session needs {} of memory; the live sessions hold {} of the server's {}; try again later",
        memory::mib(*.cost), memory::mib(*.used), memory::mib(*.limit)
    )]
    MemoryFull { cost: u64, used: u64, limit: u64 },
    /// The session ended (or is ending).
    #[error("the session is gone")]
    Gone,
    /// The slot is not a FACL slot.
    #[error("slot {0} is not a facl slot")]
    NotFacl(usize),
    #[error("no slot {0}")]
    NoSlot(usize),
    /// Storage failed.
    #[error(transparent)]
    Storage(#[from] crate::storage::StorageError),
    /// The storage writer's queue is full.
    #[error("the server is storing {0} things already; try again shortly")]
    StoreBusy(usize),
    /// The node is draining (stopping): it takes no new session.
    #[error(
        "this server is stopping and takes no new session; try again (another node, or this one once it is back)"
    )]
    Draining,
}

/// A slot as created.
#[derive(Debug, Clone)]
pub struct SlotMeta {
    pub role: Role,
    pub controller: ProtoController,
    /// Rules of its FACL controller's rule base (none for the others): what saving its policy
    /// stores.
    pub rules: Option<usize>,
    /// The ladder level of the policy it plays, for a default guard.
    pub level: Option<String>,
}

impl SlotMeta {
    fn label(&self) -> proto::api::ControllerLabel {
        self.controller.label()
    }

    fn policy(&self) -> Option<String> {
        self.controller.policy().map(str::to_owned)
    }
}

/// The per-tick payload: the state serialized once per way a connection wants it. The plain
/// JSON is written when first asked for (by a protocol 1 connection, or one that joins); the
/// others only while some connection wants them.
#[derive(Debug)]
pub struct TickFrame {
    /// What the plain JSON is written from.
    state: encode::Plain,
    plain: std::sync::OnceLock<Utf8Bytes>,
    pub overlay: Option<Utf8Bytes>,
    /// Protocol 2's binary frame (`proto::frame`), without and with the overlay.
    pub binary: Option<Bytes>,
    pub binary_overlay: Option<Bytes>,
}

impl TickFrame {
    /// The state as protocol 1's JSON, written once.
    pub fn plain(&self) -> Utf8Bytes {
        self.plain
            .get_or_init(|| encode::state_json(&self.state))
            .clone()
    }

    /// A frame whose plain JSON is `plain` (for tests of the connections).
    #[cfg(test)]
    pub fn from_plain(plain: Utf8Bytes) -> Self {
        Self {
            state: encode::Plain::empty(),
            plain: plain.into(),
            overlay: None,
            binary: None,
            binary_overlay: None,
        }
    }
}

/// How one connection wants its states: JSON text or binary frames (protocol 2), with or without
/// the Apollonius overlay.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct View {
    pub binary: bool,
    pub overlay: bool,
}

impl View {
    /// Every view, by [`View::bits`].
    const COUNT: usize = 4;

    pub fn bits(self) -> u8 {
        u8::from(self.binary) << 1 | u8::from(self.overlay)
    }

    pub fn from_bits(b: u8) -> Self {
        Self {
            binary: b & 2 != 0,
            overlay: b & 1 != 0,
        }
    }
}

/// What a connection receives: each tick's state, and the rarer lifecycle events, in the order
/// the actor published them.
#[derive(Debug, Clone)]
pub enum Frame {
    State(Arc<TickFrame>),
    Event(Utf8Bytes),
}

/// A connection's end of its session: the actor hands it every frame, on the shard's thread,
/// and it must never block there (write at once, or queue for the connection's own task). The
/// HTTP layer implements it (`http::ws::writer::SocketOutlet`).
pub trait Outlet: Send + Sync {
    fn deliver(&self, frame: &Frame);
}

/// An outlet attached to its session; detached when dropped.
pub struct Attached {
    session: Arc<SessionHandle>,
    id: u64,
}

impl Drop for Attached {
    fn drop(&mut self) {
        self.session.outlets().retain(|(id, _)| *id != self.id);
    }
}

/// What the actor reports about itself for listings.
#[derive(Debug, Clone, Copy)]
struct Live {
    status: SessionStatus,
    tick: u64,
    time: f64,
    games: usize,
}

/// Requests to a session's actor.
enum Command {
    Rematch(oneshot::Sender<Result<(), SessionError>>),
    SavePolicy(usize, oneshot::Sender<Result<PolicyInfo, SessionError>>),
    /// Its whole snapshot, after which it plays no more (its node hands it over).
    HandOff(oneshot::Sender<checkpoint::Taken>),
}

/// A claim on a human slot; releases the slot when dropped.
pub struct SlotClaim {
    session: Arc<SessionHandle>,
    slot: usize,
}

impl SlotClaim {
    pub fn slot(&self) -> usize {
        self.slot
    }
}

impl Drop for SlotClaim {
    fn drop(&mut self) {
        self.session.keys().release(self.slot, Instant::now());
    }
}

/// Counts a connection while alive.
pub struct ConnectionGuard {
    session: Arc<SessionHandle>,
    spectator: bool,
}

impl Drop for ConnectionGuard {
    fn drop(&mut self) {
        self.session.connections.fetch_sub(1, Ordering::SeqCst);
        if self.spectator {
            self.session.spectators.fetch_sub(1, Ordering::SeqCst);
        }
    }
}

/// The shared face of a live session.
pub struct SessionHandle {
    pub id: String,
    /// The node that owns it, and the absolute WebSocket URL on that node.
    pub node: String,
    pub ws_url: String,
    pub scenario: Scenario,
    pub slots: Vec<SlotMeta>,
    pub speed: f64,
    /// Where its games start, and the seed of the drawn starts (for `scenario`, none).
    pub start: proto::Start,
    pub start_seed: Option<u64>,
    pub created_ms: i64,
    /// The hash of its owner token (`crate::owner`), and the address that created it.
    pub owner: String,
    pub address: std::net::IpAddr,
    /// The bytes it holds at most ([`memory::session_bytes`]), counted against its address's
    /// share and the node's total while it lives.
    pub memory: u64,
    /// The actor's CPU per tick in microseconds (a moving average, f64 bits), and the share of
    /// its speed it may run at now (f64 bits; below 1 while the machine budget slows it).
    cpu_us: AtomicU64,
    pace: AtomicU64,
    keys: Mutex<SlotKeys>,
    inputs: Vec<AtomicU64>,
    /// How many connections want each [`View`] (by its bits; the default view is not counted).
    views: [AtomicUsize; View::COUNT],
    connections: AtomicUsize,
    spectators: AtomicUsize,
    /// What the actor last published, in one place: read together, never torn.
    snapshot: Mutex<Snapshot>,
    cmd: mpsc::Sender<Command>,
    /// The connections' outlets, each handed every state and event. One that cannot keep up
    /// keeps the newest state only, and is resynchronised with [`SessionHandle::resync`] when
    /// it had to drop events.
    outlets: Mutex<Vec<(u64, Arc<dyn Outlet>)>>,
    next_outlet: AtomicU64,
    /// Cancelled when the session ends; connections close when it fires.
    pub closed: CancellationToken,
    /// Set when the session is removed, before `closed` is cancelled: what its shard checks at
    /// every tick (an atomic load; a token's check takes a lock).
    pub(crate) removed: std::sync::atomic::AtomicBool,
    /// The epoch of its checkpoints: this node's hold on it (0 for a session created here, the
    /// adoption's for one resumed here). A write under an older epoch is fenced.
    pub epoch: i64,
    /// The store missed some of its checkpointed frames: the next checkpoint sends them all.
    resend: std::sync::atomic::AtomicBool,
    /// Another node adopted it: it ends here without dropping its checkpoint.
    fenced: std::sync::atomic::AtomicBool,
    /// Where it went on, once handed off: its connections are told `moved` and closed (1012).
    moved: std::sync::OnceLock<String>,
    /// For a resumed session: its `resumed` message, sent after the welcome while the game it
    /// was resumed in lasts (the number of games then).
    resumed: Option<(usize, Utf8Bytes)>,
}

/// What a session's actor last published.
#[derive(Debug, Clone)]
struct Snapshot {
    live: Live,
    /// The latest state, for a connection that just joined.
    state: Option<Arc<TickFrame>>,
    /// The last `status` message, for resynchronising a subscriber that lagged.
    status: Option<Utf8Bytes>,
    /// The `ended` message of the last game while the session is ended, for late joiners.
    ended: Option<Utf8Bytes>,
    /// The current game's start, one pose per player.
    starts: Vec<proto::Pose>,
    /// The `ended` message as a value, for a snapshot.
    ended_msg: Option<EndedMessage>,
}

impl SessionHandle {
    /// Whether it runs faster than real time with machines only: such a session ticks on the
    /// machine shard, under the machine budget, and its optimal payoffs on their own lane.
    pub fn is_fast_machine(&self) -> bool {
        self.speed > 1.0
            && self
                .slots
                .iter()
                .all(|s| !matches!(s.controller, ProtoController::Human))
    }

    /// Where it went on, once handed off.
    pub fn moved_to(&self) -> Option<&str> {
        self.moved.get().map(String::as_str)
    }

    /// Its `resumed` message, while the game it was resumed in lasts.
    pub fn resumed(&self) -> Option<Utf8Bytes> {
        let (games, msg) = self.resumed.as_ref()?;
        (self.snapshot().live.games == *games).then(|| msg.clone())
    }

    fn snapshot(&self) -> std::sync::MutexGuard<'_, Snapshot> {
        self.snapshot.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn keys(&self) -> std::sync::MutexGuard<'_, SlotKeys> {
        self.keys.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Takes control of the human slot `token` opens. Returns the claim (which releases the
    /// slot when dropped) and the token that replaces the one presented.
    pub fn claim(self: &Arc<Self>, token: &str) -> Result<(SlotClaim, String), ClaimError> {
        let (slot, next) = self.keys().claim(token, Instant::now())?;
        Ok((
            SlotClaim {
                session: self.clone(),
                slot,
            },
            next,
        ))
    }

    /// Whether `token` is a player's: the current token of one of its human slots.
    pub fn is_player_token(&self, token: &str) -> bool {
        self.keys().is_current(token)
    }

    /// Counts a new connection (player or spectator) until the guard drops.
    pub fn connect(self: &Arc<Self>, spectator: bool) -> ConnectionGuard {
        self.connections.fetch_add(1, Ordering::SeqCst);
        if spectator {
            self.spectators.fetch_add(1, Ordering::SeqCst);
        }
        ConnectionGuard {
            session: self.clone(),
            spectator,
        }
    }

    /// Sets the desired heading of a human slot (the claim proves the caller controls it).
    pub fn set_input(&self, claim: &SlotClaim, heading: f64) {
        self.inputs[claim.slot].store(heading.to_bits(), Ordering::Relaxed);
    }

    /// A connection that wanted its states as `from` wants them as `to` from the next tick on
    /// (a connection starts and ends with the default view).
    pub fn change_view(&self, from: View, to: View) {
        if from == to {
            return;
        }
        if from != View::default() {
            self.views[from.bits() as usize].fetch_sub(1, Ordering::SeqCst);
        }
        if to != View::default() {
            self.views[to.bits() as usize].fetch_add(1, Ordering::SeqCst);
        }
    }

    /// Whether some connection wants its states as `v`.
    fn wanted(&self, v: View) -> bool {
        self.views[v.bits() as usize].load(Ordering::Relaxed) > 0
    }

    fn outlets(&self) -> std::sync::MutexGuard<'_, Vec<(u64, Arc<dyn Outlet>)>> {
        self.outlets.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// From now on `outlet` is handed every frame the actor publishes, until the returned
    /// handle drops.
    pub fn attach(self: &Arc<Self>, outlet: Arc<dyn Outlet>) -> Attached {
        let id = self.next_outlet.fetch_add(1, Ordering::Relaxed);
        self.outlets().push((id, outlet));
        Attached {
            session: self.clone(),
            id,
        }
    }

    /// Hands `frame` to every connection (on the shard's thread: outlets never block).
    fn deliver(&self, frame: Frame) {
        for (_, o) in self.outlets().iter() {
            o.deliver(&frame);
        }
    }

    /// The events a subscriber that skipped messages may have missed: the current status and,
    /// while ended, the `ended` message (in the order to send them, last first).
    pub fn resync(&self) -> Vec<Utf8Bytes> {
        let s = self.snapshot();
        s.ended
            .clone()
            .into_iter()
            .chain(s.status.clone())
            .collect()
    }

    /// The latest state, for a connection that just joined.
    pub fn last_state(&self) -> Option<Arc<TickFrame>> {
        self.snapshot().state.clone()
    }

    /// The last game's `ended` message, while the session is ended.
    pub fn last_ended(&self) -> Option<Utf8Bytes> {
        self.snapshot().ended.clone()
    }

    pub fn status(&self) -> SessionStatus {
        self.snapshot().live.status
    }

    pub fn slot_infos(&self) -> Vec<SlotInfo> {
        let keys = self.keys();
        self.slots
            .iter()
            .enumerate()
            .map(|(i, s)| SlotInfo {
                slot: i,
                role: s.role,
                controller: s.label(),
                policy: s.policy(),
                level: s.level.clone(),
                connected: keys.held(i),
            })
            .collect()
    }

    /// The current game's start, one pose per player.
    pub fn starts(&self) -> Vec<proto::Pose> {
        self.snapshot().starts.clone()
    }

    pub fn info(&self) -> SessionInfo {
        let (live, starts) = {
            let s = self.snapshot();
            (s.live, s.starts.clone())
        };
        SessionInfo {
            id: self.id.clone(),
            scenario: self.scenario.name().to_owned(),
            status: live.status,
            tick: live.tick,
            time: live.time,
            speed: self.speed,
            slots: self.slot_infos(),
            spectators: self.spectators.load(Ordering::SeqCst),
            games: live.games,
            created_ms: self.created_ms,
            node: self.node.clone(),
            ws_url: self.ws_url.clone(),
            cpu_us_per_tick: f64::from_bits(self.cpu_us.load(Ordering::Relaxed)),
            pace: self.speed * f64::from_bits(self.pace.load(Ordering::Relaxed)),
            start: self.start,
            start_seed: self.start_seed,
            starts,
        }
    }

    /// Asks for a rematch; fails unless the game has ended.
    pub async fn rematch(&self) -> Result<(), SessionError> {
        let (tx, rx) = oneshot::channel();
        self.cmd
            .send(Command::Rematch(tx))
            .await
            .map_err(|_| SessionError::Gone)?;
        rx.await.map_err(|_| SessionError::Gone)?
    }

    /// Stores the current policy of a FACL slot as a new policy.
    pub async fn save_policy(&self, slot: usize) -> Result<PolicyInfo, SessionError> {
        let (tx, rx) = oneshot::channel();
        self.cmd
            .send(Command::SavePolicy(slot, tx))
            .await
            .map_err(|_| SessionError::Gone)?;
        rx.await.map_err(|_| SessionError::Gone)?
    }
}
