//! `GET /api/policies/panel`: a stored guard pair against a panel of invaders (Apollonius,
//! straight, and stored learned invaders), the numbers `territory panel` prints.
//!
//! The cost is bounded at the door: at most [`MAX_STARTS`] starts and [`MAX_INVADERS`] learned
//! invaders (so at most `(MAX_STARTS + 1) * (MAX_INVADERS + 3)` episodes, about two seconds of
//! both cores), and at most [`MAX_RUNNING`] panels at once on a node (429 `queue_full`
//! otherwise, with Retry-After). The episodes run on tokio's blocking pool, never on the async
//! workers.

use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use proto::api::Controller;
use proto::{ErrorCode, PanelReport, Role, Start};
use serde::Deserialize;
use tokio::sync::Semaphore;

use super::AppState;
use super::error::{ApiError, ApiQuery as Query};
use crate::game::{Scenario, builtin};
use crate::policies::Controller as Core;
use crate::slots;
use crate::train::eval::{PanelInvader, PanelStarts, panel};

/// Starts a panel may ask for.
pub const MAX_STARTS: usize = 100;
/// Learned invaders a panel may name.
pub const MAX_INVADERS: usize = 10;
/// Panels computed at once on one node.
const MAX_RUNNING: usize = 2;

static RUNNING: Semaphore = Semaphore::const_new(MAX_RUNNING);

#[derive(Debug, Deserialize, utoipa::IntoParams)]
pub struct PanelQuery {
    /// The guard policies, comma-separated, one per guard slot in slot order (a pair for
    /// `paper-two-guards`); their scenario is the panel's.
    guards: String,
    /// Stored invader policies added to the panel, comma-separated (at most 10); each plays
    /// every invader slot. Apollonius and straight are always in it.
    invaders: Option<String>,
    /// Seeded starts besides the test start (default 100, at most 100; 0 for the test start only).
    starts: Option<String>,
    /// Seed of the starts (default 1).
    seed: Option<String>,
    /// `regions` (default) or `arena`.
    from: Option<String>,
}

fn ids(list: &str) -> Vec<String> {
    list.split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(str::to_owned)
        .collect()
}

fn parse<T: std::str::FromStr>(field: &str, v: Option<&str>, default: T) -> Result<T, ApiError> {
    v.map_or(Ok(default), |s| {
        s.parse()
            .map_err(|_| ApiError::bad_query(format!("{field}: {s:?} is not valid")))
    })
}

/// The panel's starts, checked against the limits.
fn starts(q: &PanelQuery) -> Result<PanelStarts, ApiError> {
    let n = parse("starts", q.starts.as_deref(), 100usize)?;
    if n > MAX_STARTS {
        return Err(ApiError::bad_query(format!(
            "starts: at most {MAX_STARTS} starts per panel, got {n}"
        )));
    }
    let from = q.from.as_deref().map_or(Ok(Start::Regions), |s| {
        Start::parse_within(s, "a panel", Start::EVALUATION)
            .map_err(|e| ApiError::bad_query(format!("from: {e}")))
    })?;
    Ok(PanelStarts {
        from,
        n,
        seed: parse("seed", q.seed.as_deref(), 1u64)?,
    })
}

/// A stored guard pair against Apollonius, straight and the named learned invaders, from the
/// test start and N seeded starts; `robustness` is the smallest ratio to optimal.
#[utoipa::path(get, path = "/api/policies/panel", tag = "policies", params(PanelQuery),
    responses((status = 200, body = PanelReport),
              (status = 400, body = proto::api::ErrorBody, description = "`bad_query`: a value that does not parse, or over a limit (starts at most 100, invaders at most 10); `policy_mismatch`: a policy of the wrong role or scenario"),
              (status = 404, body = proto::api::ErrorBody, description = "an unknown policy id"),
              (status = 429, body = proto::api::ErrorBody, description = "`queue_full`: two panels are running, with Retry-After")))]
pub async fn policy_panel(
    State(s): State<AppState>,
    Query(q): Query<PanelQuery>,
) -> Result<Json<PanelReport>, ApiError> {
    let starts = starts(&q)?;
    let guard_ids = ids(&q.guards);
    let invader_ids = ids(q.invaders.as_deref().unwrap_or(""));
    if invader_ids.len() > MAX_INVADERS {
        return Err(ApiError::bad_query(format!(
            "invaders: at most {MAX_INVADERS} learned invaders per panel, got {}",
            invader_ids.len()
        )));
    }
    let first = guard_ids
        .first()
        .ok_or_else(|| ApiError::bad_query("guards: name one policy per guard slot"))?;
    let (info, _) = s
        .storage
        .policy(first)
        .await?
        .ok_or_else(|| ApiError::not_found(format!("no policy {first}")))?;
    let scenario = builtin(&info.scenario)
        .and_then(|spec| Scenario::new(spec).ok())
        .ok_or_else(|| {
            ApiError::policy_mismatch(format!(
                "guards: policy {first} was learned in {:?}, not a built-in scenario",
                info.scenario
            ))
        })?;
    let guards = guard_controllers(&s, &scenario, &guard_ids).await?;
    let mut invaders = vec![
        fixed_invader(&scenario, "apollonius", Core::Apollonius),
        fixed_invader(&scenario, "straight", Core::Straight),
    ];
    for id in &invader_ids {
        invaders.push(learned_invader(&s, &scenario, id).await?);
    }
    let _running = RUNNING.try_acquire().map_err(|_| {
        ApiError::new(
            StatusCode::TOO_MANY_REQUESTS,
            ErrorCode::QueueFull,
            format!("{MAX_RUNNING} panels are being computed; try again shortly"),
        )
        .retry_after(2)
    })?;
    let mut report =
        tokio::task::spawn_blocking(move || panel(&scenario, &guards, &invaders, starts)).await?;
    report.guards = guard_ids;
    Ok(Json(report))
}

/// One controller per slot: the guard policies in the guard slots (checked against them by the
/// one conversion), Apollonius in the invader slots (the panel replaces them).
async fn guard_controllers(
    s: &AppState,
    scenario: &Scenario,
    ids: &[String],
) -> Result<Vec<Core>, ApiError> {
    let guard_slots = scenario.guards();
    if ids.len() != guard_slots.len() {
        return Err(ApiError::new(
            StatusCode::BAD_REQUEST,
            ErrorCode::InvalidSlots,
            format!(
                "guards: {} has {} guard slots but {} policies were given",
                scenario.name(),
                guard_slots.len(),
                ids.len()
            ),
        ));
    }
    let mut next = ids.iter();
    let choice: Vec<Controller> = scenario
        .players()
        .iter()
        .map(|p| match p.role {
            Role::Guard => frozen(next.next().expect("one id per guard slot")),
            Role::Invader => Controller::Apollonius,
        })
        .collect();
    controllers(s, scenario, &choice).await
}

async fn learned_invader(
    s: &AppState,
    scenario: &Scenario,
    id: &str,
) -> Result<PanelInvader, ApiError> {
    let choice: Vec<Controller> = scenario
        .players()
        .iter()
        .map(|p| match p.role {
            Role::Guard => Controller::Apollonius,
            Role::Invader => frozen(id),
        })
        .collect();
    Ok(PanelInvader {
        name: id.to_owned(),
        controllers: controllers(s, scenario, &choice).await?,
    })
}

fn fixed_invader(scenario: &Scenario, name: &str, c: Core) -> PanelInvader {
    PanelInvader {
        name: name.to_owned(),
        controllers: vec![c; scenario.players().len()],
    }
}

fn frozen(id: &str) -> Controller {
    Controller::Facl {
        policy: Some(id.to_owned()),
        learn: Some(false),
    }
}

/// The policies read and each slot converted by `SlotSetup::from_proto` (wrong role or rule
/// base: 400; unknown id: 404).
async fn controllers(
    s: &AppState,
    scenario: &Scenario,
    choice: &[Controller],
) -> Result<Vec<Core>, ApiError> {
    let setups = slots::setups(&*s.storage, scenario, choice, false).await?;
    Ok(setups
        .iter()
        .enumerate()
        .map(|(slot, setup)| setup.controller(scenario, slot))
        .collect())
}
