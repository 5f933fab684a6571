//! Who steers each slot, and a [`Match`] that runs a game with one controller per slot.
//!
//! The same `Match` serves a training epoch, a test epoch, a CLI evaluation and a live session
//! tick: ask every controller for its desired heading, step the game, let learning slots learn.
//! Pure code: a human's heading arrives as [`Controller::External`], set by the shell; no I/O.

use std::sync::atomic::{AtomicBool, Ordering};

use proto::Pose;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::apollonius::{Planner, straight_heading};
use crate::facl::{FaclAgent, Rates, StepEnd};
use crate::fuzzy::Activation;
use crate::game::{Game, InvaderFate, Outcome, PlayerState, StepResult, wrap_angle};

/// What drives one player slot.
#[derive(Debug, Clone)]
pub enum Controller {
    /// A fuzzy actor-critic controller; it learns (online FACL, exploring) when `learn` is set.
    Facl { agent: Box<FaclAgent>, learn: bool },
    /// The Apollonius-circle optimal policy.
    Apollonius,
    /// The naive baseline: straight for the territory (invader) or the nearest invader (guard).
    Straight,
    /// A heading set from outside, for example by a person; it holds until changed.
    External { heading: f64 },
}

impl Controller {
    pub fn facl(agent: FaclAgent, learn: bool) -> Self {
        Controller::Facl {
            agent: Box::new(agent),
            learn,
        }
    }

    /// Rules of a FACL controller's rule base; none for the others.
    pub fn rules(&self) -> Option<usize> {
        match self {
            Controller::Facl { agent, .. } => Some(agent.policy().rule_count()),
            _ => None,
        }
    }

    /// Bytes the controller holds on the heap: a FACL controller's agent and its policy's
    /// parameters; nothing for the others.
    pub fn heap_bytes(&self) -> usize {
        match self {
            Controller::Facl { agent, .. } => {
                std::mem::size_of::<FaclAgent>() + agent.policy().heap_bytes()
            }
            _ => 0,
        }
    }

    /// What plays the slot, in the one vocabulary of proto (an external slot is steered by a
    /// person or a bot: `human`).
    pub fn label(&self) -> proto::api::ControllerLabel {
        use proto::api::ControllerLabel as L;
        match self {
            Controller::Facl { learn: true, .. } => L::FaclLearning,
            Controller::Facl { learn: false, .. } => L::FaclFrozen,
            Controller::Apollonius => L::Apollonius,
            Controller::Straight => L::Straight,
            Controller::External { .. } => L::Human,
        }
    }
}

/// Work that was cancelled before it finished.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("the run was cancelled")]
pub struct Cancelled;

/// An episode in progress checks its cancellation flag every this many steps: often enough
/// that cancelling costs at most this many steps of work (a few milliseconds for the paper's
/// players, about 0.4 s for 64 Apollonius players), rarely enough that the check costs nothing.
pub const CANCEL_CHECK_STEPS: u64 = 1024;

/// The result of one finished episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeSummary {
    pub outcome: Outcome,
    pub payoff: f64,
    pub steps: u64,
    pub time: f64,
}

/// A recorded episode: one frame per step (the reset state first), `x, y, heading, active` per
/// slot, stored flat so recording allocates only when the buffer grows.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Trajectory {
    pub dt: f64,
    pub players: usize,
    /// Row-major frames: `[x, y, heading, active]` for each slot.
    pub data: Vec<f64>,
}

impl Trajectory {
    pub fn new(game: &Game) -> Self {
        let mut t = Self {
            dt: game.scenario().spec().dt,
            players: game.players().len(),
            data: Vec::new(),
        };
        t.push(game);
        t
    }

    pub fn push(&mut self, game: &Game) {
        for p in game.players() {
            self.data.extend_from_slice(&[
                p.pos.x,
                p.pos.y,
                p.heading,
                if p.active { 1.0 } else { 0.0 },
            ]);
        }
    }

    pub fn frames(&self) -> usize {
        if self.players == 0 {
            0
        } else {
            self.data.len() / (4 * self.players)
        }
    }

    /// `(x, y, heading, active)` of `slot` at frame `f`.
    pub fn at(&self, f: usize, slot: usize) -> (f64, f64, f64, bool) {
        let k = 4 * (f * self.players + slot);
        let d = &self.data[k..k + 4];
        (d[0], d[1], d[2], d[3] != 0.0)
    }

    /// The episode as a job's store keeps it, exactly.
    pub fn to_record(&self) -> proto::TrajectoryRecord {
        proto::TrajectoryRecord {
            dt: self.dt,
            players: self.players,
            data: self.data.clone(),
        }
    }
}

impl From<&proto::TrajectoryRecord> for Trajectory {
    fn from(r: &proto::TrajectoryRecord) -> Self {
        Trajectory {
            dt: r.dt,
            players: r.players,
            data: r.data.clone(),
        }
    }
}

/// A game plus one controller per slot.
#[derive(Debug, Clone)]
pub struct Match {
    game: Game,
    controllers: Vec<Controller>,
    planner: Planner,
    uses_planner: bool,
    headings: Vec<f64>,
    was_active: Vec<bool>,
    scratch: Activation,
    /// The teacher's weight in learning steps (0: none).
    teacher: f64,
}

impl Match {
    /// # Panics
    /// If there is not exactly one controller per slot.
    pub fn new(game: Game, controllers: Vec<Controller>) -> Self {
        assert_eq!(
            controllers.len(),
            game.players().len(),
            "one controller per slot"
        );
        let n = controllers.len();
        let mut m = Self {
            game,
            controllers,
            planner: Planner::new(),
            uses_planner: false,
            headings: vec![0.0; n],
            was_active: vec![true; n],
            scratch: Activation::default(),
            teacher: 0.0,
        };
        for slot in 0..n {
            m.fit_inputs(slot);
        }
        m.plan_if_needed();
        m.begin_agents();
        m
    }

    /// The game observes for `slot` what its controller takes as inputs (a FACL guard's policy
    /// may or may not have the distance input, or observe in the territory's frame, whatever
    /// the scenario's default).
    fn fit_inputs(&mut self, slot: usize) {
        if let Controller::Facl { agent, .. } = &self.controllers[slot] {
            let sight = agent.policy().sight();
            self.game.observe_as(slot, sight);
        }
    }

    /// Blends the Apollonius heading into every learning FACL slot's action with weight `w`
    /// from the next step on (0: none). See [`proto::TrainPlan::teacher`].
    pub fn set_teacher(&mut self, w: f64) {
        self.teacher = w;
        self.plan_if_needed();
    }

    /// The planner runs each step while some slot plays the Apollonius policy or a teacher
    /// blends its heading in.
    fn plan_if_needed(&mut self) {
        self.uses_planner = self.teacher > 0.0
            || self
                .controllers
                .iter()
                .any(|c| matches!(c, Controller::Apollonius));
    }

    /// The same match with `planner` for its Apollonius slots (for example
    /// [`Planner::full_scan`], to compare it with the default warm start).
    pub fn with_planner(mut self, planner: Planner) -> Self {
        self.planner = planner;
        self
    }

    pub fn game(&self) -> &Game {
        &self.game
    }

    pub fn controllers(&self) -> &[Controller] {
        &self.controllers
    }

    pub fn controller_mut(&mut self, slot: usize) -> &mut Controller {
        &mut self.controllers[slot]
    }

    /// Puts `controller` in `slot` until replaced again and returns the one it replaces (a
    /// training episode against another invader than the learner; see `train::TrainConfig::plan`).
    /// An agent put back keeps its weights; it begins again at the next reset.
    pub fn replace_controller(&mut self, slot: usize, controller: Controller) -> Controller {
        let old = std::mem::replace(&mut self.controllers[slot], controller);
        self.fit_inputs(slot);
        self.plan_if_needed();
        old
    }

    /// Takes the controllers back (for example to keep the learned policies).
    pub fn into_controllers(self) -> Vec<Controller> {
        self.controllers
    }

    /// Restarts from the given starts.
    pub fn reset(&mut self, starts: &[Pose]) {
        self.game.reset(starts);
        self.begin_agents();
    }

    /// Puts the game back in a state it was in ([`Game::restore`], which refuses a state of
    /// another shape); the FACL slots begin from what they observe there.
    pub fn put_back(
        &mut self,
        players: &[PlayerState],
        fates: &[InvaderFate],
        step: u64,
    ) -> Result<(), String> {
        self.game.restore(players, fates, step)?;
        self.begin_agents();
        Ok(())
    }

    /// Restarts from the scenario's test starts.
    pub fn reset_to_test_starts(&mut self) {
        self.game.reset_to_test_starts();
        self.begin_agents();
    }

    fn begin_agents(&mut self) {
        for (slot, c) in self.controllers.iter_mut().enumerate() {
            if let Controller::Facl { agent, .. } = c {
                agent.begin(self.game.observation(slot));
            }
        }
    }

    /// The heading each slot asked for at the last step.
    pub fn last_headings(&self) -> &[f64] {
        &self.headings
    }

    /// One step: every controller chooses, the game moves, and the FACL slots whose `learn` flag
    /// is set learn with `rates` (exploring with `rates.sigma`) when `learning` is true. Test
    /// episodes pass `learning = false`: every FACL slot then plays its greedy heading.
    pub fn step(&mut self, rates: &Rates, learning: bool, rng: &mut impl Rng) -> StepResult {
        if self.uses_planner {
            self.planner.plan(&self.game);
        }
        for slot in 0..self.controllers.len() {
            let p = self.game.player(slot);
            self.was_active[slot] = p.active;
            if !p.active {
                self.headings[slot] = p.heading;
                continue;
            }
            self.headings[slot] = match &mut self.controllers[slot] {
                Controller::Facl { agent, learn } => {
                    let taught = learning && *learn;
                    let sigma = if taught { rates.sigma } else { 0.0 };
                    let mut u = agent.act(sigma, rng);
                    if taught && self.teacher > 0.0 {
                        // In the slot's own frame: the played heading moves toward the
                        // teacher's, and the actor is pulled toward it by the same weight.
                        let a = self
                            .game
                            .to_frame(slot, self.planner.heading(&self.game, slot));
                        u += self.teacher * wrap_angle(a - u);
                        agent.imitate(a, rates.beta * self.teacher);
                    }
                    self.game.to_world(slot, u)
                }
                Controller::Apollonius => self.planner.heading(&self.game, slot),
                Controller::Straight => straight_heading(&self.game, slot),
                Controller::External { heading } => *heading,
            };
        }
        let r = self.game.step(&self.headings);
        for slot in 0..self.controllers.len() {
            if !self.was_active[slot] {
                continue;
            }
            if let Controller::Facl { agent, learn } = &mut self.controllers[slot] {
                let obs = self.game.observation(slot);
                if learning && *learn {
                    let end = if !self.game.player(slot).active || r.terminated {
                        StepEnd::Terminal
                    } else if r.truncated {
                        StepEnd::Truncated
                    } else {
                        StepEnd::Continue
                    };
                    agent.learn(rates, self.game.reward(slot), obs, end);
                } else {
                    agent.observe(obs);
                }
            }
        }
        r
    }

    /// Plays the episode from the current state to its end.
    pub fn run(
        &mut self,
        rates: &Rates,
        learning: bool,
        rng: &mut impl Rng,
        trace: Option<&mut Trajectory>,
    ) -> EpisodeSummary {
        let never = AtomicBool::new(false);
        match self.run_cancellable(rates, learning, rng, trace, &never) {
            Ok(s) => s,
            Err(Cancelled) => unreachable!("nothing sets the flag"),
        }
    }

    /// As [`Match::run`], checking `cancel` every [`CANCEL_CHECK_STEPS`] steps (and before the
    /// first): an episode of any length stops soon after the flag is set.
    pub fn run_cancellable(
        &mut self,
        rates: &Rates,
        learning: bool,
        rng: &mut impl Rng,
        mut trace: Option<&mut Trajectory>,
        cancel: &AtomicBool,
    ) -> Result<EpisodeSummary, Cancelled> {
        let mut n = 0u64;
        while !self.game.is_over() {
            if n.is_multiple_of(CANCEL_CHECK_STEPS) && cancel.load(Ordering::Relaxed) {
                return Err(Cancelled);
            }
            n += 1;
            self.step(rates, learning, rng);
            if let Some(t) = trace.as_deref_mut() {
                t.push(&self.game);
            }
        }
        Ok(self.summary().expect("the episode is over"))
    }

    /// The summary once the game is over.
    pub fn summary(&self) -> Option<EpisodeSummary> {
        let outcome = self.game.outcome()?;
        Some(EpisodeSummary {
            outcome,
            payoff: self.game.payoff(),
            steps: self.game.steps(),
            time: self.game.time(),
        })
    }

    /// For each FACL slot, whether the linear average of its firing consequents points more than
    /// a quarter turn away from their circular mean (the wrap trap of DESIGN.md section 2).
    pub fn wrap_disagreements(&mut self, out: &mut [bool]) {
        for (slot, c) in self.controllers.iter().enumerate() {
            out[slot] = false;
            if let Controller::Facl { agent, .. } = c {
                let policy = agent.policy();
                policy
                    .rule_base()
                    .activate(self.game.observation(slot), &mut self.scratch);
                let linear = self.scratch.dot_pair(policy.params()).0;
                let (mut s, mut co) = (0.0, 0.0);
                for (r, w) in self.scratch.iter() {
                    let (a, b) = policy.actor(r).sin_cos();
                    s += w * a;
                    co += w * b;
                }
                if s.hypot(co) > 1e-9 {
                    out[slot] =
                        wrap_angle(linear - s.atan2(co)).abs() > std::f64::consts::FRAC_PI_2;
                }
            }
        }
    }
}

/// The payoff of optimal play: every slot plays the Apollonius policy from `starts`.
pub fn optimal_episode(
    game: &Game,
    starts: &[Pose],
    trace: Option<&mut Trajectory>,
) -> EpisodeSummary {
    let never = AtomicBool::new(false);
    match optimal_episode_cancellable(game, starts, trace, &never) {
        Ok(s) => s,
        Err(Cancelled) => unreachable!("nothing sets the flag"),
    }
}

/// As [`optimal_episode`], stopping early once `cancel` is set.
pub fn optimal_episode_cancellable(
    game: &Game,
    starts: &[Pose],
    trace: Option<&mut Trajectory>,
    cancel: &AtomicBool,
) -> Result<EpisodeSummary, Cancelled> {
    let mut g = game.clone();
    g.reset(starts);
    let controllers = vec![Controller::Apollonius; g.players().len()];
    let mut m = Match::new(g, controllers);
    let rates = Rates::frozen();
    // The Apollonius policy draws no random numbers; any generator will do.
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    m.run_cancellable(&rates, false, &mut rng, trace, cancel)
}

mod snapshot;

pub use snapshot::{RestoreError, rng_restore, rng_snapshot};

#[cfg(test)]
mod tests;
