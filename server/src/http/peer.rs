//! Who a connection is, and what every answer carries: the leaf the listener (which makes a
//! [`Peer`] and writes the headers into its own refusals) and the middleware (which reads both)
//! share.

use std::net::{IpAddr, SocketAddr};

use super::clients::Clients;

/// Who is at the other end, as handlers see it (`ConnectInfo<Peer>`): the client's address
/// (the socket's, or the one a trusted proxy's header named), for logs, and the key every
/// per-address budget counts it under (`clients::client_key`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Peer {
    pub addr: SocketAddr,
    pub key: IpAddr,
}

impl Peer {
    pub fn new(addr: SocketAddr, clients: &Clients) -> Self {
        Self {
            addr,
            key: clients.key(addr.ip()),
        }
    }
}

/// The headers every answer carries: the client's pages load only their own scripts, styles
/// and images (no inline script, no CDN), talk only to this server (its WebSocket included),
/// and may not be framed.
pub const SECURITY_HEADERS: &[(&str, &str)] = &[
    (
        "content-security-policy",
        "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data: blob:; connect-src 'self'; font-src 'self'; object-src 'none'; base-uri 'none'; form-action 'self'; frame-ancestors 'none'",
    ),
    ("x-content-type-options", "nosniff"),
    ("x-frame-options", "DENY"),
    ("referrer-policy", "no-referrer"),
];
