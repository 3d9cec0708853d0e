//! UDP endpoints (`udpin:` / `udpout:`) on our own socket, with a bounded peer table so every
//! ground station that talks to us is answered, not only the last one.

use std::fmt;
use std::io;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use tokio::net::UdpSocket;

/// Default bound on tracked peers per endpoint.
pub const DEFAULT_MAX_PEERS: usize = 16;
/// Default time without traffic after which a peer is forgotten.
pub const DEFAULT_PEER_EXPIRY: Duration = Duration::from_secs(10);

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UdpMode {
    /// Bind HOST:PORT, answer every peer that sends.
    In,
    /// Send to HOST:PORT from an ephemeral port; accept replies.
    Out,
}

/// A parsed `udpin:HOST:PORT` or `udpout:HOST:PORT`.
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

/// Peers heard from recently, bounded; time is passed in so it is testable without a clock.
#[derive(Debug, Clone)]
pub struct PeerTable {
    peers: Vec<(SocketAddr, Instant)>,
    max_peers: usize,
    expiry: Duration,
    evictions: u64,
}

impl PeerTable {
    pub fn new(max_peers: usize, expiry: Duration) -> Self {
        Self {
            peers: Vec::new(),
            max_peers: max_peers.max(1),
            expiry,
            evictions: 0,
        }
    }

    /// Records traffic from `addr`; returns true if it is a new peer. Expired peers go first;
    /// if the table is still full the least recently heard peer is evicted (and counted).
    pub fn touch(&mut self, addr: SocketAddr, now: Instant) -> bool {
        if let Some(entry) = self.peers.iter_mut().find(|(a, _)| *a == addr) {
            entry.1 = now;
            return false;
        }
        self.expire(now);
        if self.peers.len() >= self.max_peers
            && let Some(oldest) = self
                .peers
                .iter()
                .enumerate()
                .min_by_key(|(_, (_, seen))| *seen)
                .map(|(i, _)| i)
        {
            self.peers.swap_remove(oldest);
            self.evictions += 1;
        }
        self.peers.push((addr, now));
        true
    }

    /// Forgets peers silent for longer than the expiry; returns how many.
    pub fn expire(&mut self, now: Instant) -> usize {
        let before = self.peers.len();
        let expiry = self.expiry;
        self.peers
            .retain(|(_, seen)| now.saturating_duration_since(*seen) <= expiry);
        before - self.peers.len()
    }

    /// Peers heard within the expiry as of `now`.
    pub fn live(&self, now: Instant) -> Vec<SocketAddr> {
        self.peers
            .iter()
            .filter(|(_, seen)| now.saturating_duration_since(*seen) <= self.expiry)
            .map(|(a, _)| *a)
            .collect()
    }

    pub fn len(&self) -> usize {
        self.peers.len()
    }

    pub fn is_empty(&self) -> bool {
        self.peers.is_empty()
    }

    /// Peers pushed out because the table was full.
    pub fn evictions(&self) -> u64 {
        self.evictions
    }
}

/// Requested socket receive buffer, bytes (Linux default 208 KiB holds ~250 datagrams).
pub const RECV_BUFFER_BYTES: usize = 4 << 20;

/// What both endpoint kinds keep beside their socket: the URL, the `udpout` target, the
/// peers heard from, the send error counter and the telemetry-log tap.
struct Book {
    url: EndpointUrl,
    /// The `udpout` target; always sent to.
    target: Option<SocketAddr>,
    peers: Mutex<PeerTable>,
    send_errors: AtomicU64,
    /// `--tlog`: every datagram in and out is recorded.
    tap: Option<std::sync::Arc<super::tlog::Tlog>>,
}

impl Book {
    fn new(
        url: &EndpointUrl,
        target: Option<SocketAddr>,
        max_peers: usize,
        expiry: Duration,
    ) -> Book {
        Book {
            url: url.clone(),
            target,
            peers: Mutex::new(PeerTable::new(max_peers, expiry)),
            send_errors: AtomicU64::new(0),
            tap: None,
        }
    }

    /// Records a received datagram: its sender becomes a live peer (any sender, even one
    /// whose bytes later fail to decode; the table bound limits what that costs).
    fn received(&self, bytes: &[u8], from: SocketAddr) {
        self.heard(from);
        self.recorded(bytes);
    }

    fn heard(&self, from: SocketAddr) {
        self.table().touch(from, Instant::now());
    }

    fn recorded(&self, bytes: &[u8]) {
        if let Some(t) = &self.tap {
            t.record(bytes);
        }
    }

    fn sending(&self, bytes: &[u8]) {
        if let Some(t) = &self.tap {
            t.record(bytes);
        }
    }

    fn sent(&self, r: &io::Result<usize>) {
        if r.is_err() {
            self.send_errors.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn destinations(&self, now: Instant) -> Vec<SocketAddr> {
        let mut out: Vec<SocketAddr> = self.target.into_iter().collect();
        for peer in self.table().live(now) {
            if !out.contains(&peer) {
                out.push(peer);
            }
        }
        out
    }

    fn table(&self) -> std::sync::MutexGuard<'_, PeerTable> {
        // The table is never left half-updated, so a poisoned lock is still usable.
        self.peers.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// Binds the socket for `url` at the already resolved address: `udpin` binds it, `udpout`
/// binds an ephemeral port (on loopback when the target is) and returns the target.
fn bind_socket(
    url: &EndpointUrl,
    resolved: SocketAddr,
) -> io::Result<(std::net::UdpSocket, Option<SocketAddr>)> {
    let (socket, target) = match url.mode {
        UdpMode::In => (std::net::UdpSocket::bind(resolved)?, None),
        UdpMode::Out => {
            let local_ip = match resolved.ip() {
                ip if ip.is_loopback() => ip,
                IpAddr::V4(_) => IpAddr::V4(Ipv4Addr::UNSPECIFIED),
                IpAddr::V6(_) => IpAddr::V6(std::net::Ipv6Addr::UNSPECIFIED),
            };
            (
                std::net::UdpSocket::bind(SocketAddr::new(local_ip, 0))?,
                Some(resolved),
            )
        }
    };
    // A larger receive buffer rides out bursts (a junk flood, a GCS burst) without the
    // kernel dropping the odometry sample that must be answered. Best effort: the kernel
    // caps it at net.core.rmem_max.
    if let Err(e) = socket2::SockRef::from(&socket).set_recv_buffer_size(RECV_BUFFER_BYTES) {
        tracing::debug!("{url}: cannot enlarge the receive buffer: {e}");
    }
    Ok((socket, target))
}

fn no_address(url: &EndpointUrl) -> io::Error {
    io::Error::new(
        io::ErrorKind::NotFound,
        format!("{url}: host resolves to no address"),
    )
}

/// The accessors both endpoint kinds share (each has a `socket` and a `book`).
macro_rules! book_accessors {
    () => {
        /// Records every datagram in and out of this endpoint in a telemetry log.
        pub fn set_tap(&mut self, tlog: std::sync::Arc<super::tlog::Tlog>) {
            self.book.tap = Some(tlog);
        }

        pub fn url(&self) -> &EndpointUrl {
            &self.book.url
        }

        pub fn local_addr(&self) -> io::Result<SocketAddr> {
            self.socket.local_addr()
        }

        pub fn send_errors(&self) -> u64 {
            self.book.send_errors.load(Ordering::Relaxed)
        }
    };
}

/// One UDP endpoint for the async side (the ground stations): its socket, its peers, and
/// its send error counter.
pub struct Endpoint {
    socket: UdpSocket,
    book: Book,
}

impl Endpoint {
    /// Binds with the default peer bound and expiry.
    pub async fn bind(url: &EndpointUrl) -> io::Result<Endpoint> {
        Self::bind_with(url, DEFAULT_MAX_PEERS, DEFAULT_PEER_EXPIRY).await
    }

    pub async fn bind_with(
        url: &EndpointUrl,
        max_peers: usize,
        peer_expiry: Duration,
    ) -> io::Result<Endpoint> {
        let resolved = tokio::net::lookup_host((url.host.as_str(), url.port))
            .await?
            .next()
            .ok_or_else(|| no_address(url))?;
        let (socket, target) = bind_socket(url, resolved)?;
        socket.set_nonblocking(true)?;
        Ok(Endpoint {
            socket: UdpSocket::from_std(socket)?,
            book: Book::new(url, target, max_peers, peer_expiry),
        })
    }

    book_accessors!();

    /// Receives one datagram and records its sender as a live peer.
    pub async fn recv(&self, buf: &mut [u8]) -> io::Result<(usize, SocketAddr)> {
        let (n, from) = self.socket.recv_from(buf).await?;
        self.book.received(&buf[..n], from);
        Ok((n, from))
    }

    /// Sends to the fixed target (udpout) and every live peer. A failure to one destination is
    /// counted and does not stop the others; returns how many sends succeeded.
    pub async fn send_all(&self, bytes: &[u8]) -> usize {
        let mut sent = 0;
        for addr in self.destinations(Instant::now()) {
            if self.send_to(bytes, addr).await.is_ok() {
                sent += 1;
            }
        }
        sent
    }

    /// Sends to one address; a failure is counted and returned.
    pub async fn send_to(&self, bytes: &[u8], addr: SocketAddr) -> io::Result<usize> {
        self.book.sending(bytes);
        let r = self.socket.send_to(bytes, addr).await;
        self.book.sent(&r);
        r
    }

    /// Where [`Endpoint::send_all`] would send at `now`: the target first, then live peers.
    pub fn destinations(&self, now: Instant) -> Vec<SocketAddr> {
        self.book.destinations(now)
    }

    /// A copy of the peer table.
    pub fn peers(&self) -> PeerTable {
        self.book.table().clone()
    }
}

/// The same endpoint on a blocking socket, for the vehicle link's own thread: a thread
/// parked in `recvfrom` is woken straight by the sender's datagram (a synchronous wake-up
/// that keeps the two on one CPU), where a runtime parked in `epoll_wait` on an idle vCPU
/// costs tens of microseconds more per sample (docs/benchmarks.md, "Latency").
pub struct BlockingEndpoint {
    socket: std::net::UdpSocket,
    read_timeout: Duration,
    book: Book,
}

impl BlockingEndpoint {
    /// Binds with the default peer bound and expiry; [`BlockingEndpoint::recv`] returns
    /// `Ok(None)` after `read_timeout` without a datagram so its thread can check for stop.
    pub fn bind(url: &EndpointUrl, read_timeout: Duration) -> io::Result<BlockingEndpoint> {
        use std::net::ToSocketAddrs;
        let resolved = (url.host.as_str(), url.port)
            .to_socket_addrs()?
            .next()
            .ok_or_else(|| no_address(url))?;
        let (socket, target) = bind_socket(url, resolved)?;
        socket.set_read_timeout(Some(read_timeout))?;
        Ok(BlockingEndpoint {
            socket,
            read_timeout,
            book: Book::new(url, target, DEFAULT_MAX_PEERS, DEFAULT_PEER_EXPIRY),
        })
    }

    book_accessors!();

    /// The longest [`BlockingEndpoint::recv`] blocks.
    pub fn read_timeout(&self) -> Duration {
        self.read_timeout
    }

    /// Waits up to the read timeout for one datagram (`Ok(None)` if none came), records it
    /// in the tap and its sender as a live peer.
    pub fn recv(&self, buf: &mut [u8]) -> io::Result<Option<(usize, SocketAddr)>> {
        match self.socket.recv_from(buf) {
            Ok((n, from)) => {
                self.book.received(&buf[..n], from);
                Ok(Some((n, from)))
            }
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                ) =>
            {
                Ok(None)
            }
            Err(e) => Err(e),
        }
    }

    /// Records `from` (a sender [`BlockingEndpoint::recv`] returned) as a live peer.
    pub fn heard(&self, from: SocketAddr) {
        self.book.heard(from);
    }

    /// Sends to the fixed target (udpout) and every live peer; returns how many succeeded.
    pub fn send_all(&self, bytes: &[u8]) -> usize {
        self.book
            .destinations(Instant::now())
            .into_iter()
            .filter(|a| self.send_to(bytes, *a).is_ok())
            .count()
    }

    /// Sends to one address (UDP: returns once the kernel has the datagram); a failure is
    /// counted and returned.
    pub fn send_to(&self, bytes: &[u8], addr: SocketAddr) -> io::Result<usize> {
        self.book.sending(bytes);
        let r = self.socket.send_to(bytes, addr);
        self.book.sent(&r);
        r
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

    fn addr(port: u16) -> SocketAddr {
        SocketAddr::from(([127, 0, 0, 1], port))
    }

    #[test]
    fn peer_table_is_bounded_and_evicts_the_oldest() {
        let t0 = Instant::now();
        let mut t = PeerTable::new(3, Duration::from_secs(10));
        for (i, p) in [1, 2, 3].into_iter().enumerate() {
            assert!(t.touch(addr(p), t0 + Duration::from_secs(i as u64)));
        }
        assert!(
            !t.touch(addr(1), t0 + Duration::from_secs(3)),
            "known peer refreshed"
        );
        assert!(t.touch(addr(4), t0 + Duration::from_secs(4)));
        assert_eq!(t.len(), 3);
        assert_eq!(t.evictions(), 1);
        let mut live = t.live(t0 + Duration::from_secs(4));
        live.sort();
        assert_eq!(
            live,
            vec![addr(1), addr(3), addr(4)],
            "peer 2 was the oldest"
        );
    }

    #[test]
    fn peer_table_expires_silent_peers() {
        let t0 = Instant::now();
        let mut t = PeerTable::new(16, Duration::from_secs(5));
        t.touch(addr(1), t0);
        t.touch(addr(2), t0 + Duration::from_secs(4));
        assert_eq!(t.live(t0 + Duration::from_secs(6)), vec![addr(2)]);
        assert_eq!(t.expire(t0 + Duration::from_secs(6)), 1);
        assert_eq!(t.len(), 1);
        // An expired slot is reused without counting an eviction.
        let mut small = PeerTable::new(1, Duration::from_secs(5));
        small.touch(addr(1), t0);
        small.touch(addr(2), t0 + Duration::from_secs(6));
        assert_eq!(small.evictions(), 0);
    }

    #[tokio::test]
    async fn udpout_sends_to_its_target_and_hears_replies() {
        let wait = Duration::from_secs(5);
        let server = UdpSocket::bind("127.0.0.1:0").await.expect("bind");
        let port = server.local_addr().expect("addr").port();
        let url = EndpointUrl::parse(&format!("udpout:127.0.0.1:{port}")).expect("url");
        let ep = Endpoint::bind(&url).await.expect("endpoint");
        assert!(ep.local_addr().expect("local").ip().is_loopback());
        assert_eq!(ep.send_all(b"ping").await, 1);

        let mut buf = [0u8; 64];
        let (n, from) = tokio::time::timeout(wait, server.recv_from(&mut buf))
            .await
            .expect("server recv in time")
            .expect("recv");
        assert_eq!(&buf[..n], b"ping");
        server.send_to(b"pong", from).await.expect("reply");
        let (n, _) = tokio::time::timeout(wait, ep.recv(&mut buf))
            .await
            .expect("endpoint recv in time")
            .expect("recv");
        assert_eq!(&buf[..n], b"pong");
        // The replying target is not sent to twice.
        assert_eq!(ep.destinations(Instant::now()).len(), 1);
    }

    #[test]
    fn blocking_udpin_times_out_then_answers_every_peer() {
        let url = EndpointUrl::parse("udpin:127.0.0.1:0").expect("url");
        let ep = BlockingEndpoint::bind(&url, Duration::from_millis(20)).expect("bind");
        let local = ep.local_addr().expect("local");
        let mut buf = [0u8; 64];
        assert!(
            ep.recv(&mut buf).expect("recv").is_none(),
            "nothing sent yet: the read timeout returns None, not an error"
        );
        let a = std::net::UdpSocket::bind("127.0.0.1:0").expect("a");
        let b = std::net::UdpSocket::bind("127.0.0.1:0").expect("b");
        for s in [&a, &b] {
            s.set_read_timeout(Some(Duration::from_secs(5)))
                .expect("timeout");
            s.send_to(b"odometry", local).expect("send");
        }
        let mut senders = Vec::new();
        for _ in 0..2 {
            let deadline = Instant::now() + Duration::from_secs(5);
            loop {
                assert!(Instant::now() < deadline, "datagram not received in time");
                if let Some((n, from)) = ep.recv(&mut buf).expect("recv") {
                    assert_eq!(&buf[..n], b"odometry");
                    senders.push(from);
                    break;
                }
            }
        }
        assert_eq!(ep.send_all(b"none"), 0, "a sender is a peer once heard");
        for from in senders {
            ep.heard(from);
        }
        assert_eq!(ep.send_all(b"heartbeat"), 2, "both peers are live");
        for s in [&a, &b] {
            let (n, from) = s.recv_from(&mut buf).expect("heartbeat");
            assert_eq!((&buf[..n], from), (&b"heartbeat"[..], local));
        }
        assert_eq!(ep.send_errors(), 0);
    }
}
