//! The `Host` allow-list, against DNS rebinding: a page of another site whose name an attacker
//! points at this server's address sends its own name as `Host`, and is refused here, before
//! routing, for REST and WebSocket alike. A browser sends the name of the URL it loads, so a
//! URL with an IP literal is not rebinding and is always answered, and so is `localhost`. Before
//! the list, the header must be a host and port at all ([`check_authority`]): a server that
//! answers any host still refuses `[::1` or `localhost:99999`. Pure rules: the middleware that
//! applies them is in `middleware.rs`.

/// Host names (without port) this server answers besides IP literals and `localhost`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AllowedHosts {
    names: Vec<String>,
}

impl AllowedHosts {
    /// From `--allowed-host` values and the host of `--public-url`: `*` among them allows any
    /// host (`None`). A bind on a non-loopback address with neither given allows any host too:
    /// such a server is reached by names it cannot know (the operator is told at start).
    pub fn from_config(
        allowed: &[String],
        public_url: Option<&str>,
        bind: std::net::SocketAddr,
    ) -> Option<Self> {
        if allowed.iter().any(|a| a.trim() == "*") {
            return None;
        }
        let mut names: Vec<String> = allowed
            .iter()
            .map(|a| host_name(a.trim()).to_ascii_lowercase())
            .filter(|a| !a.is_empty())
            .collect();
        if let Some(url) = public_url {
            let rest = url.split_once("://").map_or(url, |(_, r)| r);
            let authority = rest.split('/').next().unwrap_or("");
            names.push(host_name(authority).to_ascii_lowercase());
        }
        if names.is_empty() && !bind.ip().is_loopback() {
            return None;
        }
        Some(Self { names })
    }

    /// Whether a request whose `Host` header is `host` (absent: a client that is no browser,
    /// such as an HTTP/1.0 bot) is answered.
    pub fn allows(&self, host: Option<&str>) -> bool {
        let Some(host) = host else { return true };
        let name = host_name(host);
        if name.eq_ignore_ascii_case("localhost") || name.parse::<std::net::IpAddr>().is_ok() {
            return true;
        }
        let name = name.trim_end_matches('.');
        self.names.iter().any(|n| n.eq_ignore_ascii_case(name))
    }

    /// The names, for the refusal's message.
    pub fn names(&self) -> &[String] {
        &self.names
    }
}

/// Whether `authority` (a `Host` header) is `host[:port]` (RFC 9110 section 7.2, RFC 3986
/// section 3.2.2): an IPv6 literal in brackets, or a name of letters, digits, `-`, `.` and `_`
/// (which covers IPv4 literals), then at most one port of 1 to 5 digits up to 65535. An empty
/// header is allowed: RFC 9112 section 3.2 has a client send one when the target has no
/// authority. The refusal says what is wrong.
pub fn check_authority(authority: &str) -> Result<(), String> {
    if authority.is_empty() {
        return Ok(());
    }
    let (name, port) = if let Some(rest) = authority.strip_prefix('[') {
        let Some((v6, after)) = rest.split_once(']') else {
            return Err("an IPv6 literal must close with ']'".into());
        };
        if v6.parse::<std::net::Ipv6Addr>().is_err() {
            return Err(format!("{v6:.64?} is not an IPv6 address"));
        }
        match after {
            "" => (None, None),
            _ => match after.strip_prefix(':') {
                Some(port) => (None, Some(port)),
                None => return Err("only ':port' may follow an IPv6 literal".into()),
            },
        }
    } else {
        match authority.split_once(':') {
            Some((name, port)) => (Some(name), Some(port)),
            None => (Some(authority), None),
        }
    };
    if let Some(name) = name {
        let ok = |c: char| c.is_ascii_alphanumeric() || matches!(c, '-' | '.' | '_');
        if name.is_empty() || name.len() > 253 || !name.chars().all(ok) {
            return Err(format!(
                "{name:.64?} is not a host name (letters, digits, '-', '.', '_'; at most 253)"
            ));
        }
    }
    if let Some(port) = port {
        let digits =
            !port.is_empty() && port.len() <= 5 && port.bytes().all(|b| b.is_ascii_digit());
        if !digits || port.parse::<u32>().map_or(true, |p| p > 65_535) {
            return Err(format!("{port:.16?} is not a port (0 to 65535)"));
        }
    }
    Ok(())
}

/// The name of `host[:port]` or `[v6]:port`, without brackets and port.
fn host_name(authority: &str) -> &str {
    if let Some(rest) = authority.strip_prefix('[') {
        return rest.split(']').next().unwrap_or("");
    }
    match authority.rsplit_once(':') {
        Some((name, port)) if port.bytes().all(|b| b.is_ascii_digit()) => name,
        _ => authority,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn loopback() -> std::net::SocketAddr {
        "127.0.0.1:8080".parse().unwrap()
    }

    #[test]
    fn a_loopback_server_answers_ip_literals_and_localhost_only() {
        let a = AllowedHosts::from_config(&[], None, loopback()).unwrap();
        for ok in [
            "127.0.0.1:8080",
            "localhost:8080",
            "LOCALHOST",
            "[::1]:8080",
            "10.1.2.3",
        ] {
            assert!(a.allows(Some(ok)), "{ok}");
        }
        assert!(a.allows(None));
        for bad in [
            "evil.example:8080",
            "evil.example",
            "localhost.evil.example",
        ] {
            assert!(!a.allows(Some(bad)), "{bad}");
        }
    }

    #[test]
    fn the_public_url_and_the_flag_add_names() {
        let a = AllowedHosts::from_config(
            &["Games.Example.org".into()],
            Some("https://proxy.example:8443/n/node1"),
            "0.0.0.0:8080".parse().unwrap(),
        )
        .unwrap();
        assert!(a.allows(Some("games.example.org")));
        assert!(a.allows(Some("proxy.example:8443")));
        assert!(a.allows(Some("proxy.example.")));
        assert!(!a.allows(Some("other.example")));
    }

    #[test]
    fn a_host_header_must_be_a_host_and_a_port() {
        for ok in [
            "",
            "localhost",
            "localhost:8080",
            "127.0.0.1:65535",
            "[::1]",
            "[::1]:0",
            "games.example.org",
            "my_host-1.example.",
        ] {
            assert_eq!(check_authority(ok), Ok(()), "{ok}");
        }
        for (bad, says) in [
            ("[::1", "close with ']'"),
            ("[::1]x", "only ':port'"),
            ("[nope]:80", "not an IPv6 address"),
            ("localhost:99999", "not a port"),
            ("localhost:", "not a port"),
            ("localhost:80:80", "not a port"),
            ("localhost:+80", "not a port"),
            ("a b", "not a host name"),
            (":80", "not a host name"),
            ("evil/..", "not a host name"),
            ("\u{202e}lh", "not a host name"),
        ] {
            let e = check_authority(bad).expect_err(bad);
            assert!(e.contains(says), "{bad}: {e}");
        }
    }

    #[test]
    fn a_star_or_an_open_bind_without_names_allows_any_host() {
        assert!(AllowedHosts::from_config(&["*".into()], None, loopback()).is_none());
        assert!(AllowedHosts::from_config(&[], None, "0.0.0.0:8080".parse().unwrap()).is_none());
    }
}
