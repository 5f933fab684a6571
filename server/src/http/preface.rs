//! What comes before HTTP on a connection, when `--trusted-proxy` names any proxy: a trusted
//! proxy's PROXY protocol v2 header is read (exactly its bytes, so the rest is HTTP's), and
//! the same header from any other peer is refused. It decides who the client is and nothing
//! else; the caps and the HTTP come after it, in the listener.

use std::io;
use std::net::SocketAddr;
use std::pin::Pin;
use std::task::{Context, Poll};

use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, ReadBuf};
use tokio::net::TcpStream;
use tokio::time::Instant;

use super::proxy_protocol::{self, FIXED_LEN, ProxyError, SIGNATURE, Source, Start};

/// Why a connection was closed before HTTP.
#[derive(Debug, thiserror::Error)]
pub enum Refused {
    /// A peer that is not a trusted proxy began with the PROXY signature.
    #[error("{0} sent a PROXY protocol header but is not a trusted proxy (--trusted-proxy)")]
    Untrusted(SocketAddr),
    /// A trusted proxy sent no header, or a malformed one.
    #[error("trusted proxy {0}: {1}")]
    Header(SocketAddr, ProxyError),
    /// The header (or the first bytes) did not arrive within the head deadline.
    #[error("nothing in time from {0}")]
    Timeout(SocketAddr),
    /// The peer closed or the socket failed.
    #[error("{0}: {1}")]
    Io(SocketAddr, io::Error),
}

impl Refused {
    /// Whether this is a peer speaking the wrong protocol, worth a line in the log (a silent or
    /// vanished peer is not: the head deadline drops those quietly too).
    pub fn is_protocol(&self) -> bool {
        matches!(self, Refused::Untrusted(_) | Refused::Header(..))
    }
}

/// Reads a trusted proxy's header within `deadline`: the client's address, or the peer's own
/// for a LOCAL header (the proxy's health checks).
pub async fn proxied(
    stream: &mut TcpStream,
    peer: SocketAddr,
    deadline: Instant,
) -> Result<SocketAddr, Refused> {
    let read = async {
        let mut header = [0u8; proxy_protocol::MAX_LEN];
        read_exact(stream, &mut header[..FIXED_LEN], peer).await?;
        let len = proxy_protocol::declared_len(&header[..FIXED_LEN])
            .map_err(|e| Refused::Header(peer, e))?;
        read_exact(stream, &mut header[FIXED_LEN..FIXED_LEN + len], peer).await?;
        match proxy_protocol::parse(&header[..FIXED_LEN + len]) {
            Ok(Source::Proxied(client)) => Ok(client),
            Ok(Source::Local) => Ok(peer),
            Err(e) => Err(Refused::Header(peer, e)),
        }
    };
    tokio::time::timeout_at(deadline, read)
        .await
        .map_err(|_| Refused::Timeout(peer))?
}

async fn read_exact(
    stream: &mut TcpStream,
    buf: &mut [u8],
    peer: SocketAddr,
) -> Result<(), Refused> {
    stream
        .read_exact(buf)
        .await
        .map(drop)
        .map_err(|e| Refused::Io(peer, e))
}

/// Refuses a peer that is not a trusted proxy if its first bytes are the PROXY signature,
/// which no HTTP request starts with. A peek tells almost every connection apart at the cost
/// of one system call and without consuming anything; only a peer whose first bytes so far are
/// a strict beginning of the signature (a lone `\r\n`, say) has its first 12 bytes read, and
/// then replayed to HTTP.
pub async fn unproxied(
    mut stream: TcpStream,
    peer: SocketAddr,
    deadline: Instant,
) -> Result<Prefixed, Refused> {
    let mut first = [0u8; SIGNATURE.len()];
    let n = tokio::time::timeout_at(deadline, stream.peek(&mut first))
        .await
        .map_err(|_| Refused::Timeout(peer))?
        .map_err(|e| Refused::Io(peer, e))?;
    match proxy_protocol::start(&first[..n]) {
        Start::Other => return Ok(Prefixed::new(stream)),
        Start::Signature => return Err(Refused::Untrusted(peer)),
        // An empty peek is a closed connection, which hyper will see for itself.
        Start::Undecided if n == 0 => return Ok(Prefixed::new(stream)),
        Start::Undecided => {}
    }
    tokio::time::timeout_at(deadline, read_exact(&mut stream, &mut first, peer))
        .await
        .map_err(|_| Refused::Timeout(peer))??;
    match proxy_protocol::start(&first) {
        Start::Signature => Err(Refused::Untrusted(peer)),
        _ => Ok(Prefixed {
            stream,
            replay: first,
            at: 0,
            end: first.len(),
        }),
    }
}

/// A socket with at most [`SIGNATURE`]'s length of bytes, already read from it, to be read
/// again first.
pub struct Prefixed {
    stream: TcpStream,
    replay: [u8; SIGNATURE.len()],
    at: usize,
    end: usize,
}

impl Prefixed {
    /// The socket with nothing to replay.
    pub fn new(stream: TcpStream) -> Self {
        Self {
            stream,
            replay: [0; SIGNATURE.len()],
            at: 0,
            end: 0,
        }
    }

    pub fn get_ref(&self) -> &TcpStream {
        &self.stream
    }
}

impl AsyncRead for Prefixed {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        if self.at < self.end {
            let n = (self.end - self.at).min(buf.remaining());
            let at = self.at;
            buf.put_slice(&self.replay[at..at + n]);
            self.at += n;
            return Poll::Ready(Ok(()));
        }
        Pin::new(&mut self.stream).poll_read(cx, buf)
    }
}

impl AsyncWrite for Prefixed {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.stream).poll_write(cx, buf)
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.stream).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.stream.is_write_vectored()
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.stream).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.stream).poll_shutdown(cx)
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use tokio::io::AsyncWriteExt;
    use tokio::net::TcpListener;

    use super::*;

    async fn pair() -> (TcpStream, SocketAddr, TcpStream) {
        let l = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let client = TcpStream::connect(l.local_addr().unwrap()).await.unwrap();
        let (server, peer) = l.accept().await.unwrap();
        (server, peer, client)
    }

    fn soon() -> Instant {
        Instant::now() + Duration::from_millis(300)
    }

    #[tokio::test]
    async fn a_trusted_header_is_read_exactly_and_http_follows() {
        let (mut server, peer, mut client) = pair().await;
        let mut h = SIGNATURE.to_vec();
        h.extend_from_slice(&[
            0x21, 0x11, 0, 12, 203, 0, 113, 7, 10, 0, 0, 2, 0xc7, 0x38, 0x1f, 0x90,
        ]);
        h.extend_from_slice(b"GET /");
        client.write_all(&h).await.unwrap();
        let got = proxied(&mut server, peer, soon()).await.unwrap();
        assert_eq!(got, "203.0.113.7:51000".parse().unwrap());
        let mut rest = [0u8; 5];
        server.read_exact(&mut rest).await.unwrap();
        assert_eq!(&rest, b"GET /");
    }

    #[tokio::test]
    async fn a_trusted_peer_without_a_header_or_silent_is_refused() {
        let (mut server, peer, mut client) = pair().await;
        client.write_all(b"GET /health HTTP/1.1\r\n").await.unwrap();
        let e = proxied(&mut server, peer, soon()).await.unwrap_err();
        assert!(
            matches!(e, Refused::Header(_, ProxyError::Signature)),
            "{e}"
        );
        let (mut server, peer, _client) = pair().await;
        let e = proxied(&mut server, peer, soon()).await.unwrap_err();
        assert!(matches!(e, Refused::Timeout(_)), "{e}");
    }

    #[tokio::test]
    async fn an_untrusted_header_is_refused_and_anything_else_is_replayed_whole() {
        let (server, peer, mut client) = pair().await;
        client.write_all(&SIGNATURE).await.unwrap();
        let e = unproxied(server, peer, soon()).await.err().unwrap();
        assert!(matches!(e, Refused::Untrusted(_)), "{e}");

        // The signature's first bytes, then something else: read, then given back.
        let (server, peer, mut client) = pair().await;
        client.write_all(b"\r\n").await.unwrap();
        let waiting = tokio::spawn(unproxied(server, peer, soon()));
        tokio::time::sleep(Duration::from_millis(50)).await;
        client.write_all(b"GET / HTTP/1.1\r\n").await.unwrap();
        let mut io = waiting.await.unwrap().unwrap();
        let mut got = [0u8; 18];
        io.read_exact(&mut got).await.unwrap();
        assert_eq!(&got, b"\r\nGET / HTTP/1.1\r\n");

        // A request decided on the peek is not read at all.
        let (server, peer, mut client) = pair().await;
        client.write_all(b"GET / HTTP/1.1\r\n").await.unwrap();
        let mut io = unproxied(server, peer, soon()).await.unwrap();
        let mut got = [0u8; 16];
        io.read_exact(&mut got).await.unwrap();
        assert_eq!(&got, b"GET / HTTP/1.1\r\n");
    }
}
