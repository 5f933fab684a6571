//! The accepting side and the connection loop: every accepted socket is counted against a
//! global and a per-address cap (refused over it with a short JSON answer and `Retry-After`),
//! gets TCP_NODELAY, a bounded send buffer and a deadline for its first request head, and is
//! served by hyper's HTTP/1 with a timeout for every later head (which bounds how long an idle
//! keep-alive connection is held). Upgrades (WebSockets) leave the head timeouts behind. Who
//! the client is comes first: the socket's peer, or the client a trusted proxy's PROXY header
//! names (`preface`), and every cap counts under that client's key.

use std::collections::HashMap;
use std::io;
use std::net::{IpAddr, SocketAddr};
use std::pin::Pin;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};
use std::time::Duration;

use axum::Router;
use axum::extract::ConnectInfo;
use hyper_util::rt::{TokioIo, TokioTimer};
use proto::ErrorCode;
use tokio::io::{AsyncRead, AsyncWrite, AsyncWriteExt, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::time::{Instant, Sleep};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;
use tower::ServiceExt;

use super::clients::Clients;
pub use super::peer::Peer;
use super::preface::{self, Prefixed};

/// The `Retry-After` of a 429 or 503 whose cause names no wait (the connection caps here, and
/// the API's refusals).
pub const DEFAULT_RETRY_AFTER: u64 = 1;

/// SO_SNDBUF of every accepted socket.
pub const SEND_BUFFER: usize = 64 * 1024;

/// The connection limits of the listener.
#[derive(Debug, Clone, Copy)]
pub struct ConnectionLimits {
    /// TCP connections held at once, at most (HTTP and WebSocket alike).
    pub max_total: usize,
    /// TCP connections from one address, at most.
    pub max_per_address: usize,
    /// The first request head must arrive within this long.
    pub head_timeout: Duration,
    /// Between requests, a connection may sit idle (and then send the next head) this long.
    pub keepalive_timeout: Duration,
}

/// Why a connection (or a WebSocket) was not admitted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OverCap {
    /// The address already holds this many, its cap.
    Address(usize),
    /// The server already holds this many, its cap.
    Total(usize),
}

/// Connections held, in all and per address.
#[derive(Default)]
pub struct Counter {
    total: AtomicUsize,
    per_address: Mutex<HashMap<IpAddr, usize>>,
}

/// One admitted connection; frees its place when dropped.
pub struct Admitted {
    counter: Arc<Counter>,
    ip: IpAddr,
}

impl Drop for Admitted {
    fn drop(&mut self) {
        self.counter.total.fetch_sub(1, Ordering::SeqCst);
        let mut map = self
            .counter
            .per_address
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        if let Some(n) = map.get_mut(&self.ip) {
            *n -= 1;
            if *n == 0 {
                map.remove(&self.ip);
            }
        }
    }
}

impl Counter {
    /// Admits one more from `ip`, or names the cap it would exceed.
    pub fn admit(
        self: &Arc<Self>,
        ip: IpAddr,
        max_total: usize,
        max_per_address: usize,
    ) -> Result<Admitted, OverCap> {
        let mut map = self.per_address.lock().unwrap_or_else(|e| e.into_inner());
        let here = map.get(&ip).copied().unwrap_or(0);
        if here >= max_per_address {
            return Err(OverCap::Address(here));
        }
        let total = self.total.load(Ordering::SeqCst);
        if total >= max_total {
            return Err(OverCap::Total(total));
        }
        *map.entry(ip).or_insert(0) += 1;
        self.total.fetch_add(1, Ordering::SeqCst);
        Ok(Admitted {
            counter: self.clone(),
            ip,
        })
    }

    /// Connections held now.
    pub fn total(&self) -> usize {
        self.total.load(Ordering::SeqCst)
    }
}

/// The whole answer to a connection over a cap, written before the socket is closed.
fn refusal(over: OverCap, ip: IpAddr) -> Vec<u8> {
    let (status, code, message) = match over {
        OverCap::Address(n) => (
            "429 Too Many Requests",
            ErrorCode::TooManyConnectionsFromAddress,
            format!("{ip} already holds {n} connections, the most one address may open"),
        ),
        OverCap::Total(n) => (
            "503 Service Unavailable",
            ErrorCode::TooManyConnections,
            format!("the server already holds {n} connections; try again later"),
        ),
    };
    let body = serde_json::to_string(&proto::api::ErrorBody {
        code,
        message,
        owner_url: None,
    })
    .unwrap_or_default();
    let security: String = super::peer::SECURITY_HEADERS
        .iter()
        .map(|(name, value)| format!("{name}: {value}\r\n"))
        .collect();
    format!(
        "HTTP/1.1 {status}\r\ncontent-type: application/json\r\ncontent-length: {}\r\nretry-after: {}\r\n{security}connection: close\r\n\r\n{body}",
        body.len(),
        DEFAULT_RETRY_AFTER
    )
    .into_bytes()
}

fn tune(stream: &TcpStream) {
    // A state message must not wait for Nagle's algorithm.
    let _ = stream.set_nodelay(true);
    // A bounded kernel send buffer: a client that stops reading backs up into it within seconds
    // (at 100 states a second) instead of into megabytes, and is then cut off by the writer's
    // stall timeout. 64 KiB holds two seconds of states and does not slow larger answers on a
    // healthy link.
    let _ = socket2::SockRef::from(stream).set_send_buffer_size(SEND_BUFFER);
}

/// Serves `router` on `listener` until `stop` fires, then lets open connections finish their
/// current request (WebSockets are closed by their sessions) and returns once all have ended.
///
/// A peer in `clients.trusted` is a proxy: its PROXY header is read first, within the head
/// deadline, and the connection is counted and served as the client the header names. Any
/// other peer is its own client, counted at once as it is accepted; while some proxy is
/// trusted, such a peer whose first bytes are the PROXY signature is refused (one peek each).
/// With no proxy trusted nothing is read or peeked before HTTP: the path is the one without
/// the feature, plus one check of an empty replay buffer per read.
pub async fn serve(
    listener: TcpListener,
    router: Router,
    limits: ConnectionLimits,
    clients: Arc<Clients>,
    counter: Arc<Counter>,
    stop: CancellationToken,
) {
    let tracker = TaskTracker::new();
    let conns = Connections {
        router,
        limits,
        counter,
        stop: stop.clone(),
    };
    loop {
        let (stream, addr) = tokio::select! {
            _ = stop.cancelled() => break,
            r = listener.accept() => match r {
                Ok(a) => a,
                Err(e) => {
                    // Out of file descriptors and the like: back off instead of spinning.
                    tracing::warn!(error = %e, "accept failed");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            },
        };
        // The PROXY header and the first request head share one deadline.
        let deadline = Instant::now() + limits.head_timeout;
        if clients.trusts(addr.ip()) {
            tracker.spawn(
                conns
                    .clone()
                    .proxied(stream, addr, clients.clone(), deadline),
            );
            continue;
        }
        let peer = Peer::new(addr, &clients);
        // Counted here, in the order of acceptance, before any task runs.
        let admitted = match conns.count(peer) {
            Ok(a) => a,
            Err(over) => {
                tracker.spawn(refuse(stream, over, peer));
                continue;
            }
        };
        let conns = conns.clone();
        if clients.trusted.is_empty() {
            tracker.spawn(conns.serve(Prefixed::new(stream), peer, admitted, deadline));
            continue;
        }
        tracker.spawn(async move {
            match preface::unproxied(stream, addr, deadline).await {
                Ok(io) => conns.serve(io, peer, admitted, deadline).await,
                Err(e) => refused_before_http(e),
            }
        });
    }
    tracker.close();
    tracker.wait().await;
}

/// Logs a connection closed before HTTP: a peer speaking the wrong protocol at WARN (through
/// the refusals' interval, so a flood cannot flood the log), a silent or vanished one quietly,
/// as the head deadline drops those.
fn refused_before_http(e: preface::Refused) {
    if e.is_protocol() {
        crate::refusals::note(ErrorCode::ProxyHeader, &e.to_string());
    } else {
        tracing::trace!(error = %e, "connection closed before HTTP");
    }
}

/// Answers a connection over a cap and closes it. The answer fits any send buffer; a peer that
/// does not read it is dropped after a second.
async fn refuse(mut stream: TcpStream, over: OverCap, peer: Peer) {
    let _ = tokio::time::timeout(Duration::from_secs(1), async {
        stream.write_all(&refusal(over, peer.addr.ip())).await?;
        stream.shutdown().await
    })
    .await;
}

/// What serving a connection needs.
#[derive(Clone)]
struct Connections {
    router: Router,
    limits: ConnectionLimits,
    counter: Arc<Counter>,
    stop: CancellationToken,
}

impl Connections {
    /// Counts a connection of `peer` against the caps, or notes the refusal and names the cap.
    fn count(&self, peer: Peer) -> Result<Admitted, OverCap> {
        self.counter
            .admit(peer.key, self.limits.max_total, self.limits.max_per_address)
            .inspect_err(|over| {
                crate::refusals::note(
                    match over {
                        OverCap::Address(_) => ErrorCode::TooManyConnectionsFromAddress,
                        OverCap::Total(_) => ErrorCode::TooManyConnections,
                    },
                    &peer.addr.ip().to_string(),
                );
            })
    }

    /// A trusted proxy's connection: its PROXY header, then the caps and HTTP as the client
    /// the header names. Counted only once it is known whom for, so that the caps see the
    /// client and not the proxy; only a trusted proxy's connections wait uncounted so, each
    /// for the head deadline at most.
    async fn proxied(
        self,
        mut stream: TcpStream,
        addr: SocketAddr,
        clients: Arc<Clients>,
        deadline: Instant,
    ) {
        let client = match preface::proxied(&mut stream, addr, deadline).await {
            Ok(client) => client,
            Err(e) => return refused_before_http(e),
        };
        let peer = Peer::new(client, &clients);
        match self.count(peer) {
            Ok(admitted) => {
                self.serve(Prefixed::new(stream), peer, admitted, deadline)
                    .await
            }
            Err(over) => refuse(stream, over, peer).await,
        }
    }

    /// Serves HTTP/1 on an admitted connection until it ends or `stop` fires (then its
    /// current request is finished).
    async fn serve(self, io: Prefixed, peer: Peer, admitted: Admitted, deadline: Instant) {
        let _admitted = admitted;
        tune(io.get_ref());
        let io = TokioIo::new(HeadDeadline::new(io, deadline));
        let router = self.router;
        let service = hyper::service::service_fn(move |mut req: hyper::Request<_>| {
            req.extensions_mut().insert(ConnectInfo(peer));
            router.clone().oneshot(req.map(axum::body::Body::new))
        });
        let conn = hyper::server::conn::http1::Builder::new()
            .timer(TokioTimer::new())
            .header_read_timeout(self.limits.keepalive_timeout)
            .keep_alive(true)
            .serve_connection(io, service)
            .with_upgrades();
        let mut conn = std::pin::pin!(conn);
        tokio::select! {
            r = conn.as_mut() => {
                if let Err(e) = r {
                    tracing::trace!(error = %e, "connection ended");
                }
                return;
            }
            _ = self.stop.cancelled() => conn.as_mut().graceful_shutdown(),
        }
        let _ = conn.await;
    }
}

/// A stream that fails its reads with `TimedOut` unless the first request head (up to the
/// blank line) arrives before the deadline; after that it is a plain stream.
pub struct HeadDeadline {
    inner: Prefixed,
    deadline: Option<Pin<Box<Sleep>>>,
    /// How much of "\r\n\r\n" the bytes read so far end with.
    matched: usize,
}

impl HeadDeadline {
    fn new(inner: Prefixed, deadline: Instant) -> Self {
        Self {
            inner,
            deadline: Some(Box::pin(tokio::time::sleep_until(deadline))),
            matched: 0,
        }
    }

    fn scan(&mut self, bytes: &[u8]) {
        const END: &[u8] = b"\r\n\r\n";
        for &b in bytes {
            self.matched = if b == END[self.matched] {
                self.matched + 1
            } else if b == b'\r' {
                1
            } else {
                0
            };
            if self.matched == END.len() {
                self.deadline = None;
                return;
            }
        }
    }
}

impl AsyncRead for HeadDeadline {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let before = buf.filled().len();
        let r = Pin::new(&mut self.inner).poll_read(cx, buf);
        if self.deadline.is_none() {
            return r;
        }
        if let Poll::Ready(Ok(())) = &r {
            let new = buf.filled()[before..].to_vec();
            self.scan(&new);
            return r;
        }
        if let Some(d) = self.deadline.as_mut()
            && d.as_mut().poll(cx).is_ready()
        {
            return Poll::Ready(Err(io::Error::new(
                io::ErrorKind::TimedOut,
                "no complete request head in time",
            )));
        }
        r
    }
}

impl AsyncWrite for HeadDeadline {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.inner).poll_write(cx, buf)
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.inner).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.inner.is_write_vectored()
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_shutdown(cx)
    }
}

#[cfg(test)]
mod tests {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};

    use super::*;

    async fn accepted(head_timeout: Duration) -> (HeadDeadline, TcpStream) {
        let inner = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = inner.local_addr().unwrap();
        let client = TcpStream::connect(addr).await.unwrap();
        let (stream, peer) = inner.accept().await.unwrap();
        assert_eq!(peer, client.local_addr().unwrap());
        tune(&stream);
        (
            HeadDeadline::new(Prefixed::new(stream), Instant::now() + head_timeout),
            client,
        )
    }

    #[test]
    fn the_counter_refuses_over_each_cap_and_frees_places_on_drop() {
        let c = Arc::new(Counter::default());
        let a: IpAddr = "127.0.0.1".parse().unwrap();
        let b: IpAddr = "127.0.0.2".parse().unwrap();
        let x = c.admit(a, 3, 2).unwrap();
        let _y = c.admit(a, 3, 2).unwrap();
        assert_eq!(c.admit(a, 3, 2).err(), Some(OverCap::Address(2)));
        let _z = c.admit(b, 3, 2).unwrap();
        assert_eq!(c.admit(b, 3, 2).err(), Some(OverCap::Total(3)));
        drop(x);
        assert_eq!(c.total(), 2);
        assert!(c.admit(a, 3, 2).is_ok());
    }

    #[test]
    fn a_refusal_is_a_whole_http_answer_with_json_and_retry_after() {
        let r =
            String::from_utf8(refusal(OverCap::Total(7), "127.0.0.1".parse().unwrap())).unwrap();
        let (head, body) = r.split_once("\r\n\r\n").unwrap();
        assert!(head.starts_with("HTTP/1.1 503 "), "{head}");
        assert!(head.contains("retry-after: 1"), "{head}");
        assert!(head.contains(&format!("content-length: {}", body.len())));
        let e: proto::api::ErrorBody = serde_json::from_str(body).unwrap();
        assert_eq!(e.code, "too_many_connections");
    }

    #[tokio::test]
    async fn every_accepted_socket_has_nodelay_and_a_bounded_send_buffer() {
        let (io, _client) = accepted(Duration::from_secs(5)).await;
        assert!(io.inner.get_ref().nodelay().unwrap(), "TCP_NODELAY is set");
        // Linux reports twice the size asked for (it counts its bookkeeping).
        let sndbuf = socket2::SockRef::from(io.inner.get_ref())
            .send_buffer_size()
            .unwrap();
        assert!(
            (SEND_BUFFER..=2 * SEND_BUFFER).contains(&sndbuf),
            "SO_SNDBUF {sndbuf}"
        );
    }

    #[tokio::test]
    async fn a_request_head_that_does_not_arrive_in_time_fails_the_read() {
        let (mut io, mut client) = accepted(Duration::from_millis(200)).await;
        let partial = b"GET / HTTP/1.1\r\nHost: x\r\n";
        client.write_all(partial).await.unwrap();
        let mut buf = [0u8; 64];
        io.read_exact(&mut buf[..partial.len()]).await.unwrap();
        let e = io.read(&mut buf).await.unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::TimedOut);
    }

    #[tokio::test]
    async fn after_a_complete_head_the_deadline_is_gone() {
        let (mut io, mut client) = accepted(Duration::from_millis(100)).await;
        // The blank line split across writes, and a lone '\r' before it, still end the head.
        let (a, b) = (b"GET / HTTP/1.1\r\nA: \r", b"\r\n\r\n");
        client.write_all(a).await.unwrap();
        let mut buf = [0u8; 64];
        io.read_exact(&mut buf[..a.len()]).await.unwrap();
        client.write_all(b).await.unwrap();
        io.read_exact(&mut buf[..b.len()]).await.unwrap();
        tokio::time::sleep(Duration::from_millis(200)).await;
        client.write_all(b"body").await.unwrap();
        assert_eq!(io.read(&mut buf).await.unwrap(), 4);
    }
}
