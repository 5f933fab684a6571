//! The writing half of a session WebSocket: the welcome, then every event and tick state of
//! the session, the reader's answers and a ping every `ws_ping`.
//!
//! The session's shard writes each state and event straight to the socket
//! ([`SocketOutlet::deliver`]): one write, and no task woken, when the socket takes it at once.
//! When it does not (a slow reader, the reader half holding the socket for a moment, the
//! writer task busy with the welcome, a ping or an answer), the frame waits in the outlet's
//! queue, which keeps the newest state only, and the writer task sends what waits before it
//! hands the socket back. A queue that overflows with events is dropped and replaced by a resync
//! (the status, and the end of the game). Everything waiting goes out with one flush; a socket
//! that accepts nothing for `ws_stall` is dropped.

use std::collections::VecDeque;
use std::pin::Pin;
use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};
use std::time::Duration;

use axum::extract::ws::{Message, Utf8Bytes, WebSocket};
use futures_util::stream::SplitSink;
use futures_util::{Sink, SinkExt};
use tokio::sync::{Notify, mpsc};
use tokio_util::sync::CancellationToken;

use super::close;
use crate::sessions::{Frame, Outlet, SessionHandle, View};

/// What a new connection is sent first.
pub(super) struct Greeting {
    pub welcome: Utf8Bytes,
    /// A resumed session's `resumed`, right after the welcome.
    pub resumed: Option<Utf8Bytes>,
    pub first_state: Option<Arc<crate::sessions::TickFrame>>,
    pub ended: Option<Utf8Bytes>,
}

/// The writer's channels and signals.
pub(super) struct Wiring {
    pub session: Arc<SessionHandle>,
    pub outlet: Arc<SocketOutlet>,
    pub direct_rx: mpsc::Receiver<Message>,
    /// Cancelled by either half when it ends, and with the session.
    pub stop: CancellationToken,
    pub shutdown: CancellationToken,
    pub ping: Duration,
    pub stall: Duration,
    /// A player's token for its slot, for the `moved` of a session handed over.
    pub reconnect: Option<String>,
}

type WsSink = SplitSink<WebSocket, Message>;

/// At most this many frames wait for a connection's writer task; past it the waiting events are
/// dropped for a resync.
const QUEUE: usize = 32;

/// A connection's outlet: the socket's sending half, shared by the session's shard (which writes
/// when the socket takes a frame at once) and the connection's writer task (which takes the sink
/// out whenever it has to wait).
pub(super) struct SocketOutlet {
    inner: Mutex<Inner>,
    /// The connection's [`View`], by its bits: the reader sets it.
    pub view: AtomicU8,
    /// Wakes the writer task: the shard queued a frame it could not write, or the socket failed.
    wake: Notify,
    sent: metrics::Counter,
    dropped: metrics::Counter,
    /// Writes the shard could not start (the socket not ready) or finish (the flush would
    /// wait), handed to the writer task.
    handovers_ready: metrics::Counter,
    handovers_flush: metrics::Counter,
}

struct Inner {
    /// The sink while the shard may write to it; `None` while the writer task holds it.
    sink: Option<WsSink>,
    /// The shard could not finish a write: the writer task takes over (and the shard queues).
    handover: bool,
    /// Frames for the writer task to send, in order; at most one state, the newest.
    queued: VecDeque<Frame>,
    /// Events were dropped from the queue: the status (and the game's end) go out first.
    resync: bool,
    /// The socket failed, or a close frame went out: nothing more is written.
    done: bool,
}

impl SocketOutlet {
    /// An outlet whose sink the writer task holds (it sends the welcome first).
    pub(super) fn new(view: u8) -> Self {
        Self {
            inner: Mutex::new(Inner {
                sink: None,
                handover: false,
                queued: VecDeque::new(),
                resync: false,
                done: false,
            }),
            view: AtomicU8::new(view),
            wake: Notify::new(),
            sent: metrics::counter!("territory_ws_messages_sent_total"),
            dropped: metrics::counter!("territory_states_dropped_total"),
            handovers_ready: metrics::counter!("territory_ws_handovers_total", "at" => "ready"),
            handovers_flush: metrics::counter!("territory_ws_handovers_total", "at" => "flush"),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn view(&self) -> View {
        View::from_bits(self.view.load(Ordering::Relaxed))
    }

    /// Queues `f` for the writer task: a state replaces the state waiting, if any.
    fn queue(&self, g: &mut Inner, f: Frame) {
        if matches!(f, Frame::State(_))
            && let Some(k) = g.queued.iter().position(|q| matches!(q, Frame::State(_)))
        {
            g.queued.remove(k);
            self.dropped.increment(1);
        }
        g.queued.push_back(f);
        if g.queued.len() > QUEUE {
            g.queued.retain(|q| matches!(q, Frame::State(_)));
            g.resync = true;
        }
    }

    /// The writer task takes the sink, to send and wait; `None` once the outlet is done.
    fn take(&self) -> Option<WsSink> {
        let mut g = self.lock();
        if g.done {
            return None;
        }
        g.handover = false;
        g.sink.take()
    }

    /// What waits, to send before the sink goes back: the resync first, then the queue.
    fn waiting(&self, session: &SessionHandle) -> Vec<Message> {
        let (resync, queued) = {
            let mut g = self.lock();
            (std::mem::take(&mut g.resync), std::mem::take(&mut g.queued))
        };
        // No other lock is taken while the outlet's is held: the session's snapshot is read
        // after it is released.
        let mut out = Vec::new();
        if resync {
            out.extend(session.resync().into_iter().rev().map(Message::Text));
        }
        let view = self.view();
        out.extend(queued.into_iter().map(|f| frame_message(f, view)));
        out
    }

    /// Gives the sink back to the shard, unless frames arrived meanwhile (then they are returned,
    /// and the sink stays with the writer task).
    fn give_back(
        &self,
        sink: WsSink,
        session: &SessionHandle,
    ) -> Result<(), (WsSink, Vec<Message>)> {
        let mut g = self.lock();
        if g.done {
            return Ok(());
        }
        if g.resync || !g.queued.is_empty() {
            drop(g);
            return Err((sink, self.waiting(session)));
        }
        g.sink = Some(sink);
        Ok(())
    }

    /// Nothing more goes out (the writer ends); the sink, if the shard holds it, is dropped.
    fn finish(&self) {
        let mut g = self.lock();
        g.done = true;
        g.sink = None;
        g.queued.clear();
    }

    /// Ends the outlet from the shard's side after a failed write, and tells the writer task.
    fn fail(&self, g: &mut Inner) {
        g.done = true;
        self.wake.notify_one();
    }
}

impl Outlet for SocketOutlet {
    fn deliver(&self, f: &Frame) {
        let mut guard = self.lock();
        let g = &mut *guard;
        if g.done {
            return;
        }
        if g.handover || g.sink.is_none() {
            self.queue(g, f.clone());
            return;
        }
        let view = self.view();
        let Some(sink) = g.sink.as_mut() else { return };
        // Never waits: whatever would wait is the writer task's (woken below), which polls the
        // sink again with its own waker.
        let mut cx = Context::from_waker(futures_util::task::noop_waker_ref());
        let mut sink = Pin::new(sink);
        match sink.as_mut().poll_ready(&mut cx) {
            Poll::Ready(Ok(())) => {}
            Poll::Ready(Err(_)) => return self.fail(g),
            Poll::Pending => {
                g.handover = true;
                self.handovers_ready.increment(1);
                self.queue(g, f.clone());
                self.wake.notify_one();
                return;
            }
        }
        if sink
            .as_mut()
            .start_send(frame_message(f.clone(), view))
            .is_err()
        {
            return self.fail(g);
        }
        self.sent.increment(1);
        match sink.poll_flush(&mut cx) {
            Poll::Ready(Ok(())) => {}
            Poll::Ready(Err(_)) => self.fail(g),
            Poll::Pending => {
                g.handover = true;
                self.handovers_flush.increment(1);
                self.wake.notify_one();
            }
        }
    }
}

/// Runs the writer until the socket fails, a close frame went out, or `stop` fires. Returns
/// whether a close frame went out (the client's answer is then awaited).
pub(super) async fn run(mut sink: WsSink, greeting: Greeting, w: Wiring) -> bool {
    let (outlet, stop) = (w.outlet.clone(), w.stop.clone());
    let closed = greet(&mut sink, greeting, w.stall).await.is_ok() && stream(sink, w).await;
    outlet.finish();
    stop.cancel();
    closed
}

async fn greet(sink: &mut WsSink, g: Greeting, stall: Duration) -> Result<(), ()> {
    feed(sink, Message::Text(g.welcome), stall).await?;
    if let Some(r) = g.resumed {
        feed(sink, Message::Text(r), stall).await?;
    }
    if let Some(f) = g.first_state {
        let _ = feed(sink, frame_message(Frame::State(f), View::default()), stall).await;
    }
    if let Some(e) = g.ended {
        let _ = feed(sink, Message::Text(e), stall).await;
    }
    flush(sink, stall).await
}

async fn stream(sink: WsSink, w: Wiring) -> bool {
    let Wiring {
        session,
        outlet,
        mut direct_rx,
        stop,
        shutdown,
        ping,
        stall,
        reconnect,
    } = w;
    // The cancellation future and the ping timer are made once: making them anew for every
    // message would register with shared state each time, for every connection.
    let mut stopped = std::pin::pin!(stop.cancelled());
    let mut ping_timer = std::pin::pin!(tokio::time::sleep(ping));
    // The sink goes to the shard once what waited meanwhile is out.
    let mut held = Some(sink);
    loop {
        if let Some(sink) = held.take() {
            match outlet.give_back(sink, &session) {
                Ok(()) => {}
                Err((mut sink, waiting)) => {
                    match send_all(&outlet, &mut sink, waiting, stall).await {
                        Ok(false) => held = Some(sink),
                        Ok(true) => return true,
                        Err(()) => return false,
                    }
                    continue;
                }
            }
        }
        let first: Vec<Message> = tokio::select! {
            biased;
            _ = &mut stopped => match ending(&session, &shutdown, reconnect.clone()) {
                Some(last) => last,
                None => return false,
            },
            // Before the direct queue: a reader that ends with the session closes that queue,
            // and the close frame must still go out.
            m = direct_rx.recv() => match m { Some(m) => vec![m], None => return false },
            _ = outlet.wake.notified() => Vec::new(),
            _ = &mut ping_timer => {
                ping_timer.as_mut().reset(tokio::time::Instant::now() + ping);
                vec![Message::Ping(Default::default())]
            }
        };
        let Some(mut sink) = outlet.take() else {
            return false;
        };
        // The shard's write that could not finish, then this message and everything waiting.
        let mut batch: Vec<Message> = first;
        while let Ok(m) = direct_rx.try_recv() {
            batch.push(m);
        }
        batch.extend(outlet.waiting(&session));
        match send_all(&outlet, &mut sink, batch, stall).await {
            Ok(false) => held = Some(sink),
            Ok(true) => return true,
            Err(()) => return false,
        }
    }
}

/// The last messages of a connection whose session or server stops: a session handed over is
/// `moved` (where it goes on, with the player's token) and closed with 1012 (service restart);
/// otherwise 1001. `None` when the connection itself ended.
fn ending(
    session: &SessionHandle,
    shutdown: &CancellationToken,
    reconnect: Option<String>,
) -> Option<Vec<Message>> {
    if let Some(url) = session.moved_to() {
        let moved = crate::sessions::moved(url, reconnect);
        return Some(vec![Message::Text(moved), close(1012, "session moved")]);
    }
    if shutdown.is_cancelled() {
        Some(vec![close(1001, "server shutting down")])
    } else if session.closed.is_cancelled() {
        Some(vec![close(1001, "session ended")])
    } else {
        None
    }
}

/// Sends `batch` (stopping after a close) and flushes once, waiting at most `stall` for the
/// socket each time. Returns whether a close frame went out.
async fn send_all(
    outlet: &SocketOutlet,
    sink: &mut WsSink,
    batch: Vec<Message>,
    stall: Duration,
) -> Result<bool, ()> {
    let mut closing = false;
    for m in batch {
        closing = matches!(m, Message::Close(_));
        feed(sink, m, stall).await?;
        outlet.sent.increment(1);
        if closing {
            break;
        }
    }
    flush(sink, stall).await?;
    Ok(closing)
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
    wanted.unwrap_or_else(|| Message::Text(t.plain()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sessions::TickFrame;

    fn state(k: u32) -> Frame {
        Frame::State(Arc::new(TickFrame::from_plain(Utf8Bytes::from(format!(
            "state {k}"
        )))))
    }

    fn event(k: u32) -> Frame {
        Frame::Event(Utf8Bytes::from(format!("event {k}")))
    }

    fn queued(o: &SocketOutlet) -> Vec<String> {
        o.lock()
            .queued
            .iter()
            .map(|f| match f {
                Frame::State(t) => t.plain().to_string(),
                Frame::Event(e) => e.to_string(),
            })
            .collect()
    }

    /// While the writer task holds the sink, frames wait in order, with the newest state only.
    #[test]
    fn a_waiting_connection_keeps_every_event_and_the_newest_state() {
        let o = SocketOutlet::new(0);
        for f in [state(1), event(1), state(2), event(2), state(3)] {
            o.deliver(&f);
        }
        assert_eq!(queued(&o), ["event 1", "event 2", "state 3"]);
        assert!(!o.lock().resync);
    }

    /// Past the queue's bound the events go and a resync takes their place; the state stays.
    #[test]
    fn an_overflowing_queue_is_resynchronised() {
        let o = SocketOutlet::new(0);
        o.deliver(&state(1));
        for k in 0..QUEUE as u32 {
            o.deliver(&event(k));
        }
        assert_eq!(queued(&o), ["state 1"]);
        assert!(o.lock().resync);
    }

    /// A finished outlet takes nothing more.
    #[test]
    fn a_finished_outlet_drops_what_it_is_handed() {
        let o = SocketOutlet::new(0);
        o.finish();
        o.deliver(&state(1));
        assert!(queued(&o).is_empty());
        assert!(o.take().is_none());
    }
}
