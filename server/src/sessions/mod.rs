//! Live game sessions: one actor task per session ticks its [`Match`] at 100 Hz and publishes
//! each tick's state, serialized once, to every subscriber.
//!
//! A [`SessionHandle`] is what the HTTP layer holds: the session's fixed facts (scenario, slots),
//! the slots' keys ([`keys`]: who controls which slot), the latest human inputs (one atomic per
//! slot, read at each tick), and the channels to the actor. The actor owns the game; nothing
//! else touches it.

mod keys;
mod lifecycle;
mod optimal;

use proto::ErrorCode;
use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, RwLock};
use std::time::{Duration, Instant};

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
use tokio::sync::{broadcast, mpsc, oneshot};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

use crate::apollonius::{Boundary, Planner, apollonius_circle};
use crate::budget::{ScenarioBudget, SlidingCount, TokenBucket};
use crate::facl::Rates;
use crate::game::{Game, Scenario};
use crate::ids::{new_id, now_ms, random_seed};
use crate::policies::{Controller, Match};
use crate::storage::{Storage, StorageError};

pub use keys::ClaimError;
use keys::SlotKeys;

/// Limits and timings of live sessions.
#[derive(Debug, Clone)]
pub struct SessionConfig {
    /// At most this many live sessions.
    pub max_sessions: usize,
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
}

impl Default for SessionConfig {
    fn default() -> Self {
        Self {
            max_sessions: 2000,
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
}

/// A slot as created.
#[derive(Debug, Clone)]
pub struct SlotMeta {
    pub role: Role,
    pub controller: ProtoController,
}

impl SlotMeta {
    fn label(&self) -> &'static str {
        self.controller.label()
    }

    fn policy(&self) -> Option<String> {
        self.controller.policy().map(str::to_owned)
    }
}

/// The per-tick payload: the state serialized once, with and without the overlay.
#[derive(Debug)]
pub struct TickFrame {
    pub plain: Utf8Bytes,
    pub overlay: Option<Utf8Bytes>,
}

/// What a subscriber receives: each tick's state, and the rarer lifecycle events, in one channel
/// so a connection waits on one receiver.
#[derive(Debug, Clone)]
pub enum Frame {
    State(Arc<TickFrame>),
    Event(Utf8Bytes),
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
    /// A human slot's controller connected or left: re-check whether to start.
    SlotsChanged,
    Rematch(oneshot::Sender<Result<(), SessionError>>),
    SavePolicy(usize, oneshot::Sender<Result<PolicyInfo, SessionError>>),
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
        let _ = self.session.cmd.try_send(Command::SlotsChanged);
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
    pub scenario: Scenario,
    pub slots: Vec<SlotMeta>,
    pub speed: f64,
    pub created_ms: i64,
    keys: Mutex<SlotKeys>,
    inputs: Vec<AtomicU64>,
    overlay_wanted: AtomicUsize,
    connections: AtomicUsize,
    spectators: AtomicUsize,
    live: Mutex<Live>,
    last_state: Mutex<Option<Arc<TickFrame>>>,
    /// The `ended` message of the last game while the session is ended, for late joiners.
    last_ended: Mutex<Option<Utf8Bytes>>,
    cmd: mpsc::Sender<Command>,
    /// Per-tick states and events. A subscriber that falls more than its capacity behind skips
    /// to the newest and is resynchronised with [`SessionHandle::resync`].
    feed: broadcast::Sender<Frame>,
    /// The last `status` message, for resynchronising a subscriber that lagged.
    last_status: Mutex<Option<Utf8Bytes>>,
    /// Cancelled when the session ends; connections close when it fires.
    pub closed: CancellationToken,
}

impl SessionHandle {
    fn keys(&self) -> std::sync::MutexGuard<'_, SlotKeys> {
        self.keys.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Takes control of the human slot `token` opens. Returns the claim (which releases the
    /// slot when dropped) and the token that replaces the one presented.
    pub fn claim(self: &Arc<Self>, token: &str) -> Result<(SlotClaim, String), ClaimError> {
        let (slot, next) = self.keys().claim(token, Instant::now())?;
        let _ = self.cmd.try_send(Command::SlotsChanged);
        Ok((
            SlotClaim {
                session: self.clone(),
                slot,
            },
            next,
        ))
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

    /// One more (or one fewer) connection wants the overlay.
    pub fn want_overlay(&self, on: bool) {
        if on {
            self.overlay_wanted.fetch_add(1, Ordering::SeqCst);
        } else {
            self.overlay_wanted.fetch_sub(1, Ordering::SeqCst);
        }
    }

    pub fn subscribe(&self) -> broadcast::Receiver<Frame> {
        self.feed.subscribe()
    }

    /// The events a subscriber that skipped messages may have missed: the current status and,
    /// while ended, the `ended` message (in the order to send them, last first).
    pub fn resync(&self) -> Vec<Utf8Bytes> {
        let status = self
            .last_status
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone();
        self.last_ended().into_iter().chain(status).collect()
    }

    /// The latest state, for a connection that just joined.
    pub fn last_state(&self) -> Option<Arc<TickFrame>> {
        self.last_state
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    /// The last game's `ended` message, while the session is ended.
    pub fn last_ended(&self) -> Option<Utf8Bytes> {
        self.last_ended
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    pub fn status(&self) -> SessionStatus {
        self.live.lock().unwrap_or_else(|e| e.into_inner()).status
    }

    pub fn slot_infos(&self) -> Vec<SlotInfo> {
        let keys = self.keys();
        self.slots
            .iter()
            .enumerate()
            .map(|(i, s)| SlotInfo {
                slot: i,
                role: s.role,
                controller: s.label().to_owned(),
                policy: s.policy(),
                connected: keys.held(i),
            })
            .collect()
    }

    pub fn info(&self) -> SessionInfo {
        let live = *self.live.lock().unwrap_or_else(|e| e.into_inner());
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

/// A session to create: validated scenario, one controller per slot, the policies they load.
pub struct NewSession {
    pub scenario: Scenario,
    pub slots: Vec<ProtoController>,
    pub speed: f64,
    pub countdown: Option<f64>,
}

/// `(slot, token)` for each human slot.
pub type Tokens = Vec<(usize, String)>;

/// All live sessions.
pub struct Sessions {
    map: RwLock<HashMap<String, Arc<SessionHandle>>>,
    storage: Arc<Storage>,
    writer: Arc<crate::storage::StoreWriter>,
    optimal: Arc<optimal::OptimalPayoffs>,
    cfg: SessionConfig,
    shutdown: CancellationToken,
    tracker: TaskTracker,
}

impl Sessions {
    pub fn new(
        storage: Arc<Storage>,
        writer: Arc<crate::storage::StoreWriter>,
        cfg: SessionConfig,
        shutdown: CancellationToken,
        tracker: TaskTracker,
    ) -> Arc<Self> {
        Arc::new(Self {
            map: RwLock::new(HashMap::new()),
            storage,
            writer,
            optimal: optimal::OptimalPayoffs::new(cfg.optimal_workers),
            cfg,
            shutdown,
            tracker,
        })
    }

    pub fn config(&self) -> &SessionConfig {
        &self.cfg
    }

    /// The storage writer of the sessions.
    pub fn writer(&self) -> &crate::storage::StoreWriter {
        &self.writer
    }

    pub fn get(&self, id: &str) -> Option<Arc<SessionHandle>> {
        self.map
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .get(id)
            .cloned()
    }

    pub fn list(&self) -> Vec<SessionInfo> {
        let mut v: Vec<SessionInfo> = self
            .map
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .values()
            .map(|s| s.info())
            .collect();
        v.sort_by(|a, b| b.created_ms.cmp(&a.created_ms).then(a.id.cmp(&b.id)));
        v
    }

    pub fn len(&self) -> usize {
        self.map.read().unwrap_or_else(|e| e.into_inner()).len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Ends a session and closes its connections.
    pub fn remove(&self, id: &str) -> bool {
        let s = self
            .map
            .write()
            .unwrap_or_else(|e| e.into_inner())
            .remove(id);
        if let Some(s) = &s {
            s.closed.cancel();
        }
        s.is_some()
    }

    /// Creates a session and starts its actor. Returns the handle and one token per human slot.
    /// Policies are read from storage: call from a blocking context or accept a short block.
    pub fn create(
        self: &Arc<Self>,
        new: NewSession,
    ) -> Result<(Arc<SessionHandle>, Tokens), SessionError> {
        self.cfg.budget.check(&new.scenario)?;
        let n = new.scenario.players().len();
        let humans = new
            .slots
            .iter()
            .filter(|s| matches!(s, ProtoController::Human))
            .count();
        if !new.speed.is_finite() || new.speed <= 0.0 || new.speed > self.cfg.max_speed {
            return Err(SessionError::InvalidSlots(format!(
                "speed must be in (0, {}], got {}",
                self.cfg.max_speed, new.speed
            )));
        }
        if humans > 0 && new.speed != 1.0 {
            return Err(SessionError::InvalidSlots(
                "a session with a human slot runs at speed 1".into(),
            ));
        }
        let countdown = new.countdown.unwrap_or(if humans > 0 { 3.0 } else { 0.0 });
        if !countdown.is_finite() || !(0.0..=30.0).contains(&countdown) {
            return Err(SessionError::InvalidSlots(format!(
                "countdown must be 0 to 30 seconds, got {countdown}"
            )));
        }
        let controllers: Vec<Controller> =
            crate::slots::setups(&self.storage, &new.scenario, &new.slots, true)?
                .iter()
                .enumerate()
                .map(|(slot, s)| s.controller(&new.scenario, slot))
                .collect();
        debug_assert_eq!(controllers.len(), n);
        let mut map = self.map.write().unwrap_or_else(|e| e.into_inner());
        if map.len() >= self.cfg.max_sessions {
            return Err(SessionError::Full(self.cfg.max_sessions));
        }
        let id = new_id("s");
        let human: Vec<bool> = new
            .slots
            .iter()
            .map(|s| matches!(s, ProtoController::Human))
            .collect();
        let (keys, tokens) = SlotKeys::new(&human, self.cfg.reclaim);
        let (cmd, cmd_rx) = mpsc::channel(64);
        let (feed, _) = broadcast::channel(16);
        let dt = new.scenario.spec().dt;
        let life = lifecycle::Lifecycle::new(
            humans > 0,
            (countdown / dt).round() as u64,
            (1.0 / dt).round().max(1.0) as u64,
            self.cfg.idle_timeout,
            Instant::now(),
        );
        let status = life.status();
        let handle = Arc::new(SessionHandle {
            id: id.clone(),
            slots: new
                .scenario
                .players()
                .iter()
                .zip(&new.slots)
                .map(|(p, c)| SlotMeta {
                    role: p.role,
                    controller: c.clone(),
                })
                .collect(),
            inputs: new
                .scenario
                .players()
                .iter()
                .map(|p| AtomicU64::new(p.start.heading.to_bits()))
                .collect(),
            scenario: new.scenario.clone(),
            speed: new.speed,
            created_ms: now_ms(),
            keys: Mutex::new(keys),
            overlay_wanted: AtomicUsize::new(0),
            connections: AtomicUsize::new(0),
            spectators: AtomicUsize::new(0),
            live: Mutex::new(Live {
                status,
                tick: 0,
                time: 0.0,
                games: 0,
            }),
            last_state: Mutex::new(None),
            last_ended: Mutex::new(None),
            cmd,
            feed,
            last_status: Mutex::new(None),
            closed: self.shutdown.child_token(),
        });
        map.insert(id, handle.clone());
        drop(map);
        let game = Game::new(new.scenario.clone());
        // The optimal payoff is computed off this path; `ended` waits for it if need be.
        let optimal_rx = self
            .optimal
            .compute(&new.scenario, handle.closed.clone(), &self.tracker);
        let now = Instant::now();
        let actor = Actor {
            handle: handle.clone(),
            sessions: Arc::downgrade(self),
            m: Match::new(game, controllers),
            rng: ChaCha8Rng::seed_from_u64(random_seed()),
            life,
            optimal: None,
            optimal_rx: Some(optimal_rx),
            ending: None,
            writer: self.writer.clone(),
            store_budget: (humans == 0).then(|| {
                SlidingCount::new(self.cfg.machine_games_per_minute, Duration::from_secs(60))
            }),
            rematches: TokenBucket::new(self.cfg.rematch_rate, self.cfg.rematch_burst, now),
            rematch_limits: (self.cfg.rematch_rate, self.cfg.rematch_burst),
            games: 0,
            trajectory: Vec::new(),
            planner: Planner::new(),
            carry: 0.0,
        };
        self.tracker.spawn(actor.run(cmd_rx, self.cfg.tick));
        Ok((handle, tokens))
    }
}

/// A game that is over, on its way to storage and to its `ended` message.
struct Ending {
    summary: crate::policies::EpisodeSummary,
    finished_ms: i64,
    trajectory: Vec<[f32; 4]>,
    /// Handed to the storage writer: the game's info and the writer's answer.
    commit: Option<(GameInfo, oneshot::Receiver<Result<(), StorageError>>)>,
}

struct Actor {
    handle: Arc<SessionHandle>,
    sessions: std::sync::Weak<Sessions>,
    m: Match,
    rng: ChaCha8Rng,
    /// Waiting, countdown, running, ended: the pure rules of [`lifecycle`].
    life: lifecycle::Lifecycle,
    /// The payoff of optimal play from the test starts, once computed.
    optimal: Option<f64>,
    optimal_rx: Option<oneshot::Receiver<f64>>,
    /// The game that ended and whose `ended` message is not out yet.
    ending: Option<Ending>,
    writer: Arc<crate::storage::StoreWriter>,
    /// Games stored in the last minute, for sessions without a human slot.
    store_budget: Option<SlidingCount>,
    rematches: TokenBucket,
    rematch_limits: (f64, f64),
    games: usize,
    /// The game so far: `[x, y, heading, active]` per slot and frame, flat and in f32 (enough for
    /// a replay; a 60 s game of three players is 290 KB).
    trajectory: Vec<[f32; 4]>,
    planner: Planner,
    /// Fractional steps owed at speeds that are not whole numbers.
    carry: f64,
}

fn json(msg: &ServerMessage) -> Utf8Bytes {
    // Every ServerMessage is plain data with finite numbers replaced below; serialization cannot
    // fail for these types.
    Utf8Bytes::from(serde_json::to_string(msg).unwrap_or_else(|_| {
        String::from("{\"type\":\"error\",\"code\":\"internal\",\"message\":\"serialization\"}")
    }))
}

impl Actor {
    async fn run(mut self, mut cmd_rx: mpsc::Receiver<Command>, tick: Duration) {
        // Burst: a tick that comes late is made up at once, so game time keeps pace with real
        // time; after a stall of more than a second the session resumes instead of racing.
        let mut interval = tokio::time::interval(tick);
        interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
        self.record_frame();
        self.publish_state();
        let closed = self.handle.closed.clone();
        let mut closed = std::pin::pin!(closed.cancelled_owned());
        loop {
            tokio::select! {
                _ = &mut closed => break,
                cmd = cmd_rx.recv() => match cmd {
                    Some(c) => self.command(c).await,
                    None => break,
                },
                v = async { self.optimal_rx.as_mut().expect("guarded").await }, if self.optimal_rx.is_some() => {
                    self.optimal = v.ok();
                    self.optimal_rx = None;
                    self.advance_end();
                }
                r = async {
                    (&mut self.ending.as_mut().and_then(|e| e.commit.as_mut()).expect("guarded").1).await
                }, if self.ending.as_ref().is_some_and(|e| e.commit.is_some()) => {
                    self.committed(r);
                }
                due = interval.tick() => {
                    let late = due.elapsed();
                    if late > tick * 100 {
                        interval.reset();
                    }
                    if !self.tick() {
                        break;
                    }
                    // Making up missed ticks: let the subscribers' writers run between them, or
                    // a burst would outrun the feed's capacity and they would skip states.
                    if late > tick {
                        tokio::task::yield_now().await;
                    }
                }
            }
        }
        if let Some(s) = self.sessions.upgrade() {
            s.remove(&self.handle.id);
        }
        self.handle.closed.cancel();
    }

    fn humans_ready(&self) -> bool {
        self.handle.keys().all_held()
    }

    /// Publishes `status` (the lifecycle's, or `ended` once the game's end is out).
    fn set_status(&mut self, status: SessionStatus) {
        self.update_live(status);
        let countdown = (status == SessionStatus::Countdown).then(|| self.life.countdown_secs());
        let msg = json(&ServerMessage::Status(StatusMessage { status, countdown }));
        *self
            .handle
            .last_status
            .lock()
            .unwrap_or_else(|e| e.into_inner()) = Some(msg.clone());
        let _ = self.handle.feed.send(Frame::Event(msg));
    }

    fn update_live(&self, status: SessionStatus) {
        let g = self.m.game();
        *self.handle.live.lock().unwrap_or_else(|e| e.into_inner()) = Live {
            status,
            tick: g.steps(),
            time: g.time(),
            games: self.games,
        };
    }

    async fn command(&mut self, c: Command) {
        match c {
            Command::SlotsChanged => {}
            Command::Rematch(reply) => {
                // A game whose `ended` is not out yet has not ended for its players.
                if self.life.status() != SessionStatus::Ended || self.ending.is_some() {
                    let _ = reply.send(Err(SessionError::NotEnded));
                    return;
                }
                if let Err(retry) = self.rematches.take(Instant::now()) {
                    let (rate, burst) = self.rematch_limits;
                    let _ = reply.send(Err(SessionError::RematchRate { rate, burst, retry }));
                    return;
                }
                self.m.reset_to_test_starts();
                for (slot, p) in self.m.game().scenario().players().iter().enumerate() {
                    self.handle.inputs[slot].store(p.start.heading.to_bits(), Ordering::Relaxed);
                }
                self.trajectory.clear();
                *self
                    .handle
                    .last_ended
                    .lock()
                    .unwrap_or_else(|e| e.into_inner()) = None;
                self.record_frame();
                let next = self
                    .life
                    .rematch(self.humans_ready())
                    .expect("the game has ended");
                self.set_status(next);
                self.publish_state();
                let _ = reply.send(Ok(()));
            }
            Command::SavePolicy(slot, reply) => match self.save_policy(slot) {
                // The writer answers; the actor does not wait for the commit.
                Ok((info, committed)) => {
                    tokio::spawn(async move {
                        let r = match committed.await {
                            Ok(Ok(())) => Ok(info),
                            Ok(Err(e)) => Err(SessionError::Storage(e)),
                            Err(_) => Err(SessionError::Gone),
                        };
                        let _ = reply.send(r);
                    });
                }
                Err(e) => {
                    let _ = reply.send(Err(e));
                }
            },
        }
    }

    /// The slot's policy as it is now, handed to the storage writer.
    #[allow(clippy::type_complexity)]
    fn save_policy(
        &self,
        slot: usize,
    ) -> Result<(PolicyInfo, oneshot::Receiver<Result<(), StorageError>>), SessionError> {
        let Some(meta) = self.handle.slots.get(slot) else {
            return Err(SessionError::NoSlot(slot));
        };
        let Controller::Facl { agent, .. } = &self.m.controllers()[slot] else {
            return Err(SessionError::NotFacl(slot));
        };
        let body = agent.policy().to_proto(slot);
        let info = PolicyInfo {
            id: new_id("p"),
            role: meta.role,
            slot,
            scenario: self.handle.scenario.name().to_owned(),
            job: None,
            trial: None,
            payoff: None,
            source: proto::api::PolicySource::Session,
            parent: meta.policy(),
            rules: body.actor.len(),
            created_ms: now_ms(),
        };
        let committed = self
            .writer
            .policy(info.clone(), body)
            .map_err(|e| SessionError::StoreBusy(e.0))?;
        Ok((info, committed))
    }

    /// One tick; false when the session should end (idle).
    fn tick(&mut self) -> bool {
        let connected = self.handle.connections.load(Ordering::SeqCst) > 0;
        match self
            .life
            .tick(self.humans_ready(), connected, Instant::now())
        {
            lifecycle::Tick::Remove => return false,
            lifecycle::Tick::Nothing => {}
            lifecycle::Tick::Announce(status) => self.set_status(status),
            lifecycle::Tick::Run => self.run_steps(),
        }
        true
    }

    /// The steps this tick owes at the session's speed, then the state.
    fn run_steps(&mut self) {
        self.carry += self.handle.speed;
        while self.carry >= 1.0 && self.life.status() == SessionStatus::Running {
            self.carry -= 1.0;
            self.step();
            if self.m.game().is_over() {
                self.publish_state();
                self.finish();
            }
        }
        if self.life.status() == SessionStatus::Running {
            self.publish_state();
        }
    }

    fn step(&mut self) {
        for (slot, meta) in self.handle.slots.iter().enumerate() {
            if matches!(meta.controller, ProtoController::Human) {
                let heading = f64::from_bits(self.handle.inputs[slot].load(Ordering::Relaxed));
                *self.m.controller_mut(slot) = Controller::External { heading };
            }
        }
        let rates = Rates::for_epoch(self.m.game().scenario(), self.games);
        self.m.step(&rates, true, &mut self.rng);
        self.record_frame();
    }

    fn record_frame(&mut self) {
        let players = self.m.game().players();
        self.trajectory.extend(players.iter().map(|p| {
            [
                p.pos.x as f32,
                p.pos.y as f32,
                p.heading as f32,
                if p.active { 1.0 } else { 0.0 },
            ]
        }));
    }

    fn state_message(&self, overlay: Option<Overlay>) -> ServerMessage {
        let g = self.m.game();
        ServerMessage::State(StateMessage {
            tick: g.steps(),
            time: g.time(),
            status: self.life.status(),
            players: g
                .players()
                .iter()
                .enumerate()
                .map(|(slot, p)| PlayerState {
                    slot,
                    role: g.role(slot),
                    x: p.pos.x,
                    y: p.pos.y,
                    heading: p.heading,
                    active: p.active,
                })
                .collect(),
            overlay,
        })
    }

    fn publish_state(&mut self) {
        let plain = json(&self.state_message(None));
        let overlay = (self.handle.overlay_wanted.load(Ordering::Relaxed) > 0).then(|| {
            let o = self.overlay();
            json(&self.state_message(Some(o)))
        });
        let frame = Arc::new(TickFrame { plain, overlay });
        *self
            .handle
            .last_state
            .lock()
            .unwrap_or_else(|e| e.into_inner()) = Some(frame.clone());
        let _ = self.handle.feed.send(Frame::State(frame));
        self.update_live(self.life.status());
    }

    fn overlay(&mut self) -> Overlay {
        let g = self.m.game();
        self.planner.plan(g);
        let spec = g.scenario().spec();
        let mut circles = Vec::new();
        let mut optimal = Vec::new();
        for &i in g.scenario().invaders() {
            if !g.player(i).active {
                continue;
            }
            if let Some(o) = self.planner.target(i) {
                optimal.push(OverlayPoint {
                    invader: i,
                    point: [o.point.x, o.point.y],
                    payoff: o.payoff,
                });
            }
            for &gd in g.scenario().guards() {
                let lambda = spec.players[gd].speed / spec.players[i].speed;
                circles.push(
                    match apollonius_circle(g.player(gd).pos, g.player(i).pos, lambda) {
                        Boundary::Circle { centre, radius } => OverlayCircle {
                            guard: gd,
                            invader: i,
                            kind: proto::ws::OverlayShape::Circle,
                            centre: [centre.x, centre.y],
                            radius: Some(radius),
                            normal: None,
                        },
                        Boundary::Line { point, normal } => OverlayCircle {
                            guard: gd,
                            invader: i,
                            kind: proto::ws::OverlayShape::Line,
                            centre: [point.x, point.y],
                            radius: None,
                            normal: Some([normal.x, normal.y]),
                        },
                    },
                );
            }
        }
        Overlay { circles, optimal }
    }

    /// Whether this game is stored: `Err(reason)` for a machine-only session over its budget.
    fn may_store(&mut self) -> Result<(), String> {
        match &mut self.store_budget {
            Some(b) => {
                if b.admit(Instant::now()) {
                    Ok(())
                } else {
                    Err(format!(
                        "a session without a human slot stores at most {} games a minute",
                        b.max()
                    ))
                }
            }
            None => Ok(()),
        }
    }

    /// The game is over: the status `ended` and the `ended` message go out together once the
    /// optimal payoff is known and the game is stored ([`Actor::advance_end`]). Nothing here
    /// waits: the actor goes on ticking and answering meanwhile.
    fn finish(&mut self) {
        let summary = self.m.summary().expect("the game is over");
        self.games += 1;
        // Ended for the actor (nothing steps any more); announced with the `ended` message, so
        // a client that sees the status `ended` can ask for a rematch at once.
        self.life.end();
        self.ending = Some(Ending {
            summary,
            finished_ms: now_ms(),
            // The ending keeps the recording; a new one starts with the rematch.
            trajectory: std::mem::take(&mut self.trajectory),
            commit: None,
        });
        self.advance_end();
    }

    /// Moves the game's end on as far as it can go without waiting: with the optimal payoff
    /// known, hands the record to the storage writer (or says why not), and publishes `ended`
    /// once nothing is pending.
    fn advance_end(&mut self) {
        let Some(optimal) = self.optimal else { return };
        let Some(ending) = self.ending.as_mut() else {
            return;
        };
        if ending.commit.is_some() {
            return;
        }
        let info = GameInfo {
            id: new_id("g"),
            session: self.handle.id.clone(),
            scenario: self.handle.scenario.name().to_owned(),
            players: self
                .handle
                .slots
                .iter()
                .enumerate()
                .map(|(slot, s)| GamePlayer {
                    slot,
                    role: s.role,
                    controller: s.label().to_owned(),
                    policy: s.policy(),
                })
                .collect(),
            outcome: ending.summary.outcome,
            payoff: ending.summary.payoff,
            optimal_payoff: optimal,
            time: ending.summary.time,
            steps: ending.summary.steps,
            finished_ms: ending.finished_ms,
        };
        let frames = std::mem::take(&mut ending.trajectory);
        let record = GameRecord {
            info: info.clone(),
            scenario: self.handle.scenario.spec().clone(),
            trajectory: TrajectoryData {
                dt: self.handle.scenario.spec().dt,
                frames: frames
                    .chunks(self.handle.slots.len())
                    .map(<[[f32; 4]]>::to_vec)
                    .collect(),
            },
        };
        let queued = self.may_store().and_then(|()| {
            self.writer.game(record).map_err(|e| {
                crate::http::note_refusal(ErrorCode::StoreBusy, &e.to_string());
                format!("not stored: {e}")
            })
        });
        match queued {
            Ok(rx) => {
                if let Some(e) = self.ending.as_mut() {
                    e.commit = Some((info, rx));
                }
            }
            Err(reason) => self.publish_ended(&info, None, Some(reason)),
        }
    }

    /// The storage writer answered for the game of [`Actor::ending`].
    fn committed(&mut self, outcome: Result<Result<(), StorageError>, oneshot::error::RecvError>) {
        let Some((info, _)) = self.ending.as_mut().and_then(|e| e.commit.take()) else {
            return;
        };
        let stored = match outcome {
            Ok(Ok(())) => Ok(info.id.clone()),
            Ok(Err(e @ StorageError::LowSpace { .. })) => Err(e.to_string()),
            Ok(Err(e)) => {
                tracing::error!(session = %self.handle.id, error = %e, "storing a finished game failed");
                Err(format!("storing the game failed: {e}"))
            }
            Err(_) => Err("the storage writer stopped".into()),
        };
        match stored {
            Ok(id) => self.publish_ended(&info, Some(id), None),
            Err(reason) => self.publish_ended(&info, None, Some(reason)),
        }
    }

    fn publish_ended(&mut self, info: &GameInfo, game: Option<String>, not_stored: Option<String>) {
        self.ending = None;
        self.set_status(SessionStatus::Ended);
        let ended = EndedMessage {
            outcome: info.outcome,
            payoff: info.payoff,
            optimal_payoff: info.optimal_payoff,
            time: info.time,
            game,
            not_stored,
        };
        let msg = json(&ServerMessage::Ended(ended));
        *self
            .handle
            .last_ended
            .lock()
            .unwrap_or_else(|e| e.into_inner()) = Some(msg.clone());
        let _ = self.handle.feed.send(Frame::Event(msg));
    }
}
