//! Endpoint addresses: `udpin:HOST:PORT` and `udpout:HOST:PORT`.

use std::fmt;

/// How an endpoint uses its address.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UdpMode {
    /// Bind HOST:PORT, answer every peer that sends.
    In,
    /// Send to HOST:PORT from an ephemeral port; accept replies.
    Out,
}

/// A parsed `udpin:HOST:PORT` or `udpout:HOST:PORT`. Ours, not the crate's
/// `ConnectionAddress`: that one keeps HOST:PORT as an unchecked string without accessors,
/// where the endpoint needs the host and port to bind its own socket and names each fault.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EndpointUrl {
    pub mode: UdpMode,
    /// Host name or IP literal (IPv6 without brackets).
    pub host: String,
    pub port: u16,
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum UrlError {
    #[error("endpoint {url:?}: expected SCHEME:HOST:PORT with scheme udpin or udpout")]
    Malformed { url: String },
    #[error("endpoint {url:?}: unknown scheme {scheme:?} (expected udpin or udpout)")]
    UnknownScheme { url: String, scheme: String },
    #[error("endpoint {url:?}: missing host")]
    MissingHost { url: String },
    #[error("endpoint {url:?}: bad port {port:?} (expected 1..=65535, 0 only for udpin)")]
    BadPort { url: String, port: String },
}

impl EndpointUrl {
    pub fn parse(url: &str) -> Result<EndpointUrl, UrlError> {
        let malformed = || UrlError::Malformed {
            url: url.to_string(),
        };
        let (scheme, rest) = url.split_once(':').ok_or_else(malformed)?;
        let mode = match scheme {
            "udpin" => UdpMode::In,
            "udpout" => UdpMode::Out,
            _ => {
                return Err(UrlError::UnknownScheme {
                    url: url.to_string(),
                    scheme: scheme.to_string(),
                });
            }
        };
        let (host, port_str) = rest.rsplit_once(':').ok_or_else(malformed)?;
        let host = host
            .strip_prefix('[')
            .and_then(|h| h.strip_suffix(']'))
            .unwrap_or(host);
        if host.is_empty() {
            return Err(UrlError::MissingHost {
                url: url.to_string(),
            });
        }
        let bad_port = || UrlError::BadPort {
            url: url.to_string(),
            port: port_str.to_string(),
        };
        let port: u16 = port_str.parse().map_err(|_| bad_port())?;
        if port == 0 && mode == UdpMode::Out {
            return Err(bad_port());
        }
        Ok(EndpointUrl {
            mode,
            host: host.to_string(),
            port,
        })
    }
}

impl fmt::Display for EndpointUrl {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let scheme = match self.mode {
            UdpMode::In => "udpin",
            UdpMode::Out => "udpout",
        };
        if self.host.contains(':') {
            write!(f, "{scheme}:[{}]:{}", self.host, self.port)
        } else {
            write!(f, "{scheme}:{}:{}", self.host, self.port)
        }
    }
}

impl std::str::FromStr for EndpointUrl {
    type Err = UrlError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        EndpointUrl::parse(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_both_schemes() {
        let u = EndpointUrl::parse("udpin:0.0.0.0:14550").expect("udpin");
        assert_eq!(
            (u.mode, u.host.as_str(), u.port),
            (UdpMode::In, "0.0.0.0", 14550)
        );
        let u = EndpointUrl::parse("udpout:localhost:14551").expect("udpout");
        assert_eq!(
            (u.mode, u.host.as_str(), u.port),
            (UdpMode::Out, "localhost", 14551)
        );
        let u = EndpointUrl::parse("udpin:[::1]:5760").expect("ipv6");
        assert_eq!(u.host, "::1");
        assert_eq!(u.to_string(), "udpin:[::1]:5760");
        assert_eq!(
            "udpout:127.0.0.1:14550"
                .parse::<EndpointUrl>()
                .map(|u| u.to_string()),
            Ok("udpout:127.0.0.1:14550".to_string())
        );
    }

    #[test]
    fn errors_name_the_problem() {
        let e = EndpointUrl::parse("udpx:1.2.3.4:5").unwrap_err();
        assert!(matches!(&e, UrlError::UnknownScheme { scheme, .. } if scheme == "udpx"));
        assert!(e.to_string().contains("\"udpx\""), "{e}");
        assert!(matches!(
            EndpointUrl::parse("udpin:1.2.3.4:99999"),
            Err(UrlError::BadPort { port, .. }) if port == "99999"
        ));
        assert!(matches!(
            EndpointUrl::parse("udpout:1.2.3.4:0"),
            Err(UrlError::BadPort { .. })
        ));
        assert!(matches!(
            EndpointUrl::parse("udpin::14550"),
            Err(UrlError::MissingHost { .. })
        ));
        assert!(matches!(
            EndpointUrl::parse("udpin:14550"),
            Err(UrlError::Malformed { .. })
        ));
        assert!(matches!(
            EndpointUrl::parse("14550"),
            Err(UrlError::Malformed { .. })
        ));
    }
}
