//! `ApiError`: every failure of the API as a status code and a JSON body with a machine-readable
//! code and a message a person can act on; and `ApiJson`, the body extractor that reports
//! malformed bodies that way, naming the field at fault.

use axum::extract::{FromRequest, Request};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use proto::api::ErrorBody;
use serde::de::DeserializeOwned;

use crate::jobs::JobError;
use crate::sessions::SessionError;
use crate::storage::StorageError;

/// An error answer.
#[derive(Debug, Clone)]
pub struct ApiError {
    pub status: StatusCode,
    pub code: &'static str,
    pub message: String,
}

impl ApiError {
    pub fn new(status: StatusCode, code: &'static str, message: impl Into<String>) -> Self {
        Self {
            status,
            code,
            message: message.into(),
        }
    }

    pub fn not_found(message: impl Into<String>) -> Self {
        Self::new(StatusCode::NOT_FOUND, "not_found", message)
    }

    pub fn bad_request(message: impl Into<String>) -> Self {
        Self::new(StatusCode::BAD_REQUEST, "bad_request", message)
    }

    pub fn internal(message: impl Into<String>) -> Self {
        Self::new(StatusCode::INTERNAL_SERVER_ERROR, "internal", message)
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        if self.status.is_server_error() {
            tracing::error!(code = self.code, message = %self.message, "request failed");
        }
        (
            self.status,
            axum::Json(ErrorBody {
                code: self.code.to_owned(),
                message: self.message,
            }),
        )
            .into_response()
    }
}

impl From<StorageError> for ApiError {
    fn from(e: StorageError) -> Self {
        Self::internal(format!("storage failed: {e}"))
    }
}

impl From<SessionError> for ApiError {
    fn from(e: SessionError) -> Self {
        let msg = e.to_string();
        match e {
            SessionError::InvalidSlots(_) => {
                Self::new(StatusCode::BAD_REQUEST, "invalid_slots", msg)
            }
            SessionError::UnknownPolicy(_) => Self::not_found(msg),
            SessionError::PolicyMismatch { .. } => {
                Self::new(StatusCode::BAD_REQUEST, "policy_mismatch", msg)
            }
            SessionError::Full(_) => {
                Self::new(StatusCode::SERVICE_UNAVAILABLE, "too_many_sessions", msg)
            }
            SessionError::Gone => Self::not_found(msg),
            SessionError::NotFacl(_) => Self::new(StatusCode::CONFLICT, "not_facl", msg),
            SessionError::NoSlot(_) => Self::not_found(msg),
            SessionError::Storage(s) => s.into(),
        }
    }
}

impl From<JobError> for ApiError {
    fn from(e: JobError) -> Self {
        let msg = e.to_string();
        match e {
            JobError::Invalid(_) => Self::new(StatusCode::BAD_REQUEST, "invalid_job", msg),
            JobError::Scenario(_) => Self::new(StatusCode::BAD_REQUEST, "invalid_scenario", msg),
            JobError::QueueFull(_) => Self::new(StatusCode::TOO_MANY_REQUESTS, "queue_full", msg),
            JobError::NotFound(_) | JobError::UnknownPolicy(_) => Self::not_found(msg),
            JobError::Final(..) => Self::new(StatusCode::CONFLICT, "job_final", msg),
            JobError::Storage(s) => s.into(),
        }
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
                "unsupported_media_type",
                "send the body as JSON with Content-Type: application/json",
            ));
        }
        let bytes = axum::body::Bytes::from_request(req, state)
            .await
            .map_err(|e| {
                if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
                    ApiError::new(
                        StatusCode::PAYLOAD_TOO_LARGE,
                        "too_large",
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
                        "malformed_json",
                        format!("the body is not valid JSON: {}", e.message),
                    ))
                } else {
                    Err(ApiError::new(
                        StatusCode::UNPROCESSABLE_ENTITY,
                        "invalid_body",
                        e.to_string(),
                    ))
                }
            }
        }
    }
}
