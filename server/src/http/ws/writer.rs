//! The writing half of a session WebSocket: the welcome, then every event and tick state of
//! the session. A slow reader skips to the newest state (and is resent what it may have missed);
//! everything already waiting goes out with one flush; a socket that accepts nothing for
//! `ws_stall` is dropped; a ping every `ws_ping`.

use std::sync::Arc;
use std::time::Duration;

use axum::extract::ws::{Message, Utf8Bytes};
use futures_util::SinkExt;
use tokio::sync::{broadcast, mpsc};
use tokio_util::sync::CancellationToken;

use super::close;
use crate::sessions::{Frame, SessionHandle, View};

/// What a new connection is sent first.
pub(super) struct Greeting {
    pub welcome: Utf8Bytes,
    pub first_state: Option<Arc<crate::sessions::TickFrame>>,
    pub ended: Option<Utf8Bytes>,
}

/// The writer's channels and signals.
pub(super) struct Wiring {
    pub session: Arc<SessionHandle>,
    pub feed_rx: broadcast::Receiver<Frame>,
    pub direct_rx: mpsc::Receiver<Message>,
    /// The connection's [`View`], by its bits.
    pub view: Arc<std::sync::atomic::AtomicU8>,
    /// Cancelled by either half when it ends, and with the session.
    pub stop: CancellationToken,
    pub shutdown: CancellationToken,
    pub ping: Duration,
    pub stall: Duration,
}

/// Runs the writer until the socket fails, a close frame went out, or `stop` fires.
pub(super) async fn run<S: futures_util::Sink<Message> + Unpin>(
    mut sink: S,
    greeting: Greeting,
    w: Wiring,
) {
    if greet(&mut sink, greeting, w.stall).await.is_ok() {
        stream(&mut sink, w).await;
    }
}

async fn greet<S: futures_util::Sink<Message> + Unpin>(
    sink: &mut S,
    g: Greeting,
    stall: Duration,
) -> Result<(), ()> {
    feed(sink, Message::Text(g.welcome), stall).await?;
    if let Some(f) = g.first_state {
        let _ = feed(sink, frame_message(Frame::State(f), View::default()), stall).await;
    }
    if let Some(e) = g.ended {
        let _ = feed(sink, Message::Text(e), stall).await;
    }
    flush(sink, stall).await
}

async fn stream<S: futures_util::Sink<Message> + Unpin>(sink: &mut S, w: Wiring) {
    let Wiring {
        session,
        mut feed_rx,
        mut direct_rx,
        view,
        stop,
        shutdown,
        ping,
        stall,
    } = w;
    // The cancellation future and the ping timer are made once: making them anew for every
    // message would register with shared state each time, for every connection and tick.
    let mut stopped = std::pin::pin!(stop.cancelled());
    let mut ping_timer = std::pin::pin!(tokio::time::sleep(ping));
    // Events a lagging subscriber may have missed, to send before anything else.
    let mut resync: Vec<Utf8Bytes> = Vec::new();
    // Handles fetched once per connection: counting is then one atomic add.
    let dropped = metrics::counter!("territory_states_dropped_total");
    let sent_total = metrics::counter!("territory_ws_messages_sent_total");
    let view_now = || View::from_bits(view.load(std::sync::atomic::Ordering::Relaxed));
    loop {
        // In this order, and no further than the first that is ready: a wake-up for a state
        // polls the feed alone.
        let first = tokio::select! {
            biased;
            f = feed_rx.recv() => match f {
                Ok(f) => frame_message(f, view_now()),
                // A slow reader skips to the newest state, and gets the status (and the end of
                // the game) it may have missed.
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    dropped.increment(n);
                    resync = session.resync();
                    match resync.pop() {
                        Some(m) => Message::Text(m),
                        None => continue,
                    }
                }
                Err(broadcast::error::RecvError::Closed) => break,
            },
            // Before the direct queue: a reader that ends with the session closes that queue,
            // and the close frame must still go out.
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
            _ = &mut ping_timer => {
                ping_timer.as_mut().reset(tokio::time::Instant::now() + ping);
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
                Ok(f) => Some(frame_message(f, view_now())),
                Err(broadcast::error::TryRecvError::Lagged(n)) => {
                    dropped.increment(n);
                    resync = session.resync();
                    continue;
                }
                Err(_) => None,
            };
        };
        match send_batch(sink, first, ready, stall).await {
            Ok((false, n)) => sent_total.increment(n),
            Ok((true, _)) | Err(()) => break,
        }
    }
    stop.cancel();
}

/// Queues `m` without flushing; fails when the socket is closed or accepts nothing for `stall`.
async fn feed<S: futures_util::Sink<Message> + Unpin>(
    sink: &mut S,
    m: Message,
    stall: Duration,
) -> Result<(), ()> {
    match tokio::time::timeout(stall, sink.feed(m)).await {
        Ok(Ok(())) => Ok(()),
        _ => Err(()),
    }
}

/// Flushes what was fed; fails as [`feed`] does.
async fn flush<S: futures_util::Sink<Message> + Unpin>(
    sink: &mut S,
    stall: Duration,
) -> Result<(), ()> {
    match tokio::time::timeout(stall, sink.flush()).await {
        Ok(Ok(())) => Ok(()),
        _ => Err(()),
    }
}

/// The message for a feed frame: a state as the connection's view wants it, or an event. A state
/// encoded before the view changed (at most the tick in flight) goes out as plain JSON, which
/// every client reads.
fn frame_message(f: Frame, view: View) -> Message {
    let t = match f {
        Frame::State(t) => t,
        Frame::Event(e) => return Message::Text(e),
    };
    let wanted = match (view.binary, view.overlay) {
        (false, false) => None,
        (false, true) => t.overlay.clone().map(Message::Text),
        (true, false) => t.binary.clone().map(Message::Binary),
        (true, true) => t.binary_overlay.clone().map(Message::Binary),
    };
    wanted.unwrap_or_else(|| Message::Text(t.plain.clone()))
}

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
    stall: Duration,
) -> Result<(bool, u64), ()> {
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
    Ok((closing, sent as u64))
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
        let (closing, sent) =
            send_batch(&mut sink, text_of("state"), || waiting.pop_front(), STALL)
                .await
                .unwrap();
        assert!(!closing);
        assert_eq!(sent, 5);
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
        let (closing, _) = send_batch(&mut sink, text_of("first"), || waiting.pop_front(), STALL)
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
