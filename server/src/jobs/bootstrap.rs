//! The default guards a new player meets: on a first start (or after an interrupted attempt)
//! a small training job learns them; the best trial's guard pair becomes
//! `GET /api/policies/default`.

use std::sync::Arc;

use proto::api::{CreateJob, DefaultGuards, JobStatus, ScenarioRef};
use tokio_util::sync::CancellationToken;

use super::Jobs;
use crate::storage::Storage;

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
    }
}

/// Makes sure `GET /api/policies/default` has a learned guard pair: reuse a finished bootstrap
/// job, else (on a first start, or after one was interrupted) train one.
pub(crate) async fn ensure_default_guards(
    storage: Arc<Storage>,
    jobs: Arc<Jobs>,
    first_start: bool,
    shutdown: CancellationToken,
) {
    let s = storage.clone();
    let existing = blocking(move || {
        if s.default_guards()?.is_some_and(|d| !d.policies.is_empty()) {
            return Ok(None);
        }
        let done = s.jobs()?.into_iter().find(|j| {
            j.label.as_deref() == Some(BOOTSTRAP_LABEL) && j.status == JobStatus::Succeeded
        });
        Ok(Some(done.map(|j| j.id)))
    })
    .await;
    let job_id = match existing {
        Ok(None) => return,
        Ok(Some(Some(id))) => id,
        Ok(Some(None)) => {
            if !first_start {
                tracing::info!("no default guards yet: training them");
            }
            let j = jobs.clone();
            match blocking(move || Ok(j.submit(&bootstrap_request())?)).await {
                Ok(info) => info.id,
                Err(e) => {
                    return tracing::error!(error = %e, "could not queue the default guards' training");
                }
            }
        }
        Err(e) => {
            return tracing::error!(error = %e, "reading storage for the default guards failed");
        }
    };
    if !finished(&jobs, &job_id, &shutdown).await {
        return;
    }
    let s = storage.clone();
    if let Err(e) = blocking(move || adopt(&s, &job_id)).await {
        tracing::error!(error = %e, "no default guards");
    }
}

async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> anyhow::Result<T> + Send + 'static,
) -> anyhow::Result<T> {
    tokio::task::spawn_blocking(f).await?
}

/// Waits until job `id` is final; false if the server shuts down first.
async fn finished(jobs: &Jobs, id: &str, shutdown: &CancellationToken) -> bool {
    let Some(live) = jobs.live(id) else {
        return true;
    };
    let mut rx = live.changed.subscribe();
    while !live.snapshot().status.is_final() {
        tokio::select! {
            _ = shutdown.cancelled() => return false,
            r = rx.changed() => if r.is_err() { return false },
        }
    }
    true
}

/// Makes the guard pair of the finished job's best trial (the highest final test payoff) the
/// default guards. Blocking (storage).
fn adopt(s: &Storage, job_id: &str) -> anyhow::Result<()> {
    let Some(row) = s.job(job_id)? else {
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
        .policies()?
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
    s.set_default_guards(&d)?;
    tracing::info!(policies = ?d.policies, "default guards ready");
    Ok(())
}
