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

/// The answer to a request (an upgrade, a delete, a slot save, a rematch) for a session this
/// node does not hold: 421 `wrong_node` with the owner's URL when another node publishes it
/// (browsers do not follow redirects on upgrades), 410 once it is lost, else 404.
pub(crate) async fn elsewhere(app: &AppState, id: &str) -> ApiError {
    let missing = || ApiError::not_found(format!("no live session {id}"));
    match app.storage.session(id).await {
        Ok(Some((row, false))) if row.info.node != app.sessions.node().name => {
            ApiError::wrong_node(id, &row.info.node, &row.url)
        }
        Ok(Some((row, true))) if row.info.node != app.sessions.node().name => ApiError::new(
            StatusCode::GONE,
            ErrorCode::NotFound,
            format!(
                "session {id} was lost: its node {} stopped renewing it",
                row.info.node
            ),
        ),
        Ok(_) => missing(),
        Err(e) => e.into(),
    }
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
    // So is a page served through this node's public address (a proxy in front of it).
    let public = &app.sessions.node().public_url;
    let public_origin = public.find("://").map(|k| match public[k + 3..].find('/') {
        Some(e) => &public[..k + 3 + e],
        None => public.as_str(),
    });
    if same || public_origin.is_some_and(|p| p.eq_ignore_ascii_case(origin)) {
        return Ok(());
    }
    Err(ApiError::new(
        StatusCode::FORBIDDEN,
        ErrorCode::OriginNotAllowed,
        format!("WebSocket connections from {origin} are not allowed"),
    ))
}
