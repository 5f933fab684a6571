//! The default guards a new player meets: on a first start (or after a failed attempt) a small
//! training job learns them; the trial's guard pair that holds best against the Apollonius and
//! the straight invader (its robustness) becomes `GET /api/policies/default`, with its figures.

use std::sync::Arc;

use proto::api::{
    Controller, CreateJob, DefaultGuards, GuardsPanel, JobStatus, PolicyInfo, ScenarioRef,
};
use tokio_util::sync::CancellationToken;

use super::Jobs;
use crate::game::Scenario;
use crate::policies::Controller as Core;
use crate::storage::Store;
use crate::train::eval::{PanelInvader, PanelStarts, panel};

/// The label of the job that trains the default guards.
pub const BOOTSTRAP_LABEL: &str = "default guards";

/// The bootstrap job: the paper's two-guard game and a fixed seed, with the training setting
/// that gave the most robust guards (docs/reproduction.md, "Guards that hold"): guards that
/// observe their distance to the territory too, over 2000 epochs with the learning rates
/// decayed four times more slowly, against the learning invader as in the paper. About 15 s of
/// one core here.
pub fn bootstrap_request() -> CreateJob {
    CreateJob {
        scenario: ScenarioRef::Name("paper-two-guards".into()),
        trials: 4,
        epochs: 2000,
        seed: 2017,
        overrides: vec![
            "facl.alpha_decay=0.99975".into(),
            "facl.beta_decay=0.9985".into(),
            "facl.sigma_decay=0.9985".into(),
            "facl.guard_inputs=distance".into(),
        ],
        guards: None,
        invader: None,
        slots: None,
        label: Some(BOOTSTRAP_LABEL.into()),
        plan: proto::TrainPlan::default(),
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

/// Starts every candidate pair of the default guards is measured from (seeded: every node, and
/// every run, picks the same pair).
pub const PANEL_STARTS: usize = 100;
pub const PANEL_SEED: u64 = 1;

/// Makes the most robust guard pair of the finished job the default guards: each trial's pair
/// plays the panel of fixed invaders (Apollonius, straight) from the test start and from
/// [`PANEL_STARTS`] seeded starts of the training regions; the pair whose smaller ratio to
/// optimal over the seeded starts is largest wins (ties: the higher training payoff). Its panel
/// is recorded with it.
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
    let scenario = Scenario::new(row.scenario.clone())?;
    let policies: Vec<_> = s
        .policies()
        .await?
        .into_iter()
        .filter(|p| p.job.as_deref() == Some(job_id) && p.role == proto::Role::Guard)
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
        pair.sort_by_key(|p| p.slot);
        let measured = measure(s, &scenario, &pair).await?;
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
        anyhow::bail!("the default guards' job stored no guard policies");
    };
    let d = DefaultGuards {
        scenario: row.info.scenario,
        policies: pair.into_iter().map(|p| p.id).collect(),
        job: Some(job_id.to_owned()),
        panel: Some(measured),
    };
    s.set_default_guards(&d).await?;
    tracing::info!(policies = ?d.policies, robustness = ?d.panel.as_ref().and_then(|p| p.robustness), "default guards ready");
    Ok(())
}

/// A guard pair against Apollonius and straight invaders (on the blocking pool: a few hundred
/// episodes).
async fn measure(
    s: &dyn Store,
    scenario: &Scenario,
    pair: &[PolicyInfo],
) -> anyhow::Result<GuardsPanel> {
    let mut ids = pair.iter();
    let choice: Vec<Controller> = scenario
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
        .collect();
    let guards: Vec<Core> = crate::slots::setups(s, scenario, &choice, false)
        .await?
        .iter()
        .enumerate()
        .map(|(slot, x)| x.controller(scenario, slot))
        .collect();
    let scenario = scenario.clone();
    let report = tokio::task::spawn_blocking(move || {
        let n = scenario.players().len();
        let invaders = [
            PanelInvader {
                name: "apollonius".into(),
                controllers: vec![Core::Apollonius; n],
            },
            PanelInvader {
                name: "straight".into(),
                controllers: vec![Core::Straight; n],
            },
        ];
        let starts = PanelStarts {
            from: proto::StartsFrom::Regions,
            n: PANEL_STARTS,
            seed: PANEL_SEED,
        };
        panel(&scenario, &guards, &invaders, starts)
    })
    .await?;
    let row = |name: &str| report.rows.iter().find(|r| r.invader == name);
    let (opt, straight) = (row("apollonius"), row("straight"));
    Ok(GuardsPanel {
        starts: PANEL_STARTS,
        seed: PANEL_SEED,
        test_vs_optimal: opt.and_then(|r| r.test_ratio),
        vs_optimal: opt.and_then(|r| r.starts.as_ref().and_then(|s| s.ratio)),
        test_vs_straight: straight.and_then(|r| r.test_ratio),
        vs_straight: straight.and_then(|r| r.starts.as_ref().and_then(|s| s.ratio)),
        robustness: report.robustness,
    })
}

/// The smaller of a pair's two ratios to optimal over the seeded starts (the test start left
/// out); what the default pair is chosen by.
pub fn starts_robustness(p: &GuardsPanel) -> f64 {
    match (p.vs_optimal, p.vs_straight) {
        (Some(a), Some(b)) => a.min(b),
        (Some(a), None) | (None, Some(a)) => a,
        (None, None) => f64::MIN,
    }
}
