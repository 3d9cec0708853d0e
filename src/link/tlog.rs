//! `--tlog FILE`: every MAVLink frame in and out, in the telemetry-log format pymavlink's
//! `mavlogdump.py` and MAVExplorer read (each frame preceded by its reception time as a
//! big-endian u64 of microseconds since the Unix epoch). Datagrams are split into frames
//! (one time stamp each); bytes that are not a frame are not logged.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;
use std::sync::Mutex;
use std::time::{SystemTime, UNIX_EPOCH};

use super::codec::FrameSlices;

/// A shared telemetry log (all endpoints write to one file).
pub struct Tlog {
    out: Mutex<BufWriter<File>>,
    path: String,
}

impl Tlog {
    /// Creates (truncates) the file.
    pub fn create(path: &Path) -> std::io::Result<Tlog> {
        Ok(Tlog {
            out: Mutex::new(BufWriter::new(File::create(path)?)),
            path: path.display().to_string(),
        })
    }

    pub fn path(&self) -> &str {
        &self.path
    }

    /// Logs every whole frame of a datagram, stamped now.
    pub fn record(&self, datagram: &[u8]) {
        let t_us = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_micros() as u64);
        let mut out = self.out.lock().unwrap_or_else(|e| e.into_inner());
        for frame in frames(datagram) {
            // A failed write is not worth stopping the autopilot for; the log is best effort.
            let _ = out.write_all(&t_us.to_be_bytes());
            let _ = out.write_all(frame);
        }
    }

    /// Pushes buffered frames to the file.
    pub fn flush(&self) {
        let _ = self.out.lock().unwrap_or_else(|e| e.into_inner()).flush();
    }
}

/// The whole MAVLink 1 and 2 frames in a datagram (the decoder's walk, faults left out).
pub fn frames(d: &[u8]) -> Vec<&[u8]> {
    FrameSlices::new(d).filter_map(Result::ok).collect()
}

/// Why a telemetry log could not be read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TlogError {
    /// The bytes after a time stamp are not a whole MAVLink frame.
    #[error("byte {offset}: not a telemetry-log entry (8-byte time stamp, then a MAVLink frame)")]
    NotAnEntry { offset: usize },
}

/// A telemetry log read back: its entries in order, reception time (µs since the Unix epoch)
/// and the bytes of one frame each.
#[derive(Debug, Clone, PartialEq)]
pub struct Entries<'a> {
    pub entries: Vec<(u64, &'a [u8])>,
    /// The last entry was cut short (a log still being written, a daemon killed) and left out.
    pub cut_short: bool,
}

/// Reads a telemetry log; anything but a whole entry, or a last one cut short, is an error.
pub fn read(bytes: &[u8]) -> Result<Entries<'_>, TlogError> {
    let mut entries = Vec::new();
    let mut offset = 0;
    let cut_short = loop {
        if offset == bytes.len() {
            break false;
        }
        let Some((stamp, rest)) = bytes[offset..].split_first_chunk::<8>() else {
            break true;
        };
        match FrameSlices::new(rest).next() {
            Some(Ok(frame)) if rest.starts_with(frame) => {
                entries.push((u64::from_be_bytes(*stamp), frame));
                offset += 8 + frame.len();
            }
            Some(Err(super::codec::FrameError::Truncated { .. })) | None => break true,
            _ => return Err(TlogError::NotAnEntry { offset }),
        }
    };
    Ok(Entries { entries, cut_short })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::codec::Encoder;
    use mavlink::dialects::common::{HEARTBEAT_DATA, MavMessage};

    #[test]
    fn read_gives_back_what_record_wrote_and_refuses_junk() {
        let dir = std::env::temp_dir().join(format!("holdfast-tlog-read-{}", std::process::id()));
        let path = dir.with_extension("tlog");
        let log = Tlog::create(&path).expect("create");
        let mut e = Encoder::autopilot();
        let a = e.encode(&MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()));
        let mut two = a.clone();
        two.extend_from_slice(&a);
        log.record(&two);
        log.record(&a);
        log.flush();
        let bytes = std::fs::read(&path).expect("read");
        let _ = std::fs::remove_file(&path);
        let log = read(&bytes).expect("a log");
        assert_eq!(log.entries.len(), 3);
        assert!(!log.cut_short);
        assert!(
            log.entries
                .iter()
                .all(|(t, f)| *t > 0 && *f == a.as_slice())
        );
        // A tail cut inside the last frame is left out, not an error.
        let log = read(&bytes[..bytes.len() - 3]).expect("cut tail");
        assert_eq!((log.entries.len(), log.cut_short), (2, true));
        // Junk where a frame should start is an error naming its offset.
        let mut junk = bytes.clone();
        junk[8 + a.len() + 8] = 0x00;
        assert_eq!(
            read(&junk),
            Err(TlogError::NotAnEntry {
                offset: 8 + a.len()
            })
        );
    }

    #[test]
    fn frames_splits_a_datagram_and_skips_garbage() {
        let mut e = Encoder::autopilot();
        let a = e.encode(&MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()));
        let mut d = vec![0x00, 0x13];
        d.extend_from_slice(&a);
        d.extend_from_slice(&a);
        d.extend_from_slice(&a[..5]); // truncated tail
        let f = frames(&d);
        assert_eq!(f.len(), 2);
        assert_eq!(f[0], &a[..]);
    }

    #[test]
    fn record_writes_timestamp_then_frame() {
        let path = std::env::temp_dir().join(format!("holdfast-tlog-{}.tlog", std::process::id()));
        let t = Tlog::create(&path).unwrap();
        let mut e = Encoder::autopilot();
        let a = e.encode(&MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()));
        t.record(&a);
        t.flush();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(bytes.len(), 8 + a.len());
        let ts = u64::from_be_bytes(bytes[..8].try_into().unwrap());
        assert!(ts > 1_600_000_000_000_000, "unix micros: {ts}");
        assert_eq!(&bytes[8..], &a[..]);
        let _ = std::fs::remove_file(&path);
    }
}
