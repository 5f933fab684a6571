//! Who a client is, as pure rules: which peers are trusted proxies (whose PROXY header names
//! the client), and the key every per-address budget counts under (an IPv4 address whole, an
//! IPv6 address by its prefix, a v4-mapped IPv6 address as the IPv4 address). It never sees a
//! socket; the listener asks here.
//!
//! A CIDR is a small type of our own rather than `ipnet`'s: parsing and `contains` are a few
//! lines, and the server does not otherwise depend on `ipnet`.

use std::fmt;
use std::net::{IpAddr, Ipv4Addr, Ipv6Addr};
use std::str::FromStr;

/// The IPv6 prefix a client's key keeps by default: a /64 is what one subscriber gets, and
/// holds 2^64 addresses that one machine may use in turn.
pub const DEFAULT_IPV6_PREFIX: u8 = 64;

/// A network, `address/prefix`, with no host bits set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Cidr {
    net: IpAddr,
    prefix: u8,
}

/// Why a `--trusted-proxy` value is not a network.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CidrError {
    /// Not `address` or `address/prefix`.
    #[error("{0:?} is not an IP address or a network such as 10.0.0.0/8 or fd00::/8")]
    Syntax(String),
    /// A prefix over the family's bits.
    #[error("{value:?}: the prefix must be at most {max}")]
    Prefix { value: String, max: u8 },
    /// Host bits set, which more often means a mistyped network than a wish for it.
    #[error("{value:?} has host bits set; the network is {net}")]
    HostBits { value: String, net: Cidr },
}

impl FromStr for Cidr {
    type Err = CidrError;

    /// `10.0.0.0/8`, `fd00::/8`, or a bare address (all its bits).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let s = s.trim();
        let (addr, prefix) = s.split_once('/').unwrap_or((s, ""));
        let ip: IpAddr = addr.parse().map_err(|_| CidrError::Syntax(s.to_owned()))?;
        let ip = canonical(ip);
        let max = bits(ip);
        let prefix = if prefix.is_empty() && !s.contains('/') {
            max
        } else {
            prefix
                .parse::<u8>()
                .map_err(|_| CidrError::Syntax(s.to_owned()))?
        };
        if prefix > max {
            return Err(CidrError::Prefix {
                value: s.to_owned(),
                max,
            });
        }
        let net = Cidr {
            net: truncate(ip, prefix),
            prefix,
        };
        if net.net != ip {
            return Err(CidrError::HostBits {
                value: s.to_owned(),
                net,
            });
        }
        Ok(net)
    }
}

impl fmt::Display for Cidr {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.net, self.prefix)
    }
}

impl Cidr {
    /// Whether `ip` is in the network (a v4-mapped IPv6 address as its IPv4 address).
    pub fn contains(&self, ip: IpAddr) -> bool {
        let ip = canonical(ip);
        bits(ip) == bits(self.net) && truncate(ip, self.prefix) == self.net
    }
}

/// Who a client is: the trusted proxies and the IPv6 prefix of a key.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Clients {
    /// Peers whose connections start with a PROXY protocol v2 header naming the client;
    /// empty: none (every peer is its own client, and nobody may send a header).
    pub trusted: Vec<Cidr>,
    /// How many leading bits of an IPv6 address a key keeps (0..=128).
    pub ipv6_prefix: u8,
}

impl Default for Clients {
    fn default() -> Self {
        Self {
            trusted: vec![],
            ipv6_prefix: DEFAULT_IPV6_PREFIX,
        }
    }
}

impl Clients {
    /// Whether the peer at `ip` is a trusted proxy.
    pub fn trusts(&self, ip: IpAddr) -> bool {
        self.trusted.iter().any(|c| c.contains(ip))
    }

    /// The key of the client at `ip`.
    pub fn key(&self, ip: IpAddr) -> IpAddr {
        client_key(ip, self.ipv6_prefix)
    }
}

/// The key every per-address budget counts `ip` under: an IPv4 address whole (a v4-mapped
/// IPv6 address is one), an IPv6 address with all but its first `ipv6_prefix` bits zeroed, so
/// that one machine cannot take a fresh budget with each address of its /64.
pub fn client_key(ip: IpAddr, ipv6_prefix: u8) -> IpAddr {
    match canonical(ip) {
        v4 @ IpAddr::V4(_) => v4,
        v6 => truncate(v6, ipv6_prefix.min(128)),
    }
}

/// `::ffff:a.b.c.d` as `a.b.c.d`: a dual-stack socket reports IPv4 clients so.
fn canonical(ip: IpAddr) -> IpAddr {
    match ip {
        IpAddr::V6(v6) => v6.to_ipv4_mapped().map_or(IpAddr::V6(v6), IpAddr::V4),
        v4 => v4,
    }
}

fn bits(ip: IpAddr) -> u8 {
    if ip.is_ipv4() { 32 } else { 128 }
}

/// `ip` with every bit after the first `prefix` zeroed.
fn truncate(ip: IpAddr, prefix: u8) -> IpAddr {
    match ip {
        IpAddr::V4(v4) => {
            let mask = u32::MAX.checked_shl(32 - u32::from(prefix)).unwrap_or(0);
            IpAddr::V4(Ipv4Addr::from(u32::from(v4) & mask))
        }
        IpAddr::V6(v6) => {
            let mask = u128::MAX.checked_shl(128 - u32::from(prefix)).unwrap_or(0);
            IpAddr::V6(Ipv6Addr::from(u128::from(v6) & mask))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ip(s: &str) -> IpAddr {
        s.parse().unwrap()
    }

    #[test]
    fn one_64_is_one_client_two_are_two() {
        let a = client_key(ip("2001:db8:0:1::1"), 64);
        let b = client_key(ip("2001:db8:0:1:ffff:ffff:ffff:ffff"), 64);
        let c = client_key(ip("2001:db8:0:2::1"), 64);
        assert_eq!(a, b);
        assert_eq!(a, ip("2001:db8:0:1::"));
        assert_ne!(a, c);
        // The prefix is the operator's: /128 keeps every address apart, /0 makes one client.
        assert_ne!(
            client_key(ip("2001:db8::1"), 128),
            client_key(ip("2001:db8::2"), 128)
        );
        assert_eq!(client_key(ip("2001:db8::1"), 0), ip("::"));
    }

    #[test]
    fn ipv4_is_whole_and_mapped_ipv4_is_ipv4() {
        assert_eq!(client_key(ip("203.0.113.7"), 64), ip("203.0.113.7"));
        assert_ne!(
            client_key(ip("203.0.113.7"), 64),
            client_key(ip("203.0.113.8"), 64)
        );
        assert_eq!(client_key(ip("::ffff:203.0.113.7"), 64), ip("203.0.113.7"));
        assert_eq!(client_key(ip("::ffff:203.0.113.7"), 0), ip("203.0.113.7"));
    }

    #[test]
    fn networks_parse_and_contain() {
        let lo: Cidr = "127.0.0.1/32".parse().unwrap();
        assert!(lo.contains(ip("127.0.0.1")));
        assert!(!lo.contains(ip("127.0.0.2")));
        assert!(lo.contains(ip("::ffff:127.0.0.1")));
        let net: Cidr = " 10.244.0.0/16".parse().unwrap();
        assert_eq!(net.to_string(), "10.244.0.0/16");
        assert!(net.contains(ip("10.244.3.9")));
        assert!(!net.contains(ip("10.245.0.1")));
        assert!(!net.contains(ip("::a:f4:0:1")), "families do not mix");
        let v6: Cidr = "fd00::/8".parse().unwrap();
        assert!(v6.contains(ip("fd12:3456::1")));
        assert!(!v6.contains(ip("fe80::1")));
        let one: Cidr = "::1".parse().unwrap();
        assert_eq!(one.to_string(), "::1/128");
        let all: Cidr = "0.0.0.0/0".parse().unwrap();
        assert!(all.contains(ip("198.51.100.1")));
    }

    #[test]
    fn what_is_not_a_network_is_refused_with_the_reason() {
        assert!(matches!(
            "10.0.0.0/".parse::<Cidr>(),
            Err(CidrError::Syntax(_))
        ));
        assert!(matches!(
            "haproxy".parse::<Cidr>(),
            Err(CidrError::Syntax(_))
        ));
        assert!(matches!(
            "10.0.0.0/33".parse::<Cidr>(),
            Err(CidrError::Prefix { max: 32, .. })
        ));
        assert!(matches!(
            "fd00::/129".parse::<Cidr>(),
            Err(CidrError::Prefix { max: 128, .. })
        ));
        let e = "10.244.1.1/16".parse::<Cidr>().unwrap_err();
        assert_eq!(
            e.to_string(),
            "\"10.244.1.1/16\" has host bits set; the network is 10.244.0.0/16"
        );
    }

    #[test]
    fn only_peers_in_a_trusted_network_are_trusted() {
        let c = Clients {
            trusted: vec!["127.0.0.1/32".parse().unwrap(), "fd00::/8".parse().unwrap()],
            ..Clients::default()
        };
        assert!(c.trusts(ip("127.0.0.1")));
        assert!(c.trusts(ip("fd00::5")));
        assert!(!c.trusts(ip("127.0.0.2")));
        assert!(!Clients::default().trusts(ip("127.0.0.1")));
        assert_eq!(c.key(ip("2001:db8:0:1::9")), ip("2001:db8:0:1::"));
    }
}
