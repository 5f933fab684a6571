//! The Train-Test algorithm (Algorithm 2, section 5).
//!
//! A trial starts every learning slot from W = 0, zeta = 0 and runs `epochs` epochs; an epoch is
//! a training episode from random starts drawn uniformly in each player's training region (learning
//! and exploring, with the rates of that epoch), then a test episode from the fixed test starts
//! with learning and exploration off, whose payoff is recorded. Trials are independent and run in
//! parallel on rayon's pool; trial p draws from ChaCha8 seeded with the run's seed on stream p, so
//! the numbers do not depend on the number of threads or the order trials finish in.
//!
//! Pure code: progress goes out through a callback and cancellation comes in through a flag,
//! checked between epochs and every [`crate::policies::CANCEL_CHECK_STEPS`] steps inside an
//! episode, so a cancelled run stops promptly however long its episodes are; no I/O, no clock.

pub mod eval;
pub mod ladder;
pub mod starts;

use std::sync::atomic::{AtomicBool, Ordering};

use proto::{Opponent, OutcomeCounts, Pose, TrainPlan, TrainSummary};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::facl::{FaclAgent, FaclPolicy, Rates};
use crate::game::{Game, Outcome, Scenario};
use crate::policies::{
    CANCEL_CHECK_STEPS, Controller, EpisodeSummary, Match, Trajectory, optimal_episode_cancellable,
};

/// How one slot plays during training.
#[derive(Debug, Clone)]
pub enum SlotSetup {
    /// Learns with FACL, from zeros or from a given policy.
    Learn { init: Option<FaclPolicy> },
    /// Plays a fixed FACL policy without learning.
    Frozen(FaclPolicy),
    /// Plays the Apollonius optimal policy.
    Apollonius,
    /// Plays the straight-line baseline.
    Straight,
    /// Steered from outside (a person in a live session); never in training.
    Human,
}

/// A controller that does not fit the slot it was given for.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("slot {slot} ({role}): {reason}")]
pub struct SlotMismatch {
    pub slot: usize,
    pub role: &'static str,
    pub reason: String,
}

impl SlotSetup {
    /// What plays the slot, in the one vocabulary of proto: a learner, from zero weights or
    /// from a policy, is `facl-learning`; a policy that only plays is `facl-frozen`.
    pub fn label(&self) -> proto::api::ControllerLabel {
        use proto::api::ControllerLabel as L;
        match self {
            SlotSetup::Learn { .. } => L::FaclLearning,
            SlotSetup::Frozen(_) => L::FaclFrozen,
            SlotSetup::Apollonius => L::Apollonius,
            SlotSetup::Straight => L::Straight,
            SlotSetup::Human => L::Human,
        }
    }

    /// The one conversion of a `proto` controller into a slot's setup, checked against the slot
    /// it is for: its role, the rule base the scenario gives it. `policy` is the body of the
    /// policy the controller names (loaded by the caller: from storage, or from a file).
    pub fn from_proto(
        scenario: &Scenario,
        slot: usize,
        controller: &proto::api::Controller,
        policy: Option<&proto::PlayerPolicy>,
    ) -> Result<Self, SlotMismatch> {
        use proto::api::Controller as C;
        let Some(player) = scenario.players().get(slot) else {
            return Err(SlotMismatch {
                slot,
                role: "none",
                reason: format!("the scenario has {} slots", scenario.players().len()),
            });
        };
        let mismatch = |reason: String| SlotMismatch {
            slot,
            role: player.role.as_str(),
            reason,
        };
        Ok(match controller {
            C::Human => SlotSetup::Human,
            C::Apollonius => SlotSetup::Apollonius,
            C::Straight => SlotSetup::Straight,
            C::Facl { .. } => {
                let init = match (controller.policy(), policy) {
                    (None, _) => None,
                    (Some(id), Some(body)) => Some(
                        FaclPolicy::from_proto(scenario, slot, body)
                            .map_err(|e| mismatch(format!("policy {id}: {e}")))?,
                    ),
                    (Some(id), None) => {
                        return Err(mismatch(format!("policy {id} was not given")));
                    }
                };
                match (init, controller.learns()) {
                    (init, true) => SlotSetup::Learn { init },
                    (Some(p), false) => SlotSetup::Frozen(p),
                    (None, false) => SlotSetup::Frozen(FaclPolicy::zeros(scenario, slot)),
                }
            }
        })
    }

    /// The controller that plays this setup (a human slot holds its start heading until the
    /// shell sets one).
    pub fn controller(&self, scenario: &Scenario, slot: usize) -> Controller {
        self.clone().into_controller(scenario, slot)
    }

    /// [`Self::controller`], keeping the policy it holds instead of a copy: where the setup
    /// serves once (a live session), its rule base is not held twice.
    pub fn into_controller(self, scenario: &Scenario, slot: usize) -> Controller {
        match self {
            SlotSetup::Learn { init } => {
                let policy = init.unwrap_or_else(|| FaclPolicy::zeros(scenario, slot));
                Controller::facl(FaclAgent::new(policy), true)
            }
            SlotSetup::Frozen(p) => Controller::facl(FaclAgent::new(p), false),
            SlotSetup::Apollonius => Controller::Apollonius,
            SlotSetup::Straight => Controller::Straight,
            SlotSetup::Human => Controller::External {
                heading: scenario.players()[slot].start.heading,
            },
        }
    }
}

/// A training run.
#[derive(Debug, Clone)]
pub struct TrainConfig {
    pub scenario: Scenario,
    /// One setup per slot.
    pub slots: Vec<SlotSetup>,
    pub trials: usize,
    pub epochs: usize,
    pub seed: u64,
    /// The training episodes' opponents and starts; the default is the paper's, and with it a
    /// run is the same, draw for draw, as before the plan existed.
    pub plan: TrainPlan,
}

pub use crate::policies::Cancelled;

/// Progress of one trial: `epoch` epochs done, the last test payoff.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    pub trial: usize,
    pub epoch: usize,
    pub payoff: f64,
    /// Game steps this trial has simulated so far.
    pub steps: u64,
}

/// One trial's results.
#[derive(Debug, Clone)]
pub struct TrialResult {
    pub trial: usize,
    /// Test payoff per epoch.
    pub payoffs: Vec<f64>,
    /// Test outcome per epoch.
    pub outcomes: Vec<Outcome>,
    /// The learned policies, by slot.
    pub policies: Vec<(usize, FaclPolicy)>,
    /// Game steps simulated, training and test.
    pub steps: u64,
    /// The test episode of the last epoch.
    pub final_trajectory: Trajectory,
    /// Fraction of the last test episode's steps, over FACL slots, where the linear average of
    /// the firing consequents pointed more than a quarter turn from their circular mean.
    pub wrap_disagreement: f64,
}

impl TrialResult {
    /// Where its policies came from, for a policy file: this trial of a run of `seed` and
    /// `epochs` (no job), with its last test payoff.
    pub fn origin(&self, seed: u64, epochs: usize) -> proto::PolicyOrigin {
        proto::PolicyOrigin {
            job: None,
            trial: self.trial,
            seed,
            epochs,
            final_payoff: *self.payoffs.last().unwrap_or(&f64::NAN),
        }
    }

    /// Its learned policies as a policy file of `scenario` (those of `only` that role, when
    /// given), from a run of `seed` and `epochs`.
    pub fn policy_file(
        &self,
        scenario: &Scenario,
        seed: u64,
        epochs: usize,
        only: Option<proto::Role>,
    ) -> proto::PolicyFile {
        proto::PolicyFile {
            format: proto::policy::POLICY_FORMAT.to_owned(),
            version: proto::policy::POLICY_VERSION,
            scenario: scenario.name().to_owned(),
            origin: Some(self.origin(seed, epochs)),
            players: (self.policies.iter())
                .filter(|(slot, _)| only.is_none_or(|r| scenario.players()[*slot].role == r))
                .map(|(slot, p)| p.to_proto(*slot))
                .collect(),
        }
    }

    /// The trial as a job's store keeps it; `with_trajectory`, its last test episode too.
    pub fn into_record(self, with_trajectory: bool) -> proto::TrialRecord {
        proto::TrialRecord {
            trial: self.trial,
            payoffs: self.payoffs,
            outcomes: self.outcomes,
            policies: self
                .policies
                .iter()
                .map(|(slot, p)| p.to_proto(*slot))
                .collect(),
            steps: self.steps,
            wrap_disagreement: self.wrap_disagreement,
            trajectory: with_trajectory.then(|| self.final_trajectory.to_record()),
        }
    }
}

/// What a run's statistics read of a trial. A trial as it ran ([`TrialResult`]) and as a job's
/// store keeps it (`proto::TrialRecord`) both have it, so a job sums up its stored trials as
/// they are.
pub trait TrialScores {
    /// Test payoff per epoch.
    fn payoffs(&self) -> &[f64];
    /// Test outcome per epoch.
    fn outcomes(&self) -> &[Outcome];
    /// Game steps simulated, training and test.
    fn steps(&self) -> u64;
    /// See [`TrialResult::wrap_disagreement`].
    fn wrap_disagreement(&self) -> f64;
}

/// Both kinds of trial keep their scores in fields of the same names.
macro_rules! trial_scores_of_fields {
    ($($trial:ty),*) => {$(
        impl TrialScores for $trial {
            fn payoffs(&self) -> &[f64] {
                &self.payoffs
            }
            fn outcomes(&self) -> &[Outcome] {
                &self.outcomes
            }
            fn steps(&self) -> u64 {
                self.steps
            }
            fn wrap_disagreement(&self) -> f64 {
                self.wrap_disagreement
            }
        }
    )*};
}

trial_scores_of_fields!(TrialResult, proto::TrialRecord);

/// A whole run's results: its trials as they ran or, for a job, as the store kept them.
#[derive(Debug, Clone)]
pub struct TrainResult<T = TrialResult> {
    pub trials: Vec<T>,
    /// Every slot optimal (Apollonius) from the test starts.
    pub optimal: EpisodeSummary,
    pub optimal_trajectory: Trajectory,
}

impl<T: TrialScores> TrainResult<T> {
    /// Game steps simulated by all trials, plus the optimal episode.
    pub fn steps(&self) -> u64 {
        self.trials.iter().map(|t| t.steps()).sum::<u64>() + self.optimal.steps
    }

    /// The mean test payoff per epoch over the trials.
    pub fn mean_curve(&self) -> Vec<f64> {
        let n = self.trials.len() as f64;
        let epochs = self.trials.first().map_or(0, |t| t.payoffs().len());
        (0..epochs)
            .map(|e| self.trials.iter().map(|t| t.payoffs()[e]).sum::<f64>() / n)
            .collect()
    }

    /// The standard error of the mean test payoff per epoch (0 with one trial).
    pub fn stderr_curve(&self) -> Vec<f64> {
        let epochs = self.trials.first().map_or(0, |t| t.payoffs().len());
        (0..epochs)
            .map(|e| {
                mean_stderr(
                    &self
                        .trials
                        .iter()
                        .map(|t| t.payoffs()[e])
                        .collect::<Vec<_>>(),
                )
                .1
            })
            .collect()
    }

    /// Each trial's mean test payoff over its last `window` epochs.
    pub fn trial_finals(&self, window: usize) -> Vec<f64> {
        self.trials
            .iter()
            .map(|t| {
                let payoffs = t.payoffs();
                let w = window.min(payoffs.len()).max(1);
                payoffs[payoffs.len().saturating_sub(w)..]
                    .iter()
                    .sum::<f64>()
                    / w as f64
            })
            .collect()
    }

    /// The mean over trials of [`TrainResult::trial_finals`], with its standard error.
    pub fn final_payoff(&self, window: usize) -> (f64, f64) {
        mean_stderr(&self.trial_finals(window))
    }
}

/// Mean and standard error of the mean (sample standard deviation / sqrt(n); 0 for n < 2).
pub fn mean_stderr(xs: &[f64]) -> (f64, f64) {
    let n = xs.len() as f64;
    if xs.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let mean = xs.iter().sum::<f64>() / n;
    if xs.len() < 2 {
        return (mean, 0.0);
    }
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, (var / n).sqrt())
}

/// The generator of trial `trial` of a run seeded with `seed`.
pub fn trial_rng(seed: u64, trial: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(trial as u64);
    rng
}

/// Runs every trial (in parallel on the current rayon pool) and the optimal episode.
pub fn run(
    cfg: &TrainConfig,
    progress: &(dyn Fn(Progress) + Sync),
    cancel: &AtomicBool,
) -> Result<TrainResult, Cancelled> {
    let trials: Result<Vec<TrialResult>, Cancelled> = (0..cfg.trials)
        .into_par_iter()
        .map(|p| {
            // A panicking trial stops the others at their next epoch (rayon would otherwise
            // finish them all before passing the panic on).
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                run_trial(cfg, p, progress, cancel)
            }))
            .unwrap_or_else(|panic| {
                cancel.store(true, Ordering::Relaxed);
                std::panic::resume_unwind(panic)
            })
        })
        .collect();
    let game = Game::new(cfg.scenario.clone());
    let starts = test_starts(&cfg.scenario);
    let mut optimal_trajectory = Trajectory::new(&game);
    let optimal =
        optimal_episode_cancellable(&game, &starts, Some(&mut optimal_trajectory), cancel)?;
    Ok(TrainResult {
        trials: trials?,
        optimal,
        optimal_trajectory,
    })
}

/// The scenario's test starts.
pub fn test_starts(s: &Scenario) -> Vec<Pose> {
    s.players().iter().map(|p| p.start).collect()
}

fn controllers(cfg: &TrainConfig) -> Vec<Controller> {
    cfg.slots
        .iter()
        .enumerate()
        .map(|(slot, s)| s.controller(&cfg.scenario, slot))
        .collect()
}

/// Runs trial `trial` of `cfg`.
pub fn run_trial(
    cfg: &TrainConfig,
    trial: usize,
    progress: &(dyn Fn(Progress) + Sync),
    cancel: &AtomicBool,
) -> Result<TrialResult, Cancelled> {
    assert_eq!(
        cfg.slots.len(),
        cfg.scenario.players().len(),
        "one setup per slot"
    );
    let mut rng = trial_rng(cfg.seed, trial);
    let mut m = Match::new(Game::new(cfg.scenario.clone()), controllers(cfg));
    let test = test_starts(&cfg.scenario);
    let mut starts = Vec::with_capacity(test.len());
    let mut payoffs = Vec::with_capacity(cfg.epochs);
    let mut outcomes = Vec::with_capacity(cfg.epochs);
    let mut steps = 0u64;
    let mut final_trajectory = Trajectory::default();
    let mut wrap_disagreement = 0.0;
    for epoch in 0..cfg.epochs {
        if cancel.load(Ordering::Relaxed) {
            return Err(Cancelled);
        }
        let rates = Rates::for_epoch(&cfg.scenario, epoch);
        steps += train_episode(cfg, &mut m, epoch, &rates, &mut rng, &mut starts, cancel)?;
        // Test episode.
        m.reset(&test);
        let last = epoch + 1 == cfg.epochs;
        let summary = if last {
            final_trajectory = Trajectory::new(m.game());
            let (s, w) = run_measured(&mut m, &rates, &mut rng, &mut final_trajectory, cancel)?;
            wrap_disagreement = w;
            s
        } else {
            m.run_cancellable(&rates, false, &mut rng, None, cancel)?
        };
        steps += summary.steps;
        payoffs.push(summary.payoff);
        outcomes.push(summary.outcome);
        progress(Progress {
            trial,
            epoch: epoch + 1,
            payoff: summary.payoff,
            steps,
        });
    }
    let policies = m
        .into_controllers()
        .into_iter()
        .enumerate()
        .filter_map(|(slot, c)| match (c, &cfg.slots[slot]) {
            (Controller::Facl { agent, .. }, SlotSetup::Learn { .. }) => {
                let mut policy = agent.into_policy();
                if cfg.plan.teacher > 0.0 {
                    policy.set_teacher(Some(cfg.plan.teacher));
                }
                Some((slot, policy))
            }
            _ => None,
        })
        .collect();
    Ok(TrialResult {
        trial,
        payoffs,
        outcomes,
        policies,
        steps,
        final_trajectory,
        wrap_disagreement,
    })
}

/// Epoch `epoch`'s training episode (learning and exploring) from starts drawn as the plan says,
/// against the invaders the plan gives this epoch; returns its steps. The paper's plan draws
/// region starts and plays the slots' own setups, exactly as Algorithm 2.
///
/// Another opponent takes the invader slots for this episode only: the learning invader sits it
/// out, so it neither learns from play it did not choose nor is pulled towards a fixed policy,
/// and comes back with its weights for the test episode and its next turn.
fn train_episode(
    cfg: &TrainConfig,
    m: &mut Match,
    epoch: usize,
    rates: &Rates,
    rng: &mut ChaCha8Rng,
    starts: &mut Vec<Pose>,
    cancel: &AtomicBool,
) -> Result<u64, Cancelled> {
    let mut game = m.game().clone();
    let share = epoch as f64 / cfg.epochs.saturating_sub(1).max(1) as f64;
    eval::start_from(&mut game, rng, cfg.plan.starts_from, share, starts);
    let opponents = &cfg.plan.opponents;
    let stand_in = match opponents.get(epoch % opponents.len().max(1)) {
        None | Some(Opponent::Learner) => None,
        Some(Opponent::Apollonius) => Some(Controller::Apollonius),
        Some(Opponent::Straight) => Some(Controller::Straight),
    };
    let invaders = cfg.scenario.invaders();
    let benched: Vec<Controller> = match &stand_in {
        None => vec![],
        Some(c) => invaders
            .iter()
            .map(|&slot| m.replace_controller(slot, c.clone()))
            .collect(),
    };
    m.reset(starts);
    // The teacher's weight decays linearly to zero over the run; test episodes have none.
    m.set_teacher(cfg.plan.teacher * (1.0 - epoch as f64 / cfg.epochs.max(1) as f64));
    let played = m.run_cancellable(rates, true, rng, None, cancel);
    m.set_teacher(0.0);
    for (&slot, c) in invaders.iter().zip(benched) {
        m.replace_controller(slot, c);
    }
    Ok(played?.steps)
}

/// A test episode that records its trajectory and how often the wrap trap shows.
fn run_measured(
    m: &mut Match,
    rates: &Rates,
    rng: &mut ChaCha8Rng,
    trace: &mut Trajectory,
    cancel: &AtomicBool,
) -> Result<(EpisodeSummary, f64), Cancelled> {
    let n = m.controllers().len();
    let facl = m
        .controllers()
        .iter()
        .filter(|c| matches!(c, Controller::Facl { .. }))
        .count();
    let mut flags = vec![false; n];
    let (mut flips, mut samples) = (0usize, 0usize);
    while !m.game().is_over() {
        if m.game().steps().is_multiple_of(CANCEL_CHECK_STEPS) && cancel.load(Ordering::Relaxed) {
            return Err(Cancelled);
        }
        m.wrap_disagreements(&mut flags);
        flips += flags.iter().filter(|&&f| f).count();
        samples += facl;
        m.step(rates, false, rng);
        trace.push(m.game());
    }
    let frac = if samples == 0 {
        0.0
    } else {
        flips as f64 / samples as f64
    };
    Ok((m.summary().expect("the episode is over"), frac))
}

/// What a run's summary says of the run itself, beside its results.
#[derive(Debug, Clone)]
pub struct RunFacts<'a> {
    pub scenario: &'a Scenario,
    /// The controller of each slot.
    pub controllers: Vec<proto::controller::ControllerLabel>,
    pub trials: usize,
    pub epochs: usize,
    pub seed: u64,
}

impl TrainConfig {
    /// The facts of this run a summary reports.
    pub fn facts(&self) -> RunFacts<'_> {
        RunFacts {
            scenario: &self.scenario,
            controllers: self.slots.iter().map(SlotSetup::label).collect(),
            trials: self.trials,
            epochs: self.epochs,
            seed: self.seed,
        }
    }
}

/// The run's summary. `wall_seconds` and `threads` come from the caller, which owns the clock.
pub fn summarize<T: TrialScores>(
    run: RunFacts<'_>,
    result: &TrainResult<T>,
    window: usize,
    wall_seconds: f64,
    threads: usize,
) -> TrainSummary {
    let (final_mean_payoff, final_stderr) = result.final_payoff(window);
    let mut final_outcomes = OutcomeCounts::default();
    let mut window_outcomes = OutcomeCounts::default();
    for t in &result.trials {
        let outcomes = t.outcomes();
        outcomes
            .last()
            .into_iter()
            .for_each(|&o| count(&mut final_outcomes, o));
        let w = window.min(outcomes.len());
        outcomes[outcomes.len() - w..]
            .iter()
            .for_each(|&o| count(&mut window_outcomes, o));
    }
    let n = result.trials.len().max(1) as f64;
    TrainSummary {
        scenario: run.scenario.spec().clone(),
        controllers: run.controllers,
        trials: run.trials,
        epochs: run.epochs,
        seed: run.seed,
        final_window: window.min(run.epochs),
        final_mean_payoff,
        final_stderr,
        trial_finals: result.trial_finals(window),
        optimal_payoff: result.optimal.payoff,
        optimal_outcome: result.optimal.outcome,
        final_outcomes,
        window_outcomes,
        wrap_disagreement: result
            .trials
            .iter()
            .map(|t| t.wrap_disagreement())
            .sum::<f64>()
            / n,
        total_steps: result.steps(),
        wall_seconds,
        threads,
    }
}

fn count(c: &mut OutcomeCounts, o: Outcome) {
    match o {
        Outcome::Captured => c.captured += 1,
        Outcome::Reached => c.reached += 1,
        Outcome::Mixed => c.mixed += 1,
        Outcome::Timeout => c.timeout += 1,
    }
}

#[cfg(test)]
mod tests;
