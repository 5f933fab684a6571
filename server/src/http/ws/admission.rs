//! Who may open a session WebSocket: the origin, the connection caps (in all and per address)
//! and the slot tokens, each refusal an HTTP answer to the upgrade with its JSON error.

use std::sync::Arc;

use axum::http::{HeaderMap, StatusCode, header};
use proto::ErrorCode;

use super::super::AppState;
use super::super::error::ApiError;
use crate::sessions::ClaimError;

/// The HTTP answer to a token that opens no slot (docs/protocol.md, section 2).
pub(super) fn refusal(e: ClaimError) -> ApiError {
    match e {
        ClaimError::Unknown => ApiError::new(
            StatusCode::FORBIDDEN,
            ErrorCode::BadToken,
            "this token controls no slot of this session",
        ),
        ClaimError::Used { slot } => ApiError::new(
            StatusCode::FORBIDDEN,
            ErrorCode::TokenUsed,
            format!(
                "this token opened slot {slot} once already; reconnect with the `reconnect` token of your latest `welcome`"
            ),
        ),
        ClaimError::Expired { slot, window } => ApiError::new(
            StatusCode::GONE,
            ErrorCode::TokenExpired,
            format!(
                "slot {slot} was given up: its connection closed more than {} s ago",
                window.as_secs()
            ),
        ),
        ClaimError::Taken { slot } => ApiError::new(
            StatusCode::CONFLICT,
            ErrorCode::SlotTaken,
            format!(
                "slot {slot} is controlled by another connection; it is free again when that one closes"
            ),
        ),
    }
}

/// Open WebSocket connections, in all and per address (beside the listener's count of every
/// connection: WebSockets have caps of their own).
pub type Connections = super::super::listener::Counter;

/// Admits one more WebSocket from `ip`, or refuses it with the cap it would exceed.
pub(super) fn admit(
    conns: &Arc<Connections>,
    ip: std::net::IpAddr,
    cfg: &super::super::HttpConfig,
) -> Result<crate::http::listener::Admitted, ApiError> {
    use super::super::listener::OverCap;
    conns
        .admit(ip, cfg.max_connections, cfg.max_connections_per_address)
        .map_err(|over| match over {
            OverCap::Address(here) => ApiError::new(
                StatusCode::TOO_MANY_REQUESTS,
                ErrorCode::TooManyConnectionsFromAddress,
                format!(
                    "{ip} already has {here} WebSocket connections, the most one address may open"
                ),
            ),
            OverCap::Total(total) => ApiError::new(
                StatusCode::SERVICE_UNAVAILABLE,
                ErrorCode::TooManyConnections,
                format!("the server already holds {total} WebSocket connections; try again later"),
            ),
        })
}

pub(super) fn check_origin(app: &AppState, headers: &HeaderMap) -> Result<(), ApiError> {
    let Some(origin) = headers.get(header::ORIGIN).and_then(|o| o.to_str().ok()) else {
        return Ok(());
    };
    let allowed = &app.cfg.allowed_origins;
    if allowed
        .iter()
        .any(|a| a == "*" || a.eq_ignore_ascii_case(origin))
    {
        return Ok(());
    }
    // A page served by this very server is always allowed.
    let host = headers
        .get(header::HOST)
        .and_then(|h| h.to_str().ok())
        .unwrap_or("");
    let same = origin
        .strip_prefix("http://")
        .or_else(|| origin.strip_prefix("https://"))
        .is_some_and(|o| o.eq_ignore_ascii_case(host));
    if same {
        return Ok(());
    }
    Err(ApiError::new(
        StatusCode::FORBIDDEN,
        ErrorCode::OriginNotAllowed,
        format!("WebSocket connections from {origin} are not allowed"),
    ))
}
