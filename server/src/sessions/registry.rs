//! All live sessions of this node: the map from id to [`SessionHandle`], the caps, and the
//! creation of a session (its controllers checked, its actor started).

use super::*;
use crate::train::starts::Starts;
use actor::{Actor, Deps};

/// A session to create: validated scenario, one controller per slot, the policies they load.
pub struct NewSession {
    pub scenario: Scenario,
    pub slots: Vec<ProtoController>,
    pub speed: f64,
    pub countdown: Option<f64>,
    /// Where its games start, and the seed of drawn starts (none: the server picks one).
    pub start: proto::Start,
    pub start_seed: Option<u64>,
    /// The hash of the owner token the creation answers.
    pub owner: String,
    /// Who asked for it (counted against the per-address cap).
    pub address: std::net::IpAddr,
}

/// Bytes reserved at the door for a session being created, given back when dropped.
struct Reservation {
    sessions: Arc<Sessions>,
    address: std::net::IpAddr,
    cost: u64,
}

impl Drop for Reservation {
    fn drop(&mut self) {
        let mut reserved = self
            .sessions
            .reserved
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        if let Some(r) = reserved.get_mut(&self.address) {
            *r = r.saturating_sub(self.cost);
            if *r == 0 {
                reserved.remove(&self.address);
            }
        }
    }
}

/// Sessions whose policies are read and converted at once, at most.
const BUILDING: usize = 2;

/// `(slot, token)` for each human slot.
pub type Tokens = Vec<(usize, String)>;

/// All live sessions.
pub struct Sessions {
    pub(super) map: RwLock<HashMap<String, Arc<SessionHandle>>>,
    /// The bytes of the sessions being created (admitted at the door, their policies being
    /// read), by address: counted beside the live ones, so that a burst of requests cannot all
    /// pass the door before any of them is a session. Locked after `map`, never before.
    reserved: Mutex<HashMap<std::net::IpAddr, u64>>,
    /// Creations reading and converting their policies at once, at most [`BUILDING`].
    building: tokio::sync::Semaphore,
    pub(super) storage: Arc<dyn Store>,
    node: crate::node::NodeId,
    writer: Arc<crate::storage::StoreWriter>,
    pub(super) optimal: Arc<optimal::OptimalPayoffs>,
    cfg: SessionConfig,
    pub(super) shutdown: CancellationToken,
    pub(super) tracker: TaskTracker,
    shards: shard::Shards,
    pub(super) checkpoints: checkpoint::Sink,
    /// Set while the node drains: no new session, no adoption.
    pub(super) draining: std::sync::atomic::AtomicBool,
    /// Takes a session out of the map (what each actor is given to remove itself).
    remove: Arc<dyn Fn(&str) + Send + Sync>,
    /// The session lease (ms): how recent a heartbeat keeps a node alive for adoption.
    pub(super) lease_ms: AtomicU64,
    /// Held while this node's sessions are published: two publications at once would lock
    /// the same rows in different orders (and deadlock in PostgreSQL).
    pub publishing: tokio::sync::Mutex<()>,
}

impl Sessions {
    pub fn new(
        storage: Arc<dyn Store>,
        node: crate::node::NodeId,
        writer: Arc<crate::storage::StoreWriter>,
        cfg: SessionConfig,
        shutdown: CancellationToken,
        tracker: TaskTracker,
    ) -> Arc<Self> {
        Arc::new_cyclic(|me: &std::sync::Weak<Self>| {
            let me = me.clone();
            let remove: Arc<dyn Fn(&str) + Send + Sync> = Arc::new(move |id: &str| {
                if let Some(s) = me.upgrade() {
                    s.remove(id);
                }
            });
            Self::with_remove(storage, node, writer, cfg, shutdown, tracker, remove)
        })
    }

    fn with_remove(
        storage: Arc<dyn Store>,
        node: crate::node::NodeId,
        writer: Arc<crate::storage::StoreWriter>,
        cfg: SessionConfig,
        shutdown: CancellationToken,
        tracker: TaskTracker,
        remove: Arc<dyn Fn(&str) + Send + Sync>,
    ) -> Self {
        Self {
            checkpoints: checkpoint::Sink::start(
                storage.clone(),
                remove.clone(),
                shutdown.clone(),
                &tracker,
            ),
            draining: Default::default(),
            lease_ms: AtomicU64::new(5000),
            publishing: tokio::sync::Mutex::new(()),
            remove,
            map: RwLock::new(HashMap::new()),
            reserved: Mutex::new(HashMap::new()),
            building: tokio::sync::Semaphore::new(BUILDING),
            storage,
            node,
            writer,
            optimal: optimal::OptimalPayoffs::new(cfg.optimal_workers, cfg.machine_nice),
            shards: shard::Shards::start(
                cfg.shards,
                cfg.tick,
                shard::MachineBudget {
                    per_second: cfg.machine_steps_per_second,
                    per_address: cfg.machine_steps_per_second_per_address,
                    nice: cfg.machine_nice,
                },
                shutdown.clone(),
                &tracker,
            ),
            cfg,
            shutdown,
            tracker,
        }
    }

    /// What each actor is given by this node.
    pub(super) fn deps(&self) -> Deps {
        Deps {
            optimal: self.optimal.clone(),
            tracker: self.tracker.clone(),
            writer: self.writer.clone(),
            checkpoints: self.checkpoints.clone(),
            remove: self.remove.clone(),
        }
    }

    /// What checkpointing has cost so far.
    pub fn checkpoint_stats(&self) -> &CheckpointStats {
        self.checkpoints.stats()
    }

    /// Whether the node is draining (no new session, no adoption).
    pub fn is_draining(&self) -> bool {
        self.draining.load(Ordering::SeqCst)
    }

    /// This node's name and public URL.
    pub fn node(&self) -> &crate::node::NodeId {
        &self.node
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

    /// The bytes the live sessions hold ([`memory::session_bytes`]).
    pub fn memory_used(&self) -> u64 {
        let map = self.map.read().unwrap_or_else(|e| e.into_inner());
        map.values().map(|h| h.memory).sum()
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
            s.removed.store(true, Ordering::SeqCst);
            s.closed.cancel();
        }
        s.is_some()
    }

    /// Creates a session and starts its actor. Returns the handle and one token per human slot.
    /// The policies its slots name are read from the store first.
    pub async fn create(
        self: &Arc<Self>,
        new: NewSession,
    ) -> Result<(Arc<SessionHandle>, Tokens), SessionError> {
        if self.is_draining() {
            return Err(SessionError::Draining);
        }
        let (humans, countdown) = self.check(&new)?;
        // At the door, before any policy is read, the estimate is reserved; once they are
        // read, the exact count replaces it.
        let door = memory::door_bytes(&new.scenario, &new.slots, self.cfg.max_recording_points);
        let _reservation = self.reserve(new.address, door)?;
        // Reading and converting policies holds their text, their parse and their rule bases
        // for a moment: two creations at a time (as many as the cores that do the work), so
        // that a burst's transient memory is two creations' worth, not the burst's.
        let _building = self
            .building
            .acquire()
            .await
            .map_err(|_| SessionError::Gone)?;
        let (controllers, levels): (Vec<Controller>, Vec<Option<String>>) =
            crate::slots::setups_and_levels(&*self.storage, &new.scenario, &new.slots, true)
                .await?
                .into_iter()
                .enumerate()
                .map(|(slot, (s, level))| (s.into_controller(&new.scenario, slot), level))
                .unzip();
        let memory = memory::session_bytes(
            &controllers,
            new.scenario.max_steps(),
            self.cfg.max_recording_points,
        );
        let dt = new.scenario.spec().dt;
        let life = lifecycle::Lifecycle::new(
            humans > 0,
            (countdown / dt).round() as u64,
            (1.0 / dt).round().max(1.0) as u64,
            self.cfg.idle_timeout,
            Instant::now(),
        );
        let (cmd, cmd_rx) = mpsc::channel(64);
        let seed = match new.start {
            proto::Start::Scenario => None,
            _ => Some(new.start_seed.unwrap_or_else(random_seed)),
        };
        let mut starts = Starts::new(&new.scenario, new.start, seed.unwrap_or(0));
        let first = starts.draw();
        let (handle, tokens) = {
            let mut map = self.map.write().unwrap_or_else(|e| e.into_inner());
            if map.len() >= self.cfg.max_sessions {
                return Err(SessionError::Full(self.cfg.max_sessions));
            }
            let max = self.cfg.max_sessions_per_address;
            if map.values().filter(|h| h.address == new.address).count() >= max {
                return Err(SessionError::FullForAddress {
                    address: new.address,
                    max,
                });
            }
            self.memory_fits(&map, new.address, memory, door)?;
            let rules: Vec<Option<usize>> = controllers.iter().map(Controller::rules).collect();
            let (handle, tokens) = self.handle(
                &new,
                seed,
                &first,
                life.status(),
                cmd,
                (memory, &rules, &levels),
            );
            map.insert(handle.id.clone(), handle.clone());
            (handle, tokens)
        };
        let actor = self.actor(&handle, controllers, (starts, first), life, cmd_rx);
        self.shards.place(actor);
        Ok((handle, tokens))
    }

    /// Reserves `cost` bytes for a session of `address` while it is being created, if they fit;
    /// the reservation ends when the guard drops (the session then counts on its own).
    fn reserve(
        self: &Arc<Self>,
        address: std::net::IpAddr,
        cost: u64,
    ) -> Result<Reservation, SessionError> {
        let map = self.map.read().unwrap_or_else(|e| e.into_inner());
        self.memory_fits(&map, address, cost, 0)?;
        *self
            .reserved
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .entry(address)
            .or_default() += cost;
        Ok(Reservation {
            sessions: self.clone(),
            address,
            cost,
        })
    }

    /// Whether a session of `address` costing `cost` bytes fits beside the sessions of `map` and
    /// the reservations, of which `own` bytes of `address`'s are this session's own.
    fn memory_fits(
        &self,
        map: &HashMap<String, Arc<SessionHandle>>,
        address: std::net::IpAddr,
        cost: u64,
        own: u64,
    ) -> Result<(), SessionError> {
        let (mut of_address, mut total) = (0u64, 0u64);
        for h in map.values() {
            total += h.memory;
            if h.address == address {
                of_address += h.memory;
            }
        }
        {
            let reserved = self.reserved.lock().unwrap_or_else(|e| e.into_inner());
            for (a, r) in reserved.iter() {
                total += r;
                if *a == address {
                    of_address += r;
                }
            }
        }
        let (of_address, total) = (of_address.saturating_sub(own), total.saturating_sub(own));
        memory::admit(cost, of_address, total, self.cfg.memory).map_err(|over| match over {
            memory::MemoryOver::Address { used, limit } => SessionError::MemoryPerAddress {
                address,
                cost,
                used,
                limit,
            },
            memory::MemoryOver::Total { used, limit } => {
                SessionError::MemoryFull { cost, used, limit }
            }
        })
    }

    /// Refuses what the session may not ask for; the number of human slots and the countdown.
    fn check(&self, new: &NewSession) -> Result<(usize, f64), SessionError> {
        self.cfg.budget.check(&new.scenario)?;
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
        Ok((humans, countdown))
    }

    /// The shared face of a new session, and one token per human slot.
    fn handle(
        &self,
        new: &NewSession,
        start_seed: Option<u64>,
        first: &[proto::Pose],
        status: SessionStatus,
        cmd: mpsc::Sender<Command>,
        (memory, rules, levels): (u64, &[Option<usize>], &[Option<String>]),
    ) -> (Arc<SessionHandle>, Tokens) {
        let human: Vec<bool> = new
            .slots
            .iter()
            .map(|s| matches!(s, ProtoController::Human))
            .collect();
        let (keys, tokens) = SlotKeys::new(&human, self.cfg.reclaim);
        let players = new.scenario.players();
        let slots = players
            .iter()
            .zip(&new.slots)
            .zip(rules.iter().zip(levels))
            .map(|((p, c), (&rules, level))| SlotMeta {
                role: p.role,
                controller: c.clone(),
                rules,
                level: level.clone(),
            })
            .collect();
        let handle = self.build_handle(
            HandleParts {
                // The id names no node: the session keeps it wherever it goes on.
                id: new_id("s"),
                scenario: new.scenario.clone(),
                slots,
                inputs: first.iter().map(|p| p.heading).collect(),
                speed: new.speed,
                start: new.start,
                start_seed,
                created_ms: now_ms(),
                owner: new.owner.clone(),
                address: new.address,
                memory,
                keys,
                live: Live {
                    status,
                    tick: 0,
                    time: 0.0,
                    games: 0,
                },
                starts: first.to_vec(),
                epoch: 0,
                resumed: None,
                ended: None,
            },
            cmd,
        );
        (handle, tokens)
    }

    /// A session's shared face on this node.
    pub(super) fn build_handle(
        &self,
        p: HandleParts,
        cmd: mpsc::Sender<Command>,
    ) -> Arc<SessionHandle> {
        let (ended, ended_msg) = p.ended.unzip();
        Arc::new(SessionHandle {
            ws_url: self.node.ws_url(&p.id),
            node: self.node.name.clone(),
            id: p.id,
            slots: p.slots,
            inputs: p
                .inputs
                .iter()
                .map(|h| AtomicU64::new(h.to_bits()))
                .collect(),
            scenario: p.scenario,
            speed: p.speed,
            start: p.start,
            start_seed: p.start_seed,
            created_ms: p.created_ms,
            owner: p.owner,
            address: p.address,
            memory: p.memory,
            cpu_us: AtomicU64::new(0),
            pace: AtomicU64::new(1f64.to_bits()),
            keys: Mutex::new(p.keys),
            views: Default::default(),
            connections: AtomicUsize::new(0),
            spectators: AtomicUsize::new(0),
            snapshot: Mutex::new(Snapshot {
                live: p.live,
                state: None,
                status: None,
                ended,
                starts: p.starts,
                ended_msg,
            }),
            cmd,
            outlets: Mutex::new(Vec::new()),
            next_outlet: AtomicU64::new(0),
            closed: self.shutdown.child_token(),
            removed: Default::default(),
            epoch: p.epoch,
            resend: Default::default(),
            fenced: Default::default(),
            moved: Default::default(),
            resumed: p.resumed,
        })
    }

    /// Puts a built session in the map and its actor on a shard.
    pub(super) fn install(&self, actor: Actor) {
        self.map
            .write()
            .unwrap_or_else(|e| e.into_inner())
            .insert(actor.handle.id.clone(), actor.handle.clone());
        self.shards.place(actor);
    }

    /// The actor of a new session, at its first game's start; the optimal payoff from there
    /// starts computing off this path.
    fn actor(
        &self,
        handle: &Arc<SessionHandle>,
        controllers: Vec<Controller>,
        (starts, first): (Starts, Vec<proto::Pose>),
        life: lifecycle::Lifecycle,
        cmd_rx: mpsc::Receiver<Command>,
    ) -> Actor {
        let scenario = &handle.scenario;
        let mut m = Match::new(Game::new(scenario.clone()), controllers);
        m.reset(&first);
        let mut actor = self.actor_with(
            handle,
            m,
            starts,
            ChaCha8Rng::seed_from_u64(random_seed()),
            life,
            cmd_rx,
        );
        actor.game_scenario = scenario.with_starts(&first);
        actor.ask_optimal();
        actor
    }

    /// An actor of `handle` playing `m`, every other part fresh.
    pub(super) fn actor_with(
        &self,
        handle: &Arc<SessionHandle>,
        m: Match,
        starts: Starts,
        rng: ChaCha8Rng,
        life: lifecycle::Lifecycle,
        cmd_rx: mpsc::Receiver<Command>,
    ) -> Actor {
        let cfg = &self.cfg;
        let machines_only = handle
            .slots
            .iter()
            .all(|s| !matches!(s.controller, ProtoController::Human));
        let lane = if handle.is_fast_machine() {
            optimal::Lane::Machines
        } else {
            optimal::Lane::Live
        };
        let ticks = (cfg.checkpoint_every.as_secs_f64() / cfg.tick.as_secs_f64()).round() as u64;
        Actor {
            handle: handle.clone(),
            deps: self.deps(),
            game_scenario: handle.scenario.clone(),
            m,
            starts,
            lane,
            rng,
            life,
            optimal: None,
            optimal_rx: None,
            ending: Default::default(),
            commit_rx: None,
            store_budget: machines_only
                .then(|| SlidingCount::new(cfg.machine_games_per_minute, Duration::from_secs(60))),
            rematches: TokenBucket::new(cfg.rematch_rate, cfg.rematch_burst, Instant::now()),
            rematch_limits: (cfg.rematch_rate, cfg.rematch_burst),
            games: 0,
            trajectory: super::recording::Recording::new(
                handle.slots.len(),
                cfg.max_recording_points,
            ),
            pace: 1.0,
            planner: Planner::new(),
            carry: 0.0,
            cmd_rx,
            frozen: false,
            wait_for_players: None,
            clock: checkpoint::Clock::new(ticks),
            told: None,
        }
    }
}

/// What a session's handle is made of, created or resumed.
pub(super) struct HandleParts {
    pub(super) id: String,
    pub(super) scenario: Scenario,
    pub(super) slots: Vec<SlotMeta>,
    pub(super) inputs: Vec<f64>,
    pub(super) speed: f64,
    pub(super) start: proto::Start,
    pub(super) start_seed: Option<u64>,
    pub(super) created_ms: i64,
    pub(super) owner: String,
    pub(super) address: std::net::IpAddr,
    pub(super) memory: u64,
    pub(super) keys: SlotKeys,
    pub(super) live: Live,
    pub(super) starts: Vec<proto::Pose>,
    pub(super) epoch: i64,
    pub(super) resumed: Option<(usize, Utf8Bytes)>,
    pub(super) ended: Option<(Utf8Bytes, EndedMessage)>,
}
