//! Receive counters of one link, behind SYS_STATUS `errors_comm` and `drop_rate_comm`.

use super::decode::{Frame, FrameError};
use crate::link::signing::SignatureFault;

/// Receive counters of one link; cumulative, take differences with [`LinkStats::since`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkStats {
    pub bytes: u64,
    pub frames_ok: u64,
    pub bad_crc: u64,
    pub unknown_id: u64,
    pub truncated: u64,
    /// Bytes skipped while searching for a start-of-frame marker.
    pub bad_magic_bytes: u64,
    /// Number of such skipped runs.
    pub resyncs: u64,
    pub unsupported_flags: u64,
    /// Signed frames with a wrong MAC (wrong key or altered).
    pub bad_signature: u64,
    /// Signed frames with a good MAC but a replayed or stale timestamp.
    pub replayed: u64,
    /// Unsigned frames refused by the link's signing policy (counted by the caller,
    /// [`Decoder::refuse_unsigned`]).
    pub unsigned_refused: u64,
    pub invalid_enum: u64,
    pub malformed: u64,
}

impl LinkStats {
    /// Counts one decode outcome.
    pub fn record(&mut self, outcome: &Result<Frame, FrameError>) {
        match outcome {
            Ok(_) => self.frames_ok += 1,
            Err(e) => match e {
                FrameError::BadMagic { skipped } => {
                    self.resyncs += 1;
                    self.bad_magic_bytes += *skipped as u64;
                }
                FrameError::Truncated { .. } => self.truncated += 1,
                FrameError::UnsupportedFlags { .. } => self.unsupported_flags += 1,
                FrameError::UnknownMessageId { .. } => self.unknown_id += 1,
                FrameError::BadCrc { .. } => self.bad_crc += 1,
                FrameError::BadSignature {
                    fault: SignatureFault::BadMac,
                    ..
                } => self.bad_signature += 1,
                FrameError::BadSignature { .. } => self.replayed += 1,
                FrameError::InvalidEnum { .. } => self.invalid_enum += 1,
                FrameError::Malformed { .. } => self.malformed += 1,
            },
        }
    }

    /// Corrupt or undecodable receptions (SYS_STATUS `errors_comm`); intact frames of unknown
    /// messages or with unknown enum values are not link errors and are not counted here.
    pub fn errors(&self) -> u64 {
        self.bad_crc
            + self.truncated
            + self.resyncs
            + self.unsupported_flags
            + self.bad_signature
            + self.replayed
            + self.unsigned_refused
            + self.malformed
    }

    /// [`LinkStats::errors`] saturated to the u16 of SYS_STATUS.
    pub fn errors_comm(&self) -> u16 {
        u16::try_from(self.errors()).unwrap_or(u16::MAX)
    }

    /// Share of receptions that were errors, in 1/100 % (SYS_STATUS `drop_rate_comm`).
    pub fn drop_rate_comm(&self) -> u16 {
        let errors = self.errors();
        let total = errors + self.frames_ok + self.unknown_id + self.invalid_enum;
        if total == 0 {
            return 0;
        }
        // errors <= total, so the quotient is <= 10000 and fits.
        u16::try_from(errors.saturating_mul(10_000) / total).unwrap_or(10_000)
    }

    /// The counters of two links (or two layers of one link) added.
    pub fn plus(&self, other: &LinkStats) -> LinkStats {
        LinkStats {
            bytes: self.bytes + other.bytes,
            frames_ok: self.frames_ok + other.frames_ok,
            bad_crc: self.bad_crc + other.bad_crc,
            unknown_id: self.unknown_id + other.unknown_id,
            truncated: self.truncated + other.truncated,
            bad_magic_bytes: self.bad_magic_bytes + other.bad_magic_bytes,
            resyncs: self.resyncs + other.resyncs,
            unsupported_flags: self.unsupported_flags + other.unsupported_flags,
            bad_signature: self.bad_signature + other.bad_signature,
            replayed: self.replayed + other.replayed,
            unsigned_refused: self.unsigned_refused + other.unsigned_refused,
            invalid_enum: self.invalid_enum + other.invalid_enum,
            malformed: self.malformed + other.malformed,
        }
    }

    /// Counters accumulated since an earlier snapshot of the same link.
    pub fn since(&self, earlier: &LinkStats) -> LinkStats {
        LinkStats {
            bytes: self.bytes.saturating_sub(earlier.bytes),
            frames_ok: self.frames_ok.saturating_sub(earlier.frames_ok),
            bad_crc: self.bad_crc.saturating_sub(earlier.bad_crc),
            unknown_id: self.unknown_id.saturating_sub(earlier.unknown_id),
            truncated: self.truncated.saturating_sub(earlier.truncated),
            bad_magic_bytes: self.bad_magic_bytes.saturating_sub(earlier.bad_magic_bytes),
            resyncs: self.resyncs.saturating_sub(earlier.resyncs),
            unsupported_flags: self
                .unsupported_flags
                .saturating_sub(earlier.unsupported_flags),
            bad_signature: self.bad_signature.saturating_sub(earlier.bad_signature),
            replayed: self.replayed.saturating_sub(earlier.replayed),
            unsigned_refused: self
                .unsigned_refused
                .saturating_sub(earlier.unsigned_refused),
            invalid_enum: self.invalid_enum.saturating_sub(earlier.invalid_enum),
            malformed: self.malformed.saturating_sub(earlier.malformed),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::codec::test_support::*;
    use crate::link::codec::{Decoder, Encoder};

    #[test]
    fn stats_since_and_rates() {
        let mut d = Decoder::new();
        let enc_bytes = Encoder::autopilot().encode(&heartbeat());
        d.decode(&enc_bytes);
        let snap = *d.stats();
        d.decode(&[0x01, 0x02]);
        let delta = d.stats().since(&snap);
        assert_eq!((delta.frames_ok, delta.resyncs, delta.bytes), (0, 1, 2));
        assert_eq!(delta.drop_rate_comm(), 10_000);
        assert_eq!(LinkStats::default().drop_rate_comm(), 0);
    }
}
