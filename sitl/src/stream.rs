//! The byte-stream side of the link: `tcp:` (connect), `tcpin:` (listen; serve the latest
//! autopilot that connected) and `serial:` (a tty). Frames are cut out of the stream here;
//! decoding is [`crate::link`]'s. A connection lost at run time is silence: `tcp:` and
//! `serial:` try again at most once per [`RETRY`], `tcpin:` waits for the next peer.

use std::io::{self, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::time::{Duration, Instant};

use mavlink::{MAV_STX, MAV_STX_V2};

/// Least time between two attempts to reconnect (`tcp:`) or reopen (`serial:`).
const RETRY: Duration = Duration::from_secs(1);
/// Longest a `tcp:` connection attempt or a serial write may block.
const WRITE_WAIT: Duration = Duration::from_secs(1);

/// What a stream link was opened on.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum StreamSpec {
    Tcp(SocketAddr),
    TcpIn(SocketAddr),
    Serial { device: String, baud: u32 },
}

/// A connection that reads with a bounded wait.
trait Conn: Read + Write + Send {
    /// Reads wait at most `t` (None: return at once).
    fn set_read_wait(&mut self, t: Option<Duration>) -> io::Result<()>;
}

impl Conn for TcpStream {
    fn set_read_wait(&mut self, t: Option<Duration>) -> io::Result<()> {
        // A read timeout, not non-blocking mode, so writes still block (briefly) when needed.
        self.set_read_timeout(Some(t.unwrap_or_default().max(Duration::from_micros(1))))
    }
}

/// A serial port whose writes wait at most [`WRITE_WAIT`] (the port has one timeout).
struct Serial(Box<dyn serialport::SerialPort>);

impl Read for Serial {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        self.0.read(buf)
    }
}

impl Write for Serial {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.0.set_timeout(WRITE_WAIT)?;
        self.0.write(buf)
    }
    fn flush(&mut self) -> io::Result<()> {
        self.0.flush()
    }
}

impl Conn for Serial {
    fn set_read_wait(&mut self, t: Option<Duration>) -> io::Result<()> {
        Ok(self.0.set_timeout(t.unwrap_or_default())?)
    }
}

/// One stream link and the bytes of a frame not yet whole.
pub struct Stream {
    spec: StreamSpec,
    listener: Option<TcpListener>,
    conn: Option<Box<dyn Conn>>,
    last_attempt: Instant,
    pending: Vec<u8>,
}

impl std::fmt::Debug for Stream {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Stream")
            .field("spec", &self.spec)
            .field("connected", &self.conn.is_some())
            .field("pending", &self.pending.len())
            .finish()
    }
}

fn open_conn(spec: &StreamSpec) -> io::Result<Box<dyn Conn>> {
    match spec {
        StreamSpec::Tcp(a) => {
            let s = TcpStream::connect_timeout(a, WRITE_WAIT)?;
            s.set_nodelay(true)?;
            Ok(Box::new(s))
        }
        StreamSpec::Serial { device, baud } => {
            let port = serialport::new(device, *baud).timeout(WRITE_WAIT).open()?;
            Ok(Box::new(Serial(port)))
        }
        StreamSpec::TcpIn(_) => Err(io::Error::new(
            io::ErrorKind::NotConnected,
            "no autopilot connected yet",
        )),
    }
}

impl Stream {
    /// Connects (`tcp:`), opens the device (`serial:`) or listens (`tcpin:`).
    pub fn open(spec: StreamSpec) -> io::Result<Stream> {
        let (listener, conn) = match &spec {
            StreamSpec::TcpIn(a) => {
                let l = TcpListener::bind(a)?;
                l.set_nonblocking(true)?;
                (Some(l), None)
            }
            other => (None, Some(open_conn(other)?)),
        };
        Ok(Stream {
            spec,
            listener,
            conn,
            last_attempt: Instant::now(),
            pending: Vec::new(),
        })
    }

    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.listener.as_ref().and_then(|l| l.local_addr().ok())
    }

    /// Whether there is someone to talk to (after reconnecting or accepting if due).
    pub fn connected(&mut self) -> bool {
        if let Some(l) = &self.listener
            && let Ok((s, addr)) = l.accept()
            && s.set_nonblocking(false).is_ok()
            && s.set_nodelay(true).is_ok()
        {
            tracing::info!("autopilot connected from {addr}");
            self.conn = Some(Box::new(s));
            self.pending.clear();
        }
        if self.conn.is_none() && self.listener.is_none() && self.last_attempt.elapsed() >= RETRY {
            self.last_attempt = Instant::now();
            match open_conn(&self.spec) {
                Ok(c) => {
                    tracing::info!("link to the autopilot is back");
                    self.conn = Some(c);
                }
                Err(e) => tracing::debug!("autopilot still away: {e}"),
            }
        }
        self.conn.is_some()
    }

    fn lost(&mut self, why: &str) {
        tracing::warn!("link to the autopilot lost ({why})");
        self.conn = None;
        self.pending.clear();
        self.last_attempt = Instant::now();
    }

    /// Writes one frame; Ok(false) when there is no connection (the frame is lost).
    pub fn send(&mut self, bytes: &[u8]) -> bool {
        if !self.connected() {
            return false;
        }
        let Some(c) = self.conn.as_mut() else {
            return false;
        };
        match c.write_all(bytes).and_then(|()| c.flush()) {
            Ok(()) => true,
            Err(e) => {
                self.lost(&e.to_string());
                false
            }
        }
    }

    /// Reads what arrives within `timeout` (None: what is there now) into `buf`; then
    /// [`Stream::next_frame`] gives the whole frames. Ok(false) when nothing arrived.
    pub fn read(&mut self, timeout: Option<Duration>, buf: &mut [u8]) -> io::Result<bool> {
        if !self.connected() {
            std::thread::sleep(timeout.unwrap_or_default());
            return Ok(false);
        }
        let Some(c) = self.conn.as_mut() else {
            return Ok(false);
        };
        c.set_read_wait(timeout)?;
        match c.read(buf) {
            Ok(0) => {
                self.lost("closed by the autopilot");
                Ok(false)
            }
            Ok(n) => {
                self.pending.extend_from_slice(&buf[..n]);
                Ok(true)
            }
            Err(e) if nothing_yet(&e) => Ok(false),
            Err(e) => {
                self.lost(&e.to_string());
                Ok(false)
            }
        }
    }

    /// The next whole frame buffered (junk before a marker is skipped and counted in
    /// `junk`); None until more bytes come.
    pub fn next_frame(&mut self, junk: &mut u64) -> Option<Vec<u8>> {
        let start = self
            .pending
            .iter()
            .position(|b| *b == MAV_STX || *b == MAV_STX_V2);
        let Some(start) = start else {
            *junk += u64::from(!self.pending.is_empty());
            self.pending.clear();
            return None;
        };
        if start > 0 {
            *junk += 1;
            self.pending.drain(..start);
        }
        let total = frame_len(&self.pending)?;
        if self.pending.len() < total {
            return None;
        }
        Some(self.pending.drain(..total).collect())
    }

    /// A frame from [`Stream::next_frame`] did not decode: only its marker byte is dropped
    /// (it may have been a stray marker in junk) and the bytes after it are searched again.
    pub fn refuse(&mut self, mut frame: Vec<u8>) {
        frame.remove(0);
        frame.extend_from_slice(&self.pending);
        self.pending = frame;
    }
}

/// A read that ended without data and without a fault (timeout, interrupted).
pub(crate) fn nothing_yet(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut | io::ErrorKind::Interrupted
    )
}

/// Length of the frame at the front of `b` (a marker), once its header is there.
fn frame_len(b: &[u8]) -> Option<usize> {
    match *b.first()? {
        MAV_STX_V2 => {
            let (len, flags) = (*b.get(1)?, *b.get(2)?);
            let signature = if flags & 1 != 0 { 13 } else { 0 };
            Some(10 + usize::from(len) + 2 + signature)
        }
        _ => Some(6 + usize::from(*b.get(1)?) + 2),
    }
}
