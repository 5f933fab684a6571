//! The accepting side: TCP_NODELAY on every socket, and a deadline for the request head so a
//! client that connects and then sends nothing (or dribbles its headers) is dropped.

use std::io;
use std::net::SocketAddr;
use std::pin::Pin;
use std::task::{Context, Poll};
use std::time::Duration;

use axum::extract::connect_info::Connected;
use axum::serve::IncomingStream;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::time::Sleep;

/// SO_SNDBUF of every accepted socket.
pub const SEND_BUFFER: usize = 64 * 1024;

/// A TCP listener whose connections must send a complete request head within `head_timeout`.
pub struct TimedListener {
    inner: TcpListener,
    head_timeout: Duration,
}

impl TimedListener {
    pub fn new(inner: TcpListener, head_timeout: Duration) -> Self {
        Self {
            inner,
            head_timeout,
        }
    }
}

impl axum::serve::Listener for TimedListener {
    type Io = HeadDeadline;
    type Addr = SocketAddr;

    async fn accept(&mut self) -> (Self::Io, Self::Addr) {
        loop {
            match self.inner.accept().await {
                Ok((stream, addr)) => {
                    // A state message must not wait for Nagle's algorithm.
                    let _ = stream.set_nodelay(true);
                    // A bounded kernel send buffer: a client that stops reading backs up into it
                    // within seconds (at 100 states a second) instead of into megabytes, and is
                    // then cut off by the writer's stall timeout. 64 KiB holds two seconds of
                    // states and does not slow larger answers on a healthy link.
                    let _ = socket2::SockRef::from(&stream).set_send_buffer_size(SEND_BUFFER);
                    return (HeadDeadline::new(stream, self.head_timeout), addr);
                }
                Err(e) => {
                    // Out of file descriptors and the like: back off instead of spinning.
                    tracing::warn!(error = %e, "accept failed");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                }
            }
        }
    }

    fn local_addr(&self) -> io::Result<Self::Addr> {
        self.inner.local_addr()
    }
}

/// The peer's address, as handlers see it (`ConnectInfo<Peer>`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Peer(pub SocketAddr);

impl Connected<IncomingStream<'_, TimedListener>> for Peer {
    fn connect_info(stream: IncomingStream<'_, TimedListener>) -> Self {
        Peer(*stream.remote_addr())
    }
}

/// A stream that fails its reads with `TimedOut` unless the first request head (up to the
/// blank line) arrives before the deadline; after that it is a plain stream.
pub struct HeadDeadline {
    inner: TcpStream,
    deadline: Option<Pin<Box<Sleep>>>,
    /// How much of "\r\n\r\n" the bytes read so far end with.
    matched: usize,
}

impl HeadDeadline {
    fn new(inner: TcpStream, timeout: Duration) -> Self {
        Self {
            inner,
            deadline: Some(Box::pin(tokio::time::sleep(timeout))),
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
    use axum::serve::Listener;
    use tokio::io::{AsyncReadExt, AsyncWriteExt};

    use super::*;

    async fn accepted(head_timeout: Duration) -> (HeadDeadline, TcpStream) {
        let inner = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = inner.local_addr().unwrap();
        let mut listener = TimedListener::new(inner, head_timeout);
        let client = TcpStream::connect(addr).await.unwrap();
        let (io, peer) = listener.accept().await;
        assert_eq!(peer, client.local_addr().unwrap());
        (io, client)
    }

    #[tokio::test]
    async fn every_accepted_socket_has_nodelay_and_a_bounded_send_buffer() {
        let (io, _client) = accepted(Duration::from_secs(5)).await;
        assert!(io.inner.nodelay().unwrap(), "TCP_NODELAY is set");
        // Linux reports twice the size asked for (it counts its bookkeeping).
        let sndbuf = socket2::SockRef::from(&io.inner)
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
