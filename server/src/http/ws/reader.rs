//! The reading half of a session WebSocket: decodes client messages, applies them to the
//! connection's slot, and enforces the size limit, the rate limit (a pure [`TokenBucket`]) and
//! the silence timeout.

use std::sync::Arc;
use std::time::Instant;

use axum::extract::ws::{Message, WebSocket};
use futures_util::StreamExt;
use futures_util::stream::SplitStream;
use proto::ErrorCode;
use proto::ws::{ClientMessage, ClientMessageType, PROTOCOLS};
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;

use super::{close, error};
use crate::budget::TokenBucket;
use crate::sessions::{SessionHandle, SlotClaim, View};

/// What a client message asks of the connection.
enum Reply {
    /// Nothing to send.
    Nothing,
    /// An answer; the connection stays open.
    Answer(Message),
    /// An error, then closing.
    Close(Message, Message),
}

/// The reader's state.
pub(super) struct Reader<'a> {
    pub session: &'a Arc<SessionHandle>,
    pub claim: Option<&'a SlotClaim>,
    /// The view as the writer reads it.
    pub view_bits: &'a std::sync::atomic::AtomicU8,
    pub cfg: &'a super::super::HttpConfig,
    pub direct_tx: &'a mpsc::Sender<Message>,
    /// How this connection wants its states: the protocol's format, the overlay.
    pub view: View,
}

impl Reader<'_> {
    /// Reads until the client closes, breaks a limit, falls silent, or `stop` fires.
    pub async fn run(&mut self, stream: &mut SplitStream<WebSocket>, stop: &CancellationToken) {
        let rate = self.cfg.ws_rate;
        let mut bucket = TokenBucket::new(rate, rate, Instant::now());
        let mut last_heard = Instant::now();
        let mut check = tokio::time::interval(std::time::Duration::from_secs(1));
        let mut stopped = std::pin::pin!(stop.cancelled());
        loop {
            let frame = tokio::select! {
                _ = &mut stopped => break,
                _ = check.tick() => {
                    if last_heard.elapsed() > self.cfg.ws_timeout {
                        let _ = self.direct_tx.send(close(1001, "no message or pong for too long")).await;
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
                        let limit = self.cfg.max_ws_message;
                        let m = format!("frames and messages are limited to {limit} bytes");
                        let _ = self.direct_tx.send(error(ErrorCode::TooLarge, m)).await;
                        let _ = self.direct_tx.send(close(1009, "message too large")).await;
                    }
                    break;
                }
                Some(Ok(m)) => m,
            };
            last_heard = Instant::now();
            if bucket.take(last_heard).is_err() {
                let m = format!("more than {rate} messages per second");
                let _ = self.direct_tx.send(error(ErrorCode::RateLimited, m)).await;
                let _ = self
                    .direct_tx
                    .send(close(1008, "rate limit exceeded"))
                    .await;
                break;
            }
            let reply = match msg {
                Message::Text(t) => self.dispatch(t.as_str()).await,
                Message::Binary(_) => Reply::Answer(error(
                    ErrorCode::Malformed,
                    "send JSON text frames, not binary",
                )),
                Message::Close(_) => break,
                Message::Ping(_) | Message::Pong(_) => continue,
            };
            match reply {
                Reply::Nothing => {}
                // A client that floods us with bad messages and does not read is cut by the
                // rate limit; a full queue just drops the answer.
                Reply::Answer(m) => {
                    let _ = self.direct_tx.try_send(m);
                }
                Reply::Close(e, c) => {
                    let _ = self.direct_tx.send(e).await;
                    let _ = self.direct_tx.send(c).await;
                    break;
                }
            }
        }
        self.set_view(View::default());
    }

    /// From the next tick on, states go out as `v`.
    fn set_view(&mut self, v: View) {
        self.session.change_view(self.view, v);
        self.view_bits
            .store(v.bits(), std::sync::atomic::Ordering::Relaxed);
        self.view = v;
    }

    /// What one text frame asks for.
    async fn dispatch(&mut self, text: &str) -> Reply {
        let parsed: Result<ClientMessage, _> = proto::json::from_json_str(text);
        match parsed {
            Err(e) => Reply::Answer(classify(text, &e)),
            Ok(ClientMessage::Hello { protocol }) if !PROTOCOLS.contains(&protocol) => {
                let [a, b] = PROTOCOLS;
                Reply::Close(
                    error(
                        ErrorCode::ProtocolVersion,
                        format!("this server speaks protocols {a} and {b}, not {protocol}"),
                    ),
                    close(1002, "protocol version"),
                )
            }
            Ok(ClientMessage::Hello { protocol }) => {
                self.set_view(View {
                    binary: protocol == 2,
                    ..self.view
                });
                Reply::Nothing
            }
            Ok(ClientMessage::Input { heading }) => match self.claim {
                None => Reply::Answer(error(ErrorCode::NotAPlayer, "spectators cannot steer")),
                Some(_) if !heading.is_finite() => Reply::Answer(error(
                    ErrorCode::NonFinite,
                    "heading must be a finite number of radians",
                )),
                Some(c) => {
                    self.session.set_input(c, heading);
                    Reply::Nothing
                }
            },
            Ok(ClientMessage::Overlay { enabled }) => {
                self.set_view(View {
                    overlay: enabled,
                    ..self.view
                });
                Reply::Nothing
            }
            Ok(ClientMessage::Rematch {}) => match self.claim {
                None => Reply::Answer(error(
                    ErrorCode::NotAPlayer,
                    "spectators cannot ask for a rematch",
                )),
                Some(_) => match self.session.rematch().await {
                    Ok(()) => Reply::Nothing,
                    // The same code as REST's for the same mistake (`SessionError` is mapped
                    // once, in http/error.rs).
                    Err(e) => {
                        let answer = super::super::error::ApiError::from(e);
                        Reply::Answer(error(answer.code, answer.message))
                    }
                },
            },
        }
    }
}

/// Whether a read failed on the size limits: an oversized frame or message is tungstenite's
/// capacity error, inside axum's.
fn is_capacity(e: axum::Error) -> bool {
    e.into_inner()
        .downcast::<tungstenite::Error>()
        .is_ok_and(|e| matches!(*e, tungstenite::Error::Capacity(_)))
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
    let Some(word) = value.get("type").and_then(|t| t.as_str()) else {
        return error(
            ErrorCode::Malformed,
            "a message is a JSON object with a string \"type\"; see docs/protocol.md",
        );
    };
    match ClientMessageType::of(word) {
        Some(ClientMessageType::Input) if value.get("heading").is_some_and(|h| !h.is_number()) => {
            error(
                ErrorCode::NonFinite,
                "heading must be a finite number of radians",
            )
        }
        Some(_) => error(ErrorCode::Malformed, format!("bad {word:?} message: {e}")),
        None => error(
            ErrorCode::UnknownType,
            format!("unknown message type {word:?}; see docs/protocol.md"),
        ),
    }
}
