//! MAVLink framing: every frame in a datagram is decoded or reported, never silently dropped.
//!
//! This is "Recipe B" of `design/rust-mavlink-notes.md` §5: the crate's reader skips bad CRCs,
//! unknown ids and unknown enum values without a trace, so the framing, CRC and signature checks
//! are done here and only the payload decoding is left to the generated dialect.

use std::sync::Arc;

use mavlink::dialects::common::{MavMessage, MavResult};
use mavlink::{MAVLinkV2MessageRaw, MavlinkVersion, Message};

use super::crc::frame_crc;

use super::signing::{SignatureFault, Signing};

/// MAVLink 1 start-of-frame marker.
pub const STX_V1: u8 = 0xFE;
/// MAVLink 2 start-of-frame marker.
pub const STX_V2: u8 = 0xFD;
/// Incompatibility flag: the frame carries a 13-byte signature.
pub const IFLAG_SIGNED: u8 = 0x01;

const V1_HEADER_LEN: usize = 6; // STX, len, seq, sysid, compid, msgid
const V2_HEADER_LEN: usize = 10; // STX, len, incompat, compat, seq, sysid, compid, msgid[3]
const CRC_LEN: usize = 2;
const SIGNATURE_LEN: usize = 13; // link id, 48-bit timestamp, 48-bit signature
const MAX_FRAME_LEN: usize = mavlink::consts::MAX_FRAME_SIZE;
const MAX_PAYLOAD_LEN: usize = 255;

const COMMAND_INT_ID: u32 = 75;
const COMMAND_LONG_ID: u32 = 76;
const COMMAND_ACK_ID: u32 = 77;
const COMMAND_ACK_CRC_EXTRA: u8 = 143;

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

/// A COMMAND_LONG / COMMAND_INT read straight from its payload bytes, for command numbers the
/// dialect does not know, so the core can still answer COMMAND_ACK(UNSUPPORTED).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RawCommand {
    /// True for COMMAND_INT (75), false for COMMAND_LONG (76).
    pub is_int: bool,
    pub command: u16,
    pub target_system: u8,
    pub target_component: u8,
    /// param1..7; for COMMAND_INT param5/6 are the raw integers x, y cast to f32, param7 is z.
    pub params: [f32; 7],
    /// COMMAND_LONG confirmation counter; 0 for COMMAND_INT.
    pub confirmation: u8,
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
    let mut pos = 0;
    while pos < datagram.len() {
        let rest = &datagram[pos..];
        let (outcome, used) = match rest[0] {
            STX_V2 => decode_v2(rest, verify),
            STX_V1 => decode_v1(rest),
            _ => {
                let skipped = rest
                    .iter()
                    .position(|&b| b == STX_V1 || b == STX_V2)
                    .unwrap_or(rest.len());
                (Err(FrameError::BadMagic { skipped }), skipped)
            }
        };
        stats.record(&outcome);
        f(outcome);
        // Every branch consumes at least one byte, so the loop terminates.
        pos += used.max(1);
    }
}

fn truncated(needed: usize, available: usize) -> (Result<Frame, FrameError>, usize) {
    (Err(FrameError::Truncated { needed, available }), available)
}

fn decode_v1(buf: &[u8]) -> (Result<Frame, FrameError>, usize) {
    if buf.len() < V1_HEADER_LEN {
        return truncated(V1_HEADER_LEN, buf.len());
    }
    let payload_len = usize::from(buf[1]);
    let total = V1_HEADER_LEN + payload_len + CRC_LEN;
    if buf.len() < total {
        return truncated(total, buf.len());
    }
    let header = FrameHeader {
        version: Version::V1,
        sequence: buf[2],
        system_id: buf[3],
        component_id: buf[4],
        message_id: u32::from(buf[5]),
    };
    let payload = &buf[V1_HEADER_LEN..V1_HEADER_LEN + payload_len];
    let crc_at = V1_HEADER_LEN + payload_len;
    let outcome = check_and_parse(
        header,
        &buf[1..crc_at],
        [buf[crc_at], buf[crc_at + 1]],
        payload,
        Signature::Unsigned,
    );
    (outcome, total)
}

fn decode_v2(buf: &[u8], verify: Option<&Signing>) -> (Result<Frame, FrameError>, usize) {
    if buf.len() < V2_HEADER_LEN {
        return truncated(V2_HEADER_LEN, buf.len());
    }
    let payload_len = usize::from(buf[1]);
    let flags = buf[2];
    let signed = flags & IFLAG_SIGNED != 0;
    let total = V2_HEADER_LEN + payload_len + CRC_LEN + if signed { SIGNATURE_LEN } else { 0 };
    if flags & !IFLAG_SIGNED != 0 {
        // Unknown flags (SYSID32 included) may change the layout; skip what the length implies.
        return (
            Err(FrameError::UnsupportedFlags { flags }),
            total.min(buf.len()),
        );
    }
    if buf.len() < total {
        return truncated(total, buf.len());
    }
    let header = FrameHeader {
        version: Version::V2,
        sequence: buf[4],
        system_id: buf[5],
        component_id: buf[6],
        message_id: u32::from_le_bytes([buf[7], buf[8], buf[9], 0]),
    };
    let crc_at = V2_HEADER_LEN + payload_len;
    let signature = if !signed {
        Signature::Unsigned
    } else {
        let link_id = buf[crc_at + CRC_LEN];
        match verify {
            None => Signature::Unchecked { link_id },
            Some(signing) => {
                // The unsigned allow-list is the caller's policy on `Signature`.
                let mut bytes = [0u8; MAX_FRAME_LEN];
                bytes[..total].copy_from_slice(&buf[..total]);
                let raw = MAVLinkV2MessageRaw::from_bytes_unparsed(bytes);
                // Only a frame with a valid CRC may touch the replay window.
                if !header_known_and_crc_ok(&header, &buf[1..crc_at], &buf[crc_at..crc_at + 2]) {
                    Signature::Unchecked { link_id }
                } else {
                    match signing.verify(&raw) {
                        Ok(()) => Signature::Verified { link_id },
                        Err(fault) => {
                            return (Err(FrameError::BadSignature { header, fault }), total);
                        }
                    }
                }
            }
        }
    };
    let payload = &buf[V2_HEADER_LEN..crc_at];
    let outcome = check_and_parse(
        header,
        &buf[1..crc_at],
        [buf[crc_at], buf[crc_at + 1]],
        payload,
        signature,
    );
    (outcome, total)
}

fn header_known_and_crc_ok(header: &FrameHeader, crc_input: &[u8], crc_bytes: &[u8]) -> bool {
    MavMessage::default_message_from_id(header.message_id).is_some()
        && crc_bytes == frame_crc(crc_input, MavMessage::extra_crc(header.message_id)).to_le_bytes()
}

fn check_and_parse(
    header: FrameHeader,
    crc_input: &[u8],
    crc_bytes: [u8; 2],
    payload: &[u8],
    signature: Signature,
) -> Result<Frame, FrameError> {
    let id = header.message_id;
    // The CRC first: a known id with a good CRC goes straight to the parse, without building
    // the id's default message to learn that it is known (2 us of cold code a sample on the
    // vehicle link). An unknown id's CRC_EXTRA reads 0; its frame is classified here when that
    // CRC fails, or by the parse's own unknown-id error when it happens to match.
    if frame_crc(crc_input, MavMessage::extra_crc(id)) != u16::from_le_bytes(crc_bytes) {
        return Err(if MavMessage::default_message_from_id(id).is_none() {
            FrameError::UnknownMessageId { header }
        } else {
            FrameError::BadCrc { header }
        });
    }
    let version = match header.version {
        Version::V1 => MavlinkVersion::V1,
        Version::V2 => MavlinkVersion::V2,
    };
    match MavMessage::parse(version, id, payload) {
        Ok(msg) => Ok(Frame {
            version: header.version,
            system_id: header.system_id,
            component_id: header.component_id,
            sequence: header.sequence,
            signature,
            msg,
        }),
        Err(mavlink::error::ParserError::UnknownMessage { .. }) => {
            Err(FrameError::UnknownMessageId { header })
        }
        Err(mavlink::error::ParserError::InvalidEnum { enum_type, value }) => {
            Err(FrameError::InvalidEnum {
                header,
                enum_type,
                value,
                command: raw_command(id, payload),
                signature,
            })
        }
        Err(e) => Err(FrameError::Malformed {
            header,
            reason: e.to_string(),
        }),
    }
}

/// Reads COMMAND_LONG / COMMAND_INT fields from the wire layout (fields sorted by size; the
/// MAVLink 2 trailing-zero truncation is undone by zero-padding).
pub fn raw_command(message_id: u32, payload: &[u8]) -> Option<RawCommand> {
    if message_id != COMMAND_LONG_ID && message_id != COMMAND_INT_ID {
        return None;
    }
    let mut p = [0u8; 35];
    let n = payload.len().min(p.len());
    p[..n].copy_from_slice(&payload[..n]);
    let f32_at = |i: usize| f32::from_le_bytes([p[i], p[i + 1], p[i + 2], p[i + 3]]);
    let i32_at = |i: usize| i32::from_le_bytes([p[i], p[i + 1], p[i + 2], p[i + 3]]);
    let is_int = message_id == COMMAND_INT_ID;
    let params = if is_int {
        // param1..4, x: i32, y: i32, z: f32
        [
            f32_at(0),
            f32_at(4),
            f32_at(8),
            f32_at(12),
            i32_at(16) as f32,
            i32_at(20) as f32,
            f32_at(24),
        ]
    } else {
        [
            f32_at(0),
            f32_at(4),
            f32_at(8),
            f32_at(12),
            f32_at(16),
            f32_at(20),
            f32_at(24),
        ]
    };
    Some(RawCommand {
        is_int,
        command: u16::from_le_bytes([p[28], p[29]]),
        target_system: p[30],
        target_component: p[31],
        params,
        confirmation: if is_int { 0 } else { p[32] },
    })
}

/// A message to send: a dialect message, or a COMMAND_ACK for a command number the dialect
/// lacks (its `MavCmd` cannot hold it).
#[derive(Debug, Clone, PartialEq)]
#[allow(clippy::large_enum_variant)] // short-lived, built and encoded at once; boxing buys nothing
pub enum Outgoing {
    Message(MavMessage),
    CommandAck {
        command: u16,
        result: MavResult,
        target_system: u8,
        target_component: u8,
    },
}

impl Outgoing {
    /// The MAVLink message id this becomes.
    pub fn message_id(&self) -> u32 {
        match self {
            Outgoing::Message(m) => m.message_id(),
            Outgoing::CommandAck { .. } => COMMAND_ACK_ID,
        }
    }
}

impl From<MavMessage> for Outgoing {
    fn from(msg: MavMessage) -> Self {
        Outgoing::Message(msg)
    }
}

/// Serializes MAVLink 2 frames with one identity and one sequence counter (one per endpoint).
pub struct Encoder {
    pub system_id: u8,
    pub component_id: u8,
    /// Sequence number of the next frame.
    pub seq: u8,
    /// The signer and the link id written into each signature.
    signing: Option<(Arc<Signing>, u8)>,
}

impl Encoder {
    pub fn new(system_id: u8, component_id: u8) -> Self {
        Self {
            system_id,
            component_id,
            seq: 0,
            signing: None,
        }
    }

    /// The daemon's identity: system 1, component 1 (MAV_COMP_ID_AUTOPILOT1).
    pub fn autopilot() -> Self {
        Self::new(1, 1)
    }

    /// Signs every frame this encoder produces, with `link_id` in the signature.
    pub fn with_signing(mut self, signing: Arc<Signing>, link_id: u8) -> Self {
        self.signing = Some((signing, link_id));
        self
    }

    pub fn encode(&mut self, msg: &MavMessage) -> Vec<u8> {
        self.encode_with(msg, <[u8]>::to_vec)
    }

    /// [`encode`](Self::encode) handing the frame's bytes to `f` from the stack (the vehicle
    /// link's per-sample send: no allocation).
    pub fn encode_with<R>(&mut self, msg: &MavMessage, f: impl FnOnce(&[u8]) -> R) -> R {
        let mut payload = [0u8; MAX_PAYLOAD_LEN];
        // `ser` applies the MAVLink 2 trailing-zero truncation (at least one byte stays).
        let n = msg.ser(MavlinkVersion::V2, &mut payload);
        let id = msg.message_id();
        self.frame_with(id, MavMessage::extra_crc(id), &payload[..n], f)
    }

    pub fn encode_outgoing(&mut self, out: &Outgoing) -> Vec<u8> {
        match out {
            Outgoing::Message(msg) => self.encode(msg),
            Outgoing::CommandAck {
                command,
                result,
                target_system,
                target_component,
            } => self.encode_command_ack_raw(*command, *result, *target_system, *target_component),
        }
    }

    /// COMMAND_ACK built byte by byte, so any command number can be acknowledged.
    pub fn encode_command_ack_raw(
        &mut self,
        command: u16,
        result: MavResult,
        target_system: u8,
        target_component: u8,
    ) -> Vec<u8> {
        let c = command.to_le_bytes();
        // Wire order: command u16, result u8, progress u8, result_param2 i32, target_system,
        // target_component (the last four are MAVLink 2 extensions).
        let payload = [
            c[0],
            c[1],
            result as u8,
            0,
            0,
            0,
            0,
            0,
            target_system,
            target_component,
        ];
        let mut n = payload.len();
        while n > 1 && payload[n - 1] == 0 {
            n -= 1;
        }
        self.frame(COMMAND_ACK_ID, COMMAND_ACK_CRC_EXTRA, &payload[..n])
    }

    fn frame(&mut self, id: u32, crc_extra: u8, payload: &[u8]) -> Vec<u8> {
        self.frame_with(id, crc_extra, payload, <[u8]>::to_vec)
    }

    fn frame_with<R>(
        &mut self,
        id: u32,
        crc_extra: u8,
        payload: &[u8],
        f: impl FnOnce(&[u8]) -> R,
    ) -> R {
        let n = payload.len().min(MAX_PAYLOAD_LEN);
        let id_bytes = id.to_le_bytes();
        let flags = if self.signing.is_some() {
            IFLAG_SIGNED
        } else {
            0
        };
        let mut buf = [0u8; MAX_FRAME_LEN];
        buf[..V2_HEADER_LEN].copy_from_slice(&[
            STX_V2,
            n as u8,
            flags,
            0,
            self.seq,
            self.system_id,
            self.component_id,
            id_bytes[0],
            id_bytes[1],
            id_bytes[2],
        ]);
        buf[V2_HEADER_LEN..V2_HEADER_LEN + n].copy_from_slice(&payload[..n]);
        let crc_at = V2_HEADER_LEN + n;
        let crc = frame_crc(&buf[1..crc_at], crc_extra);
        buf[crc_at..crc_at + CRC_LEN].copy_from_slice(&crc.to_le_bytes());
        self.seq = self.seq.wrapping_add(1);
        match &self.signing {
            None => f(&buf[..crc_at + CRC_LEN]),
            Some((signing, link_id)) => {
                let mut raw = MAVLinkV2MessageRaw::from_bytes_unparsed(buf);
                signing.sign(&mut raw, *link_id);
                f(raw.raw_bytes())
            }
        }
    }
}

// ------------------------------------------------------------------------------------------
// MISSION_ITEM_INT read from raw bytes

/// MISSION_ITEM_INT message id.
pub const MISSION_ITEM_INT_ID: u32 = 73;
const MISSION_ITEM_INT_CRC_EXTRA: u8 = 38;
/// Wire length of MISSION_ITEM_INT with its `mission_type` extension.
const MISSION_ITEM_INT_LEN: usize = 38;

/// A MISSION_ITEM_INT read straight from its payload bytes, for items the dialect cannot
/// decode (a MAV_CMD, MAV_FRAME or MAV_MISSION_TYPE value outside `common` makes the whole
/// frame an [`FrameError::InvalidEnum`]); the mission protocol still owes the uploader a
/// MISSION_ACK (UNSUPPORTED / UNSUPPORTED_FRAME) for that `seq`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RawMissionItem {
    pub params: [f32; 4],
    /// degE7 for global frames, metres × 1e4 for local ones.
    pub x: i32,
    pub y: i32,
    pub z: f32,
    pub seq: u16,
    pub command: u16,
    pub target_system: u8,
    pub target_component: u8,
    pub frame: u8,
    pub current: u8,
    pub autocontinue: u8,
    /// MAV_MISSION_TYPE (0 when the MAVLink 2 extension was truncated or absent).
    pub mission_type: u8,
}

/// Reads MISSION_ITEM_INT fields from the wire layout (fields sorted by size: param1..4, x, y,
/// z, seq, command, target_system, target_component, frame, current, autocontinue, then the
/// mission_type extension; trailing-zero truncation undone by zero-padding).
pub fn raw_mission_item(message_id: u32, payload: &[u8]) -> Option<RawMissionItem> {
    if message_id != MISSION_ITEM_INT_ID {
        return None;
    }
    let mut p = [0u8; MISSION_ITEM_INT_LEN];
    let n = payload.len().min(p.len());
    p[..n].copy_from_slice(&payload[..n]);
    let f32_at = |i: usize| f32::from_le_bytes([p[i], p[i + 1], p[i + 2], p[i + 3]]);
    let i32_at = |i: usize| i32::from_le_bytes([p[i], p[i + 1], p[i + 2], p[i + 3]]);
    Some(RawMissionItem {
        params: [f32_at(0), f32_at(4), f32_at(8), f32_at(12)],
        x: i32_at(16),
        y: i32_at(20),
        z: f32_at(24),
        seq: u16::from_le_bytes([p[28], p[29]]),
        command: u16::from_le_bytes([p[30], p[31]]),
        target_system: p[32],
        target_component: p[33],
        frame: p[34],
        current: p[35],
        autocontinue: p[36],
        mission_type: p[37],
    })
}

/// The `seq` of a MISSION_ITEM_INT payload (what the daemon needs to answer an undecodable
/// item), `None` for another message id.
pub fn raw_mission_item_seq(message_id: u32, payload: &[u8]) -> Option<u16> {
    raw_mission_item(message_id, payload).map(|r| r.seq)
}

/// Every MISSION_ITEM_INT frame with a valid CRC in `datagram`, with its header, read from the
/// raw bytes. [`decode_datagram`] reports an undecodable item only as `InvalidEnum` (without
/// the payload); the daemon calls this on the same datagram and matches the header
/// (system, component, sequence). Signatures are not checked here: act only on frames the
/// decoder already accepted (an `InvalidEnum` is reported only after the signature check).
pub fn raw_mission_items(datagram: &[u8]) -> Vec<(FrameHeader, RawMissionItem)> {
    let mut out = Vec::new();
    let mut pos = 0;
    while pos < datagram.len() {
        let rest = &datagram[pos..];
        let (header_len, version) = match rest[0] {
            STX_V2 => (V2_HEADER_LEN, Version::V2),
            STX_V1 => (V1_HEADER_LEN, Version::V1),
            _ => {
                pos += 1;
                continue;
            }
        };
        if rest.len() < header_len {
            break;
        }
        let payload_len = usize::from(rest[1]);
        let signed = version == Version::V2 && rest[2] & IFLAG_SIGNED != 0;
        let total = header_len + payload_len + CRC_LEN + if signed { SIGNATURE_LEN } else { 0 };
        if rest.len() < total {
            pos += 1;
            continue;
        }
        let header = match version {
            Version::V2 => FrameHeader {
                version,
                sequence: rest[4],
                system_id: rest[5],
                component_id: rest[6],
                message_id: u32::from_le_bytes([rest[7], rest[8], rest[9], 0]),
            },
            Version::V1 => FrameHeader {
                version,
                sequence: rest[2],
                system_id: rest[3],
                component_id: rest[4],
                message_id: u32::from(rest[5]),
            },
        };
        let crc_at = header_len + payload_len;
        let crc_ok = frame_crc(&rest[1..crc_at], MISSION_ITEM_INT_CRC_EXTRA)
            == u16::from_le_bytes([rest[crc_at], rest[crc_at + 1]]);
        if header.message_id == MISSION_ITEM_INT_ID && crc_ok {
            if let Some(item) = raw_mission_item(header.message_id, &rest[header_len..crc_at]) {
                out.push((header, item));
            }
            pos += total;
        } else if header.message_id != MISSION_ITEM_INT_ID {
            pos += total; // another message: step over it
        } else {
            pos += 1; // a corrupt item: resynchronise on the next marker
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::*;
    use mavlink::{MAVLinkV1MessageRaw, MavHeader};

    fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 16,
            mavtype: MavType::MAV_TYPE_GCS,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    fn odometry() -> MavMessage {
        let mut pose_covariance = [0.0f32; 21];
        pose_covariance[0] = 0.01;
        pose_covariance[20] = 0.002;
        MavMessage::ODOMETRY(ODOMETRY_DATA {
            time_usec: 123_456_789,
            x: 1.5,
            y: -2.0,
            z: 3.25,
            q: [1.0, 0.0, 0.0, 0.0],
            vx: 0.1,
            vy: 0.2,
            vz: -0.3,
            rollspeed: 0.01,
            pitchspeed: 0.02,
            yawspeed: 0.03,
            pose_covariance,
            velocity_covariance: [0.0; 21],
            frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
            child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
            reset_counter: 2,
            estimator_type: MavEstimatorType::MAV_ESTIMATOR_TYPE_VIO,
            quality: 80,
        })
    }

    fn samples() -> Vec<MavMessage> {
        vec![
            heartbeat(),
            odometry(),
            MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                errors_comm: 7,
                drop_rate_comm: 150,
                ..Default::default()
            }),
            MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: 1000,
                x: 1.0,
                y: 2.0,
                z: 3.0,
                vx: 0.5,
                vy: 0.0,
                vz: -0.5,
            }),
            MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms: 1000,
                roll: 0.1,
                pitch: -0.2,
                yaw: 3.0,
                rollspeed: 0.0,
                pitchspeed: 0.0,
                yawspeed: 0.1,
            }),
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
                x: 5.0,
                y: -5.0,
                z: 2.0,
                yaw: 1.0,
                type_mask: PositionTargetTypemask::from_bits_retain(2552),
                target_system: 1,
                target_component: 1,
                coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
                ..Default::default()
            }),
            MavMessage::SET_ACTUATOR_CONTROL_TARGET(SET_ACTUATOR_CONTROL_TARGET_DATA {
                time_usec: 42,
                controls: [0.5, -0.5, 1.0, -1.0, 0.0, 0.25, 0.0, 0.0],
                group_mlx: 0,
                target_system: 1,
                target_component: 1,
            }),
            MavMessage::PARAM_SET(PARAM_SET_DATA {
                param_value: 2.0,
                target_system: 1,
                target_component: 1,
                param_id: "CTRL_MODE".into(),
                param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
            }),
            MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
                param_value: 2.0,
                param_count: 10,
                param_index: 3,
                param_id: "CTRL_MODE".into(),
                param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
            }),
            MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
                target_system: 1,
                target_component: 1,
            }),
            MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                param1: 1.0,
                param2: 21196.0,
                command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                target_system: 1,
                target_component: 1,
                ..Default::default()
            }),
            MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                severity: MavSeverity::MAV_SEVERITY_WARNING,
                text: "hello".into(),
                id: 0,
                chunk_seq: 0,
            }),
            MavMessage::MANUAL_CONTROL(MANUAL_CONTROL_DATA {
                x: 100,
                y: -200,
                z: 500,
                r: 0,
                buttons: 3,
                target: 1,
                ..Default::default()
            }),
        ]
    }

    fn decode(bytes: &[u8]) -> (Vec<Result<Frame, FrameError>>, LinkStats) {
        let mut stats = LinkStats::default();
        let out = decode_datagram(bytes, &mut stats, None);
        (out, stats)
    }

    fn only_frame(bytes: &[u8]) -> Frame {
        let (mut out, stats) = decode(bytes);
        assert_eq!(out.len(), 1, "want one outcome, got {out:?}");
        assert_eq!(stats.frames_ok, 1);
        out.remove(0).expect("valid frame")
    }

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
    fn encoder_matches_the_crate_serializer() {
        let mut enc = Encoder::new(1, 1);
        enc.seq = 9;
        for msg in samples() {
            let ours = enc.encode(&msg);
            let mut raw = MAVLinkV2MessageRaw::new();
            let header = MavHeader {
                system_id: 1,
                component_id: 1,
                sequence: enc.seq.wrapping_sub(1),
            };
            raw.serialize_message(header, &msg);
            assert_eq!(ours, raw.raw_bytes(), "{}", msg.message_name());
        }
    }

    #[test]
    fn sequence_counts_and_wraps() {
        let mut enc = Encoder::autopilot();
        enc.seq = 255;
        assert_eq!(only_frame(&enc.encode(&heartbeat())).sequence, 255);
        assert_eq!(only_frame(&enc.encode(&heartbeat())).sequence, 0);
    }

    #[test]
    fn hand_built_v1_heartbeat_decodes() {
        // custom_mode u32, type, autopilot, base_mode, system_status, mavlink_version
        let payload = [19, 0, 0, 0, 6, 8, 0x01, 4, 3];
        let mut bytes = vec![STX_V1, payload.len() as u8, 7, 255, 190, 0];
        bytes.extend_from_slice(&payload);
        let crc = frame_crc(&bytes[1..], 50); // HEARTBEAT crc_extra = 50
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
        let mut enc = Encoder::autopilot();
        let bytes = enc.frame(60_000, 0, &[1, 2, 3]);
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
    fn command_long_outside_the_dialect_yields_a_raw_command() {
        let mut payload = [0u8; 33];
        payload[0..4].copy_from_slice(&1.5f32.to_le_bytes());
        payload[24..28].copy_from_slice(&7.0f32.to_le_bytes());
        payload[28..30].copy_from_slice(&65000u16.to_le_bytes());
        payload[30] = 1; // target_system
        payload[31] = 1; // target_component
        payload[32] = 2; // confirmation
        let mut gcs = Encoder::new(255, 190);
        let bytes = gcs.frame(76, 152, &payload);
        let (out, stats) = decode(&bytes);
        assert_eq!(stats.invalid_enum, 1);
        let Err(FrameError::InvalidEnum {
            header,
            enum_type,
            value,
            command: Some(cmd),
            ..
        }) = &out[0]
        else {
            panic!("want InvalidEnum with a raw command, got {out:?}")
        };
        assert_eq!((*enum_type, *value), ("MavCmd", 65000));
        assert_eq!((header.system_id, header.component_id), (255, 190));
        assert_eq!(cmd.command, 65000);
        assert_eq!((cmd.target_system, cmd.target_component), (1, 1));
        assert_eq!(cmd.params[0], 1.5);
        assert_eq!(cmd.params[6], 7.0);
        assert_eq!(cmd.confirmation, 2);
        assert!(!cmd.is_int);

        // ...and the ACK for it round-trips through the hand-built encoder.
        let mut enc = Encoder::autopilot();
        let ack = enc.encode_command_ack_raw(
            cmd.command,
            MavResult::MAV_RESULT_UNSUPPORTED,
            header.system_id,
            header.component_id,
        );
        let (out, _) = decode(&ack);
        // 65000 is no MavCmd, so the crate cannot decode it; the raw bytes must still be right.
        assert!(
            matches!(out[0], Err(FrameError::InvalidEnum { .. })),
            "{out:?}"
        );
        assert_eq!(&ack[10..12], &65000u16.to_le_bytes());
        assert_eq!(ack[12], MavResult::MAV_RESULT_UNSUPPORTED as u8);
    }

    #[test]
    fn command_int_raw_fields() {
        let mut payload = [0u8; 35];
        payload[16..20].copy_from_slice(&(-123i32).to_le_bytes());
        payload[24..28].copy_from_slice(&2.5f32.to_le_bytes());
        payload[28..30].copy_from_slice(&31337u16.to_le_bytes());
        payload[30] = 1;
        let cmd = raw_command(75, &payload[..31]).expect("command int");
        assert!(cmd.is_int);
        assert_eq!(cmd.command, 31337);
        assert_eq!(cmd.params[4], -123.0);
        assert_eq!(cmd.params[6], 2.5);
        assert_eq!((cmd.target_system, cmd.target_component), (1, 0));
        assert_eq!(raw_command(0, &payload), None);
    }

    #[test]
    fn hand_built_ack_equals_the_crate_for_a_known_command() {
        let mut enc = Encoder::autopilot();
        let ours = enc.encode_command_ack_raw(400, MavResult::MAV_RESULT_ACCEPTED, 255, 190);
        let msg = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            result: MavResult::MAV_RESULT_ACCEPTED,
            progress: 0,
            result_param2: 0,
            target_system: 255,
            target_component: 190,
        });
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message(
            MavHeader {
                system_id: 1,
                component_id: 1,
                sequence: 0,
            },
            &msg,
        );
        assert_eq!(ours, raw.raw_bytes());
        assert_eq!(only_frame(&ours).msg, msg);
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

    fn mission_item_payload(seq: u16, command: u16, frame: u8) -> [u8; 38] {
        let mut p = [0u8; 38];
        p[0..4].copy_from_slice(&5.0f32.to_le_bytes()); // param1
        p[12..16].copy_from_slice(&f32::NAN.to_le_bytes()); // param4
        p[16..20].copy_from_slice(&123_456i32.to_le_bytes()); // x
        p[20..24].copy_from_slice(&(-7i32).to_le_bytes()); // y
        p[24..28].copy_from_slice(&2.5f32.to_le_bytes()); // z
        p[28..30].copy_from_slice(&seq.to_le_bytes());
        p[30..32].copy_from_slice(&command.to_le_bytes());
        p[32] = 1; // target_system
        p[33] = 0; // target_component (broadcast)
        p[34] = frame;
        p[36] = 1; // autocontinue
        p
    }

    #[test]
    fn undecodable_mission_item_is_still_read_raw() {
        use crate::link::convert::mission_from_raw_item;
        use crate::mission::{ItemRejection, MissionInput, MissionType};
        // An ArduPilot-only command (NAV_SCRIPT_TIME 42702) and a frame number past the enum.
        let mut gcs = Encoder::new(255, 190);
        let mut datagram = gcs.encode(&MavMessage::HEARTBEAT(Default::default()));
        datagram.extend(gcs.frame(73, 38, &mission_item_payload(3, 42702, 1)));
        datagram.extend(gcs.frame(73, 38, &mission_item_payload(4, 16, 40)));
        let (out, _) = decode(&datagram);
        assert!(out[0].is_ok());
        for r in &out[1..] {
            assert!(
                matches!(r, Err(FrameError::InvalidEnum { command: None, .. })),
                "{r:?}"
            );
        }
        let raw = raw_mission_items(&datagram);
        assert_eq!(raw.len(), 2);
        let (h, item) = raw[0];
        assert_eq!((h.system_id, h.component_id, h.sequence), (255, 190, 1));
        assert_eq!(
            (item.seq, item.command, item.frame, item.x, item.y),
            (3, 42702, 1, 123_456, -7)
        );
        assert_eq!((item.params[0], item.z, item.autocontinue), (5.0, 2.5, 1));
        assert!(item.params[3].is_nan());
        assert_eq!(
            raw_mission_item_seq(73, &mission_item_payload(9, 16, 1)),
            Some(9)
        );
        assert_eq!(raw_mission_item_seq(76, &[0; 33]), None);
        let input = mission_from_raw_item(&item, h.system_id, h.component_id, 7).unwrap();
        let MissionInput::Item {
            from,
            seq,
            mission_type,
            item,
        } = input
        else {
            panic!("{input:?}")
        };
        assert_eq!(
            (from.system, from.component, from.link, seq),
            (255, 190, 7, 3)
        );
        assert_eq!(mission_type, MissionType::Mission);
        assert_eq!(
            item,
            Err(ItemRejection::UnsupportedCommand { command: 42702 })
        );
        let input = mission_from_raw_item(&raw[1].1, 255, 190, 7).unwrap();
        assert!(matches!(
            input,
            MissionInput::Item {
                item: Err(ItemRejection::UnsupportedFrame { frame: 40 }),
                ..
            }
        ));
        // Corrupt bytes and truncation never panic and yield nothing.
        let mut bad = gcs.frame(73, 38, &mission_item_payload(3, 42702, 1));
        let n = bad.len();
        bad[n - 1] ^= 0xFF;
        assert!(raw_mission_items(&bad).is_empty());
        for cut in 0..n {
            let _ = raw_mission_items(&bad[..cut]);
        }
        // MAVLink 2 trailing-zero truncation: a short payload reads zeros.
        let short = raw_mission_item(73, &[0u8; 5]).unwrap();
        assert_eq!((short.seq, short.mission_type), (0, 0));
    }
}
