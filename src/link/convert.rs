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

/// AUTOPILOT_VERSION: MAVLink 2 (QGC falls back to v1 without it), COMMAND_INT,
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
            let (lat, lon) = crate::types::ned_to_geodetic(o, p.x, p.y);
            (
                deg_e7(lat),
                deg_e7(lon),
                ((o.alt_m - p.z) * 1e3).round() as i32,
            )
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
