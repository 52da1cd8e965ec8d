//! Which requests `vibc serve` answers: those whose `Host` header names
//! this server (the address it listens on, `localhost` for a loopback
//! address, or a name given with `--allow-host`) and whose `Origin`, when
//! a browser sends one, is this server's page. A page on another site that
//! a browser was tricked into sending here (DNS rebinding, cross-site
//! requests) is refused with 403 and E0604's sibling code E0606.
//!
//! In: the listening address and the allowed names; each request's
//! headers. Out: the request passed on, or a refusal.
//!
//! Must not: accept a request without a `Host` header (HTTP/1.1 requires
//! one), or compare case-sensitively (host names are not).

use super::App;
use axum::extract::{Request, State};
use axum::http::header;
use axum::middleware::Next;
use axum::response::Response;
use std::net::SocketAddr;
use std::sync::Arc;

/// The `Host` values this server answers to, lower case, with the port.
#[derive(Debug, Clone)]
pub struct Allowed {
    hosts: Vec<String>,
}

/// An address as it appears in a URL (`[::1]:8421` for IPv6).
pub fn display_host(addr: SocketAddr) -> String {
    match addr {
        SocketAddr::V4(a) => format!("{}:{}", a.ip(), a.port()),
        SocketAddr::V6(a) => format!("[{}]:{}", a.ip(), a.port()),
    }
}

impl Allowed {
    pub fn new(local: SocketAddr, extra: &[String]) -> Allowed {
        let port = local.port();
        let mut hosts = vec![display_host(local)];
        if local.ip().is_loopback() || local.ip().is_unspecified() {
            hosts.extend(["localhost", "127.0.0.1", "[::1]"].iter().map(|h| format!("{h}:{port}")));
        }
        hosts.extend(extra.iter().map(|h| format!("{}:{port}", h.to_ascii_lowercase())));
        Allowed { hosts }
    }

    /// Is `host` (a `Host` header) one of ours? Without a port, HTTP's
    /// default 80 is meant.
    pub fn host(&self, host: &str) -> bool {
        let host = host.trim().to_ascii_lowercase();
        let with_port = if host.ends_with(']') || !host.contains(':') { format!("{host}:80") } else { host };
        self.hosts.contains(&with_port)
    }

    /// Is `origin` (an `Origin` header) our page?
    pub fn origin(&self, origin: &str) -> bool {
        origin.strip_prefix("http://").is_some_and(|h| self.host(h.trim_end_matches('/')))
    }
}

/// The middleware: refuses requests for another host or from another origin.
pub async fn check(State(app): State<Arc<App>>, request: Request, next: Next) -> Response {
    let headers = request.headers();
    let host = headers.get(header::HOST).and_then(|h| h.to_str().ok());
    let origin = headers.get(header::ORIGIN).and_then(|h| h.to_str().ok());
    let refused = match (host, origin) {
        (None, _) => Some("the request has no Host header".to_string()),
        (Some(h), _) if !app.allowed.host(h) => Some(format!("the request is for host `{h}`, not this server")),
        (_, Some(o)) if !app.allowed.origin(o) => {
            Some(format!("the request comes from the page of `{o}`, not this server's"))
        }
        _ => None,
    };
    match refused {
        Some(why) => super::reply(Err(super::worker::ApiError::new(403, "E0606", why)
            .hint("open the page at the URL `vibc serve` printed (or name another host with --allow-host)"))),
        None => next.run(request).await,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn allowed(addr: &str, extra: &[&str]) -> Allowed {
        Allowed::new(addr.parse().unwrap(), &extra.iter().map(|s| s.to_string()).collect::<Vec<_>>())
    }

    #[test]
    fn loopback_answers_to_its_address_and_localhost_with_its_port() {
        let a = allowed("127.0.0.1:8421", &[]);
        for ok in ["127.0.0.1:8421", "localhost:8421", "LOCALHOST:8421", "[::1]:8421"] {
            assert!(a.host(ok), "{ok}");
        }
        for bad in ["evil.example:8421", "localhost:80", "localhost", "127.0.0.1:8422", "127.0.0.1.nip.io:8421", ""] {
            assert!(!a.host(bad), "{bad}");
        }
        assert!(a.origin("http://localhost:8421"));
        assert!(!a.origin("http://evil.example:8421"));
        assert!(!a.origin("https://localhost:8421"));
        assert!(!a.origin("null"));
    }

    #[test]
    fn another_address_answers_to_itself_and_the_names_allowed() {
        let a = allowed("192.168.1.5:9000", &["Lab-PC"]);
        assert!(a.host("192.168.1.5:9000"));
        assert!(a.host("lab-pc:9000"));
        assert!(!a.host("localhost:9000"), "not a loopback address: localhost is another machine's name");
        let v6 = allowed("[::1]:9000", &[]);
        assert!(v6.host("[::1]:9000") && v6.host("localhost:9000"));
        assert_eq!(display_host("[::1]:9000".parse().unwrap()), "[::1]:9000");
    }
}
