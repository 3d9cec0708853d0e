//! The only place MAVLink types meet the domain types of [`crate::types`].
//!
//! MAVLink floats are f32 and the domain uses f64; every other unit or frame change is commented
//! at the field that makes it.

use mavlink::dialects::common::{
    ATTITUDE_DATA, AUTOPILOT_VERSION_DATA, AVAILABLE_MODES_DATA, COMMAND_INT_DATA,
    COMMAND_LONG_DATA, CURRENT_MODE_DATA, GPS_GLOBAL_ORIGIN_DATA, HEARTBEAT_DATA,
    HOME_POSITION_DATA, LOCAL_POSITION_NED_DATA, MESSAGE_INTERVAL_DATA, MavAutopilot, MavCmd,
    MavFrame, MavMessage, MavModeFlag, MavModeProperty, MavParamType, MavProtocolCapability,
    MavResult, MavSeverity, MavStandardMode, MavState, MavSysStatusSensor,
    MavSysStatusSensorExtended, MavType, NAMED_VALUE_FLOAT_DATA, ODOMETRY_DATA, PARAM_VALUE_DATA,
    POSITION_TARGET_LOCAL_NED_DATA, PositionTargetTypemask, SET_ACTUATOR_CONTROL_TARGET_DATA,
    SET_POSITION_TARGET_LOCAL_NED_DATA, STATUSTEXT_DATA, SYS_STATUS_DATA, SYSTEM_TIME_DATA,
    TIMESYNC_DATA,
};
use mavlink::types::CharArray;
use nalgebra::{Quaternion, Rotation3, UnitQuaternion, Vector3};

use super::codec::{Frame, Outgoing, RawCommand};
use super::{OUR_COMPONENT_ID, OUR_SYSTEM_ID};
use crate::types::{
    CommandResult, EstimateTelemetry, GcsOut, GcsRequest, GlobalOrigin, Mode, Odometry, ParamRef,
    Rejection, Setpoint, Severity, SystemStatus, TargetTelemetry, ThrusterCommand, VehicleStatus,
};

/// MAV_CMD_COMPONENT_ARM_DISARM param2 magic that forces arming/disarming.
pub const ARM_FORCE_MAGIC: f32 = 21196.0;
/// STATUSTEXT text capacity in bytes.
pub const STATUSTEXT_MAX_BYTES: usize = 50;
/// PARAM_* name capacity in bytes.
pub const PARAM_NAME_MAX_BYTES: usize = 16;
/// MAVLink protocol version field of HEARTBEAT (always 3 for MAVLink 1.0/2.0).
const MAVLINK_VERSION_FIELD: u8 = 3;
/// MAV_CMD numbers decoded here.
const CMD_ARM_DISARM: u16 = MavCmd::MAV_CMD_COMPONENT_ARM_DISARM as u16;
const CMD_DO_SET_MODE: u16 = MavCmd::MAV_CMD_DO_SET_MODE as u16;

// ------------------------------------------------------------------------------------------
// GCS -> core

/// True if a message addressed to (`system`, `component`) is for the daemon: system 1 or 0
/// (broadcast), component 1 or 0 (broadcast).
pub fn addressed_to_us(system: u8, component: u8) -> bool {
    (system == OUR_SYSTEM_ID || system == 0) && (component == OUR_COMPONENT_ID || component == 0)
}

fn system_is_us(system: u8) -> bool {
    system == OUR_SYSTEM_ID || system == 0
}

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
    let unsupported = PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VX_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VY_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VZ_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AX_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AY_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AZ_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE;
    let force = m.contains(PositionTargetTypemask::POSITION_TARGET_TYPEMASK_FORCE_SET);
    if !m.contains(unsupported) || force {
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

// ------------------------------------------------------------------------------------------
// vehicle -> core

/// Why a vehicle frame gave no odometry.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RejectReason {
    #[error("not an odometry message")]
    NotOdometry,
    #[error("unsupported pose frame {frame} (want MAV_FRAME_LOCAL_NED or MAV_FRAME_LOCAL_FRD)")]
    UnsupportedFrame { frame: u32 },
    #[error("unsupported twist frame {frame} (want MAV_FRAME_BODY_FRD)")]
    UnsupportedChildFrame { frame: u32 },
    #[error("non-finite {field}")]
    NonFinite { field: &'static str },
    #[error("zero or non-finite quaternion")]
    BadQuaternion,
}

fn finite(field: &'static str, values: &[f32]) -> Result<(), RejectReason> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(RejectReason::NonFinite { field })
    }
}

fn vec3(x: f32, y: f32, z: f32) -> Vector3<f64> {
    Vector3::new(f64::from(x), f64::from(y), f64::from(z))
}

/// Indices of the diagonal of a 6x6 matrix stored as its row-major upper triangle (21 entries).
const COV_DIAG: [usize; 6] = [0, 6, 11, 15, 18, 20];

fn variance(cov: &[f32; 21], i: usize) -> Option<f64> {
    let v = cov[COV_DIAG[i]];
    (v.is_finite() && v >= 0.0).then_some(f64::from(v))
}

/// Diagonal [0..3] of a covariance field; `None` if flagged unknown (NaN in entry 0) or unusable.
fn variance3(cov: &[f32; 21]) -> Option<Vector3<f64>> {
    if cov[0].is_nan() {
        return None;
    }
    Some(Vector3::new(
        variance(cov, 0)?,
        variance(cov, 1)?,
        variance(cov, 2)?,
    ))
}

/// Odometry from an ODOMETRY (#331) frame; pose in LOCAL_NED or LOCAL_FRD, twist in BODY_FRD.
pub fn odometry_from(frame: &Frame) -> Result<Odometry, RejectReason> {
    match &frame.msg {
        MavMessage::ODOMETRY(d) => odometry(d),
        _ => Err(RejectReason::NotOdometry),
    }
}

fn odometry(d: &ODOMETRY_DATA) -> Result<Odometry, RejectReason> {
    // LOCAL_FRD is earth-fixed with x along the initial heading instead of north; station
    // keeping only needs an earth-fixed frame, so it is used as NED.
    if !matches!(
        d.frame_id,
        MavFrame::MAV_FRAME_LOCAL_NED | MavFrame::MAV_FRAME_LOCAL_FRD
    ) {
        return Err(RejectReason::UnsupportedFrame {
            frame: d.frame_id as u32,
        });
    }
    if d.child_frame_id != MavFrame::MAV_FRAME_BODY_FRD {
        return Err(RejectReason::UnsupportedChildFrame {
            frame: d.child_frame_id as u32,
        });
    }
    finite("position", &[d.x, d.y, d.z])?;
    finite("velocity", &[d.vx, d.vy, d.vz])?;
    finite("rates", &[d.rollspeed, d.pitchspeed, d.yawspeed])?;
    let (roll_rad, pitch_rad, yaw_rad) = euler_from_quaternion(d.q)?;
    let pose_unknown = d.pose_covariance[0].is_nan();
    Ok(Odometry {
        time_usec: d.time_usec,
        position_ned_m: vec3(d.x, d.y, d.z),
        roll_rad,
        pitch_rad,
        yaw_rad,
        // BODY_FRD: u forward, v right, w down.
        velocity_body_mps: vec3(d.vx, d.vy, d.vz),
        rates_body_radps: vec3(d.rollspeed, d.pitchspeed, d.yawspeed),
        position_variance_m2: variance3(&d.pose_covariance),
        yaw_variance_rad2: if pose_unknown {
            None
        } else {
            variance(&d.pose_covariance, 5)
        },
        velocity_variance: variance3(&d.velocity_covariance),
    })
}

/// ZYX (yaw, pitch, roll) Euler angles of the body-to-NED quaternion `q` = [w, x, y, z],
/// normalised first.
pub fn euler_from_quaternion(q: [f32; 4]) -> Result<(f64, f64, f64), RejectReason> {
    let q = Quaternion::new(
        f64::from(q[0]),
        f64::from(q[1]),
        f64::from(q[2]),
        f64::from(q[3]),
    );
    let n = q.norm();
    if !n.is_finite() || n < 1e-6 {
        return Err(RejectReason::BadQuaternion);
    }
    // euler_angles() returns (roll, pitch, yaw) with R = Rz(yaw) Ry(pitch) Rx(roll).
    Ok(UnitQuaternion::from_quaternion(q).euler_angles())
}

/// Pairs LOCAL_POSITION_NED and ATTITUDE samples (by `time_boot_ms`) into odometry.
#[derive(Debug, Clone)]
pub struct OdometryAssembler {
    max_skew_ms: u32,
    position: Option<LOCAL_POSITION_NED_DATA>,
    attitude: Option<ATTITUDE_DATA>,
}

impl OdometryAssembler {
    /// Samples further apart than `max_skew_ms` are not paired.
    pub fn new(max_skew_ms: u32) -> Self {
        Self {
            max_skew_ms,
            position: None,
            attitude: None,
        }
    }

    /// Feeds one vehicle frame; returns odometry when it completes a pair, an error when the
    /// frame is unusable, and `None` otherwise (wrong message, or waiting for the partner).
    pub fn push(&mut self, frame: &Frame) -> Option<Result<Odometry, RejectReason>> {
        match &frame.msg {
            MavMessage::LOCAL_POSITION_NED(d) => {
                if let Err(e) = finite("position", &[d.x, d.y, d.z])
                    .and_then(|_| finite("velocity", &[d.vx, d.vy, d.vz]))
                {
                    return Some(Err(e));
                }
                self.position = Some(d.clone());
            }
            MavMessage::ATTITUDE(d) => {
                if let Err(e) = finite("attitude", &[d.roll, d.pitch, d.yaw])
                    .and_then(|_| finite("rates", &[d.rollspeed, d.pitchspeed, d.yawspeed]))
                {
                    return Some(Err(e));
                }
                self.attitude = Some(d.clone());
            }
            _ => return None,
        }
        let (Some(p), Some(a)) = (&self.position, &self.attitude) else {
            return None;
        };
        if p.time_boot_ms.abs_diff(a.time_boot_ms) > self.max_skew_ms {
            return None;
        }
        let (p, a) = (self.position.take()?, self.attitude.take()?);
        let (roll, pitch, yaw) = (f64::from(a.roll), f64::from(a.pitch), f64::from(a.yaw));
        // LOCAL_POSITION_NED velocity is in NED; rotate into body FRD: v_b = R^T v_n with
        // R = Rz(yaw) Ry(pitch) Rx(roll) the body-to-NED rotation.
        let r = Rotation3::from_euler_angles(roll, pitch, yaw);
        let velocity_body_mps = r.inverse() * vec3(p.vx, p.vy, p.vz);
        Some(Ok(Odometry {
            // time_boot_ms (ms) -> µs, of the later sample.
            time_usec: u64::from(p.time_boot_ms.max(a.time_boot_ms)) * 1000,
            position_ned_m: vec3(p.x, p.y, p.z),
            roll_rad: roll,
            pitch_rad: pitch,
            yaw_rad: yaw,
            velocity_body_mps,
            // ATTITUDE rates are body rates p, q, r.
            rates_body_radps: vec3(a.rollspeed, a.pitchspeed, a.yawspeed),
            position_variance_m2: None,
            yaw_variance_rad2: None,
            velocity_variance: None,
        }))
    }
}

// ------------------------------------------------------------------------------------------
// core -> MAVLink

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
    // Start from the empty mask (the type's Default is X_IGNORE, not empty).
    let mut type_mask = PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VX_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VY_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VZ_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AX_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AY_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AZ_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE;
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

/// SET_ACTUATOR_CONTROL_TARGET (group 0) to the vehicle: `controls[i]` = thruster i in [-1, 1],
/// slots past `count` zero. A non-finite command is an error, never silently zeroed.
pub fn set_actuator_control_target(
    cmd: &ThrusterCommand,
    target_system: u8,
    target_component: u8,
) -> Result<MavMessage, RejectReason> {
    let n = cmd.count.min(cmd.controls.len());
    let mut controls = [0.0f32; 8];
    controls[..n].copy_from_slice(&cmd.controls[..n]);
    finite("controls", &controls)?;
    Ok(MavMessage::SET_ACTUATOR_CONTROL_TARGET(
        SET_ACTUATOR_CONTROL_TARGET_DATA {
            time_usec: cmd.time_usec,
            controls,
            group_mlx: 0,
            target_system,
            target_component,
        },
    ))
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

/// What a vehicle-link frame is, for the daemon's vehicle backend.
#[derive(Debug, Clone, PartialEq)]
pub enum VehicleFrame {
    /// ODOMETRY, decoded or refused with its time stamp (the refusal is still answered).
    Odometry(Result<Odometry, (u64, RejectReason)>),
    /// LOCAL_POSITION_NED or ATTITUDE: one half of a split odometry, for [`OdometryAssembler`].
    SplitOdometry,
    /// Anything else (HEARTBEAT, ...): not acted on.
    Other,
}

/// Classifies a frame received on the vehicle link.
pub fn vehicle_frame(frame: &Frame) -> VehicleFrame {
    match &frame.msg {
        MavMessage::ODOMETRY(d) => {
            VehicleFrame::Odometry(odometry(d).map_err(|e| (d.time_usec, e)))
        }
        MavMessage::LOCAL_POSITION_NED(_) | MavMessage::ATTITUDE(_) => VehicleFrame::SplitOdometry,
        _ => VehicleFrame::Other,
    }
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
                name: truncate_utf8(name, 10).into(),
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
    use crate::link::codec::{Signature, Version};
    use mavlink::dialects::common::*;
    use std::f64::consts::FRAC_PI_2;

    fn frame(msg: MavMessage) -> Frame {
        Frame {
            version: Version::V2,
            system_id: 255,
            component_id: 190,
            sequence: 0,
            signature: Signature::Unsigned,
            msg,
        }
    }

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

    fn odometry_msg(q: [f32; 4]) -> ODOMETRY_DATA {
        let mut pose_covariance = [0.0f32; 21];
        pose_covariance[0] = 0.01;
        pose_covariance[6] = 0.02;
        pose_covariance[11] = 0.03;
        pose_covariance[20] = 0.004;
        pose_covariance[1] = 99.0; // off-diagonal, must not be picked
        let mut velocity_covariance = [0.0f32; 21];
        velocity_covariance[0] = f32::NAN;
        ODOMETRY_DATA {
            time_usec: 5_000_000,
            x: 1.0,
            y: 2.0,
            z: 3.0,
            q,
            vx: 0.5,
            vy: 0.0,
            vz: 0.0,
            yawspeed: 0.1,
            pose_covariance,
            velocity_covariance,
            frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
            child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
            ..Default::default()
        }
    }

    #[test]
    fn odometry_quaternion_and_covariance() {
        let h = std::f32::consts::FRAC_1_SQRT_2;
        // 90 degrees of yaw, given un-normalised (times 2).
        let f = frame(MavMessage::ODOMETRY(odometry_msg([
            2.0 * h,
            0.0,
            0.0,
            2.0 * h,
        ])));
        let o = odometry_from(&f).expect("valid odometry");
        assert_eq!(o.time_usec, 5_000_000);
        assert!((o.yaw_rad - FRAC_PI_2).abs() < 1e-6, "yaw {}", o.yaw_rad);
        assert!(o.roll_rad.abs() < 1e-6 && o.pitch_rad.abs() < 1e-6);
        assert_eq!(o.velocity_body_mps, Vector3::new(0.5, 0.0, 0.0));
        let pv = o.position_variance_m2.expect("pose covariance given");
        assert!((pv - Vector3::new(0.01, 0.02, 0.03)).norm() < 1e-6, "{pv}");
        assert!((o.yaw_variance_rad2.expect("yaw var") - 0.004).abs() < 1e-6);
        assert_eq!(o.velocity_variance, None, "NaN in [0] = unknown");
    }

    #[test]
    fn euler_matches_a_known_rotation() {
        let (roll, pitch, yaw) = (0.3, -0.2, 2.5);
        let q = UnitQuaternion::from_euler_angles(roll, pitch, yaw);
        let (r, p, y) = euler_from_quaternion([q.w as f32, q.i as f32, q.j as f32, q.k as f32])
            .expect("unit quaternion");
        assert!((r - roll).abs() < 1e-6 && (p - pitch).abs() < 1e-6 && (y - yaw).abs() < 1e-6);
        // Hand formula for ZYX yaw: atan2(2(wz + xy), 1 - 2(y^2 + z^2)).
        let hand = (2.0 * (q.w * q.k + q.i * q.j)).atan2(1.0 - 2.0 * (q.j * q.j + q.k * q.k));
        assert!((hand - yaw).abs() < 1e-9);
    }

    #[test]
    fn odometry_rejections() {
        let bad = |d: ODOMETRY_DATA| odometry_from(&frame(MavMessage::ODOMETRY(d)));
        assert_eq!(
            bad(odometry_msg([0.0; 4])),
            Err(RejectReason::BadQuaternion)
        );
        assert_eq!(
            bad(odometry_msg([f32::NAN, 0.0, 0.0, 0.0])),
            Err(RejectReason::BadQuaternion)
        );
        let unit = [1.0, 0.0, 0.0, 0.0];
        assert_eq!(
            bad(ODOMETRY_DATA {
                x: f32::INFINITY,
                ..odometry_msg(unit)
            }),
            Err(RejectReason::NonFinite { field: "position" })
        );
        assert_eq!(
            bad(ODOMETRY_DATA {
                yawspeed: f32::NAN,
                ..odometry_msg(unit)
            }),
            Err(RejectReason::NonFinite { field: "rates" })
        );
        assert_eq!(
            bad(ODOMETRY_DATA {
                frame_id: MavFrame::MAV_FRAME_GLOBAL,
                ..odometry_msg(unit)
            }),
            Err(RejectReason::UnsupportedFrame { frame: 0 })
        );
        assert_eq!(
            bad(ODOMETRY_DATA {
                child_frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
                ..odometry_msg(unit)
            }),
            Err(RejectReason::UnsupportedChildFrame { frame: 1 })
        );
        assert!(
            bad(ODOMETRY_DATA {
                frame_id: MavFrame::MAV_FRAME_LOCAL_FRD,
                ..odometry_msg(unit)
            })
            .is_ok()
        );
        let mut no_pose = odometry_msg(unit);
        no_pose.pose_covariance[0] = f32::NAN;
        let o = bad(no_pose).expect("still valid");
        assert_eq!((o.position_variance_m2, o.yaw_variance_rad2), (None, None));
        assert_eq!(
            odometry_from(&frame(MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()))),
            Err(RejectReason::NotOdometry)
        );
    }

    #[test]
    fn assembler_pairs_position_and_attitude_and_rotates_velocity() {
        let mut asm = OdometryAssembler::new(50);
        let pos = frame(MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms: 1000,
            x: 1.0,
            y: 2.0,
            z: 3.0,
            vx: 0.0,
            vy: 1.0, // moving east
            vz: 0.0,
        }));
        let att = |t| {
            frame(MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms: t,
                yaw: std::f32::consts::FRAC_PI_2, // facing east
                yawspeed: 0.2,
                ..Default::default()
            }))
        };
        assert_eq!(asm.push(&pos), None);
        assert_eq!(asm.push(&att(2000)), None, "too far apart");
        let o = asm.push(&att(1010)).expect("paired").expect("valid");
        assert_eq!(o.time_usec, 1_010_000);
        assert!(
            (o.velocity_body_mps - Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-6,
            "east while facing east is forward: {}",
            o.velocity_body_mps
        );
        assert!((o.rates_body_radps.z - 0.2).abs() < 1e-6);
        assert_eq!(asm.push(&att(1020)), None, "a pair is used once");
        let nan = frame(MavMessage::ATTITUDE(ATTITUDE_DATA {
            roll: f32::NAN,
            ..Default::default()
        }));
        assert_eq!(
            asm.push(&nan),
            Some(Err(RejectReason::NonFinite { field: "attitude" }))
        );
    }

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

    #[test]
    fn actuator_command_is_zero_filled_and_nan_is_an_error() {
        let cmd = ThrusterCommand {
            time_usec: 99,
            controls: [0.5, -0.5, 0.25, 9.0, 9.0, 9.0, 9.0, 9.0],
            count: 3,
        };
        let MavMessage::SET_ACTUATOR_CONTROL_TARGET(a) =
            set_actuator_control_target(&cmd, 1, 1).expect("finite")
        else {
            panic!()
        };
        assert_eq!(a.controls, [0.5, -0.5, 0.25, 0.0, 0.0, 0.0, 0.0, 0.0]);
        assert_eq!((a.time_usec, a.group_mlx), (99, 0));
        let bad = ThrusterCommand {
            controls: [f32::NAN; 8],
            ..cmd
        };
        assert_eq!(
            set_actuator_control_target(&bad, 1, 1),
            Err(RejectReason::NonFinite { field: "controls" })
        );
    }
}

// ------------------------------------------------------------------------------------------
// Mission protocol (MISSION_*) <-> crate::mission

pub use mission_convert::*;

/// MISSION_* messages to and from the domain types of [`crate::mission`].
///
/// Units: MISSION_ITEM_INT x/y are "PARAM5 / local: x position in meters * 1e4, global:
/// latitude in degrees * 10^7" and "PARAM6 / y position: local: … meters * 1e4, global:
/// longitude in degrees * 10^7" (common.xml MISSION_ITEM_INT, as generated in the crate's
/// `MISSION_ITEM_INT_DATA` docs; https://mavlink.io/en/messages/common.html#MISSION_ITEM_INT).
/// z is metres: down in MAV_FRAME_LOCAL_NED, altitude (up) in global frames. Yaw params are
/// degrees on the wire and radians in the domain. `mission_type` is a MAVLink 2 extension
/// (crate feature `mav2-message-extensions`); a MAVLink 1 or truncated frame reads 0 = MISSION.
#[allow(deprecated)] // MAV_FRAME_GLOBAL_INT / _RELATIVE_ALT_INT are superseded but still sent
mod mission_convert {
    use mavlink::dialects::common::{
        MISSION_ACK_DATA, MISSION_COUNT_DATA, MISSION_CURRENT_DATA, MISSION_ITEM_INT_DATA,
        MISSION_ITEM_REACHED_DATA, MISSION_REQUEST_INT_DATA, MavCmd, MavFrame, MavMessage,
        MavMissionResult, MavMissionType, MissionState,
    };

    use super::addressed_to_us;
    use crate::link::codec::{Frame, RawMissionItem};
    use crate::mission::{
        AltitudeRef, CMD_NAV_LOITER_TIME, CMD_NAV_LOITER_UNLIM, CMD_NAV_WAYPOINT, ItemFrame,
        ItemRejection, MissionCommand, MissionInput, MissionItem, MissionOutput, MissionResult,
        MissionRunState, MissionType, Peer,
    };

    /// MAV_CMD_DO_SET_MISSION_CURRENT (param1 = seq).
    pub const CMD_DO_SET_MISSION_CURRENT: u16 = 224;
    /// MISSION_ITEM_INT x/y scale in local frames (m × 1e4).
    const LOCAL_XY_SCALE: f64 = 1e4;
    /// MISSION_ITEM_INT x/y scale in global frames (deg × 1e7).
    const GLOBAL_XY_SCALE: f64 = 1e7;

    pub fn mission_type_from(t: MavMissionType) -> MissionType {
        match t {
            MavMissionType::MAV_MISSION_TYPE_MISSION => MissionType::Mission,
            MavMissionType::MAV_MISSION_TYPE_FENCE => MissionType::Fence,
            MavMissionType::MAV_MISSION_TYPE_RALLY => MissionType::Rally,
            MavMissionType::MAV_MISSION_TYPE_ALL => MissionType::All,
        }
    }

    pub fn mav_mission_type(t: MissionType) -> MavMissionType {
        match t {
            MissionType::Mission => MavMissionType::MAV_MISSION_TYPE_MISSION,
            MissionType::Fence => MavMissionType::MAV_MISSION_TYPE_FENCE,
            MissionType::Rally => MavMissionType::MAV_MISSION_TYPE_RALLY,
            MissionType::All => MavMissionType::MAV_MISSION_TYPE_ALL,
        }
    }

    pub fn mission_result_from(r: MavMissionResult) -> MissionResult {
        use MavMissionResult as W;
        use MissionResult as D;
        match r {
            W::MAV_MISSION_ACCEPTED => D::Accepted,
            W::MAV_MISSION_ERROR => D::Error,
            W::MAV_MISSION_UNSUPPORTED_FRAME => D::UnsupportedFrame,
            W::MAV_MISSION_UNSUPPORTED => D::Unsupported,
            W::MAV_MISSION_NO_SPACE => D::NoSpace,
            W::MAV_MISSION_INVALID => D::Invalid,
            W::MAV_MISSION_INVALID_PARAM1 => D::InvalidParam1,
            W::MAV_MISSION_INVALID_PARAM2 => D::InvalidParam2,
            W::MAV_MISSION_INVALID_PARAM3 => D::InvalidParam3,
            W::MAV_MISSION_INVALID_PARAM4 => D::InvalidParam4,
            W::MAV_MISSION_INVALID_PARAM5_X => D::InvalidParam5X,
            W::MAV_MISSION_INVALID_PARAM6_Y => D::InvalidParam6Y,
            W::MAV_MISSION_INVALID_PARAM7 => D::InvalidParam7,
            W::MAV_MISSION_INVALID_SEQUENCE => D::InvalidSequence,
            W::MAV_MISSION_DENIED => D::Denied,
            W::MAV_MISSION_OPERATION_CANCELLED => D::OperationCancelled,
        }
    }

    pub fn mav_mission_result(r: MissionResult) -> MavMissionResult {
        use MavMissionResult as W;
        use MissionResult as D;
        match r {
            D::Accepted => W::MAV_MISSION_ACCEPTED,
            D::Error => W::MAV_MISSION_ERROR,
            D::UnsupportedFrame => W::MAV_MISSION_UNSUPPORTED_FRAME,
            D::Unsupported => W::MAV_MISSION_UNSUPPORTED,
            D::NoSpace => W::MAV_MISSION_NO_SPACE,
            D::Invalid => W::MAV_MISSION_INVALID,
            D::InvalidParam1 => W::MAV_MISSION_INVALID_PARAM1,
            D::InvalidParam2 => W::MAV_MISSION_INVALID_PARAM2,
            D::InvalidParam3 => W::MAV_MISSION_INVALID_PARAM3,
            D::InvalidParam4 => W::MAV_MISSION_INVALID_PARAM4,
            D::InvalidParam5X => W::MAV_MISSION_INVALID_PARAM5_X,
            D::InvalidParam6Y => W::MAV_MISSION_INVALID_PARAM6_Y,
            D::InvalidParam7 => W::MAV_MISSION_INVALID_PARAM7,
            D::InvalidSequence => W::MAV_MISSION_INVALID_SEQUENCE,
            D::Denied => W::MAV_MISSION_DENIED,
            D::OperationCancelled => W::MAV_MISSION_OPERATION_CANCELLED,
        }
    }

    fn peer(frame: &Frame, link: u32) -> Peer {
        Peer {
            system: frame.system_id,
            component: frame.component_id,
            link,
        }
    }

    /// Yaw param (degrees, NaN = keep heading) → radians.
    fn yaw_from_deg(p: f32) -> Option<f64> {
        (!p.is_nan()).then(|| f64::from(p).to_radians())
    }

    fn yaw_to_deg(y: Option<f64>) -> f32 {
        y.map_or(f32::NAN, |r| r.to_degrees() as f32)
    }

    /// The item a MISSION_ITEM_INT describes, from its wire numbers (shared by the typed and
    /// the raw path: `codec::raw_mission_item`). Param values are not judged here (NaN, ranges): `crate::mission` does.
    pub fn mission_item_from_raw(r: &RawMissionItem) -> Result<MissionItem, ItemRejection> {
        let RawMissionItem {
            seq,
            command,
            frame,
            params,
            x,
            y,
            z,
            autocontinue,
            ..
        } = *r;
        let command = match command {
            CMD_NAV_WAYPOINT => MissionCommand::Waypoint {
                hold_s: f64::from(params[0]),              // param1: hold time, s
                acceptance_radius_m: f64::from(params[1]), // param2: acceptance radius, m
                yaw_rad: yaw_from_deg(params[3]),          // param4: yaw, deg (NaN = keep)
            },
            CMD_NAV_LOITER_TIME => MissionCommand::LoiterTime {
                time_s: f64::from(params[0]), // param1: loiter time, s
            },
            CMD_NAV_LOITER_UNLIM => MissionCommand::LoiterUnlimited {
                yaw_rad: yaw_from_deg(params[3]), // param4: yaw, deg (NaN = keep)
            },
            _ => return Err(ItemRejection::UnsupportedCommand { command }),
        };
        let global = |alt_ref| ItemFrame::Global {
            lat_deg: f64::from(x) / GLOBAL_XY_SCALE, // degE7 -> deg
            lon_deg: f64::from(y) / GLOBAL_XY_SCALE, // degE7 -> deg
            alt_m: f64::from(z),                     // m, up
            alt_ref,
        };
        // Frame numbers compared as numbers: the raw path may carry values the enum lacks.
        let is = |f: MavFrame| frame == f as u8;
        let frame = match () {
            _ if is(MavFrame::MAV_FRAME_LOCAL_NED) => ItemFrame::LocalNed {
                position_ned_m: [
                    f64::from(x) / LOCAL_XY_SCALE, // m * 1e4 -> m north
                    f64::from(y) / LOCAL_XY_SCALE, // m * 1e4 -> m east
                    f64::from(z),                  // m down
                ],
            },
            _ if is(MavFrame::MAV_FRAME_GLOBAL) || is(MavFrame::MAV_FRAME_GLOBAL_INT) => {
                global(AltitudeRef::Amsl)
            }
            _ if is(MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT)
                || is(MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT) =>
            {
                global(AltitudeRef::RelativeToHome)
            }
            _ => return Err(ItemRejection::UnsupportedFrame { frame }),
        };
        Ok(MissionItem {
            seq,
            command,
            frame,
            autocontinue: autocontinue != 0,
        })
    }

    /// MISSION_ITEM_INT → item.
    pub fn mission_item_from(d: &MISSION_ITEM_INT_DATA) -> Result<MissionItem, ItemRejection> {
        mission_item_from_raw(&RawMissionItem {
            params: [d.param1, d.param2, d.param3, d.param4],
            x: d.x,
            y: d.y,
            z: d.z,
            seq: d.seq,
            command: d.command as u16,
            target_system: d.target_system,
            target_component: d.target_component,
            frame: d.frame as u8,
            current: d.current,
            autocontinue: d.autocontinue,
            mission_type: d.mission_type as u8,
        })
    }

    /// Item → MISSION_ITEM_INT addressed to `to` (download). Global items go out as
    /// MAV_FRAME_GLOBAL / MAV_FRAME_GLOBAL_RELATIVE_ALT (the _INT names are deprecated
    /// synonyms since 2024-03).
    pub fn mission_item_int(item: &MissionItem, current: bool, to: Peer) -> MissionItemMsg {
        let (command, params) = match item.command {
            MissionCommand::Waypoint {
                hold_s,
                acceptance_radius_m,
                yaw_rad,
            } => (
                MavCmd::MAV_CMD_NAV_WAYPOINT,
                [
                    hold_s as f32,
                    acceptance_radius_m as f32,
                    0.0,
                    yaw_to_deg(yaw_rad),
                ],
            ),
            MissionCommand::LoiterTime { time_s } => (
                MavCmd::MAV_CMD_NAV_LOITER_TIME,
                [time_s as f32, 0.0, 0.0, 0.0],
            ),
            MissionCommand::LoiterUnlimited { yaw_rad } => (
                MavCmd::MAV_CMD_NAV_LOITER_UNLIM,
                [0.0, 0.0, 0.0, yaw_to_deg(yaw_rad)],
            ),
        };
        // `as i32` saturates; validated items are far inside the range.
        let (frame, x, y, z) = match item.frame {
            ItemFrame::LocalNed { position_ned_m: p } => (
                MavFrame::MAV_FRAME_LOCAL_NED,
                (p[0] * LOCAL_XY_SCALE).round() as i32,
                (p[1] * LOCAL_XY_SCALE).round() as i32,
                p[2] as f32,
            ),
            ItemFrame::Global {
                lat_deg,
                lon_deg,
                alt_m,
                alt_ref,
            } => (
                match alt_ref {
                    AltitudeRef::Amsl => MavFrame::MAV_FRAME_GLOBAL,
                    AltitudeRef::RelativeToHome => MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
                },
                (lat_deg * GLOBAL_XY_SCALE).round() as i32,
                (lon_deg * GLOBAL_XY_SCALE).round() as i32,
                alt_m as f32,
            ),
        };
        MissionItemMsg(MavMessage::MISSION_ITEM_INT(MISSION_ITEM_INT_DATA {
            param1: params[0],
            param2: params[1],
            param3: params[2],
            param4: params[3],
            x,
            y,
            z,
            seq: item.seq,
            command,
            target_system: to.system,
            target_component: to.component,
            frame,
            current: u8::from(current),
            autocontinue: u8::from(item.autocontinue),
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        }))
    }

    /// A MISSION_ITEM_INT message (newtype so callers cannot mistake it for another).
    #[derive(Debug, Clone, PartialEq)]
    pub struct MissionItemMsg(pub MavMessage);

    /// The mission-protocol input a GCS frame carries; `None` if it is not a mission message
    /// addressed to us (system 1 or 0, component 1 or 0). `link` is the daemon's opaque peer
    /// id, echoed in the outputs' [`Peer`].
    pub fn mission_from_gcs(frame: &Frame, link: u32) -> Option<MissionInput> {
        let from = peer(frame, link);
        #[allow(deprecated)] // MISSION_REQUEST is deprecated, but old clients still send it
        match &frame.msg {
            MavMessage::MISSION_COUNT(d) => addressed_to_us(d.target_system, d.target_component)
                .then(|| MissionInput::Count {
                    from,
                    count: d.count,
                    mission_type: mission_type_from(d.mission_type),
                }),
            MavMessage::MISSION_ITEM_INT(d) => addressed_to_us(d.target_system, d.target_component)
                .then(|| MissionInput::Item {
                    from,
                    seq: d.seq,
                    mission_type: mission_type_from(d.mission_type),
                    item: mission_item_from(d),
                }),
            MavMessage::MISSION_REQUEST_LIST(d) => {
                addressed_to_us(d.target_system, d.target_component).then(|| {
                    MissionInput::RequestList {
                        from,
                        mission_type: mission_type_from(d.mission_type),
                    }
                })
            }
            MavMessage::MISSION_REQUEST_INT(d) => {
                addressed_to_us(d.target_system, d.target_component).then(|| {
                    MissionInput::Request {
                        from,
                        seq: d.seq,
                        mission_type: mission_type_from(d.mission_type),
                        legacy: false,
                    }
                })
            }
            MavMessage::MISSION_REQUEST(d) => addressed_to_us(d.target_system, d.target_component)
                .then(|| MissionInput::Request {
                    from,
                    seq: d.seq,
                    mission_type: mission_type_from(d.mission_type),
                    legacy: true,
                }),
            MavMessage::MISSION_ACK(d) => addressed_to_us(d.target_system, d.target_component)
                .then(|| MissionInput::Ack {
                    from,
                    result: mission_result_from(d.mavtype),
                    mission_type: mission_type_from(d.mission_type),
                }),
            MavMessage::MISSION_CLEAR_ALL(d) => {
                addressed_to_us(d.target_system, d.target_component).then(|| {
                    MissionInput::ClearAll {
                        from,
                        mission_type: mission_type_from(d.mission_type),
                    }
                })
            }
            MavMessage::MISSION_SET_CURRENT(d) => {
                addressed_to_us(d.target_system, d.target_component)
                    .then_some(MissionInput::SetCurrent { seq: d.seq })
            }
            _ => None,
        }
    }

    /// The input for a MISSION_ITEM_INT the dialect could not decode (see
    /// `codec::raw_mission_items`): the item is `Err(UnsupportedCommand | UnsupportedFrame)`,
    /// so the upload ends with MISSION_ACK UNSUPPORTED / UNSUPPORTED_FRAME for its seq. `None`
    /// if not addressed to us or its mission_type is not a known one (nothing to answer then).
    pub fn mission_from_raw_item(
        raw: &RawMissionItem,
        system: u8,
        component: u8,
        link: u32,
    ) -> Option<MissionInput> {
        if !addressed_to_us(raw.target_system, raw.target_component) {
            return None;
        }
        let mission_type = [
            MavMissionType::MAV_MISSION_TYPE_MISSION,
            MavMissionType::MAV_MISSION_TYPE_FENCE,
            MavMissionType::MAV_MISSION_TYPE_RALLY,
            MavMissionType::MAV_MISSION_TYPE_ALL,
        ]
        .into_iter()
        .find(|t| *t as u8 == raw.mission_type)
        .map(mission_type_from)?;
        Some(MissionInput::Item {
            from: Peer {
                system,
                component,
                link,
            },
            seq: raw.seq,
            mission_type,
            item: mission_item_from_raw(raw),
        })
    }

    /// The mission seq MAV_CMD_DO_SET_MISSION_CURRENT asks for (param1, a non-negative whole
    /// number below 65536); `None` for other commands or a bad param1 (answer DENIED /
    /// INVALID). Then call `Mission::set_current` and ACK ACCEPTED or DENIED.
    pub fn set_mission_current_seq(command: u16, params: &[f32; 7]) -> Option<u16> {
        let p = params[0];
        (command == CMD_DO_SET_MISSION_CURRENT
            && p.is_finite()
            && p >= 0.0
            && p <= f32::from(u16::MAX)
            && p.fract() == 0.0)
            .then_some(p as u16)
    }

    pub fn mission_state(s: MissionRunState) -> MissionState {
        match s {
            MissionRunState::NoMission => MissionState::MISSION_STATE_NO_MISSION,
            MissionRunState::NotStarted => MissionState::MISSION_STATE_NOT_STARTED,
            MissionRunState::Active => MissionState::MISSION_STATE_ACTIVE,
            MissionRunState::Paused => MissionState::MISSION_STATE_PAUSED,
            MissionRunState::Complete => MissionState::MISSION_STATE_COMPLETE,
        }
    }

    /// MISSION_CURRENT (broadcast; mission_mode 0 = unknown, plan ids 0 = not supported).
    pub fn mission_current(seq: u16, total: u16, state: MissionRunState) -> MavMessage {
        MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA {
            seq,
            total,
            mission_state: mission_state(state),
            ..Default::default()
        })
    }

    /// MISSION_ITEM_REACHED (broadcast).
    pub fn mission_item_reached(seq: u16) -> MavMessage {
        MavMessage::MISSION_ITEM_REACHED(MISSION_ITEM_REACHED_DATA { seq })
    }

    /// The MAVLink message for one protocol output; `None` for `Stored` (persist it) and
    /// `Notice` (send it as a STATUSTEXT with `statustext`).
    pub fn mission_to_gcs(out: &MissionOutput) -> Option<MavMessage> {
        Some(match out {
            MissionOutput::SendCount {
                to,
                count,
                mission_type,
            } => MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                count: *count,
                target_system: to.system,
                target_component: to.component,
                mission_type: mav_mission_type(*mission_type),
                opaque_id: 0, // plan ids not supported
            }),
            MissionOutput::SendRequest {
                to,
                seq,
                mission_type,
            } => MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                seq: *seq,
                target_system: to.system,
                target_component: to.component,
                mission_type: mav_mission_type(*mission_type),
            }),
            MissionOutput::SendItem { to, item, current } => {
                mission_item_int(item, *current, *to).0
            }
            MissionOutput::SendAck {
                to,
                result,
                mission_type,
            } => MavMessage::MISSION_ACK(MISSION_ACK_DATA {
                target_system: to.system,
                target_component: to.component,
                mavtype: mav_mission_result(*result),
                mission_type: mav_mission_type(*mission_type),
                opaque_id: 0,
            }),
            MissionOutput::SendCurrent { seq, total, state } => {
                mission_current(*seq, *total, *state)
            }
            MissionOutput::Stored(_) | MissionOutput::Notice(_) => return None,
        })
    }

    #[cfg(test)]
    mod tests {
        use super::*;
        use crate::link::codec::{Decoder, Encoder};
        use crate::mission::{LocalOrigin, MissionConfig};
        use mavlink::dialects::common::{
            MISSION_CLEAR_ALL_DATA, MISSION_REQUEST_DATA, MISSION_REQUEST_LIST_DATA,
            MISSION_SET_CURRENT_DATA,
        };

        const GCS: Peer = Peer {
            system: 255,
            component: 190,
            link: 4,
        };

        /// Through the bytes: GCS encoder -> our decoder.
        fn wire(msg: MavMessage, from: (u8, u8)) -> Frame {
            let bytes = Encoder::new(from.0, from.1).encode(&msg);
            let mut out = Decoder::new().decode(&bytes);
            assert_eq!(out.len(), 1);
            out.remove(0).expect("decodes")
        }

        fn from_gcs(msg: MavMessage) -> Option<MissionInput> {
            mission_from_gcs(&wire(msg, (255, 190)), 4)
        }

        /// Our output through the bytes, decoded as the GCS would see it.
        fn out_wire(out: &MissionOutput) -> MavMessage {
            wire(mission_to_gcs(out).expect("a message"), (1, 1)).msg
        }

        #[test]
        fn gcs_mission_messages_decode_and_honour_targets_and_type() {
            let fence = MavMissionType::MAV_MISSION_TYPE_FENCE;
            assert_eq!(
                from_gcs(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                    count: 7,
                    target_system: 1,
                    target_component: 0,
                    mission_type: fence,
                    opaque_id: 0,
                })),
                Some(MissionInput::Count {
                    from: GCS,
                    count: 7,
                    mission_type: MissionType::Fence
                })
            );
            for (ts, tc) in [(2, 1), (1, 2), (1, 190)] {
                let m = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                    count: 1,
                    target_system: ts,
                    target_component: tc,
                    ..Default::default()
                });
                assert_eq!(from_gcs(m), None, "not for us: {ts}/{tc}");
            }
            assert_eq!(
                from_gcs(MavMessage::MISSION_REQUEST_LIST(
                    MISSION_REQUEST_LIST_DATA {
                        target_system: 0,
                        target_component: 0,
                        mission_type: MavMissionType::MAV_MISSION_TYPE_RALLY,
                    }
                )),
                Some(MissionInput::RequestList {
                    from: GCS,
                    mission_type: MissionType::Rally
                })
            );
            assert_eq!(
                from_gcs(MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                    seq: 3,
                    target_system: 1,
                    target_component: 1,
                    mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
                })),
                Some(MissionInput::Request {
                    from: GCS,
                    seq: 3,
                    mission_type: MissionType::Mission,
                    legacy: false
                })
            );
            #[allow(deprecated)]
            let legacy = MavMessage::MISSION_REQUEST(MISSION_REQUEST_DATA {
                seq: 2,
                target_system: 1,
                target_component: 1,
                mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            });
            assert_eq!(
                from_gcs(legacy),
                Some(MissionInput::Request {
                    from: GCS,
                    seq: 2,
                    mission_type: MissionType::Mission,
                    legacy: true
                })
            );
            assert_eq!(
                from_gcs(MavMessage::MISSION_ACK(MISSION_ACK_DATA {
                    target_system: 1,
                    target_component: 1,
                    mavtype: MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
                    mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
                    opaque_id: 0,
                })),
                Some(MissionInput::Ack {
                    from: GCS,
                    result: MissionResult::OperationCancelled,
                    mission_type: MissionType::Mission
                })
            );
            assert_eq!(
                from_gcs(MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA {
                    target_system: 1,
                    target_component: 1,
                    mission_type: MavMissionType::MAV_MISSION_TYPE_ALL,
                })),
                Some(MissionInput::ClearAll {
                    from: GCS,
                    mission_type: MissionType::All
                })
            );
            assert_eq!(
                from_gcs(MavMessage::MISSION_SET_CURRENT(MISSION_SET_CURRENT_DATA {
                    seq: 5,
                    target_system: 1,
                    target_component: 0,
                })),
                Some(MissionInput::SetCurrent { seq: 5 })
            );
            // Items: local NED in m*1e4, NaN yaw = keep heading.
            let item = MISSION_ITEM_INT_DATA {
                param1: 5.0,
                param2: 0.25,
                param4: f32::NAN,
                x: 12_345,
                y: -20_000,
                z: 3.5,
                seq: 0,
                command: MavCmd::MAV_CMD_NAV_WAYPOINT,
                target_system: 1,
                target_component: 1,
                frame: MavFrame::MAV_FRAME_LOCAL_NED,
                autocontinue: 1,
                ..Default::default()
            };
            let Some(MissionInput::Item { item: Ok(it), .. }) =
                from_gcs(MavMessage::MISSION_ITEM_INT(item.clone()))
            else {
                panic!()
            };
            assert_eq!(
                it.command,
                MissionCommand::Waypoint {
                    hold_s: 5.0,
                    acceptance_radius_m: 0.25,
                    yaw_rad: None
                }
            );
            assert_eq!(
                it.frame,
                ItemFrame::LocalNed {
                    position_ned_m: [1.2345, -2.0, 3.5]
                }
            );
            // A known command we do not execute, and an unsupported frame.
            let mut other = item.clone();
            other.command = MavCmd::MAV_CMD_DO_CHANGE_SPEED;
            assert!(matches!(
                from_gcs(MavMessage::MISSION_ITEM_INT(other)),
                Some(MissionInput::Item {
                    item: Err(ItemRejection::UnsupportedCommand { command: 178 }),
                    ..
                })
            ));
            let mut body = item;
            body.frame = MavFrame::MAV_FRAME_BODY_FRD;
            assert!(matches!(
                from_gcs(MavMessage::MISSION_ITEM_INT(body)),
                Some(MissionInput::Item {
                    item: Err(ItemRejection::UnsupportedFrame { frame: 12 }),
                    ..
                })
            ));
            // DO_SET_MISSION_CURRENT via a command.
            let mut p = [0.0f32; 7];
            p[0] = 4.0;
            assert_eq!(set_mission_current_seq(224, &p), Some(4));
            p[0] = -1.0;
            assert_eq!(set_mission_current_seq(224, &p), None);
            assert_eq!(set_mission_current_seq(176, &[4.0; 7]), None);
        }

        fn items() -> Vec<MissionItem> {
            vec![
                MissionItem {
                    seq: 0,
                    command: MissionCommand::Waypoint {
                        hold_s: 10.0,
                        acceptance_radius_m: 0.5,
                        yaw_rad: Some(1.25),
                    },
                    frame: ItemFrame::LocalNed {
                        position_ned_m: [12.3456, -0.0001, 2.0],
                    },
                    autocontinue: true,
                },
                MissionItem {
                    seq: 1,
                    command: MissionCommand::LoiterTime { time_s: 30.0 },
                    frame: ItemFrame::Global {
                        lat_deg: 47.397_742_1,
                        lon_deg: 8.545_594_3,
                        alt_m: -5.0,
                        alt_ref: AltitudeRef::RelativeToHome,
                    },
                    autocontinue: false,
                },
                MissionItem {
                    seq: 2,
                    command: MissionCommand::LoiterUnlimited { yaw_rad: None },
                    frame: ItemFrame::Global {
                        lat_deg: -33.856_784_4,
                        lon_deg: 151.215_296_7,
                        alt_m: 402.5,
                        alt_ref: AltitudeRef::Amsl,
                    },
                    autocontinue: true,
                },
            ]
        }

        #[test]
        fn items_round_trip_through_the_wire() {
            for it in items() {
                let out = MissionOutput::SendItem {
                    to: GCS,
                    item: it,
                    current: it.seq == 1,
                };
                let MavMessage::MISSION_ITEM_INT(d) = out_wire(&out) else {
                    panic!()
                };
                assert_eq!((d.target_system, d.target_component), (255, 190));
                assert_eq!(d.current, u8::from(it.seq == 1));
                assert_eq!(d.mission_type, MavMissionType::MAV_MISSION_TYPE_MISSION);
                let back = mission_item_from(&d).expect("supported");
                assert_eq!(back.seq, it.seq);
                assert_eq!(back.autocontinue, it.autocontinue);
                match (back.command, it.command) {
                    (
                        MissionCommand::Waypoint {
                            yaw_rad: Some(a), ..
                        },
                        MissionCommand::Waypoint {
                            yaw_rad: Some(b), ..
                        },
                    ) => assert!((a - b).abs() < 1e-6),
                    (a, b) => assert_eq!(a, b),
                }
                match (back.frame, it.frame) {
                    (
                        ItemFrame::LocalNed { position_ned_m: a },
                        ItemFrame::LocalNed { position_ned_m: b },
                    ) => (0..3).for_each(|k| assert!((a[k] - b[k]).abs() <= 0.5e-4)),
                    (
                        ItemFrame::Global {
                            lat_deg,
                            lon_deg,
                            alt_m,
                            alt_ref,
                        },
                        ItemFrame::Global {
                            lat_deg: la,
                            lon_deg: lo,
                            alt_m: al,
                            alt_ref: ar,
                        },
                    ) => {
                        assert!((lat_deg - la).abs() <= 0.5e-7 && (lon_deg - lo).abs() <= 0.5e-7);
                        assert_eq!((alt_m, alt_ref), (al, ar));
                    }
                    (a, b) => panic!("{a:?} vs {b:?}"),
                }
            }
        }

        #[test]
        fn protocol_outputs_round_trip_through_the_wire() {
            let count = MissionOutput::SendCount {
                to: GCS,
                count: 3,
                mission_type: MissionType::Mission,
            };
            let MavMessage::MISSION_COUNT(d) = out_wire(&count) else {
                panic!()
            };
            assert_eq!(
                (d.count, d.target_system, d.target_component),
                (3, 255, 190)
            );
            let req = MissionOutput::SendRequest {
                to: GCS,
                seq: 2,
                mission_type: MissionType::Mission,
            };
            let MavMessage::MISSION_REQUEST_INT(d) = out_wire(&req) else {
                panic!("never the deprecated MISSION_REQUEST")
            };
            assert_eq!((d.seq, d.target_system, d.target_component), (2, 255, 190));
            for (r, t) in [
                (MissionResult::Accepted, MissionType::Mission),
                (MissionResult::Unsupported, MissionType::Fence),
                (MissionResult::InvalidParam7, MissionType::Rally),
                (MissionResult::Denied, MissionType::All),
            ] {
                let ack = MissionOutput::SendAck {
                    to: GCS,
                    result: r,
                    mission_type: t,
                };
                let MavMessage::MISSION_ACK(d) = out_wire(&ack) else {
                    panic!()
                };
                assert_eq!(mission_result_from(d.mavtype), r);
                assert_eq!(mission_type_from(d.mission_type), t, "mission_type echoed");
                assert_eq!((d.target_system, d.target_component), (255, 190));
            }
            let cur = MissionOutput::SendCurrent {
                seq: 1,
                total: 3,
                state: MissionRunState::Active,
            };
            let MavMessage::MISSION_CURRENT(d) = out_wire(&cur) else {
                panic!()
            };
            assert_eq!(
                (d.seq, d.total, d.mission_state),
                (1, 3, MissionState::MISSION_STATE_ACTIVE)
            );
            let MavMessage::MISSION_ITEM_REACHED(d) = wire(mission_item_reached(2), (1, 1)).msg
            else {
                panic!()
            };
            assert_eq!(d.seq, 2);
            assert_eq!(mission_to_gcs(&MissionOutput::Notice("x".into())), None);
            assert_eq!(mission_to_gcs(&MissionOutput::Stored(vec![])), None);
            // Every result code maps back to itself.
            for v in 0u8..16 {
                let r = [
                    MissionResult::Accepted,
                    MissionResult::Error,
                    MissionResult::UnsupportedFrame,
                    MissionResult::Unsupported,
                    MissionResult::NoSpace,
                    MissionResult::Invalid,
                    MissionResult::InvalidParam1,
                    MissionResult::InvalidParam2,
                    MissionResult::InvalidParam3,
                    MissionResult::InvalidParam4,
                    MissionResult::InvalidParam5X,
                    MissionResult::InvalidParam6Y,
                    MissionResult::InvalidParam7,
                    MissionResult::InvalidSequence,
                    MissionResult::Denied,
                    MissionResult::OperationCancelled,
                ][usize::from(v)];
                assert_eq!(mav_mission_result(r) as u8, v);
                assert_eq!(mission_result_from(mav_mission_result(r)), r);
            }
        }

        /// A whole upload and download through the wire and the state machine.
        #[test]
        fn upload_then_download_end_to_end() {
            let mut m = crate::mission::Mission::new(MissionConfig::default());
            m.set_origin(Some(LocalOrigin {
                lat_deg: 47.397_742,
                lon_deg: 8.545_594,
                alt_m: 488.0,
            }));
            let now = std::time::Duration::ZERO;
            let mut items = items();
            // Within 10 km of the origin (Sydney is refused as INVALID_PARAM5_X).
            items[2].frame = ItemFrame::Global {
                lat_deg: 47.40,
                lon_deg: 8.55,
                alt_m: 480.0,
                alt_ref: AltitudeRef::Amsl,
            };
            let mut out = m.handle(
                now,
                from_gcs(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                    count: items.len() as u16,
                    target_system: 1,
                    target_component: 1,
                    ..Default::default()
                }))
                .unwrap(),
            );
            for it in &items {
                let MavMessage::MISSION_REQUEST_INT(r) = out_wire(&out[0]) else {
                    panic!("{out:?}")
                };
                assert_eq!(r.seq, it.seq);
                let MavMessage::MISSION_ITEM_INT(mut d) = mission_item_int(
                    it,
                    false,
                    Peer {
                        system: 1,
                        component: 1,
                        link: 0,
                    },
                )
                .0
                else {
                    panic!()
                };
                d.target_component = 0;
                out = m.handle(now, from_gcs(MavMessage::MISSION_ITEM_INT(d)).unwrap());
            }
            let ack = out
                .iter()
                .find(|o| matches!(o, MissionOutput::SendAck { .. }))
                .unwrap();
            let MavMessage::MISSION_ACK(d) = out_wire(ack) else {
                panic!()
            };
            assert_eq!(d.mavtype, MavMissionResult::MAV_MISSION_ACCEPTED);
            assert_eq!(m.items().len(), 3);
            let out = m.handle(
                now,
                from_gcs(MavMessage::MISSION_REQUEST_LIST(Default::default())).unwrap(),
            );
            let MavMessage::MISSION_COUNT(c) = out_wire(&out[0]) else {
                panic!()
            };
            assert_eq!(c.count, 3);
        }
    }
}
