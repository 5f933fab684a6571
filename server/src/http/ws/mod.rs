//! The session WebSocket (docs/protocol.md): admission ([`admission`]: origin, caps, tokens),
//! then a reader ([`reader`]) and a writer ([`writer`]) per connection. When either half ends
//! the other is stopped and the slot is released.

mod admission;
pub(crate) use admission::elsewhere;
mod reader;
mod writer;

use std::sync::Arc;

use axum::extract::ws::{CloseFrame, Message, Utf8Bytes, WebSocket, WebSocketUpgrade};
use axum::extract::{ConnectInfo, State};
use axum::http::HeaderMap;
use axum::response::Response;
use futures_util::StreamExt;
use proto::ErrorCode;
use proto::ws::{ErrorMessage, Identity, ServerMessage};
use serde::Deserialize;
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;

pub use admission::Connections;
#[cfg(test)]
pub(crate) use reader::classify;

use super::AppState;
use super::error::{ApiError, ApiPath as Path, ApiQuery as Query};
use super::listener::Peer;
use crate::sessions::{SessionHandle, SlotClaim, View};

#[derive(Debug, Deserialize, utoipa::IntoParams)]
pub struct WsQuery {
    /// A human slot's token (from `POST /api/sessions`); absent for a spectator.
    token: Option<String>,
}

/// Opens the session's WebSocket: with `?token=` to steer that slot, without to watch.
#[utoipa::path(get, path = "/api/sessions/{id}/ws", tag = "sessions", params(("id" = String, Path), WsQuery),
    responses((status = 101, description = "WebSocket; see docs/protocol.md"), (status = 403, body = proto::api::ErrorBody),
              (status = 404, body = proto::api::ErrorBody), (status = 409, body = proto::api::ErrorBody), (status = 410, body = proto::api::ErrorBody),
              (status = 421, body = proto::api::ErrorBody, description = "`wrong_node`: the session lives on the node at `owner_url`")))]
pub async fn session_ws(
    State(app): State<AppState>,
    Path(id): Path<String>,
    Query(q): Query<WsQuery>,
    ConnectInfo(peer): ConnectInfo<Peer>,
    headers: HeaderMap,
    ws: WebSocketUpgrade,
) -> Result<Response, ApiError> {
    admission::check_origin(&app, &headers)?;
    // Not here: it may be a session handed to this node a moment ago, not yet adopted.
    let found = match app.sessions.get(&id) {
        Some(s) => Some(s),
        None => app.sessions.adopt_now(&id).await,
    };
    let Some(session) = found else {
        return Err(admission::elsewhere(&app, &id).await);
    };
    let slot_in_caps = admission::admit(&app.connections, peer.key, &app.cfg)?;
    // An empty token is a token that opens nothing, not a request to watch.
    let claim = match q.token.as_deref() {
        None => None,
        Some(t) => Some(session.claim(t).map_err(admission::refusal)?),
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

pub(super) fn text(msg: &ServerMessage) -> Message {
    Message::Text(Utf8Bytes::from(
        serde_json::to_string(msg).unwrap_or_default(),
    ))
}

pub(super) fn error(code: ErrorCode, message: impl Into<String>) -> Message {
    text(&ServerMessage::Error(ErrorMessage {
        code,
        message: message.into(),
    }))
}

pub(super) fn close(code: u16, reason: &str) -> Message {
    Message::Close(Some(CloseFrame {
        code,
        reason: Utf8Bytes::from(reason.to_owned()),
    }))
}

/// The WebSocket read buffer of a connection (see `session_ws`).
pub const READ_BUFFER: usize = 8 * 1024;

async fn connection(
    socket: WebSocket,
    session: Arc<SessionHandle>,
    claim: Option<(SlotClaim, String)>,
    cfg: Arc<super::HttpConfig>,
    shutdown: CancellationToken,
) {
    let (claim, reconnect) = claim.unzip();
    let _count = session.connect(claim.is_none());
    let (sink, mut stream) = socket.split();
    // Cancelled by either half when it ends, and with the session (which is cancelled with the
    // server): one future for the writer to poll.
    let stop = session.closed.child_token();
    let (direct_tx, direct_rx) = mpsc::channel::<Message>(16);
    // The socket's sending half, shared by the session's shard and the writer task; the reader
    // sets its view.
    let outlet = Arc::new(writer::SocketOutlet::new(View::default().bits()));
    let you = match &claim {
        Some(c) => Identity::Player {
            slot: c.slot(),
            role: session.slots[c.slot()].role,
        },
        None => Identity::Spectator,
    };
    // Attached before the welcome reads the status: a change in between then arrives as an
    // event too (at worst twice), instead of being lost. It waits in the outlet until the
    // welcome is out.
    let attached = session.attach(outlet.clone());
    let greeting = writer::Greeting {
        welcome: crate::sessions::welcome(&session, you, reconnect.clone()),
        resumed: session.resumed(),
        first_state: session.last_state(),
        ended: session.last_ended(),
    };
    let mut writer = tokio::spawn(writer::run(
        sink,
        greeting,
        writer::Wiring {
            session: session.clone(),
            outlet: outlet.clone(),
            direct_rx,
            stop: stop.clone(),
            shutdown,
            ping: cfg.ws_ping,
            stall: cfg.ws_stall,
            reconnect,
        },
    ));
    reader::Reader {
        session: &session,
        claim: claim.as_ref(),
        view_bits: &outlet.view,
        cfg: &cfg,
        direct_tx: &direct_tx,
        view: View::default(),
    }
    .run(&mut stream, &stop)
    .await;
    // Closing our sender ends the writer once it has sent what is queued (a close frame);
    // a writer stuck on a stalled socket is stopped after a second.
    drop(direct_tx);
    let closed = match tokio::time::timeout(std::time::Duration::from_secs(1), &mut writer).await {
        Ok(r) => r.unwrap_or(false),
        Err(_) => {
            stop.cancel();
            let _ = writer.await;
            false
        }
    };
    if closed {
        await_close_reply(&mut stream).await;
    }
    drop(attached);
    drop(claim);
}

/// The closing handshake: after our close frame, what the client still sends is read (and
/// dropped) until its close frame answers, for at most a second. A socket dropped with unread
/// input is reset, and a reset makes the client's kernel (or a proxy in between) throw away
/// what had not been read yet: the `moved` and the close frame before it.
async fn await_close_reply(stream: &mut futures_util::stream::SplitStream<WebSocket>) {
    let _ = tokio::time::timeout(std::time::Duration::from_secs(1), async {
        while let Some(Ok(m)) = stream.next().await {
            if matches!(m, Message::Close(_)) {
                break;
            }
        }
    })
    .await;
}
