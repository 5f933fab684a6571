//! The store: rows (jobs, policies, games, owners, the default guards) *and* coordination
//! (trials as leased work items, nodes, the sessions each node owns), behind three narrow async
//! traits, [`Rows`], [`Work`] and [`Cluster`] (together [`Store`]), with two engines:
//!
//! - [`SqliteStore`]: rusqlite in WAL mode, one file under the data directory: the embedded
//!   default, for one node; one writer and a small pool of readers.
//! - [`PgStore`]: PostgreSQL through tokio-postgres and deadpool-postgres, shared by any number
//!   of nodes and workers.
//!
//! What both must agree on is written once, engine-free, in `rules` (typed statuses, what a job
//! becomes, fencing, the live view) and `sql` (the statements they run alike); the engines
//! only say how to read and write. Both keep the same contract (the tests in
//! `tests/tests/store.rs` run against both): what a call returned `Ok` for is committed; a
//! trial's result, a job's policies and its final state are written only by the current holder
//! of the item's lease (fenced by the attempt number); times that leases compare are the
//! store's own clock (PostgreSQL's for [`PgStore`]), so nodes whose clocks disagree still agree
//! on who holds what. Rows keep their API shape as JSON (`proto` types) beside the columns that
//! queries need.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use async_trait::async_trait;
use proto::api::{DefaultGuards, GameInfo, GameRecord, JobCurve, JobInfo, PolicyInfo, SessionInfo};
use proto::{PlayerPolicy, ScenarioSpec};

mod pg;
mod rules;
mod sql;
mod sqlite;
mod writer;

pub use pg::PgStore;
pub use rules::{QueueLimits, QueueOver, WorkStatus, adopter, adopts};
pub use sqlite::{SqliteStore, WriterHold};
pub use writer::{QueueFull, StoreWriter};

/// Free bytes the data directory keeps in reserve by default: writes that clients ask for are
/// refused below it (a job's own bookkeeping still goes through).
pub const DEFAULT_MIN_FREE: u64 = 256 * 1024 * 1024;

/// Claims of one trial, at most: a trial whose holder died this many times fails its job.
pub const MAX_ATTEMPTS: u32 = 3;

/// A storage failure.
#[derive(Debug, thiserror::Error)]
pub enum StorageError {
    /// SQLite refused an operation.
    #[error("database error: {0}")]
    Sqlite(#[from] rusqlite::Error),
    /// PostgreSQL refused an operation.
    #[error("database error: {}", pg_message(.0))]
    Postgres(#[from] tokio_postgres::Error),
    /// No connection to PostgreSQL could be had.
    #[error("database unavailable: {0}")]
    Pool(String),
    /// A stored document no longer parses (a corrupted or foreign database).
    #[error("stored data is corrupt: {0}")]
    Corrupt(#[from] serde_json::Error),
    /// Writing one game of a batch failed (the message is the database's).
    #[error("database error: {0}")]
    Grouped(String),
    /// The data directory is low on space: writes are refused until some is freed.
    #[error(
        "the data directory has {free} bytes free, under the {min_free} this server keeps in reserve; try again later"
    )]
    LowSpace { free: u64, min_free: u64 },
    /// The data directory could not be created.
    #[error("cannot use data directory {path}: {source}")]
    Dir {
        path: PathBuf,
        source: std::io::Error,
    },
    /// A job that is already final.
    #[error("job {0} is {1}")]
    Final(String, String),
    /// A job the queue has no place for (`Rows::put_job` with limits).
    #[error(transparent)]
    Queue(#[from] rules::QueueOver),
    /// A status column holds a value no mapping knows (a corrupt, or newer, database).
    #[error("stored data is corrupt: {column} holds {value:?}, which this version does not know")]
    Unknown { column: &'static str, value: String },
    /// A blocking task of the SQLite engine did not finish.
    #[error("storage task failed: {0}")]
    Task(String),
    /// `--database` names no engine this build has.
    #[error("unsupported database URL {0:?}: use postgres://user:password@host:port/database")]
    Url(String),
}

/// What PostgreSQL said (its `db error` alone names nothing).
fn pg_message(e: &tokio_postgres::Error) -> String {
    match e.as_db_error() {
        Some(d) => format!("{} ({})", d.message(), d.code().code()),
        None => e.to_string(),
    }
}

pub type Result<T> = std::result::Result<T, StorageError>;

/// What is stored, in rows, for `/health`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Totals {
    pub jobs: u64,
    pub policies: u64,
    pub games: u64,
    /// Jobs none of whose trials has been claimed yet.
    pub queued_jobs: u64,
    /// Bytes the stored policies' bodies take.
    pub policy_bytes: u64,
    /// Trials waiting for a claim, of every job (a job's assembly, which waits for its trials,
    /// is not one).
    pub queued_trials: u64,
}

/// How long finished games are kept: the newest `keep` at most, none older than `max_age_ms`,
/// and the newest that fit in `max_bytes` (their JSON, as stored).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Retention {
    pub keep: u64,
    pub max_age_ms: i64,
    pub max_bytes: u64,
}

/// What an owner token may be recorded for (sessions keep theirs in memory, with the session).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Owned {
    Job,
    Policy,
}

impl Owned {
    pub fn as_str(self) -> &'static str {
        match self {
            Owned::Job => "job",
            Owned::Policy => "policy",
        }
    }
}

/// A job row: its API view, the request that made it (to run or restart it) and its scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct JobRow {
    pub info: JobInfo,
    pub request: proto::api::CreateJob,
    pub scenario: ScenarioSpec,
    /// The client that queued it (its budget key, `crate::http` says which); none for the
    /// server's own jobs. Kept out of the public `info`.
    pub address: Option<String>,
}

/// A node as it registers itself: who, where, and how busy.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeBeat {
    pub name: String,
    /// `node` or `worker`.
    pub kind: String,
    pub url: Option<String>,
    /// Random per process start: a restarted node is a new incarnation of the same name.
    pub incarnation: String,
    pub sessions: u64,
    pub running_trials: u64,
    /// Draining (stopping, handing its sessions over): alive, but it adopts none.
    pub draining: bool,
}

/// A registered node, as the store last heard from it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeRow {
    pub beat: NodeBeat,
    pub started_ms: i64,
    pub heartbeat_ms: i64,
    /// Milliseconds since its heartbeat, by the store's clock.
    pub age_ms: i64,
}

/// A claimed work item: trial `item` of `job`, or, with `item == trials`, the job's assembly
/// (the optimal episode, plots and policies, once every trial is done). `attempt` fences every
/// write: a holder whose lease another node took over writes nothing.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Claim {
    pub job: String,
    pub item: usize,
    pub trials: usize,
    pub attempt: u32,
    pub node: String,
}

impl Claim {
    /// Whether this is the job's assembly rather than one of its trials.
    pub fn is_assembly(&self) -> bool {
        self.item == self.trials
    }
}

/// What a renewal found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Renewal {
    /// The lease is still ours; `cancel`: the job was asked to stop.
    Held { cancel: bool },
    /// Another node holds the item now (ours expired and was claimed again), or it ended.
    Lost,
}

/// How a trial ends short of a result.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum TrialEnd {
    /// The job was cancelled.
    Cancelled,
    /// The trial failed (a panic, an invalid setup): the job fails with this reason.
    Failed(String),
    /// The node stops: the trial goes back to the queue without counting the attempt.
    Released,
}

/// A live session as its owner publishes it.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionRow {
    pub info: SessionInfo,
    /// The owner's public base URL.
    pub url: String,
}

/// A live session's checkpoint (or, `handed`, its hand-off) as its owner writes it: the
/// snapshot's JSON without its recording, and the recording's frames from `first` on (f32 little
/// endian, `[x, y, heading, active]` per slot and frame; with `first` 0 they replace the stored
/// ones). Fenced by `node` and `epoch`: a node whose session another adopted writes nothing.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckpointRow {
    pub id: String,
    pub node: String,
    pub epoch: i64,
    pub tick: u64,
    pub handed: bool,
    pub body: String,
    pub first: u64,
    pub frames: Vec<u8>,
}

/// A checkpoint no alive node holds: released by a node that stopped (`released_by`), or whose
/// node stopped beating.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Orphan {
    pub id: String,
    pub node: String,
    pub epoch: i64,
    pub tick: u64,
    pub handed: bool,
    pub released_by: Option<String>,
    /// Milliseconds since it was last written, by the store's clock.
    pub age_ms: i64,
}

/// An adopted checkpoint: the snapshot's JSON and the recording's frames, whole.
#[derive(Debug, Clone, PartialEq)]
pub struct Adopted {
    pub epoch: i64,
    pub body: String,
    pub frames: Vec<u8>,
}

/// Rows: jobs, policies, games, owners and the default guards, and what is stored in all.
/// Every method is one transaction.
#[async_trait]
pub trait Rows: Send + Sync + 'static {
    /// `sqlite` or `postgres`.
    fn engine(&self) -> &'static str;

    /// Refuses a write a client asked for while the data directory is low on space (SQLite);
    /// PostgreSQL manages its own disk. Returns the free bytes, as far as known.
    fn check_space(&self) -> Result<u64>;

    /// The free bytes kept in reserve.
    fn min_free(&self) -> u64;

    async fn totals(&self) -> Result<Totals>;

    /// Whether nothing has ever been stored (a first start).
    async fn is_empty(&self) -> Result<bool>;

    /// Deletes the games that `rule` no longer keeps; returns how many.
    async fn prune_games(&self, rule: Retention) -> Result<usize>;

    // ---- jobs ----

    /// Stores a new job with its work items: one per trial and its assembly, all queued
    /// (refused while the data directory is low on space). With `queue`, in the same
    /// transaction, only while [`rules::admit_job`] admits it (else `StorageError::Queue`): the
    /// count and the insert cannot be split by another client's job.
    async fn put_job(&self, row: &JobRow, queue: Option<rules::QueueLimits>) -> Result<()>;

    /// A job with its live state: status, progress and each trial's state.
    async fn job(&self, id: &str) -> Result<Option<JobRow>>;

    /// Every job, newest first, with its live state.
    async fn jobs(&self) -> Result<Vec<JobInfo>> {
        self.jobs_page(usize::MAX, None).await
    }

    /// At most `limit` jobs after the job `before` (none: from the newest), newest first.
    async fn jobs_page(&self, limit: usize, before: Option<&str>) -> Result<Vec<JobInfo>>;

    /// The curve: the stored one of a finished job, else the trials' progress so far.
    async fn job_curve(&self, id: &str) -> Result<Option<JobCurve>>;

    async fn job_plot(&self, id: &str, name: &str) -> Result<Option<Vec<u8>>>;

    /// Asks a job to stop: queued trials are cancelled at once, running ones at their next
    /// renewal; a job with nothing running becomes `cancelled` here. `Final` if it had ended.
    async fn cancel_job(&self, id: &str) -> Result<Option<JobInfo>>;

    /// Records that a job's runner could not start it at all (`failed`, with the reason).
    async fn fail_job(&self, id: &str, reason: &str) -> Result<()>;

    // ---- policies ----

    /// Several policies in one transaction (refused while the data directory is low on space).
    async fn put_policies(&self, items: &[(PolicyInfo, PlayerPolicy)]) -> Result<()>;
    async fn policy(&self, id: &str) -> Result<Option<(PolicyInfo, PlayerPolicy)>>;
    /// Every policy, newest first.
    async fn policies(&self) -> Result<Vec<PolicyInfo>>;
    /// Every policy with the bytes its body takes in the store, oldest first.
    async fn policy_sizes(&self) -> Result<Vec<(PolicyInfo, u64)>>;
    /// Every stored job's request (what each names as its slots' policies).
    async fn job_requests(&self) -> Result<Vec<proto::api::CreateJob>>;
    /// Deletes a policy (and its owner); false if there was none. Never refused for lack of
    /// space: deleting is how space comes back.
    async fn delete_policy(&self, id: &str) -> Result<bool>;

    // ---- ownership ----

    /// Records `hash` (of an owner token) as the owner of each of `ids`.
    async fn set_owner(&self, kind: Owned, ids: &[String], hash: &str) -> Result<()>;
    /// The owner token's hash of a thing; `None`: the server's own (or unknown).
    async fn owner(&self, kind: Owned, id: &str) -> Result<Option<String>>;

    // ---- games ----

    /// Stores several finished games in one transaction; one outcome per game, in order (a
    /// failing row fails alone). Refused whole while space is low.
    async fn put_games(&self, records: Vec<Arc<GameRecord>>) -> Vec<Result<()>>;
    async fn game(&self, id: &str) -> Result<Option<GameRecord>>;
    /// The newest `limit` games, newest first.
    async fn games(&self, limit: usize) -> Result<Vec<GameInfo>>;

    // ---- the default guards ----

    async fn default_guards(&self) -> Result<Option<DefaultGuards>>;
    async fn set_default_guards(&self, d: &DefaultGuards) -> Result<()>;
}

/// Work items under leases: trials and each job's assembly, claimed by any node, their writes
/// fenced by the claim's attempt. Every method is one transaction.
#[async_trait]
pub trait Work: Send + Sync + 'static {
    /// Claims the oldest claimable item for `node` under a lease of `lease`: a queued one, or a
    /// running one whose lease expired (its holder is presumed dead). Items that expired
    /// [`MAX_ATTEMPTS`] times fail their job instead.
    async fn claim(&self, node: &str, lease: Duration) -> Result<Option<Claim>>;

    /// Extends the lease, and stores the trial's test payoffs so far when given.
    async fn renew(
        &self,
        claim: &Claim,
        lease: Duration,
        progress: Option<&[f64]>,
    ) -> Result<Renewal>;

    /// Stores a trial's result (JSON) and marks it done; false if the lease was lost.
    async fn finish_trial(&self, claim: &Claim, result: &str) -> Result<bool>;

    /// Ends a trial (or assembly) short of a result; false if the lease was lost.
    async fn end_trial(&self, claim: &Claim, end: &TrialEnd) -> Result<bool>;

    /// The stored results of a job's trials, in trial order.
    async fn trial_results(&self, job: &str) -> Result<Vec<String>>;

    /// The assembly's write, fenced like a trial's: the job's final view, curve, plots and the
    /// policies its trials learned, in one transaction; false if the lease was lost.
    async fn finish_job(
        &self,
        claim: &Claim,
        info: &JobInfo,
        curve: &JobCurve,
        plots: &[(&str, Vec<u8>)],
        policies: &[(PolicyInfo, PlayerPolicy)],
    ) -> Result<bool>;

    /// Expires every lease `node` holds (a node starting again under its name: whatever its
    /// previous incarnation held is free to claim at once, and that incarnation's writes are
    /// fenced off); marks its sessions lost. Returns the items freed.
    async fn expire_node(&self, node: &str) -> Result<usize>;
}

/// Nodes and the sessions they publish, and the once-per-cluster flag.
#[async_trait]
pub trait Cluster: Send + Sync + 'static {
    /// Registers or refreshes a node; the store stamps the heartbeat with its own clock.
    async fn heartbeat(&self, beat: &NodeBeat) -> Result<()>;
    /// Every registered node.
    async fn nodes(&self) -> Result<Vec<NodeRow>>;

    /// Publishes `node`'s live sessions: upserts `changed`, drops this node's rows not in
    /// `live`, and renews the lease of all of them to `lease` from now.
    async fn publish_sessions(
        &self,
        node: &str,
        changed: &[SessionRow],
        live: &[String],
        lease: Duration,
    ) -> Result<()>;
    /// Every published session, with whether its lease has expired (its owner is gone).
    async fn sessions(&self) -> Result<Vec<(SessionRow, bool)>>;
    async fn session(&self, id: &str) -> Result<Option<(SessionRow, bool)>>;
    /// Deletes sessions reported lost for longer than `age`.
    async fn prune_sessions(&self, age: Duration) -> Result<usize>;

    /// Writes each checkpoint whose writer still holds its session (one transaction each):
    /// whether it held, per row.
    async fn put_checkpoints(&self, rows: &[CheckpointRow]) -> Result<Vec<bool>>;
    /// The checkpoints no alive node holds: released ones, and those whose node's heartbeat
    /// is older than `alive_within`.
    async fn orphans(&self, alive_within: Duration) -> Result<Vec<Orphan>>;
    /// Session `id`'s checkpoint if it is an orphan as [`Cluster::orphans`] counts them.
    async fn orphan(&self, id: &str, alive_within: Duration) -> Result<Option<Orphan>>;
    /// Takes `orphan` for `node` if no one took it since it was read (its epoch moves on):
    /// the checkpoint, or `None` when another node was first.
    async fn adopt(&self, orphan: &Orphan, node: &str) -> Result<Option<Adopted>>;
    /// Deletes the checkpoint of a session that ended, if `node` still holds it at `epoch`.
    async fn drop_checkpoint(&self, id: &str, node: &str, epoch: i64) -> Result<()>;
    /// Releases every checkpoint held under `node`'s name (a new start under the same name
    /// adopts them like any node).
    async fn release_node(&self, node: &str) -> Result<usize>;

    /// Takes the cluster-wide right to do `what` once (e.g. train the first-start guards):
    /// true for exactly one caller ever.
    async fn once(&self, what: &str, node: &str) -> Result<bool>;
}

/// The whole store, as a node holds it: every engine is one, and a caller that needs only a
/// part takes that part's trait (an `Arc<dyn Store>` coerces to it).
pub trait Store: Rows + Work + Cluster {}

impl<T: Rows + Work + Cluster> Store for T {}

/// Opens the store `database` names (`postgres://...`), or SQLite under `data` without one;
/// applies the schema migrations either way. A bad URL or an unreachable database is an error
/// here, at start.
pub async fn open(
    database: Option<&str>,
    data: &std::path::Path,
    min_free: u64,
) -> Result<Arc<dyn Store>> {
    match database {
        None => {
            let s = SqliteStore::open(data).await?;
            s.set_min_free(min_free);
            Ok(Arc::new(s))
        }
        Some(url) if url.starts_with("postgres://") || url.starts_with("postgresql://") => {
            Ok(Arc::new(PgStore::connect(url).await?))
        }
        Some(url) => Err(StorageError::Url(url.to_owned())),
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::JobRow;

    /// A queued job of `paper-two-guards`, seed 3, as the engines' own tests store it (the
    /// tests crate has its own, `territory_tests::job_row`).
    pub fn job_row(id: &str, trials: usize, epochs: usize) -> JobRow {
        use proto::api::{CreateJob, JobInfo, JobProgress, JobStatus, ScenarioRef};
        JobRow {
            info: JobInfo {
                id: id.into(),
                label: None,
                status: JobStatus::Queued,
                scenario: "paper-two-guards".into(),
                trials,
                epochs,
                seed: 3,
                overrides: vec![],
                progress: JobProgress {
                    epochs_done: 0,
                    epochs_total: trials * epochs,
                    mean_payoff: None,
                },
                error: None,
                created_ms: 1,
                started_ms: None,
                finished_ms: None,
                summary: None,
                policies: vec![],
                trial_states: vec![],
                owner_token: None,
                by_server: false,
            },
            request: CreateJob {
                scenario: ScenarioRef::Name("paper-two-guards".into()),
                trials,
                epochs,
                seed: 3,
                overrides: vec![],
                guards: None,
                invader: None,
                slots: None,
                label: None,
                plan: Default::default(),
            },
            scenario: crate::game::builtin("paper-two-guards").expect("a built-in scenario"),
            address: None,
        }
    }
}
