//! Link addresses: `udpin:HOST:PORT`, `udpout:HOST:PORT`, `tcp:HOST:PORT`,
//! `tcpin:HOST:PORT` and `serial:DEVICE:BAUD`.

use std::fmt;

/// The URL forms, for error messages and `--help`.
pub const URL_FORMS: &str =
    "udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT or serial:DEVICE:BAUD";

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

/// How a TCP link finds its peers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TcpMode {
    /// `tcp:`: connect to HOST:PORT (and reconnect when it goes away).
    Connect,
    /// `tcpin:`: listen on HOST:PORT and accept peers.
    Listen,
}

/// A parsed `tcp:HOST:PORT` or `tcpin:HOST:PORT`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TcpUrl {
    pub mode: TcpMode,
    /// Host name or IP literal (IPv6 without brackets).
    pub host: String,
    pub port: u16,
}

/// A parsed `serial:DEVICE:BAUD`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SerialUrl {
    /// The device path, e.g. `/dev/ttyUSB0`.
    pub device: String,
    pub baud: u32,
}

/// Any link address: a UDP endpoint or a byte stream (TCP or a serial line).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LinkUrl {
    Udp(EndpointUrl),
    Tcp(TcpUrl),
    Serial(SerialUrl),
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum UrlError {
    #[error("endpoint {url:?}: expected {URL_FORMS}")]
    Malformed { url: String },
    #[error(
        "endpoint {url:?}: unknown scheme {scheme:?} (expected udpin, udpout, tcp, tcpin or serial)"
    )]
    UnknownScheme { url: String, scheme: String },
    #[error("endpoint {url:?}: missing host")]
    MissingHost { url: String },
    #[error("endpoint {url:?}: bad port {port:?} (expected 1..=65535, 0 only for udpin and tcpin)")]
    BadPort { url: String, port: String },
    #[error("endpoint {url:?}: missing serial device (expected serial:DEVICE:BAUD)")]
    MissingDevice { url: String },
    #[error("endpoint {url:?}: bad baud rate {baud:?} (expected a whole number > 0, e.g. 115200)")]
    BadBaud { url: String, baud: String },
    #[error("endpoint {url:?}: not a UDP endpoint (expected udpin:HOST:PORT or udpout:HOST:PORT)")]
    NotUdp { url: String },
}

/// HOST and PORT of `rest` (HOST may be a bracketed IPv6 literal); `port_zero_ok` for the
/// listening forms, where 0 asks for an ephemeral port.
fn host_port(url: &str, rest: &str, port_zero_ok: bool) -> Result<(String, u16), UrlError> {
    let (host, port_str) = rest.rsplit_once(':').ok_or_else(|| UrlError::Malformed {
        url: url.to_string(),
    })?;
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
    if port == 0 && !port_zero_ok {
        return Err(bad_port());
    }
    Ok((host.to_string(), port))
}

/// `HOST:PORT` with IPv6 literals bracketed.
fn fmt_host_port(f: &mut fmt::Formatter<'_>, host: &str, port: u16) -> fmt::Result {
    if host.contains(':') {
        write!(f, "[{host}]:{port}")
    } else {
        write!(f, "{host}:{port}")
    }
}

impl LinkUrl {
    pub fn parse(url: &str) -> Result<LinkUrl, UrlError> {
        let (scheme, rest) = url.split_once(':').ok_or_else(|| UrlError::Malformed {
            url: url.to_string(),
        })?;
        let udp = |mode| {
            host_port(url, rest, mode == UdpMode::In)
                .map(|(host, port)| LinkUrl::Udp(EndpointUrl { mode, host, port }))
        };
        let tcp = |mode| {
            host_port(url, rest, mode == TcpMode::Listen)
                .map(|(host, port)| LinkUrl::Tcp(TcpUrl { mode, host, port }))
        };
        match scheme {
            "udpin" => udp(UdpMode::In),
            "udpout" => udp(UdpMode::Out),
            "tcp" => tcp(TcpMode::Connect),
            "tcpin" => tcp(TcpMode::Listen),
            "serial" => parse_serial(url, rest),
            _ => Err(UrlError::UnknownScheme {
                url: url.to_string(),
                scheme: scheme.to_string(),
            }),
        }
    }
}

/// `DEVICE:BAUD`; the device may itself hold colons, the baud rate is after the last one.
fn parse_serial(url: &str, rest: &str) -> Result<LinkUrl, UrlError> {
    let (device, baud_str) = rest.rsplit_once(':').ok_or_else(|| UrlError::Malformed {
        url: url.to_string(),
    })?;
    if device.is_empty() {
        return Err(UrlError::MissingDevice {
            url: url.to_string(),
        });
    }
    let baud = baud_str
        .parse::<u32>()
        .ok()
        .filter(|b| *b > 0)
        .ok_or_else(|| UrlError::BadBaud {
            url: url.to_string(),
            baud: baud_str.to_string(),
        })?;
    Ok(LinkUrl::Serial(SerialUrl {
        device: device.to_string(),
        baud,
    }))
}

impl EndpointUrl {
    /// A `udpin:` or `udpout:` URL; any other valid form is [`UrlError::NotUdp`].
    pub fn parse(url: &str) -> Result<EndpointUrl, UrlError> {
        match LinkUrl::parse(url)? {
            LinkUrl::Udp(u) => Ok(u),
            _ => Err(UrlError::NotUdp {
                url: url.to_string(),
            }),
        }
    }
}

impl fmt::Display for EndpointUrl {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let scheme = match self.mode {
            UdpMode::In => "udpin",
            UdpMode::Out => "udpout",
        };
        write!(f, "{scheme}:")?;
        fmt_host_port(f, &self.host, self.port)
    }
}

impl fmt::Display for TcpUrl {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let scheme = match self.mode {
            TcpMode::Connect => "tcp",
            TcpMode::Listen => "tcpin",
        };
        write!(f, "{scheme}:")?;
        fmt_host_port(f, &self.host, self.port)
    }
}

impl fmt::Display for SerialUrl {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "serial:{}:{}", self.device, self.baud)
    }
}

impl fmt::Display for LinkUrl {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            LinkUrl::Udp(u) => u.fmt(f),
            LinkUrl::Tcp(u) => u.fmt(f),
            LinkUrl::Serial(u) => u.fmt(f),
        }
    }
}

impl std::str::FromStr for LinkUrl {
    type Err = UrlError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        LinkUrl::parse(s)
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

    #[test]
    fn parses_the_stream_forms() {
        let tcp = |s: &str| match LinkUrl::parse(s) {
            Ok(LinkUrl::Tcp(u)) => (u.mode, u.host.clone(), u.port, u.to_string()),
            other => panic!("{s}: {other:?}"),
        };
        assert_eq!(
            tcp("tcp:127.0.0.1:5760"),
            (
                TcpMode::Connect,
                "127.0.0.1".into(),
                5760,
                "tcp:127.0.0.1:5760".into()
            )
        );
        assert_eq!(
            tcp("tcpin:[::1]:0"),
            (TcpMode::Listen, "::1".into(), 0, "tcpin:[::1]:0".into())
        );
        let LinkUrl::Serial(s) = LinkUrl::parse("serial:/dev/ttyUSB0:115200").expect("serial")
        else {
            panic!("not a serial URL")
        };
        assert_eq!((s.device.as_str(), s.baud), ("/dev/ttyUSB0", 115200));
        assert_eq!(s.to_string(), "serial:/dev/ttyUSB0:115200");
        // A device name may itself hold a colon; the baud rate is after the last one.
        assert!(matches!(
            LinkUrl::parse("serial:/dev/serial/by-path/pci-0:1:57600"),
            Ok(LinkUrl::Serial(SerialUrl { baud: 57600, .. }))
        ));
        assert!(matches!(
            LinkUrl::parse("udpout:localhost:14550"),
            Ok(LinkUrl::Udp(EndpointUrl {
                mode: UdpMode::Out,
                ..
            }))
        ));
    }

    #[test]
    fn bad_stream_urls_name_the_url_and_the_reason() {
        let err = |s: &str| LinkUrl::parse(s).expect_err(s);
        let e = err("tcp:127.0.0.1:0");
        assert!(
            matches!(&e, UrlError::BadPort { port, .. } if port == "0"),
            "{e}"
        );
        assert!(e.to_string().contains("\"tcp:127.0.0.1:0\""), "{e}");
        assert!(matches!(err("tcpin::5760"), UrlError::MissingHost { .. }));
        assert!(matches!(err("tcp:5760"), UrlError::Malformed { .. }));
        assert!(matches!(err("tcp:host:http"), UrlError::BadPort { .. }));
        let e = err("serial:/dev/ttyUSB0:fast");
        assert!(
            matches!(&e, UrlError::BadBaud { baud, .. } if baud == "fast"),
            "{e}"
        );
        assert!(e.to_string().contains("/dev/ttyUSB0"), "{e}");
        assert!(matches!(
            err("serial:/dev/ttyUSB0:0"),
            UrlError::BadBaud { .. }
        ));
        assert!(matches!(
            err("serial::115200"),
            UrlError::MissingDevice { .. }
        ));
        assert!(matches!(
            err("serial:/dev/ttyUSB0"),
            UrlError::Malformed { .. }
        ));
        let e = err("tcpx:1.2.3.4:5");
        assert!(
            e.to_string().contains("tcpin"),
            "the error lists the schemes: {e}"
        );
        // The UDP-only parser names the URL it cannot bind a UDP socket for.
        let e = EndpointUrl::parse("tcp:127.0.0.1:5760").expect_err("not udp");
        assert!(matches!(e, UrlError::NotUdp { .. }), "{e}");
    }
}
