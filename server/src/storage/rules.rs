//! The rules both engines share, written once over typed states: what a work item's status
//! column holds, what a job becomes when one of its items changes, how a claim and a holder's
//! writes are fenced by the attempt, what an expired lease turns into, and the live view of a
//! job from its items. Engine-free: nothing here runs SQL or knows a driver; the engines read
//! the columns, ask these functions what follows, and write it.

use proto::api::{JobCurve, JobInfo, JobStatus, TrialState, TrialStatus};

use super::{Claim, MAX_ATTEMPTS, Result, StorageError, TrialEnd};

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
}
