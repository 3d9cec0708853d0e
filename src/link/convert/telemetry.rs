//! Telemetry out: the core's [`GcsOut`] as the MAVLink messages a ground station reads
//! (HEARTBEAT, SYS_STATUS, estimate, target, STATUSTEXT, COMMAND_ACK, PARAM_VALUE, ...).

use mavlink::dialects::common::{
    ATTITUDE_DATA, AUTOPILOT_VERSION_DATA, AVAILABLE_MODES_DATA, CURRENT_MODE_DATA,
    GPS_GLOBAL_ORIGIN_DATA, HEARTBEAT_DATA, HOME_POSITION_DATA, LOCAL_POSITION_NED_DATA,
    MESSAGE_INTERVAL_DATA, MavAutopilot, MavFrame, MavMessage, MavModeFlag, MavModeProperty,
    MavParamType, MavProtocolCapability, MavResult, MavSeverity, MavStandardMode, MavState,
    MavSysStatusSensor, MavSysStatusSensorExtended, MavType, NAMED_VALUE_FLOAT_DATA,
    PARAM_VALUE_DATA, POSITION_TARGET_LOCAL_NED_DATA, PositionTargetTypemask, STATUSTEXT_DATA,
    SYS_STATUS_DATA, SYSTEM_TIME_DATA, TIMESYNC_DATA,
};
use nalgebra::{UnitQuaternion, Vector3};

use super::UNCONTROLLED_TARGET_FIELDS;
use super::mission::{mission_item_reached, mission_to_gcs};
use crate::link::codec::Outgoing;
use crate::link::{NAMED_VALUE_NAME_MAX_BYTES, PARAM_NAME_MAX_BYTES, STATUSTEXT_MAX_BYTES};
use crate::types::{
    CommandResult, EstimateTelemetry, GcsOut, GlobalOrigin, Mode, Severity, SystemStatus,
    TargetTelemetry, VehicleStatus,
};

/// MAVLink protocol version field of HEARTBEAT (always 3 for MAVLink 1.0/2.0).
const MAVLINK_VERSION_FIELD: u8 = 3;

/// HEARTBEAT: a submarine with a generic autopilot, ArduSub mode numbers.
pub fn heartbeat(status: &VehicleStatus) -> MavMessage {
    let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
    if status.armed {
        base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: status.mode.custom_mode(),
        mavtype: MavType::MAV_TYPE_SUBMARINE,
        autopilot: MavAutopilot::MAV_AUTOPILOT_GENERIC,
        base_mode,
        system_status: match status.system_status {
            SystemStatus::Standby => MavState::MAV_STATE_STANDBY,
            SystemStatus::Active => MavState::MAV_STATE_ACTIVE,
            SystemStatus::Critical => MavState::MAV_STATE_CRITICAL,
            SystemStatus::Emergency => MavState::MAV_STATE_EMERGENCY,
        },
        mavlink_version: MAVLINK_VERSION_FIELD,
    })
}

/// SYS_STATUS: link error counters; no sensor bits, battery unknown.
pub fn sys_status(status: &VehicleStatus) -> MavMessage {
    MavMessage::SYS_STATUS(SYS_STATUS_DATA {
        onboard_control_sensors_present: MavSysStatusSensor::empty(),
        onboard_control_sensors_enabled: MavSysStatusSensor::empty(),
        onboard_control_sensors_health: MavSysStatusSensor::empty(),
        load: 0,
        voltage_battery: u16::MAX, // mV; UINT16_MAX = unknown
        current_battery: -1,       // cA; -1 = unknown
        drop_rate_comm: status.drop_rate_comm_centipercent, // c% (1/100 of a percent)
        errors_comm: status.errors_comm,
        errors_count1: 0,
        errors_count2: 0,
        errors_count3: 0,
        errors_count4: 0,
        battery_remaining: -1, // %; -1 = unknown
        onboard_control_sensors_present_extended: MavSysStatusSensorExtended::empty(),
        onboard_control_sensors_enabled_extended: MavSysStatusSensorExtended::empty(),
        onboard_control_sensors_health_extended: MavSysStatusSensorExtended::empty(),
    })
}

/// LOCAL_POSITION_NED of the estimate (metres and m/s in NED).
pub fn local_position_ned(e: &EstimateTelemetry) -> MavMessage {
    MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
        time_boot_ms: e.time_boot_ms,
        x: e.position_ned_m.x as f32,
        y: e.position_ned_m.y as f32,
        z: e.position_ned_m.z as f32,
        vx: e.velocity_ned_mps.x as f32,
        vy: e.velocity_ned_mps.y as f32,
        vz: e.velocity_ned_mps.z as f32,
    })
}

/// ATTITUDE of the estimate (rad, body rates rad/s).
pub fn attitude(e: &EstimateTelemetry) -> MavMessage {
    MavMessage::ATTITUDE(ATTITUDE_DATA {
        time_boot_ms: e.time_boot_ms,
        roll: e.roll_rad as f32,
        pitch: e.pitch_rad as f32,
        yaw: e.yaw_rad as f32,
        rollspeed: e.rates_body_radps.x as f32,
        pitchspeed: e.rates_body_radps.y as f32,
        yawspeed: e.rates_body_radps.z as f32,
    })
}

/// POSITION_TARGET_LOCAL_NED echoing the active setpoint; unused axes flagged ignored.
pub fn position_target_local_ned(t: &TargetTelemetry) -> MavMessage {
    // Built up from the fields never controlled (the type's Default is X_IGNORE, not empty).
    let mut type_mask = UNCONTROLLED_TARGET_FIELDS;
    let ignores = [
        PositionTargetTypemask::POSITION_TARGET_TYPEMASK_X_IGNORE,
        PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Y_IGNORE,
        PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Z_IGNORE,
    ];
    let mut xyz = [0.0f32; 3];
    for i in 0..3 {
        match t.position_ned_m[i] {
            Some(v) => xyz[i] = v as f32,
            None => type_mask |= ignores[i],
        }
    }
    if t.yaw_rad.is_none() {
        type_mask |= PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_IGNORE;
    }
    MavMessage::POSITION_TARGET_LOCAL_NED(POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms: t.time_boot_ms,
        x: xyz[0],
        y: xyz[1],
        z: xyz[2],
        vx: 0.0,
        vy: 0.0,
        vz: 0.0,
        afx: 0.0,
        afy: 0.0,
        afz: 0.0,
        yaw: t.yaw_rad.unwrap_or(0.0) as f32,
        yaw_rate: 0.0,
        type_mask,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
    })
}

/// The longest prefix of `s` of at most `max` bytes that ends on a char boundary.
fn truncate_utf8(s: &str, max: usize) -> &str {
    if s.len() <= max {
        return s;
    }
    let mut end = max;
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    &s[..end]
}

/// STATUSTEXT; text cut to 50 bytes on a char boundary.
pub fn statustext(severity: Severity, text: &str) -> MavMessage {
    MavMessage::STATUSTEXT(STATUSTEXT_DATA {
        severity: match severity {
            Severity::Emergency => MavSeverity::MAV_SEVERITY_EMERGENCY,
            Severity::Alert => MavSeverity::MAV_SEVERITY_ALERT,
            Severity::Critical => MavSeverity::MAV_SEVERITY_CRITICAL,
            Severity::Error => MavSeverity::MAV_SEVERITY_ERROR,
            Severity::Warning => MavSeverity::MAV_SEVERITY_WARNING,
            Severity::Notice => MavSeverity::MAV_SEVERITY_NOTICE,
            Severity::Info => MavSeverity::MAV_SEVERITY_INFO,
            Severity::Debug => MavSeverity::MAV_SEVERITY_DEBUG,
        },
        text: truncate_utf8(text, STATUSTEXT_MAX_BYTES).into(),
        id: 0,
        chunk_seq: 0,
    })
}

pub fn mav_result(result: CommandResult) -> MavResult {
    match result {
        CommandResult::Accepted => MavResult::MAV_RESULT_ACCEPTED,
        CommandResult::TemporarilyRejected => MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
        CommandResult::Denied => MavResult::MAV_RESULT_DENIED,
        CommandResult::Unsupported => MavResult::MAV_RESULT_UNSUPPORTED,
        CommandResult::Failed => MavResult::MAV_RESULT_FAILED,
        CommandResult::InProgress => MavResult::MAV_RESULT_IN_PROGRESS,
    }
}

/// COMMAND_ACK for any command number (hand-built on encode, so ids outside the dialect work).
pub fn command_ack(
    command: u16,
    result: CommandResult,
    target_system: u8,
    target_component: u8,
) -> Outgoing {
    Outgoing::CommandAck {
        command,
        result: mav_result(result),
        target_system,
        target_component,
    }
}

/// PARAM_VALUE; every parameter is MAV_PARAM_TYPE_REAL32, names cut to 16 bytes.
pub fn param_value(name: &str, value: f32, index: u16, count: u16) -> MavMessage {
    MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
        param_value: value,
        param_count: count,
        param_index: index,
        param_id: truncate_utf8(name, PARAM_NAME_MAX_BYTES).into(),
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    })
}

/// AUTOPILOT_VERSION: MAVLink 2 (QGC falls back to v1 without it), COMMAND_INT, MISSION_INT,
/// SET_POSITION_TARGET_LOCAL_NED, PARAM_ENCODE_C_CAST (all parameters are REAL32).
pub fn autopilot_version() -> MavMessage {
    let v = |s: &str| s.parse::<u32>().unwrap_or(0);
    // flight_sw_version bytes (MSB..LSB): major, minor, patch, FIRMWARE_VERSION_TYPE (255 = official).
    let version = (v(env!("CARGO_PKG_VERSION_MAJOR")) << 24)
        | (v(env!("CARGO_PKG_VERSION_MINOR")) << 16)
        | (v(env!("CARGO_PKG_VERSION_PATCH")) << 8)
        | 255;
    MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
        capabilities: MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MISSION_INT
            | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST,
        flight_sw_version: version,
        ..Default::default()
    })
}

/// The MAVLink messages for one core output.
pub fn to_gcs(out: &GcsOut) -> Vec<Outgoing> {
    match out {
        GcsOut::Heartbeat(s) => vec![heartbeat(s).into()],
        GcsOut::SysStatus(s) => vec![sys_status(s).into()],
        GcsOut::Estimate(e) => vec![local_position_ned(e).into(), attitude(e).into()],
        GcsOut::Target(t) => vec![position_target_local_ned(t).into()],
        GcsOut::StatusText { severity, text } => vec![statustext(*severity, text).into()],
        GcsOut::CommandAck {
            command,
            result,
            target_system,
            target_component,
        } => vec![command_ack(
            *command,
            *result,
            *target_system,
            *target_component,
        )],
        GcsOut::ParamValue {
            name,
            value,
            index,
            count,
        } => vec![param_value(name, *value, *index, *count).into()],
        GcsOut::AutopilotVersion => vec![autopilot_version().into()],
        GcsOut::HomePosition {
            origin,
            position_ned_m,
            yaw_rad,
            time_usec,
        } => vec![home_position(origin.as_ref(), position_ned_m, *yaw_rad, *time_usec).into()],
        GcsOut::GlobalOrigin(o) => vec![
            MavMessage::GPS_GLOBAL_ORIGIN(GPS_GLOBAL_ORIGIN_DATA {
                latitude: deg_e7(o.lat_deg),
                longitude: deg_e7(o.lon_deg),
                altitude: (o.alt_m * 1e3).round() as i32, // mm
                time_usec: 0,
            })
            .into(),
        ],
        GcsOut::Timesync { tc1, ts1 } => vec![
            MavMessage::TIMESYNC(TIMESYNC_DATA {
                tc1: *tc1,
                ts1: *ts1,
                ..Default::default()
            })
            .into(),
        ],
        GcsOut::SystemTime {
            time_unix_usec,
            time_boot_ms,
        } => vec![
            MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA {
                time_unix_usec: *time_unix_usec,
                time_boot_ms: *time_boot_ms,
            })
            .into(),
        ],
        GcsOut::NamedFloat {
            name,
            value,
            time_boot_ms,
        } => vec![
            MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
                time_boot_ms: *time_boot_ms,
                value: *value,
                name: truncate_utf8(name, NAMED_VALUE_NAME_MAX_BYTES).into(),
            })
            .into(),
        ],
        GcsOut::AvailableMode { index, count, mode } => vec![
            MavMessage::AVAILABLE_MODES(AVAILABLE_MODES_DATA {
                custom_mode: mode.custom_mode(),
                properties: if *mode == Mode::Surface {
                    MavModeProperty::MAV_MODE_PROPERTY_AUTO_MODE
                } else {
                    MavModeProperty::empty()
                },
                number_modes: *count,
                mode_index: *index,
                standard_mode: standard_mode(*mode),
                mode_name: mode.name().into(),
            })
            .into(),
        ],
        GcsOut::CurrentMode(mode) => vec![
            MavMessage::CURRENT_MODE(CURRENT_MODE_DATA {
                custom_mode: mode.custom_mode(),
                intended_custom_mode: mode.custom_mode(),
                standard_mode: standard_mode(*mode),
            })
            .into(),
        ],
        GcsOut::Mission(m) => mission_to_gcs(m).map(Outgoing::from).into_iter().collect(),
        GcsOut::MissionReached { seq } => vec![mission_item_reached(*seq).into()],
        GcsOut::MessageInterval {
            message_id,
            interval_us,
        } => vec![
            MavMessage::MESSAGE_INTERVAL(MESSAGE_INTERVAL_DATA {
                interval_us: *interval_us,
                message_id: *message_id,
            })
            .into(),
        ],
    }
}

/// Degrees to MAVLink's degE7 integers.
fn deg_e7(deg: f64) -> i32 {
    (deg * 1e7)
        .round()
        .clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
}

/// The MAVLink standard mode closest to ours (standard modes microservice).
fn standard_mode(mode: Mode) -> MavStandardMode {
    match mode {
        Mode::PosHold | Mode::Guided => MavStandardMode::MAV_STANDARD_MODE_POSITION_HOLD,
        Mode::Auto => MavStandardMode::MAV_STANDARD_MODE_MISSION,
        Mode::Surface => MavStandardMode::MAV_STANDARD_MODE_SAFE_RECOVERY,
        Mode::Manual => MavStandardMode::MAV_STANDARD_MODE_NON_STANDARD,
    }
}

/// HOME_POSITION: local x, y, z in NED metres; latitude/longitude degE7 and altitude mm when
/// the global origin is known (flat-earth offset of the local position), else 0.
fn home_position(
    origin: Option<&GlobalOrigin>,
    p: &Vector3<f64>,
    yaw_rad: f64,
    time_usec: u64,
) -> MavMessage {
    let (lat, lon, alt) = match origin {
        Some(o) => {
            let (lat, lon, alt) = o.to_global([p.x, p.y, p.z], crate::mission::AltitudeRef::Amsl);
            (deg_e7(lat), deg_e7(lon), (alt * 1e3).round() as i32)
        }
        None => (0, 0, 0),
    };
    let q = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_rad);
    MavMessage::HOME_POSITION(HOME_POSITION_DATA {
        latitude: lat,
        longitude: lon,
        altitude: alt,
        x: p.x as f32,
        y: p.y as f32,
        z: p.z as f32,
        q: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
        time_usec,
        ..Default::default()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn heartbeat_and_sys_status_builders() {
        let mut status = VehicleStatus {
            armed: false,
            mode: Mode::Guided,
            system_status: SystemStatus::Standby,
            errors_comm: 3,
            drop_rate_comm_centipercent: 250,
        };
        let MavMessage::HEARTBEAT(hb) = heartbeat(&status) else {
            panic!()
        };
        assert_eq!(hb.custom_mode, 4);
        assert_eq!(hb.mavtype, MavType::MAV_TYPE_SUBMARINE);
        assert_eq!(hb.autopilot, MavAutopilot::MAV_AUTOPILOT_GENERIC);
        assert_eq!(hb.base_mode, MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED);
        assert_eq!(hb.system_status, MavState::MAV_STATE_STANDBY);
        status.armed = true;
        let MavMessage::HEARTBEAT(hb) = heartbeat(&status) else {
            panic!()
        };
        assert_eq!(hb.base_mode.bits(), 1 | 128);
        let MavMessage::SYS_STATUS(s) = sys_status(&status) else {
            panic!()
        };
        assert_eq!((s.errors_comm, s.drop_rate_comm), (3, 250));
    }

    #[test]
    fn telemetry_builders() {
        let e = EstimateTelemetry {
            time_boot_ms: 77,
            position_ned_m: Vector3::new(1.0, 2.0, 3.0),
            velocity_ned_mps: Vector3::new(0.1, 0.2, 0.3),
            roll_rad: 0.01,
            pitch_rad: 0.02,
            yaw_rad: 0.03,
            rates_body_radps: Vector3::new(0.4, 0.5, 0.6),
        };
        let MavMessage::LOCAL_POSITION_NED(p) = local_position_ned(&e) else {
            panic!()
        };
        assert_eq!((p.time_boot_ms, p.x, p.vz), (77, 1.0, 0.3));
        let MavMessage::ATTITUDE(a) = attitude(&e) else {
            panic!()
        };
        assert_eq!((a.yaw, a.yawspeed), (0.03, 0.6));

        let t = TargetTelemetry {
            time_boot_ms: 5,
            position_ned_m: [Some(1.0), Some(2.0), None],
            yaw_rad: Some(0.5),
        };
        let MavMessage::POSITION_TARGET_LOCAL_NED(pt) = position_target_local_ned(&t) else {
            panic!()
        };
        assert_eq!(pt.type_mask.bits(), 2556);
        assert_eq!(pt.coordinate_frame, MavFrame::MAV_FRAME_LOCAL_NED);
        assert_eq!((pt.x, pt.y, pt.yaw), (1.0, 2.0, 0.5));
    }

    #[test]
    fn statustext_is_cut_on_a_char_boundary() {
        let text = "é".repeat(30); // 60 bytes
        let MavMessage::STATUSTEXT(s) = statustext(Severity::Warning, &text) else {
            panic!()
        };
        assert_eq!(s.severity, MavSeverity::MAV_SEVERITY_WARNING);
        assert_eq!(s.text.to_str(), Ok("é".repeat(25).as_str()));
        let odd = format!("a{}", "é".repeat(30)); // the 50-byte cut falls inside a char
        let MavMessage::STATUSTEXT(s) = statustext(Severity::Info, &odd) else {
            panic!()
        };
        assert_eq!(s.text.to_str().map(str::len), Ok(49));
    }
}
