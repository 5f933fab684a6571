//! Layers every request passes: the per-address rate limit (tower_governor), the whole-request
//! timeout, the `Content-Length` check against the route's body limit, the JSON shape of every
//! error (axum's own rejections included), `OPTIONS`, and the security headers of pages.

use proto::ErrorCode;
use std::net::{IpAddr, Ipv4Addr};
use std::sync::Arc;
use std::time::Duration;

use axum::extract::{ConnectInfo, Request};
use axum::http::{HeaderValue, Method, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use tower_governor::GovernorError;
use tower_governor::governor::GovernorConfigBuilder;
use tower_governor::key_extractor::KeyExtractor;

use super::ApiError;
use super::peer::{Peer, SECURITY_HEADERS};

/// The rate limiter's key: the client's key (`Peer::key`; a request without one, from a test
/// driving the router directly, shares one key).
#[derive(Debug, Clone, Copy)]
pub struct PeerAddress;

impl KeyExtractor for PeerAddress {
    type Key = IpAddr;

    fn extract<T>(&self, req: &axum::http::Request<T>) -> Result<IpAddr, GovernorError> {
        Ok(req
            .extensions()
            .get::<ConnectInfo<Peer>>()
            .map_or(IpAddr::V4(Ipv4Addr::UNSPECIFIED), |c| c.0.key))
    }
}

/// The per-address limit of API requests: `rate` a second with bursts of `burst`; `None` when
/// `rate` is 0 (no limit). Refusals are 429 `rate_limited` with `Retry-After`.
pub fn rate_limit(
    rate: f64,
    burst: u32,
) -> Option<
    tower_governor::GovernorLayer<
        PeerAddress,
        governor::middleware::NoOpMiddleware<governor::clock::QuantaInstant>,
        axum::body::Body,
    >,
> {
    if !(rate.is_finite() && rate > 0.0) {
        return None;
    }
    let period = Duration::from_secs_f64(1.0 / rate).max(Duration::from_nanos(1));
    let config = GovernorConfigBuilder::default()
        .period(period)
        .burst_size(burst.max(1))
        .key_extractor(PeerAddress)
        .finish()?;
    let config = Arc::new(config);
    // Forget addresses that have been quiet for a while, so the table stays bounded.
    if let Ok(rt) = tokio::runtime::Handle::try_current() {
        let limiter = Arc::downgrade(config.limiter());
        rt.spawn(async move {
            let mut every = tokio::time::interval(Duration::from_secs(60));
            loop {
                every.tick().await;
                let Some(l) = limiter.upgrade() else { break };
                l.retain_recent();
                l.shrink_to_fit();
            }
        });
    }
    let message =
        format!("more than {rate} API requests a second (bursts of {burst}) from one address");
    Some(
        tower_governor::GovernorLayer::new(config).error_handler(move |e| match e {
            GovernorError::TooManyRequests { wait_time, .. } => ApiError::new(
                StatusCode::TOO_MANY_REQUESTS,
                ErrorCode::RateLimited,
                message.clone(),
            )
            .retry_after(wait_time)
            .into_response(),
            e => ApiError::internal(e.to_string()).into_response(),
        }),
    )
}

/// Answers 408 `request_timeout` when a request (its head, its body and the handler's work)
/// takes longer than `limit` to produce an answer. WebSocket upgrades and event streams answer
/// at once, so their lifetime is not bounded here.
pub async fn request_timeout(limit: Duration, req: Request, next: Next) -> Response {
    match tokio::time::timeout(limit, next.run(req)).await {
        Ok(r) => r,
        Err(_) => {
            let mut r = ApiError::new(
                StatusCode::REQUEST_TIMEOUT,
                ErrorCode::RequestTimeout,
                format!(
                    "the request was not complete within {} s (head, body and answer)",
                    limit.as_secs_f64()
                ),
            )
            .into_response();
            r.headers_mut()
                .insert(header::CONNECTION, HeaderValue::from_static("close"));
            r
        }
    }
}

/// Answers 413 at once, from the header, when `Content-Length` exceeds twice `limit`: that
/// body is never waited for. A body declared between the limit and twice it is read up to the
/// limit and then refused by the body extractor, as one over a limit that was not declared: a
/// client still sending it would otherwise find the connection closed under it and never read
/// the answer, and reading it costs no more than a body that is taken.
pub async fn content_length(limit: usize, req: Request, next: Next) -> Response {
    let declared = req
        .headers()
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.trim().parse::<u128>().ok());
    if let Some(n) = declared
        && n > 2 * limit as u128
    {
        let mut r = ApiError::new(
            StatusCode::PAYLOAD_TOO_LARGE,
            ErrorCode::TooLarge,
            format!("the body declares {n} bytes; this endpoint accepts at most {limit}"),
        )
        .into_response();
        r.headers_mut()
            .insert(header::CONNECTION, HeaderValue::from_static("close"));
        return r;
    }
    next.run(req).await
}

/// The code of an error answer that carried none (axum's own rejections).
fn code_of(status: StatusCode) -> ErrorCode {
    match status {
        StatusCode::BAD_REQUEST => ErrorCode::BadRequest,
        StatusCode::NOT_FOUND => ErrorCode::NotFound,
        StatusCode::METHOD_NOT_ALLOWED => ErrorCode::MethodNotAllowed,
        StatusCode::PAYLOAD_TOO_LARGE => ErrorCode::TooLarge,
        StatusCode::UNSUPPORTED_MEDIA_TYPE => ErrorCode::UnsupportedMediaType,
        StatusCode::UNPROCESSABLE_ENTITY => ErrorCode::InvalidBody,
        StatusCode::REQUEST_TIMEOUT => ErrorCode::RequestTimeout,
        StatusCode::TOO_MANY_REQUESTS => ErrorCode::RateLimited,
        s if s.is_server_error() => ErrorCode::Internal,
        _ => ErrorCode::Error,
    }
}

/// Every API error is `{"code", "message"}` JSON, whoever produced it; `OPTIONS` on an API path
/// answers 204 with `Allow` listing its methods (there is no cross-origin access to grant).
pub async fn json_errors(req: Request, next: Next) -> Response {
    let api = {
        let p = req.uri().path();
        p.starts_with("/api") || p == "/health"
    };
    let options = api && req.method() == Method::OPTIONS;
    let mut req = req;
    if options {
        // Ask the router which methods the path has: no route takes TRACE, so the answer is
        // its 405 with `Allow` (or 404 for a path that does not exist), and no handler runs.
        *req.method_mut() = Method::TRACE;
    }
    let r = next.run(req).await;
    if options && r.status() == StatusCode::METHOD_NOT_ALLOWED {
        let mut allow: Vec<String> = r
            .headers()
            .get(header::ALLOW)
            .and_then(|a| a.to_str().ok())
            .unwrap_or("")
            .split(',')
            .map(|m| m.trim().to_owned())
            .filter(|m| !m.is_empty())
            .collect();
        allow.push("OPTIONS".into());
        let mut ok = StatusCode::NO_CONTENT.into_response();
        if let Ok(v) = HeaderValue::from_str(&allow.join(", ")) {
            ok.headers_mut().insert(header::ALLOW, v);
        }
        return ok;
    }
    if !api || r.status().is_success() || r.status().is_informational() {
        return r;
    }
    let is_json = r
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.starts_with("application/json"));
    if is_json {
        return r;
    }
    let (parts, body) = r.into_parts();
    // axum's rejections are short texts; read at most 4 KiB of them.
    let text = axum::body::to_bytes(body, 4096).await.unwrap_or_default();
    let text = String::from_utf8_lossy(&text).trim().to_owned();
    let message = if text.is_empty() {
        parts
            .status
            .canonical_reason()
            .unwrap_or("error")
            .to_owned()
    } else {
        text
    };
    let mut e = ApiError::new(parts.status, code_of(parts.status), message);
    if let Some(secs) = parts
        .headers
        .get(header::RETRY_AFTER)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse().ok())
    {
        e = e.retry_after(secs);
    }
    let mut out = e.into_response();
    for name in [header::ALLOW, header::CONNECTION] {
        if let Some(v) = parts.headers.get(&name) {
            out.headers_mut().insert(name, v.clone());
        }
    }
    out
}

/// Adds [`SECURITY_HEADERS`] to an answer that does not set them itself.
pub async fn security_headers(req: Request, next: Next) -> Response {
    let mut r = next.run(req).await;
    for (name, value) in SECURITY_HEADERS {
        let h = r.headers_mut();
        if !h.contains_key(*name) {
            h.insert(*name, HeaderValue::from_static(value));
        }
    }
    r
}

/// Checks the `Host` of every request before it is routed (REST, WebSocket upgrades and the
/// browser client's files alike): one that is not a host and port is refused (400 `bad_host`),
/// and, with an allow-list (`hosts`), one this server does not answer for (403
/// `host_not_allowed`).
pub async fn check_host(
    hosts: Option<Arc<super::hosts::AllowedHosts>>,
    req: Request,
    next: Next,
) -> Response {
    let host = req
        .headers()
        .get(header::HOST)
        .map(|h| h.to_str().unwrap_or("\u{fffd}"))
        .or_else(|| req.uri().authority().map(|a| a.as_str()));
    if let Some(h) = host
        && let Err(why) = super::hosts::check_authority(h)
    {
        return ApiError::new(
            StatusCode::BAD_REQUEST,
            ErrorCode::BadHost,
            format!("the Host header {h:.80?} is not a host and port: {why}"),
        )
        .into_response();
    }
    let Some(hosts) = hosts else {
        return next.run(req).await;
    };
    if hosts.allows(host) {
        return next.run(req).await;
    }
    let names = if hosts.names().is_empty() {
        "IP addresses and localhost only".to_owned()
    } else {
        format!("IP addresses, localhost and {}", hosts.names().join(", "))
    };
    ApiError::new(
        StatusCode::FORBIDDEN,
        ErrorCode::HostNotAllowed,
        format!(
            "this server does not answer for the host {:?} ({names}); an operator adds names with --allowed-host or --public-url",
            host.unwrap_or("")
        ),
    )
    .into_response()
}
