//! UDP endpoints (`udpin:` / `udpout:`) on our own socket, with a bounded peer table so every
//! ground station that talks to us is answered, not only the last one; byte-stream links
//! (`tcp:`, `tcpin:`, `serial:`) in [`stream`].

mod peers;
pub mod stream;
mod url;

pub use peers::{DEFAULT_MAX_PEERS, DEFAULT_PEER_EXPIRY, PeerTable};
pub use stream::{Deliver, FrameBuf, SERIAL_PEER, StreamEndpoint};
pub use url::{EndpointUrl, LinkUrl, SerialUrl, TcpMode, TcpUrl, URL_FORMS, UdpMode, UrlError};

use std::io;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use tokio::net::UdpSocket;

/// Requested socket receive buffer, bytes (Linux default 208 KiB holds ~250 datagrams).
pub const RECV_BUFFER_BYTES: usize = 4 << 20;

/// What both endpoint kinds keep beside their socket: the URL, the `udpout` target, the
/// peers heard from, the send error counter and the telemetry log.
struct EndpointState {
    url: EndpointUrl,
    /// The `udpout` target; always sent to.
    target: Option<SocketAddr>,
    peers: Mutex<PeerTable>,
    send_errors: AtomicU64,
    /// `--tlog`: every datagram in and out is recorded.
    tlog: Option<std::sync::Arc<super::tlog::Tlog>>,
}

impl EndpointState {
    fn new(
        url: &EndpointUrl,
        target: Option<SocketAddr>,
        max_peers: usize,
        expiry: Duration,
    ) -> EndpointState {
        EndpointState {
            url: url.clone(),
            target,
            peers: Mutex::new(PeerTable::new(max_peers, expiry)),
            send_errors: AtomicU64::new(0),
            tlog: None,
        }
    }

    /// Records a received datagram: its sender becomes a live peer (any sender, even one
    /// whose bytes later fail to decode; the table bound limits what that costs).
    fn received(&self, bytes: &[u8], from: SocketAddr) {
        self.peer_table().touch(from, Instant::now());
        self.log(bytes);
    }

    /// Writes a datagram in or out to the telemetry log, if there is one.
    fn log(&self, bytes: &[u8]) {
        if let Some(t) = &self.tlog {
            t.record(bytes);
        }
    }

    fn count_send_result(&self, r: &io::Result<usize>) {
        if r.is_err() {
            self.send_errors.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn destinations(&self, now: Instant) -> Vec<SocketAddr> {
        let mut out: Vec<SocketAddr> = self.target.into_iter().collect();
        for peer in self.peer_table().live(now) {
            if !out.contains(&peer) {
                out.push(peer);
            }
        }
        out
    }

    fn peer_table(&self) -> std::sync::MutexGuard<'_, PeerTable> {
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

/// The accessors both endpoint kinds share (each has a `socket` and a `state`).
macro_rules! endpoint_accessors {
    () => {
        /// Records every datagram in and out of this endpoint in a telemetry log.
        pub fn set_tap(&mut self, tlog: std::sync::Arc<super::tlog::Tlog>) {
            self.state.tlog = Some(tlog);
        }

        pub fn url(&self) -> &EndpointUrl {
            &self.state.url
        }

        pub fn local_addr(&self) -> io::Result<SocketAddr> {
            self.socket.local_addr()
        }

        pub fn send_errors(&self) -> u64 {
            self.state.send_errors.load(Ordering::Relaxed)
        }
    };
}

/// One UDP endpoint for the async side (the ground stations): its socket, its peers, and
/// its send error counter.
pub struct Endpoint {
    socket: UdpSocket,
    state: EndpointState,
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
            state: EndpointState::new(url, target, max_peers, peer_expiry),
        })
    }

    endpoint_accessors!();

    /// Receives one datagram and records its sender as a live peer.
    pub async fn recv(&self, buf: &mut [u8]) -> io::Result<(usize, SocketAddr)> {
        let (n, from) = self.socket.recv_from(buf).await?;
        self.state.received(&buf[..n], from);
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
        self.state.log(bytes);
        let r = self.socket.send_to(bytes, addr).await;
        self.state.count_send_result(&r);
        r
    }

    /// Where [`Endpoint::send_all`] would send at `now`: the target first, then live peers.
    pub fn destinations(&self, now: Instant) -> Vec<SocketAddr> {
        self.state.destinations(now)
    }

    /// A copy of the peer table.
    pub fn peers(&self) -> PeerTable {
        self.state.peer_table().clone()
    }
}

/// The same endpoint on a blocking socket, for the vehicle link's own thread: a thread
/// parked in `recvfrom` is woken straight by the sender's datagram (a synchronous wake-up
/// that keeps the two on one CPU), where a runtime parked in `epoll_wait` on an idle vCPU
/// costs tens of microseconds more per sample (docs/benchmarks.md, "Latency").
pub struct BlockingEndpoint {
    socket: std::net::UdpSocket,
    read_timeout: Duration,
    state: EndpointState,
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
            state: EndpointState::new(url, target, DEFAULT_MAX_PEERS, DEFAULT_PEER_EXPIRY),
        })
    }

    endpoint_accessors!();

    /// The longest [`BlockingEndpoint::recv`] blocks.
    pub fn read_timeout(&self) -> Duration {
        self.read_timeout
    }

    /// Waits up to the read timeout for one datagram (`Ok(None)` if none came), records it
    /// in the tap and its sender as a live peer.
    pub fn recv(&self, buf: &mut [u8]) -> io::Result<Option<(usize, SocketAddr)>> {
        match self.socket.recv_from(buf) {
            Ok((n, from)) => {
                self.state.received(&buf[..n], from);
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

    /// Sends to the fixed target (udpout) and every live peer; returns how many succeeded.
    pub fn send_all(&self, bytes: &[u8]) -> usize {
        self.state
            .destinations(Instant::now())
            .into_iter()
            .filter(|a| self.send_to(bytes, *a).is_ok())
            .count()
    }

    /// Sends to one address (UDP: returns once the kernel has the datagram); a failure is
    /// counted and returned.
    pub fn send_to(&self, bytes: &[u8], addr: SocketAddr) -> io::Result<usize> {
        self.state.log(bytes);
        let r = self.socket.send_to(bytes, addr);
        self.state.count_send_result(&r);
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
        for _ in 0..2 {
            let deadline = Instant::now() + Duration::from_secs(5);
            loop {
                assert!(Instant::now() < deadline, "datagram not received in time");
                if let Some((n, from)) = ep.recv(&mut buf).expect("recv") {
                    assert!(
                        from == a.local_addr().expect("a") || from == b.local_addr().expect("b")
                    );
                    assert_eq!(&buf[..n], b"odometry");
                    break;
                }
            }
        }
        assert_eq!(ep.send_all(b"heartbeat"), 2, "both senders are live peers");
        for s in [&a, &b] {
            let (n, from) = s.recv_from(&mut buf).expect("heartbeat");
            assert_eq!((&buf[..n], from), (&b"heartbeat"[..], local));
        }
        assert_eq!(ep.send_errors(), 0);
    }
}
