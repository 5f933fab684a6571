//! A session's actor: the one owner of its game, ticked at 100 Hz by its shard ([`super::shard`]:
//! missed ticks made up). Each tick it takes its commands, reads the human inputs, steps the
//! [`Match`], publishes the state serialized once, and hands finished games and saved policies to
//! the storage writer without waiting for them.

use super::encode;
use super::*;

/// A game that is over, on its way to storage and to its `ended` message.
pub(super) struct Ending {
    pub(super) summary: crate::policies::EpisodeSummary,
    pub(super) finished_ms: i64,
    pub(super) trajectory: Recording,
    /// Handed to the storage writer: the game's info and the writer's answer.
    pub(super) commit: Option<(GameInfo, oneshot::Receiver<Result<(), StorageError>>)>,
}

/// A game's recording: `[x, y, heading, active]` per slot and frame, in f32 (enough for a
/// replay; a 60 s game of three players is 290 KB). Kept in blocks of [`Recording::BLOCK`]
/// frames rather than one growing vector: a vector that doubles into hundreds of kilobytes
/// takes fresh memory each time (the kernel zeroing a huge page for it), which at 1000
/// sessions was 6% of the server's CPU; blocks of a few kilobytes are reused as games end.
///
/// A recording holds at most `max_points` player-frames: when a long game fills it, every
/// other frame is dropped and from then on only every `stride`-th step is recorded (the
/// replay's step is `dt x stride`), so what a game stores is bounded whatever its length. The
/// last frame is always kept.
#[derive(Debug, Default)]
pub(super) struct Recording {
    blocks: Vec<Vec<[f32; 4]>>,
    /// Players per frame.
    slots: usize,
    /// Frames kept at most (`max_points / slots`, at least 2).
    max_frames: usize,
    frames: usize,
    /// Steps between two recorded frames, and steps offered since the last recorded one.
    stride: usize,
    skipped: usize,
    /// The newest frame offered and not recorded (the game's end must be in the replay).
    pending: Vec<[f32; 4]>,
}

impl Recording {
    /// Frames per block.
    const BLOCK: usize = 256;

    /// The most bytes the recording of a game of `slots` players and at most `steps` steps
    /// holds with `max_points` player-frames (its blocks, each of [`Self::BLOCK`] frames, are
    /// never more than full), and the game's record that its ending hands to the storage
    /// writer (a frame as a row per slot), which lives until it is committed.
    pub(super) fn max_bytes(slots: usize, max_points: usize, steps: u64) -> u64 {
        let slots = slots.max(1) as u64;
        let max_frames = (max_points as u64 / slots).max(2);
        let frames = (steps + 1).min(max_frames);
        let row = std::mem::size_of::<[f32; 4]>() as u64 * slots;
        let held = frames.div_ceil(Self::BLOCK as u64) * Self::BLOCK as u64 * row;
        let record = frames * (std::mem::size_of::<Vec<[f32; 4]>>() as u64 + row);
        held + record
    }

    pub(super) fn new(slots: usize, max_points: usize) -> Self {
        Self {
            blocks: Vec::new(),
            slots,
            max_frames: (max_points / slots.max(1)).max(2),
            frames: 0,
            stride: 1,
            skipped: 0,
            pending: Vec::new(),
        }
    }

    /// Offers one frame (a row per slot): recorded when it falls on the stride.
    pub(super) fn frame(&mut self, rows: impl ExactSizeIterator<Item = [f32; 4]>) {
        debug_assert_eq!(rows.len(), self.slots);
        if self.frames > 0 && self.skipped + 1 < self.stride {
            self.skipped += 1;
            self.pending.clear();
            self.pending.extend(rows);
            return;
        }
        self.skipped = 0;
        self.pending.clear();
        self.push(rows);
        if self.frames >= self.max_frames {
            self.halve();
        }
    }

    fn push(&mut self, rows: impl ExactSizeIterator<Item = [f32; 4]>) {
        let cap = Self::BLOCK * self.slots;
        match self.blocks.last_mut() {
            Some(b) if b.len() + rows.len() <= cap => b.extend(rows),
            _ => {
                let mut b = Vec::with_capacity(cap.max(rows.len()));
                b.extend(rows);
                self.blocks.push(b);
            }
        }
        self.frames += 1;
    }

    /// Keeps every other frame (the first among them) and doubles the stride. When the newest
    /// frame is among those dropped, it waits as the pending last frame, and the next frame is
    /// recorded one old stride later, so that the frames stay evenly spaced.
    fn halve(&mut self) {
        let slots = self.slots.max(1);
        let all: Vec<[f32; 4]> = self.blocks.iter().flatten().copied().collect();
        let dropped_newest = self.frames.is_multiple_of(2);
        if dropped_newest {
            self.pending = all[all.len() - slots..].to_vec();
        }
        self.blocks.clear();
        self.frames = 0;
        for frame in all.chunks(slots).step_by(2) {
            self.push(frame.iter().copied());
        }
        self.skipped = if dropped_newest { self.stride } else { 0 };
        self.stride *= 2;
    }

    pub(super) fn clear(&mut self) {
        self.blocks.clear();
        self.frames = 0;
        self.stride = 1;
        self.skipped = 0;
        self.pending.clear();
    }

    /// Steps of the game between two frames of [`Recording::frames`].
    pub(super) fn stride(&self) -> usize {
        self.stride
    }

    /// The frames, each a row per slot (the last offered frame last).
    pub(super) fn frames(&self) -> Vec<Vec<[f32; 4]>> {
        let mut out: Vec<Vec<[f32; 4]>> = self
            .blocks
            .iter()
            .flat_map(|b| b.chunks(self.slots.max(1)))
            .map(<[[f32; 4]]>::to_vec)
            .collect();
        if !self.pending.is_empty() {
            out.push(self.pending.clone());
        }
        out
    }

    /// An empty recording of the same game, this one moved out.
    pub(super) fn take(&mut self) -> Self {
        let fresh = Self::new(self.slots, self.max_frames * self.slots);
        std::mem::replace(self, fresh)
    }
}

pub(super) struct Actor {
    pub(super) handle: Arc<SessionHandle>,
    pub(super) sessions: std::sync::Weak<Sessions>,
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
    /// The game that ended and whose `ended` message is not out yet.
    pub(super) ending: Option<Ending>,
    pub(super) writer: Arc<crate::storage::StoreWriter>,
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
}

impl Actor {
    /// Its first frame and state, when its shard takes it.
    pub(super) fn start(&mut self) {
        self.record_frame();
        self.publish_state();
    }

    /// One tick of its shard: what arrived since the last (commands, the optimal payoff, the
    /// storage writer's answer), then the tick itself. False when the session is over (deleted,
    /// idle, or the server stops).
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

    /// Whether it runs faster than real time with machines only: such a session ticks on the
    /// machine shard, under the machine budget.
    pub(super) fn is_fast_machine(&self) -> bool {
        self.store_budget.is_some() && self.handle.speed > 1.0
    }

    /// Player-steps a tick it asks for now (none unless running).
    pub(super) fn demand(&self) -> f64 {
        if self.life.status() == SessionStatus::Running {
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
                    self.advance_end();
                }
                Err(oneshot::error::TryRecvError::Empty) => {}
                Err(oneshot::error::TryRecvError::Closed) => self.optimal_rx = None,
            }
        }
        if let Some((_, rx)) = self.ending.as_mut().and_then(|e| e.commit.as_mut()) {
            match rx.try_recv() {
                Ok(r) => self.committed(Ok(r)),
                Err(oneshot::error::TryRecvError::Empty) => {}
                Err(oneshot::error::TryRecvError::Closed) => self.committed(Err(())),
            }
        }
        self.tick()
    }

    /// Takes the session out of the node's map and closes its connections.
    pub(super) fn stop(&mut self) {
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
                let starts = self.starts.draw();
                self.begin_game(&starts);
                self.trajectory.clear();
                self.handle.snapshot().ended = None;
                self.record_frame();
                let next = self
                    .life
                    .rematch(self.humans_ready())
                    .expect("the game has ended");
                self.set_status_with(next, Some(&starts));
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
        self.optimal_rx = self.sessions.upgrade().map(|s| {
            s.optimal.compute(
                &self.game_scenario,
                self.lane,
                self.handle.closed.clone(),
                &s.tracker,
            )
        });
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

    fn publish_state(&mut self) {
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
            trajectory: self.trajectory.take(),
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
                    controller: s.label(),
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
        let frames = ending.trajectory.take();
        let record = GameRecord {
            info: info.clone(),
            scenario: self.game_scenario.spec().clone(),
            trajectory: TrajectoryData {
                dt: self.handle.scenario.spec().dt * frames.stride() as f64,
                frames: frames.frames(),
            },
        };
        let queued = self.may_store().and_then(|()| {
            self.writer.game(record).map_err(|e| {
                crate::refusals::note(ErrorCode::StoreBusy, &e.to_string());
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
    /// `Err(())`: the writer dropped the answer (it stopped).
    fn committed(&mut self, outcome: Result<Result<(), StorageError>, ()>) {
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
        let msg = encode::ended(info, game, not_stored);
        self.handle.snapshot().ended = Some(msg.clone());
        self.handle.deliver(Frame::Event(msg));
    }
}

#[cfg(test)]
mod tests {
    use super::Recording;

    /// Frames come back whole and in order across blocks, and a taken recording starts afresh.
    #[test]
    fn a_recording_keeps_every_frame_across_blocks() {
        let mut r = Recording::new(3, 60_000);
        let n = 2 * Recording::BLOCK + 7;
        for k in 0..n {
            r.frame((0..3).map(|s| [k as f32, s as f32, 0.0, 1.0]));
        }
        let frames = r.take().frames();
        assert_eq!(frames.len(), n);
        for (k, f) in frames.iter().enumerate() {
            let want: Vec<_> = (0..3).map(|s| [k as f32, s as f32, 0.0, 1.0]).collect();
            assert_eq!(f, &want, "frame {k}");
        }
        assert!(r.frames().is_empty());
    }

    /// A game longer than the recording's bound is kept at a coarser step: never more than the
    /// bound, evenly spaced, the first and the last frame always there.
    #[test]
    fn a_long_game_is_recorded_at_a_coarser_step_within_the_bound() {
        let slots = 16;
        let max_points = 16 * 1000;
        let mut r = Recording::new(slots, max_points);
        // 10^5 steps (the probe's 16-player game) plus the start frame.
        let n = 100_001;
        for k in 0..n {
            r.frame((0..slots).map(|s| [k as f32, s as f32, 0.0, 1.0]));
        }
        let stride = r.stride();
        let frames = r.frames();
        assert!(
            frames.len() * slots <= max_points + slots,
            "{}",
            frames.len()
        );
        assert!(frames.len() >= 1000 / 2, "at least half the bound is used");
        // Kept frames are every stride-th step from the first, then the last step.
        let (last, kept) = frames.split_last().unwrap();
        for (i, f) in kept.iter().enumerate() {
            assert_eq!(f[0][0], (i * stride) as f32, "frame {i}, stride {stride}");
            assert_eq!(f.len(), slots);
        }
        assert_eq!(last[0][0], (n - 1) as f32);
        // 100,001 steps in at most 1000 frames: a stride of 128 (a power of two).
        assert_eq!(stride, 128);
        // A game within the bound keeps every step.
        let mut short = Recording::new(3, 60_000);
        for k in 0..6001 {
            short.frame((0..3).map(|s| [k as f32, s as f32, 0.0, 1.0]));
        }
        assert_eq!((short.stride(), short.frames().len()), (1, 6001));
    }
}
