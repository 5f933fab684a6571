//! Games outlive their node. A draining node hands each live session over: its actor's whole
//! snapshot goes to the store and is released, its connections are told `moved` and closed
//! (1012). Another node (or this one, started again) adopts it under a fenced epoch and resumes
//! it at the next tick. A node that crashed leaves its sessions' last checkpoints, which a
//! surviving node adopts once the crashed node's heartbeat is older than the lease; the game
//! goes on from the checkpoint's tick, the rewind marked in its recording.

use std::time::Duration;

use futures_util::StreamExt;

use proto::snapshot::{ControllerSnapshot, SNAPSHOT_VERSION, SessionSnapshot};

use super::checkpoint::rows_of;
use super::ending::Ending;
use super::recording::Recording;
use super::registry::HandleParts;
use super::*;
use crate::facl::FaclPolicy;
use crate::storage::{Orphan, adopter, adopts};
use crate::train::starts::Starts;

/// Why a snapshot could not be resumed (its session is then lost).
#[derive(Debug, thiserror::Error)]
pub enum ResumeError {
    #[error("the snapshot is version {0}; this build reads version {SNAPSHOT_VERSION}")]
    Version(u32),
    #[error("the snapshot is not valid: {0}")]
    Invalid(String),
    #[error(transparent)]
    Storage(#[from] StorageError),
}

fn invalid(e: impl std::fmt::Display) -> ResumeError {
    ResumeError::Invalid(e.to_string())
}

/// Sessions a node adopts at once (each a few store round trips and a restore).
const ADOPTING: usize = 16;

/// Sessions a draining node hands over at once.
const HANDING: usize = 16;

/// How long a node that handed its sessions over waits for their sockets to close.
const HANDSHAKES: Duration = Duration::from_secs(3);

impl Sessions {
    /// Resumes the session `snap` describes (its recording's frames `frames`), held under
    /// `epoch`; `rewound` when it goes on from a checkpoint rather than a hand-off.
    pub(super) async fn resume(
        self: &Arc<Self>,
        mut snap: SessionSnapshot,
        frames: Vec<[f32; 4]>,
        epoch: i64,
        rewound: bool,
    ) -> Result<Arc<SessionHandle>, ResumeError> {
        if snap.version != SNAPSHOT_VERSION {
            return Err(ResumeError::Version(snap.version));
        }
        let scenario = Scenario::new(snap.scenario.clone()).map_err(invalid)?;
        self.read_stored_policies(&scenario, &mut snap).await?;
        let tick = snap.game.step;
        let game_scenario = scenario.with_starts(&snap.game_starts);
        let m = Match::restore(scenario.clone(), &snap.game).map_err(invalid)?;
        snap.recording.rows = frames;
        let points = self.config().max_recording_points;
        let mut trajectory = Recording::restore(scenario.players().len(), points, &snap.recording)
            .map_err(invalid)?;
        if rewound {
            trajectory.rewound(tick);
        }
        let (ending, told) = self.resumed_ending(&snap, scenario.players().len()).await?;
        let rng = crate::policies::rng_restore(&snap.rng).map_err(invalid)?;
        let starts_rng = crate::policies::rng_restore(&snap.starts_rng).map_err(invalid)?;
        let starts = Starts::restored(&scenario, snap.start, starts_rng);
        let dt = scenario.spec().dt;
        let life = lifecycle::Lifecycle::restore(
            snap.life,
            (1.0 / dt).round().max(1.0) as u64,
            self.config().idle_timeout,
            Instant::now(),
        );
        let (cmd, cmd_rx) = mpsc::channel(64);
        let handle = self.build_handle(self.resumed_parts(&snap, scenario, epoch, rewound)?, cmd);
        let mut actor = self.actor_with(&handle, m, starts, rng, life, cmd_rx);
        actor.game_scenario = game_scenario;
        actor.games = snap.games;
        actor.carry = snap.carry;
        actor.trajectory = trajectory;
        actor.ending = ending;
        actor.told = told;
        actor.optimal = snap.optimal;
        if snap.optimal.is_none() {
            actor.ask_optimal();
        }
        if handle
            .slots
            .iter()
            .any(|s| matches!(s.controller, ProtoController::Human))
        {
            actor.wait_for_players = Some(Instant::now() + self.config().resume_wait);
        }
        // The store holds every frame now: the next checkpoint sends only new ones.
        actor.clock.written = actor.trajectory.written_mark();
        self.install(actor);
        tracing::info!(session = %handle.id, node = %self.node().name, tick, rewound, "session resumed");
        Ok(handle)
    }

    /// The handle's parts of a resumed session.
    fn resumed_parts(
        &self,
        snap: &SessionSnapshot,
        scenario: Scenario,
        epoch: i64,
        rewound: bool,
    ) -> Result<HandleParts, ResumeError> {
        let keys = keys::SlotKeys::restore(
            snap.slots.iter().map(|s| s.keys.clone()).collect(),
            self.config().reclaim,
            Instant::now(),
        );
        let inputs = snap
            .game
            .controllers
            .iter()
            .zip(&snap.game.players)
            .map(|(c, p)| match c {
                ControllerSnapshot::External { heading } => *heading,
                _ => p.heading,
            })
            .collect();
        let ended = snap.ended.clone().map(|m| {
            let wire = encode::json(&ServerMessage::Ended(m.clone()));
            (wire, m)
        });
        Ok(HandleParts {
            id: snap.id.clone(),
            slots: snap
                .slots
                .iter()
                .map(|s| SlotMeta {
                    role: s.role,
                    controller: s.controller.clone(),
                    rules: s.rules,
                    level: s.level.clone(),
                })
                .collect(),
            inputs,
            speed: snap.speed,
            start: snap.start,
            start_seed: snap.start_seed,
            created_ms: snap.created_ms,
            owner: snap.owner.clone(),
            address: snap.address.parse().map_err(invalid)?,
            memory: snap.memory,
            keys,
            live: Live {
                status: snap.life.status,
                tick: snap.game.step,
                time: snap.game.step as f64 * scenario.spec().dt,
                games: snap.games,
            },
            starts: snap.game_starts.clone(),
            epoch,
            resumed: Some((snap.games, encode::resumed(snap.game.step, rewound))),
            ended,
            scenario,
        })
    }

    /// Reads the stored policies the snapshot's frozen slots play.
    async fn read_stored_policies(
        &self,
        scenario: &Scenario,
        snap: &mut SessionSnapshot,
    ) -> Result<(), ResumeError> {
        for (slot, c) in snap.game.controllers.iter_mut().enumerate() {
            let ControllerSnapshot::Stored { policy } = c else {
                continue;
            };
            let (_, body) = self
                .storage
                .policy(policy)
                .await?
                .ok_or_else(|| invalid(format!("slot {slot}'s policy {policy} is gone")))?;
            // Checked as it was when the session was created.
            FaclPolicy::from_proto(scenario, slot, &body).map_err(invalid)?;
            *c = ControllerSnapshot::Facl {
                learn: false,
                policy: Box::new(body),
            };
        }
        Ok(())
    }

    /// Where the end of the last game stood: waiting for its optimal payoff (its recording in
    /// the snapshot), or handed to the storage writer of the node it left; then what the store
    /// says of it (stored by that node, or lost with it) is told to the ending at once.
    async fn resumed_ending(
        &self,
        snap: &SessionSnapshot,
        slots: usize,
    ) -> Result<(Ending, Option<Result<(), String>>), ResumeError> {
        let Some(e) = &snap.ending else {
            return Ok((Ending::Idle, None));
        };
        let points = self.config().max_recording_points;
        let info = e.info.clone();
        match &e.recording {
            Some(r) => {
                let recording = Recording::restore(slots, points, r).map_err(invalid)?;
                Ok((Ending::Optimal { info, recording }, None))
            }
            None => {
                let stored = self.storage.game(&info.id).await?.is_some();
                let told = if stored {
                    Ok(())
                } else {
                    Err("the game was lost with the server that played it".into())
                };
                Ok((Ending::Storing { info }, Some(told)))
            }
        }
    }

    /// Starts draining: no new session, no adoption; `/health` answers 503.
    pub fn start_draining(&self) {
        if !self.draining.swap(true, Ordering::SeqCst) {
            tracing::info!(sessions = self.len(), "draining");
        }
    }

    /// Drains: waits (at most `within`) for the games in progress to end, then hands every
    /// session left over to the store for another node, or this one started again, to resume.
    pub async fn drain(self: &Arc<Self>, within: Duration) {
        self.start_draining();
        let until = tokio::time::Instant::now() + within;
        while tokio::time::Instant::now() < until && self.playing() > 0 {
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        self.hand_off_all().await;
    }

    /// Sessions whose game is in progress.
    fn playing(&self) -> usize {
        let map = self.map.read().unwrap_or_else(|e| e.into_inner());
        map.values()
            .filter(|h| {
                matches!(
                    h.status(),
                    SessionStatus::Running | SessionStatus::Countdown
                )
            })
            .count()
    }

    /// Hands every session over: its snapshot written and released, its connections told
    /// where it goes on (the node [`adopter`] names: the one that will take it).
    async fn hand_off_all(self: &Arc<Self>) {
        let handles: Vec<Arc<SessionHandle>> = {
            let map = self.map.read().unwrap_or_else(|e| e.into_inner());
            map.values().cloned().collect()
        };
        let others = self.other_nodes().await;
        let names: Vec<&str> = others.iter().map(|(n, _)| n.as_str()).collect();
        // `HANDING` at a time: their snapshots go to the store in batches, and each is frozen
        // only while its own batch is written and its adopter takes it, not while a hundred are.
        let to: Arc<[(String, String)]> = others.clone().into();
        let this = self.clone();
        let handed = futures_util::stream::iter(handles.clone())
            .map(move |h| {
                let (this, to) = (this.clone(), to.clone());
                async move { this.hand_off(&h, &to).await }
            })
            .buffer_unordered(HANDING)
            .filter(|&ok| std::future::ready(ok))
            .count()
            .await;
        tracing::info!(handed, node = %self.node().name, nodes = ?names, "sessions handed over");
        // Their sockets close with the closing handshake (their writers wait at most a second
        // for the client's answer); the process stays until they have, or `HANDSHAKES` passed.
        let deadline = tokio::time::Instant::now() + HANDSHAKES;
        while tokio::time::Instant::now() < deadline
            && handles
                .iter()
                .any(|h| h.connections.load(Ordering::SeqCst) > 0)
        {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    /// Hands one session over (see [`Sessions::hand_off_all`]); whether its snapshot was
    /// written (else it resumes from its last checkpoint).
    async fn hand_off(&self, h: &Arc<SessionHandle>, others: &[(String, String)]) -> bool {
        let names: Vec<&str> = others.iter().map(|(n, _)| n.as_str()).collect();
        let (tx, rx) = oneshot::channel();
        if h.cmd.send(Command::HandOff(tx)).await.is_err() {
            return false;
        }
        let Ok(mut taken) = rx.await else {
            return false;
        };
        let (reply, written) = oneshot::channel();
        taken.handed = Some(reply);
        let ok = self.checkpoints.hand_off(taken).await && written.await.unwrap_or(false);
        if !ok {
            tracing::warn!(session = %h.id, "handing the session over failed: it resumes from its last checkpoint");
        }
        // With no other node, it goes on here once this server is started again.
        let base = adopter(&h.id, &names, Some(&self.node().name))
            .and_then(|n| others.iter().find(|(o, _)| o == n))
            .map_or_else(|| self.node().public_url.clone(), |(_, url)| url.clone());
        let _ = h.moved.set(crate::node::ws_url(&base, &h.id));
        self.remove(&h.id);
        ok
    }

    /// The other alive nodes that host sessions, with their public URLs (alive as adoption
    /// counts them: a heartbeat within the session lease).
    async fn other_nodes(&self) -> Vec<(String, String)> {
        let Ok(nodes) = self.storage.nodes().await else {
            return Vec::new();
        };
        let lease = self.lease();
        nodes
            .into_iter()
            .filter(|n| {
                n.beat.name != self.node().name
                    && n.beat.kind == proto::api::NodeKind::Node.as_str()
                    && !n.beat.draining
                    && n.age_ms < lease.as_millis() as i64
            })
            .filter_map(|n| Some((n.beat.name, n.beat.url?)))
            .collect()
    }

    /// How old a node's heartbeat may be for it to count as alive: the session lease.
    fn lease(&self) -> Duration {
        Duration::from_millis(self.lease_ms.load(Ordering::Relaxed))
    }

    /// Adopts, every `every` until the shutdown, the orphaned sessions [`adopts`] gives
    /// this node: released by a node that drained, or left by one whose heartbeat is older
    /// than `lease`. A restart under this node's name first releases what it held.
    pub async fn adopt_orphans(self: Arc<Self>, lease: Duration, every: Duration) {
        self.lease_ms
            .store(lease.as_millis() as u64, Ordering::Relaxed);
        if let Err(e) = self.storage.release_node(&self.node().name).await {
            tracing::warn!(error = %e, "releasing this node's earlier sessions failed");
        }
        let mut tick = tokio::time::interval(every);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        loop {
            tokio::select! {
                _ = self.shutdown.cancelled() => return,
                _ = tick.tick() => {}
            }
            if self.is_draining() {
                continue;
            }
            if let Err(e) = self.adopt_once(lease).await {
                tracing::warn!(error = %e, "adopting orphaned sessions failed");
            }
        }
    }

    async fn adopt_once(self: &Arc<Self>, lease: Duration) -> Result<(), StorageError> {
        let orphans = self.storage.orphans(lease).await?;
        if orphans.is_empty() {
            return Ok(());
        }
        let me = self.node().name.clone();
        let alive = self.adopting_nodes(lease).await?;
        let alive: Vec<&str> = alive.iter().map(String::as_str).collect();
        // Several at once: a node that drained leaves a hundred sessions, whose players wait.
        let mine: Vec<Orphan> = orphans
            .into_iter()
            .filter(|o| adopts(o, &me, &alive) && self.get(&o.id).is_none())
            .collect();
        let this = self.clone();
        let resumed: Vec<Arc<SessionHandle>> = futures_util::stream::iter(mine)
            .map(move |o| {
                let this = this.clone();
                async move { this.adopt(&o).await }
            })
            .buffer_unordered(ADOPTING)
            .filter_map(std::future::ready)
            .collect()
            .await;
        // Published at once, not at the next beat: clients asking where they are (any node,
        // `GET /api/sessions/{id}`) are sent here as soon as they run.
        if !resumed.is_empty() {
            self.publish_here(&resumed).await;
        }
        Ok(())
    }

    /// The nodes that adopt sessions now: alive within `lease`, not draining, and this one.
    async fn adopting_nodes(&self, lease: Duration) -> Result<Vec<String>, StorageError> {
        let me = &self.node().name;
        let mut alive: Vec<String> = self
            .storage
            .nodes()
            .await?
            .into_iter()
            .filter(|n| {
                n.beat.kind == proto::api::NodeKind::Node.as_str()
                    && !n.beat.draining
                    && n.age_ms < lease.as_millis() as i64
            })
            .map(|n| n.beat.name)
            .collect();
        if !alive.contains(me) {
            alive.push(me.clone());
        }
        Ok(alive)
    }

    /// A player or spectator asks for session `id`, which is not here: when it is an orphan
    /// this node adopts (as [`Sessions::adopt_orphans`] would at its next look), it is adopted
    /// now, and the client that came where `moved` sent it does not wait for that look.
    pub async fn adopt_now(self: &Arc<Self>, id: &str) -> Option<Arc<SessionHandle>> {
        if self.is_draining() || self.shutdown.is_cancelled() {
            return None;
        }
        let lease = self.lease();
        let orphan = self.storage.orphan(id, lease).await.ok()??;
        let alive = self.adopting_nodes(lease).await.ok()?;
        let alive: Vec<&str> = alive.iter().map(String::as_str).collect();
        if !adopts(&orphan, &self.node().name, &alive) {
            return None;
        }
        // Adopted by the loop meanwhile: the store's fencing lets one of the two take it.
        let Some(h) = self.adopt(&orphan).await else {
            return self.get(id);
        };
        // Published beside the connection, which need not wait for it.
        let (this, published) = (self.clone(), h.clone());
        tokio::spawn(async move { this.publish_here(&[published]).await });
        Some(h)
    }

    /// Takes one orphan and resumes it; a snapshot that does not resume is dropped (its
    /// session is lost, said in the log).
    async fn adopt(self: &Arc<Self>, o: &Orphan) -> Option<Arc<SessionHandle>> {
        let me = self.node().name.clone();
        let adopted = match self.storage.adopt(o, &me).await {
            Ok(Some(a)) => a,
            Ok(None) => return None,
            Err(e) => {
                tracing::warn!(session = %o.id, error = %e, "adopting a session failed");
                return None;
            }
        };
        let resumed = match serde_json::from_str::<SessionSnapshot>(&adopted.body) {
            Ok(snap) => {
                self.resume(snap, rows_of(&adopted.frames), adopted.epoch, !o.handed)
                    .await
            }
            Err(e) => Err(invalid(e)),
        };
        match resumed {
            Ok(h) => Some(h),
            Err(e) => {
                tracing::error!(session = %o.id, error = %e, "a session could not be resumed; it is lost");
                let _ = self
                    .storage
                    .drop_checkpoint(&o.id, &me, adopted.epoch)
                    .await;
                None
            }
        }
    }

    /// Publishes sessions just created or resumed here (with the list of every other of this
    /// node's) at once, rather than at the next beat.
    pub async fn publish_here(&self, sessions: &[Arc<SessionHandle>]) {
        let rows: Vec<crate::storage::SessionRow> = sessions
            .iter()
            .map(|h| crate::storage::SessionRow {
                info: h.info(),
                url: self.node().public_url.clone(),
            })
            .collect();
        let live: Vec<String> = self.list().into_iter().map(|i| i.id).collect();
        let _one = self.publishing.lock().await;
        if let Err(e) = self
            .storage
            .publish_sessions(&self.node().name, &rows, &live, self.lease())
            .await
        {
            tracing::warn!(sessions = rows.len(), error = %e, "publishing sessions failed; the next beat retries");
        }
    }
}
