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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::codec::Encoder;
    use mavlink::dialects::common::{HEARTBEAT_DATA, MavMessage};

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
