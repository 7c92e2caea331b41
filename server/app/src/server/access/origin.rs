//! Which names the server answers to, and which pages may open its WebSockets.
//!
//! DNS rebinding: a page on `http://evil.example:8080` whose name the attacker then points at
//! 127.0.0.1 reaches a token-less loopback server as "its own origin". Its requests still say
//! `Host: evil.example:8080`, so the server answers only to an IP address, `localhost`, or a
//! name it was given (`--server-name`, e.g. the name on its TLS certificate).
//!
//! A WebSocket is not bound by the browser's same-origin rule: any page may open one, and the
//! browser sends the cookie with it. So a WebSocket whose `Origin` is not this server's own
//! (scheme, host and port as the request's `Host` says) is refused. Tools that send no
//! `Origin` are no browser and carry no cookie of a user's, and are let through.

use std::net::IpAddr;

/// The names besides IP addresses and `localhost` that the server answers to.
#[derive(Debug, Clone, Default)]
pub struct ServerNames {
    names: Vec<String>,
}

impl ServerNames {
    pub fn new(names: &[String]) -> ServerNames {
        ServerNames {
            names: names.iter().map(|n| n.to_ascii_lowercase()).collect(),
        }
    }

    /// Whether a request's `Host` (name or address, with or without a port) is this server's.
    pub fn answers_to(&self, host: &str) -> bool {
        let name = host_name(host).to_ascii_lowercase();
        name == "localhost" || name.parse::<IpAddr>().is_ok() || self.names.contains(&name)
    }
}

/// `host[:port]` or `[v6][:port]` → the host alone (brackets removed).
fn host_name(host: &str) -> &str {
    if let Some(rest) = host.strip_prefix('[') {
        return rest.split(']').next().unwrap_or("");
    }
    host.rsplit_once(':').map_or(host, |(h, _)| h)
}

/// Whether an `Origin` header names the same server as the request's `Host`, with the scheme
/// the server speaks.
pub fn same_origin(origin: &str, host: &str, tls: bool) -> bool {
    let scheme = if tls { "https://" } else { "http://" };
    let Some(authority) = origin.strip_prefix(scheme) else {
        return false;
    };
    let default_port = if tls { ":443" } else { ":80" };
    let plain = |a: &str| {
        let a = a.to_ascii_lowercase();
        a.strip_suffix(default_port)
            .map_or(a.clone(), str::to_owned)
    };
    plain(authority) == plain(host)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_server_answers_to_addresses_localhost_and_its_names() {
        let names = ServerNames::new(&["Digsight-EX1.site.lan".into()]);
        for host in [
            "127.0.0.1:8080",
            "127.0.0.1",
            "10.1.2.3:443",
            "[::1]:8080",
            "[fe80::1]",
            "localhost:8080",
            "LOCALHOST",
            "digsight-ex1.site.lan:8443",
        ] {
            assert!(names.answers_to(host), "{host}");
        }
        for host in [
            "evil.example:8080",
            "evil.example",
            "127.0.0.1.evil.example",
            "localhost.evil.example:8080",
            "",
        ] {
            assert!(!names.answers_to(host), "{host}");
        }
    }

    #[test]
    fn an_origin_must_be_the_servers_own() {
        assert!(same_origin(
            "http://127.0.0.1:8080",
            "127.0.0.1:8080",
            false
        ));
        assert!(same_origin("https://ex1.lan", "ex1.lan:443", true));
        assert!(!same_origin(
            "http://evil.example:8080",
            "127.0.0.1:8080",
            false
        ));
        assert!(!same_origin(
            "http://127.0.0.1:9090",
            "127.0.0.1:8080",
            false
        ));
        assert!(!same_origin(
            "https://127.0.0.1:8080",
            "127.0.0.1:8080",
            false
        ));
        assert!(!same_origin("null", "127.0.0.1:8080", false));
    }
}
