//! `ApiError`: every failure of the API as a status code and a JSON body with a machine-readable
//! code and a message a person can act on; and `ApiJson`, the body extractor that reports
//! malformed bodies that way, naming the field at fault.

use axum::extract::{ConnectInfo, FromRequest, FromRequestParts, Request};
use axum::http::request::Parts;
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use proto::ErrorCode;
use proto::api::ErrorBody;
use serde::de::DeserializeOwned;

use crate::jobs::JobError;
use crate::sessions::SessionError;
use crate::slots::SlotsError;
use crate::storage::StorageError;

/// An error answer.
#[derive(Debug, Clone)]
pub struct ApiError {
    pub status: StatusCode,
    pub code: ErrorCode,
    pub message: String,
    /// Seconds after which the same request may succeed (`Retry-After`). Every 429 and 503
    /// carries one: one second when the refusal does not say.
    pub retry_after: Option<u64>,
    /// With `wrong_node`: the owner's base URL.
    pub owner_url: Option<String>,
}

pub use super::listener::DEFAULT_RETRY_AFTER;

impl ApiError {
    pub fn new(status: StatusCode, code: ErrorCode, message: impl Into<String>) -> Self {
        Self {
            status,
            code,
            message: message.into(),
            retry_after: None,
            owner_url: None,
        }
    }

    /// 421 `wrong_node`: the session lives on another node, at `owner_url`.
    pub fn wrong_node(id: &str, node: &str, owner_url: &str) -> Self {
        let mut e = Self::new(
            StatusCode::MISDIRECTED_REQUEST,
            ErrorCode::WrongNode,
            format!(
                "session {id} lives on node {node}: connect to its ws_url (GET /api/sessions/{id}) at {owner_url}"
            ),
        );
        e.owner_url = Some(owner_url.to_owned());
        e
    }

    /// The same error, telling the client to retry after `secs` seconds.
    pub fn retry_after(mut self, secs: u64) -> Self {
        self.retry_after = Some(secs.max(1));
        self
    }

    /// A refusal under a budget: the request was fine, the server chose not to do it now. These
    /// are logged at WARN once per interval, never as errors of the server.
    pub fn is_refusal(&self) -> bool {
        matches!(
            self.status,
            StatusCode::TOO_MANY_REQUESTS
                | StatusCode::SERVICE_UNAVAILABLE
                | StatusCode::INSUFFICIENT_STORAGE
        )
    }

    pub fn not_found(message: impl Into<String>) -> Self {
        Self::new(StatusCode::NOT_FOUND, ErrorCode::NotFound, message)
    }

    pub fn bad_request(message: impl Into<String>) -> Self {
        Self::new(StatusCode::BAD_REQUEST, ErrorCode::BadRequest, message)
    }

    /// A query string's value that does not parse or is out of its range.
    pub fn bad_query(message: impl Into<String>) -> Self {
        Self::new(StatusCode::BAD_REQUEST, ErrorCode::BadQuery, message)
    }

    /// A policy that does not fit the slot (or scenario) it is given to: wherever a policy
    /// meets a slot (upload, sessions, jobs, the panel), the same answer.
    pub fn policy_mismatch(message: impl Into<String>) -> Self {
        Self::new(StatusCode::BAD_REQUEST, ErrorCode::PolicyMismatch, message)
    }

    pub fn internal(message: impl Into<String>) -> Self {
        Self::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            ErrorCode::Internal,
            message,
        )
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        if self.is_refusal() {
            crate::refusals::note(self.code, &self.message);
        } else if self.status.is_server_error() {
            tracing::error!(code = self.code.as_str(), message = %self.message, "request failed");
        }
        let retry_after = self.retry_after.or(matches!(
            self.status,
            StatusCode::TOO_MANY_REQUESTS | StatusCode::SERVICE_UNAVAILABLE
        )
        .then_some(DEFAULT_RETRY_AFTER));
        let mut r = (
            self.status,
            axum::Json(ErrorBody {
                code: self.code,
                message: self.message,
                owner_url: self.owner_url,
            }),
        )
            .into_response();
        if let Some(secs) = retry_after {
            r.headers_mut()
                .insert(header::RETRY_AFTER, header::HeaderValue::from(secs));
        }
        r
    }
}

/// How long a client should wait for free space: a minute (an operator has to act).
const LOW_SPACE_RETRY: u64 = 60;

impl From<StorageError> for ApiError {
    fn from(e: StorageError) -> Self {
        match e {
            StorageError::LowSpace { .. } => Self::new(
                StatusCode::INSUFFICIENT_STORAGE,
                ErrorCode::InsufficientStorage,
                e.to_string(),
            )
            .retry_after(LOW_SPACE_RETRY),
            e => Self::new(
                StatusCode::INTERNAL_SERVER_ERROR,
                ErrorCode::Storage,
                format!("storage failed: {e}"),
            ),
        }
    }
}

impl From<SessionError> for ApiError {
    fn from(e: SessionError) -> Self {
        let msg = e.to_string();
        match e {
            SessionError::InvalidSlots(_) => {
                Self::new(StatusCode::BAD_REQUEST, ErrorCode::InvalidSlots, msg)
            }
            SessionError::Scenario(_) => {
                Self::new(StatusCode::BAD_REQUEST, ErrorCode::InvalidScenario, msg)
            }
            SessionError::NotEnded => Self::new(StatusCode::CONFLICT, ErrorCode::NotEnded, msg),
            SessionError::RematchRate { retry, .. } => {
                Self::new(StatusCode::TOO_MANY_REQUESTS, ErrorCode::RematchRate, msg)
                    .retry_after(retry.as_secs_f64().ceil() as u64)
            }
            SessionError::Slots(e) => e.into(),
            SessionError::Full(_) => Self::new(
                StatusCode::SERVICE_UNAVAILABLE,
                ErrorCode::TooManySessions,
                msg,
            )
            .retry_after(5),
            SessionError::FullForAddress { .. } => Self::new(
                StatusCode::TOO_MANY_REQUESTS,
                ErrorCode::TooManySessionsFromAddress,
                msg,
            )
            .retry_after(5),
            SessionError::MemoryPerAddress { .. } => Self::new(
                StatusCode::TOO_MANY_REQUESTS,
                ErrorCode::MemoryPerAddress,
                msg,
            )
            .retry_after(5),
            SessionError::MemoryFull { .. } => {
                Self::new(StatusCode::SERVICE_UNAVAILABLE, ErrorCode::MemoryFull, msg)
                    .retry_after(5)
            }
            SessionError::Gone => Self::not_found(msg),
            SessionError::NotFacl(_) => Self::new(StatusCode::CONFLICT, ErrorCode::NotFacl, msg),
            SessionError::NoSlot(_) => Self::not_found(msg),
            SessionError::Storage(s) => s.into(),
            SessionError::StoreBusy(_) => {
                Self::new(StatusCode::SERVICE_UNAVAILABLE, ErrorCode::StoreBusy, msg).retry_after(1)
            }
            SessionError::Draining => {
                Self::new(StatusCode::SERVICE_UNAVAILABLE, ErrorCode::Draining, msg).retry_after(5)
            }
        }
    }
}

/// A scenario reference that does not resolve: the same answer for sessions and jobs.
impl From<crate::game::ResolveError> for ApiError {
    fn from(e: crate::game::ResolveError) -> Self {
        use crate::game::ResolveError;
        let msg = e.to_string();
        match e {
            ResolveError::UnknownName(_) => {
                Self::not_found(format!("{msg}; GET /api/scenarios lists them"))
            }
            ResolveError::Override(_) | ResolveError::Invalid(_) => {
                Self::new(StatusCode::BAD_REQUEST, ErrorCode::InvalidScenario, msg)
            }
        }
    }
}

impl From<crate::library::LibraryError> for ApiError {
    fn from(e: crate::library::LibraryError) -> Self {
        use crate::library::LibraryError as E;
        let msg = e.to_string();
        match e {
            E::BadFile(_) => Self::bad_request(msg),
            E::TooManyRules { .. } => {
                Self::new(StatusCode::BAD_REQUEST, ErrorCode::TooManyRules, msg)
            }
            E::Mismatch(_) => Self::policy_mismatch(msg),
            E::Quota { retry, .. } => {
                Self::new(StatusCode::TOO_MANY_REQUESTS, ErrorCode::PolicyQuota, msg)
                    .retry_after(retry.as_secs_f64().ceil().min(3600.0) as u64)
            }
            E::NotFound(_) => Self::not_found(msg),
            E::Refused(r) => r.into(),
            E::Session(e) => e.into(),
            E::Storage(e) => e.into(),
        }
    }
}

impl From<SlotsError> for ApiError {
    fn from(e: SlotsError) -> Self {
        let msg = e.to_string();
        match e {
            SlotsError::Count { .. } | SlotsError::Human(_) => {
                Self::new(StatusCode::BAD_REQUEST, ErrorCode::InvalidSlots, msg)
            }
            SlotsError::UnknownPolicy { .. } => Self::not_found(msg),
            SlotsError::Mismatch(_) => Self::policy_mismatch(msg),
            SlotsError::Storage(s) => s.into(),
        }
    }
}

impl From<JobError> for ApiError {
    fn from(e: JobError) -> Self {
        let msg = e.to_string();
        match e {
            JobError::Invalid(_) => Self::new(StatusCode::BAD_REQUEST, ErrorCode::InvalidJob, msg),
            JobError::Scenario(e) => e.into(),
            // A job waits for a free trial thread: seconds to minutes.
            JobError::Queue(over) => {
                let code = match over {
                    crate::storage::QueueOver::Full(_) => ErrorCode::QueueFull,
                    crate::storage::QueueOver::Share(_) => ErrorCode::QueueShare,
                };
                Self::new(StatusCode::TOO_MANY_REQUESTS, code, msg).retry_after(10)
            }
            JobError::NotFound(_) => Self::not_found(msg),
            JobError::Slots(e) => e.into(),
            JobError::Final(..) => Self::new(StatusCode::CONFLICT, ErrorCode::JobFinal, msg),
            JobError::Storage(s) => s.into(),
        }
    }
}

impl From<crate::owner::Refused> for ApiError {
    fn from(e: crate::owner::Refused) -> Self {
        Self::new(StatusCode::FORBIDDEN, ErrorCode::NotOwner, e.to_string())
    }
}

impl From<tokio::task::JoinError> for ApiError {
    fn from(e: tokio::task::JoinError) -> Self {
        Self::internal(format!("a worker failed: {e}"))
    }
}

/// A JSON request body, read with the route's size limit and parsed with errors that name the
/// field: 415 without `Content-Type: application/json`, 413 over the limit, 400 for bytes that are
/// not JSON, 422 for JSON of the wrong shape.
pub struct ApiJson<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned> FromRequest<S> for ApiJson<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, ApiError> {
        let json = req
            .headers()
            .get(header::CONTENT_TYPE)
            .and_then(|v| v.to_str().ok())
            .is_some_and(|v| {
                v.split(';')
                    .next()
                    .is_some_and(|m| m.trim().eq_ignore_ascii_case("application/json"))
            });
        if !json {
            return Err(ApiError::new(
                StatusCode::UNSUPPORTED_MEDIA_TYPE,
                ErrorCode::UnsupportedMediaType,
                "send the body as JSON with Content-Type: application/json",
            ));
        }
        let bytes = axum::body::Bytes::from_request(req, state)
            .await
            .map_err(|e| {
                if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
                    ApiError::new(
                        StatusCode::PAYLOAD_TOO_LARGE,
                        ErrorCode::TooLarge,
                        "the request body is larger than this endpoint accepts",
                    )
                } else {
                    ApiError::bad_request(format!("could not read the body: {e}"))
                }
            })?;
        match proto::json::from_json_slice::<T>(&bytes) {
            Ok(v) => Ok(ApiJson(v)),
            Err(e) => {
                // serde_json reports syntax errors as "expected ... at line L column C"; data errors
                // come with the path of the field. Tell them apart by whether the bytes are JSON.
                if serde_json::from_slice::<serde::de::IgnoredAny>(&bytes).is_err() {
                    Err(ApiError::new(
                        StatusCode::BAD_REQUEST,
                        ErrorCode::MalformedJson,
                        format!("the body is not valid JSON: {}", e.message),
                    ))
                } else {
                    Err(ApiError::new(
                        StatusCode::UNPROCESSABLE_ENTITY,
                        ErrorCode::InvalidBody,
                        e.to_string(),
                    ))
                }
            }
        }
    }
}

/// A path parameter, refused as 400 `bad_path` JSON naming the parameter when it does not parse
/// (`slots/abc`, `slots/-1`).
pub struct ApiPath<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned + Send> FromRequestParts<S> for ApiPath<T> {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, ApiError> {
        match axum::extract::Path::<T>::from_request_parts(parts, state).await {
            Ok(axum::extract::Path(v)) => Ok(ApiPath(v)),
            Err(e) => Err(ApiError::new(
                StatusCode::BAD_REQUEST,
                ErrorCode::BadPath,
                e.body_text(),
            )),
        }
    }
}

/// A query string, refused as 400 `bad_query` JSON when it does not parse.
pub struct ApiQuery<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned> FromRequestParts<S> for ApiQuery<T> {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, ApiError> {
        match axum::extract::Query::<T>::from_request_parts(parts, state).await {
            Ok(axum::extract::Query(v)) => Ok(ApiQuery(v)),
            Err(e) => Err(ApiError::new(
                StatusCode::BAD_REQUEST,
                ErrorCode::BadQuery,
                e.body_text(),
            )),
        }
    }
}

/// The `Authorization: Bearer` token of a request, if it sent one (any other scheme counts as
/// none: the refusal then says what to send).
pub struct Bearer(pub Option<String>);

impl<S: Send + Sync> FromRequestParts<S> for Bearer {
    type Rejection = std::convert::Infallible;

    async fn from_request_parts(parts: &mut Parts, _: &S) -> Result<Self, Self::Rejection> {
        Ok(Bearer(
            parts
                .headers
                .get(header::AUTHORIZATION)
                .and_then(|v| v.to_str().ok())
                .and_then(|v| {
                    let (scheme, token) = v.trim().split_once(' ')?;
                    scheme
                        .eq_ignore_ascii_case("bearer")
                        .then(|| token.trim().to_owned())
                })
                .filter(|t| !t.is_empty() && t.len() <= 256),
        ))
    }
}

/// The client's key, what its per-address budgets count under (`clients::client_key`: the
/// address, or its IPv6 prefix); the unspecified address for a request that did not come
/// through the listener, as in a test that drives the router directly.
pub struct ClientIp(pub std::net::IpAddr);

impl<S: Send + Sync> FromRequestParts<S> for ClientIp {
    type Rejection = std::convert::Infallible;

    async fn from_request_parts(parts: &mut Parts, _: &S) -> Result<Self, Self::Rejection> {
        Ok(ClientIp(
            parts
                .extensions
                .get::<ConnectInfo<super::listener::Peer>>()
                .map_or(std::net::IpAddr::V4(std::net::Ipv4Addr::UNSPECIFIED), |c| {
                    c.0.key
                }),
        ))
    }
}
