//! Training jobs, run as work items in the store: one per trial and one for the job's assembly
//! (the optimal episode, plots and the policies, once every trial is done). Any node's (or
//! worker's) trial runner claims an item under a lease, renews it while it works (writing the
//! trial's progress at the same time, twice a second), and writes the result only while the
//! lease is still its own. A node that dies loses its leases; another claims the item again.
//! Trials run on blocking threads (never on the async workers), cancellable within a thousand
//! steps. A job's worst case (in player-steps) is bounded at the door.

pub mod bootstrap;
mod runner;
pub mod shipped;

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use proto::api::{CreateJob, JobCurve, JobInfo, JobProgress, JobStatus};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

use crate::game::Scenario;
use crate::ids::{new_id, now_ms};
use crate::storage::{JobRow, StorageError, Store};
use crate::train::SlotSetup;

/// Limits of the job system.
#[derive(Debug, Clone)]
pub struct JobConfig {
    /// Jobs waiting for their first trial to be claimed (in the whole cluster), at most.
    pub queue: usize,
    /// Of those, queued by one address, at most: a quarter of the queue by default, so that
    /// one client cannot keep every other out.
    pub queue_per_address: usize,
    /// Trials this node runs at once, each on its own blocking thread; 0: this node runs none.
    pub threads: usize,
    /// trials x epochs of one job, at most.
    pub max_epochs_total: usize,
    /// The worst case of one job in player-steps, at most: trials x epochs x 2 episodes x
    /// (time_limit / dt) x players. The paper's 10 x 500 job is 1.8e8.
    pub max_player_steps: u64,
    /// Steps per episode and players a job's scenario may have.
    pub budget: crate::budget::ScenarioBudget,
    /// Characters of a job's label, and overrides (each at most [`MAX_OVERRIDE_CHARS`]) of one
    /// job, at most.
    pub max_label_chars: usize,
    pub max_overrides: usize,
    /// How long `cancel` waits for a running job to stop before answering.
    pub cancel_wait: Duration,
    /// A claim's lease; renewed every third of it (and with the progress, twice a second).
    pub lease: Duration,
    /// How often an idle runner looks for work (a job submitted on this node wakes it at once).
    pub poll: Duration,
    /// A fault to inject, for tests; `None` in service.
    pub fault: Option<Fault>,
}

/// Called inside a running trial's thread after every epoch, with the job and the trial's
/// epochs done so far: a panic there is what a bug inside the training looks like to the job
/// system.
#[derive(Clone)]
pub struct Fault(pub Arc<FaultFn>);

pub type FaultFn = dyn Fn(&JobInfo, usize) + Send + Sync;

impl std::fmt::Debug for Fault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Fault(..)")
    }
}

impl Default for JobConfig {
    fn default() -> Self {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        // Leave a core to the live sessions' async workers.
        Self {
            queue: 16,
            queue_per_address: 4,
            threads: cores.saturating_sub(1).max(1),
            max_epochs_total: 200_000,
            max_player_steps: 1_000_000_000,
            budget: Default::default(),
            max_label_chars: 200,
            max_overrides: 64,
            cancel_wait: Duration::from_secs(5),
            lease: Duration::from_secs(15),
            poll: Duration::from_millis(500),
            fault: None,
        }
    }
}

/// Characters of one override (`path=value`), at most.
pub const MAX_OVERRIDE_CHARS: usize = 256;

/// Entries of a training plan's opponents (a turn each; repeat one to weight it).
pub const MAX_PLAN_OPPONENTS: usize = 64;

/// Why a job request was refused.
#[derive(Debug, thiserror::Error)]
pub enum JobError {
    #[error("{0}")]
    Invalid(String),
    #[error(transparent)]
    Scenario(#[from] crate::game::ResolveError),
    /// No place in the queue: it is full, or the address has its share waiting.
    #[error(transparent)]
    Queue(#[from] crate::storage::QueueOver),
    #[error("no job {0}")]
    NotFound(String),
    /// The controllers do not fit the scenario's slots.
    #[error(transparent)]
    Slots(#[from] crate::slots::SlotsError),
    #[error("job {0} is {1} and cannot be cancelled")]
    Final(String, String),
    #[error(transparent)]
    Storage(StorageError),
}

impl From<StorageError> for JobError {
    fn from(e: StorageError) -> Self {
        match e {
            StorageError::Final(id, status) => JobError::Final(id, status),
            e => JobError::Storage(e),
        }
    }
}

/// The job system of one node.
pub struct Jobs {
    store: Arc<dyn Store>,
    cfg: JobConfig,
    node: String,
    /// The cancel flags of the items this node is running, by job: a cancel here stops them at
    /// once, one elsewhere at their next renewal.
    local: Mutex<HashMap<String, Vec<Arc<AtomicBool>>>>,
    running: AtomicUsize,
    wake: tokio::sync::Notify,
}

impl Jobs {
    /// Starts this node's trial runner (unless `cfg.threads` is 0); it stops when `shutdown`
    /// fires, handing its items back to the queue.
    pub fn start(
        store: Arc<dyn Store>,
        cfg: JobConfig,
        node: String,
        shutdown: CancellationToken,
        tracker: &TaskTracker,
    ) -> Arc<Self> {
        let jobs = Arc::new(Self {
            store,
            cfg,
            node,
            local: Default::default(),
            running: AtomicUsize::new(0),
            wake: tokio::sync::Notify::new(),
        });
        if jobs.cfg.threads > 0 {
            tracker.spawn(jobs.clone().run_claims(shutdown.clone(), tracker.clone()));
        }
        jobs
    }

    /// Items this node runs now.
    pub fn running(&self) -> usize {
        self.running.load(Ordering::SeqCst)
    }

    pub fn node(&self) -> &str {
        &self.node
    }

    pub fn store(&self) -> &Arc<dyn Store> {
        &self.store
    }

    /// Resolves the scenario, applies the overrides, checks the controllers: every refusal here is
    /// the client's to fix.
    pub(crate) async fn prepare(&self, req: &CreateJob) -> Result<JobRow, JobError> {
        self.check_words(req)?;
        if req.trials == 0 || req.trials > 64 {
            return Err(JobError::Invalid(format!(
                "trials must be 1 to 64, got {}",
                req.trials
            )));
        }
        if req.epochs == 0 || req.trials * req.epochs > self.cfg.max_epochs_total {
            return Err(JobError::Invalid(format!(
                "epochs must be at least 1 and trials x epochs at most {}, got {} x {}",
                self.cfg.max_epochs_total, req.trials, req.epochs
            )));
        }
        let scenario = scenario_of(req)?;
        self.cfg
            .budget
            .check(&scenario)
            .map_err(crate::game::ResolveError::from)?;
        let worst = (req.trials as u128)
            * (req.epochs as u128)
            * 2
            * u128::from(scenario.max_steps())
            * scenario.players().len() as u128;
        if worst > u128::from(self.cfg.max_player_steps) {
            return Err(JobError::Invalid(format!(
                "the job may take up to {worst} player-steps (trials {} x epochs {} x 2 episodes x {} steps x {} players); this server allows at most {}",
                req.trials,
                req.epochs,
                scenario.max_steps(),
                scenario.players().len(),
                self.cfg.max_player_steps
            )));
        }
        // Every slot's controller checked against its own slot (role, rule base), now and again
        // when a trial runs (a policy it names may have been deleted meanwhile).
        self.setups(&scenario, req).await?;
        let info = JobInfo {
            id: new_id("j"),
            label: req.label.clone(),
            status: JobStatus::Queued,
            scenario: scenario.name().to_owned(),
            trials: req.trials,
            epochs: req.epochs,
            seed: req.seed,
            overrides: req.overrides.clone(),
            progress: JobProgress {
                epochs_done: 0,
                epochs_total: req.trials * req.epochs,
                mean_payoff: None,
            },
            error: None,
            created_ms: now_ms(),
            started_ms: None,
            finished_ms: None,
            summary: None,
            policies: vec![],
            trial_states: vec![],
            owner_token: None,
            by_server: false,
        };
        Ok(JobRow {
            info,
            request: req.clone(),
            scenario: scenario.spec().clone(),
            address: None,
        })
    }

    /// Each slot's setup: the request's `slots`, or `guards` and `invader` per role, every
    /// unnamed one learning from zeros.
    async fn setups(
        &self,
        scenario: &Scenario,
        req: &CreateJob,
    ) -> Result<Vec<SlotSetup>, JobError> {
        let controllers = crate::slots::per_slot(
            scenario,
            req.slots.as_deref(),
            req.guards.as_ref(),
            req.invader.as_ref(),
            |_| proto::api::Controller::Facl {
                policy: None,
                learn: None,
            },
        );
        Ok(crate::slots::setups(&*self.store, scenario, &controllers, false).await?)
    }

    /// Refuses a label or overrides past their bounds, naming the field.
    fn check_words(&self, req: &CreateJob) -> Result<(), JobError> {
        if let Some(label) = &req.label {
            crate::budget::check_text("label", label, self.cfg.max_label_chars)
                .map_err(JobError::Invalid)?;
        }
        if req.overrides.len() > self.cfg.max_overrides {
            return Err(JobError::Invalid(format!(
                "overrides: {} given; a job takes at most {}",
                req.overrides.len(),
                self.cfg.max_overrides
            )));
        }
        for (k, o) in req.overrides.iter().enumerate() {
            crate::budget::check_text(&format!("overrides[{k}]"), o, MAX_OVERRIDE_CHARS)
                .map_err(JobError::Invalid)?;
        }
        let t = req.plan.teacher;
        if !(0.0..=1.0).contains(&t) {
            return Err(JobError::Invalid(format!(
                "plan.teacher: a weight from 0 to 1, got {t}"
            )));
        }
        req.plan
            .starts_from
            .within("plan.starts_from: training", proto::Start::TRAINING)
            .map_err(JobError::Invalid)?;
        if req.plan.opponents.len() > MAX_PLAN_OPPONENTS {
            return Err(JobError::Invalid(format!(
                "plan.opponents: {} given; a plan takes at most {MAX_PLAN_OPPONENTS}",
                req.plan.opponents.len()
            )));
        }
        Ok(())
    }

    /// The policies a job will store, one per learning slot and trial, and their bytes at
    /// most ([`crate::budget::policy_bytes`] of each slot's rule base). They count against the
    /// hourly policy quota of the address that asks for the job.
    pub(crate) fn policies_stored(row: &JobRow) -> (usize, u64) {
        let scenario = Scenario::new(row.scenario.clone()).ok();
        let learns = |slot: usize, role: proto::Role| match row.request.slots.as_deref() {
            Some(slots) => slots.get(slot).is_some_and(|c| c.learns()),
            None => {
                let c = match role {
                    proto::Role::Guard => row.request.guards.as_ref(),
                    proto::Role::Invader => row.request.invader.as_ref(),
                };
                c.is_none_or(|c| c.learns())
            }
        };
        let (mut n, mut bytes) = (0usize, 0u64);
        for (slot, p) in row.scenario.players.iter().enumerate() {
            if learns(slot, p.role) {
                // A scenario stored with its job was valid when queued; were it not now, the
                // bound is the largest rule base there is.
                let rules = scenario
                    .as_ref()
                    .map_or(crate::game::MAX_RULES, |s| crate::facl::new_rules(s, slot));
                n += 1;
                bytes += crate::budget::policy_bytes(rules);
            }
        }
        let trials = row.info.trials;
        (n * trials, bytes.saturating_mul(trials as u64))
    }

    /// Validates, stores and queues a job that the server asks for itself (no owner: only the
    /// operator may cancel it).
    pub async fn submit(&self, req: &CreateJob) -> Result<JobInfo, JobError> {
        let mut row = self.prepare(req).await?;
        row.info.by_server = true;
        self.enqueue(row, None).await
    }

    /// Stores and queues a prepared job (its trials become claimable by every node), owned by
    /// the token whose hash is `owner`.
    pub(crate) async fn enqueue(
        &self,
        row: JobRow,
        owner: Option<&str>,
    ) -> Result<JobInfo, JobError> {
        let limits = crate::storage::QueueLimits {
            total: self.cfg.queue,
            per_address: self.cfg.queue_per_address,
        };
        self.store
            .put_job(&row, Some(limits))
            .await
            .map_err(|e| match e {
                crate::storage::StorageError::Queue(over) => JobError::Queue(over),
                e => e.into(),
            })?;
        if let Some(hash) = owner {
            // A crash between the two leaves a job without an owner: only the operator may
            // cancel it, never anyone else.
            self.store
                .set_owner(
                    crate::storage::Owned::Job,
                    std::slice::from_ref(&row.info.id),
                    hash,
                )
                .await?;
        }
        self.wake.notify_one();
        Ok(self
            .store
            .job(&row.info.id)
            .await?
            .map_or(row.info, |r| r.info))
    }

    /// Asks a job to stop: a queued one is cancelled at once, its running trials within
    /// [`crate::policies::CANCEL_CHECK_STEPS`] steps (on this node at once, on another at its
    /// next renewal).
    pub async fn cancel(&self, id: &str) -> Result<JobInfo, JobError> {
        let info = self
            .store
            .cancel_job(id)
            .await?
            .ok_or_else(|| JobError::NotFound(id.to_owned()))?;
        if let Some(flags) = self.local.lock().unwrap_or_else(|e| e.into_inner()).get(id) {
            flags.iter().for_each(|f| f.store(true, Ordering::SeqCst));
        }
        Ok(info)
    }

    /// Waits (up to the configured `cancel_wait`) until job `id` is in a final state, and
    /// returns what it is then: a cancel answers what actually happened.
    pub async fn settled(&self, id: &str) -> Result<Option<JobInfo>, JobError> {
        let deadline = tokio::time::Instant::now() + self.cfg.cancel_wait;
        loop {
            let info = self.get(id).await?;
            match &info {
                Some(j) if !j.status.is_final() && tokio::time::Instant::now() < deadline => {
                    tokio::time::sleep(Duration::from_millis(25)).await;
                }
                _ => return Ok(info),
            }
        }
    }

    /// Waits until job `id` is final (polling the store, as any node's watchers do); `None` if
    /// `shutdown` fires first or the job is gone.
    pub async fn final_state(&self, id: &str, shutdown: &CancellationToken) -> Option<JobInfo> {
        loop {
            match self.get(id).await {
                Ok(Some(j)) if j.status.is_final() => return Some(j),
                Ok(None) => return None,
                Ok(Some(_)) | Err(_) => {}
            }
            tokio::select! {
                _ = shutdown.cancelled() => return None,
                _ = tokio::time::sleep(Duration::from_millis(200)) => {}
            }
        }
    }

    pub async fn get(&self, id: &str) -> Result<Option<JobInfo>, JobError> {
        Ok(self.store.job(id).await?.map(|r| r.info))
    }

    pub async fn curve(&self, id: &str) -> Result<Option<JobCurve>, JobError> {
        Ok(self.store.job_curve(id).await?)
    }

    /// Every job, newest first, with its live progress.
    pub async fn list(&self) -> Result<Vec<JobInfo>, JobError> {
        Ok(self.store.jobs().await?)
    }
}

/// The scenario a job request names, with its overrides applied.
fn scenario_of(req: &CreateJob) -> Result<Scenario, JobError> {
    Ok(Scenario::resolve(&req.scenario, &req.overrides)?)
}
