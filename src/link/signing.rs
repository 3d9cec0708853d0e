//! MAVLink 2 message signing (mavlink.io "Message signing"), done here rather than with the
//! crate's `SigningData` because that one has no per-message unsigned allow-list, no way to set
//! or read back the timestamp (so it cannot be persisted), and a replay table with no bound
//! (mavlink-core `signing.rs`).
//!
//! - **MAC**: the first 6 bytes of SHA-256(key ‖ 0xFD ‖ header ‖ payload ‖ CRC ‖ link id ‖
//!   timestamp48), computed by the crate's `MAVLinkV2MessageRaw::calculate_signature` (the same
//!   bytes pymavlink and the C library produce); compared in constant time.
//! - **Replay**: one window per stream `(link id, system, component)` of the sender: a frame is
//!   accepted only if its timestamp is newer than the last one accepted on that stream. A new
//!   stream must be no more than [`NEW_STREAM_MAX_AGE`] behind the local clock (the spec's
//!   one minute) and newer than every stream evicted from the table. The table holds at most
//!   [`MAX_STREAMS`] streams; the least recently used one is evicted, and its timestamp raises
//!   the floor for new streams, so evicting a stream never reopens it to a replay.
//! - **Clock**: timestamps are 10 µs units since 2015-01-01 00:00 UTC. Each signed frame gets
//!   `max(now, last + 1)`; the clock also jumps forward to the newest accepted timestamp (spec).
//!   The caller persists [`Signing::reservation`] (the clock plus a margin) so a restart never
//!   reuses a timestamp, even with no real-time clock.
//!
//! The state is shared by every link (one key, one clock, one replay table): a frame captured
//! on one endpoint cannot be replayed on another.

use std::collections::HashMap;
use std::path::Path;
use std::sync::{Mutex, MutexGuard};

use mavlink::MAVLinkV2MessageRaw;

/// Length of a signing key.
pub const KEY_LEN: usize = 32;
/// The signing epoch, 2015-01-01 00:00:00 UTC, in Unix seconds.
pub const EPOCH_UNIX_S: u64 = 1_420_070_400;
/// Timestamp units per second (10 µs units).
pub const UNITS_PER_S: u64 = 100_000;
/// A stream not seen before may be at most this far behind the local clock (spec: 1 minute).
pub const NEW_STREAM_MAX_AGE: u64 = 60 * UNITS_PER_S;
/// Most replay windows kept; past it the least recently used stream is evicted.
pub const MAX_STREAMS: usize = 64;
/// How far ahead of the clock the persisted timestamp is written.
pub const PERSIST_MARGIN: u64 = 60 * UNITS_PER_S;
/// Largest 48-bit timestamp.
const MAX_TIMESTAMP: u64 = (1 << 48) - 1;

/// A 32-byte secret.
pub type Key = [u8; KEY_LEN];

/// Why a signed frame was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SignatureFault {
    /// The MAC does not match (wrong key, or the frame was altered).
    BadMac,
    /// The timestamp is not newer than the last one accepted on the frame's stream.
    Replayed,
    /// A new stream whose timestamp is too old (more than a minute behind, or not newer than
    /// an evicted stream).
    Stale,
}

impl std::fmt::Display for SignatureFault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            SignatureFault::BadMac => "bad signature",
            SignatureFault::Replayed => "replayed timestamp",
            SignatureFault::Stale => "stale timestamp on a new stream",
        })
    }
}

/// The sender's stream: (link id, system, component).
pub type StreamKey = (u8, u8, u8);

/// Replay windows, bounded, least recently used evicted first.
#[derive(Debug, Default)]
struct ReplayTable {
    /// stream -> (last accepted timestamp, last use).
    streams: HashMap<StreamKey, (u64, u64)>,
    uses: u64,
    /// Highest timestamp of any evicted stream: new streams must be newer.
    floor: u64,
}

impl ReplayTable {
    fn check(&self, stream: StreamKey, ts: u64, clock: u64) -> Result<(), SignatureFault> {
        match self.streams.get(&stream) {
            Some((last, _)) if ts <= *last => Err(SignatureFault::Replayed),
            Some(_) => Ok(()),
            None if ts <= self.floor || ts.saturating_add(NEW_STREAM_MAX_AGE) < clock => {
                Err(SignatureFault::Stale)
            }
            None => Ok(()),
        }
    }

    fn accept(&mut self, stream: StreamKey, ts: u64) {
        self.uses += 1;
        if !self.streams.contains_key(&stream)
            && self.streams.len() >= MAX_STREAMS
            && let Some((&oldest, &(oldest_ts, _))) =
                self.streams.iter().min_by_key(|(_, (_, used))| *used)
        {
            self.floor = self.floor.max(oldest_ts);
            self.streams.remove(&oldest);
        }
        self.streams.insert(stream, (ts, self.uses));
    }
}

#[derive(Debug)]
struct SigningState {
    key: Key,
    /// The last timestamp used or accepted.
    clock: u64,
    /// The timestamp last persisted (every timestamp used stays below it while it is current).
    reserved: u64,
    replay: ReplayTable,
}

/// Key, clock and replay windows shared by the daemon's links. `Sync`; share it with `Arc`.
#[derive(Debug)]
pub struct Signing {
    inner: Mutex<SigningState>,
}

/// The signing clock now: 10 µs units since 2015-01-01 (0 before 2015).
pub fn now_timestamp() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| {
            let us = d
                .as_micros()
                .saturating_sub(u128::from(EPOCH_UNIX_S) * 1_000_000);
            u64::try_from(us / 10).unwrap_or(MAX_TIMESTAMP)
        })
        .min(MAX_TIMESTAMP)
}

impl Signing {
    /// A signer with `key` whose clock starts at no less than `initial_timestamp` (the
    /// persisted one) and no less than now.
    pub fn new(key: Key, initial_timestamp: u64) -> Signing {
        let clock = initial_timestamp.max(now_timestamp()).min(MAX_TIMESTAMP);
        Signing {
            inner: Mutex::new(SigningState {
                key,
                clock,
                reserved: clock,
                replay: ReplayTable::default(),
            }),
        }
    }

    fn lock(&self) -> MutexGuard<'_, SigningState> {
        // A panic while holding the lock cannot leave the state half-written in a way that
        // matters (every update is one assignment), so a poisoned lock is still used.
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Signs a frame whose header, payload and CRC are in place and whose incompatibility
    /// flags have the signed bit set: writes link id, timestamp and signature.
    pub fn sign(&self, raw: &mut MAVLinkV2MessageRaw, link_id: u8) {
        let mut inner = self.lock();
        let ts = now_timestamp()
            .max(inner.clock.saturating_add(1))
            .min(MAX_TIMESTAMP);
        inner.clock = ts;
        *raw.signature_link_id_mut() = link_id;
        raw.signature_timestamp_bytes_mut()
            .copy_from_slice(&ts.to_le_bytes()[..6]);
        let mut sig = [0u8; 6];
        raw.calculate_signature(&inner.key, &mut sig);
        raw.signature_value_mut().copy_from_slice(&sig);
    }

    /// Verifies a signed frame (its CRC already checked) and, if good, records its timestamp
    /// in its stream's window. Nothing changes on a refusal.
    pub fn verify(&self, raw: &MAVLinkV2MessageRaw) -> Result<(), SignatureFault> {
        let mut inner = self.lock();
        let mut expected = [0u8; 6];
        raw.calculate_signature(&inner.key, &mut expected);
        if !constant_time_eq(&expected, raw.signature_value()) {
            return Err(SignatureFault::BadMac);
        }
        let ts = raw.signature_timestamp();
        let stream = (
            raw.signature_link_id(),
            u8::try_from(raw.system_id()).unwrap_or(u8::MAX),
            raw.component_id(),
        );
        let clock = inner.clock.max(now_timestamp());
        inner.replay.check(stream, ts, clock)?;
        inner.replay.accept(stream, ts);
        inner.clock = inner.clock.max(ts);
        Ok(())
    }

    /// Replaces the key (SETUP_SIGNING); the clock moves to `initial_timestamp` if that is
    /// ahead. The replay windows stay: old timestamps remain refused.
    pub fn rotate(&self, key: Key, initial_timestamp: u64) {
        let mut inner = self.lock();
        inner.key = key;
        inner.clock = inner.clock.max(initial_timestamp.min(MAX_TIMESTAMP));
    }

    /// The current key.
    pub fn key(&self) -> Key {
        self.lock().key
    }

    /// The last timestamp used or accepted.
    pub fn clock(&self) -> u64 {
        self.lock().clock
    }

    /// The timestamp to persist now (the clock plus [`PERSIST_MARGIN`]) if the persisted one
    /// is no longer comfortably ahead of the clock; call [`Signing::reserved`] once written.
    pub fn reservation(&self) -> Option<u64> {
        let inner = self.lock();
        let clock = inner.clock.max(now_timestamp());
        (inner.reserved < clock.saturating_add(PERSIST_MARGIN / 2))
            .then(|| clock.saturating_add(PERSIST_MARGIN).min(MAX_TIMESTAMP))
    }

    /// Records that `timestamp` is now on disk.
    pub fn reserved(&self, timestamp: u64) {
        let mut inner = self.lock();
        inner.reserved = inner.reserved.max(timestamp);
    }

    /// Number of replay windows held (bounded by [`MAX_STREAMS`]).
    pub fn streams(&self) -> usize {
        self.lock().replay.streams.len()
    }
}

fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// Parses a key: exactly 64 hex characters once surrounding whitespace is trimmed.
pub fn parse_key(text: &str) -> Result<Key, String> {
    let t = text.trim();
    if t.len() != 2 * KEY_LEN || !t.is_ascii() {
        return Err(format!(
            "expected exactly {} hex characters (a {KEY_LEN}-byte key), found {} characters",
            2 * KEY_LEN,
            t.chars().count()
        ));
    }
    let mut key = [0u8; KEY_LEN];
    for (i, byte) in key.iter_mut().enumerate() {
        let pair = &t[2 * i..2 * i + 2];
        *byte = u8::from_str_radix(pair, 16)
            .map_err(|_| format!("not a hex digit pair at character {}: {pair:?}", 2 * i + 1))?;
    }
    Ok(key)
}

/// The key as 64 lower-case hex characters.
pub fn key_to_hex(key: &Key) -> String {
    key.iter().map(|b| format!("{b:02x}")).collect()
}

/// Reads a key file; the error names the file.
pub fn load_key_file(path: &Path) -> Result<Key, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("{}: cannot read the signing key: {e}", path.display()))?;
    parse_key(&text).map_err(|e| format!("{}: bad signing key: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn key_parsing() {
        let hex = "00112233445566778899aabbccddeeff00112233445566778899AABBCCDDEEFF";
        let k = parse_key(&format!("  {hex}\n")).expect("good key");
        assert_eq!(k[1], 0x11);
        assert_eq!(k[31], 0xff);
        assert_eq!(key_to_hex(&k), hex.to_lowercase());
        assert!(parse_key(&hex[..62]).is_err());
        assert!(parse_key(&format!("{hex}00")).is_err());
        assert!(parse_key(&hex.replace('a', "g")).is_err());
        assert!(parse_key(&"é".repeat(32)).is_err());
        assert!(parse_key("").is_err());
    }

    #[test]
    fn replay_table_is_bounded_and_evictions_raise_the_floor() {
        let mut t = ReplayTable::default();
        for i in 0..(MAX_STREAMS as u8 + 10) {
            assert_eq!(t.check((0, i, 0), 1000 + u64::from(i), 1000), Ok(()));
            t.accept((0, i, 0), 1000 + u64::from(i));
        }
        assert_eq!(t.streams.len(), MAX_STREAMS);
        // Stream 0 was evicted: its old timestamp is refused as a new stream.
        assert_eq!(t.check((0, 0, 0), 1000, 1000), Err(SignatureFault::Stale));
        assert!(t.floor >= 1009);
    }
}
