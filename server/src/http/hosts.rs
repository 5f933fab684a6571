//! The `Host` allow-list, against DNS rebinding: a page of another site whose name an attacker
//! points at this server's address sends its own name as `Host`, and is refused here, before
//! routing, for REST and WebSocket alike. A browser sends the name of the URL it loads, so a
//! URL with an IP literal is not rebinding and is always answered, and so is `localhost`. Pure
//! rules: the middleware that applies them is in `middleware.rs`.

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
    fn a_star_or_an_open_bind_without_names_allows_any_host() {
        assert!(AllowedHosts::from_config(&["*".into()], None, loopback()).is_none());
        assert!(AllowedHosts::from_config(&[], None, "0.0.0.0:8080".parse().unwrap()).is_none());
    }
}
