//! The rules both engines share, written once over typed states: what a work item's status
//! column holds, what a job becomes when one of its items changes, how a claim and a holder's
//! writes are fenced by the attempt, what an expired lease turns into, and the live view of a
//! job from its items. Engine-free: nothing here runs SQL or knows a driver; the engines read
//! the columns, ask these functions what follows, and write it.

use proto::PlayerPolicy;
use proto::api::{JobCurve, JobInfo, JobStatus, PolicyInfo, TrialState, TrialStatus};

use super::{Claim, JobRow, MAX_ATTEMPTS, Result, StorageError, TrialEnd};

/// How many jobs may wait for their first claim: in all, and queued by one address.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct QueueLimits {
    pub total: usize,
    pub per_address: usize,
}

/// Why a job may not be queued now.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum QueueOver {
    /// The queue holds its `total`.
    #[error("the job queue is full ({0} jobs waiting); try again when one has started")]
    Full(usize),
    /// The job's address already has its share of the queue waiting.
    #[error(
        "this address already has {0} jobs waiting, its share of the queue; try again when one of them has started"
    )]
    Share(usize),
}

/// Whether a job of `address` (none: the server's own, which has no share) may join a queue
/// where `waiting` jobs wait, `of_address` of them that address's. An address at its share
/// is told so even when the queue is full as well: waiting for the queue would not help it.
pub fn admit_job(
    waiting: u64,
    of_address: u64,
    address: Option<&str>,
    limits: QueueLimits,
) -> std::result::Result<(), QueueOver> {
    if address.is_some() && of_address >= limits.per_address as u64 {
        return Err(QueueOver::Share(limits.per_address));
    }
    if waiting >= limits.total as u64 {
        return Err(QueueOver::Full(limits.total));
    }
    Ok(())
}

/// A work item's status, as the `work.status` column holds it. The column predates the API's
/// names: a finished item is `done` there (the API says `succeeded`), and existing databases
/// keep that value. [`WorkStatus::column`] and [`WorkStatus::from_column`] are the one mapping
/// between the two; the SQL of both engines names the same values in its `WHERE` clauses and
/// partial indexes (a test below checks every such literal against this mapping).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WorkStatus {
    /// Waiting for a claim (a job's assembly waits too until it is `ready`).
    Queued,
    /// Held under a lease by `owner`, in its `attempt`-th claim.
    Running,
    /// Finished with a result (a trial) or with the job's final write (the assembly).
    Done,
    /// Failed, with the reason in `error`; it fails its job.
    Failed,
    /// Its job was asked to stop.
    Cancelled,
}

impl WorkStatus {
    pub const ALL: [WorkStatus; 5] = [
        WorkStatus::Queued,
        WorkStatus::Running,
        WorkStatus::Done,
        WorkStatus::Failed,
        WorkStatus::Cancelled,
    ];

    /// The column's value.
    pub fn column(self) -> &'static str {
        match self {
            WorkStatus::Queued => "queued",
            WorkStatus::Running => "running",
            WorkStatus::Done => "done",
            WorkStatus::Failed => "failed",
            WorkStatus::Cancelled => "cancelled",
        }
    }

    /// The status a column holds; any other value is a corrupt (or newer) database, refused
    /// with the value named rather than read as some status.
    pub fn from_column(value: &str) -> Result<Self> {
        Self::ALL
            .into_iter()
            .find(|s| s.column() == value)
            .ok_or_else(|| StorageError::Unknown {
                column: "work.status",
                value: value.to_owned(),
            })
    }

    /// The API's name for it.
    pub fn trial_status(self) -> TrialStatus {
        match self {
            WorkStatus::Queued => TrialStatus::Queued,
            WorkStatus::Running => TrialStatus::Running,
            WorkStatus::Done => TrialStatus::Succeeded,
            WorkStatus::Failed => TrialStatus::Failed,
            WorkStatus::Cancelled => TrialStatus::Cancelled,
        }
    }
}

/// The status a `jobs.status` column holds (the API's names, [`JobStatus::as_str`]); any other
/// value is refused with the value named.
pub fn job_status(value: &str) -> Result<JobStatus> {
    JobStatus::parse(value).ok_or_else(|| StorageError::Unknown {
        column: "jobs.status",
        value: value.to_owned(),
    })
}

/// A job's stored columns: its view as JSON and the live fields kept beside it.
pub struct JobColumns {
    pub info: String,
    pub status: String,
    pub error: Option<String>,
    pub started_ms: Option<i64>,
    pub finished_ms: Option<i64>,
}

impl JobColumns {
    /// The API view: the stored JSON with the live columns over it.
    pub fn view(self) -> Result<JobInfo> {
        let mut info: JobInfo = serde_json::from_str(&self.info)?;
        info.status = job_status(&self.status)?;
        if self.error.is_some() {
            info.error = self.error;
        }
        info.started_ms = self.started_ms.or(info.started_ms);
        info.finished_ms = self.finished_ms.or(info.finished_ms);
        Ok(info)
    }
}

/// A trial's live state as the store keeps it, turned into the API's view.
pub fn trial_state(
    trial: usize,
    status: WorkStatus,
    owner: Option<String>,
    attempt: i64,
) -> TrialState {
    TrialState {
        trial,
        status: status.trial_status(),
        node: owner,
        attempts: attempt.max(0) as u32,
    }
}

/// What a job becomes after one of its items changed, from its items' states (status and
/// error of each, the assembly among them) and whether it was asked to stop: a failed item
/// fails it; a stop request with nothing left running cancels it; else it stays as it is
/// (success is written by the assembly itself). When it does change, its queued items are
/// cancelled with it.
pub fn settle(
    items: &[(WorkStatus, Option<String>)],
    cancel_requested: bool,
) -> Option<(JobStatus, String)> {
    if let Some((_, e)) = items.iter().find(|(s, _)| *s == WorkStatus::Failed) {
        return Some((
            JobStatus::Failed,
            e.clone().unwrap_or_else(|| "a trial failed".into()),
        ));
    }
    if cancel_requested && !items.iter().any(|(s, _)| *s == WorkStatus::Running) {
        return Some((JobStatus::Cancelled, "cancelled".into()));
    }
    None
}

/// The claim of an item found claimable with `attempt` claims so far: the claim is the next
/// attempt. Every later write of the holder names that attempt (the fence, `sql::FENCE`), so a
/// holder whose lease was claimed again writes nothing.
pub fn claim_of(job: String, item: i64, trials: i64, attempt: i64, node: &str) -> Claim {
    Claim {
        job,
        item: item as usize,
        trials: trials as usize,
        attempt: (attempt + 1) as u32,
        node: node.to_owned(),
    }
}

/// What a fenced write of a holder does to its item.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transition {
    /// A trial's result, or the assembly's final write: `done`.
    Finish,
    /// The job was asked to stop: `cancelled`.
    Cancel,
    /// The trial failed: `failed`, with the reason (which fails the job).
    Fail,
    /// The node stops: back to `queued`, and the attempt does not count.
    Release,
}

impl Transition {
    /// How a trial that ends short of a result moves.
    pub fn of(end: &TrialEnd) -> Self {
        match end {
            TrialEnd::Cancelled => Transition::Cancel,
            TrialEnd::Failed(_) => Transition::Fail,
            TrialEnd::Released => Transition::Release,
        }
    }

    /// The item's status after it.
    pub fn to(self) -> WorkStatus {
        match self {
            Transition::Finish => WorkStatus::Done,
            Transition::Cancel => WorkStatus::Cancelled,
            Transition::Fail => WorkStatus::Failed,
            Transition::Release => WorkStatus::Queued,
        }
    }

    /// Whether the attempt it ends counts toward [`MAX_ATTEMPTS`]: a release was not the
    /// trial's fault, so its attempt is given back.
    pub fn counts_attempt(self) -> bool {
        self != Transition::Release
    }
}

/// What a running item whose lease ran out becomes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Expiry {
    /// Its job was asked to stop: it is cancelled, not claimed again.
    Cancel,
    /// It lost its node [`MAX_ATTEMPTS`] times: it fails (and its job), with this reason.
    Fail(String),
    /// It may be claimed again, as the next attempt.
    Reclaim,
}

/// What an expired item of `trials` becomes, after `attempt` claims, its last by `owner`.
pub fn on_expiry(
    item: usize,
    trials: usize,
    attempt: i64,
    owner: Option<&str>,
    cancel_requested: bool,
) -> Expiry {
    if cancel_requested {
        Expiry::Cancel
    } else if attempt >= i64::from(MAX_ATTEMPTS) {
        Expiry::Fail(expired_reason(item, trials, owner))
    } else {
        Expiry::Reclaim
    }
}

/// The reason a job fails when one of its items lost its node too often.
fn expired_reason(item: usize, trials: usize, owner: Option<&str>) -> String {
    let what = if item == trials {
        "the job's assembly".to_owned()
    } else {
        format!("trial {item}")
    };
    format!(
        "{what} lost its node {MAX_ATTEMPTS} times (last: {}); its lease expired each time",
        owner.unwrap_or("unknown")
    )
}

/// A change to a row, as a plan of [`rules`](self) names it. The engines carry each out in their
/// own transaction, through the one statement `sql::write` gives it; the plans decide which
/// rows change and how, the engines only read the rows the plans are given and add their locks.
#[derive(Debug, Clone, PartialEq)]
pub enum Write {
    /// A new job's row, queued (`info`, `request` and `scenario` as JSON).
    InsertJob {
        job: String,
        status: JobStatus,
        created_ms: i64,
        info: String,
        request: String,
        scenario: String,
        trials: i64,
        address: Option<String>,
    },
    /// A new job's items: one per trial, ready at once, and the assembly (item = trials),
    /// ready once every trial is done; all queued.
    InsertItems {
        job: String,
        trials: i64,
        created_ms: i64,
    },
    /// A policy's row: its view and its body, as JSON.
    InsertPolicy {
        id: String,
        created_ms: i64,
        info: String,
        body: String,
    },
    /// One of a finished job's plots, replacing one of the same name.
    InsertPlot {
        job: String,
        name: String,
        png: Vec<u8>,
    },
    /// The assembly's write of the job's final view and curve (as JSON).
    FinishJob {
        job: String,
        status: JobStatus,
        info: String,
        curve: String,
        error: Option<String>,
        finished_ms: Option<i64>,
    },
    /// `job` is asked to stop.
    RequestCancel { job: String },
    /// The queued items of `job` are cancelled.
    CancelQueued { job: String },
    /// `job` ends (a failed item, or a stop request with nothing running): its status, why,
    /// and when; it is asked to stop from then on.
    EndJob {
        job: String,
        status: JobStatus,
        error: String,
        at: i64,
    },
    /// An expired item moves to `to`: cancelled, or failed with the reason `error`.
    Expire {
        job: String,
        item: i64,
        to: WorkStatus,
        error: Option<String>,
    },
    /// A claim takes its item, under a lease until `until`.
    Take { claim: Claim, until: i64 },
    /// The job of a claimed item starts at `at`, unless it had.
    StartJob { job: String, at: i64 },
    /// A holder's write, fenced by its claim: its item moves by `transition`, with `arg` (a
    /// trial's result, or the reason it failed).
    Fenced {
        claim: Claim,
        transition: Transition,
        arg: Option<String>,
    },
    /// The last trial of `job` done makes its assembly claimable.
    ReadyAssembly { job: String },
    /// A session's checkpoint, fenced by its holder (`node`, `epoch`): inserted, or written
    /// over the holder's own.
    Checkpoint {
        id: String,
        node: String,
        epoch: i64,
        tick: i64,
        handed: bool,
        body: String,
    },
    /// The session's stored frames are dropped (its recording starts again, or was halved).
    ClearFrames { id: String },
    /// The session's frames from `first` on.
    Frames {
        id: String,
        first: i64,
        rows: Vec<u8>,
    },
    /// The holder gives the session up for any node to adopt.
    Release {
        id: String,
        node: String,
        epoch: i64,
    },
    /// A node takes an orphan, if it is as it was read.
    Adopt {
        id: String,
        from: String,
        epoch: i64,
        to: String,
    },
    /// The holder's session ended.
    DropCheckpoint {
        id: String,
        node: String,
        epoch: i64,
    },
}

impl Write {
    /// The job whose rows the write changes (a policy belongs to none).
    pub fn job(&self) -> Option<&str> {
        match self {
            Write::InsertPolicy { .. }
            | Write::Checkpoint { .. }
            | Write::ClearFrames { .. }
            | Write::Frames { .. }
            | Write::Release { .. }
            | Write::Adopt { .. }
            | Write::DropCheckpoint { .. } => None,
            Write::Take { claim, .. } | Write::Fenced { claim, .. } => Some(&claim.job),
            Write::InsertJob { job, .. }
            | Write::InsertItems { job, .. }
            | Write::InsertPlot { job, .. }
            | Write::FinishJob { job, .. }
            | Write::RequestCancel { job }
            | Write::CancelQueued { job }
            | Write::EndJob { job, .. }
            | Write::Expire { job, .. }
            | Write::StartJob { job, .. }
            | Write::ReadyAssembly { job } => Some(job),
        }
    }
}

/// A checkpoint's writes: the fenced one, and those that follow when it held (its frames; and,
/// for a hand-off, its release to whichever node adopts it).
pub fn checkpoint_plan(row: &super::CheckpointRow) -> (Write, Vec<Write>) {
    let fenced = Write::Checkpoint {
        id: row.id.clone(),
        node: row.node.clone(),
        epoch: row.epoch,
        tick: row.tick as i64,
        handed: row.handed,
        body: row.body.clone(),
    };
    let mut then = Vec::new();
    if row.first == 0 {
        then.push(Write::ClearFrames { id: row.id.clone() });
    }
    if !row.frames.is_empty() {
        then.push(Write::Frames {
            id: row.id.clone(),
            first: row.first as i64,
            rows: row.frames.clone(),
        });
    }
    if row.handed {
        then.push(Write::Release {
            id: row.id.clone(),
            node: row.node.clone(),
            epoch: row.epoch,
        });
    }
    (fenced, then)
}

/// An orphan waits this long for the node [`adopter`] names before any node may take it.
pub const ADOPT_AFTER_MS: i64 = 3_000;

/// Which of the alive nodes `nodes` adopts session `id`: the highest of a hash of the session
/// and each node's name (rendezvous hashing: orphans spread evenly, and every node agrees
/// without asking), never the node that released it. `None` when there is no other node.
pub fn adopter<'a>(id: &str, nodes: &[&'a str], released_by: Option<&str>) -> Option<&'a str> {
    nodes
        .iter()
        .copied()
        .filter(|n| Some(*n) != released_by)
        .max_by_key(|n| (fnv1a(id, n), *n))
}

/// Whether `node` takes `orphan` now: it is the adopter, or the orphan waited past
/// [`ADOPT_AFTER_MS`] (its adopter may be gone too) and `node` did not release it.
pub fn adopts(orphan: &super::Orphan, node: &str, alive: &[&str]) -> bool {
    let released_by = orphan.released_by.as_deref();
    if released_by == Some(node) {
        return false;
    }
    adopter(&orphan.id, alive, released_by) == Some(node) || orphan.age_ms > ADOPT_AFTER_MS
}

/// FNV-1a over `a`, a separator and `b`, then MurmurHash3's 64-bit finalizer (FNV alone
/// leaves names that differ in their last byte ordered alike): stable across builds and
/// platforms.
fn fnv1a(a: &str, b: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for byte in a.bytes().chain([0u8]).chain(b.bytes()) {
        h ^= u64::from(byte);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h ^= h >> 33;
    h = h.wrapping_mul(0xff51_afd7_ed55_8ccd);
    h ^= h >> 33;
    h = h.wrapping_mul(0xc4ce_b9fe_1a85_ec53);
    h ^ (h >> 33)
}

/// A job's state as [`settle_job`] reads it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct JobState {
    pub status: JobStatus,
    pub cancel_requested: bool,
}

/// An item that may be claimed, as the engines find it: queued and ready, or running under a
/// lease that ran out; `attempt` its claims so far.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Claimable {
    pub job: String,
    pub item: i64,
    pub trials: i64,
    pub attempt: i64,
}

/// A running item whose lease ran out, with its last holder and its job's stop request.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Expired {
    pub item: Claimable,
    pub owner: Option<String>,
    pub cancel_requested: bool,
}

/// The writes of a new job: its row and its items.
pub fn new_job(row: &JobRow) -> Result<Vec<Write>> {
    let (job, trials) = (row.info.id.clone(), row.info.trials as i64);
    Ok(vec![
        Write::InsertJob {
            job: job.clone(),
            status: row.info.status,
            created_ms: row.info.created_ms,
            info: serde_json::to_string(&row.info)?,
            request: serde_json::to_string(&row.request)?,
            scenario: serde_json::to_string(&row.scenario)?,
            trials,
            address: row.address.clone(),
        },
        Write::InsertItems {
            job,
            trials,
            created_ms: row.info.created_ms,
        },
    ])
}

/// The writes of new policies, one row each.
pub fn new_policies(items: &[(PolicyInfo, PlayerPolicy)]) -> Result<Vec<Write>> {
    items
        .iter()
        .map(|(info, body)| {
            Ok(Write::InsertPolicy {
                id: info.id.clone(),
                created_ms: info.created_ms,
                info: serde_json::to_string(info)?,
                body: serde_json::to_string(body)?,
            })
        })
        .collect()
}

/// What [`settle`] writes for `job`, in `state`, with its items' states (status and error
/// each), at `now`: nothing for a job already final or one that goes on; else its end, and its
/// queued items cancelled with it.
pub fn settle_job(
    job: &str,
    state: JobState,
    items: &[(WorkStatus, Option<String>)],
    now: i64,
) -> Vec<Write> {
    if state.status.is_final() {
        return Vec::new();
    }
    match settle(items, state.cancel_requested) {
        None => Vec::new(),
        Some((status, error)) => vec![
            Write::EndJob {
                job: job.to_owned(),
                status,
                error,
                at: now,
            },
            Write::CancelQueued {
                job: job.to_owned(),
            },
        ],
    }
}

/// A stop request for a job in `status` (`Final` if it had ended): its queued items are
/// cancelled at once, and it is asked to stop (work rows first, then the job's: the order in
/// which every transaction takes them). [`settle_job`] follows.
pub fn cancel_job(job: &str, status: JobStatus) -> Result<Vec<Write>> {
    if status.is_final() {
        return Err(StorageError::Final(
            job.to_owned(),
            status.as_str().to_owned(),
        ));
    }
    Ok(vec![
        Write::CancelQueued {
            job: job.to_owned(),
        },
        Write::RequestCancel {
            job: job.to_owned(),
        },
    ])
}

/// What a claimer does with the expired items it found, oldest lease first: each before the
/// first that may be claimed again is cancelled or failed ([`on_expiry`]), and its job is then
/// settled by the engine, one write at a time; that first one (if any) is the one to claim.
/// The items after it stay as they are, for a later claim.
pub fn expiry_plan(rows: Vec<Expired>) -> (Option<Claimable>, Vec<Write>) {
    let mut writes = Vec::new();
    for row in rows {
        let Claimable {
            job,
            item,
            trials,
            attempt,
        } = row.item;
        let (to, error) = match on_expiry(
            item as usize,
            trials as usize,
            attempt,
            row.owner.as_deref(),
            row.cancel_requested,
        ) {
            Expiry::Reclaim => {
                let item = Claimable {
                    job,
                    item,
                    trials,
                    attempt,
                };
                return (Some(item), writes);
            }
            Expiry::Cancel => (WorkStatus::Cancelled, None),
            Expiry::Fail(reason) => (WorkStatus::Failed, Some(reason)),
        };
        writes.push(Write::Expire {
            job,
            item,
            to,
            error,
        });
    }
    (None, writes)
}

/// The claim of `found` (if anything was) for `node` at `now`, under a lease of `lease_ms`: the
/// next attempt ([`claim_of`]); its item is taken and its job starts.
pub fn claim_step(
    found: Option<Claimable>,
    node: &str,
    now: i64,
    lease_ms: i64,
) -> (Option<Claim>, Vec<Write>) {
    let Some(Claimable {
        job,
        item,
        trials,
        attempt,
    }) = found
    else {
        return (None, Vec::new());
    };
    let claim = claim_of(job, item, trials, attempt, node);
    let writes = vec![
        Write::Take {
            claim: claim.clone(),
            until: now + lease_ms,
        },
        Write::StartJob {
            job: claim.job.clone(),
            at: now,
        },
    ];
    (Some(claim), writes)
}

/// A trial's result: the fenced write, and what follows when it held (the last trial done
/// makes the assembly claimable; then [`settle_job`], for a job asked to stop meanwhile).
pub fn finish_trial(claim: &Claim, result: &str) -> (Write, Vec<Write>) {
    let fenced = Write::Fenced {
        claim: claim.clone(),
        transition: Transition::Finish,
        arg: Some(result.to_owned()),
    };
    let job = claim.job.clone();
    (fenced, vec![Write::ReadyAssembly { job }])
}

/// A trial (or assembly) ended short of a result: the fenced write, with the reason of a
/// failure; [`settle_job`] follows when it held.
pub fn end_trial(claim: &Claim, end: &TrialEnd) -> Write {
    let arg = match end {
        TrialEnd::Failed(reason) => Some(reason.clone()),
        TrialEnd::Cancelled | TrialEnd::Released => None,
    };
    Write::Fenced {
        claim: claim.clone(),
        transition: Transition::of(end),
        arg,
    }
}

/// The assembly's write: the fenced write, and when it held the policies the trials learned,
/// the plots and the job's final view.
pub fn finish_job(
    claim: &Claim,
    info: &JobInfo,
    curve: &JobCurve,
    plots: &[(&str, Vec<u8>)],
    policies: &[(PolicyInfo, PlayerPolicy)],
) -> Result<(Write, Vec<Write>)> {
    let fenced = Write::Fenced {
        claim: claim.clone(),
        transition: Transition::Finish,
        arg: None,
    };
    let mut writes = new_policies(policies)?;
    writes.extend(plots.iter().map(|(name, png)| Write::InsertPlot {
        job: info.id.clone(),
        name: (*name).to_owned(),
        png: png.clone(),
    }));
    writes.push(Write::FinishJob {
        job: info.id.clone(),
        status: info.status,
        info: serde_json::to_string(info)?,
        curve: serde_json::to_string(curve)?,
        error: info.error.clone(),
        finished_ms: info.finished_ms,
    });
    Ok((fenced, writes))
}

/// Fills a job's live fields from its work items: the trials' states, and while it runs its
/// progress (epochs done, the latest payoffs' mean).
pub fn live_view(info: &mut JobInfo, items: Vec<(TrialState, Vec<f64>)>) {
    let mut trials: Vec<(TrialState, Vec<f64>)> = items
        .into_iter()
        .filter(|(t, _)| t.trial < info.trials)
        .collect();
    trials.sort_by_key(|(t, _)| t.trial);
    if !info.status.is_final() {
        let done: usize = trials.iter().map(|(_, p)| p.len()).sum();
        let latest: Vec<f64> = trials
            .iter()
            .filter_map(|(_, p)| p.last().copied())
            .collect();
        info.progress.epochs_done = done;
        info.progress.mean_payoff =
            (!latest.is_empty()).then(|| latest.iter().sum::<f64>() / latest.len() as f64);
    }
    info.trial_states = trials.into_iter().map(|(t, _)| t).collect();
}

/// The curve of a running job from its items' payoffs so far (the assembly, last, has none):
/// epoch k averages the trials that have finished it.
pub fn curve_of(items: &[Vec<f64>], optimal: Option<f64>) -> JobCurve {
    let payoffs = &items[..items.len().saturating_sub(1)];
    let done = payoffs.iter().map(Vec::len).max().unwrap_or(0);
    let (mut mean, mut stderr) = (Vec::with_capacity(done), Vec::with_capacity(done));
    for e in 0..done {
        let xs: Vec<f64> = payoffs.iter().filter_map(|t| t.get(e).copied()).collect();
        let (m, s) = crate::train::mean_stderr(&xs);
        mean.push(m);
        stderr.push(s);
    }
    JobCurve::new(mean, stderr, optimal)
}

/// The same refusal for each of `n` games.
pub fn refuse_all(e: StorageError, n: usize) -> Vec<Result<()>> {
    let (free, min_free) = match e {
        StorageError::LowSpace { free, min_free } => (free, min_free),
        _ => (0, 0),
    };
    (0..n)
        .map(|_| Err(StorageError::LowSpace { free, min_free }))
        .collect()
}

/// One failure for each of `n` games of a batch whose transaction failed as a whole.
pub fn fail_all(e: &StorageError, n: usize) -> Vec<Result<()>> {
    let msg = e.to_string();
    (0..n)
        .map(|_| Err(StorageError::Grouped(msg.clone())))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_address_holds_at_most_its_share_of_the_queue_and_others_still_queue() {
        let limits = QueueLimits {
            total: 16,
            per_address: 4,
        };
        let a = Some("127.0.0.2");
        assert_eq!(admit_job(3, 3, a, limits), Ok(()));
        assert_eq!(admit_job(4, 4, a, limits), Err(QueueOver::Share(4)));
        // Another address queues beside the first one's four.
        assert_eq!(admit_job(4, 0, Some("127.0.0.3"), limits), Ok(()));
        // A full queue refuses everyone, the address at its share with its own reason.
        assert_eq!(admit_job(16, 1, a, limits), Err(QueueOver::Full(16)));
        assert_eq!(admit_job(16, 4, a, limits), Err(QueueOver::Share(4)));
        // The server's own jobs have no share, only the total.
        assert_eq!(admit_job(15, 15, None, limits), Ok(()));
        assert_eq!(admit_job(16, 0, None, limits), Err(QueueOver::Full(16)));
    }

    fn items(s: &[WorkStatus]) -> Vec<(WorkStatus, Option<String>)> {
        s.iter().map(|s| (*s, None)).collect()
    }

    #[test]
    fn every_work_status_maps_to_its_column_and_back() {
        for s in WorkStatus::ALL {
            assert_eq!(WorkStatus::from_column(s.column()).unwrap(), s);
        }
        // The column's name for a finished item is not the API's.
        assert_eq!(WorkStatus::Done.column(), "done");
        assert_eq!(WorkStatus::Done.trial_status(), TrialStatus::Succeeded);
        for s in [WorkStatus::Queued, WorkStatus::Running, WorkStatus::Failed] {
            assert_eq!(s.trial_status().as_str(), s.column());
        }
    }

    #[test]
    fn an_unknown_column_value_is_refused_with_the_value_named() {
        for bad in ["succeeded", "Done", "", "paused"] {
            let e = WorkStatus::from_column(bad).unwrap_err();
            assert!(
                matches!(&e, StorageError::Unknown { column: "work.status", value } if value == bad),
                "{e:?}"
            );
            assert!(e.to_string().contains(&format!("{bad:?}")), "{e}");
        }
        let e = job_status("done").unwrap_err();
        assert!(e.to_string().contains("jobs.status"), "{e}");
        for s in [
            JobStatus::Queued,
            JobStatus::Interrupted,
            JobStatus::Succeeded,
        ] {
            assert_eq!(job_status(s.as_str()).unwrap(), s);
        }
    }

    #[test]
    fn a_stored_job_with_an_unknown_status_is_refused() {
        let cols = JobColumns {
            info: "{}".into(),
            status: "paused".into(),
            error: None,
            started_ms: None,
            finished_ms: None,
        };
        // The JSON fails first here; either way nothing is read as some default status.
        assert!(cols.view().is_err());
    }

    #[test]
    fn settle_fails_on_a_failed_item_cancels_when_nothing_runs_and_else_waits() {
        use WorkStatus::*;
        // Nothing changes while items run or wait.
        assert_eq!(settle(&items(&[Running, Queued, Queued]), false), None);
        assert_eq!(settle(&items(&[Done, Done, Queued]), false), None);
        // A failed item fails the job with its reason, asked to stop or not.
        let mut with_error = items(&[Done, Running, Queued]);
        with_error[1] = (Failed, Some("boom".into()));
        for cancel in [false, true] {
            assert_eq!(
                settle(&with_error, cancel),
                Some((JobStatus::Failed, "boom".into()))
            );
        }
        assert_eq!(
            settle(&items(&[Failed]), false),
            Some((JobStatus::Failed, "a trial failed".into()))
        );
        // A stop request waits for what runs, then cancels.
        assert_eq!(settle(&items(&[Running, Cancelled]), true), None);
        assert_eq!(
            settle(&items(&[Done, Cancelled, Cancelled]), true),
            Some((JobStatus::Cancelled, "cancelled".into()))
        );
    }

    #[test]
    fn a_claim_is_the_next_attempt_and_only_a_release_gives_it_back() {
        let c = claim_of("j".into(), 2, 4, 0, "n1");
        assert_eq!(
            (c.item, c.trials, c.attempt, c.node.as_str()),
            (2, 4, 1, "n1")
        );
        assert!(!c.is_assembly());
        // Claimed again after a lease ran out: a new attempt, which fences off the old holder.
        assert_eq!(claim_of("j".into(), 4, 4, 1, "n2").attempt, 2);
        assert!(claim_of("j".into(), 4, 4, 1, "n2").is_assembly());
        assert_eq!(Transition::Finish.to(), WorkStatus::Done);
        for (end, to, counts) in [
            (TrialEnd::Cancelled, WorkStatus::Cancelled, true),
            (TrialEnd::Failed("x".into()), WorkStatus::Failed, true),
            (TrialEnd::Released, WorkStatus::Queued, false),
        ] {
            let t = Transition::of(&end);
            assert_eq!((t.to(), t.counts_attempt()), (to, counts), "{end:?}");
        }
    }

    #[test]
    fn an_expired_item_is_cancelled_failed_after_the_last_attempt_or_claimed_again() {
        assert_eq!(on_expiry(0, 2, 1, Some("a"), false), Expiry::Reclaim);
        assert_eq!(
            on_expiry(0, 2, i64::from(MAX_ATTEMPTS) - 1, None, false),
            Expiry::Reclaim
        );
        // A stop request wins over the attempts.
        assert_eq!(
            on_expiry(0, 2, i64::from(MAX_ATTEMPTS), None, true),
            Expiry::Cancel
        );
        let Expiry::Fail(why) = on_expiry(1, 2, i64::from(MAX_ATTEMPTS), Some("n3"), false) else {
            panic!("fails after {MAX_ATTEMPTS} attempts");
        };
        assert_eq!(
            why,
            "trial 1 lost its node 3 times (last: n3); its lease expired each time"
        );
        let Expiry::Fail(why) = on_expiry(2, 2, 3, None, false) else {
            panic!("the assembly fails too");
        };
        assert!(why.starts_with("the job's assembly lost its node"), "{why}");
    }

    #[test]
    fn the_curve_of_a_running_job_averages_the_trials_that_reached_each_epoch() {
        // Two trials, the second one epoch behind, and the assembly (no payoffs).
        let c = curve_of(&[vec![1.0, 3.0], vec![3.0], vec![]], None);
        assert_eq!(c.mean, vec![2.0, 3.0]);
        assert_eq!(curve_of(&[], None).mean, Vec::<f64>::new());
    }

    fn claim(item: usize, attempt: u32) -> Claim {
        Claim {
            job: "j".into(),
            item,
            trials: 2,
            attempt,
            node: "n1".into(),
        }
    }

    fn running(cancel_requested: bool) -> JobState {
        JobState {
            status: JobStatus::Running,
            cancel_requested,
        }
    }

    #[test]
    fn settling_a_job_writes_its_end_and_cancels_its_queued_items_or_nothing() {
        use WorkStatus::*;
        let mut failed = items(&[Done, Failed, Queued]);
        failed[1].1 = Some("boom".into());
        assert_eq!(
            settle_job("j", running(false), &failed, 7),
            vec![
                Write::EndJob {
                    job: "j".into(),
                    status: JobStatus::Failed,
                    error: "boom".into(),
                    at: 7
                },
                Write::CancelQueued { job: "j".into() },
            ]
        );
        assert_eq!(
            settle_job("j", running(true), &items(&[Done, Cancelled]), 8)[0],
            Write::EndJob {
                job: "j".into(),
                status: JobStatus::Cancelled,
                error: "cancelled".into(),
                at: 8
            }
        );
        // A job that goes on, or one already final, is left as it is.
        assert_eq!(
            settle_job("j", running(true), &items(&[Running]), 8),
            vec![]
        );
        let done = JobState {
            status: JobStatus::Succeeded,
            cancel_requested: false,
        };
        assert_eq!(settle_job("j", done, &failed, 8), vec![]);
    }

    #[test]
    fn a_cancel_writes_the_queued_items_first_then_the_job_and_refuses_a_final_one() {
        assert_eq!(
            cancel_job("j", JobStatus::Running).unwrap(),
            vec![
                Write::CancelQueued { job: "j".into() },
                Write::RequestCancel { job: "j".into() }
            ]
        );
        let e = cancel_job("j", JobStatus::Succeeded).unwrap_err();
        assert!(matches!(e, StorageError::Final(j, s) if j == "j" && s == "succeeded"));
    }

    fn expired(item: i64, attempt: i64, cancel_requested: bool) -> Expired {
        Expired {
            item: Claimable {
                job: format!("j{item}"),
                item,
                trials: 2,
                attempt,
            },
            owner: Some("n0".into()),
            cancel_requested,
        }
    }

    #[test]
    fn the_expiry_plan_ends_what_comes_before_the_first_item_to_claim_again() {
        let last = i64::from(MAX_ATTEMPTS);
        let rows = vec![
            expired(0, 1, true),
            expired(1, last, false),
            expired(2, 1, false),
            expired(3, 1, true),
        ];
        let (found, writes) = expiry_plan(rows);
        assert_eq!(found, Some(expired(2, 1, false).item));
        assert_eq!(
            writes,
            vec![
                Write::Expire {
                    job: "j0".into(),
                    item: 0,
                    to: WorkStatus::Cancelled,
                    error: None
                },
                Write::Expire {
                    job: "j1".into(),
                    item: 1,
                    to: WorkStatus::Failed,
                    error: Some(expired_reason(1, 2, Some("n0")))
                },
            ]
        );
        assert_eq!(expiry_plan(vec![expired(0, 1, true)]).0, None);
        assert_eq!(expiry_plan(vec![]), (None, vec![]));
    }

    #[test]
    fn a_claim_step_takes_the_item_as_the_next_attempt_and_starts_its_job() {
        assert_eq!(claim_step(None, "n1", 5, 30), (None, vec![]));
        let found = Claimable {
            job: "j".into(),
            item: 1,
            trials: 2,
            attempt: 1,
        };
        let (c, writes) = claim_step(Some(found), "n1", 5, 30);
        assert_eq!(c, Some(claim(1, 2)));
        assert_eq!(
            writes,
            vec![
                Write::Take {
                    claim: claim(1, 2),
                    until: 35
                },
                Write::StartJob {
                    job: "j".into(),
                    at: 5
                },
            ]
        );
    }

    #[test]
    fn a_holder_s_writes_are_fenced_by_its_claim() {
        let c = claim(0, 1);
        let (fenced, then) = finish_trial(&c, "{}");
        assert_eq!(
            fenced,
            Write::Fenced {
                claim: c.clone(),
                transition: Transition::Finish,
                arg: Some("{}".into())
            }
        );
        assert_eq!(then, vec![Write::ReadyAssembly { job: "j".into() }]);
        for (end, transition, arg) in [
            (TrialEnd::Cancelled, Transition::Cancel, None),
            (
                TrialEnd::Failed("x".into()),
                Transition::Fail,
                Some("x".into()),
            ),
            (TrialEnd::Released, Transition::Release, None),
        ] {
            let w = end_trial(&c, &end);
            let want = Write::Fenced {
                claim: c.clone(),
                transition,
                arg,
            };
            assert_eq!(w, want, "{end:?}");
            assert_eq!(w.job(), Some("j"));
        }
    }

    #[test]
    fn a_new_job_is_its_row_and_its_items_and_the_assembly_writes_after_its_fence() {
        let row = super::super::tests::job_row("j", 2, 3);
        let writes = new_job(&row).unwrap();
        assert!(
            matches!(&writes[0], Write::InsertJob { job, trials: 2, status: JobStatus::Queued, .. } if job == "j")
        );
        assert_eq!(
            writes[1],
            Write::InsertItems {
                job: "j".into(),
                trials: 2,
                created_ms: 1
            }
        );
        let curve = curve_of(&[], None);
        let plots = [("payoff.png", vec![1u8, 2])];
        let (fenced, then) = finish_job(&claim(2, 1), &row.info, &curve, &plots, &[]).unwrap();
        assert_eq!(
            fenced,
            Write::Fenced {
                claim: claim(2, 1),
                transition: Transition::Finish,
                arg: None
            }
        );
        assert_eq!(
            then[0],
            Write::InsertPlot {
                job: "j".into(),
                name: "payoff.png".into(),
                png: vec![1, 2]
            }
        );
        assert!(
            matches!(&then[1], Write::FinishJob { job, status: JobStatus::Queued, .. } if job == "j")
        );
        assert_eq!(then.len(), 2);
    }

    /// Every status literal in the engines' SQL is a value of the one mapping (of a work item
    /// or of a job), so a typo in a query cannot quietly match nothing.
    #[test]
    fn the_engines_sql_names_only_mapped_statuses() {
        let sources = [
            include_str!("sqlite.rs"),
            include_str!("pg.rs"),
            include_str!("sql.rs"),
        ];
        let mut seen = 0;
        // The engines' own tests write unknown values on purpose.
        for src in sources.map(|s| s.split("#[cfg(test)]").next().unwrap()) {
            for (k, _) in src.match_indices("status") {
                let rest = &src[k + "status".len()..];
                let rest = rest.trim_start();
                let values: Vec<&str> = if let Some(r) = rest
                    .strip_prefix("= '")
                    .or_else(|| rest.strip_prefix("<> '"))
                {
                    vec![&r[..r.find('\'').unwrap()]]
                } else if let Some(r) = rest.strip_prefix("IN (") {
                    r[..r.find(')').unwrap()]
                        .split(',')
                        .map(|v| v.trim().trim_matches('\''))
                        .collect()
                } else {
                    continue;
                };
                // A status formatted in from a `WorkStatus` is the mapping's by construction.
                for v in values.into_iter().filter(|v| !v.starts_with('{')) {
                    seen += 1;
                    assert!(
                        WorkStatus::from_column(v).is_ok() || job_status(v).is_ok(),
                        "a status in the SQL that no mapping knows: {v:?}"
                    );
                }
            }
        }
        assert!(seen > 10, "the check found the SQL's statuses: {seen}");
    }

    fn orphan(id: &str, released_by: Option<&str>, age_ms: i64) -> super::super::Orphan {
        super::super::Orphan {
            id: id.into(),
            node: "gone".into(),
            epoch: 3,
            tick: 120,
            handed: released_by.is_some(),
            released_by: released_by.map(str::to_owned),
            age_ms,
        }
    }

    /// Every node names the same adopter for an orphan, whatever order it lists the nodes in;
    /// orphans spread over the nodes; the node that released one never takes it back.
    #[test]
    fn every_node_agrees_who_adopts_and_orphans_spread() {
        let nodes = ["a", "b", "c"];
        let mut per = std::collections::HashMap::new();
        for k in 0..300 {
            let id = format!("s-{k:04x}");
            let one = adopter(&id, &nodes, None).unwrap();
            assert_eq!(adopter(&id, &["c", "a", "b"], None), Some(one));
            *per.entry(one).or_insert(0) += 1;
            let other = adopter(&id, &nodes, Some(one)).unwrap();
            assert_ne!(other, one, "not the node that released it");
        }
        // 300 orphans over 3 nodes: 100 each, within 5 standard deviations (sqrt(300 x 1/3 x
        // 2/3) = 8.2).
        for n in nodes {
            let k = per[n];
            assert!((59..=141).contains(&k), "{n} adopts {k} of 300");
        }
        assert_eq!(adopter("s-1", &["a"], Some("a")), None);
    }

    #[test]
    fn an_orphan_goes_to_its_adopter_at_once_and_to_anyone_once_it_waited() {
        let alive = ["a", "b", "c"];
        let fresh = orphan("s-77", Some("c"), 0);
        let chosen = adopter("s-77", &alive, Some("c")).unwrap();
        for n in alive {
            assert_eq!(adopts(&fresh, n, &alive), n == chosen, "{n}");
        }
        let waited = orphan("s-77", Some("c"), ADOPT_AFTER_MS + 1);
        assert!(adopts(&waited, "a", &alive) && adopts(&waited, "b", &alive));
        assert!(
            !adopts(&waited, "c", &alive),
            "never the node that let it go"
        );
        // A crashed node's sessions (released by no one) go to the survivors.
        let lost = orphan("s-9", None, 0);
        let takers: Vec<_> = ["a", "b"]
            .into_iter()
            .filter(|n| adopts(&lost, n, &["a", "b"]))
            .collect();
        assert_eq!(takers.len(), 1);
    }

    /// A hand-off's writes: the fenced checkpoint, its frames replacing the stored ones from
    /// the first, and its release; a later checkpoint appends and keeps holding.
    #[test]
    fn a_checkpoint_is_fenced_and_a_hand_off_releases() {
        let row = super::super::CheckpointRow {
            id: "s-1".into(),
            node: "a".into(),
            epoch: 2,
            tick: 50,
            handed: true,
            body: "{}".into(),
            first: 0,
            frames: vec![1, 2, 3, 4],
        };
        let (fenced, then) = checkpoint_plan(&row);
        assert!(matches!(
            fenced,
            Write::Checkpoint {
                epoch: 2,
                handed: true,
                ..
            }
        ));
        assert!(matches!(then[0], Write::ClearFrames { .. }));
        assert!(matches!(then[1], Write::Frames { first: 0, .. }));
        assert!(matches!(then[2], Write::Release { epoch: 2, .. }));
        let later = super::super::CheckpointRow {
            handed: false,
            first: 7,
            ..row
        };
        let (_, then) = checkpoint_plan(&later);
        assert_eq!(then.len(), 1);
        assert!(matches!(then[0], Write::Frames { first: 7, .. }));
    }
}
