//! The vehicle link: ODOMETRY, or LOCAL_POSITION_NED + ATTITUDE paired, in as [`Odometry`];
//! the thruster command out as SET_ACTUATOR_CONTROL_TARGET.

use mavlink::dialects::common::{
    ATTITUDE_DATA, LOCAL_POSITION_NED_DATA, MavFrame, MavMessage, ODOMETRY_DATA,
    SET_ACTUATOR_CONTROL_TARGET_DATA,
};
use nalgebra::{Quaternion, Rotation3, UnitQuaternion, Vector3};

use crate::link::codec::Frame;
use crate::types::{Odometry, ThrusterCommand};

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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::convert::test_frame as frame;
    use mavlink::dialects::common::*;
    use std::f64::consts::FRAC_PI_2;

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
