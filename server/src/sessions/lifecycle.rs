//! A session's lifecycle as pure code given the time, like `keys.rs`: waiting (for its human
//! slots), countdown, running, ended, and back through a rematch; removal once idle. The actor
//! feeds it one tick at a time and does what it says.

use std::time::{Duration, Instant};

use proto::api::SessionStatus;

/// What a tick asks of the actor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tick {
    /// Nothing to do.
    Nothing,
    /// Announce this status (a change, or one more second of countdown).
    Announce(SessionStatus),
    /// Step the game.
    Run,
    /// Idle too long: remove the session.
    Remove,
}

/// The lifecycle of one session.
#[derive(Debug, Clone)]
pub struct Lifecycle {
    status: SessionStatus,
    countdown_ticks: u64,
    countdown_left: u64,
    ticks_per_second: u64,
    idle_since: Instant,
    idle_timeout: Duration,
}

impl Lifecycle {
    /// A session that starts `Waiting` when it has human slots, else counts down (or runs).
    pub fn new(
        humans: bool,
        countdown_ticks: u64,
        ticks_per_second: u64,
        idle_timeout: Duration,
        now: Instant,
    ) -> Self {
        let status = if humans {
            SessionStatus::Waiting
        } else if countdown_ticks > 0 {
            SessionStatus::Countdown
        } else {
            SessionStatus::Running
        };
        Self {
            status,
            countdown_ticks,
            countdown_left: countdown_ticks,
            ticks_per_second: ticks_per_second.max(1),
            idle_since: now,
            idle_timeout,
        }
    }

    pub fn status(&self) -> SessionStatus {
        self.status
    }

    /// Where it stands, for a snapshot.
    pub fn snapshot(&self) -> proto::snapshot::LifeSnapshot {
        proto::snapshot::LifeSnapshot {
            status: self.status,
            countdown_ticks: self.countdown_ticks,
            countdown_left: self.countdown_left,
        }
    }

    /// The lifecycle a snapshot kept, its idle clock started at `now`.
    pub fn restore(
        s: proto::snapshot::LifeSnapshot,
        ticks_per_second: u64,
        idle_timeout: Duration,
        now: Instant,
    ) -> Self {
        Self {
            status: s.status,
            countdown_ticks: s.countdown_ticks,
            countdown_left: s.countdown_left.min(s.countdown_ticks),
            ticks_per_second: ticks_per_second.max(1),
            idle_since: now,
            idle_timeout,
        }
    }

    /// Seconds of countdown left.
    pub fn countdown_secs(&self) -> f64 {
        self.countdown_left as f64 / self.ticks_per_second as f64
    }

    fn start(&mut self) -> Tick {
        self.countdown_left = self.countdown_ticks;
        self.status = if self.countdown_ticks > 0 {
            SessionStatus::Countdown
        } else {
            SessionStatus::Running
        };
        Tick::Announce(self.status)
    }

    /// One tick at `now`: `humans_ready` when every human slot is held, `connected` when any
    /// connection is open.
    pub fn tick(&mut self, humans_ready: bool, connected: bool, now: Instant) -> Tick {
        let busy = matches!(
            self.status,
            SessionStatus::Running | SessionStatus::Countdown
        );
        if connected || busy {
            self.idle_since = now;
        } else if now.saturating_duration_since(self.idle_since) >= self.idle_timeout {
            return Tick::Remove;
        }
        match self.status {
            SessionStatus::Waiting if humans_ready => self.start(),
            SessionStatus::Waiting | SessionStatus::Ended | SessionStatus::Lost => Tick::Nothing,
            SessionStatus::Countdown => {
                self.countdown_left = self.countdown_left.saturating_sub(1);
                if self.countdown_left == 0 {
                    self.status = SessionStatus::Running;
                    Tick::Announce(self.status)
                } else if self.countdown_left.is_multiple_of(self.ticks_per_second) {
                    // Each whole second, so clients can show 3, 2, 1 without their own clock.
                    Tick::Announce(self.status)
                } else {
                    Tick::Nothing
                }
            }
            SessionStatus::Running => Tick::Run,
        }
    }

    /// The game is over.
    pub fn end(&mut self) {
        self.status = SessionStatus::Ended;
    }

    /// A rematch: from `Ended` only, to waiting for the humans or straight to the countdown.
    pub fn rematch(&mut self, humans_ready: bool) -> Option<SessionStatus> {
        if self.status != SessionStatus::Ended {
            return None;
        }
        self.status = SessionStatus::Waiting;
        if humans_ready {
            self.start();
        }
        Some(self.status)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SEC: Duration = Duration::from_secs(1);

    #[test]
    fn waits_for_its_humans_counts_down_whole_seconds_then_runs() {
        let t0 = Instant::now();
        let mut l = Lifecycle::new(true, 200, 100, 60 * SEC, t0);
        assert_eq!(l.status(), SessionStatus::Waiting);
        assert_eq!(l.tick(false, true, t0), Tick::Nothing);
        assert_eq!(
            l.tick(true, true, t0),
            Tick::Announce(SessionStatus::Countdown)
        );
        assert_eq!(l.countdown_secs(), 2.0);
        let ticks: Vec<Tick> = (0..200).map(|_| l.tick(true, true, t0)).collect();
        // 1 s left after 100 ticks, then running after 200.
        assert_eq!(ticks[99], Tick::Announce(SessionStatus::Countdown));
        assert_eq!(ticks[199], Tick::Announce(SessionStatus::Running));
        let announced = ticks.iter().filter(|t| **t != Tick::Nothing).count();
        assert_eq!(announced, 2);
        assert_eq!(l.tick(true, true, t0), Tick::Run);
    }

    #[test]
    fn machines_start_at_once_and_a_rematch_comes_only_after_the_end() {
        let t0 = Instant::now();
        let mut l = Lifecycle::new(false, 0, 100, 60 * SEC, t0);
        assert_eq!(l.status(), SessionStatus::Running);
        assert_eq!(l.rematch(true), None);
        l.end();
        assert_eq!(l.tick(true, false, t0), Tick::Nothing);
        assert_eq!(l.rematch(true), Some(SessionStatus::Running));
        // With humans not all there, a rematch waits for them.
        let mut h = Lifecycle::new(true, 300, 100, 60 * SEC, t0);
        h.tick(true, true, t0);
        h.end();
        assert_eq!(h.rematch(false), Some(SessionStatus::Waiting));
        assert_eq!(
            h.tick(true, true, t0),
            Tick::Announce(SessionStatus::Countdown)
        );
        assert_eq!(h.countdown_secs(), 3.0);
    }

    #[test]
    fn an_idle_session_is_removed_but_never_while_it_runs_or_is_watched() {
        let t0 = Instant::now();
        let mut l = Lifecycle::new(true, 0, 100, 10 * SEC, t0);
        // Waiting, nobody connected: removed after the idle timeout, not before.
        assert_eq!(l.tick(false, false, t0 + 9 * SEC), Tick::Nothing);
        assert_eq!(l.tick(false, false, t0 + 10 * SEC), Tick::Remove);
        // A connection resets the clock.
        let mut l = Lifecycle::new(true, 0, 100, 10 * SEC, t0);
        l.tick(false, true, t0 + 9 * SEC);
        assert_eq!(l.tick(false, false, t0 + 18 * SEC), Tick::Nothing);
        // Running with nobody watching is not idle.
        let mut r = Lifecycle::new(false, 0, 100, 10 * SEC, t0);
        assert_eq!(r.tick(false, false, t0 + 100 * SEC), Tick::Run);
        // Ended and unwatched: idle from its last busy tick.
        r.end();
        assert_eq!(r.tick(false, false, t0 + 105 * SEC), Tick::Nothing);
        assert_eq!(r.tick(false, false, t0 + 110 * SEC), Tick::Remove);
    }
}
