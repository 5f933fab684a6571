//! The default guards a new player meets: on a first start (or after a failed attempt) a small
//! training job learns them; the trial's guard pair that holds best against the Apollonius and
//! the straight invader (its robustness) becomes `GET /api/policies/default`, with its figures.

use std::sync::Arc;

use proto::api::{
    Controller, CreateJob, DefaultGuards, GuardLevel, GuardsPanel, JobStatus, PolicyInfo,
    PolicySource, ScenarioRef,
};
use tokio_util::sync::CancellationToken;

use super::Jobs;
use crate::game::Scenario;
use crate::policies::Controller as Core;
use crate::storage::Store;
use crate::train::ladder::pair_panel;
pub use crate::train::ladder::{PANEL_SEED, PANEL_STARTS, starts_robustness};

/// The label of the job that trains the default guards.
pub const BOOTSTRAP_LABEL: &str = "default guards";

/// The name of the one level of a ladder this server trained itself.
pub const TRAINED_LEVEL: &str = "trained";

/// Whether `job` is a training of the default guards this server may follow: labelled so and
/// run by the server itself (its own bootstrap, or the operator's). Anyone may label a job so;
/// only the server's count.
fn is_bootstrap(job: &proto::api::JobInfo) -> bool {
    job.by_server && job.label.as_deref() == Some(BOOTSTRAP_LABEL)
}

/// Whether `p` may be one of the default guards learned by `job_id`: a guard that job learned
/// and stored itself. An upload naming the job in its `origin` is a claim, never a candidate.
fn is_candidate(p: &PolicyInfo, job_id: &str) -> bool {
    p.source == proto::api::PolicySource::Job
        && !p.claimed
        && p.job.as_deref() == Some(job_id)
        && p.role == proto::Role::Guard
}

/// The bootstrap job: the ladder's `hard` level (`train::ladder`), the setting that held best
/// from anywhere within a first start's minute (docs/reproduction.md, "Guards that hold from
/// any start"): every player observes and steers in the territory's frame, trains from starts
/// across the arena with the Apollonius heading as a teacher (weight 0.5 decayed to zero over
/// the run), over 4 x 2000 epochs with the learning rates decayed four times more slowly, seed
/// 2017. About 32 s of one core here.
pub fn bootstrap_request() -> CreateJob {
    let r = crate::train::ladder::ladder_specs()
        .into_iter()
        .find(|s| s.name == BOOTSTRAP_LEVEL)
        .expect("the ladder has the level the bootstrap trains")
        .recipe;
    CreateJob {
        scenario: ScenarioRef::Name(crate::train::ladder::LADDER_SCENARIO.into()),
        trials: r.trials,
        epochs: r.epochs,
        seed: r.seed,
        overrides: r.overrides,
        guards: None,
        invader: None,
        slots: None,
        label: Some(BOOTSTRAP_LABEL.into()),
        plan: r.plan,
    }
}

/// The level of the ladder the bootstrap trains.
const BOOTSTRAP_LEVEL: &str = "hard";

/// How often the keeper checks that the default guards are there (and their policies exist).
pub const KEEP_EVERY: std::time::Duration = std::time::Duration::from_secs(30);

/// How soon the keeper tries again after an error (the store failing, say).
pub const RETRY_AFTER: std::time::Duration = std::time::Duration::from_secs(2);

/// Keeps `GET /api/policies/default` a learned guard pair for as long as the node runs: on a
/// first start, and whenever the pair is gone (its job failed or was cancelled by the operator,
/// or one of its policies was deleted), it reuses a finished bootstrap job's best complete pair,
/// else trains one. It checks every [`KEEP_EVERY`], and at once when `wake` fires. In a cluster
/// every node runs this, but the store lets exactly one of them queue each training
/// (`Cluster::once`, keyed by the attempt it follows); every node then adopts the same pair.
///
/// With a `shipped` ladder it trains nothing: it installs the ladder instead (at once, and
/// again whenever the default guards are gone).
pub(crate) async fn keep_default_guards(
    store: Arc<dyn Store>,
    jobs: Arc<Jobs>,
    first_start: bool,
    shipped: Option<&'static super::shipped::Shipped>,
    wake: Arc<tokio::sync::Notify>,
    shutdown: CancellationToken,
) {
    let mut quiet = first_start;
    loop {
        let kept = match shipped {
            Some(ladder) => super::shipped::install(&*store, ladder).await.map(|_| ()),
            None => ensure(&*store, &jobs, quiet, &shutdown).await,
        };
        let next = match kept {
            Ok(()) => KEEP_EVERY,
            Err(e) => {
                tracing::error!(error = %e, "no default guards yet; trying again");
                RETRY_AFTER
            }
        };
        quiet = false;
        tokio::select! {
            _ = shutdown.cancelled() => return,
            _ = wake.notified() => {}
            _ = tokio::time::sleep(next) => {}
        }
    }
}

/// Whether the default guards are set and every one of their policies is stored.
async fn present(store: &dyn Store) -> anyhow::Result<bool> {
    let Some(d) = store.default_guards().await? else {
        return Ok(false);
    };
    if d.policies.is_empty() {
        return Ok(false);
    }
    for id in &d.policies {
        if store.policy(id).await?.is_none() {
            return Ok(false);
        }
    }
    Ok(true)
}

/// Until the default guards are there: follows the newest bootstrap job (queues one when
/// there is none, or when the newest failed, was cancelled or interrupted, or has no complete
/// guard pair left) and adopts its best pair once it succeeds.
async fn ensure(
    store: &dyn Store,
    jobs: &Jobs,
    first_start: bool,
    shutdown: &CancellationToken,
) -> anyhow::Result<()> {
    let mut spent: Option<String> = None;
    while !present(store).await? {
        if shutdown.is_cancelled() {
            return Ok(());
        }
        // Bootstrap jobs, newest first.
        let newest = store.jobs().await?.into_iter().find(is_bootstrap);
        let usable = newest.as_ref().filter(|j| {
            Some(&j.id) != spent.as_ref()
                && !matches!(
                    j.status,
                    JobStatus::Failed | JobStatus::Cancelled | JobStatus::Interrupted
                )
        });
        let job_id = match usable {
            Some(j) => j.id.clone(),
            None => {
                let after = newest.as_ref().map(|j| j.id.as_str());
                if after.is_some() {
                    // Not in a tight loop when trainings keep failing.
                    tokio::time::sleep(std::time::Duration::from_secs(1)).await;
                }
                queue(store, jobs, after, first_start).await?
            }
        };
        let Some(done) = jobs.final_state(&job_id, shutdown).await else {
            return Ok(());
        };
        if done.status != JobStatus::Succeeded {
            tracing::warn!(job = job_id, status = done.status.as_str(), error = ?done.error, "the default guards' training did not succeed: training again");
            continue;
        }
        if !adopt(store, &job_id).await? {
            spent = Some(job_id);
        }
    }
    Ok(())
}

/// Queues a bootstrap job after the try `after` (none: the first), unless another node of the
/// cluster already did.
async fn queue(
    store: &dyn Store,
    jobs: &Jobs,
    after: Option<&str>,
    first_start: bool,
) -> anyhow::Result<String> {
    let key = format!("default-guards-after:{}", after.unwrap_or("none"));
    if !store.once(&key, jobs.node()).await? {
        // Another node queued it: wait for it to appear, then follow it.
        for _ in 0..30 {
            tokio::time::sleep(std::time::Duration::from_secs(1)).await;
            if let Some(j) = store
                .jobs()
                .await?
                .into_iter()
                .find(is_bootstrap)
                .filter(|j| Some(j.id.as_str()) != after)
            {
                return Ok(j.id);
            }
        }
        anyhow::bail!("another node took the default guards' training but queued no job");
    }
    if !first_start {
        tracing::info!("no default guards: training them");
    }
    Ok(jobs.submit(&bootstrap_request()).await?.id)
}

/// Makes the most robust complete guard pair of the finished job the default guards: each
/// trial's pair plays the panel of fixed invaders (Apollonius, straight) from the test start and
/// from [`PANEL_STARTS`] seeded starts of the training regions; the pair whose smaller ratio to
/// optimal over the seeded starts is largest wins (ties: the higher training payoff). Its panel
/// is recorded with it. False when no trial has a complete pair left (its policies were
/// deleted).
async fn adopt(s: &dyn Store, job_id: &str) -> anyhow::Result<bool> {
    let Some(row) = s.job(job_id).await? else {
        return Ok(false);
    };
    if row.info.status != JobStatus::Succeeded || !row.info.by_server {
        return Ok(false);
    }
    let scenario = Scenario::new(row.scenario.clone())?;
    let policies: Vec<_> = s
        .policies()
        .await?
        .into_iter()
        .filter(|p| is_candidate(p, job_id))
        .collect();
    let mut trials: Vec<usize> = policies.iter().filter_map(|p| p.trial).collect();
    trials.sort_unstable();
    trials.dedup();
    let mut best: Option<(f64, f64, Vec<PolicyInfo>, GuardsPanel)> = None;
    for t in trials {
        let mut pair: Vec<PolicyInfo> = policies
            .iter()
            .filter(|p| p.trial == Some(t))
            .cloned()
            .collect();
        if pair.len() != scenario.guards().len() {
            continue;
        }
        pair.sort_by_key(|p| p.slot);
        let Some(measured) = measure(s, &scenario, &pair).await? else {
            continue;
        };
        // Chosen on the seeded starts: the test start is one start, and from it every pair of
        // a small job may let the optimal invader in (a tie at 0 that would say nothing).
        let key = (
            starts_robustness(&measured),
            pair.first().and_then(|p| p.payoff).unwrap_or(f64::MIN),
        );
        if best
            .as_ref()
            .is_none_or(|(r, p, _, _)| (key.0, key.1) > (*r, *p))
        {
            best = Some((key.0, key.1, pair, measured));
        }
    }
    let Some((_, _, pair, measured)) = best else {
        tracing::warn!(
            job = job_id,
            "the default guards' job has no complete guard pair left"
        );
        return Ok(false);
    };
    // The panel took a while: with a policy deleted meanwhile, choose again among what is
    // left (were one deleted right after this check, the keeper's loop finds the pair
    // incomplete and adopts again).
    for p in &pair {
        if s.policy(&p.id).await?.is_none() {
            return Box::pin(adopt(s, job_id)).await;
        }
    }
    let d = trained_defaults(&row, pair, measured);
    s.set_default_guards(&d).await?;
    tracing::info!(policies = ?d.policies, robustness = ?d.panel.as_ref().and_then(|p| p.robustness), "default guards ready");
    Ok(true)
}

/// The default guards a job's `pair` makes: that pair, and a ladder of that one level.
fn trained_defaults(
    row: &crate::storage::JobRow,
    pair: Vec<PolicyInfo>,
    measured: GuardsPanel,
) -> DefaultGuards {
    let policies: Vec<String> = pair.into_iter().map(|p| p.id).collect();
    let level = GuardLevel {
        name: TRAINED_LEVEL.into(),
        title: format!(
            "trained by this server: {} x {} epochs, seed {}",
            row.request.trials, row.request.epochs, row.request.seed
        ),
        strongest: true,
        policies: policies.clone(),
        source: PolicySource::Job,
        panel: Some(measured.clone()),
    };
    DefaultGuards {
        scenario: row.info.scenario.clone(),
        policies,
        job: Some(row.info.id.clone()),
        panel: Some(measured),
        levels: vec![level],
    }
}

/// A guard pair against Apollonius and straight invaders (on the blocking pool: a few hundred
/// episodes).
async fn measure(
    s: &dyn Store,
    scenario: &Scenario,
    pair: &[PolicyInfo],
) -> anyhow::Result<Option<GuardsPanel>> {
    let choice = pair_controllers(scenario, pair);
    let setups = match crate::slots::setups(s, scenario, &choice, false).await {
        Ok(x) => x,
        // Deleted since the pairs were listed: not a candidate any more.
        Err(crate::slots::SlotsError::UnknownPolicy { .. }) => return Ok(None),
        Err(e) => return Err(e.into()),
    };
    let guards: Vec<Core> = setups
        .iter()
        .enumerate()
        .map(|(slot, x)| x.controller(scenario, slot))
        .collect();
    let scenario = scenario.clone();
    Ok(Some(
        tokio::task::spawn_blocking(move || {
            pair_panel(&scenario, &guards, PANEL_STARTS, PANEL_SEED)
        })
        .await?,
    ))
}

/// The pair's policies in the guard slots, in slot order (Apollonius where the pair has too
/// few), frozen; Apollonius in every other slot.
fn pair_controllers(scenario: &Scenario, pair: &[PolicyInfo]) -> Vec<Controller> {
    let mut ids = pair.iter();
    scenario
        .players()
        .iter()
        .map(|p| match (p.role, p.role == proto::Role::Guard) {
            (_, true) => ids
                .next()
                .map_or(Controller::Apollonius, |info| Controller::Facl {
                    policy: Some(info.id.clone()),
                    learn: Some(false),
                }),
            _ => Controller::Apollonius,
        })
        .collect()
}
