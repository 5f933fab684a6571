//! The guarding-a-territory game: a pure, deterministic simulation.
//!
//! This module knows nothing about networking, storage, threads or the clock: it advances game
//! time by `dt` when asked, and is driven the same way by a training job, a live session and the
//! CLI.
//!
//! ## Dynamics
//! Every player is a unicycle at constant speed V (eqs. 1-3): x' = V cos(theta),
//! y' = V sin(theta), theta' = omega, with the heading loop of eq. (31),
//! omega = K * wrap(U - theta), wrap to [-pi, pi). One step integrates dt with the midpoint
//! second-order Runge-Kutta method; since the right-hand side does not depend on x and y, the
//! midpoint needs one heading evaluation and one `sin_cos` per player per step.
//!
//! The arena rule ([`ArenaRule::Stay`], the paper's) leaves the position unchanged when a step
//! would leave the arena; the heading still turns. [`ArenaRule::Slide`] clamps each coordinate.
//!
//! ## Actions
//! One desired heading U per player slot (radians, any real number: only wrap(U - theta) is
//! used). Inactive players ignore theirs. A non-finite heading is refused by the caller that
//! received it (the server); inside the core it would be treated as "keep the heading".
//!
//! ## Observations
//! See [`observe`]: a guard sees the angle to the territory and the offset to the nearest active
//! invader (eqs. 4-5); an invader sees the angle to the territory and the offsets to its K
//! nearest guards, in slot order (eq. 6).
//!
//! ## Rewards
//! See [`observe`]: eq. (23) for invaders, eqs. (26)-(27) for guards, computed from the positions
//! before and after the step with the targets observed before it.
//!
//! ## Termination and truncation
//! An invader ends when it reaches the territory (distance to C_T at most R_T, checked first) or
//! when a guard is within R_C of it; the game terminates when no invader is active. The time limit
//! truncates the game. An invader's payoff is max(0, |I C_T| - R_T) when it ends (or at
//! truncation); the game's payoff is the mean over invaders. Invaders minimise it, guards
//! maximise it.

mod builtin;
pub mod observe;
mod scenario;

use std::f64::consts::{PI, TAU};

use nalgebra::Vector2;
use proto::{ArenaRule, Pose, Role};

pub use builtin::{BUILTIN, builtin};
pub use scenario::{
    InvalidScenario, MAX_OBSERVED_GUARDS, MAX_PLAYERS, MAX_RULES, MAX_STEPS, ResolveError, Scenario,
};

/// A 2-D point or vector.
pub type Vec2 = Vector2<f64>;

/// Wraps an angle to [-pi, pi).
#[inline]
pub fn wrap_angle(a: f64) -> f64 {
    if (-PI..PI).contains(&a) {
        return a;
    }
    let w = a - TAU * ((a + PI) / TAU).floor();
    // Rounding can land exactly on +pi; the interval is half-open.
    if w >= PI { w - TAU } else { w }
}

/// How one invader's game ended, or that it has not.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum InvaderFate {
    /// Still playing.
    Active,
    /// Reached the territory at `step`.
    Reached { step: u64 },
    /// Captured by the guard in slot `by` at `step`.
    Captured { step: u64, by: usize },
}

/// The game's overall outcome once it is over: the wire's enum, which the core uses as is.
pub use proto::Outcome;

/// What one step did to the episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StepResult {
    /// No invader is active: the episode is over by capture or arrival.
    pub terminated: bool,
    /// The time limit was reached with an invader still active.
    pub truncated: bool,
}

impl StepResult {
    pub fn done(self) -> bool {
        self.terminated || self.truncated
    }
}

/// One player's kinematic state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlayerState {
    pub pos: Vec2,
    pub heading: f64,
    /// False once an invader has ended; guards stay active.
    pub active: bool,
}

/// A game in progress. Construct with [`Game::new`], start with [`Game::reset`], advance with
/// [`Game::step`].
#[derive(Debug, Clone)]
pub struct Game {
    scenario: Scenario,
    players: Vec<PlayerState>,
    fates: Vec<InvaderFate>,
    step: u64,
    active_invaders: usize,
    obs: observe::Observer,
}

impl Game {
    /// A game at the scenario's test starts.
    pub fn new(scenario: Scenario) -> Self {
        let n = scenario.players().len();
        let obs = observe::Observer::new(&scenario);
        let mut game = Self {
            players: Vec::with_capacity(n),
            fates: vec![InvaderFate::Active; n],
            step: 0,
            active_invaders: 0,
            obs,
            scenario,
        };
        let starts: Vec<Pose> = game.scenario.players().iter().map(|p| p.start).collect();
        game.reset(&starts);
        game
    }

    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// Restarts the episode from the given poses, one per slot. Invaders that start inside the
    /// territory or within capture range end at once (check [`Game::is_over`]).
    pub fn reset(&mut self, starts: &[Pose]) {
        assert_eq!(
            starts.len(),
            self.scenario.players().len(),
            "one start per player"
        );
        self.players.clear();
        self.players.extend(starts.iter().map(|s| PlayerState {
            pos: Vec2::new(s.x, s.y),
            heading: wrap_angle(s.heading),
            active: true,
        }));
        self.fates.iter_mut().for_each(|f| *f = InvaderFate::Active);
        self.step = 0;
        self.active_invaders = self.scenario.invaders().len();
        self.resolve_events();
        self.obs.refresh(&self.scenario, &self.players);
    }

    /// Puts the game back in a state it was in: every player, every invader's fate and the
    /// steps taken (a copy of a game, rebuilt elsewhere). The events of that step were resolved
    /// when it was played, so nothing is resolved again.
    ///
    /// # Panics
    /// If there is not one player and one fate per slot.
    pub fn restore(&mut self, players: &[PlayerState], fates: &[InvaderFate], step: u64) {
        let n = self.scenario.players().len();
        assert!(
            players.len() == n && fates.len() == n,
            "one player and fate per slot"
        );
        self.players.clear();
        self.players.extend_from_slice(players);
        self.fates.copy_from_slice(fates);
        self.step = step;
        self.active_invaders = self
            .scenario
            .invaders()
            .iter()
            .filter(|&&i| self.players[i].active)
            .count();
        self.obs.refresh(&self.scenario, &self.players);
    }

    /// Restarts from the scenario's test starts.
    pub fn reset_to_test_starts(&mut self) {
        let starts: Vec<Pose> = self.scenario.players().iter().map(|p| p.start).collect();
        self.reset(&starts);
    }

    /// Advances one step of `dt` with one desired heading per slot.
    pub fn step(&mut self, headings: &[f64]) -> StepResult {
        debug_assert_eq!(headings.len(), self.players.len());
        if self.is_over() {
            return self.result();
        }
        self.obs.remember(&self.players);
        let spec = self.scenario.spec();
        let (dt, k) = (spec.dt, spec.steering_gain);
        let arena = spec.arena;
        let rule = spec.arena_rule;
        for (i, p) in self.players.iter_mut().enumerate() {
            if !p.active {
                continue;
            }
            let u = headings[i];
            let u = if u.is_finite() { u } else { p.heading };
            let speed = spec.players[i].speed;
            // Midpoint RK2: theta at the half step, then the full step with its derivative.
            let mid = p.heading + 0.5 * dt * k * wrap_angle(u - p.heading);
            let (s, c) = mid.sin_cos();
            let next = Vec2::new(p.pos.x + dt * speed * c, p.pos.y + dt * speed * s);
            p.heading = wrap_angle(p.heading + dt * k * wrap_angle(u - mid));
            let inside = next.x >= arena.x_min
                && next.x <= arena.x_max
                && next.y >= arena.y_min
                && next.y <= arena.y_max;
            if inside {
                p.pos = next;
            } else if rule == ArenaRule::Slide {
                p.pos = Vec2::new(
                    next.x.clamp(arena.x_min, arena.x_max),
                    next.y.clamp(arena.y_min, arena.y_max),
                );
            }
        }
        self.step += 1;
        self.resolve_events();
        self.obs.refresh(&self.scenario, &self.players);
        self.result()
    }

    /// Marks invaders that reached the territory or were captured at the current step.
    fn resolve_events(&mut self) {
        let spec = self.scenario.spec();
        let centre = Vec2::new(spec.territory.center[0], spec.territory.center[1]);
        let rt = spec.territory.radius;
        let rc2 = spec.capture_radius * spec.capture_radius;
        for &i in self.scenario.invaders() {
            if !self.players[i].active {
                continue;
            }
            let pos = self.players[i].pos;
            let fate = if (pos - centre).norm_squared() <= rt * rt {
                Some(InvaderFate::Reached { step: self.step })
            } else {
                self.scenario
                    .guards()
                    .iter()
                    .find(|&&g| (self.players[g].pos - pos).norm_squared() <= rc2)
                    .map(|&g| InvaderFate::Captured {
                        step: self.step,
                        by: g,
                    })
            };
            if let Some(f) = fate {
                self.fates[i] = f;
                self.players[i].active = false;
                self.active_invaders -= 1;
            }
        }
    }

    fn result(&self) -> StepResult {
        let terminated = self.active_invaders == 0;
        StepResult {
            terminated,
            truncated: !terminated && self.step >= self.scenario.max_steps(),
        }
    }

    /// True once the episode has terminated or been truncated.
    pub fn is_over(&self) -> bool {
        self.result().done()
    }

    pub fn players(&self) -> &[PlayerState] {
        &self.players
    }

    pub fn player(&self, slot: usize) -> &PlayerState {
        &self.players[slot]
    }

    /// Steps taken since the reset.
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// Game time in seconds since the reset.
    pub fn time(&self) -> f64 {
        self.step as f64 * self.scenario.spec().dt
    }

    /// The fate of the invader in `slot` (guards are always `Active`).
    pub fn fate(&self, slot: usize) -> InvaderFate {
        self.fates[slot]
    }

    /// Distance from the invader in `slot` to the territory's edge, 0 inside.
    pub fn invader_payoff(&self, slot: usize) -> f64 {
        let t = &self.scenario.spec().territory;
        let p = self.players[slot].pos;
        ((p - Vec2::new(t.center[0], t.center[1])).norm() - t.radius).max(0.0)
    }

    /// The team payoff: the mean of the invaders' payoffs (final once the game is over).
    pub fn payoff(&self) -> f64 {
        let inv = self.scenario.invaders();
        inv.iter().map(|&i| self.invader_payoff(i)).sum::<f64>() / inv.len() as f64
    }

    /// The outcome, once the game is over.
    pub fn outcome(&self) -> Option<Outcome> {
        let r = self.result();
        if r.truncated {
            return Some(Outcome::Timeout);
        }
        if !r.terminated {
            return None;
        }
        let inv = self.scenario.invaders();
        let captured = inv
            .iter()
            .filter(|&&i| matches!(self.fates[i], InvaderFate::Captured { .. }))
            .count();
        Some(match captured {
            0 => Outcome::Reached,
            c if c == inv.len() => Outcome::Captured,
            _ => Outcome::Mixed,
        })
    }

    /// What `slot` observes from now on, as its controller's inputs say (see [`observe`]); its
    /// observation is recomputed at once.
    pub fn observe_as(&mut self, slot: usize, sight: observe::Sight) {
        if self.obs.sight(slot) != sight {
            self.obs.observe_as(&self.scenario, slot, sight);
            self.obs.refresh(&self.scenario, &self.players);
        }
    }

    /// The world heading of a heading chosen in `slot`'s frame (see [`observe::Sight`]).
    #[inline]
    pub fn to_world(&self, slot: usize, u: f64) -> f64 {
        self.obs.to_world(slot, u)
    }

    /// A world heading in `slot`'s frame.
    #[inline]
    pub fn to_frame(&self, slot: usize, heading: f64) -> f64 {
        self.obs.to_frame(slot, heading)
    }

    /// The observation of `slot` at the current step (see [`observe`]).
    pub fn observation(&self, slot: usize) -> &[f64] {
        self.obs.observation(slot)
    }

    /// The instantaneous reward of `slot` for the last step (eqs. 23, 26-27).
    pub fn reward(&self, slot: usize) -> f64 {
        self.obs.reward(&self.scenario, &self.players, slot)
    }

    /// The role of `slot`.
    pub fn role(&self, slot: usize) -> Role {
        self.scenario.players()[slot].role
    }
}

#[cfg(test)]
mod tests;
