//! The summary of a training run, as `territory train` writes `summary.json` and the job API
//! returns it, and a job's finished trial as the store keeps it until the job is assembled.

use serde::{Deserialize, Serialize};

use crate::policy::PlayerPolicy;
use crate::scenario::ScenarioSpec;
use crate::start::Start;

/// Everything a training run reports besides its per-epoch curve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct TrainSummary {
    /// The scenario exactly as trained (overrides applied).
    pub scenario: ScenarioSpec,
    /// Controller of each slot.
    #[serde(deserialize_with = "crate::controller::labels_or_learning")]
    pub controllers: Vec<crate::controller::ControllerLabel>,
    pub trials: usize,
    pub epochs: usize,
    pub seed: u64,
    /// Epochs averaged for the final payoff (the last `final_window`).
    pub final_window: usize,
    /// Mean over trials of each trial's mean test payoff over the last `final_window` epochs.
    pub final_mean_payoff: f64,
    /// Standard error of `final_mean_payoff` over the trials.
    pub final_stderr: f64,
    /// Each trial's mean test payoff over the last `final_window` epochs.
    pub trial_finals: Vec<f64>,
    /// The payoff when every slot plays the Apollonius policy from the test starts.
    pub optimal_payoff: f64,
    /// `captured`, `reached`, `mixed` or `timeout` for that optimal episode.
    pub optimal_outcome: Outcome,
    /// How the last epoch's test episodes ended, counted over trials.
    pub final_outcomes: OutcomeCounts,
    /// How the test episodes of the last `final_window` epochs ended, counted over trials.
    pub window_outcomes: OutcomeCounts,
    /// Fraction of the last test episodes' steps (over FACL slots) at which the linear average of
    /// the firing actor consequents pointed more than a quarter turn from their circular mean.
    pub wrap_disagreement: f64,
    /// Game steps simulated, training and test episodes of every trial plus the optimal episode.
    pub total_steps: u64,
    /// Wall time of the run, in seconds (measured by the caller, 0 when not measured).
    pub wall_seconds: f64,
    /// Worker threads the trials ran on.
    pub threads: usize,
}

/// A job's finished trial as the store keeps it (one JSON document per trial), until the job's
/// assembly reads every trial back for the summary, the curve, the figures and the policies.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrialRecord {
    /// The trial's index in its job, from 0.
    pub trial: usize,
    /// The test payoff after each epoch.
    pub payoffs: Vec<f64>,
    /// How each epoch's test episode ended.
    pub outcomes: Vec<Outcome>,
    /// The policies the trial learned, one per learning slot.
    pub policies: Vec<PlayerPolicy>,
    /// Game steps simulated, training and test episodes.
    pub steps: u64,
    /// Fraction of the last test episode's steps (over FACL slots) at which the linear average
    /// of the firing actor consequents pointed more than a quarter turn from their circular mean.
    pub wrap_disagreement: f64,
    /// The last test episode of trial 0 (the one the job's figure draws); absent for the others.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trajectory: Option<TrajectoryRecord>,
}

/// A recorded episode, exactly: one frame per step, the reset state first.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryRecord {
    /// The game's time step, in seconds.
    pub dt: f64,
    /// Players per frame.
    pub players: usize,
    /// Row-major frames: `x, y, heading, active` (1 or 0) for each slot in slot order.
    pub data: Vec<f64>,
}

/// How many episodes ended each way.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct OutcomeCounts {
    pub captured: usize,
    pub reached: usize,
    pub mixed: usize,
    pub timeout: usize,
}

wire_words! {
/// How a game ended.
pub enum Outcome as "snake_case" {
    /// Every invader was captured.
    Captured,
    /// Every invader reached the territory.
    Reached,
    /// Some were captured, some arrived.
    Mixed,
    /// The time limit came first.
    Timeout,
}
}

wire_words! {
/// Who plays the invaders in a training episode (`territory train --opponents`, a job's
/// `plan.opponents`).
pub enum Opponent as "snake_case" {
    /// Each invader slot's own setup: the learning FACL invader by default, which learns in
    /// these episodes and only in these.
    Learner,
    /// The Apollonius-circle optimal invader.
    Apollonius,
    /// The invader that runs straight for the territory.
    Straight,
}
}

/// How the training episodes of a run are set up beyond the slots' controllers. The default is
/// the paper's: every slot plays its own setup, from starts in the training regions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct TrainPlan {
    /// The invaders of the training episodes, in turn: epoch e's training episode is played
    /// against `opponents[e % len]` (repeat an entry to weight it). Empty: the slots' own
    /// setups every epoch. Test episodes always play the slots' own setups.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub opponents: Vec<Opponent>,
    /// Where the training episodes start ([`Start::TRAINING`]: regions, arena, widening or mixed; the
    /// test episodes start from the test starts).
    #[serde(default = "Start::regions")]
    pub starts_from: Start,
    /// A teacher: the initial weight, in [0, 1], of the Apollonius heading blended into every
    /// learning player's action in its training episodes, decayed linearly to zero over the
    /// run (epoch e of E: teacher * (1 - e / E)), so that the final policy plays alone. 0 (the
    /// default): none, as in the paper. Test episodes never have one.
    #[serde(default, skip_serializing_if = "is_zero")]
    #[cfg_attr(feature = "openapi", schema(minimum = 0.0, maximum = 1.0))]
    pub teacher: f64,
}

impl Default for TrainPlan {
    /// The paper's: the slots' own setups every epoch, from the training regions, no teacher.
    fn default() -> Self {
        Self {
            opponents: vec![],
            starts_from: Start::regions(),
            teacher: 0.0,
        }
    }
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

impl TrainPlan {
    /// Whether this is the paper's setup.
    pub fn is_paper(&self) -> bool {
        *self == TrainPlan::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::api::CreateJob;

    #[test]
    fn a_job_without_a_plan_trains_as_the_paper_and_says_nothing_of_it() {
        let job: CreateJob = serde_json::from_str(r#"{"scenario": "paper-two-guards"}"#).unwrap();
        assert!(job.plan.is_paper());
        assert!(!serde_json::to_string(&job).unwrap().contains("plan"));
    }

    #[test]
    fn a_plan_reads_its_opponents_and_starts() {
        let job: CreateJob = serde_json::from_str(
            r#"{"scenario": "paper-two-guards",
                "plan": {"opponents": ["learner", "apollonius", "straight"], "starts_from": "arena"}}"#,
        )
        .unwrap();
        let want = TrainPlan {
            opponents: vec![Opponent::Learner, Opponent::Apollonius, Opponent::Straight],
            starts_from: Start::Arena,
            teacher: 0.0,
        };
        assert_eq!(job.plan, want);
        let back: CreateJob = serde_json::from_str(&serde_json::to_string(&job).unwrap()).unwrap();
        assert_eq!(back, job);
        assert!(serde_json::from_str::<Opponent>(r#""human""#).is_err());
        assert_eq!("straight".parse(), Ok(Opponent::Straight));
        assert_eq!("widening".parse(), Ok(Start::Widening));
        assert!("everywhere".parse::<Start>().is_err());
        let widening: TrainPlan = serde_json::from_str(r#"{"starts_from": "widening"}"#).unwrap();
        assert_eq!(widening.starts_from, Start::Widening);
        assert!(!widening.is_paper());
    }

    /// A trial's result as the runner wrote it before the record moved into `proto` still
    /// reads: the store may hold such results for jobs not yet assembled.
    #[test]
    fn a_trial_record_written_before_the_move_still_reads() {
        let stored = r#"{"trial":0,"payoffs":[1.5,2.25],"outcomes":["captured","timeout"],
            "policies":[{"slot":0,"role":"guard","inputs":[{"kind":"offset","sets":2,"range":5.0}],
            "actor":[0.1,-0.2],"critic":[0.0,1.0]}],"steps":420,"wrap_disagreement":0.125,
            "trajectory":{"dt":0.1,"players":1,"data":[1.0,2.0,0.5,1.0]}}"#;
        let r: TrialRecord = serde_json::from_str(stored).unwrap();
        assert_eq!((r.trial, r.steps, r.wrap_disagreement), (0, 420, 0.125));
        assert_eq!(r.payoffs, [1.5, 2.25]);
        assert_eq!(r.outcomes, [Outcome::Captured, Outcome::Timeout]);
        assert_eq!((r.policies[0].slot, r.policies[0].actor.len()), (0, 2));
        let t = r.trajectory.as_ref().unwrap();
        assert_eq!((t.dt, t.players, t.data.len()), (0.1, 1, 4));
        let again: TrialRecord = serde_json::from_str(&serde_json::to_string(&r).unwrap()).unwrap();
        assert_eq!(again, r);
        // A trial other than the first has no trajectory, and writes none.
        let later = r#"{"trial":3,"payoffs":[],"outcomes":[],"policies":[],"steps":0,
            "wrap_disagreement":0.0}"#;
        let r: TrialRecord = serde_json::from_str(later).unwrap();
        assert!(r.trajectory.is_none());
        assert!(!serde_json::to_string(&r).unwrap().contains("trajectory"));
    }
}
