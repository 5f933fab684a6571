//! REST bodies of the server's API (`/api/...`), documented in the served OpenAPI document.

use serde::{Deserialize, Serialize};

use crate::scenario::{Role, ScenarioSpec};
use crate::train::{TrainPlan, TrainSummary};

use crate::controller::label_or_frozen;
pub use crate::controller::{Controller, ControllerLabel};
pub use crate::start::Start;

/// Every error of the API: a machine-readable code and a message a person can act on.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ErrorBody {
    /// Stable identifier, e.g. `not_found`, `invalid_scenario`, `bad_request`, `queue_full`.
    pub code: crate::ErrorCode,
    /// What went wrong and what to do about it.
    pub message: String,
    /// With `wrong_node`: the base URL of the node that owns the session.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub owner_url: Option<String>,
}

/// A scenario: a built-in name, or a full scenario document.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(untagged)]
pub enum ScenarioRef {
    /// The name of a built-in scenario, e.g. `paper-two-guards`.
    Name(String),
    /// A complete scenario, in the format of `GET /api/scenarios/{name}`.
    Spec(Box<ScenarioSpec>),
}

/// One entry of `GET /api/scenarios`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ScenarioSummary {
    pub name: String,
    pub description: String,
    pub guards: usize,
    pub invaders: usize,
}

/// `POST /api/sessions`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct CreateSession {
    pub scenario: ScenarioRef,
    /// One controller per player slot, in slot order. Missing: every guard `apollonius`, every
    /// invader `human`.
    #[serde(default)]
    pub slots: Option<Vec<Controller>>,
    /// Game seconds per real second; above 1 only for sessions without a human slot. Default 1.
    #[serde(default)]
    pub speed: Option<f64>,
    /// Seconds of countdown once every human slot is connected, before the game starts.
    /// Default 3 with a human slot, 0 without.
    #[serde(default)]
    pub countdown: Option<f64>,
    /// Where each game of the session starts: the scenario's test start (the default), or a
    /// start drawn for each game, rematches included, from the training regions or across the
    /// arena (as `territory eval --starts-from`): [`Start::SESSION`]; `widening` is refused.
    #[serde(default)]
    pub start: Start,
    /// The seed of the drawn starts: the same seed draws the same starts, game after game.
    /// Without one the server picks one (the session's info says which).
    #[serde(default)]
    pub start_seed: Option<u64>,
}

/// A slot of a session as reported by the API.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct SlotInfo {
    pub slot: usize,
    pub role: Role,
    #[serde(deserialize_with = "label_or_frozen")]
    pub controller: ControllerLabel,
    /// For `facl` slots, the policy it started from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub policy: Option<String>,
    /// The ladder level of that policy, for a default guard.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub level: Option<String>,
    /// For human slots: whether a client controls it now.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub connected: Option<bool>,
}

/// A human slot's secret: present it as `?token=` on the WebSocket to steer that slot.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct SlotToken {
    pub slot: usize,
    /// 128 random bits, hex.
    pub token: String,
}

/// `POST /api/sessions` answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct SessionCreated {
    pub session: SessionInfo,
    /// One token per human slot; shown only here.
    pub tokens: Vec<SlotToken>,
    /// The WebSocket path, relative to the server (`/api/sessions/{id}/ws`).
    pub ws_path: String,
    /// The WebSocket URL on the node that owns the session, absolute: connect here.
    #[serde(default)]
    pub ws_url: String,
    /// The session's owner token, shown only here: `Authorization: Bearer` it to delete the
    /// session or save a slot's policy (128 random bits, hex; the server keeps only its hash).
    #[serde(default)]
    pub owner_token: String,
}

wire_words! {
/// A session's lifecycle.
pub enum SessionStatus as "snake_case" {
    /// Waiting for every human slot to connect.
    Waiting,
    /// Every human slot is connected; the game starts when the countdown ends.
    Countdown,
    Running,
    /// The game is over; a rematch starts it again.
    Ended,
    /// The node that owned it stopped renewing its lease (it died or lost the database): the
    /// session is gone.
    Lost,
}
}

/// `GET /api/sessions/{id}` and the entries of `GET /api/sessions`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct SessionInfo {
    pub id: String,
    pub scenario: String,
    pub status: SessionStatus,
    pub tick: u64,
    pub time: f64,
    pub speed: f64,
    pub slots: Vec<SlotInfo>,
    pub spectators: usize,
    /// Games finished in this session (rematches count).
    pub games: usize,
    /// Unix milliseconds.
    pub created_ms: i64,
    /// The node that owns the session (its id ends in `.{node}`).
    #[serde(default)]
    pub node: String,
    /// The WebSocket URL on the owner, absolute (from the owner's `--public-url`).
    #[serde(default)]
    pub ws_url: String,
    /// The session's own CPU per tick on its owner, in microseconds (a moving average).
    #[serde(default)]
    pub cpu_us_per_tick: f64,
    /// Game seconds per real second it runs at now: its `speed`, or less while the sessions
    /// without a person take more player-steps than the server's budget gives them.
    #[serde(default)]
    pub pace: f64,
    /// Where its games start.
    #[serde(default)]
    pub start: Start,
    /// The seed its starts are drawn from (absent for `scenario` starts).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start_seed: Option<u64>,
    /// The current game's start, one per player in slot order (as a scenario's `start`).
    #[serde(default)]
    pub starts: Vec<crate::Pose>,
}

/// `POST /api/sessions/{id}/slots/{slot}/policy` answer: the slot's current policy, stored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct SavedPolicy {
    pub policy: PolicyInfo,
}

/// `POST /api/jobs`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct CreateJob {
    pub scenario: ScenarioRef,
    #[serde(default = "default_trials")]
    pub trials: usize,
    #[serde(default = "default_epochs")]
    pub epochs: usize,
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// Scenario field overrides, `path=value` as for `territory train --set`, e.g.
    /// `facl.beta0=0.1`.
    #[serde(default)]
    pub overrides: Vec<String>,
    /// Controller of every guard during training (default `{"kind": "facl"}`: learns from
    /// zeros). A stored policy plays frozen unless `learn` is set, in which case training goes
    /// on from it. `human` is refused.
    /// The text forms of the CLI (`apollonius`, `facl:ID`, `frozen:ID`) are accepted too, and
    /// `policy:ID` (a stored policy, frozen) as jobs stored before this vocabulary say.
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "controller_or_text"
    )]
    pub guards: Option<Controller>,
    /// Controller of every invader, as for `guards`.
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "controller_or_text"
    )]
    pub invader: Option<Controller>,
    /// One controller per slot, in slot order, instead of `guards` and `invader`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub slots: Option<Vec<Controller>>,
    /// A name for listings.
    #[serde(default)]
    pub label: Option<String>,
    /// The training episodes' opponents and starts (`territory train --opponents`,
    /// `--train-starts-from`); absent, the paper's.
    #[serde(default, skip_serializing_if = "TrainPlan::is_paper")]
    pub plan: TrainPlan,
}

/// A controller as its JSON object or as one of its text forms.
fn controller_or_text<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> Result<Option<Controller>, D::Error> {
    use serde::de::Error;
    match Option::<serde_json::Value>::deserialize(d)? {
        None | Some(serde_json::Value::Null) => Ok(None),
        Some(serde_json::Value::String(text)) => {
            let text = match text.strip_prefix("policy:") {
                Some(id) => format!("frozen:{id}"),
                None => text,
            };
            text.parse().map(Some).map_err(D::Error::custom)
        }
        Some(v) => Controller::deserialize(v)
            .map(Some)
            .map_err(D::Error::custom),
    }
}

fn default_trials() -> usize {
    10
}
fn default_epochs() -> usize {
    500
}
fn default_seed() -> u64 {
    1
}

wire_words! {
/// A training job's lifecycle.
pub enum JobStatus as "snake_case" {
    Queued,
    Running,
    Succeeded,
    Failed,
    Cancelled,
    /// The server stopped while the job ran.
    Interrupted,
}
}

impl JobStatus {
    /// The status [`as_str`](Self::as_str) writes; `None` for any other word.
    pub fn parse(s: &str) -> Option<Self> {
        s.parse().ok()
    }

    /// Whether the job will change no more.
    pub fn is_final(self) -> bool {
        !matches!(self, JobStatus::Queued | JobStatus::Running)
    }
}

/// How far a job has come.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct JobProgress {
    /// Epochs finished, summed over trials.
    pub epochs_done: usize,
    /// trials x epochs.
    pub epochs_total: usize,
    /// Mean test payoff of the trials' latest epochs (absent before the first epoch).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mean_payoff: Option<f64>,
}

/// `GET /api/jobs/{id}` and the entries of `GET /api/jobs`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct JobInfo {
    pub id: String,
    pub label: Option<String>,
    pub status: JobStatus,
    pub scenario: String,
    pub trials: usize,
    pub epochs: usize,
    pub seed: u64,
    pub overrides: Vec<String>,
    pub progress: JobProgress,
    /// Why it failed, was cancelled or interrupted.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// Unix milliseconds.
    pub created_ms: i64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub started_ms: Option<i64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub finished_ms: Option<i64>,
    /// Present once the job succeeded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub summary: Option<TrainSummary>,
    /// Ids of the policies the job stored.
    pub policies: Vec<String>,
    /// Each trial as a unit of work: its status, the node that runs (or ran) it, and how many
    /// times it was claimed.
    #[serde(default)]
    pub trial_states: Vec<TrialState>,
    /// Only in the answer that created the job (`POST /api/jobs`, `.../restart`): its owner
    /// token, shown once. `Authorization: Bearer` it to cancel or restart the job or delete the
    /// policies it learned.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub owner_token: Option<String>,
    /// Run by the server itself: its default guards' training, or a job the operator submitted
    /// (or restarted) with its token. Only such a job's policies may become the default guards.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub by_server: bool,
}

/// One trial of a job, as a unit of work any node may claim.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct TrialState {
    pub trial: usize,
    pub status: TrialStatus,
    /// The node that holds (or last held) it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub node: Option<String>,
    /// Claims so far (at most 3: a trial whose node died three times fails its job).
    pub attempts: u32,
}

wire_words! {
/// A trial's state.
pub enum TrialStatus as "snake_case" {
    Queued,
    Running,
    Succeeded,
    Failed,
    Cancelled,
}
}

impl TrialStatus {
    /// The status [`as_str`](Self::as_str) writes; `None` for any other word.
    pub fn parse(s: &str) -> Option<Self> {
        s.parse().ok()
    }
}

/// A worker's `GET /health` (it serves only that and `/metrics`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorkerHealth {
    /// `ok`.
    pub status: String,
    /// `worker`.
    pub kind: NodeKind,
    pub node: String,
    /// Trials it is running now.
    pub running_trials: usize,
}

wire_words! {
/// What a registered process is.
pub enum NodeKind as "snake_case" {
    /// Serves HTTP and sessions, and runs trials.
    Node,
    /// Runs trials only (`territory worker`).
    Worker,
}
}

/// `GET /api/nodes`: one entry per node (or worker) that has registered with the store.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct NodeInfo {
    pub name: String,
    pub kind: NodeKind,
    /// The public base URL of a node; none for a worker.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub url: Option<String>,
    /// Live sessions it owns.
    pub sessions: u64,
    /// Trials it is running.
    pub running_trials: u64,
    /// Unix milliseconds of its last heartbeat, by the store's clock.
    pub last_heartbeat_ms: i64,
    pub started_ms: i64,
    /// Whether its heartbeat is recent (within the session lease).
    pub alive: bool,
    /// Draining: stopping, its sessions handed to the others; it takes none.
    #[serde(default)]
    pub draining: bool,
}

/// `GET /api/jobs/{id}/curve`: the mean test payoff per epoch so far.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct JobCurve {
    /// Mean over trials of the test payoff of epoch k (k = 1..). While the job runs, epoch k
    /// averages the trials that have finished it (trials may run one after another); once it has
    /// ended, every trial.
    pub mean: Vec<f64>,
    /// Standard error over trials, per epoch.
    pub stderr: Vec<f64>,
    /// The optimal payoff from the test starts (known from the job's start).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub optimal: Option<f64>,
    /// The index (0-based) of the epoch `mean[0]` is: a range of the curve (`/curve?from=`), or
    /// in an event the first epoch that changed since the stream's last `curve` event.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub first: usize,
    /// Epochs between two points (`/curve?points=` thins a long curve; 1: every epoch).
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub stride: usize,
    /// Epochs the whole curve has now.
    #[serde(default)]
    pub epochs: usize,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}
fn one() -> usize {
    1
}
fn is_one(n: &usize) -> bool {
    *n == 1
}

impl JobCurve {
    /// A whole curve.
    pub fn new(mean: Vec<f64>, stderr: Vec<f64>, optimal: Option<f64>) -> Self {
        let epochs = mean.len();
        Self {
            mean,
            stderr,
            optimal,
            first: 0,
            stride: 1,
            epochs,
        }
    }

    /// Epochs `from..to` of this whole curve (clamped to it), every `stride`-th.
    pub fn range(&self, from: usize, to: usize, stride: usize) -> Self {
        let to = to.min(self.mean.len());
        let from = from.min(to);
        let stride = stride.max(1);
        let pick = |v: &[f64]| -> Vec<f64> {
            v.get(from..to.min(v.len()))
                .unwrap_or(&[])
                .iter()
                .step_by(stride)
                .copied()
                .collect()
        };
        Self {
            mean: pick(&self.mean),
            stderr: pick(&self.stderr),
            optimal: self.optimal,
            first: from,
            stride,
            epochs: self.mean.len(),
        }
    }

    /// What changed from `before` to this whole curve: the epochs from the first that differs
    /// to the last that does (none: an empty range at the end), as a range of this curve.
    pub fn changes_since(&self, before: &JobCurve) -> Self {
        let same = |k: usize| {
            before.mean.get(k).map(|v| v.to_bits()) == self.mean.get(k).map(|v| v.to_bits())
                && before.stderr.get(k).map(|v| v.to_bits())
                    == self.stderr.get(k).map(|v| v.to_bits())
        };
        let n = self.mean.len().max(before.mean.len());
        let first = (0..n).find(|&k| !same(k)).unwrap_or(self.mean.len());
        let last = (0..n).rev().find(|&k| !same(k)).map_or(first, |k| k + 1);
        self.range(first, last, 1)
    }
}

/// A stored policy (one player's controller).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct PolicyInfo {
    pub id: String,
    pub role: Role,
    /// The slot it played in the scenario it was learned in.
    pub slot: usize,
    pub scenario: String,
    /// The training job, when it came from one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub job: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trial: Option<usize>,
    /// The test payoff it reached (its trial's mean over the final epochs), when known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub payoff: Option<f64>,
    /// Where it came from.
    pub source: PolicySource,
    /// The policy it was learned from, for one saved from a learning session slot.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub parent: Option<String>,
    /// True for an upload: `job`, `trial` and `payoff` are what its file claims, not what this
    /// server measured (`job` is kept only when that job exists here).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub claimed: bool,
    pub rules: usize,
    pub created_ms: i64,
    /// The level of the default guards' ladder it belongs to, for a shipped policy.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub level: Option<String>,
}

/// `POST /api/policies` answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct PoliciesCreated {
    pub policies: Vec<PolicyInfo>,
    /// The owner token of these policies, shown only here: `Authorization: Bearer` it to
    /// delete one.
    #[serde(default)]
    pub owner_token: String,
}

/// `GET /api/policies/default`: the learned guard pair a new player meets.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct DefaultGuards {
    pub scenario: String,
    /// Guard policy ids, in guard slot order; empty while the bootstrap job is still training.
    pub policies: Vec<String>,
    /// The job that trained them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub job: Option<String>,
    /// How they fare against fixed invaders, measured when they were chosen.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub panel: Option<GuardsPanel>,
    /// The ladder a person chooses from, the strongest first: the shipped levels (the first is
    /// the pair above), or the one pair the server trained itself. Older records have none.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub levels: Vec<GuardLevel>,
}

/// One level of the default guards' ladder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct GuardLevel {
    /// Its name, unique in the ladder (`strongest`, `hard`, ...): what a game's players name.
    pub name: String,
    /// How it was trained, in a few words.
    pub title: String,
    /// Whether this is the strongest level (the first).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub strongest: bool,
    /// Its guard policy ids, in guard slot order.
    pub policies: Vec<String>,
    /// Where it came from: `shipped` with the binary, or `job` (trained by this server).
    pub source: PolicySource,
    /// Its figures against the fixed invaders.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub panel: Option<GuardsPanel>,
}

/// A guard pair against the Apollonius (optimal) and the straight invader: each ratio is the
/// guards' payoff over the payoff of optimal guards from the same starts (1: as good as optimal;
/// 0: the invader reached the territory).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct GuardsPanel {
    /// Seeded starts in the training regions (besides the test start), and their seed.
    pub starts: usize,
    pub seed: u64,
    pub test_vs_optimal: Option<f64>,
    pub vs_optimal: Option<f64>,
    pub test_vs_straight: Option<f64>,
    pub vs_straight: Option<f64>,
    /// The smallest of the four: the pair's robustness.
    pub robustness: Option<f64>,
    /// Ratios to optimal over as many seeded starts across the arena (same seed), against the
    /// Apollonius and the straight invader: how the pair holds from anywhere.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arena_vs_optimal: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arena_vs_straight: Option<f64>,
    /// Against the Apollonius invader, the mean ratio over the worst tenth of the counted
    /// starts, from the regions and across the arena (`EvalReport::worst_tenth`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub worst_tenth_vs_optimal: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arena_worst_tenth_vs_optimal: Option<f64>,
}

/// One player of a finished game.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct GamePlayer {
    pub slot: usize,
    pub role: Role,
    #[serde(deserialize_with = "label_or_frozen")]
    pub controller: ControllerLabel,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub policy: Option<String>,
    /// The ladder level of that policy, for a default guard.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub level: Option<String>,
}

/// A finished game, as listed by `GET /api/games`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct GameInfo {
    pub id: String,
    pub session: String,
    pub scenario: String,
    pub players: Vec<GamePlayer>,
    /// `captured`, `reached`, `mixed` or `timeout`.
    pub outcome: crate::Outcome,
    pub payoff: f64,
    /// The payoff of optimal play from the same start.
    pub optimal_payoff: f64,
    pub time: f64,
    pub steps: u64,
    pub finished_ms: i64,
}

/// `GET /api/games/{id}`: a finished game with everything needed to replay it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct GameRecord {
    pub info: GameInfo,
    pub scenario: ScenarioSpec,
    pub trajectory: TrajectoryData,
}

/// A recorded trajectory: `frames[k][slot] = [x, y, heading, active]` at time k * dt, single
/// precision (about 1e-6 of the arena: plenty for a replay).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct TrajectoryData {
    pub dt: f64,
    pub frames: Vec<Vec<[f32; 4]>>,
    /// Steps from which the game went on again after its node was lost: the live game rewound
    /// to its last checkpoint there, and what was played after it on the lost node is not in
    /// the game (a hand-off leaves none).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub rewinds: Vec<u64>,
}

/// `GET /health`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Health {
    /// `ok`, or `degraded` while the store refuses writes (`reason` says why).
    pub status: String,
    /// Why the server is `degraded`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    pub version: String,
    pub sessions: usize,
    pub jobs_running: usize,
    /// Jobs none of whose trials has been claimed yet, on every node.
    pub jobs_queued: usize,
    /// Trials waiting for a node or worker to claim them, on every node.
    pub trials_queued: usize,
    /// Rows stored now.
    pub stored: StoredTotals,
    /// Free bytes in the data directory (client writes are refused under `limits.min_free_bytes`).
    pub free_bytes: u64,
    /// Every budget this server enforces (docs/operations.md lists what a refusal looks like).
    pub limits: Limits,
    /// The sessions' storage writer: writes waiting, and refused because its queue was full.
    pub store_waiting: usize,
    pub store_refused: u64,
    /// Bytes this node's live sessions hold, as counted at their admission (against
    /// `limits.session_memory_bytes` in all, `limits.session_memory_per_address_bytes` an
    /// address).
    #[serde(default)]
    pub session_memory_used_bytes: u64,
    /// What checkpointing this node's live sessions has cost since it started.
    #[serde(default)]
    pub checkpoints: CheckpointTotals,
}

/// Checkpoints of live sessions written by a node since it started: how many, their bytes (the
/// snapshots' JSON and the recordings' new frames), those skipped (the queue was full), those
/// fenced (another node had adopted the session), and the CPU spent serializing them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct CheckpointTotals {
    pub written: u64,
    pub bytes: u64,
    pub skipped: u64,
    pub fenced: u64,
    pub encode_us: u64,
}

/// `POST /api/admin/drain`: the node drains; its sessions then.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Draining {
    /// Live sessions when the drain began.
    pub sessions: usize,
    /// Seconds the games in progress are given to end before they are handed over.
    pub drain_secs: u64,
}

/// Rows stored, by kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct StoredTotals {
    pub jobs: u64,
    pub policies: u64,
    pub games: u64,
    /// Bytes the policies take (against `limits.policies_max_bytes`).
    #[serde(default)]
    pub policy_bytes: u64,
}

/// The budgets of a server, as configured.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Limits {
    /// `time_limit / dt` of a session's or a job's scenario, at most.
    pub max_episode_steps: u64,
    /// Players in a scenario, at most.
    pub max_players: usize,
    /// A job's worst case in player-steps (trials x epochs x 2 x steps x players), at most.
    pub max_job_player_steps: u64,
    /// Live sessions, at most.
    pub max_sessions: usize,
    /// Rematches one session may have a second, and the burst allowed.
    pub rematches_per_second: f64,
    pub rematch_burst: f64,
    /// Games a session without a human slot stores a minute.
    pub machine_games_per_minute: usize,
    /// Finished games kept: the newest this many, none older than this many days.
    pub games_kept: u64,
    pub games_max_age_days: f64,
    /// Player policies in one uploaded file, and policies one address may store an hour.
    pub max_policy_players: usize,
    pub policies_per_hour: u32,
    /// Free bytes the data directory keeps in reserve.
    pub min_free_bytes: u64,
    /// API requests one address may send a second (0: no limit), and the burst allowed.
    pub rest_rate: f64,
    pub rest_burst: u32,
    /// Largest request body, and largest policy upload, in bytes.
    pub max_body_bytes: usize,
    pub max_policy_body_bytes: usize,
    /// TCP connections, in all and per address.
    pub max_http_connections: usize,
    pub max_http_connections_per_address: usize,
    /// WebSocket connections, in all and per address.
    pub max_ws_connections: usize,
    pub max_ws_connections_per_address: usize,
    /// Seconds for the first request head, between requests, and for a whole request.
    pub head_timeout_secs: f64,
    pub keepalive_timeout_secs: f64,
    pub request_timeout_secs: f64,
    /// Jobs waiting to run, at most.
    pub job_queue: usize,
    /// Rules of one player's rule base (a scenario's, a job's or an uploaded policy's), at most.
    #[serde(default)]
    pub max_rules: usize,
    /// Live sessions one address may hold.
    #[serde(default)]
    pub max_sessions_per_address: usize,
    /// Player-steps a second that the sessions without a human slot may take, in all and per
    /// address; past it they are slowed (the sessions with a person are never slowed).
    #[serde(default)]
    pub machine_player_steps_per_second: u64,
    #[serde(default)]
    pub machine_player_steps_per_second_per_address: u64,
    /// Job event streams (`/api/jobs/{id}/events`) one address may hold open.
    #[serde(default)]
    pub max_event_streams_per_address: usize,
    /// Bytes of finished games kept, at most (the oldest go first), and player-frames (frames
    /// x players) of one stored recording (a longer game is stored at a coarser step).
    #[serde(default)]
    pub games_max_bytes: u64,
    #[serde(default)]
    pub max_recording_points: usize,
    /// Characters of a label or a name, and overrides of one job.
    #[serde(default)]
    pub max_label_chars: usize,
    #[serde(default)]
    pub max_overrides: usize,
    /// Whether an operator token is configured (it may delete and cancel anything).
    #[serde(default)]
    pub operator_token: bool,
    /// Bytes the stored policies may take before the oldest unused uploads and saved slots are
    /// deleted.
    #[serde(default)]
    pub policies_max_bytes: u64,
    /// Bytes of policies one address may store an hour (each counted at 50 bytes a rule and
    /// 1 KiB).
    #[serde(default)]
    pub policy_bytes_per_hour: u64,
    /// Jobs one address may have waiting, at most.
    #[serde(default)]
    pub job_queue_per_address: usize,
    /// Bytes a node's live sessions may hold, in all and those of one address.
    #[serde(default)]
    pub session_memory_bytes: u64,
    #[serde(default)]
    pub session_memory_per_address_bytes: u64,
}

/// Where a stored policy came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum PolicySource {
    /// Learned by a training job.
    Job,
    /// Uploaded as a file.
    Upload,
    /// Saved from a learning slot of a live session.
    Session,
    /// Shipped with the binary: a level of the default guards' ladder.
    Shipped,
}
