//! MAVLink 2 frames out: the crate's `MAVLinkV2MessageRaw` serializes them (header, payload
//! with trailing-zero truncation, CRC) and [`Signing`] signs them; an [`Encoder`] holds one
//! identity and one sequence counter (one per endpoint).

use std::sync::Arc;

use mavlink::dialects::common::{COMMAND_ACK_DATA, MavMessage, MavResult};
use mavlink::error::ParserError;
use mavlink::utils::remove_trailing_zeroes;
use mavlink::{MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, Message, MessageData};

use super::IFLAG_SIGNED;
use super::raw::padded;
use crate::link::signing::Signing;
use crate::link::{OUR_COMPONENT_ID, OUR_SYSTEM_ID};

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
            Outgoing::CommandAck { .. } => COMMAND_ACK_DATA::ID,
        }
    }
}

impl From<MavMessage> for Outgoing {
    fn from(msg: MavMessage) -> Self {
        Outgoing::Message(msg)
    }
}

/// COMMAND_ACK with the command as a plain number, in COMMAND_ACK's wire layout, so the
/// crate's serializer can acknowledge a command its `MavCmd` cannot hold.
struct AnyCommandAck {
    command: u16,
    result: u8,
    target_system: u8,
    target_component: u8,
}

/// COMMAND_ACK's MAVLink 1 fields: command u16, result u8 (the rest are MAVLink 2 extensions).
const COMMAND_ACK_V1_LEN: usize = 3;

impl MessageData for AnyCommandAck {
    type Message = MavMessage;

    const ID: u32 = COMMAND_ACK_DATA::ID;
    const NAME: &'static str = COMMAND_ACK_DATA::NAME;
    const EXTRA_CRC: u8 = COMMAND_ACK_DATA::EXTRA_CRC;
    const ENCODED_LEN: usize = COMMAND_ACK_DATA::ENCODED_LEN;

    fn ser(&self, version: MavlinkVersion, payload: &mut [u8]) -> usize {
        // Wire order: command u16, result u8, then the extensions progress u8 and
        // result_param2 i32 (both 0), target_system, target_component.
        let c = self.command.to_le_bytes();
        let fields = [
            c[0],
            c[1],
            self.result,
            0,
            0,
            0,
            0,
            0,
            self.target_system,
            self.target_component,
        ];
        match version {
            MavlinkVersion::V1 => {
                payload[..COMMAND_ACK_V1_LEN].copy_from_slice(&fields[..COMMAND_ACK_V1_LEN]);
                COMMAND_ACK_V1_LEN
            }
            MavlinkVersion::V2 => {
                payload[..fields.len()].copy_from_slice(&fields);
                remove_trailing_zeroes(&payload[..fields.len()])
            }
        }
    }

    fn deser(_version: MavlinkVersion, payload: &[u8]) -> Result<Self, ParserError> {
        let p: [u8; COMMAND_ACK_DATA::ENCODED_LEN] = padded(payload);
        Ok(AnyCommandAck {
            command: u16::from_le_bytes([p[0], p[1]]),
            result: p[2],
            target_system: p[8],
            target_component: p[9],
        })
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

    /// The daemon's identity ([`OUR_SYSTEM_ID`], [`OUR_COMPONENT_ID`]).
    pub fn autopilot() -> Self {
        Self::new(OUR_SYSTEM_ID, OUR_COMPONENT_ID)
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
        let header = self.next_header();
        let mut raw = MAVLinkV2MessageRaw::new();
        if self.signing.is_some() {
            raw.serialize_message_for_signing(header, msg);
        } else {
            raw.serialize_message(header, msg);
        }
        self.sign_and(raw, f)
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

    /// COMMAND_ACK for any command number, also one outside the dialect.
    pub fn encode_command_ack_raw(
        &mut self,
        command: u16,
        result: MavResult,
        target_system: u8,
        target_component: u8,
    ) -> Vec<u8> {
        let ack = AnyCommandAck {
            command,
            result: result as u8,
            target_system,
            target_component,
        };
        let header = self.next_header();
        let mut raw = MAVLinkV2MessageRaw::new();
        if self.signing.is_some() {
            // The serializer keeps the flags already in the buffer and covers them by the CRC.
            *raw.incompatibility_flags_mut() = IFLAG_SIGNED;
        }
        raw.serialize_message_data(header, &ack);
        self.sign_and(raw, <[u8]>::to_vec)
    }

    /// The header of the next frame; advances the sequence.
    fn next_header(&mut self) -> MavHeader {
        let header = MavHeader {
            system_id: u32::from(self.system_id),
            component_id: self.component_id,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        header
    }

    /// Signs a serialized frame if this encoder signs, then hands its bytes to `f`.
    fn sign_and<R>(&self, mut raw: MAVLinkV2MessageRaw, f: impl FnOnce(&[u8]) -> R) -> R {
        if let Some((signing, link_id)) = &self.signing {
            signing.sign(&mut raw, *link_id);
        }
        f(raw.raw_bytes())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::codec::test_support::*;
    use mavlink::dialects::common::*;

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
}
