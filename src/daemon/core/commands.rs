//! Requests from the ground stations: arming, modes, setpoints, manual control, COMMAND_*
//! (REQUEST_MESSAGE, SET_MESSAGE_INTERVAL, ...), data streams, the global origin.

use std::time::Instant;

use super::params::param_out;
use super::{Core, Outputs, Route, Sender};
use crate::config::Dof;
use crate::link::LinkStats;
use crate::supervisor::{Decision, Event};
use crate::types::{CommandResult, GcsOut, GcsRequest, ParamRef, Rejection, Severity};

/// MAV_CMD numbers the core answers itself.
mod cmd {
    pub const DO_SET_MODE: u16 = 176;
    pub const GET_HOME_POSITION: u16 = 410;
    pub const DO_SET_MISSION_CURRENT: u16 = 224;
    pub const SET_MESSAGE_INTERVAL: u16 = 511;
    pub const COMPONENT_ARM_DISARM: u16 = 400;
    pub const REQUEST_MESSAGE: u16 = 512;
    pub const REQUEST_AUTOPILOT_CAPABILITIES: u16 = 520;
}

/// MAVLink message ids accepted by MAV_CMD_REQUEST_MESSAGE.
mod msg_id {
    pub const HEARTBEAT: f32 = 0.0;
    pub const SYS_STATUS: f32 = 1.0;
    pub const AUTOPILOT_VERSION: f32 = 148.0;
    pub const GPS_GLOBAL_ORIGIN: f32 = 49.0;
    pub const HOME_POSITION: f32 = 242.0;
    pub const AVAILABLE_MODES: f32 = 435.0;
    pub const CURRENT_MODE: f32 = 436.0;
}

/// Messages whose rate a GCS may set (SET_MESSAGE_INTERVAL, REQUEST_DATA_STREAM): the ones the
/// tick streams (HEARTBEAT stays at 1 Hz). Rates above the 10 Hz tick are served at 10 Hz.
pub const STREAMED: &[u32] = &[1, 2, 30, 32, 85, 251, 436];

/// REQUEST_DATA_STREAM stream id -> the streamed messages it covers (ArduPilot's grouping).
fn stream_messages(stream_id: u8) -> &'static [u32] {
    match stream_id {
        0 => &[1, 2, 30, 32, 85, 251],
        2 => &[1, 2],
        6 => &[32, 85],
        10 => &[30],
        11 | 12 => &[251],
        _ => &[],
    }
}

impl Core {
    /// A request from a ground station. `ack` is the command number that must be answered
    /// with exactly one COMMAND_ACK (None for plain messages such as PARAM_SET).
    pub fn on_gcs(
        &mut self,
        now: Instant,
        sender: Sender,
        req: GcsRequest,
        ack: Option<u16>,
    ) -> Outputs {
        let t = self.t(now);
        let mut o = Outputs::default();
        self.gcs_heard(now, &mut o.out);
        let acker = |o: &mut Outputs, command: u16, result: CommandResult| {
            o.out.push((
                Route::Sender,
                GcsOut::CommandAck {
                    command,
                    result,
                    target_system: sender.system,
                    target_component: sender.component,
                },
            ));
        };
        match req {
            GcsRequest::Heartbeat { .. } => {}
            GcsRequest::Arm { force } => {
                let was_armed = self.supervisor.armed();
                let d = self.supervisor.request_arm(t, force);
                if !was_armed && self.supervisor.armed() && self.filter.is_initialized() {
                    self.home = Some(self.filter.pose_ned());
                }
                self.decision(&mut o, &d);
                acker(&mut o, ack.unwrap_or(cmd::COMPONENT_ARM_DISARM), d.result);
            }
            GcsRequest::Disarm { force } => {
                let d = self.supervisor.request_disarm(t, force);
                self.decision(&mut o, &d);
                acker(&mut o, ack.unwrap_or(cmd::COMPONENT_ARM_DISARM), d.result);
                if !self.supervisor.armed() {
                    o.command = Some(self.zero_command());
                }
            }
            GcsRequest::SetMode(mode) => {
                let d = self.supervisor.request_mode(t, mode.custom_mode());
                self.decision(&mut o, &d);
                acker(&mut o, ack.unwrap_or(cmd::DO_SET_MODE), d.result);
            }
            GcsRequest::SetModeUnknown { custom_mode } => {
                let d = self.supervisor.request_mode(t, custom_mode);
                self.decision(&mut o, &d);
                acker(&mut o, ack.unwrap_or(cmd::DO_SET_MODE), d.result);
            }
            GcsRequest::SetPositionTarget(sp) => {
                let d = self.supervisor.setpoint_received(t);
                if d.result == CommandResult::Accepted {
                    self.setpoint = Some(sp);
                    tracing::info!("setpoint {:?} yaw {:?}", sp.position_ned_m, sp.yaw_rad);
                }
                self.decision(&mut o, &d);
            }
            GcsRequest::ParamSet { name, value } => self.param_set(&mut o, &name, value),
            GcsRequest::ParamRequestRead(r) => {
                let entry = match r {
                    ParamRef::Index(i) => self.params.get(i),
                    ParamRef::Name(n) => self.params.get_by_name(&n),
                };
                if let Some(e) = entry {
                    o.out.push((Route::Sender, param_out(&e)));
                }
            }
            GcsRequest::ParamRequestList => {
                for e in self.params.entries() {
                    o.out.push((Route::Sender, param_out(&e)));
                }
            }
            GcsRequest::Command { id, params, .. } => {
                // The ACK goes first, then the message asked for (as ArduPilot does).
                let (result, reply) = match id {
                    cmd::REQUEST_AUTOPILOT_CAPABILITIES => (
                        CommandResult::Accepted,
                        Some(vec![GcsOut::AutopilotVersion]),
                    ),
                    cmd::REQUEST_MESSAGE => {
                        let which = params[0];
                        let status = self.status(&LinkStats::default());
                        if which == msg_id::AUTOPILOT_VERSION {
                            (
                                CommandResult::Accepted,
                                Some(vec![GcsOut::AutopilotVersion]),
                            )
                        } else if which == msg_id::HEARTBEAT {
                            (
                                CommandResult::Accepted,
                                Some(vec![GcsOut::Heartbeat(status)]),
                            )
                        } else if which == msg_id::SYS_STATUS {
                            (
                                CommandResult::Accepted,
                                Some(vec![GcsOut::SysStatus(status)]),
                            )
                        } else if which == msg_id::HOME_POSITION {
                            match self.home_out() {
                                Some(h) => (CommandResult::Accepted, Some(vec![h])),
                                None => (CommandResult::TemporarilyRejected, None),
                            }
                        } else if which == msg_id::GPS_GLOBAL_ORIGIN {
                            match self.origin {
                                Some(g) => {
                                    (CommandResult::Accepted, Some(vec![GcsOut::GlobalOrigin(g)]))
                                }
                                None => (CommandResult::Failed, None),
                            }
                        } else if which == msg_id::AVAILABLE_MODES {
                            (CommandResult::Accepted, Some(available_modes(params[1])))
                        } else if which == msg_id::CURRENT_MODE {
                            (
                                CommandResult::Accepted,
                                Some(vec![GcsOut::CurrentMode(self.supervisor.mode())]),
                            )
                        } else {
                            (CommandResult::Unsupported, None)
                        }
                    }
                    cmd::DO_SET_MISSION_CURRENT => {
                        match crate::link::convert::set_mission_current_seq(id, &params)
                            .map(|seq| self.mission.set_current(seq))
                        {
                            Some(Ok(())) => (
                                CommandResult::Accepted,
                                Some(vec![GcsOut::Mission(self.mission.current_status())]),
                            ),
                            _ => (CommandResult::Denied, None),
                        }
                    }
                    cmd::GET_HOME_POSITION => match self.home_out() {
                        Some(h) => (CommandResult::Accepted, Some(vec![h])),
                        None => (CommandResult::TemporarilyRejected, None),
                    },
                    cmd::SET_MESSAGE_INTERVAL => {
                        let id = params[0];
                        let interval = params[1];
                        let known = id.fract() == 0.0 && STREAMED.contains(&(id as u32));
                        if known && interval.is_finite() && interval >= -1.0 {
                            o.intervals.push((id as u32, interval as i64));
                            (
                                CommandResult::Accepted,
                                Some(vec![GcsOut::MessageInterval {
                                    message_id: id as u16,
                                    interval_us: interval as i32,
                                }]),
                            )
                        } else {
                            (CommandResult::Unsupported, None)
                        }
                    }
                    _ => (CommandResult::Unsupported, None),
                };
                if result == CommandResult::Unsupported {
                    tracing::debug!("command {id} unsupported");
                }
                acker(&mut o, ack.unwrap_or(id), result);
                for reply in reply.into_iter().flatten() {
                    o.out.push((Route::Sender, reply));
                }
            }
            GcsRequest::ManualControl { x, y, z, r, .. } => {
                // Axes are [-1000, 1000]; z (throttle) is [0, 1000] with 500 = neutral, as
                // ArduSub reads it for heave.
                let s = |v: i16| (f64::from(v) / 1000.0).clamp(-1.0, 1.0);
                let heave = ((f64::from(z) - 500.0) / 500.0).clamp(-1.0, 1.0);
                self.manual = Some((now, [s(x), s(y), heave, s(r)]));
            }
            GcsRequest::Timesync { ts1, .. } => {
                // tc1 = our monotonic time in ns (MAVLink timesync protocol).
                let tc1 = i64::try_from(t.as_nanos()).unwrap_or(i64::MAX);
                o.out.push((Route::Sender, GcsOut::Timesync { tc1, ts1 }));
            }
            GcsRequest::SetGlobalOrigin(origin) => {
                tracing::info!(
                    "global origin set: {:.7}, {:.7}, {:.1} m",
                    origin.lat_deg,
                    origin.lon_deg,
                    origin.alt_m
                );
                self.origin = Some(origin);
                self.mission.set_origin(Some(origin));
                self.mission_dirty = true;
                o.out.push((Route::All, GcsOut::GlobalOrigin(origin)));
                if let Some(h) = self.home_out() {
                    o.out.push((Route::All, h));
                }
            }
            GcsRequest::RequestDataStream {
                stream_id,
                rate_hz,
                start,
            } => {
                let interval = if !start || rate_hz == 0 {
                    -1
                } else {
                    1_000_000 / i64::from(rate_hz)
                };
                for id in stream_messages(stream_id) {
                    o.intervals.push((*id, interval));
                }
            }
            GcsRequest::Rejected(rej) => {
                let text = rejection_text(&rej);
                o.out.push((
                    Route::All,
                    GcsOut::StatusText {
                        severity: Severity::Warning,
                        text: text.clone(),
                    },
                ));
                tracing::info!("refused a GCS request: {text}");
                if let Some(command) = ack {
                    acker(&mut o, command, CommandResult::Denied);
                }
            }
        }
        o
    }

    pub(super) fn decision(&mut self, o: &mut Outputs, d: &Decision) {
        if let Some(text) = &d.text {
            tracing::info!("{text}");
            o.out.push((
                Route::All,
                GcsOut::StatusText {
                    severity: d.severity,
                    text: text.clone(),
                },
            ));
        }
        for e in &d.events {
            tracing::info!("{}", e.text());
            o.out.push((Route::All, event_text(e)));
        }
        if !d.events.is_empty() {
            o.out.push((
                Route::All,
                GcsOut::Heartbeat(self.status(&LinkStats::default())),
            ));
        }
    }

    /// HOME_POSITION for the GCS, once there is a home.
    pub(super) fn home_out(&self) -> Option<GcsOut> {
        let home = self.home.as_ref()?;
        let mut p = nalgebra::Vector3::zeros();
        let mut yaw = 0.0;
        for (i, d) in self.dofs.iter().enumerate() {
            match d {
                Dof::X => p.x = home[i],
                Dof::Y => p.y = home[i],
                Dof::Z => p.z = home[i],
                Dof::Yaw => yaw = home[i],
                Dof::Roll | Dof::Pitch => {}
            }
        }
        Some(GcsOut::HomePosition {
            origin: self.origin,
            position_ned_m: p,
            yaw_rad: yaw,
            time_usec: self.last_time_usec,
        })
    }
}

/// AVAILABLE_MODES: all modes (`which` = 0) or the one with 1-based index `which`.
fn available_modes(which: f32) -> Vec<GcsOut> {
    let modes = crate::types::Mode::ALL;
    let count = modes.len() as u8;
    modes
        .iter()
        .enumerate()
        .map(|(i, m)| (i as u8 + 1, *m))
        .filter(|(i, _)| which == 0.0 || f32::from(*i) == which)
        .map(|(index, mode)| GcsOut::AvailableMode { index, count, mode })
        .collect()
}

fn rejection_text(r: &Rejection) -> String {
    match r {
        Rejection::UnsupportedFrame { frame } => {
            format!("Setpoint refused: frame {frame}, use LOCAL_NED (1)")
        }
        Rejection::NonFinite { field } => format!("Refused: {field} is not finite"),
        Rejection::CustomModeFlagMissing { base_mode } => {
            format!("Mode refused: base_mode {base_mode} lacks CUSTOM_MODE")
        }
        Rejection::InvalidArmParam { param1 } => format!("Arm refused: param1 {param1} not 0/1"),
        Rejection::UnsupportedTypeMask { type_mask } => {
            format!("Setpoint refused: type_mask {type_mask}, position+yaw only")
        }
    }
}

pub(super) fn event_text(e: &Event) -> GcsOut {
    GcsOut::StatusText {
        severity: e.severity(),
        text: e.text(),
    }
}
