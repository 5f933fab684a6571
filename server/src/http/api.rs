//! REST handlers. Each converts between `proto` bodies and the shell's services (the store is
//! async: SQLite's blocking calls run on tokio's blocking pool inside it).

use proto::ErrorCode;
use std::convert::Infallible;
use std::time::Duration;

use axum::Json;
use axum::extract::State;
use axum::http::{StatusCode, header};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use futures_util::stream::Stream;
use proto::api::{
    CreateJob, CreateSession, DefaultGuards, GameInfo, GameRecord, Health, JobCurve, JobInfo,
    PoliciesCreated, PolicyInfo, SavedPolicy, ScenarioRef, ScenarioSummary, SessionCreated,
    SessionInfo, SlotToken,
};
use proto::{PolicyFile, Role, ScenarioSpec};
use serde::Deserialize;

use super::AppState;
use super::error::{ApiError, ApiJson, ApiPath as Path, ApiQuery as Query, Bearer, ClientIp};
use crate::game::{BUILTIN, Scenario, builtin};
use crate::owner::Who;
use crate::sessions::NewSession;
use crate::storage::Owned;

/// Liveness, load, what is stored, and every budget this server enforces.
#[utoipa::path(get, path = "/health", responses((status = 200, body = Health), (status = 503, body = Health, description = "`draining`: the node is stopping"), (status = 500, body = proto::api::ErrorBody)))]
pub async fn health(State(s): State<AppState>) -> Result<(StatusCode, Json<Health>), ApiError> {
    let totals = s.storage.totals().await?;
    // The reading is the same one the writes are checked against.
    let (free, low) = match s.storage.check_space() {
        Ok(f) => (f, None),
        Err(e @ crate::storage::StorageError::LowSpace { free, .. }) => {
            (free, Some(format!("writes are refused: {e}")))
        }
        Err(e) => return Err(e.into()),
    };
    let failed = s
        .sessions
        .writer()
        .recent_failure(std::time::Instant::now(), Duration::from_secs(60))
        .map(|why| format!("a write failed within the last minute: {why}"));
    let draining = s.sessions.is_draining();
    let reason = if draining {
        Some("this node is stopping: new sessions go to another node".into())
    } else {
        low.or(failed)
    };
    let status = match (draining, reason.is_some()) {
        (true, _) => "draining",
        (false, true) => "degraded",
        (false, false) => "ok",
    };
    // A draining node answers 503, so that proxies and readiness probes send players elsewhere.
    let code = if draining {
        StatusCode::SERVICE_UNAVAILABLE
    } else {
        StatusCode::OK
    };
    Ok((
        code,
        Json(Health {
            status: status.into(),
            reason,
            version: env!("CARGO_PKG_VERSION").into(),
            sessions: s.sessions.len(),
            jobs_running: s.jobs.running(),
            jobs_queued: totals.queued_jobs as usize,
            trials_queued: totals.queued_trials as usize,
            stored: proto::api::StoredTotals {
                jobs: totals.jobs,
                policies: totals.policies,
                games: totals.games,
                policy_bytes: totals.policy_bytes,
            },
            free_bytes: free,
            limits: (*s.limits).clone(),
            store_waiting: s.sessions.writer().waiting(),
            store_refused: s.sessions.writer().refused(),
            session_memory_used_bytes: s.sessions.memory_used(),
            checkpoints: s.sessions.checkpoint_stats().totals(),
        }),
    ))
}

/// Drains this node (the operator's token): it takes no new session, and its games in progress
/// run until they end or the drain's time is up; then every session is handed over to another
/// node (or to this one once it is started again). The node keeps serving until it is stopped.
#[utoipa::path(post, path = "/api/admin/drain", tag = "nodes", security(("owner_token" = [])),
    responses((status = 202, body = proto::api::Draining), (status = 403, body = proto::api::ErrorBody, description = "`not_owner`: the operator's token only")))]
pub async fn drain(
    State(s): State<AppState>,
    bearer: Bearer,
) -> Result<(StatusCode, Json<proto::api::Draining>), ApiError> {
    authorize(&s, "this node", None, &bearer)?;
    let within = s.sessions.config().drain;
    let answer = proto::api::Draining {
        sessions: s.sessions.len(),
        drain_secs: within.as_secs(),
    };
    if !s.sessions.is_draining() {
        let sessions = s.sessions.clone();
        tokio::spawn(async move { sessions.drain(within).await });
    }
    Ok((StatusCode::ACCEPTED, Json(answer)))
}

/// Whether the bearer may destroy or change `what`, owned by `owner` (a token hash; `None`: the
/// server's own): its owner and the operator may; anyone else gets 403 `not_owner`.
fn authorize(
    s: &AppState,
    what: &str,
    owner: Option<&str>,
    bearer: &Bearer,
) -> Result<Who, ApiError> {
    Ok(crate::owner::authorize(
        what,
        owner,
        bearer.0.as_deref(),
        s.cfg.admin_token_hash.as_deref(),
    )?)
}

/// Whether the bearer is the operator (`--admin-token`): a job it submits is the server's own.
fn is_operator(s: &AppState, bearer: &Bearer) -> bool {
    let (Some(token), Some(op)) = (bearer.0.as_deref(), s.cfg.admin_token_hash.as_deref()) else {
        return false;
    };
    crate::ids::secrets_equal(&crate::owner::hash(token), op)
}

/// The built-in scenarios.
#[utoipa::path(get, path = "/api/scenarios", tag = "scenarios", responses((status = 200, body = Vec<ScenarioSummary>)))]
pub async fn list_scenarios() -> Json<Vec<ScenarioSummary>> {
    Json(
        BUILTIN
            .iter()
            .filter_map(|(name, description)| {
                let s = builtin(name)?;
                Some(ScenarioSummary {
                    name: (*name).to_owned(),
                    description: (*description).to_owned(),
                    guards: s.players.iter().filter(|p| p.role == Role::Guard).count(),
                    invaders: s.players.iter().filter(|p| p.role == Role::Invader).count(),
                })
            })
            .collect(),
    )
}

/// A built-in scenario, in the format sessions and jobs accept.
#[utoipa::path(get, path = "/api/scenarios/{name}", tag = "scenarios", params(("name" = String, Path)),
    responses((status = 200, body = ScenarioSpec), (status = 404, body = proto::api::ErrorBody)))]
pub async fn get_scenario(Path(name): Path<String>) -> Result<Json<ScenarioSpec>, ApiError> {
    Ok(Json(
        Scenario::resolve(&ScenarioRef::Name(name), &[])?
            .spec()
            .clone(),
    ))
}

/// Live sessions of every node: this node's as they are now, the others' as their owners last
/// published them (`lost` once an owner stopped renewing them). Each names its `node` and
/// carries the absolute `ws_url` to connect to.
#[utoipa::path(get, path = "/api/sessions", tag = "sessions", responses((status = 200, body = Vec<SessionInfo>)))]
pub async fn list_sessions(State(s): State<AppState>) -> Result<Json<Vec<SessionInfo>>, ApiError> {
    let mut all = s.sessions.list();
    let node = &s.sessions.node().name;
    for (row, lost) in s.storage.sessions().await? {
        if row.info.node != *node {
            all.push(crate::cluster::remote_view(row, lost));
        }
    }
    all.sort_by(|a, b| b.created_ms.cmp(&a.created_ms).then(a.id.cmp(&b.id)));
    Ok(Json(all))
}

/// Creates a live session; returns one token per human slot.
#[utoipa::path(post, path = "/api/sessions", tag = "sessions", request_body = CreateSession,
    responses((status = 201, body = SessionCreated), (status = 400, body = proto::api::ErrorBody), (status = 404, body = proto::api::ErrorBody),
              (status = 422, body = proto::api::ErrorBody), (status = 429, body = proto::api::ErrorBody, description = "`rate_limited` or `too_many_sessions_from_address`, with Retry-After"),
              (status = 503, body = proto::api::ErrorBody, description = "`too_many_sessions`, with Retry-After")))]
pub async fn create_session(
    State(s): State<AppState>,
    ClientIp(ip): ClientIp,
    ApiJson(req): ApiJson<CreateSession>,
) -> Result<(StatusCode, Json<SessionCreated>), ApiError> {
    let scenario = Scenario::resolve(&req.scenario, &[])?;
    req.start
        .within("start: a session", proto::Start::SESSION)
        .map_err(ApiError::bad_request)?;
    let slots = req.slots.clone().unwrap_or_else(|| {
        scenario
            .players()
            .iter()
            .map(|p| match p.role {
                Role::Guard => proto::api::Controller::Apollonius,
                Role::Invader => proto::api::Controller::Human,
            })
            .collect()
    });
    let (owner_token, owner) = crate::owner::new_token();
    let new = NewSession {
        scenario,
        slots,
        speed: req.speed.unwrap_or(1.0),
        countdown: req.countdown,
        start: req.start,
        start_seed: req.start_seed,
        owner,
        address: ip,
    };
    let (handle, tokens) = s.sessions.create(new).await?;
    // Published at once (the node's beat renews it every second): a GET that the front door
    // sends to another node right after this answer finds it.
    s.sessions.publish_here(std::slice::from_ref(&handle)).await;
    let ws_path = format!("/api/sessions/{}/ws", handle.id);
    Ok((
        StatusCode::CREATED,
        Json(SessionCreated {
            session: handle.info(),
            tokens: tokens
                .into_iter()
                .map(|(slot, token)| SlotToken { slot, token })
                .collect(),
            ws_path,
            ws_url: handle.ws_url.clone(),
            owner_token,
        }),
    ))
}

/// One live session, on whichever node owns it (`node`, `ws_url`; `lost` once its owner stopped
/// renewing it).
#[utoipa::path(get, path = "/api/sessions/{id}", tag = "sessions", params(("id" = String, Path)),
    responses((status = 200, body = SessionInfo), (status = 404, body = proto::api::ErrorBody)))]
pub async fn get_session(
    State(s): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<SessionInfo>, ApiError> {
    if let Some(h) = s.sessions.get(&id) {
        return Ok(Json(h.info()));
    }
    match s.storage.session(&id).await? {
        Some((row, lost)) if row.info.node != s.sessions.node().name || lost => {
            Ok(Json(crate::cluster::remote_view(row, lost)))
        }
        _ => Err(ApiError::not_found(format!("no live session {id}"))),
    }
}

/// The session `id` of this node; for one another node owns, 421 `wrong_node` naming it (410
/// once lost, 404 when unknown).
async fn local_session(
    s: &AppState,
    id: &str,
) -> Result<std::sync::Arc<crate::sessions::SessionHandle>, ApiError> {
    match s.sessions.get(id) {
        Some(h) => Ok(h),
        None => Err(super::ws::elsewhere(s, id).await),
    }
}

/// Ends a session and closes its sockets: its owner's (or the operator's) token only.
#[utoipa::path(delete, path = "/api/sessions/{id}", tag = "sessions", params(("id" = String, Path)),
    security(("owner_token" = [])),
    responses((status = 204), (status = 403, body = proto::api::ErrorBody, description = "`not_owner`"), (status = 404, body = proto::api::ErrorBody), (status = 410, body = proto::api::ErrorBody, description = "the session was lost with its node"), (status = 421, body = proto::api::ErrorBody, description = "`wrong_node`: another node owns it (`owner_url`)")))]
pub async fn delete_session(
    State(s): State<AppState>,
    bearer: Bearer,
    Path(id): Path<String>,
) -> Result<StatusCode, ApiError> {
    let h = local_session(&s, &id).await?;
    authorize(&s, &format!("session {id}"), Some(&h.owner), &bearer)?;
    s.sessions.remove(&id);
    Ok(StatusCode::NO_CONTENT)
}

/// Starts an ended game again from the test starts: the session's owner token, or a player's
/// current slot token, as `Authorization: Bearer`.
#[utoipa::path(post, path = "/api/sessions/{id}/rematch", tag = "sessions", params(("id" = String, Path)),
    security(("owner_token" = [])),
    responses((status = 200, body = SessionInfo), (status = 403, body = proto::api::ErrorBody, description = "`not_owner`"), (status = 404, body = proto::api::ErrorBody), (status = 409, body = proto::api::ErrorBody), (status = 410, body = proto::api::ErrorBody, description = "the session was lost with its node"), (status = 421, body = proto::api::ErrorBody, description = "`wrong_node`: another node owns it (`owner_url`)"),
              (status = 429, body = proto::api::ErrorBody, description = "`rematch_rate`, with Retry-After")))]
pub async fn rematch(
    State(s): State<AppState>,
    bearer: Bearer,
    Path(id): Path<String>,
) -> Result<Json<SessionInfo>, ApiError> {
    let h = local_session(&s, &id).await?;
    // A player may ask over REST what it may ask over its socket: its slot's current token
    // (the one its last welcome carried) is as good as the owner's.
    if !bearer.0.as_deref().is_some_and(|t| h.is_player_token(t)) {
        authorize(
            &s,
            &format!("a rematch of session {id} (a player's current slot token will also do)"),
            Some(&h.owner),
            &bearer,
        )?;
    }
    h.rematch().await?;
    Ok(Json(h.info()))
}

/// Stores the current policy of a `facl` slot (with what it learned while playing).
#[utoipa::path(post, path = "/api/sessions/{id}/slots/{slot}/policy", tag = "sessions", params(("id" = String, Path), ("slot" = usize, Path)),
    responses((status = 201, body = SavedPolicy), (status = 404, body = proto::api::ErrorBody), (status = 409, body = proto::api::ErrorBody),
              (status = 403, body = proto::api::ErrorBody, description = "`not_owner`"), (status = 410, body = proto::api::ErrorBody, description = "the session was lost with its node"), (status = 421, body = proto::api::ErrorBody, description = "`wrong_node`: another node owns it (`owner_url`)"),
              (status = 429, body = proto::api::ErrorBody, description = "`policy_quota`, with Retry-After"),
              (status = 507, body = proto::api::ErrorBody, description = "`insufficient_storage`, with Retry-After")),
    security(("owner_token" = [])))]
pub async fn save_slot_policy(
    State(s): State<AppState>,
    ClientIp(ip): ClientIp,
    bearer: Bearer,
    Path((id, slot)): Path<(String, usize)>,
) -> Result<(StatusCode, Json<SavedPolicy>), ApiError> {
    let h = local_session(&s, &id).await?;
    let policy = s
        .library
        .save_slot(ip, &h, slot, bearer.0.as_deref())
        .await?;
    Ok((StatusCode::CREATED, Json(SavedPolicy { policy })))
}

#[derive(Debug, Deserialize, utoipa::IntoParams)]
pub struct PageQuery {
    /// How many, newest first (default 50, at most 1000).
    #[param(value_type = Option<u32>, minimum = 1, maximum = 1000)]
    limit: Option<String>,
    /// The id of the last entry of the previous page: this page starts after it (the `next`
    /// link of the previous answer's `Link` header carries it).
    before: Option<String>,
}

impl PageQuery {
    fn limit(&self) -> Result<usize, ApiError> {
        page_limit(self.limit.as_deref())
    }
}

/// A listing's page size: 50 by default; 400 `bad_query` unless a whole number from 1 to 1000.
fn page_limit(limit: Option<&str>) -> Result<usize, ApiError> {
    match limit {
        None => Ok(50),
        Some(l) => match l.parse::<usize>() {
            Ok(n @ 1..=1000) => Ok(n),
            _ => Err(ApiError::new(
                StatusCode::BAD_REQUEST,
                ErrorCode::BadQuery,
                format!("limit must be a whole number from 1 to 1000, got {l:.40?}"),
            )),
        },
    }
}

/// A page of a listing with, when it is full, the `Link` to the next one (RFC 8288).
fn paged<T: serde::Serialize>(
    path: &str,
    limit: usize,
    items: Vec<T>,
    id: impl Fn(&T) -> &str,
) -> Response {
    let next = (items.len() == limit)
        .then(|| items.last().map(|l| id(l).to_owned()))
        .flatten();
    let mut r = Json(items).into_response();
    if let Some(last) = next
        && let Ok(v) = header::HeaderValue::from_str(&format!(
            "<{path}?limit={limit}&before={last}>; rel=\"next\""
        ))
    {
        r.headers_mut().insert(header::LINK, v);
    }
    r
}

/// Training jobs, newest first, a page at a time (`limit`, `before`; the `Link` header names
/// the next page).
#[utoipa::path(get, path = "/api/jobs", tag = "jobs", params(PageQuery),
    responses((status = 200, body = Vec<JobInfo>, headers(("link" = String, description = "`<...>; rel=\"next\"` when more follow"))),
              (status = 400, body = proto::api::ErrorBody, description = "`bad_query`")))]
pub async fn list_jobs(
    State(s): State<AppState>,
    Query(q): Query<PageQuery>,
) -> Result<Response, ApiError> {
    let limit = q.limit()?;
    if let Some(b) = &q.before
        && s.storage.job(b).await?.is_none()
    {
        return Err(ApiError::new(
            StatusCode::BAD_REQUEST,
            ErrorCode::BadQuery,
            format!("before: no job {b:.80?}"),
        ));
    }
    let jobs = s.storage.jobs_page(limit, q.before.as_deref()).await?;
    Ok(paged("/api/jobs", limit, jobs, |j| &j.id))
}

/// Queues a training job; the answer carries its owner token (`owner_token`, shown once). The
/// policies it will store count against the address's hourly policy quota.
#[utoipa::path(post, path = "/api/jobs", tag = "jobs", request_body = CreateJob,
    responses((status = 201, body = JobInfo), (status = 400, body = proto::api::ErrorBody), (status = 404, body = proto::api::ErrorBody, description = "an unknown scenario or policy"),
              (status = 422, body = proto::api::ErrorBody),
              (status = 429, body = proto::api::ErrorBody, description = "`queue_full`, `queue_share`, `policy_quota` or `rate_limited`, with Retry-After"),
              (status = 507, body = proto::api::ErrorBody, description = "`insufficient_storage`, with Retry-After")))]
pub async fn create_job(
    State(s): State<AppState>,
    ClientIp(ip): ClientIp,
    bearer: Bearer,
    ApiJson(req): ApiJson<CreateJob>,
) -> Result<(StatusCode, Json<JobInfo>), ApiError> {
    let mut row = s.jobs.prepare(&req).await?;
    row.info.by_server = is_operator(&s, &bearer);
    row.address = Some(ip.to_string());
    let (n, bytes) = crate::jobs::Jobs::policies_stored(&row);
    s.library.take_quota(ip, n, bytes)?;
    let (token, owner) = crate::owner::new_token();
    let mut info = s.jobs.enqueue(row, Some(&owner)).await?;
    info.owner_token = Some(token);
    Ok((StatusCode::CREATED, Json(info)))
}

/// One job, with its progress.
#[utoipa::path(get, path = "/api/jobs/{id}", tag = "jobs", params(("id" = String, Path)),
    responses((status = 200, body = JobInfo), (status = 404, body = proto::api::ErrorBody)))]
pub async fn get_job(
    State(s): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<JobInfo>, ApiError> {
    s.jobs
        .get(&id)
        .await?
        .map(Json)
        .ok_or_else(|| ApiError::not_found(format!("no job {id}")))
}

/// Cancels a queued or running job and answers what happened: a queued job is cancelled at once;
/// a running one stops within about a thousand game steps, and the answer comes once it has
/// stopped: `cancelled`, or `succeeded` when the job finished first (within 5 s; a job still
/// stopping then is answered as it is).
#[utoipa::path(post, path = "/api/jobs/{id}/cancel", tag = "jobs", params(("id" = String, Path)),
    security(("owner_token" = [])),
    responses((status = 200, body = JobInfo), (status = 403, body = proto::api::ErrorBody, description = "`not_owner`"), (status = 404, body = proto::api::ErrorBody), (status = 409, body = proto::api::ErrorBody)))]
pub async fn cancel_job(
    State(s): State<AppState>,
    bearer: Bearer,
    Path(id): Path<String>,
) -> Result<Json<JobInfo>, ApiError> {
    authorize_job(&s, &id, &bearer).await?;
    let info = s.jobs.cancel(&id).await?;
    if info.status.is_final() {
        return Ok(Json(info));
    }
    Ok(Json(s.jobs.settled(&id).await?.unwrap_or(info)))
}

/// 404 for an unknown job, else whether the bearer may cancel or restart it (and who it is).
async fn authorize_job(
    s: &AppState,
    id: &str,
    bearer: &Bearer,
) -> Result<(Who, Option<String>), ApiError> {
    if s.storage.job(id).await?.is_none() {
        return Err(ApiError::not_found(format!("no job {id}")));
    }
    let owner = s.storage.owner(Owned::Job, id).await?;
    let what = format!("job {id}");
    let who = authorize(s, &what, owner.as_deref(), bearer)?;
    Ok((who, owner))
}

/// Queues a new job with the same request as a finished, failed, cancelled or interrupted one,
/// owned by the same owner (the same token cancels it).
#[utoipa::path(post, path = "/api/jobs/{id}/restart", tag = "jobs", params(("id" = String, Path)),
    security(("owner_token" = [])),
    responses((status = 201, body = JobInfo), (status = 403, body = proto::api::ErrorBody, description = "`not_owner`"), (status = 404, body = proto::api::ErrorBody), (status = 409, body = proto::api::ErrorBody),
              (status = 429, body = proto::api::ErrorBody, description = "`queue_full`, `queue_share` or `policy_quota`, with Retry-After")))]
pub async fn restart_job(
    State(s): State<AppState>,
    ClientIp(ip): ClientIp,
    bearer: Bearer,
    Path(id): Path<String>,
) -> Result<(StatusCode, Json<JobInfo>), ApiError> {
    let (who, owner) = authorize_job(&s, &id, &bearer).await?;
    let row = s
        .storage
        .job(&id)
        .await?
        .ok_or_else(|| ApiError::not_found(format!("no job {id}")))?;
    if !row.info.status.is_final() {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            ErrorCode::JobRunning,
            format!("job {id} is {}", row.info.status.as_str()),
        ));
    }
    let mut next = s.jobs.prepare(&row.request).await?;
    next.info.by_server = who == Who::Operator;
    next.address = Some(ip.to_string());
    let (n, bytes) = crate::jobs::Jobs::policies_stored(&next);
    s.library.take_quota(ip, n, bytes)?;
    let mut info = s.jobs.enqueue(next, owner.as_deref()).await?;
    if who == Who::Owner {
        info.owner_token = bearer.0;
    }
    Ok((StatusCode::CREATED, Json(info)))
}

#[derive(Debug, Deserialize, utoipa::IntoParams)]
pub struct CurveQuery {
    /// The first epoch (0-based) of the range (default 0).
    #[param(value_type = Option<u32>, minimum = 0)]
    from: Option<String>,
    /// The epoch after the last of the range (default: the end).
    #[param(value_type = Option<u32>, minimum = 0)]
    to: Option<String>,
    /// Points at most (default 1000, at most 10000): a longer range is thinned to every k-th
    /// epoch (`stride` in the answer).
    #[param(value_type = Option<u32>, minimum = 0, maximum = 10000)]
    points: Option<String>,
}

/// Points of a curve answer by default, and at most.
const CURVE_POINTS: usize = 1000;
const MAX_CURVE_POINTS: usize = 10_000;

fn query_number(name: &str, v: Option<&str>, max: usize) -> Result<Option<usize>, ApiError> {
    v.map(|t| match t.parse::<usize>() {
        Ok(n) if n <= max => Ok(n),
        _ => Err(ApiError::new(
            StatusCode::BAD_REQUEST,
            ErrorCode::BadQuery,
            format!("{name} must be a whole number from 0 to {max}, got {t:.40?}"),
        )),
    })
    .transpose()
}

/// The mean test payoff per epoch so far: a range of it (`from`, `to`), thinned to at most
/// `points` points.
#[utoipa::path(get, path = "/api/jobs/{id}/curve", tag = "jobs", params(("id" = String, Path), CurveQuery),
    responses((status = 200, body = JobCurve), (status = 400, body = proto::api::ErrorBody, description = "`bad_query`"), (status = 404, body = proto::api::ErrorBody)))]
pub async fn job_curve(
    State(s): State<AppState>,
    Path(id): Path<String>,
    Query(q): Query<CurveQuery>,
) -> Result<Json<JobCurve>, ApiError> {
    let from = query_number("from", q.from.as_deref(), usize::MAX / 2)?.unwrap_or(0);
    let to = query_number("to", q.to.as_deref(), usize::MAX / 2)?.unwrap_or(usize::MAX);
    let points = query_number("points", q.points.as_deref(), MAX_CURVE_POINTS)?
        .unwrap_or(CURVE_POINTS)
        .max(1);
    let curve = s.jobs.curve(&id).await?.ok_or_else(|| {
        ApiError::not_found(format!("job {id} has no curve (unknown, or it never ran)"))
    })?;
    let span = to.min(curve.mean.len()).saturating_sub(from);
    Ok(Json(curve.range(from, to, span.div_ceil(points).max(1))))
}

/// Server-sent events: `job` (a JobInfo) on every change, and `curve` (a JobCurve holding only
/// the epochs that changed since the last `curve` event, from `first`; the first event holds
/// the curve so far), at most four per second; the stream ends after the job's final state.
/// Any node streams any job: the stream polls the store every 250 ms (the trials' owners write
/// their progress there twice a second). One address may hold a few streams at once.
#[utoipa::path(get, path = "/api/jobs/{id}/events", tag = "jobs", params(("id" = String, Path)),
    responses((status = 200, description = "text/event-stream of `job` and `curve` events"), (status = 404, body = proto::api::ErrorBody),
              (status = 429, body = proto::api::ErrorBody, description = "`too_many_event_streams`, with Retry-After")))]
pub async fn job_events(
    State(s): State<AppState>,
    ClientIp(ip): ClientIp,
    Path(id): Path<String>,
) -> Result<Sse<impl Stream<Item = Result<Event, Infallible>>>, ApiError> {
    let first = s
        .jobs
        .get(&id)
        .await?
        .ok_or_else(|| ApiError::not_found(format!("no job {id}")))?;
    let max = s.cfg.max_event_streams_per_address;
    let held = s.event_streams.hold(ip, max).ok_or_else(|| {
        ApiError::new(
            StatusCode::TOO_MANY_REQUESTS,
            ErrorCode::TooManyEventStreams,
            format!(
                "{ip} already follows {max} job event streams, the most one address may; close one"
            ),
        )
        .retry_after(5)
    })?;
    let curve = s.jobs.curve(&id).await?;
    let stream = job_stream(s.jobs.clone(), id, first, curve, s.shutdown.clone(), held);
    Ok(Sse::new(stream).keep_alive(KeepAlive::new().interval(Duration::from_secs(10))))
}

fn job_events_of(info: Option<&JobInfo>, curve: Option<&JobCurve>) -> Vec<Event> {
    let mut v = Vec::new();
    if let Some(info) = info {
        v.push(
            Event::default()
                .event("job")
                .json_data(info)
                .unwrap_or_default(),
        );
    }
    if let Some(c) = curve {
        v.push(
            Event::default()
                .event("curve")
                .json_data(c)
                .unwrap_or_default(),
        );
    }
    v
}

fn job_stream(
    jobs: std::sync::Arc<crate::jobs::Jobs>,
    id: String,
    first: JobInfo,
    curve: Option<JobCurve>,
    shutdown: tokio_util::sync::CancellationToken,
    held: super::EventStreamHold,
) -> impl Stream<Item = Result<Event, Infallible>> {
    use futures_util::StreamExt;
    struct St {
        last: (JobInfo, Option<JobCurve>),
        done: bool,
        _held: super::EventStreamHold,
    }
    let head = futures_util::stream::iter(
        job_events_of(Some(&first), curve.as_ref())
            .into_iter()
            .map(Ok),
    );
    let done = first.status.is_final();
    let tail = futures_util::stream::unfold(
        St {
            last: (first, curve),
            done,
            _held: held,
        },
        move |mut st| {
            let (jobs, id, shutdown) = (jobs.clone(), id.clone(), shutdown.clone());
            async move {
                loop {
                    if st.done {
                        return None;
                    }
                    tokio::select! {
                        _ = shutdown.cancelled() => return None,
                        _ = tokio::time::sleep(Duration::from_millis(250)) => {}
                    }
                    let Ok(Some(info)) = jobs.get(&id).await else {
                        continue;
                    };
                    let curve = jobs.curve(&id).await.ok().flatten();
                    let info_changed = info != st.last.0;
                    // Only the epochs that changed since the last curve event go out.
                    let patch = match (&curve, &st.last.1) {
                        (Some(c), Some(before)) => {
                            Some(c.changes_since(before)).filter(|p| !p.mean.is_empty())
                        }
                        (Some(c), None) => Some(c.clone()),
                        (None, _) => None,
                    };
                    if !info_changed && patch.is_none() {
                        continue;
                    }
                    st.done = info.status.is_final();
                    let events = job_events_of(info_changed.then_some(&info), patch.as_ref());
                    st.last = (info, curve.or(st.last.1.take()));
                    return Some((events, st));
                }
            }
        },
    );
    head.chain(tail.flat_map(|v| futures_util::stream::iter(v.into_iter().map(Ok))))
}

/// A finished job's figure: `payoff.png` or `trajectories.png`.
#[utoipa::path(get, path = "/api/jobs/{id}/plots/{name}", tag = "jobs", params(("id" = String, Path), ("name" = String, Path)),
    responses((status = 200, content_type = "image/png", description = "PNG"), (status = 404, body = proto::api::ErrorBody)))]
pub async fn job_plot(
    State(s): State<AppState>,
    Path((id, name)): Path<(String, String)>,
) -> Result<Response, ApiError> {
    let png = s
        .storage
        .job_plot(&id, &name)
        .await?
        .ok_or_else(|| ApiError::not_found(format!("job {id} has no plot {name:?} (plots exist once a job succeeded: payoff.png, trajectories.png)")))?;
    Ok(([(header::CONTENT_TYPE, "image/png")], png).into_response())
}

/// Stored policies, newest first.
#[utoipa::path(get, path = "/api/policies", tag = "policies", responses((status = 200, body = Vec<PolicyInfo>)))]
pub async fn list_policies(State(s): State<AppState>) -> Result<Json<Vec<PolicyInfo>>, ApiError> {
    Ok(Json(s.storage.policies().await?))
}

/// The learned guards a new player meets: the ladder of levels (the strongest first, its pair
/// also as `policies` and `panel` for older clients), shipped with the binary or trained on
/// first start.
#[utoipa::path(get, path = "/api/policies/default", tag = "policies", responses((status = 200, body = DefaultGuards)))]
pub async fn default_policies(State(s): State<AppState>) -> Result<Json<DefaultGuards>, ApiError> {
    let d = s.storage.default_guards().await?;
    Ok(Json(d.unwrap_or(DefaultGuards {
        scenario: "paper-two-guards".into(),
        policies: vec![],
        job: None,
        panel: None,
        levels: vec![],
    })))
}

/// Downloads a policy in the file format `territory eval --guards facl:FILE` reads.
#[utoipa::path(get, path = "/api/policies/{id}", tag = "policies", params(("id" = String, Path)),
    responses((status = 200, body = PolicyFile), (status = 404, body = proto::api::ErrorBody)))]
pub async fn get_policy(
    State(s): State<AppState>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let (info, body) = s
        .storage
        .policy(&id)
        .await?
        .ok_or_else(|| ApiError::not_found(format!("no policy {id}")))?;
    let file = PolicyFile {
        format: proto::policy::POLICY_FORMAT.into(),
        version: proto::policy::POLICY_VERSION,
        scenario: info.scenario.clone(),
        origin: None,
        players: vec![body],
    };
    let disposition = format!("attachment; filename=\"{id}.json\"");
    Ok(([(header::CONTENT_DISPOSITION, disposition)], Json(file)).into_response())
}

/// Uploads a policy file; each player in it becomes a stored policy. The file is checked against
/// its scenario (a built-in name) when it names one.
#[utoipa::path(post, path = "/api/policies", tag = "policies", request_body = PolicyFile,
    responses((status = 201, body = PoliciesCreated), (status = 400, body = proto::api::ErrorBody), (status = 413, body = proto::api::ErrorBody),
              (status = 422, body = proto::api::ErrorBody), (status = 429, body = proto::api::ErrorBody, description = "`policy_quota` or `rate_limited`, with Retry-After"),
              (status = 507, body = proto::api::ErrorBody, description = "`insufficient_storage`, with Retry-After")))]
pub async fn upload_policy(
    State(s): State<AppState>,
    ClientIp(ip): ClientIp,
    ApiJson(file): ApiJson<PolicyFile>,
) -> Result<(StatusCode, Json<PoliciesCreated>), ApiError> {
    let created = s.library.upload(ip, &file).await?;
    Ok((StatusCode::CREATED, Json(created)))
}

/// Deletes a policy: its owner's token (the upload's, the session's that saved it, the job's
/// that learned it) or the operator's. Deleting one of the default guards (the operator only)
/// makes the server choose or train new ones at once.
#[utoipa::path(delete, path = "/api/policies/{id}", tag = "policies", params(("id" = String, Path)),
    security(("owner_token" = [])),
    responses((status = 204), (status = 403, body = proto::api::ErrorBody, description = "`not_owner`"), (status = 404, body = proto::api::ErrorBody)))]
pub async fn delete_policy(
    State(s): State<AppState>,
    bearer: Bearer,
    Path(id): Path<String>,
) -> Result<StatusCode, ApiError> {
    s.library.delete(&id, bearer.0.as_deref()).await?;
    Ok(StatusCode::NO_CONTENT)
}

#[derive(Debug, Deserialize, utoipa::IntoParams)]
pub struct GamesQuery {
    /// How many, newest first (default 50, at most 1000).
    #[param(value_type = Option<u32>, minimum = 1, maximum = 1000)]
    limit: Option<String>,
}

/// Finished games, newest first.
#[utoipa::path(get, path = "/api/games", tag = "games", params(GamesQuery), responses((status = 200, body = Vec<GameInfo>), (status = 400, body = proto::api::ErrorBody, description = "`bad_query`")))]
pub async fn list_games(
    State(s): State<AppState>,
    Query(q): Query<GamesQuery>,
) -> Result<Json<Vec<GameInfo>>, ApiError> {
    let limit = page_limit(q.limit.as_deref())?;
    Ok(Json(s.storage.games(limit).await?))
}

/// A finished game with its trajectory, for replay.
#[utoipa::path(get, path = "/api/games/{id}", tag = "games", params(("id" = String, Path)),
    responses((status = 200, body = GameRecord), (status = 404, body = proto::api::ErrorBody)))]
pub async fn get_game(
    State(s): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<GameRecord>, ApiError> {
    s.storage
        .game(&id)
        .await?
        .map(Json)
        .ok_or_else(|| ApiError::not_found(format!("no game {id}")))
}

/// Every node and worker that registered with the store: its URL, load and heartbeat.
#[utoipa::path(get, path = "/api/nodes", tag = "nodes", responses((status = 200, body = Vec<proto::api::NodeInfo>)))]
pub async fn list_nodes(
    State(s): State<AppState>,
) -> Result<Json<Vec<proto::api::NodeInfo>>, ApiError> {
    Ok(Json(
        crate::cluster::nodes(&*s.storage, s.session_lease).await?,
    ))
}

/// Prometheus metrics of this node (text exposition format).
#[utoipa::path(get, path = "/metrics", responses((status = 200, content_type = "text/plain", description = "Prometheus text format")))]
pub async fn metrics(State(s): State<AppState>) -> Result<Response, ApiError> {
    let jobs = s.jobs.list().await?;
    crate::metrics::gauges(s.sessions.len(), s.connections.total(), &jobs);
    Ok((
        [(header::CONTENT_TYPE, "text/plain; version=0.0.4")],
        crate::metrics::render(),
    )
        .into_response())
}
