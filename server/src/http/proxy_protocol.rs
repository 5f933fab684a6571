//! The PROXY protocol version 2 header (HAProxy's `proxy-protocol.txt`, section 2.2), as pure
//! functions over bytes: what a trusted proxy says the client's address is, or why its header
//! is not one. It never touches a socket; `preface` reads the bytes and asks here.
//!
//! Written here rather than taken from a crate (`ppp`, `proxy-header`): we need the fixed part,
//! TCP over IPv4 and IPv6 and LOCAL, and nothing of the TLVs but their length, which is about
//! a hundred lines; a crate would bring the TLV types, version 1 and a Cargo.lock change for the
//! same result, and we would still wrap its errors in ours.

use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr};

/// The 12 bytes every version 2 header starts with. `\r\n\r\n` first: no HTTP request starts
/// so, which is what lets a server tell the header from a request by its first bytes.
pub const SIGNATURE: [u8; 12] = *b"\r\n\r\n\0\r\nQUIT\n";

/// The fixed part: the signature, version and command, family and transport, and the 2-byte
/// length of what follows.
pub const FIXED_LEN: usize = 16;

/// The longest whole header read. The spec has a sender send the header in one write and
/// notes that 536 bytes (TCP's smallest MSS over IPv4) always pass in one segment; HAProxy's
/// own header without TLVs is at most 232 bytes. Refusing a longer one keeps what a peer can
/// make us buffer before HTTP at 536 bytes, not the 64 KiB the length field could name.
pub const MAX_LEN: usize = 536;

/// What a valid header says about the connection.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    /// PROXY: the connection was relayed for this client.
    Proxied(SocketAddr),
    /// LOCAL: the proxy opened the connection itself (its health checks); the spec says to use
    /// the connection's own endpoints.
    Local,
}

/// Why bytes are not a header we accept.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ProxyError {
    /// The first 12 bytes are not the version 2 signature (plain HTTP, for one).
    #[error("no PROXY protocol v2 header (the first bytes are not its signature)")]
    Signature,
    /// A version 1 (text) header, `PROXY TCP4 ...`: the proxy says `send-proxy`, not
    /// `send-proxy-v2`.
    #[error("a PROXY protocol v1 (text) header; only v2 is read (send-proxy-v2 in HAProxy)")]
    Version1,
    /// The signature with a version other than 2 in the 13th byte's high nibble.
    #[error("PROXY protocol version {0}, not 2")]
    Version(u8),
    /// A command other than LOCAL (0) and PROXY (1).
    #[error("unknown PROXY protocol command {0}")]
    Command(u8),
    /// A PROXY command for something other than TCP over IPv4 or IPv6 (UDP, Unix sockets,
    /// UNSPEC).
    #[error(
        "unsupported PROXY protocol family and transport {0:#04x} (TCP over IPv4 or IPv6 only)"
    )]
    Family(u8),
    /// A length too short for the addresses of the family.
    #[error("PROXY protocol length {len} is too short for its addresses ({need} bytes)")]
    TooShort { len: usize, need: usize },
    /// A length that makes the whole header longer than [`MAX_LEN`].
    #[error("PROXY protocol length {0} makes the header longer than {MAX_LEN} bytes")]
    TooLong(usize),
    /// Fewer bytes than the header needs (the fixed part, or what its length says).
    #[error("the PROXY protocol header is cut short: {have} of {need} bytes")]
    Truncated { have: usize, need: usize },
}

/// Family and transport bytes we read, and the size of their addresses and ports.
const TCP4: u8 = 0x11;
const TCP6: u8 = 0x21;
const TCP4_LEN: usize = 4 + 4 + 2 + 2;
const TCP6_LEN: usize = 16 + 16 + 2 + 2;

/// Checks the fixed part (the first [`FIXED_LEN`] bytes) and returns the length of what
/// follows it, so a reader knows how much more to read before [`parse`].
pub fn declared_len(fixed: &[u8]) -> Result<usize, ProxyError> {
    if fixed.len() < FIXED_LEN {
        return Err(ProxyError::Truncated {
            have: fixed.len(),
            need: FIXED_LEN,
        });
    }
    if fixed[..SIGNATURE.len()] != SIGNATURE {
        return Err(if fixed.starts_with(b"PROXY ") {
            ProxyError::Version1
        } else {
            ProxyError::Signature
        });
    }
    let (version, command) = (fixed[12] >> 4, fixed[12] & 0x0f);
    if version != 2 {
        return Err(ProxyError::Version(version));
    }
    let len = usize::from(u16::from_be_bytes([fixed[14], fixed[15]]));
    if FIXED_LEN + len > MAX_LEN {
        return Err(ProxyError::TooLong(len));
    }
    match command {
        // LOCAL: the spec says the family and the addresses are to be ignored.
        0 => Ok(len),
        1 => {
            let need = match fixed[13] {
                TCP4 => TCP4_LEN,
                TCP6 => TCP6_LEN,
                other => return Err(ProxyError::Family(other)),
            };
            if len < need {
                return Err(ProxyError::TooShort { len, need });
            }
            Ok(len)
        }
        other => Err(ProxyError::Command(other)),
    }
}

/// Reads a whole header: the fixed part and the `declared_len` bytes after it. Bytes past the
/// header are the caller's (they belong to HTTP) and are not looked at; TLVs after the
/// addresses are skipped.
pub fn parse(header: &[u8]) -> Result<Source, ProxyError> {
    let len = declared_len(header)?;
    let need = FIXED_LEN + len;
    if header.len() < need {
        return Err(ProxyError::Truncated {
            have: header.len(),
            need,
        });
    }
    if header[12] & 0x0f == 0 {
        return Ok(Source::Local);
    }
    let a = &header[FIXED_LEN..need];
    let port = |at: usize| u16::from_be_bytes([a[at], a[at + 1]]);
    // Source address, destination address, source port, destination port.
    let source = if header[13] == TCP4 {
        let ip = Ipv4Addr::new(a[0], a[1], a[2], a[3]);
        SocketAddr::new(IpAddr::V4(ip), port(8))
    } else {
        let mut ip = [0u8; 16];
        ip.copy_from_slice(&a[..16]);
        SocketAddr::new(IpAddr::V6(Ipv6Addr::from(ip)), port(32))
    };
    Ok(Source::Proxied(source))
}

/// What the first bytes of a connection say about a PROXY header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Start {
    /// They are the signature.
    Signature,
    /// They cannot begin one (any HTTP request).
    Other,
    /// Too few to tell: every byte so far is the signature's.
    Undecided,
}

/// Whether `first`, the first bytes a peer sent, begin with the signature.
pub fn start(first: &[u8]) -> Start {
    let n = first.len().min(SIGNATURE.len());
    if first[..n] != SIGNATURE[..n] {
        Start::Other
    } else if n == SIGNATURE.len() {
        Start::Signature
    } else {
        Start::Undecided
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A header laid out by hand as section 2.2 draws it.
    fn header(ver_cmd: u8, fam: u8, block: &[u8]) -> Vec<u8> {
        let mut h = SIGNATURE.to_vec();
        h.push(ver_cmd);
        h.push(fam);
        h.extend_from_slice(&(block.len() as u16).to_be_bytes());
        h.extend_from_slice(block);
        h
    }

    fn tcp4_block() -> Vec<u8> {
        // src 203.0.113.7, dst 10.0.0.2, src port 51000, dst port 8080
        let mut b = vec![203, 0, 113, 7, 10, 0, 0, 2];
        b.extend_from_slice(&51000u16.to_be_bytes());
        b.extend_from_slice(&8080u16.to_be_bytes());
        b
    }

    #[test]
    fn a_proxied_ipv4_connection_names_its_source() {
        let h = header(0x21, 0x11, &tcp4_block());
        assert_eq!(declared_len(&h), Ok(12));
        assert_eq!(
            parse(&h),
            Ok(Source::Proxied("203.0.113.7:51000".parse().unwrap()))
        );
    }

    #[test]
    fn a_proxied_ipv6_connection_names_its_source() {
        let src: Ipv6Addr = "2001:db8:1:2::7".parse().unwrap();
        let dst: Ipv6Addr = "2001:db8::2".parse().unwrap();
        let mut b = src.octets().to_vec();
        b.extend_from_slice(&dst.octets());
        b.extend_from_slice(&443u16.to_be_bytes());
        b.extend_from_slice(&8080u16.to_be_bytes());
        let h = header(0x21, 0x21, &b);
        assert_eq!(
            parse(&h),
            Ok(Source::Proxied("[2001:db8:1:2::7]:443".parse().unwrap()))
        );
    }

    #[test]
    fn local_is_the_peer_itself_whatever_its_family() {
        // HAProxy's health checks: LOCAL, UNSPEC, no addresses.
        assert_eq!(parse(&header(0x20, 0x00, &[])), Ok(Source::Local));
        // The spec has the receiver ignore a LOCAL header's family and addresses.
        assert_eq!(parse(&header(0x20, 0x11, &tcp4_block())), Ok(Source::Local));
    }

    #[test]
    fn tlvs_after_the_addresses_are_skipped_and_what_follows_is_not_read() {
        let mut b = tcp4_block();
        // PP2_TYPE_AUTHORITY "game.example", then PP2_TYPE_UNIQUE_ID of 4 bytes.
        b.extend_from_slice(&[0x02, 0x00, 12]);
        b.extend_from_slice(b"game.example");
        b.extend_from_slice(&[0x05, 0x00, 4, 1, 2, 3, 4]);
        let mut h = header(0x21, 0x11, &b);
        assert_eq!(declared_len(&h), Ok(12 + 15 + 7));
        h.extend_from_slice(b"GET / HTTP/1.1\r\n\r\n");
        assert_eq!(
            parse(&h),
            Ok(Source::Proxied("203.0.113.7:51000".parse().unwrap()))
        );
    }

    #[test]
    fn malformed_headers_say_what_is_wrong() {
        let good = header(0x21, 0x11, &tcp4_block());
        // Truncated: in the fixed part, and in the addresses.
        assert_eq!(
            parse(&good[..10]),
            Err(ProxyError::Truncated { have: 10, need: 16 })
        );
        assert_eq!(
            parse(&good[..20]),
            Err(ProxyError::Truncated { have: 20, need: 28 })
        );
        // A wrong signature, plain HTTP, and a version 1 text header.
        let mut bad = good.clone();
        bad[6] = b'X';
        assert_eq!(parse(&bad), Err(ProxyError::Signature));
        assert_eq!(
            parse(b"GET /health HTTP/1.1\r\nHost: x\r\n\r\n"),
            Err(ProxyError::Signature)
        );
        assert_eq!(
            parse(b"PROXY TCP4 203.0.113.7 10.0.0.2 51000 8080\r\n"),
            Err(ProxyError::Version1)
        );
        // Version 1 in the binary layout, and an unknown command.
        assert_eq!(
            parse(&header(0x11, 0x11, &tcp4_block())),
            Err(ProxyError::Version(1))
        );
        assert_eq!(
            parse(&header(0x22, 0x11, &tcp4_block())),
            Err(ProxyError::Command(2))
        );
        // UDP over IPv4, a Unix socket, UNSPEC with PROXY.
        for fam in [0x12, 0x31, 0x00] {
            assert_eq!(
                parse(&header(0x21, fam, &tcp4_block())),
                Err(ProxyError::Family(fam))
            );
        }
        // A length too short for IPv4's addresses, and IPv6's given IPv4's.
        assert_eq!(
            parse(&header(0x21, 0x11, &tcp4_block()[..8])),
            Err(ProxyError::TooShort { len: 8, need: 12 })
        );
        assert_eq!(
            parse(&header(0x21, 0x21, &tcp4_block())),
            Err(ProxyError::TooShort { len: 12, need: 36 })
        );
        // Too long: refused from the fixed part alone, before anything more is read.
        let mut long = header(0x21, 0x11, &[]);
        long[14..16].copy_from_slice(&((MAX_LEN - FIXED_LEN + 1) as u16).to_be_bytes());
        assert_eq!(
            declared_len(&long),
            Err(ProxyError::TooLong(MAX_LEN - FIXED_LEN + 1))
        );
        let longest = header(0x20, 0x00, &vec![0; MAX_LEN - FIXED_LEN]);
        assert_eq!(parse(&longest), Ok(Source::Local));
    }

    #[test]
    fn the_first_bytes_tell_a_header_from_a_request() {
        assert_eq!(start(&SIGNATURE), Start::Signature);
        assert_eq!(start(&header(0x21, 0x11, &tcp4_block())), Start::Signature);
        assert_eq!(start(b"\r\n\r"), Start::Undecided);
        assert_eq!(start(b"GET / HTTP/1.1\r\n"), Start::Other);
        assert_eq!(start(b"\r\nGET / HTTP/1.1\r\n"), Start::Other);
        assert_eq!(start(b"PROXY TCP4 "), Start::Other);
    }
}
