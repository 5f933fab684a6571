//! A node's trial runner: claims work items from the store, runs each on a blocking thread while
//! an async loop renews its lease (with the trial's progress), and writes the result only while
//! the lease is still this node's.

use std::panic::AssertUnwindSafe;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use proto::api::{JobCurve, JobInfo, JobStatus, PolicyInfo};
use proto::{PlayerPolicy, TrialRecord};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

use super::{Fault, Jobs};
use crate::game::{Game, Scenario};
use crate::ids::{new_id, now_ms};
use crate::plots::{CurvePlot, TrajectoryPlot, payoff_curve_png, trajectories_png};
use crate::policies::{Trajectory, optimal_episode_cancellable};
use crate::storage::{Claim, JobRow, Renewal, TrialEnd};
use crate::train::{Progress, RunFacts, TrainConfig, TrainResult, summarize, test_starts};

/// How often a running item writes its progress (and renews its lease at the same time).
const PROGRESS_EVERY: Duration = Duration::from_millis(500);

/// What an item's work produced.
enum Output {
    /// A finished trial's record, as the store keeps it (`stored`).
    Trial(String),
    Assembled(Box<Assembly>),
}

struct Assembly {
    info: JobInfo,
    curve: JobCurve,
    plots: Vec<(&'static str, Vec<u8>)>,
    policies: Vec<(PolicyInfo, PlayerPolicy)>,
}

/// Why an item's work stopped short.
enum Short {
    Cancelled,
    Failed(String),
}

impl Jobs {
    /// Claims items while this node has a free thread, until `shutdown`.
    pub(super) async fn run_claims(
        self: Arc<Self>,
        shutdown: CancellationToken,
        tracker: TaskTracker,
    ) {
        let slots = Arc::new(tokio::sync::Semaphore::new(self.cfg.threads));
        loop {
            let permit = tokio::select! {
                _ = shutdown.cancelled() => return,
                p = slots.clone().acquire_owned() => match p { Ok(p) => p, Err(_) => return },
            };
            let t0 = std::time::Instant::now();
            let claimed = self.store.claim(&self.node, self.cfg.lease).await;
            metrics::histogram!("territory_store_seconds", "op" => "claim")
                .record(t0.elapsed().as_secs_f64());
            match claimed {
                Ok(Some(claim)) => {
                    metrics::counter!("territory_claims_total").increment(1);
                    if claim.attempt > 1 {
                        // Its previous holder's lease ran out (or it stopped and handed it back
                        // on a restart under the same name).
                        metrics::counter!("territory_lease_expiries_total").increment(1);
                    }
                    tracing::info!(
                        job = claim.job,
                        item = claim.item,
                        attempt = claim.attempt,
                        "claimed"
                    );
                    let me = self.clone();
                    let stop = shutdown.clone();
                    tracker.spawn(async move {
                        me.run_claim(claim, stop).await;
                        drop(permit);
                    });
                }
                Ok(None) => {
                    drop(permit);
                    tokio::select! {
                        _ = shutdown.cancelled() => return,
                        _ = tokio::time::sleep(self.cfg.poll) => {}
                        _ = self.wake.notified() => {}
                    }
                }
                Err(e) => {
                    drop(permit);
                    tracing::warn!(error = %e, "claiming work failed");
                    tokio::select! {
                        _ = shutdown.cancelled() => return,
                        _ = tokio::time::sleep(self.cfg.poll) => {}
                    }
                }
            }
        }
    }

    /// Runs one claimed item to its end, renewing its lease meanwhile.
    async fn run_claim(self: Arc<Self>, claim: Claim, shutdown: CancellationToken) {
        self.running.fetch_add(1, Ordering::SeqCst);
        let cancel = Arc::new(AtomicBool::new(false));
        self.local
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .entry(claim.job.clone())
            .or_default()
            .push(cancel.clone());
        let progress = Arc::new(Mutex::new((Vec::new(), false)));
        let outcome = match self.prepare_item(&claim).await {
            Ok(work) => {
                self.watch(&claim, work, &cancel, &progress, &shutdown)
                    .await
            }
            Err(reason) => (Err(Short::Failed(reason)), false, false),
        };
        self.record(&claim, outcome).await;
        let mut local = self.local.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(flags) = local.get_mut(&claim.job) {
            flags.retain(|f| !Arc::ptr_eq(f, &cancel));
            if flags.is_empty() {
                local.remove(&claim.job);
            }
        }
        drop(local);
        self.running.fetch_sub(1, Ordering::SeqCst);
        // A finished item may have made the job's assembly claimable: look at once.
        self.wake.notify_one();
    }

    /// Everything an item needs from the store, read before its blocking work starts.
    async fn prepare_item(&self, claim: &Claim) -> Result<Work, String> {
        let row = self
            .store
            .job(&claim.job)
            .await
            .map_err(|e| e.to_string())?
            .ok_or_else(|| format!("job {} is gone", claim.job))?;
        // The scenario as it was checked and stored at creation, overrides applied: a job runs
        // what was admitted, whatever the built-ins are now.
        let scenario = Scenario::new(row.scenario.clone())
            .map_err(|e| format!("the stored scenario is not valid: {e}"))?;
        if claim.is_assembly() {
            let results = self
                .store
                .trial_results(&claim.job)
                .await
                .map_err(|e| e.to_string())?;
            let records = results
                .iter()
                .map(|r| from_stored(r))
                .collect::<Result<Vec<_>, _>>()?;
            // The controllers' labels for the summary (a policy deleted since does not fail it).
            let labels = match self.setups(&scenario, &row.request).await {
                Ok(slots) => slots.iter().map(|s| s.label()).collect(),
                Err(_) => vec![],
            };
            return Ok(Work::Assemble {
                row: Box::new(row),
                scenario: Box::new(scenario),
                records,
                labels,
            });
        }
        let slots = self
            .setups(&scenario, &row.request)
            .await
            .map_err(|e| e.to_string())?;
        let cfg = TrainConfig {
            scenario,
            slots,
            trials: row.info.trials,
            epochs: row.info.epochs,
            seed: row.info.seed,
            plan: row.request.plan.clone(),
        };
        Ok(Work::Trial {
            cfg: Box::new(cfg),
            info: Box::new(row.info),
            trial: claim.item,
        })
    }

    /// Runs `work` on a blocking thread while renewing the lease; returns its outcome, whether
    /// the lease was lost, and whether the node is stopping.
    async fn watch(
        &self,
        claim: &Claim,
        work: Work,
        cancel: &Arc<AtomicBool>,
        progress: &Arc<Mutex<(Vec<f64>, bool)>>,
        shutdown: &CancellationToken,
    ) -> (Result<Output, Short>, bool, bool) {
        let (c, p, fault, threads) = (
            cancel.clone(),
            progress.clone(),
            self.cfg.fault.clone(),
            self.cfg.threads,
        );
        let mut task = tokio::task::spawn_blocking(move || {
            std::panic::catch_unwind(AssertUnwindSafe(|| {
                work.run(&c, &p, fault.as_ref(), threads)
            }))
        });
        let renew_every = (self.cfg.lease / 3).min(PROGRESS_EVERY);
        let mut tick = tokio::time::interval(renew_every);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let (mut lost, mut stopping) = (false, false);
        let result = loop {
            tokio::select! {
                r = &mut task => break r,
                _ = shutdown.cancelled(), if !stopping => {
                    stopping = true;
                    cancel.store(true, Ordering::SeqCst);
                }
                _ = tick.tick() => {
                    let payoffs = {
                        let mut g = progress.lock().unwrap_or_else(|e| e.into_inner());
                        std::mem::take(&mut g.1).then(|| g.0.clone())
                    };
                    let t0 = std::time::Instant::now();
                    let renewed = self.store.renew(claim, self.cfg.lease, payoffs.as_deref()).await;
                    metrics::histogram!("territory_store_seconds", "op" => "renew")
                        .record(t0.elapsed().as_secs_f64());
                    match renewed {
                        Ok(Renewal::Held { cancel: true }) => cancel.store(true, Ordering::SeqCst),
                        Ok(Renewal::Held { cancel: false }) => {
                            metrics::counter!("territory_lease_renewals_total").increment(1);
                        }
                        Ok(Renewal::Lost) => {
                            metrics::counter!("territory_leases_lost_total").increment(1);
                            tracing::warn!(job = claim.job, item = claim.item, "lease lost: another node holds the item now");
                            lost = true;
                            cancel.store(true, Ordering::SeqCst);
                        }
                        Err(e) => tracing::warn!(job = claim.job, error = %e, "renewing a lease failed"),
                    }
                }
            }
        };
        let outcome = match result {
            Ok(Ok(o)) => o,
            Ok(Err(panic)) => Err(Short::Failed(format!(
                "the training panicked: {}",
                panic_text(&*panic)
            ))),
            Err(e) => Err(Short::Failed(format!("the trial's thread failed: {e}"))),
        };
        (outcome, lost, stopping)
    }

    /// Writes an item's outcome, fenced by its claim.
    async fn record(
        &self,
        claim: &Claim,
        (outcome, lost, stopping): (Result<Output, Short>, bool, bool),
    ) {
        if lost {
            return;
        }
        let written = match outcome {
            Ok(Output::Trial(json)) => self.store.finish_trial(claim, &json).await,
            Ok(Output::Assembled(a)) => {
                let plots: Vec<(&str, Vec<u8>)> =
                    a.plots.iter().map(|(n, p)| (*n, p.clone())).collect();
                let done = self
                    .store
                    .finish_job(claim, &a.info, &a.curve, &plots, &a.policies)
                    .await;
                if let Ok(true) = done {
                    tracing::info!(
                        job = claim.job,
                        status = a.info.status.as_str(),
                        "job ended"
                    );
                }
                done
            }
            Err(Short::Cancelled) if stopping => {
                self.store.end_trial(claim, &TrialEnd::Released).await
            }
            Err(Short::Cancelled) => self.store.end_trial(claim, &TrialEnd::Cancelled).await,
            Err(Short::Failed(reason)) => {
                tracing::error!(job = claim.job, item = claim.item, reason, "a trial failed");
                self.store.end_trial(claim, &TrialEnd::Failed(reason)).await
            }
        };
        match written {
            Ok(true) => {}
            Ok(false) => tracing::warn!(
                job = claim.job,
                item = claim.item,
                "the lease was lost before the result was written: another node's attempt counts"
            ),
            Err(e) => {
                tracing::error!(job = claim.job, error = %e, "storing an item's outcome failed")
            }
        }
    }
}

fn panic_text(panic: &(dyn std::any::Any + Send)) -> String {
    panic
        .downcast_ref::<&str>()
        .map(|s| (*s).to_owned())
        .or_else(|| panic.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown panic".into())
}

/// An item's blocking work.
enum Work {
    Trial {
        cfg: Box<TrainConfig>,
        info: Box<JobInfo>,
        trial: usize,
    },
    Assemble {
        row: Box<JobRow>,
        scenario: Box<Scenario>,
        records: Vec<TrialRecord>,
        labels: Vec<proto::api::ControllerLabel>,
    },
}

impl Work {
    fn run(
        self,
        cancel: &AtomicBool,
        progress: &Mutex<(Vec<f64>, bool)>,
        fault: Option<&Fault>,
        threads: usize,
    ) -> Result<Output, Short> {
        match self {
            Work::Trial { cfg, info, trial } => {
                run_trial(&cfg, &info, trial, cancel, progress, fault).map(Output::Trial)
            }
            Work::Assemble {
                row,
                scenario,
                records,
                labels,
            } => assemble(&row, &scenario, records, labels, cancel, threads)
                .map(|a| Output::Assembled(Box::new(a))),
        }
    }
}

fn run_trial(
    cfg: &TrainConfig,
    info: &JobInfo,
    trial: usize,
    cancel: &AtomicBool,
    progress: &Mutex<(Vec<f64>, bool)>,
    fault: Option<&Fault>,
) -> Result<String, Short> {
    let on_progress = |p: Progress| {
        {
            let mut g = progress.lock().unwrap_or_else(|e| e.into_inner());
            g.0.push(p.payoff);
            g.1 = true;
        }
        if let Some(Fault(f)) = fault {
            f(info, p.epoch);
        }
    };
    let t =
        crate::train::run_trial(cfg, trial, &on_progress, cancel).map_err(|_| Short::Cancelled)?;
    // Trial 0's last test episode is the one the job's figure draws.
    stored(&t.into_record(trial == 0)).map_err(Short::Failed)
}

/// A trial's record as the store keeps it: the one place the runner writes a record.
fn stored(record: &TrialRecord) -> Result<String, String> {
    serde_json::to_string(record).map_err(|e| e.to_string())
}

/// A trial's record as the store gave it back: the one place the runner reads a record.
fn from_stored(json: &str) -> Result<TrialRecord, String> {
    serde_json::from_str(json).map_err(|e| format!("a stored trial result does not parse: {e}"))
}

/// The job's end: the optimal episode from the test starts, the summary, the curve, the
/// figures and the policies of every trial.
fn assemble(
    row: &JobRow,
    scenario: &Scenario,
    records: Vec<TrialRecord>,
    labels: Vec<proto::api::ControllerLabel>,
    cancel: &AtomicBool,
    threads: usize,
) -> Result<Assembly, Short> {
    if records.len() != row.info.trials {
        return Err(Short::Failed(format!(
            "{} of {} trials have results",
            records.len(),
            row.info.trials
        )));
    }
    let mut result = with_optimal(scenario, records, cancel)?;
    let now = now_ms();
    let wall = row
        .info
        .started_ms
        .map_or(0.0, |s| (now - s).max(0) as f64 / 1000.0);
    let run = RunFacts {
        scenario,
        controllers: labels,
        trials: row.info.trials,
        epochs: row.info.epochs,
        seed: row.info.seed,
    };
    let summary = summarize(run, &result, 100, wall, threads);
    let curve = JobCurve::new(
        result.mean_curve(),
        result.stderr_curve(),
        Some(result.optimal.payoff),
    );
    let plots = render_plots(scenario, &result, &curve)
        .map_err(|e| Short::Failed(format!("plotting failed: {e}")))?;
    let finals = result.trial_finals(100);
    let policies = job_policies(row, scenario, &mut result.trials, &finals, now);
    let mut info = row.info.clone();
    info.status = JobStatus::Succeeded;
    info.error = None;
    info.finished_ms = Some(now);
    info.progress.epochs_done = info.progress.epochs_total;
    info.progress.mean_payoff = Some(summary.final_mean_payoff);
    info.policies = policies.iter().map(|(p, _)| p.id.clone()).collect();
    info.summary = Some(summary);
    info.trial_states = vec![];
    Ok(Assembly {
        info,
        curve,
        plots,
        policies,
    })
}

/// The stored trials beside the episode every slot plays optimally from the test starts.
fn with_optimal(
    scenario: &Scenario,
    trials: Vec<TrialRecord>,
    cancel: &AtomicBool,
) -> Result<TrainResult<TrialRecord>, Short> {
    let game = Game::new(scenario.clone());
    let mut optimal_trajectory = Trajectory::new(&game);
    let optimal = optimal_episode_cancellable(
        &game,
        &test_starts(scenario),
        Some(&mut optimal_trajectory),
        cancel,
    )
    .map_err(|_| Short::Cancelled)?;
    Ok(TrainResult {
        trials,
        optimal,
        optimal_trajectory,
    })
}

/// Every trial's policies, taken out of its record, as the job's policies: each with the
/// trial's final payoff (`finals`, by trial).
fn job_policies(
    row: &JobRow,
    scenario: &Scenario,
    trials: &mut [TrialRecord],
    finals: &[f64],
    now: i64,
) -> Vec<(PolicyInfo, PlayerPolicy)> {
    let mut policies = Vec::new();
    for (t, record) in trials.iter_mut().enumerate() {
        for body in std::mem::take(&mut record.policies) {
            policies.push((
                PolicyInfo {
                    id: new_id("p"),
                    role: body.role,
                    slot: body.slot,
                    scenario: scenario.name().to_owned(),
                    job: Some(row.info.id.clone()),
                    trial: Some(t),
                    payoff: Some(finals[t]),
                    source: proto::api::PolicySource::Job,
                    parent: None,
                    claimed: false,
                    rules: body.actor.len(),
                    created_ms: now,
                    level: None,
                },
                body,
            ));
        }
    }
    policies
}

/// The payoff curve and the first trial's final trajectory as PNG bytes.
fn render_plots(
    scenario: &Scenario,
    result: &TrainResult<TrialRecord>,
    curve: &JobCurve,
) -> Result<Vec<(&'static str, Vec<u8>)>, String> {
    let title = format!(
        "{}: mean test payoff over {} trials",
        scenario.name(),
        result.trials.len()
    );
    let payoff = payoff_curve_png(&CurvePlot {
        title: &title,
        mean: &curve.mean,
        stderr: &curve.stderr,
        optimal: curve.optimal,
    })
    .map_err(|e| e.to_string())?;
    let title = format!(
        "{}: trial 0, final epoch (dashed: optimal)",
        scenario.name()
    );
    // A record of trial 0 without its episode draws no paths but the optimal ones.
    let trial0 = result.trials[0]
        .trajectory
        .as_ref()
        .map(Trajectory::from)
        .unwrap_or_default();
    let paths = trajectories_png(&TrajectoryPlot {
        title: &title,
        scenario: scenario.spec(),
        trajectory: &trial0,
        optimal: Some(&result.optimal_trajectory),
    })
    .map_err(|e| e.to_string())?;
    let out = vec![("payoff.png", payoff), ("trajectories.png", paths)];
    Ok(out)
}
