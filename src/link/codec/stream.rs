//! Frames out of a byte stream (TCP, a serial line): bytes arrive in arbitrary pieces, so a
//! frame is only taken once it is whole, and after junk the walk resynchronises on the next
//! start-of-frame marker. Every whole frame goes to the same datagram decoder the UDP links
//! use (one frame per call); the faults only the stream can see (junk, a bad CRC, a peer that
//! closed mid-frame) are counted here in the same [`LinkStats`] fields.
//!
//! A candidate frame is taken whole as soon as its CRC checks. Otherwise a frame with a valid
//! CRC that starts inside it (whole, among the bytes there are) shows it was junk: a stray
//! marker in junk, whose length byte spans the next real frame, neither swallows that frame
//! nor holds it back until its claimed length has arrived. Without one, a bad CRC gives up
//! just the marker byte, and a frame of an unknown message id (whose CRC cannot be checked)
//! is taken whole. The walk waits for the bytes each decision needs, so the outcome does not
//! depend on how the stream was cut.

use mavlink::consts::MAX_FRAME_SIZE;

use super::decode::{FrameError, FrameSlices, is_known, raw_frames};
use super::stats::LinkStats;
use super::{STX_V1, STX_V2};

/// Most bytes the framer holds undecided: a candidate frame and one that may start inside it.
pub const MAX_HELD_BYTES: usize = 2 * MAX_FRAME_SIZE;
/// Bytes appended per walk, so the buffer stays within [`MAX_HELD_BYTES`] plus this.
const PIECE_BYTES: usize = 1024;

/// Reassembles MAVLink 1 and 2 frames from a byte stream, one framer per connection.
#[derive(Debug, Default)]
pub struct StreamFramer {
    buf: Vec<u8>,
    /// The last walk ended inside a junk run: more junk continues it (one resync, not two).
    in_junk: bool,
}

/// What the bytes at the front of the buffer are.
enum Step {
    /// Undecided until more bytes arrive.
    NeedMore,
    /// This many bytes are junk (no frame starts among them).
    Junk(usize),
    /// The marker byte starts no valid frame: it is dropped, the walk goes on after it.
    Fault(FrameError),
    /// A whole frame of this many bytes.
    Frame(usize),
}

/// A frame starting at a marker byte.
enum Candidate {
    NeedMore,
    /// Not a frame (bad CRC of a known message, unsupported flags); the bytes it claims.
    Bad(FrameError, usize),
    /// Whole and its CRC checks.
    Valid(usize),
    /// Whole, of a message id whose CRC cannot be checked.
    Unknown(usize),
}

fn is_marker(b: u8) -> bool {
    b == STX_V1 || b == STX_V2
}

/// The frame starting at `rest[0]` (a marker).
fn candidate(rest: &[u8]) -> Candidate {
    let total = match FrameSlices::split(rest).0 {
        Ok(total) => total,
        Err(FrameError::Truncated { .. }) => return Candidate::NeedMore,
        Err(e) => return Candidate::Bad(e, 1),
    };
    let Some(Ok(frame)) = raw_frames(&rest[..total]).next() else {
        // `split` just found these bytes whole; the walk agrees.
        return Candidate::NeedMore;
    };
    let header = frame.header();
    if frame.has_valid_crc() {
        Candidate::Valid(total)
    } else if is_known(header.message_id) {
        Candidate::Bad(FrameError::BadCrc { header }, total)
    } else {
        Candidate::Unknown(total)
    }
}

/// Where the first whole frame with a valid CRC starts inside the first `len` bytes (past
/// the first), if one does; `None` while that cannot be told yet (a marker there starts a
/// frame not yet whole). At the end of the stream (`last`) a frame not whole is no frame.
fn hidden_frame(rest: &[u8], len: usize, last: bool) -> Option<Option<usize>> {
    let mut undecided = false;
    for at in (1..len).filter(|&i| is_marker(rest[i])) {
        match candidate(&rest[at..]) {
            Candidate::Valid(_) => return Some(Some(at)),
            Candidate::NeedMore => undecided = true,
            _ => {}
        }
    }
    if undecided && !last { None } else { Some(None) }
}

fn step(rest: &[u8], last: bool) -> Step {
    let Some(&first) = rest.first() else {
        return Step::NeedMore;
    };
    if !is_marker(first) {
        return Step::Junk(
            rest.iter()
                .position(|&b| is_marker(b))
                .unwrap_or(rest.len()),
        );
    }
    let outer = candidate(rest);
    let span = match &outer {
        Candidate::Valid(len) => return Step::Frame(*len),
        Candidate::NeedMore => rest.len(),
        Candidate::Bad(_, span) | Candidate::Unknown(span) => *span,
    };
    match hidden_frame(rest, span, last) {
        None => Step::NeedMore,
        Some(Some(at)) => Step::Junk(at),
        Some(None) => match outer {
            Candidate::NeedMore if last => Step::Fault(FrameError::Truncated {
                needed: match FrameSlices::split(rest).0 {
                    Err(FrameError::Truncated { needed, .. }) => needed,
                    _ => rest.len() + 1,
                },
                available: rest.len(),
            }),
            Candidate::Bad(e, _) => Step::Fault(e),
            Candidate::Unknown(len) | Candidate::Valid(len) => Step::Frame(len),
            Candidate::NeedMore => Step::NeedMore,
        },
    }
}

impl StreamFramer {
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends `bytes` and hands every frame now whole to `frame`, in order; junk and bad
    /// frames are counted in `stats` (whole frames are counted by the decoder they go to).
    pub fn push(&mut self, bytes: &[u8], stats: &mut LinkStats, mut frame: impl FnMut(&[u8])) {
        for piece in bytes.chunks(PIECE_BYTES) {
            self.buf.extend_from_slice(piece);
            self.walk(false, stats, &mut frame);
        }
    }

    /// The stream ended: the frames still whole are handed on, what is left is counted (a
    /// peer that closed mid-frame gives one truncated frame).
    pub fn close(&mut self, stats: &mut LinkStats, mut frame: impl FnMut(&[u8])) {
        self.walk(true, stats, &mut frame);
        self.buf.clear();
        self.in_junk = false;
    }

    /// Bytes held for a frame not yet whole (at most [`MAX_HELD_BYTES`] between pushes).
    pub fn held_bytes(&self) -> usize {
        self.buf.len()
    }

    fn walk(&mut self, last: bool, stats: &mut LinkStats, frame: &mut impl FnMut(&[u8])) {
        let mut at = 0;
        while at < self.buf.len() {
            if is_marker(self.buf[at]) {
                // Whatever junk came before has ended.
                self.in_junk = false;
            }
            let used = match step(&self.buf[at..], last) {
                Step::NeedMore => break,
                Step::Junk(skipped) => {
                    if !self.in_junk {
                        stats.resyncs += 1;
                    }
                    stats.bad_magic_bytes += skipped as u64;
                    self.in_junk = at + skipped == self.buf.len() && !last;
                    skipped
                }
                Step::Fault(e) => {
                    let used = match e {
                        FrameError::Truncated { available, .. } => available,
                        _ => 1,
                    };
                    stats.record(&Err(e));
                    used
                }
                Step::Frame(len) => {
                    frame(&self.buf[at..at + len]);
                    at += len;
                    continue;
                }
            };
            stats.bytes += used as u64;
            at += used;
        }
        self.buf.drain(..at);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::codec::test_support::*;
    use crate::link::codec::{Decoder, Encoder};
    use proptest::prelude::*;

    /// Feeds `pieces` through a framer into a decoder; returns the messages, the decoder's
    /// counters plus the framer's, and the framer's alone.
    fn run(pieces: &[&[u8]], close: bool) -> (Vec<MavMessage>, LinkStats, LinkStats) {
        let mut framer = StreamFramer::new();
        let mut framing = LinkStats::default();
        let mut decoder = Decoder::new();
        let mut msgs = Vec::new();
        let mut take = |f: &[u8]| {
            for r in decoder.decode(f) {
                msgs.extend(r.ok().map(|f| f.msg));
            }
        };
        for p in pieces {
            framer.push(p, &mut framing, &mut take);
            assert!(framer.held_bytes() <= MAX_HELD_BYTES);
        }
        if close {
            framer.close(&mut framing, &mut take);
        }
        let total = decoder.stats().plus(&framing);
        (msgs, total, framing)
    }

    use mavlink::dialects::common::MavMessage;

    fn two_frames() -> Vec<u8> {
        let mut enc = Encoder::autopilot();
        let mut bytes = enc.encode(&heartbeat());
        bytes.extend(enc.encode(&odometry()));
        bytes
    }

    #[test]
    fn frames_split_at_every_byte_are_found() {
        let bytes = two_frames();
        let (whole, stats, _) = run(&[&bytes], true);
        assert_eq!(whole, vec![heartbeat(), odometry()]);
        assert_eq!((stats.frames_ok, stats.errors()), (2, 0));
        for cut in 0..=bytes.len() {
            let (msgs, s, _) = run(&[&bytes[..cut], &bytes[cut..]], true);
            assert_eq!(msgs, whole, "cut at {cut}");
            assert_eq!(s, stats, "cut at {cut}");
        }
        let singles: Vec<&[u8]> = bytes.chunks(1).collect();
        assert_eq!(run(&singles, true).0, whole, "one byte at a time");
    }

    #[test]
    fn junk_with_stray_markers_is_counted_and_the_frames_survive() {
        // A v1 marker whose length and id (0 = HEARTBEAT) make a candidate spanning the next
        // real frame, and a v2 marker with an unknown id doing the same: both are junk.
        let mut bytes = vec![0x00, 0x42, STX_V1, 200, 1, 2, 3, 0, 0x13];
        bytes.extend([STX_V2, 250, 0, 0, 0, 1, 1, 0xAA, 0xBB, 0xCC]);
        let junk_len = bytes.len();
        bytes.extend(two_frames());
        let (msgs, stats, framing) = run(&[&bytes], true);
        assert_eq!(msgs, vec![heartbeat(), odometry()]);
        assert_eq!(stats.frames_ok, 2);
        assert_eq!(
            framing.bad_magic_bytes + framing.bad_crc,
            junk_len as u64,
            "every junk byte is counted once"
        );
        assert_eq!(stats.bytes, bytes.len() as u64);
        assert!(stats.errors() >= 2);
        // The frames after the junk are out before the stray markers' claimed lengths are.
        let (early, _, _) = run(&[&bytes[..junk_len + 21]], false);
        assert_eq!(
            early,
            vec![heartbeat()],
            "not held back by the stray markers"
        );
        // Cut anywhere, the same outcome.
        for cut in 0..=bytes.len() {
            assert_eq!(
                run(&[&bytes[..cut], &bytes[cut..]], true).1,
                stats,
                "cut {cut}"
            );
        }
    }

    #[test]
    fn a_bad_crc_drops_only_that_frame() {
        let mut enc = Encoder::autopilot();
        let mut bytes = enc.encode(&heartbeat());
        let last = bytes.len() - 1;
        bytes[last] ^= 0xFF;
        bytes.extend(enc.encode(&odometry()));
        let (msgs, stats, _) = run(&[&bytes], true);
        assert_eq!(msgs, vec![odometry()]);
        assert_eq!((stats.bad_crc, stats.frames_ok), (1, 1));
        assert_eq!(stats.bytes, bytes.len() as u64);
    }

    #[test]
    fn an_unknown_message_is_taken_whole() {
        let mut bytes = raw_v2_frame((1, 1, 0), 60_000, 0, &[STX_V2, 2, 3, 4]);
        bytes.extend(Encoder::autopilot().encode(&heartbeat()));
        let (msgs, stats, _) = run(&[&bytes], true);
        assert_eq!(msgs, vec![heartbeat()]);
        assert_eq!(
            (stats.unknown_id, stats.frames_ok, stats.errors()),
            (1, 1, 0)
        );
    }

    #[test]
    fn a_peer_closing_mid_frame_counts_one_truncated_frame() {
        let bytes = two_frames();
        let cut = bytes.len() - 7;
        let (msgs, stats, framing) = run(&[&bytes[..cut]], false);
        assert_eq!(msgs, vec![heartbeat()], "the whole first frame is out");
        assert_eq!(framing.truncated, 0, "still waiting for the rest");
        let (_, closed, _) = run(&[&bytes[..cut]], true);
        assert_eq!((closed.truncated, closed.frames_ok), (1, 1));
        assert_eq!(closed.bytes, cut as u64);
        assert_eq!(stats.frames_ok, 1);
    }

    proptest! {
        #[test]
        fn random_streams_never_panic_and_hold_little(
            bytes in proptest::collection::vec(
                prop_oneof![Just(STX_V1), Just(STX_V2), any::<u8>()], 0..3000),
            cuts in proptest::collection::vec(1usize..400, 1..20),
        ) {
            let mut pieces = Vec::new();
            let mut rest = &bytes[..];
            for c in cuts.iter().cycle() {
                if rest.is_empty() { break; }
                let (a, b) = rest.split_at((*c).min(rest.len()));
                pieces.push(a);
                rest = b;
            }
            let (_, stats, _) = run(&pieces, true);
            prop_assert_eq!(stats.bytes, bytes.len() as u64);
        }

        #[test]
        fn frames_in_junk_are_found_however_cut(
            junk in proptest::collection::vec(any::<u8>(), 0..64),
            cut in 0usize..600,
        ) {
            let mut bytes = junk.clone();
            bytes.extend(two_frames());
            let cut = cut.min(bytes.len());
            let (msgs, stats, _) = run(&[&bytes[..cut], &bytes[cut..]], true);
            prop_assert_eq!(run(&[&bytes], true).1, stats);
            prop_assert!(msgs.ends_with(&[heartbeat(), odometry()]), "{:?}", msgs);
            prop_assert_eq!(stats.bytes, bytes.len() as u64);
        }
    }
}
