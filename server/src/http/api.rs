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
use super::error::{ApiError, ApiJson, ApiPath as Path, ApiQuery as Query, ClientIp};
use crate::facl::FaclPolicy;
use crate::game::{BUILTIN, Scenario, builtin};
use crate::ids::{new_id, now_ms};
use crate::sessions::NewSession;

fn resolve_scenario(r: &ScenarioRef) -> Result<Scenario, ApiError> {
    let spec = match r {
        ScenarioRef::Name(n) => builtin(n).ok_or_else(|| {
            let names: Vec<&str> = BUILTIN.iter().map(|(n, _)| *n).collect();
            ApiError::not_found(format!(
                "no built-in scenario {n:?}; GET /api/scenarios lists them ({})",
                names.join(", ")
            ))
        })?,
        ScenarioRef::Spec(s) => (**s).clone(),
    };
    Scenario::new(spec).map_err(|e| {
        ApiError::new(
            StatusCode::BAD_REQUEST,
            ErrorCode::InvalidScenario,
            e.to_string(),
        )
    })
}

/// Liveness, load, what is stored, and every budget this server enforces.
#[utoipa::path(get, path = "/health", responses((status = 200, body = Health), (status = 500, body = proto::api::ErrorBody)))]
pub async fn health(State(s): State<AppState>) -> Result<Json<Health>, ApiError> {
    let totals = s.storage.totals().await?;
    // The reading is the same one the writes are checked against.
    let free = match s.storage.check_space() {
        Ok(f) => f,
        Err(crate::storage::StorageError::LowSpace { free, .. }) => free,
        Err(e) => return Err(e.into()),
    };
    Ok(Json(Health {
        status: "ok".into(),
        version: env!("CARGO_PKG_VERSION").into(),
        sessions: s.sessions.len(),
        jobs_running: s.jobs.running(),
        jobs_queued: 0,
        stored: proto::api::StoredTotals {
            jobs: totals.jobs,
            policies: totals.policies,
            games: totals.games,
        },
        free_bytes: free,
        limits: (*s.limits).clone(),
        store_waiting: s.sessions.writer().waiting(),
        store_refused: s.sessions.writer().refused(),
    }))
}

/// Takes `n` places of `ip`'s hourly policy quota, or refuses with 429 naming it.
fn take_policy_quota(s: &AppState, ip: std::net::IpAddr, n: usize) -> Result<(), ApiError> {
    let mut q = s.policy_quota.lock().unwrap_or_else(|e| e.into_inner());
    let now = std::time::Instant::now();
    for _ in 0..n {
        if let Err(wait) = q.take(&ip, now) {
            return Err(ApiError::new(
                StatusCode::TOO_MANY_REQUESTS,
                ErrorCode::PolicyQuota,
                format!(
                    "one address may store at most {} policies an hour",
                    s.cfg.policies_per_hour
                ),
            )
            .retry_after(wait.as_secs_f64().ceil() as u64));
        }
    }
    Ok(())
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
        resolve_scenario(&ScenarioRef::Name(name))?.spec().clone(),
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
              (status = 422, body = proto::api::ErrorBody), (status = 429, body = proto::api::ErrorBody, description = "`rate_limited`, with Retry-After"),
              (status = 503, body = proto::api::ErrorBody, description = "`too_many_sessions`, with Retry-After")))]
pub async fn create_session(
    State(s): State<AppState>,
    ApiJson(req): ApiJson<CreateSession>,
) -> Result<(StatusCode, Json<SessionCreated>), ApiError> {
    let scenario = resolve_scenario(&req.scenario)?;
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
    let new = NewSession {
        scenario,
        slots,
        speed: req.speed.unwrap_or(1.0),
        countdown: req.countdown,
    };
    let (handle, tokens) = s.sessions.create(new).await?;
    // Published at once (the node's beat renews it every second): a GET that the front door
    // sends to another node right after this answer finds it.
    let node = s.sessions.node();
    let live: Vec<String> = s.sessions.list().into_iter().map(|i| i.id).collect();
    let row = crate::storage::SessionRow {
        info: handle.info(),
        url: node.public_url.clone(),
    };
    if let Err(e) = s
        .storage
        .publish_sessions(&node.name, &[row], &live, s.session_lease)
        .await
    {
        tracing::warn!(error = %e, "publishing a new session failed; the next beat retries");
    }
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

/// Ends a session and closes its sockets.
#[utoipa::path(delete, path = "/api/sessions/{id}", tag = "sessions", params(("id" = String, Path)),
    responses((status = 204), (status = 404, body = proto::api::ErrorBody)))]
pub async fn delete_session(
    State(s): State<AppState>,
    Path(id): Path<String>,
) -> Result<StatusCode, ApiError> {
    if s.sessions.remove(&id) {
        Ok(StatusCode::NO_CONTENT)
    } else {
        Err(ApiError::not_found(format!("no live session {id}")))
    }
}

/// Starts an ended game again from the test starts.
#[utoipa::path(post, path = "/api/sessions/{id}/rematch", tag = "sessions", params(("id" = String, Path)),
    responses((status = 200, body = SessionInfo), (status = 404, body = proto::api::ErrorBody), (status = 409, body = proto::api::ErrorBody),
              (status = 429, body = proto::api::ErrorBody, description = "`rematch_rate`, with Retry-After")))]
pub async fn rematch(
    State(s): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<SessionInfo>, ApiError> {
    let h = s
        .sessions
        .get(&id)
        .ok_or_else(|| ApiError::not_found(format!("no live session {id}")))?;
    h.rematch().await?;
    Ok(Json(h.info()))
}

/// Stores the current policy of a `facl` slot (with what it learned while playing).
#[utoipa::path(post, path = "/api/sessions/{id}/slots/{slot}/policy", tag = "sessions", params(("id" = String, Path), ("slot" = usize, Path)),
    responses((status = 201, body = SavedPolicy), (status = 404, body = proto::api::ErrorBody), (status = 409, body = proto::api::ErrorBody),
              (status = 429, body = proto::api::ErrorBody, description = "`policy_quota`, with Retry-After"),
              (status = 507, body = proto::api::ErrorBody, description = "`insufficient_storage`, with Retry-After")))]
pub async fn save_slot_policy(
    State(s): State<AppState>,
    ClientIp(ip): ClientIp,
    Path((id, slot)): Path<(String, usize)>,
) -> Result<(StatusCode, Json<SavedPolicy>), ApiError> {
    let h = s
        .sessions
        .get(&id)
        .ok_or_else(|| ApiError::not_found(format!("no live session {id}")))?;
    take_policy_quota(&s, ip, 1)?;
    let policy = h.save_policy(slot).await?;
    Ok((StatusCode::CREATED, Json(SavedPolicy { policy })))
}

/// Training jobs, newest first.
#[utoipa::path(get, path = "/api/jobs", tag = "jobs", responses((status = 200, body = Vec<JobInfo>)))]
pub async fn list_jobs(State(s): State<AppState>) -> Result<Json<Vec<JobInfo>>, ApiError> {
    Ok(Json(s.jobs.list().await?))
}

/// Queues a training job.
#[utoipa::path(post, path = "/api/jobs", tag = "jobs", request_body = CreateJob,
    responses((status = 201, body = JobInfo), (status = 400, body = proto::api::ErrorBody), (status = 422, body = proto::api::ErrorBody),
              (status = 429, body = proto::api::ErrorBody, description = "`queue_full` or `rate_limited`, with Retry-After"),
              (status = 507, body = proto::api::ErrorBody, description = "`insufficient_storage`, with Retry-After")))]
pub async fn create_job(
    State(s): State<AppState>,
    ApiJson(req): ApiJson<CreateJob>,
) -> Result<(StatusCode, Json<JobInfo>), ApiError> {
    let info = s.jobs.submit(&req).await?;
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
    responses((status = 200, body = JobInfo), (status = 404, body = proto::api::ErrorBody), (status = 409, body = proto::api::ErrorBody)))]
pub async fn cancel_job(
    State(s): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<JobInfo>, ApiError> {
    let info = s.jobs.cancel(&id).await?;
    if info.status.is_final() {
        return Ok(Json(info));
    }
    Ok(Json(s.jobs.settled(&id).await?.unwrap_or(info)))
}

/// Queues a new job with the same request as a finished, failed, cancelled or interrupted one.
#[utoipa::path(post, path = "/api/jobs/{id}/restart", tag = "jobs", params(("id" = String, Path)),
    responses((status = 201, body = JobInfo), (status = 404, body = proto::api::ErrorBody), (status = 429, body = proto::api::ErrorBody)))]
pub async fn restart_job(
    State(s): State<AppState>,
    Path(id): Path<String>,
) -> Result<(StatusCode, Json<JobInfo>), ApiError> {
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
    let info = s.jobs.submit(&row.request).await?;
    Ok((StatusCode::CREATED, Json(info)))
}

/// The mean test payoff per epoch so far.
#[utoipa::path(get, path = "/api/jobs/{id}/curve", tag = "jobs", params(("id" = String, Path)),
    responses((status = 200, body = JobCurve), (status = 404, body = proto::api::ErrorBody)))]
pub async fn job_curve(
    State(s): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<JobCurve>, ApiError> {
    s.jobs.curve(&id).await?.map(Json).ok_or_else(|| {
        ApiError::not_found(format!("job {id} has no curve (unknown, or it never ran)"))
    })
}

/// Server-sent events: `job` (a JobInfo) and `curve` (a JobCurve) on every change, at most four
/// per second; the stream ends after the job's final state. Any node streams any job: the
/// stream polls the store every 250 ms (the trials' owners write their progress there twice a
/// second).
#[utoipa::path(get, path = "/api/jobs/{id}/events", tag = "jobs", params(("id" = String, Path)),
    responses((status = 200, description = "text/event-stream of `job` and `curve` events"), (status = 404, body = proto::api::ErrorBody)))]
pub async fn job_events(
    State(s): State<AppState>,
    Path(id): Path<String>,
) -> Result<Sse<impl Stream<Item = Result<Event, Infallible>>>, ApiError> {
    let first = s
        .jobs
        .get(&id)
        .await?
        .ok_or_else(|| ApiError::not_found(format!("no job {id}")))?;
    let curve = s.jobs.curve(&id).await?;
    let stream = job_stream(s.jobs.clone(), id, first, curve, s.shutdown.clone());
    Ok(Sse::new(stream).keep_alive(KeepAlive::new().interval(Duration::from_secs(10))))
}

fn job_events_of(info: &JobInfo, curve: Option<&JobCurve>) -> Vec<Event> {
    let mut v = vec![
        Event::default()
            .event("job")
            .json_data(info)
            .unwrap_or_default(),
    ];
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
) -> impl Stream<Item = Result<Event, Infallible>> {
    use futures_util::StreamExt;
    struct St {
        last: (JobInfo, Option<JobCurve>),
        done: bool,
    }
    let head =
        futures_util::stream::iter(job_events_of(&first, curve.as_ref()).into_iter().map(Ok));
    let done = first.status.is_final();
    let tail = futures_util::stream::unfold(
        St {
            last: (first, curve),
            done,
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
                    if (&info, &curve) == (&st.last.0, &st.last.1) {
                        continue;
                    }
                    st.done = info.status.is_final();
                    let events = job_events_of(&info, curve.as_ref());
                    st.last = (info, curve);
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

/// The learned guard pair a new player meets (trained on first start).
#[utoipa::path(get, path = "/api/policies/default", tag = "policies", responses((status = 200, body = DefaultGuards)))]
pub async fn default_policies(State(s): State<AppState>) -> Result<Json<DefaultGuards>, ApiError> {
    let d = s.storage.default_guards().await?;
    Ok(Json(d.unwrap_or(DefaultGuards {
        scenario: "paper-two-guards".into(),
        policies: vec![],
        job: None,
        panel: None,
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
    if file.players.len() > s.cfg.max_policy_players {
        return Err(ApiError::bad_request(format!(
            "players: the file holds {} player policies; this server takes at most {} per file",
            file.players.len(),
            s.cfg.max_policy_players
        )));
    }
    if file.format != proto::policy::POLICY_FORMAT || file.version != proto::policy::POLICY_VERSION
    {
        return Err(ApiError::bad_request(format!(
            "format {:?} version {} is not {:?} version {}",
            file.format,
            file.version,
            proto::policy::POLICY_FORMAT,
            proto::policy::POLICY_VERSION
        )));
    }
    if file.players.is_empty() {
        return Err(ApiError::bad_request("the file holds no player policy"));
    }
    let scenario = builtin(&file.scenario).and_then(|s| Scenario::new(s).ok());
    let now = now_ms();
    let mut items = Vec::new();
    for (k, p) in file.players.iter().enumerate() {
        if let Some(sc) = &scenario {
            if p.slot >= sc.players().len() {
                return Err(ApiError::bad_request(format!(
                    "players[{k}].slot {} is not a slot of {}",
                    p.slot,
                    sc.name()
                )));
            }
            FaclPolicy::from_proto(sc, p.slot, p)
                .map_err(|e| ApiError::bad_request(format!("players[{k}]: {e}")))?;
        } else {
            FaclPolicy::check_body(p)
                .map_err(|e| ApiError::bad_request(format!("players[{k}]: {e}")))?;
        }
        items.push((
            PolicyInfo {
                id: new_id("p"),
                role: p.role,
                slot: p.slot,
                scenario: file.scenario.clone(),
                job: file.origin.as_ref().and_then(|o| o.job.clone()),
                trial: file.origin.as_ref().map(|o| o.trial),
                payoff: file
                    .origin
                    .as_ref()
                    .map(|o| o.final_payoff)
                    .filter(|p| p.is_finite()),
                source: proto::api::PolicySource::Upload,
                parent: None,
                rules: p.actor.len(),
                created_ms: now,
            },
            p.clone(),
        ));
    }
    take_policy_quota(&s, ip, items.len())?;
    let infos: Vec<PolicyInfo> = items.iter().map(|(i, _)| i.clone()).collect();
    s.storage.check_space()?;
    s.storage.put_policies(&items).await?;
    Ok((
        StatusCode::CREATED,
        Json(PoliciesCreated { policies: infos }),
    ))
}

/// Deletes a policy.
#[utoipa::path(delete, path = "/api/policies/{id}", tag = "policies", params(("id" = String, Path)),
    responses((status = 204), (status = 404, body = proto::api::ErrorBody)))]
pub async fn delete_policy(
    State(s): State<AppState>,
    Path(id): Path<String>,
) -> Result<StatusCode, ApiError> {
    if s.storage.delete_policy(&id).await? {
        Ok(StatusCode::NO_CONTENT)
    } else {
        Err(ApiError::not_found(format!("no policy {id}")))
    }
}

#[derive(Debug, Deserialize, utoipa::IntoParams)]
pub struct GamesQuery {
    /// How many, newest first (default 50, at most 1000).
    limit: Option<String>,
}

/// Finished games, newest first.
#[utoipa::path(get, path = "/api/games", tag = "games", params(GamesQuery), responses((status = 200, body = Vec<GameInfo>), (status = 400, body = proto::api::ErrorBody)))]
pub async fn list_games(
    State(s): State<AppState>,
    Query(q): Query<GamesQuery>,
) -> Result<Json<Vec<GameInfo>>, ApiError> {
    let limit = match q.limit.as_deref() {
        None => 50,
        Some(l) => match l.parse::<usize>() {
            Ok(n @ 1..=1000) => n,
            _ => {
                return Err(ApiError::bad_request(format!(
                    "limit must be a whole number from 1 to 1000, got {l:?}"
                )));
            }
        },
    };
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
