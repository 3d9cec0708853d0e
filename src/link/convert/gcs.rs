//! GCS messages in: what a ground station's frame asks of the core ([`GcsRequest`]), and the
//! command number it is owed a COMMAND_ACK for.

use mavlink::dialects::common::{
    COMMAND_INT_DATA, COMMAND_LONG_DATA, MavCmd, MavFrame, MavMessage, MavModeFlag,
    PositionTargetTypemask, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use mavlink::types::CharArray;

use super::{UNCONTROLLED_TARGET_FIELDS, addressed_to_us, system_is_us};
use crate::link::PARAM_NAME_MAX_BYTES;
use crate::link::codec::{Frame, RawCommand};
use crate::types::{GcsRequest, GlobalOrigin, Mode, ParamRef, Rejection, Setpoint};

/// MAV_CMD_COMPONENT_ARM_DISARM param2 magic that forces arming/disarming.
pub const ARM_FORCE_MAGIC: f32 = 21196.0;
/// MAV_CMD numbers decoded here.
const CMD_ARM_DISARM: u16 = MavCmd::MAV_CMD_COMPONENT_ARM_DISARM as u16;
const CMD_DO_SET_MODE: u16 = MavCmd::MAV_CMD_DO_SET_MODE as u16;

/// What a GCS frame asks of the core; `None` for messages not for us or not acted on.
#[allow(deprecated)] // SET_MODE is superseded by DO_SET_MODE, but pymavlink's set_mode() sends it
pub fn from_gcs(frame: &Frame) -> Option<GcsRequest> {
    match &frame.msg {
        MavMessage::HEARTBEAT(_) => Some(GcsRequest::Heartbeat {
            system: frame.system_id,
            component: frame.component_id,
            version: frame.version.number(),
        }),
        MavMessage::COMMAND_LONG(d) => {
            addressed_to_us(d.target_system, d.target_component).then(|| command_long(d))
        }
        MavMessage::COMMAND_INT(d) => {
            addressed_to_us(d.target_system, d.target_component).then(|| command_int(d))
        }
        MavMessage::SET_MODE(d) => system_is_us(d.target_system).then(|| {
            set_mode(
                u32::from(d.base_mode.bits()),
                d.base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                d.custom_mode,
            )
        }),
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(d) => {
            addressed_to_us(d.target_system, d.target_component).then(|| setpoint(d))
        }
        MavMessage::PARAM_SET(d) => {
            // A non-finite value is passed on: the core answers every PARAM_SET with the value
            // in force (the old one when refused) and says why.
            addressed_to_us(d.target_system, d.target_component).then(|| GcsRequest::ParamSet {
                name: param_name(&d.param_id),
                value: d.param_value,
            })
        }
        MavMessage::PARAM_REQUEST_READ(d) => addressed_to_us(d.target_system, d.target_component)
            .then(|| {
                // param_index -1 means "use param_id".
                GcsRequest::ParamRequestRead(match u16::try_from(d.param_index) {
                    Ok(i) => ParamRef::Index(i),
                    Err(_) => ParamRef::Name(param_name(&d.param_id)),
                })
            }),
        MavMessage::PARAM_REQUEST_LIST(d) => addressed_to_us(d.target_system, d.target_component)
            .then_some(GcsRequest::ParamRequestList),
        MavMessage::TIMESYNC(d) => {
            // Only requests (tc1 == 0) are answered; our own replies coming back are not.
            (d.tc1 == 0 && system_is_us(d.target_system)).then_some(GcsRequest::Timesync {
                tc1: d.tc1,
                ts1: d.ts1,
            })
        }
        MavMessage::SET_GPS_GLOBAL_ORIGIN(d) => system_is_us(d.target_system).then(|| {
            // latitude/longitude in degE7, altitude in mm (MSL).
            let o = GlobalOrigin {
                lat_deg: f64::from(d.latitude) * 1e-7,
                lon_deg: f64::from(d.longitude) * 1e-7,
                alt_m: f64::from(d.altitude) * 1e-3,
            };
            if o.lat_deg.abs() <= 90.0 && o.lon_deg.abs() <= 180.0 {
                GcsRequest::SetGlobalOrigin(o)
            } else {
                GcsRequest::Rejected(Rejection::NonFinite {
                    field: "latitude/longitude out of range",
                })
            }
        }),
        MavMessage::REQUEST_DATA_STREAM(d) => addressed_to_us(d.target_system, d.target_component)
            .then_some(GcsRequest::RequestDataStream {
                stream_id: d.req_stream_id as u8,
                rate_hz: d.req_message_rate,
                start: d.start_stop != 0,
            }),
        MavMessage::MANUAL_CONTROL(d) => {
            system_is_us(d.target).then_some(GcsRequest::ManualControl {
                // Axes are normalized to [-1000, 1000]; z is throttle (heave on a submarine).
                x: d.x,
                y: d.y,
                z: d.z,
                r: d.r,
                buttons: d.buttons,
            })
        }
        _ => None,
    }
}

/// A command the dialect could not decode (command number outside `common`), for the core to
/// ACK; `None` if it is addressed to someone else.
pub fn from_raw_command(raw: &RawCommand) -> Option<GcsRequest> {
    addressed_to_us(raw.target_system, raw.target_component)
        .then(|| command_request(raw.command, raw.params, raw.confirmation))
}

/// The command number a frame owes a COMMAND_ACK for (COMMAND_LONG / COMMAND_INT to us).
pub fn command_id(frame: &Frame) -> Option<u16> {
    match &frame.msg {
        MavMessage::COMMAND_LONG(d) if addressed_to_us(d.target_system, d.target_component) => {
            Some(d.command as u16)
        }
        MavMessage::COMMAND_INT(d) if addressed_to_us(d.target_system, d.target_component) => {
            Some(d.command as u16)
        }
        _ => None,
    }
}

fn command_long(d: &COMMAND_LONG_DATA) -> GcsRequest {
    let params = [
        d.param1, d.param2, d.param3, d.param4, d.param5, d.param6, d.param7,
    ];
    command_request(d.command as u16, params, d.confirmation)
}

fn command_int(d: &COMMAND_INT_DATA) -> GcsRequest {
    // x, y are integers (degE7 for global frames, 1e4 m for local ones); passed through as
    // raw numbers in param5/6 for the commands handled here, none of which uses them.
    let params = [
        d.param1, d.param2, d.param3, d.param4, d.x as f32, d.y as f32, d.z,
    ];
    command_request(d.command as u16, params, 0)
}

fn command_request(id: u16, params: [f32; 7], confirmation: u8) -> GcsRequest {
    match id {
        CMD_ARM_DISARM => {
            let force = params[1] == ARM_FORCE_MAGIC;
            if params[0] == 1.0 {
                GcsRequest::Arm { force }
            } else if params[0] == 0.0 {
                GcsRequest::Disarm { force }
            } else {
                GcsRequest::Rejected(Rejection::InvalidArmParam { param1: params[0] })
            }
        }
        CMD_DO_SET_MODE => {
            // param1 = base mode flags (as a float), param2 = custom mode.
            let base = float_to_u32(params[0]);
            let custom_flag = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits();
            let has_flag = base.is_some_and(|b| b & u32::from(custom_flag) != 0);
            match float_to_u32(params[1]) {
                Some(custom) => set_mode(base.unwrap_or(0), has_flag, custom),
                None => GcsRequest::Rejected(Rejection::NonFinite { field: "param2" }),
            }
        }
        _ => GcsRequest::Command {
            id,
            params,
            confirmation,
        },
    }
}

fn set_mode(base_mode: u32, custom_flag: bool, custom_mode: u32) -> GcsRequest {
    if !custom_flag {
        return GcsRequest::Rejected(Rejection::CustomModeFlagMissing { base_mode });
    }
    match Mode::from_custom_mode(custom_mode) {
        Some(mode) => GcsRequest::SetMode(mode),
        None => GcsRequest::SetModeUnknown { custom_mode },
    }
}

/// A float that holds a non-negative integer (as MAVLink encodes enums in command params).
fn float_to_u32(v: f32) -> Option<u32> {
    (v.is_finite() && v >= 0.0 && v <= u32::MAX as f32 && v.fract() == 0.0).then_some(v as u32)
}

fn setpoint(d: &SET_POSITION_TARGET_LOCAL_NED_DATA) -> GcsRequest {
    if d.coordinate_frame != MavFrame::MAV_FRAME_LOCAL_NED {
        return GcsRequest::Rejected(Rejection::UnsupportedFrame {
            frame: d.coordinate_frame as u32,
        });
    }
    let m = d.type_mask;
    // Only position and yaw are controlled: every velocity, acceleration, force and yaw-rate
    // field must be marked ignored (2552 = position + yaw, 2556 = the same with z ignored).
    let force = m.contains(PositionTargetTypemask::POSITION_TARGET_TYPEMASK_FORCE_SET);
    if !m.contains(UNCONTROLLED_TARGET_FIELDS) || force {
        return GcsRequest::Rejected(Rejection::UnsupportedTypeMask {
            type_mask: m.bits(),
        });
    }
    let axis = |ignore: PositionTargetTypemask, v: f32| (!m.contains(ignore)).then_some(v);
    let position = [
        axis(
            PositionTargetTypemask::POSITION_TARGET_TYPEMASK_X_IGNORE,
            d.x,
        ),
        axis(
            PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Y_IGNORE,
            d.y,
        ),
        axis(
            PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Z_IGNORE,
            d.z,
        ),
    ];
    let yaw = axis(
        PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_IGNORE,
        d.yaw,
    );
    if position.iter().all(Option::is_none) && yaw.is_none() {
        return GcsRequest::Rejected(Rejection::UnsupportedTypeMask {
            type_mask: m.bits(),
        });
    }
    let used = [
        ("x", position[0]),
        ("y", position[1]),
        ("z", position[2]),
        ("yaw", yaw),
    ];
    if let Some((field, _)) = used.iter().find(|(_, v)| v.is_some_and(|v| !v.is_finite())) {
        return GcsRequest::Rejected(Rejection::NonFinite { field });
    }
    GcsRequest::SetPositionTarget(Setpoint {
        // MAV_FRAME_LOCAL_NED: x north, y east, z down, metres; yaw rad from north.
        position_ned_m: position.map(|v| v.map(f64::from)),
        yaw_rad: yaw.map(f64::from),
    })
}

fn param_name(id: &CharArray<PARAM_NAME_MAX_BYTES>) -> String {
    // Up to the first NUL (a 16-byte name has none); bad UTF-8 is replaced, not dropped.
    let bytes: &[u8; PARAM_NAME_MAX_BYTES] = id;
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

/// The command number a request owes exactly one COMMAND_ACK for: the COMMAND_LONG /
/// COMMAND_INT number, and MAV_CMD_DO_SET_MODE for a SET_MODE message (as ArduPilot answers
/// it); `None` for messages that are not acknowledged.
#[allow(deprecated)] // SET_MODE is superseded, but pymavlink's set_mode() still sends it
pub fn ack_for(frame: &Frame, req: &GcsRequest) -> Option<u16> {
    command_id(frame).or(match (&frame.msg, req) {
        (MavMessage::SET_MODE(_), _) => Some(MavCmd::MAV_CMD_DO_SET_MODE as u16),
        _ => None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::codec::Outgoing;
    use crate::link::convert::test_frame as frame;
    use crate::link::convert::{command_ack, param_value};
    use crate::types::CommandResult;
    use mavlink::dialects::common::*;

    fn target(type_mask: u16, frame_id: MavFrame) -> Frame {
        frame(MavMessage::SET_POSITION_TARGET_LOCAL_NED(
            SET_POSITION_TARGET_LOCAL_NED_DATA {
                x: 10.0,
                y: -4.0,
                z: 2.5,
                yaw: 1.25,
                type_mask: PositionTargetTypemask::from_bits_retain(type_mask),
                target_system: 1,
                target_component: 1,
                coordinate_frame: frame_id,
                ..Default::default()
            },
        ))
    }

    #[test]
    fn type_mask_2552_uses_z_and_2556_ignores_it() {
        let want = |z| {
            Some(GcsRequest::SetPositionTarget(Setpoint {
                position_ned_m: [Some(10.0), Some(-4.0), z],
                yaw_rad: Some(1.25),
            }))
        };
        assert_eq!(
            from_gcs(&target(2552, MavFrame::MAV_FRAME_LOCAL_NED)),
            want(Some(2.5))
        );
        assert_eq!(
            from_gcs(&target(2556, MavFrame::MAV_FRAME_LOCAL_NED)),
            want(None)
        );
        // Yaw ignored too (2552 | 1024).
        let Some(GcsRequest::SetPositionTarget(sp)) =
            from_gcs(&target(3576, MavFrame::MAV_FRAME_LOCAL_NED))
        else {
            panic!("want a setpoint")
        };
        assert_eq!(sp.yaw_rad, None);
    }

    #[test]
    fn unsupported_setpoints_are_rejected_with_a_reason() {
        assert_eq!(
            from_gcs(&target(2552, MavFrame::MAV_FRAME_LOCAL_OFFSET_NED)),
            Some(GcsRequest::Rejected(Rejection::UnsupportedFrame {
                frame: 7
            }))
        );
        // Velocity requested (VX bit clear), or the type's default mask (X_IGNORE only).
        for mask in [2552 & !8, 1] {
            assert_eq!(
                from_gcs(&target(mask, MavFrame::MAV_FRAME_LOCAL_NED)),
                Some(GcsRequest::Rejected(Rejection::UnsupportedTypeMask {
                    type_mask: mask
                }))
            );
        }
        let mut f = target(2552, MavFrame::MAV_FRAME_LOCAL_NED);
        if let MavMessage::SET_POSITION_TARGET_LOCAL_NED(d) = &mut f.msg {
            d.y = f32::NAN;
        }
        assert_eq!(
            from_gcs(&f),
            Some(GcsRequest::Rejected(Rejection::NonFinite { field: "y" }))
        );
    }

    fn command(cmd: MavCmd, p1: f32, p2: f32, sys: u8, comp: u8) -> Frame {
        frame(MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: p1,
            param2: p2,
            command: cmd,
            target_system: sys,
            target_component: comp,
            ..Default::default()
        }))
    }

    #[test]
    fn arm_disarm_and_force() {
        let arm = MavCmd::MAV_CMD_COMPONENT_ARM_DISARM;
        assert_eq!(
            from_gcs(&command(arm, 1.0, 0.0, 1, 1)),
            Some(GcsRequest::Arm { force: false })
        );
        assert_eq!(
            from_gcs(&command(arm, 0.0, 21196.0, 1, 0)),
            Some(GcsRequest::Disarm { force: true })
        );
        assert_eq!(
            from_gcs(&command(arm, 0.5, 0.0, 1, 1)),
            Some(GcsRequest::Rejected(Rejection::InvalidArmParam {
                param1: 0.5
            }))
        );
        assert_eq!(command_id(&command(arm, 1.0, 0.0, 1, 1)), Some(400));
    }

    #[test]
    fn messages_for_other_systems_or_components_are_ignored() {
        let arm = MavCmd::MAV_CMD_COMPONENT_ARM_DISARM;
        assert_eq!(from_gcs(&command(arm, 1.0, 0.0, 2, 1)), None);
        assert_eq!(from_gcs(&command(arm, 1.0, 0.0, 1, 5)), None);
        assert_eq!(command_id(&command(arm, 1.0, 0.0, 2, 1)), None);
        let mut f = target(2552, MavFrame::MAV_FRAME_LOCAL_NED);
        if let MavMessage::SET_POSITION_TARGET_LOCAL_NED(d) = &mut f.msg {
            d.target_system = 3;
        }
        assert_eq!(from_gcs(&f), None);
        let list = |s, c| {
            from_gcs(&frame(MavMessage::PARAM_REQUEST_LIST(
                PARAM_REQUEST_LIST_DATA {
                    target_system: s,
                    target_component: c,
                },
            )))
        };
        assert_eq!(list(1, 0), Some(GcsRequest::ParamRequestList));
        assert_eq!(list(9, 0), None);
    }

    #[test]
    fn set_mode_by_command_and_by_message() {
        let cmd = MavCmd::MAV_CMD_DO_SET_MODE;
        assert_eq!(
            from_gcs(&command(cmd, 1.0, 16.0, 1, 1)),
            Some(GcsRequest::SetMode(Mode::PosHold))
        );
        assert_eq!(
            from_gcs(&command(cmd, 1.0, 7.0, 1, 1)),
            Some(GcsRequest::SetModeUnknown { custom_mode: 7 })
        );
        assert_eq!(
            from_gcs(&command(cmd, 0.0, 16.0, 1, 1)),
            Some(GcsRequest::Rejected(Rejection::CustomModeFlagMissing {
                base_mode: 0
            }))
        );
        #[allow(deprecated)]
        let set_mode = frame(MavMessage::SET_MODE(SET_MODE_DATA {
            custom_mode: 4,
            target_system: 1,
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        }));
        assert_eq!(from_gcs(&set_mode), Some(GcsRequest::SetMode(Mode::Guided)));
        for m in Mode::ALL {
            assert_eq!(Mode::from_custom_mode(m.custom_mode()), Some(m));
        }
        assert_eq!(Mode::Surface.name(), "SURFACE");
    }

    #[test]
    fn command_int_and_unknown_commands_reach_the_core() {
        let f = frame(MavMessage::COMMAND_INT(COMMAND_INT_DATA {
            param1: 1.0,
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        }));
        assert_eq!(from_gcs(&f), Some(GcsRequest::Arm { force: false }));
        let other = command(MavCmd::MAV_CMD_DO_MOTOR_TEST, 1.0, 2.0, 1, 1);
        assert!(matches!(
            from_gcs(&other),
            Some(GcsRequest::Command { id: 209, .. })
        ));
        let raw = RawCommand {
            is_int: false,
            command: 65000,
            target_system: 1,
            target_component: 1,
            params: [0.0; 7],
            confirmation: 0,
        };
        assert_eq!(
            from_raw_command(&raw),
            Some(GcsRequest::Command {
                id: 65000,
                params: [0.0; 7],
                confirmation: 0
            })
        );
        assert_eq!(
            from_raw_command(&RawCommand {
                target_system: 2,
                ..raw
            }),
            None
        );
        assert_eq!(
            command_ack(65000, CommandResult::Unsupported, 255, 190),
            Outgoing::CommandAck {
                command: 65000,
                result: MavResult::MAV_RESULT_UNSUPPORTED,
                target_system: 255,
                target_component: 190
            }
        );
    }

    #[test]
    fn params_and_manual_control() {
        let set = frame(MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: 2.0,
            target_system: 1,
            target_component: 1,
            param_id: "CTRL_MODE".into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }));
        assert_eq!(
            from_gcs(&set),
            Some(GcsRequest::ParamSet {
                name: "CTRL_MODE".into(),
                value: 2.0
            })
        );
        let read = |index, name: &str| {
            from_gcs(&frame(MavMessage::PARAM_REQUEST_READ(
                PARAM_REQUEST_READ_DATA {
                    param_index: index,
                    target_system: 1,
                    target_component: 1,
                    param_id: name.into(),
                },
            )))
        };
        assert_eq!(
            read(-1, "SIXTEEN_BYTES_XX"),
            Some(GcsRequest::ParamRequestRead(ParamRef::Name(
                "SIXTEEN_BYTES_XX".into()
            )))
        );
        assert_eq!(
            read(3, ""),
            Some(GcsRequest::ParamRequestRead(ParamRef::Index(3)))
        );
        let MavMessage::PARAM_VALUE(v) = param_value("CTRL_MODE", 2.0, 0, 12) else {
            panic!()
        };
        assert_eq!(v.param_type, MavParamType::MAV_PARAM_TYPE_REAL32);
        assert_eq!(v.param_id.to_str(), Ok("CTRL_MODE"));

        let mc = frame(MavMessage::MANUAL_CONTROL(MANUAL_CONTROL_DATA {
            x: 10,
            y: -20,
            z: 500,
            r: 7,
            buttons: 1,
            target: 1,
            ..Default::default()
        }));
        assert_eq!(
            from_gcs(&mc),
            Some(GcsRequest::ManualControl {
                x: 10,
                y: -20,
                z: 500,
                r: 7,
                buttons: 1
            })
        );
    }
}
