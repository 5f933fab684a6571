//! A session's actor: the one owner of its game, ticked at 100 Hz by its shard ([`super::shard`]:
//! missed ticks made up). Each tick it takes its commands, reads the human inputs, steps the
//! [`Match`], publishes the state serialized once, and hands finished games, saved policies and
//! its checkpoints to the storage writers without waiting for them. It is given what it needs
//! from its node ([`Deps`]) and never calls back up; [`Actor::snapshot`] is the whole of it as a
//! value, and `Sessions::resume` its inverse.

use proto::snapshot::{ControllerSnapshot, EndingSnapshot, SessionSnapshot, SlotSnapshot};

use super::checkpoint::{self, Taken};
use super::encode;
use super::ending::{Do, Ending};
use super::recording::Recording;
use super::*;

/// What an actor is given by its node.
#[derive(Clone)]
pub(super) struct Deps {
    pub(super) optimal: Arc<optimal::OptimalPayoffs>,
    pub(super) tracker: TaskTracker,
    pub(super) writer: Arc<crate::storage::StoreWriter>,
    pub(super) checkpoints: checkpoint::Sink,
    /// Takes a session out of its node's map, by id.
    pub(super) remove: Arc<dyn Fn(&str) + Send + Sync>,
}

pub(super) struct Actor {
    pub(super) handle: Arc<SessionHandle>,
    pub(super) deps: Deps,
    pub(super) m: Match,
    /// Where each game starts, and the scenario of the current game (its test start moved to
    /// where this game started: what is stored and what optimal play is measured from).
    pub(super) starts: crate::train::starts::Starts,
    pub(super) game_scenario: Scenario,
    /// Where its optimal payoffs are computed.
    pub(super) lane: super::optimal::Lane,
    pub(super) rng: ChaCha8Rng,
    /// Waiting, countdown, running, ended: the pure rules of [`lifecycle`].
    pub(super) life: lifecycle::Lifecycle,
    /// The payoff of optimal play from the current game's start, once computed.
    pub(super) optimal: Option<f64>,
    pub(super) optimal_rx: Option<oneshot::Receiver<f64>>,
    /// The end of the last game, on its way to storage and to its `ended` message ([`ending`]),
    /// and the storage writer's answer for it.
    pub(super) ending: Ending,
    pub(super) commit_rx: Option<oneshot::Receiver<Result<(), StorageError>>>,
    /// Games stored in the last minute, for sessions without a human slot.
    pub(super) store_budget: Option<SlidingCount>,
    pub(super) rematches: TokenBucket,
    pub(super) rematch_limits: (f64, f64),
    pub(super) games: usize,
    /// The game so far, for its replay.
    pub(super) trajectory: Recording,
    pub(super) planner: Planner,
    /// Fractional steps owed at speeds that are not whole numbers.
    pub(super) carry: f64,
    /// The share of its speed it runs at: 1, or less while the machine budget slows it (set
    /// by its shard before each tick).
    pub(super) pace: f64,
    /// Commands from the HTTP layer, taken at each tick.
    pub(super) cmd_rx: mpsc::Receiver<Command>,
    /// Handed off: it plays no more, its snapshot on its way to the store.
    pub(super) frozen: bool,
    /// A resumed session with people in it waits for them to reconnect, until then.
    pub(super) wait_for_players: Option<Instant>,
    pub(super) clock: checkpoint::Clock,
    /// A resumed session's word on the game its old node was storing, told at its start.
    pub(super) told: Option<Result<(), String>>,
}

impl Actor {
    /// Its first frame and state, when its shard takes it (a resumed session's recording has
    /// its frame already).
    pub(super) fn start(&mut self) {
        if self.trajectory.frames().is_empty() {
            self.record_frame();
        }
        self.publish_state();
        if let Some(told) = self.told.take() {
            let next = self.ending.stored(told);
            self.carry_out(next);
        }
        self.advance_end_now();
    }

    /// One tick of its shard: what arrived since the last (commands, the optimal payoff, the
    /// storage writer's answer), then the tick itself. False when the session is over (deleted,
    /// idle, handed off, or the server stops).
    pub(super) fn poll_tick(&mut self) -> bool {
        // Removal sets `removed`; a stop of the server ends the shard itself.
        if self.handle.removed.load(Ordering::Relaxed) {
            return false;
        }
        let started = Instant::now();
        let alive = self.take_and_tick();
        // A moving average over about a hundred ticks (a second at 100 Hz).
        let us = started.elapsed().as_secs_f64() * 1e6;
        let before = f64::from_bits(self.handle.cpu_us.load(Ordering::Relaxed));
        let avg = if before == 0.0 {
            us
        } else {
            before + (us - before) / 100.0
        };
        self.handle.cpu_us.store(avg.to_bits(), Ordering::Relaxed);
        alive
    }

    /// Player-steps a tick it asks for now (none unless running).
    pub(super) fn demand(&self) -> f64 {
        if self.life.status() == SessionStatus::Running && !self.frozen {
            self.handle.speed * self.handle.slots.len() as f64
        } else {
            0.0
        }
    }

    /// Sets the share of its speed it may run at from the next tick on.
    pub(super) fn set_pace(&mut self, pace: f64) {
        if pace != self.pace {
            self.pace = pace;
            self.handle.pace.store(pace.to_bits(), Ordering::Relaxed);
        }
    }

    fn take_and_tick(&mut self) -> bool {
        while let Ok(c) = self.cmd_rx.try_recv() {
            self.command(c);
        }
        if let Some(rx) = self.optimal_rx.as_mut() {
            match rx.try_recv() {
                Ok(v) => {
                    self.optimal = Some(v);
                    self.optimal_rx = None;
                    let next = self.ending.optimal(v);
                    self.carry_out(next);
                }
                Err(oneshot::error::TryRecvError::Empty) => {}
                Err(oneshot::error::TryRecvError::Closed) => self.optimal_rx = None,
            }
        }
        if let Some(rx) = self.commit_rx.as_mut() {
            let answer = match rx.try_recv() {
                Ok(r) => Some(stored(&self.handle.id, r)),
                Err(oneshot::error::TryRecvError::Empty) => None,
                Err(oneshot::error::TryRecvError::Closed) => {
                    Some(Err("the storage writer stopped".into()))
                }
            };
            if let Some(answer) = answer {
                self.commit_rx = None;
                let next = self.ending.stored(answer);
                self.carry_out(next);
            }
        }
        if self.frozen {
            return true;
        }
        let alive = self.tick();
        let at = (self.games, self.m.game().steps(), self.life.status());
        if alive && self.clock.tick(at) {
            self.checkpoint(None);
        }
        alive
    }

    /// The session ends (deleted, idle): out of the node's map, its connections closed; its
    /// checkpoint goes unless it lives on elsewhere (handed off, or adopted by another node).
    pub(super) fn stop(&mut self) {
        self.close();
        if !self.frozen && !self.handle.fenced.load(Ordering::SeqCst) {
            self.deps.checkpoints.ended(&self.handle);
        }
    }

    /// The node stops under it: out of the map, its connections closed, its last checkpoint
    /// kept (as after a crash: it is resumed from there).
    pub(super) fn close(&mut self) {
        (self.deps.remove)(&self.handle.id);
        self.handle.closed.cancel();
    }

    fn humans_ready(&self) -> bool {
        self.handle.keys().all_held()
    }

    /// Publishes `status` (the lifecycle's, or `ended` once the game's end is out).
    fn set_status(&mut self, status: SessionStatus) {
        self.set_status_with(status, None);
    }

    /// Publishes `status` with a new game's start, when one began.
    fn set_status_with(&mut self, status: SessionStatus, starts: Option<&[proto::Pose]>) {
        let countdown = (status == SessionStatus::Countdown).then(|| self.life.countdown_secs());
        let msg = encode::status(status, countdown, starts);
        let live = self.live(status);
        {
            let mut snap = self.handle.snapshot();
            snap.live = live;
            snap.status = Some(msg.clone());
        }
        self.handle.deliver(Frame::Event(msg));
    }

    fn live(&self, status: SessionStatus) -> Live {
        let g = self.m.game();
        Live {
            status,
            tick: g.steps(),
            time: g.time(),
            games: self.games,
        }
    }

    fn command(&mut self, c: Command) {
        match c {
            Command::Rematch(reply) => {
                let _ = reply.send(self.rematch());
            }
            Command::SavePolicy(slot, reply) => match self.save_policy(slot) {
                // The writer answers; the actor does not wait for the commit.
                Ok((info, committed)) => {
                    self.deps.tracker.spawn(async move {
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
            Command::HandOff(reply) => {
                self.checkpoint(Some(reply));
                self.frozen = true;
            }
        }
    }

    fn rematch(&mut self) -> Result<(), SessionError> {
        // A game whose `ended` is not out yet has not ended for its players.
        if self.frozen {
            return Err(SessionError::Gone);
        }
        if self.life.status() != SessionStatus::Ended || self.ending.pending() {
            return Err(SessionError::NotEnded);
        }
        if let Err(retry) = self.rematches.take(Instant::now()) {
            let (rate, burst) = self.rematch_limits;
            return Err(SessionError::RematchRate { rate, burst, retry });
        }
        let starts = self.starts.draw();
        self.begin_game(&starts);
        self.trajectory.clear();
        {
            let mut snap = self.handle.snapshot();
            snap.ended = None;
            snap.ended_msg = None;
        }
        self.record_frame();
        let next = self
            .life
            .rematch(self.humans_ready())
            .expect("the game has ended");
        self.set_status_with(next, Some(&starts));
        self.publish_state();
        Ok(())
    }

    /// A new game from `starts`: the match reset there, every slot's input its start heading,
    /// and the optimal payoff from there asked for (at once when known: the cache).
    fn begin_game(&mut self, starts: &[proto::Pose]) {
        self.m.reset(starts);
        for (input, p) in self.handle.inputs.iter().zip(starts) {
            input.store(p.heading.to_bits(), Ordering::Relaxed);
        }
        self.game_scenario = self.handle.scenario.with_starts(starts);
        self.handle.snapshot().starts = starts.to_vec();
        self.optimal = None;
        self.ask_optimal();
    }

    /// Asks for the optimal payoff from the current game's start.
    pub(super) fn ask_optimal(&mut self) {
        self.optimal_rx = Some(self.deps.optimal.compute(
            &self.game_scenario,
            self.lane,
            self.handle.closed.clone(),
            &self.deps.tracker,
        ));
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
            claimed: false,
            rules: body.actor.len(),
            created_ms: now_ms(),
            level: None,
        };
        let committed = self
            .deps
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
            lifecycle::Tick::Run => {
                if self.waits_for_players() {
                    return true;
                }
                self.run_steps();
            }
        }
        true
    }

    /// A resumed game with people in it goes on once they are all back (or the wait ran out).
    fn waits_for_players(&mut self) -> bool {
        match self.wait_for_players {
            Some(until) if !self.humans_ready() && Instant::now() < until => true,
            Some(_) => {
                self.wait_for_players = None;
                false
            }
            None => false,
        }
    }

    /// The steps this tick owes at the session's speed, then the state.
    fn run_steps(&mut self) {
        self.carry += self.handle.speed * self.pace;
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
        self.trajectory.frame(players.iter().map(|p| {
            [
                p.pos.x as f32,
                p.pos.y as f32,
                p.heading as f32,
                if p.active { 1.0 } else { 0.0 },
            ]
        }));
    }

    pub(super) fn publish_state(&mut self) {
        let status = self.life.status();
        let h = &self.handle;
        let g = self.m.game();
        let want = |binary, overlay| h.wanted(View { binary, overlay });
        // The plain JSON is written when first asked for: with every connection on protocol 2
        // it never is.
        let state = encode::Plain::of(g, status);
        let binary = want(true, false).then(|| encode::state_binary(&state, None));
        let o =
            (want(false, true) || want(true, true)).then(|| encode::overlay(&mut self.planner, g));
        let overlay = o
            .as_ref()
            .filter(|_| want(false, true))
            .map(|o| encode::state(g, status, Some(o.clone())));
        let binary_overlay = o
            .as_ref()
            .filter(|_| want(true, true))
            .map(|o| encode::state_binary(&state, Some(o)));
        let frame = Arc::new(TickFrame {
            state,
            plain: Default::default(),
            overlay,
            binary,
            binary_overlay,
        });
        let live = self.live(status);
        {
            let mut snap = self.handle.snapshot();
            snap.state = Some(frame.clone());
            snap.live = live;
        }
        self.handle.deliver(Frame::State(frame));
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

    /// The game is over: ended for the actor (nothing steps any more); the status `ended` and
    /// the `ended` message go out together once the optimal payoff is known and the game is
    /// stored ([`ending`]). Nothing here waits.
    fn finish(&mut self) {
        let summary = self.m.summary().expect("the game is over");
        self.games += 1;
        self.life.end();
        let h = &self.handle;
        let info = GameInfo {
            id: new_id("g"),
            session: h.id.clone(),
            scenario: h.scenario.name().to_owned(),
            players: h
                .slots
                .iter()
                .enumerate()
                .map(|(slot, s)| GamePlayer {
                    slot,
                    role: s.role,
                    controller: s.label(),
                    policy: s.policy(),
                    level: s.level.clone(),
                })
                .collect(),
            outcome: summary.outcome,
            payoff: summary.payoff,
            optimal_payoff: 0.0,
            time: summary.time,
            steps: summary.steps,
            finished_ms: now_ms(),
        };
        // The ending keeps the recording; a new one starts with the rematch.
        let recording = self.trajectory.take();
        let next = self.ending.over(info, recording, self.optimal);
        self.carry_out(next);
    }

    /// A resumed session's ending goes on where it stood.
    fn advance_end_now(&mut self) {
        if let Some(v) = self.optimal {
            let next = self.ending.optimal(v);
            self.carry_out(next);
        }
    }

    /// Does what the game's end asks for.
    fn carry_out(&mut self, next: Do) {
        match next {
            Do::Nothing => {}
            Do::Store { info, recording } => {
                let record = GameRecord {
                    info: info.clone(),
                    scenario: self.game_scenario.spec().clone(),
                    trajectory: TrajectoryData {
                        dt: self.handle.scenario.spec().dt * recording.stride() as f64,
                        frames: recording.frames(),
                        rewinds: recording.rewinds().to_vec(),
                    },
                };
                let queued = self.may_store().and_then(|()| {
                    self.deps.writer.game(record).map_err(|e| {
                        crate::refusals::note(ErrorCode::StoreBusy, &e.to_string());
                        format!("not stored: {e}")
                    })
                });
                let queued = queued.map(|rx| self.commit_rx = Some(rx));
                let next = self.ending.queued(info, queued);
                self.carry_out(next);
            }
            Do::Publish {
                info,
                game,
                not_stored,
            } => self.publish_ended(&info, game, not_stored),
        }
    }

    fn publish_ended(&mut self, info: &GameInfo, game: Option<String>, not_stored: Option<String>) {
        self.set_status(SessionStatus::Ended);
        let (msg, wire) = encode::ended(info, game, not_stored);
        {
            let mut snap = self.handle.snapshot();
            snap.ended = Some(msg.clone());
            snap.ended_msg = Some(wire);
        }
        self.handle.deliver(Frame::Event(msg));
    }

    /// Hands the session's snapshot to the checkpoints' writer: a checkpoint (its recording's
    /// frames since the last one), or, with `reply`, the hand-off (all of them).
    fn checkpoint(&mut self, reply: Option<oneshot::Sender<Taken>>) {
        let mark = self.trajectory.written_mark();
        let resend = checkpoint::take_resend(&self.handle.resend);
        let first = if reply.is_none() && !resend && self.clock.written.0 == mark.0 {
            self.clock.written.1.min(mark.1)
        } else {
            0
        };
        let snapshot = Box::new(self.snapshot(first));
        self.clock.written = mark;
        let taken = Taken {
            handle: self.handle.clone(),
            snapshot,
            first: first as u64,
            handed: None,
        };
        match reply {
            Some(reply) => {
                let _ = reply.send(taken);
            }
            None => {
                self.deps.checkpoints.offer(taken);
            }
        }
    }

    /// The whole session as a value, its recording's frames from `first` on.
    pub(super) fn snapshot(&self, first: usize) -> SessionSnapshot {
        let h = &self.handle;
        let mut game = self.m.snapshot();
        for (c, meta) in game.controllers.iter_mut().zip(&h.slots) {
            if let (ControllerSnapshot::Facl { learn: false, .. }, Some(policy)) =
                (&*c, meta.controller.policy())
                && !meta.controller.learns()
            {
                *c = ControllerSnapshot::Stored {
                    policy: policy.to_owned(),
                };
            }
        }
        let keys = h.keys().snapshot();
        let (game_starts, ended) = {
            let s = h.snapshot();
            (s.starts.clone(), s.ended_msg.clone())
        };
        SessionSnapshot {
            version: proto::snapshot::SNAPSHOT_VERSION,
            id: h.id.clone(),
            scenario: h.scenario.spec().clone(),
            game_starts,
            slots: h
                .slots
                .iter()
                .zip(keys)
                .map(|(s, keys)| SlotSnapshot {
                    role: s.role,
                    controller: s.controller.clone(),
                    rules: s.rules,
                    keys,
                    level: s.level.clone(),
                })
                .collect(),
            speed: h.speed,
            start: h.start,
            start_seed: h.start_seed,
            created_ms: h.created_ms,
            owner: h.owner.clone(),
            address: h.address.to_string(),
            memory: h.memory,
            life: self.life.snapshot(),
            rng: crate::policies::rng_snapshot(&self.rng),
            starts_rng: crate::policies::rng_snapshot(self.starts.rng()),
            game,
            carry: self.carry,
            games: self.games,
            optimal: self.optimal,
            recording: self.trajectory.snapshot_from(first),
            ending: match &self.ending {
                Ending::Idle => None,
                Ending::Optimal { info, recording } => Some(EndingSnapshot {
                    info: info.clone(),
                    recording: Some(recording.snapshot()),
                }),
                Ending::Storing { info } => Some(EndingSnapshot {
                    info: info.clone(),
                    recording: None,
                }),
            },
            ended,
        }
    }
}

/// What the storage writer's answer means for the game's `ended`.
fn stored(session: &str, r: Result<(), StorageError>) -> Result<(), String> {
    match r {
        Ok(()) => Ok(()),
        Err(e @ StorageError::LowSpace { .. }) => Err(e.to_string()),
        Err(e) => {
            tracing::error!(session, error = %e, "storing a finished game failed");
            Err(format!("storing the game failed: {e}"))
        }
    }
}
