//! Who sent a request, and over what: the client's address and whether the request reached
//! us encrypted, as the [`Client`] extractor gives them to handlers and the request log.
//!
//! Without a reverse proxy both come from the connection itself: the TCP peer's address, and
//! whether `ttt serve` terminated TLS on it. Behind a proxy the peer is the proxy, so the
//! proxy's word is needed, and it is believed only when the peer is one of the addresses
//! given with `--trusted-proxy` ([`TrustedProxies`]); anyone else can write any header:
//! - `X-Forwarded-For`: the last address of the list is the client, as the proxy saw it
//!   (nginx's `$proxy_add_x_forwarded_for` and Caddy both append the address they were
//!   reached from; earlier entries are whatever the client sent and are never believed);
//! - `X-Forwarded-Proto`: `https` when the proxy was reached over TLS (the last value, the
//!   proxy's own, where there are several).
//!
//! A trusted peer that sends neither header is taken at its word: the request came from it,
//! unencrypted unless its connection to us is.

use std::net::{IpAddr, SocketAddr};

use axum::extract::FromRequestParts;
use axum::http::HeaderMap;
use axum::http::request::Parts;

/// The connection a request came on, put in its extensions by [`super::server`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Connection {
    /// The TCP peer.
    pub peer: SocketAddr,
    /// `ttt serve` terminated TLS on it.
    pub tls: bool,
}

/// The peers whose forwarded headers are believed (`ttt serve --trusted-proxy`): none unless
/// given.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct TrustedProxies(Vec<IpAddr>);

impl TrustedProxies {
    /// Trusts exactly these addresses (an IPv4 address also as its IPv4-mapped IPv6 form, the
    /// peer address a dual-stack socket reports).
    pub fn new(addresses: &[IpAddr]) -> Self {
        Self(addresses.iter().map(|a| a.to_canonical()).collect())
    }

    /// Whether `peer`'s headers are believed.
    pub fn trusts(&self, peer: IpAddr) -> bool {
        self.0.contains(&peer.to_canonical())
    }
}

/// The client of a request, as far as it can be known (see the module).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Client {
    /// The client's address; `None` when the request came on no connection (in-process tests).
    pub addr: Option<IpAddr>,
    /// The request reached us, or the trusted proxy in front of us, over TLS: the browser
    /// sees an `https://` page.
    pub https: bool,
}

impl Client {
    /// The client of a request that came on `connection` with `headers`, believing the
    /// forwarded headers only from a peer in `trusted`.
    pub fn of(connection: Connection, headers: &HeaderMap, trusted: &TrustedProxies) -> Self {
        let peer = connection.peer.ip().to_canonical();
        if !trusted.trusts(peer) {
            return Self {
                addr: Some(peer),
                https: connection.tls,
            };
        }
        let forwarded_for = last_value(headers, "x-forwarded-for")
            .and_then(|v| v.parse::<IpAddr>().ok())
            .map(|a| a.to_canonical());
        let forwarded_https = last_value(headers, "x-forwarded-proto")
            .is_some_and(|v| v.eq_ignore_ascii_case("https"));
        Self {
            addr: Some(forwarded_for.unwrap_or(peer)),
            https: connection.tls || forwarded_https,
        }
    }
}

/// The last comma-separated value over every occurrence of the header `name`, trimmed.
fn last_value<'h>(headers: &'h HeaderMap, name: &str) -> Option<&'h str> {
    headers
        .get_all(name)
        .iter()
        .next_back()?
        .to_str()
        .ok()?
        .rsplit(',')
        .next()
        .map(str::trim)
        .filter(|v| !v.is_empty())
}

impl<S: Sync> FromRequestParts<S> for Client {
    type Rejection = std::convert::Infallible;

    /// The [`Client`] [`super::server`] worked out; a request that came on no connection
    /// (one handed to the router in-process) has no address and was not encrypted.
    async fn from_request_parts(parts: &mut Parts, _: &S) -> Result<Self, Self::Rejection> {
        Ok(parts.extensions.get::<Self>().copied().unwrap_or(Self {
            addr: None,
            https: false,
        }))
    }
}

#[cfg(test)]
mod tests {
    use axum::http::HeaderValue;

    use super::*;

    const PROXY: &str = "10.0.0.2";

    fn connection(peer: &str, tls: bool) -> Connection {
        Connection {
            peer: SocketAddr::new(peer.parse().unwrap(), 40000),
            tls,
        }
    }

    fn headers(pairs: &[(&'static str, &'static str)]) -> HeaderMap {
        let mut map = HeaderMap::new();
        for (name, value) in pairs {
            map.append(*name, HeaderValue::from_static(value));
        }
        map
    }

    fn client(peer: &str, tls: bool, pairs: &[(&'static str, &'static str)]) -> Client {
        let trusted = TrustedProxies::new(&[PROXY.parse().unwrap()]);
        Client::of(connection(peer, tls), &headers(pairs), &trusted)
    }

    fn at(addr: &str, https: bool) -> Client {
        Client {
            addr: Some(addr.parse().unwrap()),
            https,
        }
    }

    #[test]
    fn without_a_trusted_proxy_the_connection_is_the_whole_truth() {
        let forged = [
            ("x-forwarded-for", "198.51.100.7"),
            ("x-forwarded-proto", "https"),
        ];
        assert_eq!(client("192.0.2.1", false, &forged), at("192.0.2.1", false));
        assert_eq!(client("192.0.2.1", true, &forged), at("192.0.2.1", true));
        // Nothing is trusted by default, not even loopback.
        let none = TrustedProxies::default();
        let local = Client::of(connection("127.0.0.1", false), &headers(&forged), &none);
        assert_eq!(local, at("127.0.0.1", false));
    }

    #[test]
    fn a_trusted_proxy_is_believed_for_the_last_hop_only() {
        assert_eq!(
            client(
                PROXY,
                false,
                &[
                    ("x-forwarded-for", "203.0.113.9, 198.51.100.7"),
                    ("x-forwarded-proto", "https")
                ]
            ),
            at("198.51.100.7", true)
        );
        // A forged first header and the proxy's own appended one: the proxy's counts.
        assert_eq!(
            client(
                PROXY,
                false,
                &[
                    ("x-forwarded-for", "203.0.113.9"),
                    ("x-forwarded-for", "198.51.100.7"),
                    ("x-forwarded-proto", "https, http"),
                ]
            ),
            at("198.51.100.7", false)
        );
        assert_eq!(
            client(PROXY, false, &[("x-forwarded-for", "2001:db8::1")]),
            at("2001:db8::1", false)
        );
        // Nothing forwarded, or nonsense: the proxy itself, as its connection says.
        assert_eq!(client(PROXY, false, &[]), at(PROXY, false));
        assert_eq!(
            client(
                PROXY,
                true,
                &[
                    ("x-forwarded-for", "not an address"),
                    ("x-forwarded-proto", "")
                ]
            ),
            at(PROXY, true)
        );
        assert_eq!(
            client(PROXY, false, &[("x-forwarded-proto", "HTTPS")]),
            at(PROXY, true)
        );
    }

    #[test]
    fn an_ipv4_proxy_is_recognised_on_a_dual_stack_socket() {
        assert_eq!(
            client(
                "::ffff:10.0.0.2",
                false,
                &[("x-forwarded-for", "192.0.2.5")]
            ),
            at("192.0.2.5", false)
        );
    }
}
