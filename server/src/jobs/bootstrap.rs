//! The default guards a new player meets: on a first start (or after an interrupted attempt)
//! a small training job learns them; the best trial's guard pair becomes
//! `GET /api/policies/default`.

use std::sync::Arc;

use proto::api::{CreateJob, DefaultGuards, JobStatus, ScenarioRef};
use tokio_util::sync::CancellationToken;

use super::Jobs;
use crate::storage::Store;

/// The label of the job that trains the default guards.
pub const BOOTSTRAP_LABEL: &str = "default guards";

/// The bootstrap job: the paper's two-guard game, a fixed seed, small enough to finish in a few
/// seconds on one core.
pub fn bootstrap_request() -> CreateJob {
    CreateJob {
        scenario: ScenarioRef::Name("paper-two-guards".into()),
        trials: 4,
        epochs: 400,
        seed: 2017,
        overrides: vec![],
        guards: None,
        invader: None,
        slots: None,
        label: Some(BOOTSTRAP_LABEL.into()),
        plan: Default::default(),
    }
}

/// Makes sure `GET /api/policies/default` has a learned guard pair: reuse a finished bootstrap
/// job, else (on a first start, or after one failed) train one. In a cluster every node runs
/// this, but the store lets exactly one of them queue the training (`Store::once`, keyed by the
/// attempt it follows); every node then waits for it and adopts the same pair.
pub(crate) async fn ensure_default_guards(
    store: Arc<dyn Store>,
    jobs: Arc<Jobs>,
    first_start: bool,
    shutdown: CancellationToken,
) {
    if let Err(e) = ensure(&*store, &jobs, first_start, &shutdown).await {
        tracing::error!(error = %e, "no default guards");
    }
}

async fn ensure(
    store: &dyn Store,
    jobs: &Jobs,
    first_start: bool,
    shutdown: &CancellationToken,
) -> anyhow::Result<()> {
    if store
        .default_guards()
        .await?
        .is_some_and(|d| !d.policies.is_empty())
    {
        return Ok(());
    }
    // Bootstrap jobs, newest first.
    let tries: Vec<_> = store
        .jobs()
        .await?
        .into_iter()
        .filter(|j| j.label.as_deref() == Some(BOOTSTRAP_LABEL))
        .collect();
    let job_id = match tries.iter().find(|j| {
        !matches!(
            j.status,
            JobStatus::Failed | JobStatus::Cancelled | JobStatus::Interrupted
        )
    }) {
        Some(j) => j.id.clone(),
        None => {
            let after = tries.first().map_or("none", |j| j.id.as_str());
            if !store
                .once(&format!("default-guards-after:{after}"), jobs.node())
                .await?
            {
                // Another node queued it: wait for it to appear.
                tokio::time::sleep(std::time::Duration::from_secs(1)).await;
                return Box::pin(ensure(store, jobs, first_start, shutdown)).await;
            }
            if !first_start {
                tracing::info!("no default guards yet: training them");
            }
            jobs.submit(&bootstrap_request()).await?.id
        }
    };
    let Some(_) = jobs.final_state(&job_id, shutdown).await else {
        return Ok(());
    };
    adopt(store, &job_id).await
}

/// Makes the guard pair of the finished job's best trial (the highest final test payoff) the
/// default guards.
async fn adopt(s: &dyn Store, job_id: &str) -> anyhow::Result<()> {
    let Some(row) = s.job(job_id).await? else {
        return Ok(());
    };
    if row.info.status != JobStatus::Succeeded {
        anyhow::bail!(
            "the default guards' training ended {}: {:?}",
            row.info.status.as_str(),
            row.info.error
        );
    }
    // The trial whose guards did best: the highest final test payoff.
    let policies: Vec<_> = s
        .policies()
        .await?
        .into_iter()
        .filter(|p| p.job.as_deref() == Some(job_id))
        .collect();
    let best = policies
        .iter()
        .filter(|p| p.role == proto::Role::Guard)
        .max_by(|a, b| {
            a.payoff
                .unwrap_or(f64::MIN)
                .total_cmp(&b.payoff.unwrap_or(f64::MIN))
        })
        .and_then(|p| p.trial);
    let mut guards: Vec<_> = policies
        .into_iter()
        .filter(|p| p.role == proto::Role::Guard && p.trial == best)
        .collect();
    guards.sort_by_key(|p| p.slot);
    let d = DefaultGuards {
        scenario: row.info.scenario,
        policies: guards.into_iter().map(|p| p.id).collect(),
        job: Some(job_id.to_owned()),
    };
    s.set_default_guards(&d).await?;
    tracing::info!(policies = ?d.policies, "default guards ready");
    Ok(())
}
