//! The session WebSocket: a reader and a writer per connection (docs/protocol.md).
//!
//! The writer sends `welcome`, then every event and tick state of the session; when the client
//! reads slowly it skips to the newest state (the state channel keeps a few), and a socket that
//! accepts nothing for `ws_stall` is dropped. Several queued messages go out with one flush. The
//! reader parses client messages, applies inputs to the connection's slot, and enforces the size
//! and rate limits. When either half ends the other is stopped and the slot is released.

use proto::ErrorCode;
use std::sync::Arc;
use std::time::Instant;

use axum::extract::ws::{CloseFrame, Message, Utf8Bytes, WebSocket, WebSocketUpgrade};
use axum::extract::{ConnectInfo, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::Response;
use futures_util::{SinkExt, StreamExt};
use proto::ws::{ClientMessage, ErrorMessage, Identity, PROTOCOL_VERSION, ServerMessage, Welcome};
use serde::Deserialize;
use tokio::sync::{broadcast, mpsc};
use tokio_util::sync::CancellationToken;

use super::AppState;
use super::error::{ApiError, ApiPath as Path, ApiQuery as Query};
use super::listener::Peer;
use crate::sessions::{ClaimError, Frame, SessionHandle, SlotClaim};

#[derive(Debug, Deserialize, utoipa::IntoParams)]
pub struct WsQuery {
    /// A human slot's token (from `POST /api/sessions`); absent for a spectator.
    token: Option<String>,
}

/// Opens the session's WebSocket: with `?token=` to steer that slot, without to watch.
#[utoipa::path(get, path = "/api/sessions/{id}/ws", tag = "sessions", params(("id" = String, Path), WsQuery),
    responses((status = 101, description = "WebSocket; see docs/protocol.md"), (status = 403, body = proto::api::ErrorBody),
              (status = 404, body = proto::api::ErrorBody), (status = 409, body = proto::api::ErrorBody), (status = 410, body = proto::api::ErrorBody)))]
pub async fn session_ws(
    State(app): State<AppState>,
    Path(id): Path<String>,
    Query(q): Query<WsQuery>,
    ConnectInfo(peer): ConnectInfo<Peer>,
    headers: HeaderMap,
    ws: WebSocketUpgrade,
) -> Result<Response, ApiError> {
    check_origin(&app, &headers)?;
    let slot_in_caps = admit(&app.connections, peer.0.ip(), &app.cfg)?;
    let session = app
        .sessions
        .get(&id)
        .ok_or_else(|| ApiError::not_found(format!("no live session {id}")))?;
    // An empty token is a token that opens nothing, not a request to watch.
    let claim = match q.token.as_deref() {
        None => None,
        Some(t) => Some(session.claim(t).map_err(refusal)?),
    };
    let cfg = app.cfg.clone();
    let shutdown = app.shutdown.clone();
    Ok(ws
        .max_message_size(cfg.max_ws_message)
        .max_frame_size(cfg.max_ws_message)
        // Every read zero-fills the read buffer up to this size (tungstenite's default is
        // 128 KiB): client messages are at most 4 KiB, so twice that is plenty, and it saves a
        // 128 KiB memset per message received and that much resident memory per connection.
        .read_buffer_size(READ_BUFFER)
        .on_upgrade(move |socket| async move {
            let _counted = slot_in_caps;
            connection(socket, session, claim, cfg, shutdown).await
        }))
}

/// The HTTP answer to a token that opens no slot (docs/protocol.md, section 2).
fn refusal(e: ClaimError) -> ApiError {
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
pub type Connections = super::listener::Counter;

/// Admits one more WebSocket from `ip`, or refuses it with the cap it would exceed.
fn admit(
    conns: &Arc<Connections>,
    ip: std::net::IpAddr,
    cfg: &super::HttpConfig,
) -> Result<super::listener::Admitted, ApiError> {
    use super::listener::OverCap;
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

fn check_origin(app: &AppState, headers: &HeaderMap) -> Result<(), ApiError> {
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

fn text(msg: &ServerMessage) -> Message {
    Message::Text(Utf8Bytes::from(
        serde_json::to_string(msg).unwrap_or_default(),
    ))
}

fn error(code: ErrorCode, message: impl Into<String>) -> Message {
    text(&ServerMessage::Error(ErrorMessage {
        code,
        message: message.into(),
    }))
}

fn close(code: u16, reason: &str) -> Message {
    Message::Close(Some(CloseFrame {
        code,
        reason: Utf8Bytes::from(reason.to_owned()),
    }))
}

/// The error for a client message that did not parse.
pub(crate) fn classify(text: &str, e: &proto::json::JsonError) -> Message {
    let value = match serde_json::from_str::<serde_json::Value>(text) {
        Ok(v) => v,
        // serde_json refuses numbers beyond f64 (1e999): the only way JSON can say "infinity".
        Err(j) if j.to_string().contains("number out of range") => {
            return error(
                ErrorCode::NonFinite,
                "numbers must be finite; headings are radians",
            );
        }
        Err(j) => return error(ErrorCode::Malformed, format!("not JSON: {j}")),
    };
    match value.get("type").and_then(|t| t.as_str()) {
        None => error(
            ErrorCode::Malformed,
            "a message is a JSON object with a string \"type\"; see docs/protocol.md",
        ),
        Some("input") if value.get("heading").is_some_and(|h| !h.is_number()) => error(
            ErrorCode::NonFinite,
            "heading must be a finite number of radians",
        ),
        Some(t @ ("hello" | "input" | "overlay" | "rematch")) => {
            error(ErrorCode::Malformed, format!("bad {t:?} message: {e}"))
        }
        Some(t) => error(
            ErrorCode::UnknownType,
            format!("unknown message type {t:?}; see docs/protocol.md"),
        ),
    }
}

/// Queues `m` without flushing; fails when the socket is closed or accepts nothing for `stall`.
async fn feed<S: futures_util::Sink<Message> + Unpin>(
    sink: &mut S,
    m: Message,
    stall: std::time::Duration,
) -> Result<(), ()> {
    match tokio::time::timeout(stall, sink.feed(m)).await {
        Ok(Ok(())) => Ok(()),
        _ => Err(()),
    }
}

/// Flushes what was fed; fails as [`feed`] does.
async fn flush<S: futures_util::Sink<Message> + Unpin>(
    sink: &mut S,
    stall: std::time::Duration,
) -> Result<(), ()> {
    match tokio::time::timeout(stall, sink.flush()).await {
        Ok(Ok(())) => Ok(()),
        _ => Err(()),
    }
}

/// The message for a feed frame: a state with or without the overlay, or an event.
fn frame_message(f: Frame, overlay: bool) -> Message {
    Message::Text(match f {
        Frame::State(t) if overlay => t.overlay.clone().unwrap_or_else(|| t.plain.clone()),
        Frame::State(t) => t.plain.clone(),
        Frame::Event(e) => e,
    })
}

/// Whether a read failed on the size limits: an oversized frame or message is tungstenite's
/// capacity error, inside axum's.
fn is_capacity(e: axum::Error) -> bool {
    e.into_inner()
        .downcast::<tungstenite::Error>()
        .is_ok_and(|e| matches!(*e, tungstenite::Error::Capacity(_)))
}

/// The WebSocket read buffer of a connection (see `session_ws`).
pub const READ_BUFFER: usize = 8 * 1024;

/// At most this many messages go out with one flush (a writer that keeps finding more must
/// still flush now and then).
const MAX_BATCH: usize = 64;

/// Sends `first` and whatever `ready` has without waiting (up to [`MAX_BATCH`] in all, stopping
/// after a close), then flushes once: one write to the socket per wake-up of the writer, however
/// many messages were waiting. Returns whether a close frame went out.
async fn send_batch<S: futures_util::Sink<Message> + Unpin>(
    sink: &mut S,
    first: Message,
    mut ready: impl FnMut() -> Option<Message>,
    stall: std::time::Duration,
) -> Result<bool, ()> {
    let mut next = Some(first);
    let mut sent = 0;
    let mut closing = false;
    while let Some(m) = next {
        closing = matches!(m, Message::Close(_));
        feed(sink, m, stall).await?;
        sent += 1;
        if closing || sent == MAX_BATCH {
            break;
        }
        next = ready();
    }
    flush(sink, stall).await?;
    Ok(closing)
}

async fn connection(
    socket: WebSocket,
    session: Arc<SessionHandle>,
    claim: Option<(SlotClaim, String)>,
    cfg: Arc<super::HttpConfig>,
    shutdown: CancellationToken,
) {
    let (claim, reconnect) = claim.unzip();
    let _count = session.connect(claim.is_none());
    let (mut sink, mut stream) = socket.split();
    // Cancelled by either half when it ends, and with the session (which is cancelled with the
    // server): one future for the writer to poll.
    let stop = session.closed.child_token();
    let (direct_tx, mut direct_rx) = mpsc::channel::<Message>(16);
    let overlay = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let you = match &claim {
        Some(c) => Identity::Player {
            slot: c.slot(),
            role: session.slots[c.slot()].role,
        },
        None => Identity::Spectator,
    };
    // Subscribed before the welcome reads the status: a change in between then arrives as an
    // event too (at worst twice), instead of being lost.
    let mut feed_rx = session.subscribe();
    let welcome = ServerMessage::Welcome(Box::new(Welcome {
        protocol: PROTOCOL_VERSION,
        session: session.id.clone(),
        you,
        status: session.status(),
        scenario: session.scenario.spec().clone(),
        slots: session.slot_infos(),
        dt: session.scenario.spec().dt,
        speed: session.speed,
        reconnect,
    }));
    let first_state = session.last_state();
    let ended = session.last_ended();

    let writer = {
        let stop = stop.clone();
        let overlay = overlay.clone();
        let session = session.clone();
        let cfg = cfg.clone();
        let shutdown = shutdown.clone();
        async move {
            let stall = cfg.ws_stall;
            if feed(&mut sink, text(&welcome), stall).await.is_err() {
                return;
            }
            if let Some(f) = first_state {
                let _ = feed(&mut sink, frame_message(Frame::State(f), false), stall).await;
            }
            if let Some(e) = ended {
                let _ = feed(&mut sink, Message::Text(e), stall).await;
            }
            if flush(&mut sink, stall).await.is_err() {
                return;
            }
            // The cancellation future and the ping timer are made once: making them anew for
            // every message would register with shared state each time, for every connection
            // and tick.
            let mut stopped = std::pin::pin!(stop.cancelled());
            let ping = tokio::time::sleep(cfg.ws_ping);
            let mut ping = std::pin::pin!(ping);
            // Events a lagging subscriber may have missed, to send before anything else.
            let mut resync: Vec<Utf8Bytes> = Vec::new();
            let overlay_on = || overlay.load(std::sync::atomic::Ordering::Relaxed);
            loop {
                // In this order, and no further than the first that is ready: a wake-up for a
                // state polls the feed alone.
                let first = tokio::select! {
                    biased;
                    f = feed_rx.recv() => match f {
                        Ok(f) => frame_message(f, overlay_on()),
                        // A slow reader skips to the newest state, and gets the status (and the
                        // end of the game) it may have missed.
                        Err(broadcast::error::RecvError::Lagged(_)) => {
                            resync = session.resync();
                            match resync.pop() {
                                Some(m) => Message::Text(m),
                                None => continue,
                            }
                        }
                        Err(broadcast::error::RecvError::Closed) => break,
                    },
                    // Before the direct queue: a reader that ends with the session closes that
                    // queue, and the close frame must still go out.
                    _ = &mut stopped => {
                        if shutdown.is_cancelled() {
                            close(1001, "server shutting down")
                        } else if session.closed.is_cancelled() {
                            close(1001, "session ended")
                        } else {
                            break;
                        }
                    }
                    m = direct_rx.recv() => match m { Some(m) => m, None => break },
                    _ = &mut ping => {
                        ping.as_mut().reset(tokio::time::Instant::now() + cfg.ws_ping);
                        Message::Ping(Default::default())
                    }
                };
                // Everything else already waiting goes out with the same flush.
                let ready = || loop {
                    if let Some(m) = resync.pop() {
                        return Some(Message::Text(m));
                    }
                    if let Ok(m) = direct_rx.try_recv() {
                        return Some(m);
                    }
                    return match feed_rx.try_recv() {
                        Ok(f) => Some(frame_message(f, overlay_on())),
                        Err(broadcast::error::TryRecvError::Lagged(_)) => {
                            resync = session.resync();
                            continue;
                        }
                        Err(_) => None,
                    };
                };
                match send_batch(&mut sink, first, ready, stall).await {
                    Ok(false) => {}
                    Ok(true) | Err(()) => break,
                }
            }
            stop.cancel();
        }
    };
    let writer = tokio::spawn(writer);

    // The reader: runs here.
    let mut tokens = cfg.ws_rate;
    let mut last_refill = Instant::now();
    let mut last_heard = Instant::now();
    let mut check = tokio::time::interval(std::time::Duration::from_secs(1));
    let mut overlay_on = false;
    let mut stopped = std::pin::pin!(stop.cancelled());
    loop {
        let frame = tokio::select! {
            _ = &mut stopped => break,
            _ = check.tick() => {
                if last_heard.elapsed() > cfg.ws_timeout {
                    let _ = direct_tx.send(close(1001, "no message or pong for too long")).await;
                    break;
                }
                continue;
            }
            f = stream.next() => f,
        };
        let msg = match frame {
            None => break,
            Some(Err(e)) => {
                if is_capacity(e) {
                    let _ = direct_tx
                        .send(error(
                            ErrorCode::TooLarge,
                            format!(
                                "frames and messages are limited to {} bytes",
                                cfg.max_ws_message
                            ),
                        ))
                        .await;
                    let _ = direct_tx.send(close(1009, "message too large")).await;
                }
                break;
            }
            Some(Ok(m)) => m,
        };
        last_heard = Instant::now();
        // Token bucket: `ws_rate` per second, with a burst of as many.
        let now = Instant::now();
        tokens =
            (tokens + now.duration_since(last_refill).as_secs_f64() * cfg.ws_rate).min(cfg.ws_rate);
        last_refill = now;
        if tokens < 1.0 {
            let _ = direct_tx
                .send(error(
                    ErrorCode::RateLimited,
                    format!("more than {} messages per second", cfg.ws_rate),
                ))
                .await;
            let _ = direct_tx.send(close(1008, "rate limit exceeded")).await;
            break;
        }
        tokens -= 1.0;
        let text = match msg {
            Message::Text(t) => t,
            Message::Binary(_) => {
                let _ = direct_tx.try_send(error(
                    ErrorCode::Malformed,
                    "send JSON text frames, not binary",
                ));
                continue;
            }
            Message::Close(_) => break,
            Message::Ping(_) | Message::Pong(_) => continue,
        };
        let parsed: Result<ClientMessage, _> = proto::json::from_json_str(text.as_str());
        let reply = match parsed {
            Err(e) => Some(classify(text.as_str(), &e)),
            Ok(ClientMessage::Hello { protocol }) => {
                if protocol != PROTOCOL_VERSION {
                    let _ = direct_tx
                        .send(error(
                            ErrorCode::ProtocolVersion,
                            format!(
                                "this server speaks protocol {PROTOCOL_VERSION}, not {protocol}"
                            ),
                        ))
                        .await;
                    let _ = direct_tx.send(close(1002, "protocol version")).await;
                    break;
                }
                None
            }
            Ok(ClientMessage::Input { heading }) => match &claim {
                None => Some(error(ErrorCode::NotAPlayer, "spectators cannot steer")),
                Some(_) if !heading.is_finite() => Some(error(
                    ErrorCode::NonFinite,
                    "heading must be a finite number of radians",
                )),
                Some(c) => {
                    session.set_input(c, heading);
                    None
                }
            },
            Ok(ClientMessage::Overlay { enabled }) => {
                if enabled != overlay_on {
                    overlay_on = enabled;
                    overlay.store(enabled, std::sync::atomic::Ordering::Relaxed);
                    session.want_overlay(enabled);
                }
                None
            }
            Ok(ClientMessage::Rematch {}) => match &claim {
                None => Some(error(
                    ErrorCode::NotAPlayer,
                    "spectators cannot ask for a rematch",
                )),
                Some(_) => match session.rematch().await {
                    Ok(()) => None,
                    Err(e @ crate::sessions::SessionError::RematchRate { .. }) => {
                        Some(error(ErrorCode::RateLimited, e.to_string()))
                    }
                    Err(e) => Some(error(ErrorCode::NotEnded, e.to_string())),
                },
            },
        };
        if let Some(r) = reply {
            // A client that floods us with bad messages and does not read is cut by the rate
            // limit; a full queue just drops the error.
            let _ = direct_tx.try_send(r);
        }
    }
    if overlay_on {
        session.want_overlay(false);
    }
    // Closing our sender ends the writer once it has sent what is queued (a close frame);
    // a writer stuck on a stalled socket is stopped after a second.
    drop(direct_tx);
    let mut writer = writer;
    if tokio::time::timeout(std::time::Duration::from_secs(1), &mut writer)
        .await
        .is_err()
    {
        stop.cancel();
        let _ = writer.await;
    }
    drop(claim);
}

#[cfg(test)]
mod tests {
    use std::collections::VecDeque;
    use std::pin::Pin;
    use std::task::{Context, Poll};
    use std::time::Duration;

    use super::*;

    /// A sink that records what it is fed and counts its flushes (each flush of the real sink is
    /// one write to the socket).
    #[derive(Default)]
    struct Counting {
        fed: Vec<Message>,
        flushes: usize,
    }

    impl futures_util::Sink<Message> for Counting {
        type Error = std::convert::Infallible;
        fn poll_ready(self: Pin<&mut Self>, _: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
            Poll::Ready(Ok(()))
        }
        fn start_send(mut self: Pin<&mut Self>, m: Message) -> Result<(), Self::Error> {
            self.fed.push(m);
            Ok(())
        }
        fn poll_flush(
            mut self: Pin<&mut Self>,
            _: &mut Context<'_>,
        ) -> Poll<Result<(), Self::Error>> {
            self.flushes += 1;
            Poll::Ready(Ok(()))
        }
        fn poll_close(self: Pin<&mut Self>, _: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
            Poll::Ready(Ok(()))
        }
    }

    fn texts(n: usize) -> VecDeque<Message> {
        (0..n)
            .map(|i| Message::Text(i.to_string().into()))
            .collect()
    }

    const STALL: Duration = Duration::from_secs(1);

    #[tokio::test]
    async fn the_messages_waiting_go_out_with_one_flush() {
        let mut sink = Counting::default();
        let mut waiting = texts(4);
        let closing = send_batch(&mut sink, text_of("state"), || waiting.pop_front(), STALL)
            .await
            .unwrap();
        assert!(!closing);
        assert_eq!(sink.fed.len(), 5);
        assert_eq!(sink.flushes, 1);
        // A wake-up with nothing else waiting is one message and one flush.
        send_batch(&mut sink, text_of("next"), || None, STALL)
            .await
            .unwrap();
        assert_eq!((sink.fed.len(), sink.flushes), (6, 2));
    }

    #[tokio::test]
    async fn a_batch_is_bounded_and_ends_at_a_close() {
        let mut sink = Counting::default();
        let mut waiting = texts(200);
        send_batch(&mut sink, text_of("first"), || waiting.pop_front(), STALL)
            .await
            .unwrap();
        assert_eq!((sink.fed.len(), sink.flushes), (MAX_BATCH, 1));
        assert_eq!(waiting.len(), 200 - (MAX_BATCH - 1));

        let mut sink = Counting::default();
        let mut waiting: VecDeque<Message> =
            [text_of("a"), close(1001, "bye"), text_of("after")].into();
        let closing = send_batch(&mut sink, text_of("first"), || waiting.pop_front(), STALL)
            .await
            .unwrap();
        assert!(closing);
        assert_eq!((sink.fed.len(), sink.flushes), (3, 1));
        assert_eq!(waiting.len(), 1, "nothing is sent after a close");
    }

    fn text_of(s: &str) -> Message {
        Message::Text(s.to_owned().into())
    }
}
