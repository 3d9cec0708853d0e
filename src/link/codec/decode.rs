//! The counted frame walk: every frame of a datagram becomes a [`Frame`] or a [`FrameError`],
//! and each outcome is counted in [`LinkStats`]. Ours because the crate's reader drops bad
//! CRCs, unknown ids and bad enum values unseen (rust-mavlink issue #209); the crate's frame
//! buffers still read the header, check the CRC and feed the signature check.

use std::sync::Arc;

use mavlink::consts::{CHECKSUM_SIZE, MAX_FRAME_SIZE, PAYLOAD_LEN_OFFSET, STX_SIZE, v1, v2};
use mavlink::dialects::common::MavMessage;
use mavlink::error::ParserError;
use mavlink::{MAVLinkV1MessageRaw, MAVLinkV2MessageRaw, MavlinkVersion, Message};

use super::raw::{RawCommand, raw_command};
use super::stats::LinkStats;
use super::{IFLAG_SIGNED, STX_V1, STX_V2};
use crate::link::signing::{SignatureFault, Signing};

/// STX and header of a MAVLink 1 frame.
const V1_HEADER_LEN: usize = STX_SIZE + v1::HEADER_SIZE;
/// STX and header of a MAVLink 2 frame without the 32-bit system id.
const V2_HEADER_LEN: usize = STX_SIZE + v2::MIN_HEADER_SIZE;

/// MAVLink protocol version of a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Version {
    V1,
    V2,
}

impl Version {
    /// 1 or 2.
    pub fn number(self) -> u8 {
        match self {
            Version::V1 => 1,
            Version::V2 => 2,
        }
    }
}

/// Signature state of a received frame; the accept/reject policy belongs to the caller.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Signature {
    /// No signature block (every MAVLink 1 frame).
    Unsigned,
    /// Signed, but the decoder has no key, so it was not checked.
    Unchecked { link_id: u8 },
    /// Signed and verified against the decoder's key (including the replay check).
    Verified { link_id: u8 },
}

/// Header fields of a frame whose framing was intact.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameHeader {
    pub version: Version,
    pub system_id: u8,
    pub component_id: u8,
    pub sequence: u8,
    pub message_id: u32,
}

/// One decoded frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub version: Version,
    pub system_id: u8,
    pub component_id: u8,
    pub sequence: u8,
    pub signature: Signature,
    pub msg: MavMessage,
}

/// Why bytes of a datagram did not become a [`Frame`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrameError {
    #[error("{skipped} bytes without a start-of-frame marker")]
    BadMagic { skipped: usize },
    #[error("truncated frame: needs {needed} bytes, {available} left in the datagram")]
    Truncated { needed: usize, available: usize },
    #[error("unsupported incompatibility flags {flags:#04x}")]
    UnsupportedFlags { flags: u8 },
    #[error("unknown message id {}", header.message_id)]
    UnknownMessageId { header: FrameHeader },
    #[error("bad CRC on message id {}", header.message_id)]
    BadCrc { header: FrameHeader },
    #[error("message id {}: {fault}", header.message_id)]
    BadSignature {
        header: FrameHeader,
        fault: SignatureFault,
    },
    #[error("message id {}: {enum_type} has no value {value}", header.message_id)]
    InvalidEnum {
        header: FrameHeader,
        enum_type: &'static str,
        value: u64,
        /// Set for COMMAND_LONG / COMMAND_INT, which still need an ACK.
        command: Option<RawCommand>,
        /// The frame's signature state: act on it only under the same policy as a [`Frame`].
        signature: Signature,
    },
    #[error("message id {}: {reason}", header.message_id)]
    Malformed { header: FrameHeader, reason: String },
}

/// Decodes datagrams and keeps the link's counters.
#[derive(Default)]
pub struct Decoder {
    signing: Option<Arc<Signing>>,
    stats: LinkStats,
}

impl Decoder {
    /// A decoder that accepts signed frames without checking them.
    pub fn new() -> Self {
        Self::default()
    }

    /// A decoder that verifies every signed frame with `signing` (key and replay windows).
    pub fn with_signing(signing: Arc<Signing>) -> Self {
        Self {
            signing: Some(signing),
            stats: LinkStats::default(),
        }
    }

    /// Every frame and every fault in one datagram, in order; counters updated.
    pub fn decode(&mut self, datagram: &[u8]) -> Vec<Result<Frame, FrameError>> {
        decode_datagram(datagram, &mut self.stats, self.signing.as_deref())
    }

    /// [`decode`](Self::decode) handing each outcome to `f` as it is parsed, without
    /// collecting them (the vehicle link's per-sample path: a `Frame` holds a whole
    /// `MavMessage`, and a growing vector of them is a large allocation per datagram).
    pub fn decode_each(&mut self, datagram: &[u8], f: impl FnMut(Result<Frame, FrameError>)) {
        for_each_frame(datagram, &mut self.stats, self.signing.as_deref(), f);
    }

    pub fn stats(&self) -> &LinkStats {
        &self.stats
    }

    /// Whether signed frames are verified.
    pub fn verifies(&self) -> bool {
        self.signing.is_some()
    }

    /// Counts an unsigned frame the caller refused under its signing policy.
    pub fn refuse_unsigned(&mut self) {
        self.stats.unsigned_refused += 1;
    }
}

/// Walks every frame in one datagram (MAVLink 1 and 2). Never panics; each fault is returned
/// and counted in `stats`. With `verify`, signed frames are checked; without, accepted unchecked.
pub fn decode_datagram(
    datagram: &[u8],
    stats: &mut LinkStats,
    verify: Option<&Signing>,
) -> Vec<Result<Frame, FrameError>> {
    let mut out = Vec::new();
    for_each_frame(datagram, stats, verify, |r| out.push(r));
    out
}

/// [`decode_datagram`] with each outcome handed to `f` in order.
fn for_each_frame(
    datagram: &[u8],
    stats: &mut LinkStats,
    verify: Option<&Signing>,
    mut f: impl FnMut(Result<Frame, FrameError>),
) {
    stats.bytes += datagram.len() as u64;
    for step in raw_frames(datagram) {
        let outcome = step.and_then(|frame| decode_frame(&frame, verify));
        stats.record(&outcome);
        f(outcome);
    }
}

/// One whole frame, copied into the crate's buffer for its version.
pub(super) enum RawFrame {
    V1(MAVLinkV1MessageRaw),
    V2(MAVLinkV2MessageRaw),
}

impl RawFrame {
    pub(super) fn header(&self) -> FrameHeader {
        match self {
            RawFrame::V1(raw) => FrameHeader {
                version: Version::V1,
                system_id: raw.system_id(),
                component_id: raw.component_id(),
                sequence: raw.sequence(),
                message_id: u32::from(raw.message_id()),
            },
            RawFrame::V2(raw) => FrameHeader {
                version: Version::V2,
                // The walk refuses the 32-bit system id flag, so the id is one byte.
                system_id: u8::try_from(raw.system_id()).unwrap_or(u8::MAX),
                component_id: raw.component_id(),
                sequence: raw.sequence(),
                message_id: raw.message_id(),
            },
        }
    }

    /// The frame's CRC against its message's CRC_EXTRA (0 for an id the dialect lacks).
    pub(super) fn has_valid_crc(&self) -> bool {
        match self {
            RawFrame::V1(raw) => raw.has_valid_crc::<MavMessage>(),
            RawFrame::V2(raw) => raw.has_valid_crc::<MavMessage>(),
        }
    }

    pub(super) fn payload(&self) -> &[u8] {
        match self {
            RawFrame::V1(raw) => raw.payload(),
            RawFrame::V2(raw) => raw.payload(),
        }
    }
}

/// The frames of a datagram in order, each the bytes of one whole frame or the fault that
/// stands in for the bytes it covers (junk before a marker, a truncated frame, unknown flags).
/// Every step consumes at least one byte, so the walk ends.
pub struct FrameSlices<'a> {
    rest: &'a [u8],
}

impl<'a> FrameSlices<'a> {
    pub fn new(datagram: &'a [u8]) -> Self {
        Self { rest: datagram }
    }

    /// The next step and the bytes it covers (>= 1 for a non-empty `rest`).
    pub(super) fn split(rest: &[u8]) -> (Result<usize, FrameError>, usize) {
        let truncated = |needed| {
            let available = rest.len();
            (Err(FrameError::Truncated { needed, available }), available)
        };
        let total = match rest[0] {
            STX_V2 => {
                if rest.len() < V2_HEADER_LEN {
                    return truncated(V2_HEADER_LEN);
                }
                let flags = rest[v2::INCOMPAT_FLAGS_OFFSET];
                let signature_len = if flags & IFLAG_SIGNED != 0 {
                    v2::SIGNATURE_SIZE
                } else {
                    0
                };
                let total = V2_HEADER_LEN
                    + usize::from(rest[PAYLOAD_LEN_OFFSET])
                    + CHECKSUM_SIZE
                    + signature_len;
                if flags & !IFLAG_SIGNED != 0 {
                    // Unknown flags (SYSID32 included) may change the layout; skip what the
                    // length implies.
                    let skipped = total.min(rest.len());
                    return (Err(FrameError::UnsupportedFlags { flags }), skipped);
                }
                total
            }
            STX_V1 => {
                if rest.len() < V1_HEADER_LEN {
                    return truncated(V1_HEADER_LEN);
                }
                V1_HEADER_LEN + usize::from(rest[PAYLOAD_LEN_OFFSET]) + CHECKSUM_SIZE
            }
            _ => {
                let skipped = rest
                    .iter()
                    .position(|&b| b == STX_V1 || b == STX_V2)
                    .unwrap_or(rest.len());
                return (Err(FrameError::BadMagic { skipped }), skipped);
            }
        };
        if rest.len() < total {
            return truncated(total);
        }
        (Ok(total), total)
    }
}

impl<'a> Iterator for FrameSlices<'a> {
    type Item = Result<&'a [u8], FrameError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.rest.is_empty() {
            return None;
        }
        let (step, used) = Self::split(self.rest);
        let (covered, rest) = self.rest.split_at(used.clamp(1, self.rest.len()));
        self.rest = rest;
        Some(step.map(|total| &covered[..total]))
    }
}

/// [`FrameSlices`] with each frame copied into the crate's buffer for its version.
pub(super) fn raw_frames(datagram: &[u8]) -> impl Iterator<Item = Result<RawFrame, FrameError>> {
    FrameSlices::new(datagram).map(|step| {
        step.map(|bytes| {
            if bytes[0] == STX_V2 {
                let mut buf = [0u8; MAX_FRAME_SIZE];
                buf[..bytes.len()].copy_from_slice(bytes);
                RawFrame::V2(MAVLinkV2MessageRaw::from_bytes_unparsed(buf))
            } else {
                let mut buf = [0u8; v1::FRAME_SIZE];
                buf[..bytes.len()].copy_from_slice(bytes);
                RawFrame::V1(MAVLinkV1MessageRaw::from_bytes_unparsed(buf))
            }
        })
    })
}

pub(super) fn is_known(message_id: u32) -> bool {
    MavMessage::default_message_from_id(message_id).is_some()
}

fn decode_frame(frame: &RawFrame, verify: Option<&Signing>) -> Result<Frame, FrameError> {
    let header = frame.header();
    // The CRC first: a known id with a good CRC goes straight to the parse, without building
    // the id's default message to learn that it is known.
    let crc_ok = frame.has_valid_crc();
    let signature = match frame {
        RawFrame::V1(_) => Signature::Unsigned,
        RawFrame::V2(raw) if raw.incompatibility_flags() & IFLAG_SIGNED == 0 => Signature::Unsigned,
        RawFrame::V2(raw) => {
            let link_id = raw.signature_link_id();
            match verify {
                None => Signature::Unchecked { link_id },
                // Only a frame with a valid CRC may touch the replay window; the unsigned
                // allow-list is the caller's policy on `Signature`.
                Some(_) if !crc_ok || !is_known(header.message_id) => {
                    Signature::Unchecked { link_id }
                }
                Some(signing) => match signing.verify(raw) {
                    Ok(()) => Signature::Verified { link_id },
                    Err(fault) => return Err(FrameError::BadSignature { header, fault }),
                },
            }
        }
    };
    if !crc_ok {
        // An unknown id's CRC_EXTRA reads 0: its frame is classified here when that CRC
        // fails, or by the parse's own unknown-id error when it happens to match.
        return Err(if is_known(header.message_id) {
            FrameError::BadCrc { header }
        } else {
            FrameError::UnknownMessageId { header }
        });
    }
    let version = match header.version {
        Version::V1 => MavlinkVersion::V1,
        Version::V2 => MavlinkVersion::V2,
    };
    let payload = frame.payload();
    match MavMessage::parse(version, header.message_id, payload) {
        Ok(msg) => Ok(Frame {
            version: header.version,
            system_id: header.system_id,
            component_id: header.component_id,
            sequence: header.sequence,
            signature,
            msg,
        }),
        Err(ParserError::UnknownMessage { .. }) => Err(FrameError::UnknownMessageId { header }),
        Err(ParserError::InvalidEnum { enum_type, value }) => Err(FrameError::InvalidEnum {
            header,
            enum_type,
            value,
            command: raw_command(header.message_id, payload),
            signature,
        }),
        Err(e) => Err(FrameError::Malformed {
            header,
            reason: e.to_string(),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::codec::test_support::*;
    use crate::link::codec::{Encoder, IFLAG_SIGNED};
    use mavlink::dialects::common::*;
    use mavlink::{MAVLinkV1MessageRaw, MavHeader};

    #[test]
    fn round_trip_every_sample_message() {
        let mut enc = Encoder::autopilot();
        for (i, msg) in samples().into_iter().enumerate() {
            let bytes = enc.encode(&msg);
            let frame = only_frame(&bytes);
            assert_eq!(frame.msg, msg, "message {}", msg.message_name());
            assert_eq!(frame.version, Version::V2);
            assert_eq!((frame.system_id, frame.component_id), (1, 1));
            assert_eq!(frame.sequence, i as u8);
            assert_eq!(frame.signature, Signature::Unsigned);
        }
    }

    #[test]
    fn hand_built_v1_heartbeat_decodes() {
        // custom_mode u32, type, autopilot, base_mode, system_status, mavlink_version
        let payload = [19, 0, 0, 0, 6, 8, 0x01, 4, 3];
        let mut bytes = vec![STX_V1, payload.len() as u8, 7, 255, 190, 0];
        bytes.extend_from_slice(&payload);
        let crc = mavlink::calculate_crc(&bytes[1..], 50); // HEARTBEAT crc_extra = 50
        bytes.extend_from_slice(&crc.to_le_bytes());

        let mut raw = MAVLinkV1MessageRaw::new();
        let frame = only_frame(&bytes);
        raw.serialize_message(
            MavHeader {
                system_id: 255,
                component_id: 190,
                sequence: 7,
            },
            &frame.msg,
        );
        assert_eq!(raw.raw_bytes(), &bytes[..], "crate agrees on the v1 layout");
        assert_eq!(frame.version, Version::V1);
        assert_eq!(
            (frame.system_id, frame.component_id, frame.sequence),
            (255, 190, 7)
        );
        let MavMessage::HEARTBEAT(hb) = frame.msg else {
            panic!("not a heartbeat: {:?}", frame.msg)
        };
        assert_eq!(hb.custom_mode, 19);
        assert_eq!(hb.mavtype, MavType::MAV_TYPE_GCS);
        assert_eq!(hb.system_status, MavState::MAV_STATE_ACTIVE);
    }

    #[test]
    fn two_frames_in_one_datagram() {
        let mut enc = Encoder::autopilot();
        let mut bytes = enc.encode(&heartbeat());
        bytes.extend(enc.encode(&odometry()));
        let (out, stats) = decode(&bytes);
        assert_eq!(stats.frames_ok, 2);
        assert_eq!(stats.errors(), 0);
        assert_eq!(out.len(), 2);
        assert_eq!(out[1].as_ref().map(|f| f.msg.clone()), Ok(odometry()));
        assert_eq!(stats.bytes, bytes.len() as u64);
    }

    #[test]
    fn bad_crc_is_counted_and_the_next_frame_survives() {
        let mut enc = Encoder::autopilot();
        let mut bad = enc.encode(&heartbeat());
        let last = bad.len() - 1;
        bad[last] ^= 0xFF;
        bad.extend(enc.encode(&heartbeat()));
        let (out, stats) = decode(&bad);
        assert!(matches!(out[0], Err(FrameError::BadCrc { .. })), "{out:?}");
        assert_eq!((stats.bad_crc, stats.frames_ok), (1, 1));
        assert_eq!(stats.errors_comm(), 1);
        assert_eq!(stats.drop_rate_comm(), 5000);
    }

    #[test]
    fn unknown_message_id_is_counted() {
        let bytes = raw_v2_frame((1, 1, 0), 60_000, 0, &[1, 2, 3]);
        let (out, stats) = decode(&bytes);
        assert!(
            matches!(out[0], Err(FrameError::UnknownMessageId { header }) if header.message_id == 60_000),
            "{out:?}"
        );
        assert_eq!(stats.unknown_id, 1);
        assert_eq!(
            stats.errors(),
            0,
            "an intact unknown message is not a link error"
        );
        // Its CRC cannot be checked without the id's CRC_EXTRA: whatever the last two bytes
        // hold, the frame is an unknown id, never a bad CRC.
        let mut other = bytes.clone();
        let last = other.len() - 1;
        other[last] ^= 0x5A;
        let (out, stats) = decode(&other);
        assert!(
            matches!(out[0], Err(FrameError::UnknownMessageId { header }) if header.message_id == 60_000),
            "{out:?}"
        );
        assert_eq!((stats.unknown_id, stats.bad_crc), (1, 0));
    }

    #[test]
    fn truncated_frame_is_counted() {
        let bytes = Encoder::autopilot().encode(&odometry());
        for cut in [1, 5, 9, 10, bytes.len() - 1] {
            let (out, stats) = decode(&bytes[..cut]);
            assert_eq!(out.len(), 1, "cut {cut}");
            assert!(
                matches!(out[0], Err(FrameError::Truncated { .. })),
                "cut {cut}"
            );
            assert_eq!(stats.truncated, 1);
        }
    }

    #[test]
    fn garbage_is_skipped_to_the_next_marker() {
        let mut bytes = vec![0x00, 0x11, 0x22];
        bytes.extend(Encoder::autopilot().encode(&heartbeat()));
        let (out, stats) = decode(&bytes);
        assert_eq!(out[0], Err(FrameError::BadMagic { skipped: 3 }));
        assert!(out[1].is_ok());
        assert_eq!(
            (stats.bad_magic_bytes, stats.resyncs, stats.frames_ok),
            (3, 1, 1)
        );
    }

    #[test]
    fn sysid32_and_unknown_flags_are_rejected() {
        for flags in [0x02, 0x04, 0x80] {
            let mut bytes = Encoder::autopilot().encode(&heartbeat());
            bytes[2] = flags;
            let (out, stats) = decode(&bytes);
            assert_eq!(out[0], Err(FrameError::UnsupportedFlags { flags }));
            assert_eq!(stats.unsupported_flags, 1);
        }
    }

    fn signing(key: u8) -> Arc<Signing> {
        Arc::new(Signing::new([key; 32], 0))
    }

    #[test]
    fn signed_frames_parse_and_verify() {
        let mut enc = Encoder::autopilot().with_signing(signing(7), 3);
        let bytes = enc.encode(&odometry());
        assert_eq!(bytes[2] & IFLAG_SIGNED, IFLAG_SIGNED);

        let frame = only_frame(&bytes);
        assert_eq!(frame.signature, Signature::Unchecked { link_id: 3 });
        assert_eq!(frame.msg, odometry());

        let mut good = Decoder::with_signing(signing(7));
        let out = good.decode(&bytes);
        assert_eq!(
            out[0].as_ref().map(|f| f.signature),
            Ok(Signature::Verified { link_id: 3 })
        );
        let replay = good.decode(&bytes);
        assert!(matches!(
            replay[0],
            Err(FrameError::BadSignature {
                fault: SignatureFault::Replayed,
                ..
            })
        ));
        assert_eq!(good.stats().replayed, 1);

        let mut wrong_key = Decoder::with_signing(signing(8));
        assert!(matches!(
            wrong_key.decode(&bytes)[0],
            Err(FrameError::BadSignature {
                fault: SignatureFault::BadMac,
                ..
            })
        ));
        assert_eq!(wrong_key.stats().bad_signature, 1);

        // An unsigned frame is reported as such; accepting it is the caller's policy.
        let unsigned = Encoder::autopilot().encode(&heartbeat());
        let out = good.decode(&unsigned);
        assert_eq!(
            out[0].as_ref().map(|f| f.signature),
            Ok(Signature::Unsigned)
        );
    }

    mod props {
        use super::*;
        use proptest::prelude::*;

        fn total_outcomes(s: &LinkStats) -> u64 {
            s.frames_ok
                + s.bad_crc
                + s.unknown_id
                + s.truncated
                + s.resyncs
                + s.unsupported_flags
                + s.bad_signature
                + s.replayed
                + s.invalid_enum
                + s.malformed
        }

        fn message() -> impl Strategy<Value = MavMessage> {
            (0usize..4, any::<u32>(), any::<f32>(), any::<u16>()).prop_map(|(k, n, f, c)| match k {
                0 => MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                    custom_mode: n,
                    ..Default::default()
                }),
                1 => MavMessage::ODOMETRY(ODOMETRY_DATA {
                    time_usec: u64::from(n),
                    x: f,
                    frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
                    child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
                    ..Default::default()
                }),
                2 => MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                    text: format!("{n}").as_str().into(),
                    ..Default::default()
                }),
                _ => MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                    progress: c as u8,
                    target_system: (n & 0xFF) as u8,
                    ..Default::default()
                }),
            })
        }

        proptest! {
            #[test]
            fn random_bytes_never_panic_and_are_all_accounted(
                bytes in proptest::collection::vec(any::<u8>(), 0..700)
            ) {
                let (out, stats) = decode(&bytes);
                prop_assert_eq!(out.len() as u64, total_outcomes(&stats));
                prop_assert_eq!(stats.bytes, bytes.len() as u64);
                prop_assert!(bytes.is_empty() || !out.is_empty());
            }

            #[test]
            fn random_bytes_with_markers_never_panic(
                bytes in proptest::collection::vec(
                    prop_oneof![Just(STX_V1), Just(STX_V2), Just(0u8), Just(1u8), any::<u8>()],
                    0..700,
                )
            ) {
                let signer = signing(1);
                let mut stats = LinkStats::default();
                let out = decode_datagram(&bytes, &mut stats, Some(&signer));
                prop_assert_eq!(out.len() as u64, total_outcomes(&stats));
            }

            #[test]
            fn a_single_bit_flip_is_detected(msg in message(), bit in any::<proptest::sample::Index>()) {
                let mut bytes = Encoder::autopilot().encode(&msg);
                let bit = bit.index(bytes.len() * 8);
                let at = bit / 8;
                bytes[at] ^= 1 << (bit % 8);
                let (out, stats) = decode(&bytes);
                prop_assert_eq!(out.len() as u64, total_outcomes(&stats));
                // CRC-16 catches every single-bit error when the frame bounds and message id
                // stay put; a flipped marker, length or id is still reported as some fault.
                if !matches!(at, 0 | 1 | 7..=9) {
                    prop_assert_eq!(stats.frames_ok, 0);
                    prop_assert!(stats.bad_crc == 1 || stats.unsupported_flags == 1
                        || stats.truncated == 1, "{:?}", out);
                } else {
                    prop_assert!(total_outcomes(&stats) >= 1);
                }
            }

            #[test]
            fn every_truncation_is_counted(msg in message(), cut in any::<proptest::sample::Index>()) {
                let bytes = Encoder::autopilot().encode(&msg);
                let cut = 1 + cut.index(bytes.len() - 1);
                let (out, stats) = decode(&bytes[..cut]);
                prop_assert_eq!(out.len(), 1);
                prop_assert_eq!(stats.truncated, 1);
            }

            #[test]
            fn frames_between_garbage_are_all_found(
                msgs in proptest::collection::vec(message(), 1..5),
                junk in proptest::collection::vec(
                    any::<u8>().prop_filter("no marker", |b| *b != STX_V1 && *b != STX_V2),
                    0..20,
                ),
            ) {
                let mut enc = Encoder::autopilot();
                let mut bytes = Vec::new();
                for m in &msgs {
                    bytes.extend_from_slice(&junk);
                    bytes.extend(enc.encode(m));
                }
                let (out, stats) = decode(&bytes);
                prop_assert_eq!(stats.frames_ok, msgs.len() as u64);
                let got: Vec<MavMessage> = out.into_iter().filter_map(Result::ok).map(|f| f.msg).collect();
                // NaN payloads compare unequal; compare the encodings instead.
                let mut e1 = Encoder::autopilot();
                let mut e2 = Encoder::autopilot();
                for (g, m) in got.iter().zip(&msgs) {
                    prop_assert_eq!(e1.encode(g), e2.encode(m));
                }
            }
        }
    }
}
