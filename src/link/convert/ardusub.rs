//! ArduSub's side of the vehicle link (`--backend ardusub`), where holdfast is ArduSub's pilot.
//! In: HEARTBEAT (armed, mode), STATUSTEXT, PARAM_VALUE, COMMAND_ACK, and the odometry halves
//! LOCAL_POSITION_NED + ATTITUDE (through [`super::OdometryAssembler`]). Out: MANUAL_CONTROL
//! made from the thruster command by inverting ArduSub's mixer ([`StickMap`]), a GCS
//! HEARTBEAT, and the COMMAND_LONGs that arm, disarm, change mode and set message rates.

use mavlink::dialects::common::{
    COMMAND_LONG_DATA, HEARTBEAT_DATA, MANUAL_CONTROL_DATA, MavAutopilot, MavCmd, MavMessage,
    MavModeFlag, MavResult, MavSeverity, MavState, MavType, PARAM_REQUEST_READ_DATA,
};
use nalgebra::{DMatrix, DVector};

use crate::config::ArduSub;
use crate::link::codec::Frame;
use crate::types::{Severity, ThrusterCommand};

/// ArduSub's flight modes (HEARTBEAT custom_mode) that the backend uses or names.
pub mod mode {
    pub const ALT_HOLD: u32 = 2;
    pub const SURFACE: u32 = 9;
    pub const POSHOLD: u32 = 16;
    pub const MANUAL: u32 = 19;

    /// ArduSub's name for `custom_mode`, for messages.
    pub fn name(custom_mode: u32) -> String {
        match custom_mode {
            0 => "STABILIZE".into(),
            1 => "ACRO".into(),
            2 => "ALT_HOLD".into(),
            3 => "AUTO".into(),
            4 => "GUIDED".into(),
            7 => "CIRCLE".into(),
            9 => "SURFACE".into(),
            16 => "POSHOLD".into(),
            19 => "MANUAL".into(),
            20 => "MOTOR_DETECT".into(),
            21 => "SURFTRAK".into(),
            n => format!("mode {n}"),
        }
    }
}

/// `MAV_CMD_COMPONENT_ARM_DISARM` param 2 that skips ArduSub's pre-arm checks.
const FORCE_MAGIC: f32 = 21196.0;
/// MANUAL_CONTROL's stick range.
const STICK_FULL: f64 = 1000.0;

/// Thruster command -> MANUAL_CONTROL through ArduSub's mixer, inverted in least squares.
///
/// ArduSub turns a stick into motor outputs linearly (`motor_i = sum_k factor_ik * input_k`,
/// input = stick / 1000 x joystick gain) and a motor output into thrust as
/// `|output|^exponent`. holdfast's allocation gives each thruster's thrust as a share of its
/// maximum; the map takes that back to a motor output, then finds the four stick inputs whose
/// mix is nearest (pseudo-inverse of the factor table).
#[derive(Debug, Clone)]
pub struct StickMap {
    /// n x 4: ArduSub's factor table, [forward, lateral, throttle, yaw] inputs -> motor outputs.
    mix: DMatrix<f64>,
    /// 4 x n: motor outputs -> [forward, lateral, throttle, yaw] inputs.
    pinv: DMatrix<f64>,
    exponent: f64,
    deadband: f64,
    js_gain: f64,
    throttle_gain: f64,
}

/// The four stick inputs, each as ArduSub's normalized input (share of the motor range).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sticks {
    pub forward: f64,
    pub lateral: f64,
    pub throttle: f64,
    pub yaw: f64,
}

impl StickMap {
    pub fn new(cfg: &ArduSub) -> Result<StickMap, String> {
        let n = cfg.motors.len();
        let a = DMatrix::from_fn(n, 4, |i, k| cfg.motors[i][k]);
        let svd = a.clone().svd(false, false);
        let smallest = svd
            .singular_values
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min);
        if n < 4 || smallest < 1e-6 {
            return Err(
                "ardusub.motors cannot move all of forward, lateral, throttle and yaw (rank < 4)"
                    .into(),
            );
        }
        let pinv = a
            .clone()
            .pseudo_inverse(1e-9)
            .map_err(|e| format!("ardusub.motors: {e}"))?;
        Ok(StickMap {
            mix: a,
            pinv,
            exponent: cfg.thrust_exponent,
            deadband: cfg.motor_deadband,
            js_gain: cfg.js_gain,
            throttle_gain: cfg.throttle_gain,
        })
    }

    /// The stick inputs that give the command's thrusts (as near as the mixer allows).
    pub fn sticks(&self, cmd: &ThrusterCommand) -> Sticks {
        let n = self.pinv.ncols();
        let outputs = DVector::from_fn(n, |i, _| {
            let share = cmd.controls.get(i).map_or(0.0, |&c| f64::from(c));
            let share = if share.is_finite() {
                share.clamp(-1.0, 1.0)
            } else {
                0.0
            };
            share.signum() * share.abs().powf(1.0 / self.exponent)
        });
        let u = &self.pinv * outputs;
        Sticks {
            forward: u[0],
            lateral: u[1],
            throttle: u[2],
            yaw: u[3],
        }
    }

    /// MANUAL_CONTROL for `sticks`, addressed to `target`; each axis clipped to its range.
    pub fn manual_control(&self, sticks: &Sticks, target: u8) -> MavMessage {
        let axis = |input: f64| (input / self.js_gain * STICK_FULL).clamp(-STICK_FULL, STICK_FULL);
        // z is 0..1000 with 500 neutral, half the range per unit of (gain x throttle gain).
        let z = 500.0 + sticks.throttle / (self.js_gain * self.throttle_gain) * 500.0;
        MavMessage::MANUAL_CONTROL(MANUAL_CONTROL_DATA {
            target,
            x: axis(sticks.forward).round() as i16,
            y: axis(sticks.lateral).round() as i16,
            z: z.clamp(0.0, STICK_FULL).round() as i16,
            r: axis(sticks.yaw).round() as i16,
            ..Default::default()
        })
    }

    /// MANUAL_CONTROL for a thruster command.
    pub fn command(&self, cmd: &ThrusterCommand, target: u8) -> MavMessage {
        self.manual_control(&self.sticks(cmd), target)
    }

    /// The stick inputs ArduSub reads from a MANUAL_CONTROL (the inverse of [`Self::manual_control`]).
    pub fn inputs(&self, m: &MANUAL_CONTROL_DATA) -> Sticks {
        // ArduSub clips each RC override to 1100..1900 us: every input to [-1, 1].
        let axis = |stick: i16| (f64::from(stick) / STICK_FULL * self.js_gain).clamp(-1.0, 1.0);
        let throttle = (f64::from(m.z) - 500.0) / 500.0 * self.js_gain * self.throttle_gain;
        Sticks {
            forward: axis(m.x),
            lateral: axis(m.y),
            throttle: throttle.clamp(-1.0, 1.0),
            yaw: axis(m.r),
        }
    }

    /// What ArduSub's mixer and ESCs make of `sticks`: each thruster's thrust as a share of its
    /// maximum (the mix, clipped to the motor range, zero at or inside the ESC deadband, then
    /// `|output|^exponent`). ArduSub's forward/vertical coupling limit (`MOT_FV_CPLNG_K`, which
    /// acts only when forward and vertical demands together near full output) is left out.
    pub fn thrust_shares(&self, sticks: &Sticks, time_usec: u64) -> ThrusterCommand {
        let u = [sticks.forward, sticks.lateral, sticks.throttle, sticks.yaw];
        let mut cmd = ThrusterCommand {
            time_usec,
            controls: [0.0; 8],
            count: self.mix.nrows().min(8),
        };
        for (i, c) in cmd.controls.iter_mut().take(cmd.count).enumerate() {
            let out = (0..4)
                .map(|k| self.mix[(i, k)] * u[k])
                .sum::<f64>()
                .clamp(-1.0, 1.0);
            // The simulator's ESC gives nothing at or inside its deadzone (1475..=1525 us).
            let share = if out.abs() <= self.deadband {
                0.0
            } else {
                out.signum() * out.abs().powf(self.exponent)
            };
            *c = share as f32;
        }
        cmd
    }
}

/// Neutral sticks (z = 500): no thrust asked.
pub fn neutral(target: u8) -> MavMessage {
    MavMessage::MANUAL_CONTROL(MANUAL_CONTROL_DATA {
        target,
        z: 500,
        ..Default::default()
    })
}

/// A ground station's HEARTBEAT (MAV_TYPE_GCS): what holdfast sends ArduSub as its pilot.
pub fn gcs_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

fn command_long(target: (u8, u8), command: MavCmd, params: [f32; 7]) -> MavMessage {
    let [param1, param2, param3, param4, param5, param6, param7] = params;
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        target_system: target.0,
        target_component: target.1,
        command,
        confirmation: 0,
        param1,
        param2,
        param3,
        param4,
        param5,
        param6,
        param7,
    })
}

/// MAV_CMD_DO_SET_MODE to ArduSub's `custom_mode`.
pub fn set_mode(target: (u8, u8), custom_mode: u32) -> MavMessage {
    let flag = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32;
    command_long(
        target,
        MavCmd::MAV_CMD_DO_SET_MODE,
        [flag, custom_mode as f32, 0.0, 0.0, 0.0, 0.0, 0.0],
    )
}

/// MAV_CMD_COMPONENT_ARM_DISARM; `force` skips ArduSub's checks (used only to disarm).
pub fn arm(target: (u8, u8), armed: bool, force: bool) -> MavMessage {
    let p1 = if armed { 1.0 } else { 0.0 };
    let p2 = if force { FORCE_MAGIC } else { 0.0 };
    command_long(
        target,
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [p1, p2, 0.0, 0.0, 0.0, 0.0, 0.0],
    )
}

/// MAV_CMD_SET_MESSAGE_INTERVAL for message `id` every `interval_us`.
pub fn message_interval(target: (u8, u8), id: u32, interval_us: f32) -> MavMessage {
    command_long(
        target,
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [id as f32, interval_us, 0.0, 0.0, 0.0, 0.0, 0.0],
    )
}

/// PARAM_REQUEST_READ of `name` (at most 16 characters).
pub fn param_request(target: (u8, u8), name: &str) -> MavMessage {
    let mut param_id = [0u8; 16];
    for (d, s) in param_id.iter_mut().zip(name.bytes()) {
        *d = s;
    }
    MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        target_system: target.0,
        target_component: target.1,
        param_id: param_id.into(),
        param_index: -1,
    })
}

/// A frame from ArduSub, as the backend uses it.
#[derive(Debug, Clone, PartialEq)]
pub enum FromArduSub {
    /// The autopilot's HEARTBEAT (a submarine running ArduPilot).
    Heartbeat {
        armed: bool,
        custom_mode: u32,
    },
    StatusText {
        severity: Severity,
        text: String,
    },
    Param {
        name: String,
        value: f32,
    },
    CommandAck {
        command: u16,
        accepted: bool,
        result: String,
    },
    /// LOCAL_POSITION_NED or ATTITUDE (its boot time, to notice a reboot).
    OdometryHalf {
        time_boot_ms: u32,
    },
    Other,
}

/// Classifies a frame on the ArduSub link.
pub fn from_ardusub(frame: &Frame) -> FromArduSub {
    match &frame.msg {
        MavMessage::HEARTBEAT(h)
            if h.mavtype == MavType::MAV_TYPE_SUBMARINE
                && h.autopilot == MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA =>
        {
            FromArduSub::Heartbeat {
                armed: h
                    .base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
                custom_mode: h.custom_mode,
            }
        }
        MavMessage::STATUSTEXT(s) => FromArduSub::StatusText {
            severity: severity(s.severity),
            text: c_string(s.text.as_ref()),
        },
        MavMessage::PARAM_VALUE(p) => FromArduSub::Param {
            name: c_string(p.param_id.as_ref()),
            value: p.param_value,
        },
        MavMessage::COMMAND_ACK(a) => FromArduSub::CommandAck {
            command: a.command as u16,
            accepted: matches!(
                a.result,
                MavResult::MAV_RESULT_ACCEPTED | MavResult::MAV_RESULT_IN_PROGRESS
            ),
            result: format!("{:?}", a.result)
                .trim_start_matches("MAV_RESULT_")
                .to_string(),
        },
        MavMessage::LOCAL_POSITION_NED(d) => FromArduSub::OdometryHalf {
            time_boot_ms: d.time_boot_ms,
        },
        MavMessage::ATTITUDE(d) => FromArduSub::OdometryHalf {
            time_boot_ms: d.time_boot_ms,
        },
        _ => FromArduSub::Other,
    }
}

fn c_string(bytes: &[u8]) -> String {
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

fn severity(s: MavSeverity) -> Severity {
    match s {
        MavSeverity::MAV_SEVERITY_EMERGENCY => Severity::Emergency,
        MavSeverity::MAV_SEVERITY_ALERT => Severity::Alert,
        MavSeverity::MAV_SEVERITY_CRITICAL => Severity::Critical,
        MavSeverity::MAV_SEVERITY_ERROR => Severity::Error,
        MavSeverity::MAV_SEVERITY_WARNING => Severity::Warning,
        MavSeverity::MAV_SEVERITY_NOTICE => Severity::Notice,
        MavSeverity::MAV_SEVERITY_INFO => Severity::Info,
        MavSeverity::MAV_SEVERITY_DEBUG => Severity::Debug,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// ArduSub's vectored frame (AP_Motors6DOF, SUB_FRAME_VECTORED): [forward, lateral, throttle, yaw].
    fn vectored() -> ArduSub {
        ArduSub {
            gcs_sysid: 255,
            js_gain: 0.5,
            throttle_gain: 1.0,
            thrust_exponent: 2.0,
            motor_deadband: 0.0625,
            frame_config: Some(1),
            motors: vec![
                [-1.0, 1.0, 0.0, 1.0],
                [-1.0, -1.0, 0.0, -1.0],
                [1.0, 1.0, 0.0, -1.0],
                [1.0, -1.0, 0.0, 1.0],
                [0.0, 0.0, -1.0, 0.0],
                [0.0, 0.0, -1.0, 0.0],
            ],
            connect_timeout_s: 5.0,
        }
    }

    fn cmd(controls: &[f32]) -> ThrusterCommand {
        let mut c = ThrusterCommand {
            time_usec: 0,
            controls: [0.0; 8],
            count: controls.len(),
        };
        c.controls[..controls.len()].copy_from_slice(controls);
        c
    }

    /// The thrust shares ArduSub makes of `s`, as `f32` controls.
    fn forward_model(map: &StickMap, s: &Sticks) -> Vec<f32> {
        let c = map.thrust_shares(s, 0);
        c.controls[..c.count].to_vec()
    }

    #[test]
    fn a_command_in_the_mixers_range_comes_back_through_the_ardusub_mix() {
        let cfg = vectored();
        let map = StickMap::new(&cfg).expect("vectored frame has rank 4");
        let want = Sticks {
            forward: 0.3,
            lateral: -0.1,
            throttle: 0.2,
            yaw: 0.05,
        };
        let got = map.sticks(&cmd(&forward_model(&map, &want)));
        for (g, w) in [
            (got.forward, want.forward),
            (got.lateral, want.lateral),
            (got.throttle, want.throttle),
            (got.yaw, want.yaw),
        ] {
            // The mix of one axis alone is exact; the quadratic makes mixes near, not equal.
            assert!((g - w).abs() < 0.06, "{got:?} vs {want:?}");
        }
        let single = Sticks {
            forward: 0.4,
            lateral: 0.0,
            throttle: 0.0,
            yaw: 0.0,
        };
        let got = map.sticks(&cmd(&forward_model(&map, &single)));
        assert!(
            (got.forward - 0.4).abs() < 1e-6 && got.lateral.abs() < 1e-6,
            "{got:?}"
        );
    }

    #[test]
    fn sticks_scale_with_the_joystick_gain_and_clip_at_full_stick() {
        let map = StickMap::new(&vectored()).expect("rank 4");
        let s = Sticks {
            forward: 0.25,
            lateral: -2.0,
            throttle: 0.25,
            yaw: 0.0,
        };
        let MavMessage::MANUAL_CONTROL(m) = map.manual_control(&s, 1) else {
            panic!("MANUAL_CONTROL")
        };
        // 0.25 of the motor range at gain 0.5 is half a stick.
        assert_eq!((m.x, m.y, m.z, m.r, m.target), (500, -1000, 750, 0, 1));
        let MavMessage::MANUAL_CONTROL(n) = map.command(&cmd(&[0.0; 6]), 1) else {
            panic!("MANUAL_CONTROL")
        };
        assert_eq!(
            (n.x, n.y, n.z, n.r),
            (0, 0, 500, 0),
            "zero thrust is neutral"
        );
        let MavMessage::MANUAL_CONTROL(f) = map.command(&cmd(&[f32::NAN; 6]), 1) else {
            panic!("MANUAL_CONTROL")
        };
        assert_eq!(
            (f.x, f.y, f.z, f.r),
            (0, 0, 500, 0),
            "non-finite is no thrust"
        );
    }

    #[test]
    fn a_manual_control_is_read_back_as_its_inputs_and_thrust_with_the_esc_deadband() {
        let map = StickMap::new(&vectored()).expect("rank 4");
        let s = Sticks {
            forward: 0.25,
            lateral: -0.1,
            throttle: 0.2,
            yaw: 0.05,
        };
        let MavMessage::MANUAL_CONTROL(m) = map.manual_control(&s, 1) else {
            panic!("MANUAL_CONTROL")
        };
        let back = map.inputs(&m);
        for (g, w) in [
            (back.forward, s.forward),
            (back.lateral, s.lateral),
            (back.throttle, s.throttle),
            (back.yaw, s.yaw),
        ] {
            assert!((g - w).abs() < 1e-3, "{back:?} vs {s:?}"); // one stick count
        }
        // M1 = -forward + lateral + yaw = -0.3: share -0.09; M5 = -throttle = -0.2: -0.04.
        let c = map.thrust_shares(&back, 7);
        assert_eq!((c.count, c.time_usec), (6, 7));
        assert!((f64::from(c.controls[0]) + 0.09).abs() < 1e-3, "{c:?}");
        assert!((f64::from(c.controls[4]) + 0.04).abs() < 1e-3, "{c:?}");
        // Outputs inside the deadband (0.0625) give no thrust; full sticks clip at the motor range.
        let small = Sticks {
            forward: 0.05,
            lateral: 0.0,
            throttle: 0.0,
            yaw: 0.0,
        };
        assert!(
            map.thrust_shares(&small, 0)
                .controls
                .iter()
                .all(|&u| u == 0.0)
        );
        let full = Sticks {
            forward: 1.0,
            lateral: 1.0,
            throttle: 0.0,
            yaw: 0.0,
        };
        let c = map.thrust_shares(&full, 0);
        assert_eq!((c.controls[2], c.controls[3]), (1.0, 0.0)); // M3 = 1 + 1 clipped, M4 = 1 - 1
    }

    #[test]
    fn a_motor_table_that_cannot_yaw_is_refused() {
        let mut cfg = vectored();
        for row in &mut cfg.motors {
            row[3] = 0.0;
        }
        let e = StickMap::new(&cfg).expect_err("no yaw column");
        assert!(e.contains("rank"), "{e}");
    }
}
