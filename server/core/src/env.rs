//! The game as a learning environment, in the shape of Gymnasium's and PettingZoo's APIs: the
//! caller steers some slots (the learners) with one heading each, the core's controllers steer
//! the others, and each step answers observations, rewards, termination and truncation.
//!
//! This is what the Python package (`python/`) binds: it owns the conversion to numpy and the
//! GIL, and nothing of the game. A [`Batch`] steps many games in one call, on rayon's pool,
//! resetting each game that ends.
//!
//! ## Actions
//! One desired heading per learner, in radians, in the learner's frame: the world frame for the
//! paper's inputs and the whole state, the territory's frame (turned back by
//! [`Game::to_world`]) when the scenario's `facl.frame` is `territory`. A heading that is NaN or
//! infinite is refused ([`EnvError::NonFinite`]) before anything moves.
//!
//! ## Observations
//! [`Observation::Inputs`]: each learner's controller inputs as the scenario's `facl` settings
//! define them (the paper's eqs. 4-6 by default; [`observe`](crate::game::observe)).
//! [`Observation::State`]: the whole state, `x, y, heading, active` of every slot in slot
//! order, the same for every learner.
//!
//! ## Rewards
//! [`Rewards::Paper`]: the instantaneous rewards of eqs. (23) and (26)-(27). [`Rewards::Payoff`]:
//! nothing until an end; then an invader gets minus its payoff when it ends, and every guard the
//! team payoff when the game ends (guards maximise it, invaders minimise it).
//!
//! ## Termination and truncation
//! [`EpisodeEnd::Game`]: the episode is the game, over when no invader is left (terminated) or at
//! the time limit (truncated). [`EpisodeEnd::Learners`]: the episode also ends, terminated, once
//! every learner has stopped (an invader captured or arrived) while others play on; its
//! [`Ending`] then tells the learners' outcome. A [`Batch`] resets a game when its episode ends.
//!
//! ## Starts
//! Each reset draws the next start from the [`Starts`] of the environment ([`Start`]:
//! the scenario's test start, the training regions as training draws them, or across the arena
//! as `territory eval --starts-from arena` does); a seed restarts the draws.

use proto::Pose;
use proto::Start;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::apollonius::Planner;
use crate::facl::Rates;
use crate::game::observe::{Sight, input_bounds};
use std::f64::consts::PI;

use crate::game::{Game, InvaderFate, Outcome, PlayerState, Scenario, StepResult, wrap_angle};
use crate::policies::{Controller, Match};
use crate::train::starts::Starts;

/// What a learner observes, how it is rewarded and when its episode ends: the wire's words,
/// which the core uses as they are.
pub use proto::env::{EpisodeEnd, Observation, Rewards};

/// How an environment is set up: who learns, what they observe, how they are rewarded, where
/// games start and when an episode ends.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EnvConfig {
    /// The slots the caller steers, in the order of its action arrays.
    pub learners: Vec<usize>,
    pub observation: Observation,
    pub rewards: Rewards,
    pub start: Start,
    pub ends: EpisodeEnd,
    pub decisions: Decisions,
}

/// How a learner's action becomes the game's: for how many steps of the physics one action
/// holds, and what its number means. The physics is the same whatever these are.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Decisions {
    /// Steps of the physics (each `dt`) an action is held for; its rewards are their sum
    /// (at least 1).
    pub steps: u32,
    pub action: Action,
}

impl Default for Decisions {
    fn default() -> Self {
        Self {
            steps: 1,
            action: Action::Heading,
        }
    }
}

/// What a learner's action says.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Action {
    /// The desired heading in the learner's frame, radians (eq. 31's U): the paper's.
    #[default]
    Heading,
    /// A turn: `a` in [-1, 1] (clamped) asks for the heading `theta + a pi`, so that the
    /// steering turns at `K a pi` whatever the heading; no action is next to its opposite, as
    /// a heading of pi is next to one of -pi.
    Turn,
}

/// An environment that cannot be made, or a step that cannot be taken.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EnvError {
    /// A learner slot the scenario does not have, or named twice.
    #[error("learner slot {slot}: {reason}")]
    Learner { slot: usize, reason: String },
    /// Not one controller per slot.
    #[error("{given} controllers for {slots} slots")]
    Controllers { given: usize, slots: usize },
    /// Not one action per learner.
    #[error("{given} actions for {learners} learners")]
    Actions { given: usize, learners: usize },
    /// A heading that is NaN or infinite.
    #[error("the heading of learner {learner} (slot {slot}) is {value}, not a finite number")]
    NonFinite {
        learner: usize,
        slot: usize,
        value: f64,
    },
    /// An action held for no step.
    #[error("decision_steps: at least 1")]
    Decisions,
    /// A state to restore that is not one of this environment's games.
    #[error("not a state of this environment: {0}")]
    State(String),
}

/// An environment's state between two steps, as plain values. With its scenario, controllers
/// and config (which make a new [`Env`]) it is everything [`Env::restore`] needs for the
/// rebuilt environment to play on exactly as this one does: the game, this game's start, and
/// where the draws of the next starts are. The planners are not in it: their warm start
/// changes how fast they find the optimum, never the optimum (`apollonius::warm`).
#[derive(Debug, Clone, PartialEq)]
pub struct EnvState {
    pub players: Vec<PlayerState>,
    pub fates: Vec<InvaderFate>,
    pub steps: u64,
    pub start: Vec<Pose>,
    /// Whether each slot was active before the last step (the last step's rewards).
    pub was_active: Vec<bool>,
    /// The start the next games are drawn from, the generator's seed and its position.
    pub draws: (Start, [u8; 32], u128),
}

/// How an episode of an environment ended: what [`Env::ending`] reports once it is over. The
/// outcome is the game's when the game is over; when the learners stopped first
/// ([`EpisodeEnd::Learners`]), it is the learner invaders' (all captured, all arrived, or
/// mixed), and the payoff the team payoff at that step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ending {
    pub outcome: Outcome,
    pub payoff: f64,
    pub steps: u64,
}

/// One game with learners and the core's controllers.
#[derive(Debug, Clone)]
pub struct Env {
    m: Match,
    config: EnvConfig,
    starts: Starts,
    start: Vec<Pose>,
    /// The planner of [`Env::optimal_actions`] (the match has its own for Apollonius slots).
    planner: Planner,
    rates: Rates,
    /// Never drawn from: nothing explores outside training.
    rng: ChaCha8Rng,
    /// Whether each slot was active before the last step of the physics.
    was_active: Vec<bool>,
    /// Each learner's reward for the last step (summed over its decision's steps).
    rewards: Vec<f64>,
}

impl Env {
    /// An environment over `scenario` with one controller per slot; the learners' controllers
    /// are replaced by headings the caller sets. Its first game starts at the first draw of
    /// `seed`.
    pub fn new(
        scenario: Scenario,
        mut controllers: Vec<Controller>,
        config: EnvConfig,
        seed: u64,
    ) -> Result<Self, EnvError> {
        let n = scenario.players().len();
        if controllers.len() != n {
            return Err(EnvError::Controllers {
                given: controllers.len(),
                slots: n,
            });
        }
        for (k, &slot) in config.learners.iter().enumerate() {
            let reason = if slot >= n {
                format!("the scenario has slots 0 to {}", n - 1)
            } else if config.learners[..k].contains(&slot) {
                "named twice".to_owned()
            } else {
                continue;
            };
            return Err(EnvError::Learner { slot, reason });
        }
        for &slot in &config.learners {
            controllers[slot] = Controller::External {
                heading: scenario.players()[slot].start.heading,
            };
        }
        if config.decisions.steps == 0 {
            return Err(EnvError::Decisions);
        }
        let l = config.learners.len();
        let starts = Starts::new(&scenario, config.start, seed);
        let rates = Rates::frozen();
        let m = Match::new(Game::new(scenario), controllers);
        let mut env = Self {
            m,
            config,
            starts,
            start: Vec::new(),
            planner: Planner::new(),
            rates,
            rng: ChaCha8Rng::seed_from_u64(0),
            was_active: vec![true; n],
            rewards: vec![0.0; l],
        };
        env.reset(None);
        Ok(env)
    }

    pub fn game(&self) -> &Game {
        self.m.game()
    }

    pub fn config(&self) -> &EnvConfig {
        &self.config
    }

    pub fn learners(&self) -> &[usize] {
        &self.config.learners
    }

    /// The current game's start, one pose per slot.
    pub fn start(&self) -> &[Pose] {
        &self.start
    }

    /// Starts the next game: the next draw of the starts, or the first draw of `seed`.
    pub fn reset(&mut self, seed: Option<u64>) {
        if let Some(seed) = seed {
            self.starts = Starts::new(self.m.game().scenario(), self.config.start, seed);
        }
        self.start = self.starts.draw();
        self.m.reset(&self.start);
        self.planner = Planner::new();
        self.was_active.iter_mut().for_each(|a| *a = true);
        self.rewards.iter_mut().for_each(|r| *r = 0.0);
    }

    /// This environment's state now (see [`EnvState`]).
    pub fn state(&self) -> EnvState {
        let g = self.m.game();
        EnvState {
            players: g.players().to_vec(),
            fates: (0..g.players().len()).map(|s| g.fate(s)).collect(),
            steps: g.steps(),
            start: self.start.clone(),
            was_active: self.was_active.clone(),
            draws: self.starts.position(),
        }
    }

    /// Puts this environment in `state`, one of an environment of the same scenario,
    /// controllers and config; refuses, changing nothing, a state of another number of slots,
    /// a pose that is not finite numbers, a guard inactive or an invader's fate that is not its
    /// activity's.
    pub fn restore(&mut self, state: &EnvState) -> Result<(), EnvError> {
        self.check_state(state).map_err(EnvError::State)?;
        self.m
            .put_back(&state.players, &state.fates, state.steps)
            .map_err(EnvError::State)?;
        self.start.clone_from(&state.start);
        self.was_active.clone_from(&state.was_active);
        let (from, seed, pos) = state.draws;
        self.config.start = from;
        self.starts.resume(from, seed, pos);
        self.planner = Planner::new();
        self.rewards.iter_mut().for_each(|r| *r = 0.0);
        Ok(())
    }

    fn check_state(&self, state: &EnvState) -> Result<(), String> {
        let g = self.m.game();
        let n = g.players().len();
        let lens = [
            state.players.len(),
            state.fates.len(),
            state.start.len(),
            state.was_active.len(),
        ];
        if lens.iter().any(|&l| l != n) {
            return Err(format!(
                "{lens:?} players, fates, starts and activities for {n} slots"
            ));
        }
        let finite = |x: f64, y: f64, h: f64| x.is_finite() && y.is_finite() && h.is_finite();
        for (slot, (p, f)) in state.players.iter().zip(&state.fates).enumerate() {
            let fits = match g.role(slot) {
                proto::Role::Guard => p.active && *f == InvaderFate::Active,
                proto::Role::Invader => p.active == (*f == InvaderFate::Active),
            };
            if !finite(p.pos.x, p.pos.y, p.heading) || !fits {
                return Err(format!("slot {slot}: {p:?} with fate {f:?}"));
            }
        }
        if let Some(i) = state
            .start
            .iter()
            .position(|p| !finite(p.x, p.y, p.heading))
        {
            return Err(format!("slot {i}: a start that is not finite numbers"));
        }
        Ok(())
    }

    /// Where the next games start; the draws go on from where they were (a seed at the next
    /// reset restarts them).
    pub fn set_start(&mut self, start: Start) {
        self.config.start = start;
        self.starts.draw_from(start);
    }

    /// Puts the game at `poses`, one per slot, every player active (a live game's state, say,
    /// to observe it as a learner would); an invader already inside the territory or within
    /// capture range ends at once.
    pub fn place(&mut self, poses: &[Pose]) {
        self.m.reset(poses);
        self.was_active.iter_mut().for_each(|a| *a = true);
        self.rewards.iter_mut().for_each(|r| *r = 0.0);
    }

    /// One step with one heading per learner (in its frame). Refuses, before anything moves, a
    /// heading that is not a finite number. An episode that is over does not move, and rewards
    /// nothing; it terminated or was truncated as its [`Env::ending`] says.
    pub fn step(&mut self, actions: &[f64]) -> Result<StepResult, EnvError> {
        let learners = &self.config.learners;
        if actions.len() != learners.len() {
            return Err(EnvError::Actions {
                given: actions.len(),
                learners: learners.len(),
            });
        }
        if let Some((k, &value)) = actions.iter().enumerate().find(|(_, a)| !a.is_finite()) {
            return Err(EnvError::NonFinite {
                learner: k,
                slot: learners[k],
                value,
            });
        }
        self.rewards.iter_mut().for_each(|r| *r = 0.0);
        if self.is_over() {
            self.was_active.iter_mut().for_each(|a| *a = false);
        }
        for _ in 0..self.config.decisions.steps {
            if self.is_over() {
                break;
            }
            for (&slot, &a) in self.config.learners.iter().zip(actions) {
                let heading = self.action_to_world(slot, a);
                *self.m.controller_mut(slot) = Controller::External { heading };
            }
            for (slot, p) in self.m.game().players().iter().enumerate() {
                self.was_active[slot] = p.active;
            }
            self.m.step(&self.rates, false, &mut self.rng);
            for k in 0..self.rewards.len() {
                self.rewards[k] += self.reward_now(k);
            }
        }
        let truncated = self.ending().map(|e| e.outcome == Outcome::Timeout);
        Ok(StepResult {
            terminated: truncated == Some(false),
            truncated: truncated == Some(true),
        })
    }

    /// How the episode ended, once it is over (by the rule of the config's `ends`).
    pub fn ending(&self) -> Option<Ending> {
        if let Some(s) = self.m.summary() {
            return Some(Ending {
                outcome: s.outcome,
                payoff: s.payoff,
                steps: s.steps,
            });
        }
        let outcome = self.learners_outcome()?;
        let g = self.m.game();
        Some(Ending {
            outcome,
            payoff: g.payoff(),
            steps: g.steps(),
        })
    }

    /// Under [`EpisodeEnd::Learners`], once every learner has stopped, how the learner invaders
    /// ended.
    fn learners_outcome(&self) -> Option<Outcome> {
        let g = self.m.game();
        let learners = &self.config.learners;
        if self.config.ends != EpisodeEnd::Learners || learners.iter().any(|&s| g.player(s).active)
        {
            return None;
        }
        let fates = learners.iter().map(|&s| g.fate(s));
        let captured = fates
            .clone()
            .filter(|f| matches!(f, InvaderFate::Captured { .. }))
            .count();
        let reached = fates
            .filter(|f| matches!(f, InvaderFate::Reached { .. }))
            .count();
        Some(match (captured, reached) {
            (_, 0) => Outcome::Captured,
            (0, _) => Outcome::Reached,
            _ => Outcome::Mixed,
        })
    }

    /// Whether the episode is over (by the rule of the config's `ends`).
    pub fn is_over(&self) -> bool {
        self.m.game().is_over() || self.learners_outcome().is_some()
    }

    /// Whether the learner `k` plays on (an invader stops when it ends; everyone when the
    /// episode is over).
    pub fn is_live(&self, k: usize) -> bool {
        !self.is_over() && self.m.game().player(self.config.learners[k]).active
    }

    /// How many numbers learner `k` observes.
    pub fn observation_len(&self, k: usize) -> usize {
        let g = self.m.game();
        match self.config.observation {
            Observation::Inputs => g.observation(self.config.learners[k]).len(),
            Observation::State => 4 * g.players().len(),
        }
    }

    /// The range of each number learner `k` observes, `(low, high)`.
    pub fn observation_bounds(&self, k: usize) -> (Vec<f64>, Vec<f64>) {
        let g = self.m.game();
        match self.config.observation {
            Observation::Inputs => {
                let slot = self.config.learners[k];
                let sight = self.sight(slot);
                input_bounds(g.scenario(), g.role(slot), sight)
            }
            Observation::State => {
                let a = g.scenario().spec().arena;
                let (mut lo, mut hi) = (Vec::new(), Vec::new());
                for _ in g.players() {
                    lo.extend([a.x_min, a.y_min, -PI, 0.0]);
                    hi.extend([a.x_max, a.y_max, PI, 1.0]);
                }
                (lo, hi)
            }
        }
    }

    fn sight(&self, slot: usize) -> Sight {
        let g = self.m.game();
        Sight::of_scenario(g.scenario(), g.role(slot))
    }

    /// Writes what learner `k` observes now into `out` (at least [`Env::observation_len`] long).
    pub fn observe(&self, k: usize, out: &mut [f64]) {
        let g = self.m.game();
        match self.config.observation {
            Observation::Inputs => {
                let obs = g.observation(self.config.learners[k]);
                out[..obs.len()].copy_from_slice(obs);
            }
            Observation::State => self.write_state(out),
        }
    }

    /// Every learner's observation into `out`, one row of `width` numbers each, zero-padded.
    pub fn observe_all(&self, width: usize, out: &mut [f64]) {
        out.iter_mut().for_each(|x| *x = 0.0);
        for (k, row) in out.chunks_exact_mut(width.max(1)).enumerate() {
            if k < self.learners().len() {
                self.observe(k, row);
            }
        }
    }

    /// The whole state into `out` (at least 4 numbers a slot): `x, y, heading, active` of every
    /// slot in slot order.
    pub fn write_state(&self, out: &mut [f64]) {
        for (chunk, p) in out.chunks_exact_mut(4).zip(self.m.game().players()) {
            chunk.copy_from_slice(&[
                p.pos.x,
                p.pos.y,
                p.heading,
                if p.active { 1.0 } else { 0.0 },
            ]);
        }
    }

    /// The reward of learner `k` for the last step, summed over the steps of the physics it
    /// held (0 for a learner that had already ended).
    pub fn reward(&self, k: usize) -> f64 {
        self.rewards[k]
    }

    /// Learner `k`'s reward for the last step of the physics.
    fn reward_now(&self, k: usize) -> f64 {
        let slot = self.config.learners[k];
        if !self.was_active[slot] {
            return 0.0;
        }
        let g = self.m.game();
        match self.config.rewards {
            Rewards::Paper => g.reward(slot),
            Rewards::Payoff => match g.role(slot) {
                proto::Role::Invader if !g.player(slot).active || g.is_over() => {
                    -g.invader_payoff(slot)
                }
                proto::Role::Guard if g.is_over() => g.payoff(),
                _ => 0.0,
            },
        }
    }

    /// The Apollonius heading of every learner, in its frame (an inactive learner's: its
    /// heading), into `out`: the action optimal play takes now.
    pub fn optimal_actions(&mut self, out: &mut [f64]) {
        let g = self.m.game();
        self.planner.plan(g);
        for (o, &slot) in out.iter_mut().zip(&self.config.learners) {
            let p = g.player(slot);
            let world = if p.active {
                self.planner.heading(g, slot)
            } else {
                p.heading
            };
            *o = match self.config.decisions.action {
                Action::Heading => self.heading_to_frame(slot, world),
                Action::Turn => wrap_angle(world - p.heading) / PI,
            };
        }
    }

    /// The world heading a learner's action asks for.
    fn action_to_world(&self, slot: usize, a: f64) -> f64 {
        match self.config.decisions.action {
            Action::Heading => self.heading_to_world(slot, a),
            Action::Turn => self.m.game().player(slot).heading + a.clamp(-1.0, 1.0) * PI,
        }
    }

    fn heading_to_world(&self, slot: usize, a: f64) -> f64 {
        match self.config.observation {
            Observation::Inputs => self.m.game().to_world(slot, a),
            Observation::State => a,
        }
    }

    fn heading_to_frame(&self, slot: usize, heading: f64) -> f64 {
        match self.config.observation {
            Observation::Inputs if matches!(self.sight(slot), Sight::Territory(_)) => {
                self.m.game().to_frame(slot, heading)
            }
            _ => heading,
        }
    }
}

/// What a [`Batch`] step writes, one row per game: observations (`learners x width` numbers a
/// game, an observation shorter than the widest padded with zeros), one reward per learner, and
/// per game whether it terminated or was truncated; for a game that ended at this step, its last
/// observations (before the reset) and its payoff and outcome (NaN and `None` otherwise).
pub struct BatchOut<'a> {
    pub observations: &'a mut [f64],
    pub rewards: &'a mut [f64],
    pub terminated: &'a mut [bool],
    pub truncated: &'a mut [bool],
    pub final_observations: &'a mut [f64],
    pub payoffs: &'a mut [f64],
    pub outcomes: &'a mut [Option<Outcome>],
    /// The steps of an episode that ended at this step (0 for the others).
    pub steps: &'a mut [u64],
}

/// One game's rows of a [`BatchOut`].
struct GameOut<'a> {
    observations: &'a mut [f64],
    rewards: &'a mut [f64],
    terminated: &'a mut bool,
    truncated: &'a mut bool,
    final_observations: &'a mut [f64],
    payoff: &'a mut f64,
    outcome: &'a mut Option<Outcome>,
    steps: &'a mut u64,
}

/// When a [`Batch`] resets a game whose episode ended: Gymnasium's autoreset modes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Autoreset {
    /// At the next step (Gymnasium's default): the step that ends an episode answers its last
    /// observation (in the final observations too); the next step resets the game instead of
    /// stepping it, ignores its actions and answers the next game's first observation, with
    /// rewards 0, neither terminated nor truncated.
    #[default]
    NextStep,
    /// At the step that ends it: that step answers the next game's first observation, its last
    /// one in the final observations.
    SameStep,
}

/// One game's part of a [`Batch::step`] (its actions checked).
fn step_game(e: &mut Env, actions: &[f64], mode: Autoreset, width: usize, out: GameOut<'_>) {
    if mode == Autoreset::NextStep && e.is_over() {
        e.reset(None);
        out.rewards.iter_mut().for_each(|r| *r = 0.0);
        (*out.terminated, *out.truncated) = (false, false);
        (*out.payoff, *out.outcome, *out.steps) = (f64::NAN, None, 0);
        e.observe_all(width, out.observations);
        return;
    }
    let r = e.step(actions).expect("actions were checked");
    for (k, rew) in out.rewards.iter_mut().enumerate() {
        *rew = e.reward(k);
    }
    (*out.terminated, *out.truncated) = (r.terminated, r.truncated);
    match e.ending() {
        Some(end) => {
            e.observe_all(width, out.final_observations);
            (*out.payoff, *out.outcome, *out.steps) = (end.payoff, Some(end.outcome), end.steps);
            if mode == Autoreset::SameStep {
                e.reset(None);
            }
        }
        None => (*out.payoff, *out.outcome, *out.steps) = (f64::NAN, None, 0),
    }
    e.observe_all(width, out.observations);
}

/// Many games of one environment, stepped together, each reset when its episode has ended, at
/// the next step or at the same one ([`Autoreset`]).
#[derive(Debug, Clone)]
pub struct Batch {
    envs: Vec<Env>,
    width: usize,
    autoreset: Autoreset,
}

impl Batch {
    /// One game per seed; game `i`'s starts are drawn from `seeds[i]` (the caller derives them:
    /// the Python package spawns them from one seed with numpy's `SeedSequence`, so that two
    /// seeds share no game).
    pub fn new(
        scenario: Scenario,
        controllers: Vec<Controller>,
        config: EnvConfig,
        seeds: &[u64],
    ) -> Result<Self, EnvError> {
        let first = Env::new(
            scenario,
            controllers,
            config,
            seeds.first().copied().unwrap_or(0),
        )?;
        let width = (0..first.learners().len())
            .map(|k| first.observation_len(k))
            .max()
            .unwrap_or(0);
        let mut envs = Vec::with_capacity(seeds.len());
        for &seed in seeds {
            let mut e = first.clone();
            e.reset(Some(seed));
            envs.push(e);
        }
        Ok(Self {
            envs,
            width,
            autoreset: Autoreset::default(),
        })
    }

    /// The same games, reset by `mode` when their episodes end.
    pub fn with_autoreset(mut self, mode: Autoreset) -> Self {
        self.autoreset = mode;
        self
    }

    pub fn autoreset(&self) -> Autoreset {
        self.autoreset
    }

    pub fn len(&self) -> usize {
        self.envs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    /// The numbers of one learner's observation row (the widest learner's).
    pub fn width(&self) -> usize {
        self.width
    }

    pub fn learners(&self) -> usize {
        self.envs.first().map_or(0, |e| e.learners().len())
    }

    pub fn env(&self, i: usize) -> &Env {
        &self.envs[i]
    }

    /// Puts game `i` in `state` ([`Env::restore`]).
    pub fn restore(&mut self, i: usize, state: &EnvState) -> Result<(), EnvError> {
        self.envs[i].restore(state)
    }

    /// Resets every game, game `i` at the first draw of `seeds[i]` (without seeds, at its next
    /// draw), and writes the observations.
    ///
    /// # Panics
    /// If there are seeds but not one a game.
    pub fn reset(&mut self, seeds: Option<&[u64]>, observations: &mut [f64]) {
        if let Some(seeds) = seeds {
            assert_eq!(seeds.len(), self.envs.len(), "one seed a game");
        }
        let row = self.learners() * self.width;
        let width = self.width;
        self.envs
            .par_iter_mut()
            .zip(observations.par_chunks_mut(row.max(1)))
            .enumerate()
            .for_each(|(i, (e, obs))| {
                e.reset(seeds.map(|s| s[i]));
                e.observe_all(width, obs);
            });
    }

    /// Checks every game's actions (`learners` a game, row after row), then steps every game in
    /// parallel on the current rayon pool and writes `out`.
    pub fn step(&mut self, actions: &[f64], out: BatchOut<'_>) -> Result<(), (usize, EnvError)> {
        let l = self.learners();
        if actions.len() != l * self.envs.len() {
            return Err((
                0,
                EnvError::Actions {
                    given: actions.len(),
                    learners: l * self.envs.len(),
                },
            ));
        }
        if let Some(i) = actions.iter().position(|a| !a.is_finite()) {
            let (game, k) = (i / l.max(1), i % l.max(1));
            return Err((
                game,
                EnvError::NonFinite {
                    learner: k,
                    slot: self.envs[game].learners()[k],
                    value: actions[i],
                },
            ));
        }
        let (width, row, mode) = (self.width, l * self.width, self.autoreset);
        // Games are small (a step is some hundreds of nanoseconds): hand rayon chunks of them,
        // not one game a task.
        let chunk = 64;
        self.envs
            .par_chunks_mut(chunk)
            .zip(actions.par_chunks(chunk * l.max(1)))
            .zip(out.observations.par_chunks_mut(chunk * row.max(1)))
            .zip(out.rewards.par_chunks_mut(chunk * l.max(1)))
            .zip(out.terminated.par_chunks_mut(chunk))
            .zip(out.truncated.par_chunks_mut(chunk))
            .zip(out.final_observations.par_chunks_mut(chunk * row.max(1)))
            .zip(out.payoffs.par_chunks_mut(chunk))
            .zip(out.outcomes.par_chunks_mut(chunk))
            .zip(out.steps.par_chunks_mut(chunk))
            .for_each(
                |(((((((((envs, a), obs), rew), term), trunc), fin), pay), outc), steps)| {
                    for (j, e) in envs.iter_mut().enumerate() {
                        let game = GameOut {
                            observations: &mut obs[j * row..(j + 1) * row],
                            rewards: &mut rew[j * l..(j + 1) * l],
                            terminated: &mut term[j],
                            truncated: &mut trunc[j],
                            final_observations: &mut fin[j * row..(j + 1) * row],
                            payoff: &mut pay[j],
                            outcome: &mut outc[j],
                            steps: &mut steps[j],
                        };
                        step_game(e, &a[j * l..(j + 1) * l], mode, width, game);
                    }
                },
            );
        Ok(())
    }

    /// The Apollonius action of every learner of every game, row after row.
    pub fn optimal_actions(&mut self, out: &mut [f64]) {
        let l = self.learners().max(1);
        self.envs
            .par_iter_mut()
            .zip(out.par_chunks_mut(l))
            .for_each(|(e, o)| e.optimal_actions(o));
    }
}

#[cfg(test)]
mod tests;
