//! MAVLink framing: every frame in a datagram is decoded or reported, never silently dropped.
//!
//! The `mavlink` crate does the byte work: its frame buffers (`MAVLinkV1MessageRaw`,
//! `MAVLinkV2MessageRaw`) give the header fields, check the CRC, serialize frames and compute
//! signatures, and its generated dialect decodes payloads. What is ours:
//!
//! - [`decode`]: the walk over a datagram. The crate's reader skips bad CRCs, unknown ids and
//!   unknown enum values without a trace (rust-mavlink issues #209, #533); this one
//!   counts every fault in [`LinkStats`] (SYS_STATUS `errors_comm`) and never panics.
//! - [`raw`]: COMMAND_* and MISSION_ITEM_INT read from their payload bytes, for values the
//!   dialect cannot hold but the protocol still owes an answer.
//! - [`stream`]: the same frames found in a byte stream (TCP, a serial line), resynchronised
//!   after junk, with the framing faults counted in the same [`LinkStats`].
//! - [`encode`]: one identity and sequence counter per endpoint, the crate's serializer and our
//!   signer ([`super::signing`]).

pub mod decode;
pub mod encode;
pub mod raw;
pub mod stats;
pub mod stream;

pub use decode::{
    Decoder, Frame, FrameError, FrameHeader, FrameSlices, Signature, Version, decode_datagram,
};
pub use encode::{Encoder, Outgoing};
pub use raw::{
    MISSION_ITEM_INT_ID, RawCommand, RawMissionItem, raw_command, raw_mission_item,
    raw_mission_item_seq, raw_mission_items,
};
pub use stats::LinkStats;
pub use stream::StreamFramer;

/// MAVLink 1 start-of-frame marker.
pub const STX_V1: u8 = mavlink::MAV_STX;
/// MAVLink 2 start-of-frame marker.
pub const STX_V2: u8 = mavlink::MAV_STX_V2;
/// Incompatibility flag: the frame carries a 13-byte signature.
pub const IFLAG_SIGNED: u8 = mavlink::consts::v2::IFLAG_SIGNED;

/// Messages and helpers the tests of every codec file share.
#[cfg(test)]
pub(crate) mod test_support {
    use super::*;
    use mavlink::dialects::common::*;

    pub fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 16,
            mavtype: MavType::MAV_TYPE_GCS,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    pub fn odometry() -> MavMessage {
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

    pub fn samples() -> Vec<MavMessage> {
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

    pub fn decode(bytes: &[u8]) -> (Vec<Result<Frame, FrameError>>, LinkStats) {
        let mut stats = LinkStats::default();
        let out = decode_datagram(bytes, &mut stats, None);
        (out, stats)
    }

    pub fn only_frame(bytes: &[u8]) -> Frame {
        let (mut out, stats) = decode(bytes);
        assert_eq!(out.len(), 1, "want one outcome, got {out:?}");
        assert_eq!(stats.frames_ok, 1);
        out.remove(0).expect("valid frame")
    }

    /// A MAVLink 2 frame built by hand, for ids and payloads the dialect cannot encode.
    pub fn raw_v2_frame(
        (system_id, component_id, seq): (u8, u8, u8),
        message_id: u32,
        crc_extra: u8,
        payload: &[u8],
    ) -> Vec<u8> {
        let id = message_id.to_le_bytes();
        let mut bytes = vec![
            STX_V2,
            payload.len() as u8,
            0,
            0,
            seq,
            system_id,
            component_id,
            id[0],
            id[1],
            id[2],
        ];
        bytes.extend_from_slice(payload);
        let crc = mavlink::calculate_crc(&bytes[1..], crc_extra);
        bytes.extend_from_slice(&crc.to_le_bytes());
        bytes
    }
}
