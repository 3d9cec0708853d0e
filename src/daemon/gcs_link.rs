//! One ground-station link for the server: a UDP endpoint, whose reader task moves each
//! datagram into the server's queue, or a byte stream (TCP, a serial line), whose reader
//! threads move each whole frame into the same queue. A full queue drops and counts, it never
//! blocks. Peers are known by their address (a serial line's one peer by
//! [`SERIAL_PEER`](crate::link::endpoint::SERIAL_PEER)).

use std::io;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use tokio::sync::mpsc;

use crate::link::endpoint::{DEFAULT_MAX_PEERS, Deliver};
use crate::link::tlog::Tlog;
use crate::link::{Endpoint, LinkStats, LinkUrl, StreamEndpoint};

/// A datagram (or a stream's frame) from GCS link `usize`, peer `SocketAddr`.
pub type Incoming = (usize, SocketAddr, Vec<u8>);

/// A GCS link of either kind.
pub enum GcsLink {
    Udp(Arc<Endpoint>),
    Stream(StreamEndpoint),
}

impl GcsLink {
    /// Opens `--gcs URL` as link `index`; what it receives goes to `queue` (a full queue counts
    /// in `dropped`). Errors name the option and the URL.
    pub async fn open(
        url: &str,
        index: usize,
        tlog: Option<Arc<Tlog>>,
        queue: mpsc::Sender<Incoming>,
        dropped: Arc<AtomicU64>,
    ) -> anyhow::Result<GcsLink> {
        let parsed = LinkUrl::parse(url).map_err(|e| anyhow::anyhow!("--gcs {url}: {e}"))?;
        let LinkUrl::Udp(udp) = &parsed else {
            let deliver: Deliver = Arc::new(move |from, bytes: &[u8]| {
                enqueue(&queue, (index, from, bytes.to_vec()), &dropped);
            });
            let stream = StreamEndpoint::open(&parsed, DEFAULT_MAX_PEERS, tlog, deliver)
                .map_err(|e| anyhow::anyhow!("--gcs: {e}"))?;
            return Ok(GcsLink::Stream(stream));
        };
        let mut endpoint = Endpoint::bind(udp)
            .await
            .map_err(|e| anyhow::anyhow!("--gcs {url}: cannot bind: {e}"))?;
        if let Some(t) = tlog {
            endpoint.set_tap(t);
        }
        let endpoint = Arc::new(endpoint);
        tokio::spawn(read_udp(index, endpoint.clone(), queue, dropped));
        Ok(GcsLink::Udp(endpoint))
    }

    /// The local address, for the start-up log.
    pub fn local(&self) -> String {
        let addr = match self {
            GcsLink::Udp(e) => e.local_addr().ok(),
            GcsLink::Stream(s) => s.local_addr(),
        };
        addr.map_or_else(|| "-".to_string(), |a| a.to_string())
    }

    /// Where a broadcast goes at `now`: the UDP target and live peers, or the connected peers.
    pub fn destinations(&self, now: Instant) -> Vec<SocketAddr> {
        match self {
            GcsLink::Udp(e) => e.destinations(now),
            GcsLink::Stream(s) => s.destinations(),
        }
    }

    /// Sends to one peer; a failure is counted by the link and returned.
    pub async fn send_to(&self, bytes: &[u8], addr: SocketAddr) -> io::Result<usize> {
        match self {
            GcsLink::Udp(e) => e.send_to(bytes, addr).await,
            GcsLink::Stream(s) => s.send_to(bytes, addr),
        }
    }

    /// What the stream framing counted (junk, bad CRCs, cut-off frames); zero for UDP, whose
    /// decoder sees every byte.
    pub fn framing_stats(&self) -> LinkStats {
        match self {
            GcsLink::Udp(_) => LinkStats::default(),
            GcsLink::Stream(s) => s.framing_stats(),
        }
    }
}

fn enqueue(queue: &mpsc::Sender<Incoming>, item: Incoming, dropped: &AtomicU64) {
    if let Err(mpsc::error::TrySendError::Full(_)) = queue.try_send(item) {
        dropped.fetch_add(1, Ordering::Relaxed);
    }
}

async fn read_udp(
    index: usize,
    endpoint: Arc<Endpoint>,
    queue: mpsc::Sender<Incoming>,
    dropped: Arc<AtomicU64>,
) {
    let mut buf = vec![0u8; 65536];
    loop {
        match endpoint.recv(&mut buf).await {
            Ok((n, from)) => {
                if queue.is_closed() {
                    return;
                }
                enqueue(&queue, (index, from, buf[..n].to_vec()), &dropped);
            }
            Err(e) => {
                // e.g. ICMP port unreachable from a GCS that went away; not fatal.
                tracing::debug!("GCS endpoint {}: receive error: {e}", endpoint.url());
                tokio::time::sleep(Duration::from_millis(1)).await;
            }
        }
    }
}
