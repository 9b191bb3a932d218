//! The names the coordinator answers to: the defence against DNS rebinding
//! (docs/api.md, "Browsers").
//!
//! A page of another site can make its own name resolve to 127.0.0.1 (or to a node
//! of the cluster) after it was loaded. The browser then treats the coordinator as that
//! page's own origin: it sends the page's requests and lets the page read the answers,
//! with the page's name in `Host`. Refusing every `Host` but the coordinator's own names
//! stops that, whatever the tokens.
//!
//! The rule, for the host part of `Host` (the port is not compared: a proxy may change
//! it):
//! - an IP address (`127.0.0.1`, `[::1]`, a node's address) is always accepted: a page
//!   cannot rebind a literal address, and probes and workers often use one;
//! - `localhost` and `*.localhost` when the coordinator listens on loopback or on every
//!   address (browsers resolve those names to loopback themselves, RFC 6761);
//! - the names of `serve --allowed-host NAME` (a leading `*.` matches one or more
//!   labels), and the DNS names of the TLS certificate;
//! - a request without `Host` (HTTP/1.0; HTTP/2 gives `:authority`, read instead): a
//!   browser always sends one, so its absence is no rebinding.
//!
//! Anything else is answered `421 Misdirected Request` naming `host`.

use std::net::{IpAddr, SocketAddr};

use axum::http::{StatusCode, header};
use serde_json::json;

use super::error::ApiError;

/// The names of a coordinator (see the module doc). `Default`: a coordinator on
/// loopback with no extra name.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AllowedHosts {
    /// `localhost` and its subdomains are accepted.
    localhost: bool,
    /// Lowercase names, each exact or `*.suffix`.
    names: Vec<String>,
}

impl Default for AllowedHosts {
    fn default() -> Self {
        AllowedHosts {
            localhost: true,
            names: Vec::new(),
        }
    }
}

impl AllowedHosts {
    /// The names of a coordinator listening on `listen`, with `names` (from
    /// `--allowed-host` and the certificate) besides. A name that is not a host name is
    /// an error naming it.
    pub fn new(listen: SocketAddr, names: &[String]) -> Result<AllowedHosts, String> {
        let names = names
            .iter()
            .map(|n| normalized(n))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(AllowedHosts {
            localhost: listen.ip().is_loopback() || listen.ip().is_unspecified(),
            names,
        })
    }

    /// The extra names, as given (lowercase).
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// Whether a `Host` value (host, optional port) names this coordinator.
    pub fn accepts(&self, host: &str) -> bool {
        let Some(name) = host_part(host) else {
            return false;
        };
        if name.parse::<IpAddr>().is_ok() {
            return true;
        }
        let name = name.trim_end_matches('.').to_ascii_lowercase();
        if self.localhost && (name == "localhost" || name.ends_with(".localhost")) {
            return true;
        }
        self.names
            .iter()
            .any(|allowed| match allowed.strip_prefix("*.") {
                Some(suffix) => {
                    name.len() > suffix.len() + 1 && name.ends_with(&format!(".{suffix}"))
                }
                None => *allowed == name,
            })
    }

    /// The check of one request: `Ok` for an accepted or absent host, else the 421.
    pub fn check(&self, req: &axum::extract::Request) -> Result<(), ApiError> {
        let host = match req.headers().get(header::HOST) {
            Some(value) => Some(value.to_str().unwrap_or("\u{fffd}").to_string()),
            None => req.uri().authority().map(|a| a.as_str().to_string()),
        };
        match host {
            None => Ok(()),
            Some(host) if self.accepts(&host) => Ok(()),
            Some(host) => {
                let shown = host_part(&host).unwrap_or(&host).to_string();
                Err(ApiError::new(
                    StatusCode::MISDIRECTED_REQUEST,
                    format!(
                        "host: this coordinator does not answer to the name {} (a page that \
                         rebinds its own name to this address is refused); start it with \
                         `--allowed-host NAME` for each name its clients and workers use, or \
                         use its IP address",
                        super::params::shown(&shown)
                    ),
                )
                .with_detail(json!({"field": "host"})))
            }
        }
    }
}

/// The host of a `Host` value: `name`, `name:port`, `[v6]`, `[v6]:port`; None if it is
/// none of those.
fn host_part(host: &str) -> Option<&str> {
    let host = host.trim();
    if let Some(rest) = host.strip_prefix('[') {
        let (v6, after) = rest.split_once(']')?;
        return (after.is_empty() || after.starts_with(':')).then_some(v6);
    }
    let name = match host.rsplit_once(':') {
        Some((name, port)) if port.bytes().all(|b| b.is_ascii_digit()) => name,
        Some(_) => return None,
        None => host,
    };
    (!name.is_empty()).then_some(name)
}

/// An `--allowed-host` value in lowercase, checked: letters, digits, `-` and `.`, with an
/// optional leading `*.`.
fn normalized(name: &str) -> Result<String, String> {
    let lower = name.trim().trim_end_matches('.').to_ascii_lowercase();
    let bare = lower.strip_prefix("*.").unwrap_or(&lower);
    let ok = !bare.is_empty()
        && bare.len() <= 253
        && bare.split('.').all(|label| {
            !label.is_empty()
                && label.len() <= 63
                && label
                    .bytes()
                    .all(|b| b.is_ascii_alphanumeric() || b == b'-')
        });
    if ok {
        Ok(lower)
    } else {
        Err(format!(
            "--allowed-host {name:?}: expected a host name (letters, digits, '-' and '.', \
             optionally starting with '*.'), without scheme or port"
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hosts(listen: &str, names: &[&str]) -> AllowedHosts {
        let names: Vec<String> = names.iter().map(|s| s.to_string()).collect();
        AllowedHosts::new(listen.parse().unwrap(), &names).unwrap()
    }

    #[test]
    fn loopback_answers_to_addresses_and_localhost_only() {
        let h = hosts("127.0.0.1:8080", &[]);
        for good in [
            "127.0.0.1:8080",
            "127.0.0.1",
            "[::1]:8080",
            "[::1]",
            "10.1.2.3:9",
            "localhost:8080",
            "LOCALHOST",
            "app.localhost:1",
            "localhost.",
        ] {
            assert!(h.accepts(good), "{good}");
        }
        for bad in [
            "rebind.example.net",
            "rebind.example.net:8080",
            "localhost.example.net",
            "127.0.0.1.nip.io",
            "",
            ":8080",
            "[::1",
            "host:port",
            "evil.com:80:80",
        ] {
            assert!(!h.accepts(bad), "{bad}");
        }
    }

    #[test]
    fn named_hosts_and_wildcards() {
        let h = hosts("0.0.0.0:8080", &["Coord", "*.cluster.example.org"]);
        assert!(h.accepts("coord:8080") && h.accepts("COORD"));
        assert!(h.accepts("login1.cluster.example.org:443"));
        assert!(h.accepts("a.b.cluster.example.org"));
        assert!(!h.accepts("cluster.example.org"));
        assert!(!h.accepts("evilcluster.example.org"));
        assert!(!h.accepts("coord.evil.net"));
        // Every address: localhost is one of its names.
        assert!(h.accepts("localhost:8080"));
        // A public address: localhost is not.
        let public = hosts("192.0.2.7:8080", &["coord"]);
        assert!(!public.accepts("localhost:8080") && public.accepts("192.0.2.7:8080"));
    }

    #[test]
    fn bad_names_are_refused_by_name() {
        for bad in [
            "",
            "http://coord",
            "coord:8080",
            "a..b",
            "*.",
            "sp ace",
            "*",
        ] {
            let e =
                AllowedHosts::new("127.0.0.1:1".parse().unwrap(), &[bad.to_string()]).unwrap_err();
            assert!(e.starts_with("--allowed-host"), "{bad}: {e}");
        }
    }
}
