//! The multi-peer UDP table: every ground station heard from recently, bounded.

use std::net::SocketAddr;
use std::time::{Duration, Instant};

/// Default bound on tracked peers per endpoint.
pub const DEFAULT_MAX_PEERS: usize = 16;
/// Default time without traffic after which a peer is forgotten.
pub const DEFAULT_PEER_EXPIRY: Duration = Duration::from_secs(10);

/// Peers heard from recently, bounded; time is passed in so it is testable without a clock.
/// Ours because the crate's `udpin` connection replies only to the last sender (mavlink-core
/// `connection/udp`), and every ground station must be answered.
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

#[cfg(test)]
mod tests {
    use super::*;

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
}
