//! The only place MAVLink types meet the domain types of [`crate::types`] and
//! [`crate::mission`], one file per concern:
//!
//! | file | direction | messages |
//! |---|---|---|
//! | [`gcs`] | GCS -> core | COMMAND_*, SET_MODE, SET_POSITION_TARGET_LOCAL_NED, PARAM_*, TIMESYNC, MANUAL_CONTROL, ... |
//! | [`odometry`] | vehicle <-> core | ODOMETRY, LOCAL_POSITION_NED + ATTITUDE in; SET_ACTUATOR_CONTROL_TARGET out |
//! | [`telemetry`] | core -> GCS | HEARTBEAT, SYS_STATUS, estimate, target, STATUSTEXT, COMMAND_ACK, PARAM_VALUE, ... |
//! | [`mission`] | both | MISSION_* |
//! | [`record`] | log -> identification | ODOMETRY, SET_ACTUATOR_CONTROL_TARGET (MANUAL_CONTROL counted) |
//! | [`ardusub`] | vehicle <-> core | ArduSub as the vehicle: HEARTBEAT, STATUSTEXT, PARAM_VALUE, COMMAND_ACK in; MANUAL_CONTROL, COMMAND_LONG, GCS HEARTBEAT out |
//!
//! MAVLink floats are f32 and the domain uses f64; every other unit or frame change is commented
//! at the field that makes it. Every public name is re-exported here (`convert::from_gcs`), except
//! [`ardusub`]'s, used by its path.

use mavlink::dialects::common::PositionTargetTypemask;

use super::{OUR_COMPONENT_ID, OUR_SYSTEM_ID};

pub mod ardusub;
pub mod gcs;
pub mod mission;
pub mod odometry;
pub mod record;
pub mod telemetry;

pub use gcs::*;
pub use mission::*;
pub use odometry::*;
pub use record::*;
pub use telemetry::*;

/// True if a message addressed to (`system`, `component`) is for the daemon: our system or 0
/// (broadcast), our component or 0 (broadcast).
pub fn addressed_to_us(system: u8, component: u8) -> bool {
    system_is_us(system) && (component == OUR_COMPONENT_ID || component == 0)
}

/// True for our system id or 0 (broadcast), for messages addressed to a system only.
fn system_is_us(system: u8) -> bool {
    system == OUR_SYSTEM_ID || system == 0
}

/// The POSITION_TARGET_LOCAL_NED type-mask fields holdfast never controls (velocity,
/// acceleration, yaw rate): a setpoint must mark them ignored, and the echo always does.
const UNCONTROLLED_TARGET_FIELDS: PositionTargetTypemask =
    PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VX_IGNORE
        .union(PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VY_IGNORE)
        .union(PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VZ_IGNORE)
        .union(PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AX_IGNORE)
        .union(PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AY_IGNORE)
        .union(PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AZ_IGNORE)
        .union(PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE);

/// A frame from a GCS (system 255, component 190) carrying `msg`, for the tests of each file.
#[cfg(test)]
fn test_frame(msg: mavlink::dialects::common::MavMessage) -> super::codec::Frame {
    super::codec::Frame {
        version: super::codec::Version::V2,
        system_id: 255,
        component_id: 190,
        sequence: 0,
        signature: super::codec::Signature::Unsigned,
        msg,
    }
}
