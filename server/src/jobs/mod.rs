//! Training jobs: a bounded queue, run one at a time on a blocking thread with their own rayon
//! pool (never on the async workers), observable while they run, cancellable within a thousand
//! steps, stored when they end. A job's worst case (in player-steps) is bounded at the door.

pub mod bootstrap;

use std::collections::HashMap;
use std::panic::AssertUnwindSafe;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, RwLock};

use proto::PlayerPolicy;
use proto::api::{CreateJob, JobCurve, JobInfo, JobProgress, JobStatus, PolicyInfo, ScenarioRef};
use tokio::sync::{mpsc, watch};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

use crate::game::{Scenario, builtin};
use crate::ids::{new_id, now_ms};
use crate::plots::{CurvePlot, TrajectoryPlot, payoff_curve, trajectories};
use crate::storage::{JobRow, Storage};
use crate::train::{Progress, SlotSetup, TrainConfig, mean_stderr, summarize};

/// Limits of the job system.
#[derive(Debug, Clone)]
pub struct JobConfig {
    /// Jobs waiting to run, at most.
    pub queue: usize,
    /// Threads a running job's trials use.
    pub threads: usize,
    /// trials x epochs of one job, at most.
    pub max_epochs_total: usize,
    /// The worst case of one job in player-steps, at most: trials x epochs x 2 episodes x
    /// (time_limit / dt) x players. The paper's 10 x 500 job is 1.8e8.
    pub max_player_steps: u64,
    /// Steps per episode and players a job's scenario may have.
    pub budget: crate::budget::ScenarioBudget,
    /// How long `cancel` waits for a running job to stop before answering.
    pub cancel_wait: std::time::Duration,
    /// A fault to inject, for tests; `None` in service.
    pub fault: Option<Fault>,
}

/// Called inside a running job's training threads after every epoch, with the job and the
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
            threads: cores.saturating_sub(1).max(1),
            max_epochs_total: 200_000,
            max_player_steps: 1_000_000_000,
            budget: Default::default(),
            cancel_wait: std::time::Duration::from_secs(5),
            fault: None,
        }
    }
}

/// Why a job request was refused.
#[derive(Debug, thiserror::Error)]
pub enum JobError {
    #[error("{0}")]
    Invalid(String),
    #[error("the scenario is not valid: {0}")]
    Scenario(#[from] crate::game::InvalidScenario),
    #[error("the job queue is full ({0} jobs waiting); try again when one has finished")]
    QueueFull(usize),
    #[error("no job {0}")]
    NotFound(String),
    /// A built-in scenario name that does not exist.
    #[error("no built-in scenario {0:?}; GET /api/scenarios lists them")]
    UnknownScenario(String),
    /// The controllers do not fit the scenario's slots.
    #[error(transparent)]
    Slots(#[from] crate::slots::SlotsError),
    #[error("job {0} is {1} and cannot be cancelled")]
    Final(String, &'static str),
    #[error(transparent)]
    Storage(#[from] crate::storage::StorageError),
}

/// A job's live state, shared between its runner and the API.
pub struct LiveJob {
    pub info: Mutex<JobInfo>,
    /// Each trial's test payoff per epoch so far.
    payoffs: Mutex<Vec<Vec<f64>>>,
    optimal: Mutex<Option<f64>>,
    cancel: AtomicBool,
    /// Bumped on every change, for streaming.
    pub changed: watch::Sender<u64>,
}

impl LiveJob {
    pub fn snapshot(&self) -> JobInfo {
        self.info.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }

    /// The curve so far: epoch k averages the trials that have finished it.
    pub fn curve(&self) -> JobCurve {
        let payoffs = self.payoffs.lock().unwrap_or_else(|e| e.into_inner());
        curve_of(
            &payoffs,
            *self.optimal.lock().unwrap_or_else(|e| e.into_inner()),
        )
    }

    fn bump(&self) {
        self.changed.send_modify(|v| *v += 1);
    }
}

fn curve_of(payoffs: &[Vec<f64>], optimal: Option<f64>) -> JobCurve {
    // Trials may run one after another (one job thread): averaging the trials that reached each
    // epoch lets the curve grow from the first trial on; once the job ends every point averages
    // every trial.
    let done = payoffs.iter().map(Vec::len).max().unwrap_or(0);
    let (mut mean, mut stderr) = (Vec::with_capacity(done), Vec::with_capacity(done));
    for e in 0..done {
        let xs: Vec<f64> = payoffs.iter().filter_map(|t| t.get(e).copied()).collect();
        let (m, s) = mean_stderr(&xs);
        mean.push(m);
        stderr.push(s);
    }
    JobCurve {
        mean,
        stderr,
        optimal,
    }
}

/// The job system.
pub struct Jobs {
    storage: Arc<Storage>,
    cfg: JobConfig,
    live: RwLock<HashMap<String, Arc<LiveJob>>>,
    queue: mpsc::Sender<String>,
    queued: std::sync::atomic::AtomicUsize,
    running: std::sync::atomic::AtomicUsize,
}

/// A validated job: the row to store and the training configuration.
struct Prepared {
    row: JobRow,
}

impl Jobs {
    /// Starts the runner; it stops when `shutdown` fires, marking a running job interrupted.
    pub fn start(
        storage: Arc<Storage>,
        cfg: JobConfig,
        shutdown: CancellationToken,
        tracker: &TaskTracker,
    ) -> Arc<Self> {
        let (tx, rx) = mpsc::channel(cfg.queue.max(1));
        let jobs = Arc::new(Self {
            storage,
            cfg,
            live: RwLock::new(HashMap::new()),
            queue: tx,
            queued: Default::default(),
            running: Default::default(),
        });
        tracker.spawn(jobs.clone().runner(rx, shutdown));
        jobs
    }

    pub fn queued(&self) -> usize {
        self.queued.load(Ordering::SeqCst)
    }

    pub fn running(&self) -> usize {
        self.running.load(Ordering::SeqCst)
    }

    pub fn live(&self, id: &str) -> Option<Arc<LiveJob>> {
        self.live
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .get(id)
            .cloned()
    }

    /// Resolves the scenario, applies the overrides, checks the controllers: every refusal here is
    /// the client's to fix.
    fn prepare(&self, req: &CreateJob) -> Result<Prepared, JobError> {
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
        let spec = match &req.scenario {
            ScenarioRef::Name(n) => {
                builtin(n).ok_or_else(|| JobError::UnknownScenario(n.clone()))?
            }
            ScenarioRef::Spec(s) => (**s).clone(),
        };
        let overrides = req
            .overrides
            .iter()
            .map(|o| proto::overrides::parse_override(o))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| JobError::Invalid(e.to_string()))?;
        let spec = proto::overrides::apply_overrides(&spec, &overrides)
            .map_err(|e| JobError::Invalid(e.to_string()))?;
        let scenario = Scenario::new(spec)?;
        self.cfg.budget.check(&scenario)?;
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
        // when the job runs (a policy it names may have been deleted meanwhile).
        self.setups(&scenario, req)?;
        let now = now_ms();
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
            created_ms: now,
            started_ms: None,
            finished_ms: None,
            summary: None,
            policies: vec![],
        };
        Ok(Prepared {
            row: JobRow {
                info,
                request: req.clone(),
                scenario: scenario.spec().clone(),
            },
        })
    }

    /// Each slot's setup: the request's `slots`, or `guards` and `invader` per role, every
    /// unnamed one learning from zeros.
    fn setups(&self, scenario: &Scenario, req: &CreateJob) -> Result<Vec<SlotSetup>, JobError> {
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
        Ok(crate::slots::setups(
            &self.storage,
            scenario,
            &controllers,
            false,
        )?)
    }

    /// Validates, stores and queues a job. Blocking (storage): call from `spawn_blocking`.
    pub fn submit(&self, req: &CreateJob) -> Result<JobInfo, JobError> {
        let p = self.prepare(req)?;
        let id = p.row.info.id.clone();
        let live = Arc::new(LiveJob {
            info: Mutex::new(p.row.info.clone()),
            payoffs: Mutex::new(vec![Vec::new(); req.trials]),
            optimal: Mutex::new(None),
            cancel: AtomicBool::new(false),
            changed: watch::channel(0).0,
        });
        // Reserve the queue place first so a full queue stores nothing.
        let permit = self
            .queue
            .try_reserve()
            .map_err(|_| JobError::QueueFull(self.cfg.queue))?;
        self.storage.put_job(&p.row)?;
        self.live
            .write()
            .unwrap_or_else(|e| e.into_inner())
            .insert(id.clone(), live);
        self.queued.fetch_add(1, Ordering::SeqCst);
        permit.send(id);
        Ok(p.row.info)
    }

    /// Asks a job to stop: a queued one is cancelled at once, a running one within
    /// [`crate::policies::CANCEL_CHECK_STEPS`] steps of each of its trials.
    pub fn cancel(&self, id: &str) -> Result<JobInfo, JobError> {
        if let Some(live) = self.live(id) {
            let mut info = live.info.lock().unwrap_or_else(|e| e.into_inner());
            if info.status.is_final() {
                return Err(JobError::Final(id.to_owned(), info.status.as_str()));
            }
            live.cancel.store(true, Ordering::SeqCst);
            if info.status == JobStatus::Queued {
                info.status = JobStatus::Cancelled;
                info.error = Some("cancelled before it started".into());
                info.finished_ms = Some(now_ms());
                self.storage.update_job(&info)?;
            }
            let snapshot = info.clone();
            drop(info);
            live.bump();
            return Ok(snapshot);
        }
        match self.storage.job(id)? {
            Some(row) => Err(JobError::Final(id.to_owned(), row.info.status.as_str())),
            None => Err(JobError::NotFound(id.to_owned())),
        }
    }

    /// Waits (up to the configured `cancel_wait`) until job `id` is in a final state, and
    /// returns what it is then: a cancel answers what actually happened.
    pub async fn settled(&self, id: &str) -> Option<JobInfo> {
        let live = self.live(id)?;
        let mut rx = live.changed.subscribe();
        let _ = tokio::time::timeout(self.cfg.cancel_wait, async {
            while !live.snapshot().status.is_final() {
                if rx.changed().await.is_err() {
                    return;
                }
            }
        })
        .await;
        Some(live.snapshot())
    }

    /// A job by id: live state if it is known in memory, else the stored row.
    pub fn get(&self, id: &str) -> Result<Option<JobInfo>, JobError> {
        if let Some(l) = self.live(id) {
            return Ok(Some(l.snapshot()));
        }
        Ok(self.storage.job(id)?.map(|r| r.info))
    }

    pub fn curve(&self, id: &str) -> Result<Option<JobCurve>, JobError> {
        if let Some(l) = self.live(id) {
            return Ok(Some(l.curve()));
        }
        Ok(self.storage.job_curve(id)?)
    }

    /// Every job, newest first, live ones with their current progress.
    pub fn list(&self) -> Result<Vec<JobInfo>, JobError> {
        let mut jobs = self.storage.jobs()?;
        for j in &mut jobs {
            if let Some(l) = self.live(&j.id) {
                *j = l.snapshot();
            }
        }
        Ok(jobs)
    }

    async fn runner(self: Arc<Self>, mut rx: mpsc::Receiver<String>, shutdown: CancellationToken) {
        loop {
            let id = tokio::select! {
                _ = shutdown.cancelled() => break,
                id = rx.recv() => match id { Some(id) => id, None => break },
            };
            self.queued.fetch_sub(1, Ordering::SeqCst);
            let Some(live) = self.live(&id) else { continue };
            if live.snapshot().status != JobStatus::Queued {
                continue;
            }
            self.running.fetch_add(1, Ordering::SeqCst);
            let me = self.clone();
            let l = live.clone();
            let stop = shutdown.clone();
            // Watch the shutdown: it cancels the job, which then records itself interrupted.
            let watcher = tokio::spawn({
                let l = live.clone();
                async move {
                    stop.cancelled().await;
                    l.cancel.store(true, Ordering::SeqCst);
                }
            });
            let s = shutdown.clone();
            let result = tokio::task::spawn_blocking(move || me.run_job(&id, &l, &s)).await;
            watcher.abort();
            self.running.fetch_sub(1, Ordering::SeqCst);
            if let Err(e) = result {
                tracing::error!(error = %e, "a job runner thread failed");
            }
        }
        // Whatever is still queued stays in storage as queued and is marked interrupted at the
        // next start.
    }

    /// Runs one job to its end on this (blocking) thread.
    fn run_job(&self, id: &str, live: &LiveJob, shutdown: &CancellationToken) {
        let row = match self.storage.job(id) {
            Ok(Some(r)) => r,
            _ => return,
        };
        {
            let mut info = live.info.lock().unwrap_or_else(|e| e.into_inner());
            info.status = JobStatus::Running;
            info.started_ms = Some(now_ms());
            if let Err(e) = self.storage.update_job(&info) {
                tracing::error!(job = id, error = %e, "recording a job start failed");
            }
        }
        live.bump();
        tracing::info!(
            job = id,
            trials = row.info.trials,
            epochs = row.info.epochs,
            "job started"
        );
        let outcome = std::panic::catch_unwind(AssertUnwindSafe(|| self.train(&row, live)));
        let mut info = live.snapshot();
        info.finished_ms = Some(now_ms());
        let stored = match outcome {
            Ok(Ok(Some((policies, plots, curve, summary)))) => {
                info.status = JobStatus::Succeeded;
                info.policies = policies.iter().map(|(p, _)| p.id.clone()).collect();
                info.summary = Some(summary);
                let plot_refs: Vec<(&str, Vec<u8>)> = plots.into_iter().collect();
                self.storage
                    .finish_job(&info, &curve, &plot_refs, &policies)
            }
            Ok(Ok(None)) => {
                if shutdown.is_cancelled() {
                    info.status = JobStatus::Interrupted;
                    info.error = Some("the server stopped while the job ran".into());
                } else {
                    info.status = JobStatus::Cancelled;
                    info.error = Some("cancelled".into());
                }
                self.storage.update_job(&info)
            }
            Ok(Err(reason)) => {
                info.status = JobStatus::Failed;
                info.error = Some(reason);
                self.storage.update_job(&info)
            }
            Err(panic) => {
                let what = panic
                    .downcast_ref::<&str>()
                    .map(|s| (*s).to_owned())
                    .or_else(|| panic.downcast_ref::<String>().cloned())
                    .unwrap_or_else(|| "unknown panic".into());
                info.status = JobStatus::Failed;
                info.error = Some(format!("the training panicked: {what}"));
                self.storage.update_job(&info)
            }
        };
        if let Err(e) = stored {
            tracing::error!(job = id, error = %e, "storing a job's result failed");
            info.status = JobStatus::Failed;
            info.error = Some(format!("storing the result failed: {e}"));
        }
        tracing::info!(job = id, status = info.status.as_str(), "job ended");
        *live.info.lock().unwrap_or_else(|e| e.into_inner()) = info;
        live.bump();
    }

    /// The training itself; `Ok(None)` when cancelled.
    #[allow(clippy::type_complexity)]
    fn train(
        &self,
        row: &JobRow,
        live: &LiveJob,
    ) -> Result<
        Option<(
            Vec<(PolicyInfo, PlayerPolicy)>,
            Vec<(&'static str, Vec<u8>)>,
            JobCurve,
            proto::TrainSummary,
        )>,
        String,
    > {
        let scenario = Scenario::new(row.scenario.clone()).map_err(|e| e.to_string())?;
        let slots = self
            .setups(&scenario, &row.request)
            .map_err(|e| e.to_string())?;
        let cfg = TrainConfig {
            scenario: scenario.clone(),
            slots,
            trials: row.info.trials,
            epochs: row.info.epochs,
            seed: row.info.seed,
        };
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(self.cfg.threads)
            .build()
            .map_err(|e| e.to_string())?;
        let epochs_total = row.info.trials * row.info.epochs;
        let on_progress = |p: Progress| {
            let mut payoffs = live.payoffs.lock().unwrap_or_else(|e| e.into_inner());
            payoffs[p.trial].push(p.payoff);
            let done: usize = payoffs.iter().map(Vec::len).sum();
            let latest: Vec<f64> = payoffs.iter().filter_map(|t| t.last().copied()).collect();
            drop(payoffs);
            if let Some(Fault(fault)) = &self.cfg.fault {
                fault(&row.info, done);
            }
            let mut info = live.info.lock().unwrap_or_else(|e| e.into_inner());
            info.progress = JobProgress {
                epochs_done: done,
                epochs_total,
                mean_payoff: Some(latest.iter().sum::<f64>() / latest.len() as f64),
            };
            drop(info);
            live.bump();
        };
        let start = std::time::Instant::now();
        let result = match pool.install(|| crate::train::run(&cfg, &on_progress, &live.cancel)) {
            Ok(r) => r,
            Err(crate::train::Cancelled) => return Ok(None),
        };
        let wall = start.elapsed().as_secs_f64();
        *live.optimal.lock().unwrap_or_else(|e| e.into_inner()) = Some(result.optimal.payoff);
        let summary = summarize(&cfg, &result, 100, wall, self.cfg.threads);
        let curve = JobCurve {
            mean: result.mean_curve(),
            stderr: result.stderr_curve(),
            optimal: Some(result.optimal.payoff),
        };
        let finals = result.trial_finals(100);
        let now = now_ms();
        let mut policies = Vec::new();
        for t in &result.trials {
            for (slot, p) in &t.policies {
                let body = p.to_proto(*slot);
                policies.push((
                    PolicyInfo {
                        id: new_id("p"),
                        role: p.role(),
                        slot: *slot,
                        scenario: scenario.name().to_owned(),
                        job: Some(row.info.id.clone()),
                        trial: Some(t.trial),
                        payoff: Some(finals[t.trial]),
                        source: proto::api::PolicySource::Job,
                        parent: None,
                        rules: body.actor.len(),
                        created_ms: now,
                    },
                    body,
                ));
            }
        }
        let plots = render_plots(&scenario, &result, &curve)
            .map_err(|e| format!("plotting failed: {e}"))?;
        Ok(Some((policies, plots, curve, summary)))
    }
}

/// The payoff curve and the first trial's final trajectory as PNG bytes.
fn render_plots(
    scenario: &Scenario,
    result: &crate::train::TrainResult,
    curve: &JobCurve,
) -> Result<Vec<(&'static str, Vec<u8>)>, String> {
    let dir = tempfile_dir()?;
    let a = dir.join("payoff.png");
    let b = dir.join("trajectories.png");
    let title = format!(
        "{}: mean test payoff over {} trials",
        scenario.name(),
        result.trials.len()
    );
    payoff_curve(
        &a,
        &CurvePlot {
            title: &title,
            mean: &curve.mean,
            stderr: &curve.stderr,
            optimal: curve.optimal,
        },
    )
    .map_err(|e| e.to_string())?;
    let t0 = &result.trials[0];
    let title = format!(
        "{}: trial 0, final epoch (dashed: optimal)",
        scenario.name()
    );
    trajectories(
        &b,
        &TrajectoryPlot {
            title: &title,
            scenario: scenario.spec(),
            trajectory: &t0.final_trajectory,
            optimal: Some(&result.optimal_trajectory),
        },
    )
    .map_err(|e| e.to_string())?;
    let out = vec![
        ("payoff.png", std::fs::read(&a).map_err(|e| e.to_string())?),
        (
            "trajectories.png",
            std::fs::read(&b).map_err(|e| e.to_string())?,
        ),
    ];
    let _ = std::fs::remove_dir_all(&dir);
    Ok(out)
}

fn tempfile_dir() -> Result<std::path::PathBuf, String> {
    let dir = std::env::temp_dir().join(new_id("territory-plots"));
    std::fs::create_dir_all(&dir).map_err(|e| e.to_string())?;
    Ok(dir)
}
