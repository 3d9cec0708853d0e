//! COMMAND_LONG / COMMAND_INT and MISSION_ITEM_INT read straight from their payload bytes.
//! Ours because a value outside the dialect (an ArduPilot MAV_CMD, a newer MAV_FRAME) makes
//! the crate refuse the whole message, yet the protocol still owes the sender an answer:
//! COMMAND_ACK(UNSUPPORTED), MISSION_ACK(UNSUPPORTED / UNSUPPORTED_FRAME) for that `seq`.

use mavlink::MessageData;
use mavlink::dialects::common::{COMMAND_INT_DATA, COMMAND_LONG_DATA, MISSION_ITEM_INT_DATA};

use super::decode::{FrameHeader, raw_frames};

/// MISSION_ITEM_INT message id.
pub const MISSION_ITEM_INT_ID: u32 = MISSION_ITEM_INT_DATA::ID;
/// Wire length of COMMAND_INT, the longer of the two command messages.
const COMMAND_LEN: usize = COMMAND_INT_DATA::ENCODED_LEN;
/// Wire length of MISSION_ITEM_INT with its `mission_type` extension.
const MISSION_ITEM_INT_LEN: usize = MISSION_ITEM_INT_DATA::ENCODED_LEN;

/// `payload` zero-padded (or cut) to `N` bytes: undoes MAVLink 2 trailing-zero truncation.
pub(super) fn padded<const N: usize>(payload: &[u8]) -> [u8; N] {
    let mut p = [0u8; N];
    let n = payload.len().min(N);
    p[..n].copy_from_slice(&payload[..n]);
    p
}

fn f32_at(p: &[u8], i: usize) -> f32 {
    f32::from_le_bytes([p[i], p[i + 1], p[i + 2], p[i + 3]])
}

fn i32_at(p: &[u8], i: usize) -> i32 {
    i32::from_le_bytes([p[i], p[i + 1], p[i + 2], p[i + 3]])
}

fn u16_at(p: &[u8], i: usize) -> u16 {
    u16::from_le_bytes([p[i], p[i + 1]])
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

/// Reads COMMAND_LONG / COMMAND_INT fields from the wire layout (fields sorted by size; the
/// MAVLink 2 trailing-zero truncation is undone by zero-padding).
pub fn raw_command(message_id: u32, payload: &[u8]) -> Option<RawCommand> {
    let is_int = match message_id {
        COMMAND_INT_DATA::ID => true,
        COMMAND_LONG_DATA::ID => false,
        _ => return None,
    };
    let p: [u8; COMMAND_LEN] = padded(payload);
    // COMMAND_INT carries param5/6 as the integers x, y (and param7 as z).
    let (p5, p6) = if is_int {
        (i32_at(&p, 16) as f32, i32_at(&p, 20) as f32)
    } else {
        (f32_at(&p, 16), f32_at(&p, 20))
    };
    let params = [
        f32_at(&p, 0),
        f32_at(&p, 4),
        f32_at(&p, 8),
        f32_at(&p, 12),
        p5,
        p6,
        f32_at(&p, 24),
    ];
    Some(RawCommand {
        is_int,
        command: u16_at(&p, 28),
        target_system: p[30],
        target_component: p[31],
        params,
        confirmation: if is_int { 0 } else { p[32] },
    })
}

/// A MISSION_ITEM_INT read straight from its payload bytes, for items the dialect cannot
/// decode (a MAV_CMD, MAV_FRAME or MAV_MISSION_TYPE value outside `common` makes the whole
/// frame an [`super::FrameError::InvalidEnum`]); the mission protocol still owes the uploader a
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
    let p: [u8; MISSION_ITEM_INT_LEN] = padded(payload);
    Some(RawMissionItem {
        params: [f32_at(&p, 0), f32_at(&p, 4), f32_at(&p, 8), f32_at(&p, 12)],
        x: i32_at(&p, 16),
        y: i32_at(&p, 20),
        z: f32_at(&p, 24),
        seq: u16_at(&p, 28),
        command: u16_at(&p, 30),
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
/// raw bytes. [`super::decode_datagram`] reports an undecodable item only as `InvalidEnum` (without
/// the payload); the daemon calls this on the same datagram and matches the header
/// (system, component, sequence). Signatures are not checked here: act only on frames the
/// decoder already accepted (an `InvalidEnum` is reported only after the signature check).
pub fn raw_mission_items(datagram: &[u8]) -> Vec<(FrameHeader, RawMissionItem)> {
    // The decoder's own walk, so both see the same frames.
    raw_frames(datagram)
        .filter_map(Result::ok)
        .filter_map(|frame| {
            let header = frame.header();
            if header.message_id != MISSION_ITEM_INT_ID || !frame.has_valid_crc() {
                return None;
            }
            raw_mission_item(header.message_id, frame.payload()).map(|item| (header, item))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::codec::test_support::*;
    use crate::link::codec::{Encoder, FrameError};
    use mavlink::dialects::common::*;

    #[test]
    fn command_long_outside_the_dialect_yields_a_raw_command() {
        let mut payload = [0u8; 33];
        payload[0..4].copy_from_slice(&1.5f32.to_le_bytes());
        payload[24..28].copy_from_slice(&7.0f32.to_le_bytes());
        payload[28..30].copy_from_slice(&65000u16.to_le_bytes());
        payload[30] = 1; // target_system
        payload[31] = 1; // target_component
        payload[32] = 2; // confirmation
        let bytes = raw_v2_frame((255, 190, 0), 76, 152, &payload);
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
        datagram.extend(raw_v2_frame(
            (255, 190, 1),
            73,
            38,
            &mission_item_payload(3, 42702, 1),
        ));
        datagram.extend(raw_v2_frame(
            (255, 190, 2),
            73,
            38,
            &mission_item_payload(4, 16, 40),
        ));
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
        let mut bad = raw_v2_frame((255, 190, 3), 73, 38, &mission_item_payload(3, 42702, 1));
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
