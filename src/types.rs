//! Domain types exchanged between the link layer and the core.
//!
//! SI units, NED (north-east-down) world frame and FRD (forward-right-down) body frame, named in
//! the fields. Nothing here names a MAVLink type: `link::convert` maps between the two.

use nalgebra::Vector3;

/// One vehicle state sample (pose in the local NED frame, twist in the body FRD frame).
#[derive(Debug, Clone, PartialEq)]
pub struct Odometry {
    /// Sample time stamp chosen by the vehicle side, echoed in the answering [`ThrusterCommand`].
    pub time_usec: u64,
    pub position_ned_m: Vector3<f64>,
    pub roll_rad: f64,
    pub pitch_rad: f64,
    pub yaw_rad: f64,
    /// Linear velocity [u, v, w] in the body FRD frame.
    pub velocity_body_mps: Vector3<f64>,
    /// Angular rates [p, q, r] in the body FRD frame.
    pub rates_body_radps: Vector3<f64>,
    /// Diagonal position variance [var x, var y, var z]; `None` when the sender gave none.
    pub position_variance_m2: Option<Vector3<f64>>,
    pub yaw_variance_rad2: Option<f64>,
    /// Diagonal body velocity variance, m²/s².
    pub velocity_variance: Option<Vector3<f64>>,
}

/// Normalized thruster commands, one per thruster in config order, each in [-1, 1].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThrusterCommand {
    /// The `time_usec` of the odometry sample this command answers.
    pub time_usec: u64,
    /// `controls[i]` = thrust of thruster i as a fraction of its max; unused slots are zero.
    pub controls: [f32; 8],
    /// Number of meaningful entries in `controls`.
    pub count: usize,
}

/// Something the vehicle's own autopilot reported or did (`--backend ardusub`): passed to the
/// ground stations as a STATUSTEXT; `disarm` when holdfast must stop steering (the vehicle
/// disarmed itself, was taken over in another mode, or rebooted).
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleEvent {
    pub severity: Severity,
    pub text: String,
    pub disarm: bool,
}

/// Flight modes; the numbers are ArduSub's `custom_mode` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Mode {
    Manual,
    Guided,
    Auto,
    PosHold,
    Surface,
}

impl Mode {
    pub const ALL: [Mode; 5] = [
        Mode::Manual,
        Mode::Guided,
        Mode::Auto,
        Mode::PosHold,
        Mode::Surface,
    ];

    /// The mode with ArduSub custom_mode number `n`, if it is one of ours.
    pub fn from_custom_mode(n: u32) -> Option<Mode> {
        Mode::ALL.into_iter().find(|m| m.custom_mode() == n)
    }

    /// ArduSub custom_mode number.
    pub fn custom_mode(self) -> u32 {
        match self {
            Mode::Manual => 19,
            Mode::Guided => 4,
            Mode::Auto => 3,
            Mode::PosHold => 16,
            Mode::Surface => 9,
        }
    }

    /// Upper-case name as ArduSub and pymavlink spell it.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Manual => "MANUAL",
            Mode::Guided => "GUIDED",
            Mode::Auto => "AUTO",
            Mode::PosHold => "POSHOLD",
            Mode::Surface => "SURFACE",
        }
    }

    /// Modes that close a position loop and so need a valid estimate.
    pub fn needs_estimate(self) -> bool {
        matches!(self, Mode::PosHold | Mode::Guided | Mode::Auto)
    }
}

/// A position/yaw setpoint in the local NED frame; `None` = that axis is ignored.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setpoint {
    /// [north, east, down] in metres.
    pub position_ned_m: [Option<f64>; 3],
    pub yaw_rad: Option<f64>,
}

/// How a parameter is addressed in a read request.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ParamRef {
    Name(String),
    Index(u16),
}

/// Why a well-formed request cannot be acted on (the core reports it, e.g. STATUSTEXT or ACK).
#[derive(Debug, Clone, PartialEq)]
pub enum Rejection {
    /// Setpoint in a coordinate frame other than local NED (the raw frame number).
    UnsupportedFrame { frame: u32 },
    /// A field that is used was NaN or infinite.
    NonFinite { field: &'static str },
    /// DO_SET_MODE without MAV_MODE_FLAG_CUSTOM_MODE_ENABLED in param1.
    CustomModeFlagMissing { base_mode: u32 },
    /// ARM_DISARM param1 neither 0 nor 1.
    InvalidArmParam { param1: f32 },
    /// Setpoint asks for velocity/acceleration/yaw-rate control, which is not supported.
    UnsupportedTypeMask { type_mask: u16 },
}

/// What a ground station asks of the core.
#[derive(Debug, Clone, PartialEq)]
pub enum GcsRequest {
    Arm {
        force: bool,
    },
    Disarm {
        force: bool,
    },
    SetMode(Mode),
    /// A mode change to a custom_mode number we do not implement.
    SetModeUnknown {
        custom_mode: u32,
    },
    SetPositionTarget(Setpoint),
    ParamSet {
        name: String,
        value: f32,
    },
    ParamRequestRead(ParamRef),
    ParamRequestList,
    /// Any other command (long or int form); the core answers it, typically UNSUPPORTED.
    Command {
        id: u16,
        params: [f32; 7],
        confirmation: u8,
    },
    Heartbeat {
        system: u8,
        component: u8,
        /// MAVLink protocol version the peer spoke: 1 or 2.
        version: u8,
    },
    /// Joystick axes in [-1000, 1000] (z in [0, 1000] by convention) and button bits.
    ManualControl {
        x: i16,
        y: i16,
        z: i16,
        r: i16,
        buttons: u16,
    },
    /// TIMESYNC request (tc1 == 0): echo ts1 with our time in tc1.
    Timesync {
        tc1: i64,
        ts1: i64,
    },
    /// SET_GPS_GLOBAL_ORIGIN: the geodetic point the local NED frame is anchored at.
    SetGlobalOrigin(GlobalOrigin),
    /// REQUEST_DATA_STREAM (legacy ArduPilot streams): `stream_id` MAV_DATA_STREAM,
    /// `rate_hz` 0 or `start` false = stop.
    RequestDataStream {
        stream_id: u8,
        rate_hz: u16,
        start: bool,
    },
    /// Addressed to us and understood, but not acceptable.
    Rejected(Rejection),
}

/// The geodetic anchor of the local NED frame (WGS-84 degrees, metres above MSL), with its
/// flat-earth conversions.
pub type GlobalOrigin = crate::mission::LocalOrigin;

/// STATUSTEXT severity, most severe first (the numeric order of the protocol).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Severity {
    Emergency,
    Alert,
    Critical,
    Error,
    Warning,
    Notice,
    Info,
    Debug,
}

/// Outcome of a command, mirroring the protocol's command result codes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommandResult {
    Accepted,
    TemporarilyRejected,
    Denied,
    Unsupported,
    Failed,
    InProgress,
}

/// Coarse system state reported in HEARTBEAT.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SystemStatus {
    Standby,
    Active,
    Critical,
    Emergency,
}

/// What HEARTBEAT and SYS_STATUS report.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleStatus {
    pub armed: bool,
    pub mode: Mode,
    pub system_status: SystemStatus,
    /// Corrupt frames received on all links.
    pub errors_comm: u16,
    /// Share of received frames dropped as corrupt, in 1/100 % (0..=10000).
    pub drop_rate_comm_centipercent: u16,
}

/// The estimate as sent to the GCS (LOCAL_POSITION_NED + ATTITUDE).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimateTelemetry {
    pub time_boot_ms: u32,
    pub position_ned_m: Vector3<f64>,
    pub velocity_ned_mps: Vector3<f64>,
    pub roll_rad: f64,
    pub pitch_rad: f64,
    pub yaw_rad: f64,
    /// Body FRD angular rates [p, q, r].
    pub rates_body_radps: Vector3<f64>,
}

/// The active setpoint as echoed to the GCS (POSITION_TARGET_LOCAL_NED).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetTelemetry {
    pub time_boot_ms: u32,
    /// [north, east, down]; `None` = that axis is not controlled.
    pub position_ned_m: [Option<f64>; 3],
    pub yaw_rad: Option<f64>,
}

/// One message the core wants a ground station to get; `link::convert::to_gcs` turns it into
/// MAVLink.
#[derive(Debug, Clone, PartialEq)]
pub enum GcsOut {
    Heartbeat(VehicleStatus),
    SysStatus(VehicleStatus),
    /// LOCAL_POSITION_NED and ATTITUDE of the estimate.
    Estimate(EstimateTelemetry),
    /// POSITION_TARGET_LOCAL_NED of the active target.
    Target(TargetTelemetry),
    StatusText {
        severity: Severity,
        text: String,
    },
    CommandAck {
        command: u16,
        result: CommandResult,
        target_system: u8,
        target_component: u8,
    },
    ParamValue {
        name: String,
        value: f32,
        index: u16,
        count: u16,
    },
    /// AUTOPILOT_VERSION with our capabilities (MAVLink 2, COMMAND_INT, ...).
    AutopilotVersion,
    /// HOME_POSITION: home in the local frame (and geodetic when the origin is known).
    HomePosition {
        origin: Option<GlobalOrigin>,
        position_ned_m: Vector3<f64>,
        yaw_rad: f64,
        time_usec: u64,
    },
    /// GPS_GLOBAL_ORIGIN.
    GlobalOrigin(GlobalOrigin),
    /// TIMESYNC reply.
    Timesync {
        tc1: i64,
        ts1: i64,
    },
    /// SYSTEM_TIME: wall clock (Unix µs, 0 if unknown) and vehicle time.
    SystemTime {
        time_unix_usec: u64,
        time_boot_ms: u32,
    },
    /// NAMED_VALUE_FLOAT (name at most 10 characters).
    NamedFloat {
        name: &'static str,
        value: f32,
        time_boot_ms: u32,
    },
    /// AVAILABLE_MODES entry `index` (1-based) of `count`.
    AvailableMode {
        index: u8,
        count: u8,
        mode: Mode,
    },
    /// CURRENT_MODE.
    CurrentMode(Mode),
    /// MESSAGE_INTERVAL: the interval now in force for a message (-1 = off, 0 = default).
    MessageInterval {
        message_id: u16,
        interval_us: i32,
    },
    /// A broadcast mission-protocol message (MISSION_CURRENT).
    Mission(crate::mission::MissionOutput),
    /// MISSION_ITEM_REACHED.
    MissionReached {
        seq: u16,
    },
}
