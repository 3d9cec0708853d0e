//! MAVLink framing: every frame in a datagram is decoded or reported, never silently dropped.
//!
//! This is "Recipe B" of `design/rust-mavlink-notes.md` §5: the crate's reader skips bad CRCs,
//! unknown ids and unknown enum values without a trace, so the framing, CRC and signature checks
//! are done here and only the payload decoding is left to the generated dialect.

use std::sync::Arc;

use mavlink::dialects::common::{MavMessage, MavResult};
use mavlink::{MAVLinkV2MessageRaw, MavlinkVersion, Message, SigningData, calculate_crc};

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
    #[error("bad or replayed signature on message id {}", header.message_id)]
    BadSignature { header: FrameHeader },
    #[error("message id {}: {enum_type} has no value {value}", header.message_id)]
    InvalidEnum {
        header: FrameHeader,
        enum_type: &'static str,
        value: u64,
        /// Set for COMMAND_LONG / COMMAND_INT, which still need an ACK.
        command: Option<RawCommand>,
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
    pub bad_signature: u64,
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
                FrameError::BadSignature { .. } => self.bad_signature += 1,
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
            invalid_enum: self.invalid_enum.saturating_sub(earlier.invalid_enum),
            malformed: self.malformed.saturating_sub(earlier.malformed),
        }
    }
}

/// Decodes datagrams and keeps the link's counters.
#[derive(Default)]
pub struct Decoder {
    signing: Option<Arc<SigningData>>,
    stats: LinkStats,
}

impl Decoder {
    /// A decoder that accepts signed frames without checking them.
    pub fn new() -> Self {
        Self::default()
    }

    /// A decoder that verifies every signed frame with `signing` (key and replay window).
    pub fn with_signing(signing: Arc<SigningData>) -> Self {
        Self {
            signing: Some(signing),
            stats: LinkStats::default(),
        }
    }

    /// Every frame and every fault in one datagram, in order; counters updated.
    pub fn decode(&mut self, datagram: &[u8]) -> Vec<Result<Frame, FrameError>> {
        decode_datagram(datagram, &mut self.stats, self.signing.as_deref())
    }

    pub fn stats(&self) -> &LinkStats {
        &self.stats
    }
}

/// Walks every frame in one datagram (MAVLink 1 and 2). Never panics; each fault is returned
/// and counted in `stats`. With `verify`, signed frames are checked; without, accepted unchecked.
pub fn decode_datagram(
    datagram: &[u8],
    stats: &mut LinkStats,
    verify: Option<&SigningData>,
) -> Vec<Result<Frame, FrameError>> {
    stats.bytes += datagram.len() as u64;
    let mut out = Vec::new();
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
        out.push(outcome);
        // Every branch consumes at least one byte, so the loop terminates.
        pos += used.max(1);
    }
    out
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

fn decode_v2(buf: &[u8], verify: Option<&SigningData>) -> (Result<Frame, FrameError>, usize) {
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
                // TODO(signing hardening): the crate's check also advances the replay window;
                // a per-message unsigned whitelist is the caller's policy on `Signature`.
                let mut bytes = [0u8; MAX_FRAME_LEN];
                bytes[..total].copy_from_slice(&buf[..total]);
                let raw = MAVLinkV2MessageRaw::from_bytes_unparsed(bytes);
                // Only a frame with a valid CRC may touch the replay window.
                if !header_known_and_crc_ok(&header, &buf[1..crc_at], &buf[crc_at..crc_at + 2]) {
                    Signature::Unchecked { link_id }
                } else if signing.verify_signature(&raw) {
                    Signature::Verified { link_id }
                } else {
                    return (Err(FrameError::BadSignature { header }), total);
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
        && crc_bytes
            == calculate_crc(crc_input, MavMessage::extra_crc(header.message_id)).to_le_bytes()
}

fn check_and_parse(
    header: FrameHeader,
    crc_input: &[u8],
    crc_bytes: [u8; 2],
    payload: &[u8],
    signature: Signature,
) -> Result<Frame, FrameError> {
    let id = header.message_id;
    if MavMessage::default_message_from_id(id).is_none() {
        return Err(FrameError::UnknownMessageId { header });
    }
    if calculate_crc(crc_input, MavMessage::extra_crc(id)) != u16::from_le_bytes(crc_bytes) {
        return Err(FrameError::BadCrc { header });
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
        Err(mavlink::error::ParserError::InvalidEnum { enum_type, value }) => {
            Err(FrameError::InvalidEnum {
                header,
                enum_type,
                value,
                command: raw_command(id, payload),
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
    signing: Option<Arc<SigningData>>,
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

    /// Signs every frame this encoder produces.
    pub fn with_signing(mut self, signing: Arc<SigningData>) -> Self {
        self.signing = Some(signing);
        self
    }

    pub fn encode(&mut self, msg: &MavMessage) -> Vec<u8> {
        let mut payload = [0u8; MAX_PAYLOAD_LEN];
        // `ser` applies the MAVLink 2 trailing-zero truncation (at least one byte stays).
        let n = msg.ser(MavlinkVersion::V2, &mut payload);
        let id = msg.message_id();
        self.frame(id, MavMessage::extra_crc(id), &payload[..n])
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
        let crc = calculate_crc(&buf[1..crc_at], crc_extra);
        buf[crc_at..crc_at + CRC_LEN].copy_from_slice(&crc.to_le_bytes());
        self.seq = self.seq.wrapping_add(1);
        match &self.signing {
            None => buf[..crc_at + CRC_LEN].to_vec(),
            Some(signing) => {
                let mut raw = MAVLinkV2MessageRaw::from_bytes_unparsed(buf);
                signing.sign_message(&mut raw);
                raw.raw_bytes().to_vec()
            }
        }
    }
}
