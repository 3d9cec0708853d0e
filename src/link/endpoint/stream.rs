//! Byte-stream links: `tcp:` (connect; reconnect with back-off when the peer goes away),
//! `tcpin:` (listen; a bounded set of peers, each sent everything) and `serial:` (a tty;
//! reopened with back-off when it comes back). Each connection has a reader thread that finds
//! frames with a [`StreamFramer`] and hands every whole frame to the link's consumer, as a UDP
//! endpoint hands on a datagram, and a writer thread fed by a bounded queue, so a send never
//! blocks the caller. A lost connection at run time is silence, reported once as a warning.

use std::io::{self, Read, Write};
use std::net::{IpAddr, Ipv4Addr, SocketAddr, TcpListener, TcpStream, ToSocketAddrs};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, SyncSender, TrySendError};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use mavlink::consts::MAX_FRAME_SIZE;

use super::url::{LinkUrl, SerialUrl, TcpMode, TcpUrl};
use crate::link::codec::{LinkStats, StreamFramer};
use crate::link::tlog::Tlog;

/// The address a serial line's one peer goes by (a serial line has no address).
pub const SERIAL_PEER: SocketAddr = SocketAddr::new(IpAddr::V4(Ipv4Addr::UNSPECIFIED), 0);
/// First wait before reconnecting (`tcp:`) or reopening (`serial:`); doubles per failure.
pub const RECONNECT_FIRST: Duration = Duration::from_millis(500);
/// Longest wait between reconnection attempts.
pub const RECONNECT_MAX: Duration = Duration::from_secs(5);
/// Longest a `tcp:` connection attempt may take.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(2);
/// How often blocked reads and the accept loop look at the stop flag.
const POLL: Duration = Duration::from_millis(50);
/// Longest one frame's write may wait (a line slower than the traffic, a peer not reading);
/// past it the frame is lost and counted, the link stays.
const WRITE_TIMEOUT: Duration = Duration::from_secs(1);
/// Frames queued to one peer's writer before new ones are dropped (and counted).
const SEND_QUEUE_FRAMES: usize = 256;
/// Bytes read per call.
const READ_CHUNK_BYTES: usize = 4096;

/// Where each whole received frame goes: the peer it came from and its bytes.
pub type Deliver = Arc<dyn Fn(SocketAddr, &[u8]) + Send + Sync>;

/// One frame in a fixed buffer, so queueing a frame allocates nothing (the vehicle link's
/// per-sample path).
#[derive(Clone, Copy)]
pub struct FrameBuf {
    len: usize,
    bytes: [u8; MAX_FRAME_SIZE],
}

impl FrameBuf {
    /// A copy of `frame`; `None` if it is longer than a MAVLink frame can be.
    pub fn new(frame: &[u8]) -> Option<FrameBuf> {
        let mut bytes = [0u8; MAX_FRAME_SIZE];
        bytes.get_mut(..frame.len())?.copy_from_slice(frame);
        Some(FrameBuf {
            len: frame.len(),
            bytes,
        })
    }

    pub fn as_slice(&self) -> &[u8] {
        &self.bytes[..self.len]
    }
}

/// A connected peer: its address and its writer's queue.
struct Peer {
    addr: SocketAddr,
    id: u64,
    queue: SyncSender<FrameBuf>,
}

/// What the link's threads share.
struct Shared {
    url: LinkUrl,
    max_peers: usize,
    peers: Mutex<Vec<Peer>>,
    next_id: AtomicU64,
    /// Junk, bad CRCs and frames cut off by a closing peer, over all connections.
    framing: Mutex<LinkStats>,
    send_errors: AtomicU64,
    tlog: Option<Arc<Tlog>>,
    deliver: Deliver,
    stop: AtomicBool,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // Plain values, each written whole: a poisoned lock is still usable.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// One stream link (TCP or serial) and its threads; dropping it stops them.
pub struct StreamEndpoint {
    shared: Arc<Shared>,
    local: Option<SocketAddr>,
}

impl StreamEndpoint {
    /// Opens `url` and starts its threads: a `tcp:` peer must accept the first connection, a
    /// `tcpin:` address must be free, a `serial:` device must open; each error names the URL.
    /// Every whole frame received goes to `deliver`; `tlog` records every frame in and out.
    pub fn open(
        url: &LinkUrl,
        max_peers: usize,
        tlog: Option<Arc<Tlog>>,
        deliver: Deliver,
    ) -> io::Result<StreamEndpoint> {
        let shared = Arc::new(Shared {
            url: url.clone(),
            max_peers: max_peers.max(1),
            peers: Mutex::new(Vec::new()),
            next_id: AtomicU64::new(0),
            framing: Mutex::new(LinkStats::default()),
            send_errors: AtomicU64::new(0),
            tlog,
            deliver,
            stop: AtomicBool::new(false),
        });
        let named =
            |what: &str, e: io::Error| io::Error::new(e.kind(), format!("{url}: {what}: {e}"));
        let local = match url {
            LinkUrl::Tcp(t) if t.mode == TcpMode::Connect => {
                let stream = connect(t).map_err(|e| named("cannot connect", e))?;
                let s = shared.clone();
                let t = t.clone();
                spawn(url, move || keep_connected(&s, &t, stream))?;
                None
            }
            LinkUrl::Tcp(t) => {
                let listener = TcpListener::bind((t.host.as_str(), t.port))
                    .map_err(|e| named("cannot listen", e))?;
                listener.set_nonblocking(true)?;
                let local = listener.local_addr().ok();
                let s = shared.clone();
                spawn(url, move || accept_peers(&s, &listener))?;
                local
            }
            LinkUrl::Serial(su) => {
                let port = open_serial(su).map_err(|e| named("cannot open", e))?;
                let s = shared.clone();
                let su = su.clone();
                spawn(url, move || keep_serial(&s, &su, port))?;
                None
            }
            LinkUrl::Udp(_) => {
                return Err(io::Error::new(
                    io::ErrorKind::InvalidInput,
                    format!("{url}: not a stream link"),
                ));
            }
        };
        Ok(StreamEndpoint { shared, local })
    }

    pub fn url(&self) -> &LinkUrl {
        &self.shared.url
    }

    /// The listening address of a `tcpin:` link.
    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.local
    }

    /// The connected peers, in the order they came.
    pub fn destinations(&self) -> Vec<SocketAddr> {
        lock(&self.shared.peers).iter().map(|p| p.addr).collect()
    }

    /// Queues one frame, `bytes`, to the peer at `addr`; a peer that is gone or too far
    /// behind is an error, counted.
    pub fn send_to(&self, bytes: &[u8], addr: SocketAddr) -> io::Result<usize> {
        let Some(frame) = FrameBuf::new(bytes) else {
            self.shared.send_errors.fetch_add(1, Ordering::Relaxed);
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                format!("{}: {} bytes are no frame", self.shared.url, bytes.len()),
            ));
        };
        let queued = lock(&self.shared.peers)
            .iter()
            .find(|p| p.addr == addr)
            // Err(true): the queue is full; Err(false): the writer is gone.
            .map(|p| {
                p.queue
                    .try_send(frame)
                    .map_err(|e| matches!(e, TrySendError::Full(_)))
            });
        let r = match queued {
            Some(Ok(())) => {
                if let Some(t) = &self.shared.tlog {
                    t.record(bytes);
                }
                Ok(bytes.len())
            }
            Some(Err(true)) => Err(io::Error::new(
                io::ErrorKind::WouldBlock,
                format!(
                    "{}: peer {addr} is not reading; frame dropped",
                    self.shared.url
                ),
            )),
            _ => Err(io::Error::new(
                io::ErrorKind::NotConnected,
                format!("{}: no peer {addr}", self.shared.url),
            )),
        };
        if r.is_err() {
            self.shared.send_errors.fetch_add(1, Ordering::Relaxed);
        }
        r
    }

    /// Queues `bytes` to every connected peer; returns how many took it.
    pub fn send_all(&self, bytes: &[u8]) -> usize {
        self.destinations()
            .into_iter()
            .filter(|a| self.send_to(bytes, *a).is_ok())
            .count()
    }

    pub fn send_errors(&self) -> u64 {
        self.shared.send_errors.load(Ordering::Relaxed)
    }

    /// The faults the stream framing found (junk bytes, bad CRCs, frames cut off); whole
    /// frames are counted by the consumer's decoder.
    pub fn framing_stats(&self) -> LinkStats {
        *lock(&self.shared.framing)
    }
}

impl Drop for StreamEndpoint {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        // The writers end with their queues; the readers within one poll period.
        lock(&self.shared.peers).clear();
    }
}

fn spawn(url: &LinkUrl, f: impl FnOnce() + Send + 'static) -> io::Result<()> {
    std::thread::Builder::new()
        .name("holdfast-link".into())
        .spawn(f)
        .map(drop)
        .map_err(|e| io::Error::new(e.kind(), format!("{url}: cannot start its thread: {e}")))
}

fn connect(t: &TcpUrl) -> io::Result<TcpStream> {
    let mut last = io::Error::new(io::ErrorKind::NotFound, "host resolves to no address");
    for addr in (t.host.as_str(), t.port).to_socket_addrs()? {
        match TcpStream::connect_timeout(&addr, CONNECT_TIMEOUT) {
            Ok(s) => return Ok(s),
            Err(e) => last = e,
        }
    }
    Err(last)
}

fn open_serial(s: &SerialUrl) -> io::Result<Box<dyn serialport::SerialPort>> {
    serialport::new(&s.device, s.baud)
        .timeout(POLL)
        .open()
        .map_err(io::Error::from)
}

/// Sleeps `d` in poll-sized slices; false if the link was stopped meanwhile.
fn wait(shared: &Shared, d: Duration) -> bool {
    let mut left = d;
    while !left.is_zero() {
        if shared.stop.load(Ordering::Relaxed) {
            return false;
        }
        let slice = left.min(POLL);
        std::thread::sleep(slice);
        left -= slice;
    }
    !shared.stop.load(Ordering::Relaxed)
}

/// Retries `attempt` with a doubling back-off until it succeeds (or the link stops).
fn with_backoff<T>(shared: &Shared, mut attempt: impl FnMut() -> io::Result<T>) -> Option<T> {
    let mut delay = RECONNECT_FIRST;
    loop {
        if !wait(shared, delay) {
            return None;
        }
        match attempt() {
            Ok(x) => return Some(x),
            Err(e) => tracing::debug!("{}: still away: {e}", shared.url),
        }
        delay = (delay * 2).min(RECONNECT_MAX);
    }
}

/// Serves `conn` and, whenever it ends, opens it again with back-off (until the link stops):
/// `tcp:` reconnects, `serial:` reopens the device.
fn keep_open<C>(
    shared: &Arc<Shared>,
    mut conn: C,
    mut reopen: impl FnMut() -> io::Result<C>,
    mut serve_one: impl FnMut(C),
) {
    loop {
        serve_one(conn);
        match with_backoff(shared, &mut reopen) {
            Some(c) => {
                tracing::info!("{}: link back", shared.url);
                conn = c;
            }
            None => return,
        }
    }
}

/// `tcp:`: one connection at a time, to the URL's address.
fn keep_connected(shared: &Arc<Shared>, t: &TcpUrl, stream: TcpStream) {
    keep_open(
        shared,
        stream,
        || connect(t),
        |stream: TcpStream| {
            let peer = stream
                .peer_addr()
                .unwrap_or(SocketAddr::new(IpAddr::V4(Ipv4Addr::UNSPECIFIED), t.port));
            serve(shared, peer, stream);
        },
    );
}

/// `serial:`: the line's one peer.
fn keep_serial(shared: &Arc<Shared>, s: &SerialUrl, port: Box<dyn serialport::SerialPort>) {
    keep_open(
        shared,
        port,
        || open_serial(s),
        |port: Box<dyn serialport::SerialPort>| serve(shared, SERIAL_PEER, port),
    );
}

/// `tcpin:`: accepts peers up to the bound, each served on its own thread.
fn accept_peers(shared: &Arc<Shared>, listener: &TcpListener) {
    while !shared.stop.load(Ordering::Relaxed) {
        match listener.accept() {
            Ok((stream, addr)) => {
                if lock(&shared.peers).len() >= shared.max_peers {
                    tracing::warn!(
                        "{}: refusing {addr}: already {} peers",
                        shared.url,
                        shared.max_peers
                    );
                    continue;
                }
                let s = shared.clone();
                if let Err(e) = spawn(&shared.url, move || serve(&s, addr, stream)) {
                    tracing::warn!("{e}");
                }
            }
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => std::thread::sleep(POLL),
            Err(e) => {
                tracing::warn!("{}: accept failed: {e}", shared.url);
                std::thread::sleep(POLL);
            }
        }
    }
}

/// A connection: read on the serving thread, written by a writer split from it.
trait Connection: Read + Send {
    type Writer: Write + Send + 'static;
    /// Makes reads wait at most [`POLL`] and returns a writer whose writes wait at most
    /// [`WRITE_TIMEOUT`].
    fn split(&mut self) -> io::Result<Self::Writer>;
}

impl Connection for TcpStream {
    type Writer = TcpStream;
    fn split(&mut self) -> io::Result<TcpStream> {
        // An accepted socket must block (with the timeouts), not inherit the listener's
        // non-blocking mode.
        self.set_nonblocking(false)?;
        self.set_nodelay(true)?;
        self.set_read_timeout(Some(POLL))?;
        self.set_write_timeout(Some(WRITE_TIMEOUT))?;
        self.try_clone()
    }
}

impl Connection for Box<dyn serialport::SerialPort> {
    type Writer = Box<dyn serialport::SerialPort>;
    fn split(&mut self) -> io::Result<Self::Writer> {
        // Each handle has its own timeout.
        self.set_timeout(POLL)?;
        let mut writer = self.try_clone()?;
        writer.set_timeout(WRITE_TIMEOUT)?;
        Ok(writer)
    }
}

/// Serves one connection until it ends: registers the peer, starts its writer, reads and
/// frames on this thread. The end is a warning and leaves the link otherwise as it was.
fn serve(shared: &Arc<Shared>, addr: SocketAddr, mut reader: impl Connection) {
    let mut writer = match reader.split() {
        Ok(w) => w,
        Err(e) => {
            tracing::warn!("{}: cannot serve {addr}: {e}", shared.url);
            return;
        }
    };
    let id = shared.next_id.fetch_add(1, Ordering::Relaxed);
    let (queue, frames) = mpsc::sync_channel::<FrameBuf>(SEND_QUEUE_FRAMES);
    let closed = Arc::new(AtomicBool::new(false));
    let writer_closed = closed.clone();
    let writer_shared = shared.clone();
    let spawned = spawn(&shared.url, move || {
        for frame in frames {
            match writer
                .write_all(frame.as_slice())
                .and_then(|()| writer.flush())
            {
                Ok(()) => {}
                // Too slow a line or a peer not reading: this frame is lost, the link stays.
                Err(e)
                    if matches!(
                        e.kind(),
                        io::ErrorKind::TimedOut | io::ErrorKind::WouldBlock
                    ) =>
                {
                    writer_shared.send_errors.fetch_add(1, Ordering::Relaxed);
                }
                Err(_) => break,
            }
        }
        writer_closed.store(true, Ordering::Relaxed);
    });
    if let Err(e) = spawned {
        tracing::warn!("{}: cannot serve {addr}: {e}", shared.url);
        return;
    }
    lock(&shared.peers).push(Peer { addr, id, queue });
    tracing::info!("{}: peer {addr} connected", shared.url);

    let mut framer = StreamFramer::new();
    let mut buf = [0u8; READ_CHUNK_BYTES];
    let frame = |f: &[u8]| {
        if let Some(t) = &shared.tlog {
            t.record(f);
        }
        (shared.deliver)(addr, f);
    };
    let end = loop {
        if shared.stop.load(Ordering::Relaxed) {
            break None;
        }
        if closed.load(Ordering::Relaxed) {
            break Some("cannot send".to_string());
        }
        match reader.read(&mut buf) {
            Ok(0) => break Some("closed by the peer".to_string()),
            Ok(n) => {
                let mut stats = lock(&shared.framing);
                framer.push(&buf[..n], &mut stats, &frame);
            }
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock
                        | io::ErrorKind::TimedOut
                        | io::ErrorKind::Interrupted
                ) => {}
            Err(e) => break Some(e.to_string()),
        }
    };
    framer.close(&mut lock(&shared.framing), &frame);
    lock(&shared.peers).retain(|p| p.id != id);
    if let Some(why) = end {
        tracing::warn!("{}: peer {addr} lost ({why})", shared.url);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::codec::{Decoder, Encoder};
    use mavlink::dialects::common::{HEARTBEAT_DATA, MavMessage};
    use std::sync::mpsc::Receiver;

    const WAIT: Duration = Duration::from_secs(5);

    fn collecting() -> (Deliver, Receiver<(SocketAddr, Vec<u8>)>) {
        let (tx, rx) = mpsc::channel();
        let tx = Mutex::new(tx);
        let deliver: Deliver = Arc::new(move |from, bytes: &[u8]| {
            let _ = lock(&tx).send((from, bytes.to_vec()));
        });
        (deliver, rx)
    }

    fn heartbeat() -> Vec<u8> {
        Encoder::new(255, 190).encode(&MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()))
    }

    fn until(what: &str, mut ok: impl FnMut() -> bool) {
        let deadline = std::time::Instant::now() + WAIT;
        while !ok() {
            assert!(std::time::Instant::now() < deadline, "{what}: not in time");
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    #[test]
    fn tcpin_frames_junk_and_split_frames_from_several_peers_and_answers_all() {
        let url = LinkUrl::parse("tcpin:127.0.0.1:0").expect("url");
        let (deliver, rx) = collecting();
        let ep = StreamEndpoint::open(&url, 2, None, deliver).expect("listen");
        let addr = ep.local_addr().expect("bound");
        let mut a = TcpStream::connect(addr).expect("a");
        let mut b = TcpStream::connect(addr).expect("b");
        until("both peers", || ep.destinations().len() == 2);
        let hb = heartbeat();
        a.write_all(&[0x00, 0x11, 0x22]).expect("junk");
        a.write_all(&hb[..5]).expect("half");
        a.flush().expect("flush");
        std::thread::sleep(Duration::from_millis(20));
        a.write_all(&hb[5..]).expect("rest");
        b.write_all(&hb).expect("b frame");
        let mut from = Vec::new();
        for _ in 0..2 {
            let (peer, bytes) = rx.recv_timeout(WAIT).expect("a frame");
            assert_eq!(bytes, hb);
            from.push(peer);
        }
        from.sort();
        let mut want = vec![a.local_addr().expect("a"), b.local_addr().expect("b")];
        want.sort();
        assert_eq!(from, want);
        let framing = ep.framing_stats();
        assert_eq!((framing.bad_magic_bytes, framing.resyncs), (3, 1));

        // A third peer is over the bound and is refused.
        let mut c = TcpStream::connect(addr).expect("c");
        c.set_read_timeout(Some(WAIT)).expect("timeout");
        let mut one = [0u8; 1];
        assert!(matches!(c.read(&mut one), Ok(0) | Err(_)), "refused");

        assert_eq!(ep.send_all(&hb), 2);
        for s in [&mut a, &mut b] {
            s.set_read_timeout(Some(WAIT)).expect("timeout");
            let mut got = vec![0u8; hb.len()];
            s.read_exact(&mut got).expect("answer");
            assert_eq!(got, hb);
        }
        // A peer closing mid-frame: counted, the others kept.
        a.write_all(&hb[..7]).expect("partial");
        drop(a);
        until("a gone", || ep.destinations().len() == 1);
        assert_eq!(ep.framing_stats().truncated, 1);
        assert_eq!(ep.send_all(&hb), 1);
        let mut d = Decoder::new();
        assert!(d.decode(&hb)[0].is_ok());
    }

    #[test]
    fn tcp_refused_at_start_is_an_error_naming_the_url_then_reconnects_at_run_time() {
        let listener = TcpListener::bind("127.0.0.1:0").expect("port");
        let port = listener.local_addr().expect("addr").port();
        drop(listener);
        let url = LinkUrl::parse(&format!("tcp:127.0.0.1:{port}")).expect("url");
        let (deliver, rx) = collecting();
        let e = StreamEndpoint::open(&url, 1, None, deliver.clone())
            .err()
            .expect("nobody listens");
        assert!(
            e.to_string().contains(&format!("tcp:127.0.0.1:{port}")),
            "{e}"
        );
        assert!(e.to_string().contains("cannot connect"), "{e}");

        let listener = TcpListener::bind(("127.0.0.1", port)).expect("listen again");
        let ep = StreamEndpoint::open(&url, 1, None, deliver).expect("connects");
        let (first, _) = listener.accept().expect("first connection");
        until("connected", || ep.destinations().len() == 1);
        drop(first);
        until("lost", || ep.destinations().is_empty());
        // Comes back by itself, within the first back-off.
        let (mut second, _) = listener.accept().expect("reconnected");
        until("connected again", || ep.destinations().len() == 1);
        second.write_all(&heartbeat()).expect("frame");
        assert_eq!(rx.recv_timeout(WAIT).expect("frame").1, heartbeat());
    }

    #[test]
    fn every_frame_in_and_out_goes_to_the_tlog() {
        let path =
            std::env::temp_dir().join(format!("holdfast-stream-{}.tlog", std::process::id()));
        let tlog = Arc::new(Tlog::create(&path).expect("tlog"));
        let url = LinkUrl::parse("tcpin:127.0.0.1:0").expect("url");
        let (deliver, rx) = collecting();
        let ep = StreamEndpoint::open(&url, 1, Some(tlog.clone()), deliver).expect("listen");
        let mut peer = TcpStream::connect(ep.local_addr().expect("bound")).expect("connect");
        let hb = heartbeat();
        peer.write_all(&[0x01, 0x02]).expect("junk");
        peer.write_all(&hb).expect("in");
        rx.recv_timeout(WAIT).expect("frame in");
        assert_eq!(ep.send_all(&hb), 1);
        tlog.flush();
        let bytes = std::fs::read(&path).expect("read tlog");
        let _ = std::fs::remove_file(&path);
        // Two records (8-byte time stamp + frame); the junk is not logged.
        assert_eq!(bytes.len(), 2 * (8 + hb.len()));
        assert_eq!(&bytes[8..8 + hb.len()], &hb[..]);
    }

    #[test]
    fn a_missing_serial_device_is_an_error_naming_it() {
        let url = LinkUrl::parse("serial:/dev/holdfast-no-such-tty:115200").expect("url");
        let (deliver, _rx) = collecting();
        let e = StreamEndpoint::open(&url, 1, None, deliver)
            .err()
            .expect("no device");
        assert!(
            e.to_string()
                .contains("serial:/dev/holdfast-no-such-tty:115200"),
            "{e}"
        );
    }

    #[test]
    fn a_serial_line_carries_frames_both_ways_and_survives_its_device_going_away() {
        use serialport::{SerialPort, TTYPort};
        let (mut master, slave) = TTYPort::pair().expect("pty pair");
        let device = slave.name().expect("slave name");
        let url = LinkUrl::parse(&format!("serial:{device}:115200")).expect("url");
        let (deliver, rx) = collecting();
        let ep = StreamEndpoint::open(&url, 1, None, deliver).expect("open");
        drop(slave);
        let hb = heartbeat();
        master.write_all(&[0x55, 0x55]).expect("junk");
        master.write_all(&hb).expect("frame");
        let (peer, bytes) = rx.recv_timeout(WAIT).expect("frame");
        assert_eq!((peer, bytes), (SERIAL_PEER, hb.clone()));
        assert_eq!(ep.send_all(&hb), 1);
        master.set_timeout(WAIT).expect("timeout");
        let mut got = vec![0u8; hb.len()];
        master.read_exact(&mut got).expect("answer");
        assert_eq!(got, hb);
        assert_eq!(ep.framing_stats().bad_magic_bytes, 2);
        drop(master);
        until("line lost", || ep.destinations().is_empty());
        assert_eq!(ep.send_all(&hb), 0, "silence, not a panic");
        assert_eq!(
            ep.send_to(&hb, SERIAL_PEER).ok(),
            None,
            "a send to it fails"
        );
        assert_eq!(ep.send_errors(), 1, "and is counted");
    }
}
