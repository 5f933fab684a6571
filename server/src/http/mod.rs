//! HTTP: the REST API under `/api`, the session WebSocket, the OpenAPI document, `/health`
//! and the browser client's static files, in one axum [`Router`] built by [`app`].

mod api;
pub mod clients;
mod error;
pub mod hosts;
pub mod listener;
mod middleware;
mod panel;
mod peer;
mod preface;
pub mod proxy_protocol;
pub(crate) mod ws;

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use axum::extract::DefaultBodyLimit;
use tower_http::services::{ServeDir, ServeFile};

use utoipa::OpenApi;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

pub use error::ApiError;

use crate::jobs::Jobs;
use crate::sessions::Sessions;
use crate::storage::Store;

/// Limits the HTTP layer enforces.
#[derive(Debug, Clone)]
pub struct HttpConfig {
    /// Largest request body, except policy uploads.
    pub max_body: usize,
    /// Largest policy upload.
    pub max_policy_body: usize,
    /// Largest WebSocket message or frame.
    pub max_ws_message: usize,
    /// Messages per second a WebSocket client may send (token bucket, with as large a burst).
    pub ws_rate: f64,
    /// Ping interval, and how long a silent peer is kept.
    pub ws_ping: Duration,
    pub ws_timeout: Duration,
    /// A client whose socket accepts nothing for this long is disconnected.
    pub ws_stall: Duration,
    /// Origins allowed to open WebSockets (`*` for any). A request without Origin (a bot, not a
    /// browser) is always allowed; a browser page served by this server always is.
    pub allowed_origins: Vec<String>,
    /// The browser client's files.
    pub web_dir: Option<PathBuf>,
    /// WebSocket connections, at most (more are refused with 503).
    pub max_connections: usize,
    /// WebSocket connections from one address, at most (more are refused with 429).
    pub max_connections_per_address: usize,
    /// A connection must send its first request head within this long.
    pub head_timeout: Duration,
    /// Between requests a connection may sit idle, then send the next head, this long.
    pub keepalive_timeout: Duration,
    /// A request must be answered (its head, its body read, its work done) within this long.
    pub request_timeout: Duration,
    /// TCP connections (HTTP and WebSocket), at most (more are answered 503 and closed).
    pub max_http_connections: usize,
    /// TCP connections from one address, at most (more are answered 429 and closed).
    pub max_http_connections_per_address: usize,
    /// API requests one address may send a second (0: no limit), and the burst allowed.
    pub rest_rate: f64,
    pub rest_burst: u32,
    /// Player policies in one uploaded file, at most.
    pub max_policy_players: usize,
    /// Policies one address may store (uploads, saved session slots and what its jobs learn)
    /// an hour.
    pub policies_per_hour: u32,
    /// Bytes of policies (as [`crate::budget::policy_bytes`] bounds each) one address may
    /// store an hour, of the same kinds.
    pub policy_bytes_per_hour: u64,
    /// Rules of one uploaded player policy, at most.
    pub max_rules: usize,
    /// The SHA-256 of the operator's token (`--admin-token`): it may delete and cancel what
    /// anyone created, and what the server made itself. Only the hash is kept.
    pub admin_token_hash: Option<String>,
    /// The `Host` values this server answers (REST and WebSocket alike); `None`: any.
    pub allowed_hosts: Option<hosts::AllowedHosts>,
    /// Job event streams one address may hold open.
    pub max_event_streams_per_address: usize,
    /// Who a client is: the trusted proxies, and the IPv6 prefix every per-address budget
    /// keys on.
    pub clients: clients::Clients,
}

impl Default for HttpConfig {
    fn default() -> Self {
        Self {
            max_body: 256 * 1024,
            max_policy_body: 16 * 1024 * 1024,
            max_ws_message: 4096,
            ws_rate: 120.0,
            ws_ping: Duration::from_secs(5),
            ws_timeout: Duration::from_secs(15),
            ws_stall: Duration::from_secs(5),
            allowed_origins: vec![],
            web_dir: None,
            max_connections: 10_000,
            max_connections_per_address: 256,
            head_timeout: Duration::from_secs(5),
            keepalive_timeout: Duration::from_secs(15),
            request_timeout: Duration::from_secs(30),
            max_http_connections: 12_000,
            max_http_connections_per_address: 512,
            rest_rate: 100.0,
            rest_burst: 200,
            max_policy_players: 16,
            policies_per_hour: 200,
            policy_bytes_per_hour: 50 << 20,
            max_rules: crate::budget::ScenarioBudget::default().max_rules,
            admin_token_hash: None,
            allowed_hosts: None,
            max_event_streams_per_address: 8,
            clients: clients::Clients::default(),
        }
    }
}

impl HttpConfig {
    /// The listener's part of the configuration.
    pub fn connection_limits(&self) -> listener::ConnectionLimits {
        listener::ConnectionLimits {
            max_total: self.max_http_connections,
            max_per_address: self.max_http_connections_per_address,
            head_timeout: self.head_timeout,
            keepalive_timeout: self.keepalive_timeout,
        }
    }
}

/// What every handler can reach.
#[derive(Clone)]
pub struct AppState {
    pub storage: Arc<dyn Store>,
    pub sessions: Arc<Sessions>,
    pub jobs: Arc<Jobs>,
    pub cfg: Arc<HttpConfig>,
    pub shutdown: tokio_util::sync::CancellationToken,
    pub connections: Arc<ws::Connections>,
    /// The policy store's door: uploads, saved slots, deletes and the hourly quota.
    pub library: Arc<crate::library::Library>,
    /// Every budget, for `/health`.
    pub limits: Arc<proto::api::Limits>,
    /// A node is alive while its heartbeat is younger than this (the sessions' lease).
    pub session_lease: std::time::Duration,
    /// Job event streams open, per address.
    pub event_streams: Arc<EventStreams>,
    /// Wakes the default guards' keeper (a default guard was deleted).
    pub bootstrap: Arc<tokio::sync::Notify>,
}

/// Open job event streams per address, each held by an [`EventStreamHold`] that gives its
/// place back when the stream ends.
#[derive(Debug, Default)]
pub struct EventStreams {
    open: std::sync::Mutex<std::collections::HashMap<std::net::IpAddr, usize>>,
}

impl EventStreams {
    /// A place for one more stream of `ip`, unless it holds `max` already.
    pub fn hold(self: &Arc<Self>, ip: std::net::IpAddr, max: usize) -> Option<EventStreamHold> {
        let mut open = self.open.lock().unwrap_or_else(|e| e.into_inner());
        let n = open.entry(ip).or_default();
        if *n >= max {
            return None;
        }
        *n += 1;
        Some(EventStreamHold {
            streams: self.clone(),
            ip,
        })
    }

    /// Streams `ip` holds now.
    pub fn held(&self, ip: std::net::IpAddr) -> usize {
        let open = self.open.lock().unwrap_or_else(|e| e.into_inner());
        open.get(&ip).copied().unwrap_or(0)
    }
}

/// One open event stream's place.
#[derive(Debug)]
pub struct EventStreamHold {
    streams: Arc<EventStreams>,
    ip: std::net::IpAddr,
}

impl Drop for EventStreamHold {
    fn drop(&mut self) {
        let mut open = self.streams.open.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(n) = open.get_mut(&self.ip) {
            *n -= 1;
            if *n == 0 {
                open.remove(&self.ip);
            }
        }
    }
}

impl HttpConfig {
    /// What the policy library admits, as configured.
    pub fn library_limits(&self) -> crate::library::LibraryLimits {
        crate::library::LibraryLimits {
            max_players: self.max_policy_players,
            max_rules: self.max_rules,
            per_hour: self.policies_per_hour,
            bytes_per_hour: self.policy_bytes_per_hour,
        }
    }
}

#[derive(OpenApi)]
#[openapi(
    info(title = "Territory", description = "Guarding a territory: live sessions, training jobs, policies, games."),
    tags(
        (name = "sessions", description = "Live game sessions (the WebSocket protocol is in docs/protocol.md)"),
        (name = "jobs", description = "Training jobs (Algorithm 2)"),
        (name = "policies", description = "Learned FACL policies"),
        (name = "games", description = "Finished games, for replay"),
        (name = "scenarios", description = "Built-in scenarios"),
        (name = "nodes", description = "The nodes and workers sharing the store"),
    ),
    modifiers(&OwnerTokenScheme)
)]
struct ApiDoc;

/// The security scheme of the calls that destroy or change what a client created.
struct OwnerTokenScheme;

impl utoipa::Modify for OwnerTokenScheme {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
        let components = openapi.components.get_or_insert_with(Default::default);
        components.add_security_scheme(
            "owner_token",
            SecurityScheme::Http(
                HttpBuilder::new()
                    .scheme(HttpAuthScheme::Bearer)
                    .description(Some(
                        "The owner token the creation of a session, job or policy answered (once), \
                         or the operator's token (--admin-token). Reading and spectating need none; \
                         deleting, cancelling, restarting and saving a slot's policy need one, else \
                         403 `not_owner`.",
                    ))
                    .build(),
            ),
        );
    }
}

/// The OpenAPI document of the API.
pub fn openapi() -> utoipa::openapi::OpenApi {
    documented().1
}

/// The API's routes and their document, with the answers every operation can give besides its
/// own ([`answers_of_the_door`]).
fn documented() -> (Router<AppState>, utoipa::openapi::OpenApi) {
    let (router, mut doc) = api_router().split_for_parts();
    answers_of_the_door(&mut doc);
    (router, doc)
}

/// Adds to every operation the refusals the layers in front of it give, so that the document
/// lists every status an operation returns (schemathesis checks `status_code_conformance`):
/// a `Host` that is not a host and port (400 `bad_host`) or not answered for (403), a request
/// too slow (408), the per-address rate limit (429),
/// the connection caps (503); a path parameter that does not parse (400 `bad_path`), a query
/// that does not (400 `bad_query`); for a JSON body, one that is not JSON (400
/// `malformed_json`), too large (413), of another media type (415) or of the wrong shape (422
/// `invalid_body`). An operation's own description of a status is kept.
fn answers_of_the_door(doc: &mut utoipa::openapi::OpenApi) {
    for item in doc.paths.paths.values_mut() {
        let ops = [
            &mut item.get,
            &mut item.put,
            &mut item.post,
            &mut item.delete,
            &mut item.patch,
        ];
        for op in ops.into_iter().flatten() {
            let bad = bad_requests(op);
            answer(op, "400", &bad.join(", "));
            if op.request_body.is_some() {
                body_refusals(op);
            }
            layer_refusals(op);
        }
    }
}

/// The codes of the 400s an operation may answer: `bad_host` always (every request may carry a
/// `Host` that is no host and port), `bad_path` and `bad_query` where it has such parameters,
/// `malformed_json` where it takes a body.
fn bad_requests(op: &utoipa::openapi::path::Operation) -> Vec<&'static str> {
    use utoipa::openapi::RefOr;
    use utoipa::openapi::path::ParameterIn;
    let params = op.parameters.iter().flatten().filter_map(|p| match p {
        RefOr::T(p) => Some(&p.parameter_in),
        RefOr::Ref(_) => None,
    });
    let (mut path, mut query) = (false, false);
    for at in params {
        path |= matches!(at, ParameterIn::Path);
        query |= matches!(at, ParameterIn::Query);
    }
    let body = op.request_body.is_some();
    [
        (true, "`bad_host`"),
        (path, "`bad_path`"),
        (query, "`bad_query`"),
        (body, "`malformed_json`"),
    ]
    .iter()
    .filter(|(on, _)| *on)
    .map(|(_, code)| *code)
    .collect()
}

/// What the JSON extractor refuses of a body before the handler sees it.
fn body_refusals(op: &mut utoipa::openapi::path::Operation) {
    answer(op, "413", "`too_large`: the body is over its limit");
    answer(
        op,
        "415",
        "`unsupported_media_type`: the body is not application/json",
    );
    answer(
        op,
        "422",
        "`invalid_body`: the JSON is not of the expected shape",
    );
}

/// What the layers in front of the router refuse of any request.
fn layer_refusals(op: &mut utoipa::openapi::path::Operation) {
    answer(
        op,
        "403",
        "`host_not_allowed`: a Host this server does not answer for",
    );
    answer(
        op,
        "408",
        "`request_timeout`: the request took too long to arrive",
    );
    answer(
        op,
        "429",
        "`rate_limited`: over the per-address rate, with Retry-After",
    );
    answer(
        op,
        "503",
        "`too_many_connections`: over the connection caps, with Retry-After",
    );
}

/// `status` answered with an `ErrorBody` and `description`, unless the operation describes that
/// status itself.
fn answer(op: &mut utoipa::openapi::path::Operation, status: &str, description: &str) {
    use utoipa::openapi::{Content, Ref, RefOr, Response};
    let error = Content::new(Some(Ref::from_schema_name("ErrorBody")));
    op.responses
        .responses
        .entry(status.to_owned())
        .or_insert_with(|| {
            RefOr::T(
                Response::builder()
                    .description(description)
                    .content("application/json", error)
                    .build(),
            )
        });
}

fn api_router() -> OpenApiRouter<AppState> {
    OpenApiRouter::with_openapi(ApiDoc::openapi())
        .routes(routes!(api::health))
        .routes(routes!(api::metrics))
        .routes(routes!(api::list_nodes))
        .routes(routes!(api::drain))
        .routes(routes!(api::list_scenarios))
        .routes(routes!(api::get_scenario))
        .routes(routes!(api::list_sessions, api::create_session))
        .routes(routes!(api::get_session, api::delete_session))
        .routes(routes!(api::rematch))
        .routes(routes!(api::save_slot_policy))
        .routes(routes!(ws::session_ws))
        .routes(routes!(api::list_jobs, api::create_job))
        .routes(routes!(api::get_job))
        .routes(routes!(api::cancel_job))
        .routes(routes!(api::restart_job))
        .routes(routes!(api::job_curve))
        .routes(routes!(api::job_events))
        .routes(routes!(api::job_plot))
        .routes(routes!(api::list_policies))
        .routes(routes!(api::default_policies))
        .routes(routes!(panel::policy_panel))
        .routes(routes!(api::get_policy, api::delete_policy))
        .routes(routes!(api::list_games))
        .routes(routes!(api::get_game))
}

/// Unknown API paths get a JSON 404; every other path is a file of the browser client (its
/// `index.html` for paths it does not have, so client-side routes load the page).
async fn fallback(
    axum::extract::State(state): axum::extract::State<AppState>,
    req: axum::extract::Request,
) -> axum::response::Response {
    use axum::response::IntoResponse;
    use tower::ServiceExt;
    let path = req.uri().path();
    if path.starts_with("/api") || path == "/health" || path == "/metrics" {
        return ApiError::not_found(format!(
            "no API endpoint {} {path}; see /api/openapi.json",
            req.method()
        ))
        .into_response();
    }
    match &state.cfg.web_dir {
        Some(dir) => {
            let files = ServeDir::new(dir)
                .append_index_html_on_directories(true)
                .not_found_service(ServeFile::new(dir.join("index.html")));
            match files.oneshot(req).await {
                Ok(r) => r.into_response(),
                Err(e) => ApiError::internal(e.to_string()).into_response(),
            }
        }
        None => ApiError::not_found("this server has no browser client (start it with --web DIR)")
            .into_response(),
    }
}

/// The whole application.
pub fn app(state: AppState) -> Router {
    use axum::middleware::from_fn;
    let (router, doc) = documented();
    let doc = Arc::new(doc);
    let cfg = state.cfg.clone();
    let (max_policy_body, max_body) = (cfg.max_policy_body, cfg.max_body);
    let uploads = OpenApiRouter::new()
        .routes(routes!(api::upload_policy))
        .layer(DefaultBodyLimit::max(max_policy_body))
        .layer(from_fn(move |r, n| {
            middleware::content_length(max_policy_body, r, n)
        }))
        .split_for_parts()
        .0;
    let mut api = router
        .layer(DefaultBodyLimit::max(max_body))
        .layer(from_fn(move |r, n| {
            middleware::content_length(max_body, r, n)
        }))
        .merge(uploads);
    if let Some(limit) = middleware::rate_limit(cfg.rest_rate, cfg.rest_burst) {
        api = api.layer(limit);
    }
    let timeout = cfg.request_timeout;
    let router = api
        .route(
            "/api/openapi.json",
            axum::routing::get(move || {
                let doc = doc.clone();
                async move { axum::Json(doc.as_ref().clone()) }
            }),
        )
        .fallback(fallback)
        .layer(from_fn(move |r, n| {
            middleware::request_timeout(timeout, r, n)
        }))
        .with_state(state);
    // The layers below see every request before it is routed (a `Router::layer` runs inside
    // each route, after the method is chosen), so they can answer OPTIONS and reshape axum's
    // own rejections.
    let hosts = cfg.allowed_hosts.clone().map(Arc::new);
    Router::new()
        .fallback_service(router)
        .layer(from_fn(middleware::json_errors))
        .layer(from_fn(move |r, n| {
            middleware::check_host(hosts.clone(), r, n)
        }))
        .layer(from_fn(middleware::security_headers))
        // Failures are logged where they are made (`ApiError`); refusals under a budget are not
        // failures of the server and must not be logged as errors.
        .layer(
            tower_http::trace::TraceLayer::new_for_http().on_failure(
                tower_http::trace::DefaultOnFailure::new().level(tracing::Level::DEBUG),
            ),
        )
}
