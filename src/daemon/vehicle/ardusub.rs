//! holdfast as ArduSub's pilot (`--backend ardusub`): which ArduSub state holdfast wants,
//! the requests that get it there, and what it does when ArduSub goes its own way.
//!
//! holdfast armed steers ArduSub in MANUAL with MANUAL_CONTROL (ArduSub's own stabilisation
//! off, so the two loops do not fight); holdfast's SURFACE asks ArduSub's SURFACE; holdfast
//! disarmed disarms ArduSub; holdfast stopping leaves ArduSub in ALT_HOLD with neutral sticks
//! (depth held, a pilot can take over). Once ArduSub confirmed a state, any other state it
//! reports is a takeover (its failsafe, another pilot, a reboot): holdfast disarms itself,
//! says why, and sends ArduSub nothing more until it is armed again.

use std::time::{Duration, Instant};

use mavlink::dialects::common::MavMessage;

use crate::link::convert::ardusub::{self as wire, FromArduSub, StickMap, mode};
use crate::types::{Mode, Severity, ThrusterCommand, VehicleEvent, VehicleStatus};

/// A request ArduSub has not confirmed is sent again after this long.
const RETRY_PERIOD: Duration = Duration::from_millis(1500);
/// Sends of one request before holdfast gives up and disarms.
pub(super) const TRIES: u32 = 3;
/// holdfast's HEARTBEAT to ArduSub (it expects one from its pilot, `FS_GCS_TIMEOUT` 5 s), by
/// the wall clock or by ArduSub's, whichever runs faster (a simulator may run faster than real
/// time, and counts its timeout in its own time).
const HEARTBEAT_PERIOD: Duration = Duration::from_secs(1);
const HEARTBEAT_PERIOD_MS: u32 = 1000;
/// A boot clock this far behind the last one means ArduSub restarted.
const REBOOT_BACKSTEP_MS: u32 = 1000;

/// The ArduSub state holdfast asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Want {
    /// Nothing: holdfast has not steered since it started (or gave ArduSub back).
    HandsOff,
    /// Disarmed (holdfast disarmed after steering).
    Disarmed,
    /// Armed in MANUAL, steered by MANUAL_CONTROL.
    Steer,
    /// Armed in SURFACE (holdfast's SURFACE mode).
    Surface,
    /// ALT_HOLD, neutral sticks: holdfast is stopping.
    Release,
}

impl Want {
    /// Whether ArduSub reporting (`armed`, `custom_mode`) is in this state.
    fn met_by(self, armed: bool, custom_mode: u32) -> bool {
        match self {
            Want::HandsOff => true,
            Want::Disarmed => !armed,
            Want::Steer => armed && custom_mode == mode::MANUAL,
            Want::Surface => armed && custom_mode == mode::SURFACE,
            Want::Release => custom_mode == mode::ALT_HOLD,
        }
    }

    /// What holdfast asks for, in words, for messages.
    fn describe(self) -> &'static str {
        match self {
            Want::HandsOff => "nothing",
            Want::Disarmed => "disarm",
            Want::Steer => "arm in MANUAL",
            Want::Surface => "arm in SURFACE",
            Want::Release => "switch to ALT_HOLD",
        }
    }
}

/// The backend's view of ArduSub, fed with its frames and holdfast's status; it answers with
/// the frames to send. No I/O: the link in `super::mavlink` sends what it returns.
#[derive(Debug)]
pub struct Bridge {
    map: StickMap,
    /// ArduSub's system and component ids (from its HEARTBEAT).
    target: Option<(u8, u8)>,
    want: Want,
    /// ArduSub reported the wanted state since it was asked.
    confirmed: bool,
    /// When the current request was last sent, and how often.
    sent: Option<Instant>,
    tries: u32,
    /// ArduSub went its own way: holdfast sends nothing until it is armed again.
    yielded: bool,
    /// holdfast's armed state at the last sync (a fresh arm ends a yield).
    was_armed: bool,
    /// ArduSub's last HEARTBEAT: armed, custom_mode.
    seen: Option<(bool, u32)>,
    last_boot_ms: Option<u32>,
    /// ArduSub's last refusal, named when a request times out.
    last_refusal: Option<String>,
    /// When the last HEARTBEAT went out, by the wall clock and by ArduSub's boot clock.
    last_heartbeat: Option<Instant>,
    last_heartbeat_boot_ms: Option<u32>,
    events: Vec<VehicleEvent>,
}

impl Bridge {
    pub fn new(map: StickMap) -> Bridge {
        Bridge {
            map,
            target: None,
            want: Want::HandsOff,
            confirmed: true,
            sent: None,
            tries: 0,
            yielded: false,
            was_armed: false,
            seen: None,
            last_boot_ms: None,
            last_refusal: None,
            last_heartbeat: None,
            last_heartbeat_boot_ms: None,
            events: Vec::new(),
        }
    }

    pub fn want(&self) -> Want {
        self.want
    }

    pub fn target(&self) -> Option<(u8, u8)> {
        self.target
    }

    /// What ArduSub last reported: armed, custom_mode.
    pub fn seen(&self) -> Option<(bool, u32)> {
        self.seen
    }

    /// Events for the core (STATUSTEXT, disarm), oldest first.
    pub fn take_events(&mut self) -> Vec<VehicleEvent> {
        std::mem::take(&mut self.events)
    }

    fn event(&mut self, severity: Severity, disarm: bool, text: String) {
        self.events.push(VehicleEvent {
            severity,
            text,
            disarm,
        });
    }

    /// One frame from system `sys`, component `comp`.
    pub fn on_frame(&mut self, from: &FromArduSub, sys: u8, comp: u8) {
        match from {
            FromArduSub::Heartbeat { armed, custom_mode } => {
                self.target = Some((sys, comp));
                self.on_heartbeat(*armed, *custom_mode);
            }
            FromArduSub::StatusText { severity, text } => {
                self.event(*severity, false, format!("ArduSub: {text}"));
            }
            FromArduSub::CommandAck {
                command,
                accepted: false,
                result,
            } => {
                let text = format!("ArduSub refused command {command}: {result}");
                self.last_refusal = Some(text.clone());
                self.event(Severity::Warning, false, text);
            }
            FromArduSub::OdometryHalf { time_boot_ms } => self.on_boot_time(*time_boot_ms),
            _ => {}
        }
    }

    fn engaged(&self) -> bool {
        !self.yielded && self.want != Want::HandsOff
    }

    fn on_heartbeat(&mut self, armed: bool, custom_mode: u32) {
        self.seen = Some((armed, custom_mode));
        if self.yielded {
            return;
        }
        if self.want.met_by(armed, custom_mode) {
            if !self.confirmed {
                self.confirmed = true;
                self.sent = None;
                self.tries = 0;
            }
            return;
        }
        if !self.confirmed || !matches!(self.want, Want::Steer | Want::Surface) {
            return;
        }
        let text = if armed {
            format!(
                "ArduSub switched to {} behind holdfast: holdfast disarms and leaves it alone",
                mode::name(custom_mode)
            )
        } else {
            "ArduSub disarmed itself (its failsafe or another pilot): holdfast disarms and leaves it alone"
                .to_string()
        };
        self.give_back(text);
    }

    fn on_boot_time(&mut self, time_boot_ms: u32) {
        let rebooted = self
            .last_boot_ms
            .is_some_and(|last| time_boot_ms.saturating_add(REBOOT_BACKSTEP_MS) < last);
        self.last_boot_ms = Some(time_boot_ms);
        if rebooted && self.engaged() {
            self.give_back("ArduSub restarted: holdfast disarms and leaves it alone".into());
        } else if rebooted {
            self.event(Severity::Notice, false, "ArduSub restarted".into());
        }
    }

    fn give_back(&mut self, text: String) {
        self.yielded = true;
        self.event(Severity::Critical, true, text);
    }

    /// Follows holdfast's status (call at the 10 Hz tick); returns the frames to send now.
    pub fn sync(&mut self, now: Instant, status: &VehicleStatus) -> Vec<MavMessage> {
        let mut out = Vec::new();
        let wall_due = self
            .last_heartbeat
            .is_none_or(|t| now.saturating_duration_since(t) >= HEARTBEAT_PERIOD);
        let boot_due = match (self.last_heartbeat_boot_ms, self.last_boot_ms) {
            (Some(sent), Some(boot)) => boot.wrapping_sub(sent) >= HEARTBEAT_PERIOD_MS,
            _ => false,
        };
        if wall_due || boot_due {
            self.last_heartbeat = Some(now);
            self.last_heartbeat_boot_ms = self.last_boot_ms;
            out.push(wire::gcs_heartbeat());
        }
        if status.armed && !self.was_armed {
            // A fresh arm: holdfast steers again, whatever happened before.
            self.yielded = false;
            self.want = Want::HandsOff;
        }
        self.was_armed = status.armed;
        if self.yielded || self.want == Want::Release {
            return out;
        }
        let want = match (status.armed, status.mode) {
            (true, Mode::Surface) => Want::Surface,
            (true, _) => Want::Steer,
            (false, _) if self.want == Want::HandsOff => Want::HandsOff,
            (false, _) => Want::Disarmed,
        };
        self.ask(want);
        out.extend(self.requests(now));
        out
    }

    fn ask(&mut self, want: Want) {
        if want == self.want {
            return;
        }
        self.want = want;
        self.sent = None;
        self.tries = 0;
        self.last_refusal = None;
        self.confirmed = self
            .seen
            .is_some_and(|(armed, custom_mode)| want.met_by(armed, custom_mode));
    }

    /// The requests for the wanted state, when due; a request unanswered `TRIES` times ends
    /// in a disarm event.
    fn requests(&mut self, now: Instant) -> Vec<MavMessage> {
        let Some(target) = self.target else {
            return Vec::new();
        };
        if self.confirmed {
            return Vec::new();
        }
        if self
            .sent
            .is_some_and(|t| now.saturating_duration_since(t) < RETRY_PERIOD)
        {
            return Vec::new();
        }
        if self.tries >= TRIES {
            let why = self
                .last_refusal
                .clone()
                .unwrap_or_else(|| "no answer".to_string());
            let now_in = self.seen.map_or("unknown".to_string(), |(armed, m)| {
                format!(
                    "{} {}",
                    if armed { "armed" } else { "disarmed" },
                    mode::name(m)
                )
            });
            let text = format!(
                "ArduSub did not {} ({why}; it is {now_in}): holdfast disarms",
                self.want.describe()
            );
            self.give_back(text);
            return Vec::new();
        }
        self.sent = Some(now);
        self.tries += 1;
        let (armed, custom_mode) = self.seen.unwrap_or((false, u32::MAX));
        let mut out = Vec::new();
        match self.want {
            Want::HandsOff => {}
            Want::Disarmed => out.push(wire::arm(target, false, false)),
            Want::Steer | Want::Surface => {
                let m = if self.want == Want::Steer {
                    mode::MANUAL
                } else {
                    mode::SURFACE
                };
                if custom_mode != m {
                    out.push(wire::set_mode(target, m));
                }
                if !armed {
                    out.push(wire::arm(target, true, false));
                }
            }
            Want::Release => out.push(wire::set_mode(target, mode::ALT_HOLD)),
        }
        out
    }

    /// MANUAL_CONTROL for a thruster command: the mapped sticks once ArduSub is in MANUAL,
    /// neutral while it is being asked or in SURFACE, nothing when holdfast is not its pilot.
    pub fn command(&self, cmd: &ThrusterCommand) -> Option<MavMessage> {
        let target = self.target?.0;
        match self.want {
            _ if self.yielded => None,
            Want::HandsOff | Want::Disarmed => None,
            Want::Steer if self.confirmed => Some(self.map.command(cmd, target)),
            Want::Steer | Want::Surface | Want::Release => Some(wire::neutral(target)),
        }
    }

    /// holdfast is stopping: neutral sticks and ALT_HOLD, if holdfast is ArduSub's pilot.
    pub fn release(&mut self) -> Vec<MavMessage> {
        let Some(target) = self.target else {
            return Vec::new();
        };
        if !self.engaged() || self.want == Want::Disarmed {
            return Vec::new();
        }
        self.want = Want::Release;
        vec![
            wire::neutral(target.0),
            wire::set_mode(target, mode::ALT_HOLD),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::types::SystemStatus;
    use mavlink::dialects::common::{MavCmd, MavMessage};

    fn bridge() -> Bridge {
        let cfg = crate::config::Config::from_toml_str(
            include_str!("../../../config/ardusub-sitl.toml"),
            "config/ardusub-sitl.toml",
        )
        .expect("the shipped ArduSub config loads");
        let map = StickMap::new(cfg.ardusub.as_ref().expect("[ardusub]")).expect("rank 4");
        Bridge::new(map)
    }

    fn status(armed: bool, mode: Mode) -> VehicleStatus {
        VehicleStatus {
            armed,
            mode,
            system_status: SystemStatus::Active,
            errors_comm: 0,
            drop_rate_comm_centipercent: 0,
        }
    }

    fn heartbeat(b: &mut Bridge, armed: bool, custom_mode: u32) {
        b.on_frame(&FromArduSub::Heartbeat { armed, custom_mode }, 1, 1);
    }

    /// The COMMAND_LONGs among `out`: (command, param1, param2).
    fn commands(out: &[MavMessage]) -> Vec<(MavCmd, f32, f32)> {
        out.iter()
            .filter_map(|m| match m {
                MavMessage::COMMAND_LONG(c) => Some((c.command, c.param1, c.param2)),
                _ => None,
            })
            .collect()
    }

    fn cmd(share: f32) -> ThrusterCommand {
        ThrusterCommand {
            time_usec: 0,
            controls: [share, share, -share, -share, 0.0, 0.0, 0.0, 0.0],
            count: 6,
        }
    }

    #[test]
    fn arming_asks_for_manual_and_arm_and_steers_only_once_confirmed() {
        let mut b = bridge();
        let t0 = Instant::now();
        heartbeat(&mut b, false, mode::ALT_HOLD);
        let idle = b.sync(t0, &status(false, Mode::PosHold));
        assert!(
            commands(&idle).is_empty(),
            "holdfast disarmed at start asks nothing"
        );
        assert_eq!(b.command(&cmd(0.2)), None, "and sends no sticks");
        let out = b.sync(t0, &status(true, Mode::PosHold));
        let c = commands(&out);
        assert_eq!(c.len(), 2, "{c:?}");
        assert_eq!(
            (c[0].0, c[0].2),
            (MavCmd::MAV_CMD_DO_SET_MODE, mode::MANUAL as f32)
        );
        assert_eq!(
            (c[1].0, c[1].1),
            (MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        );
        let Some(MavMessage::MANUAL_CONTROL(n)) = b.command(&cmd(0.2)) else {
            panic!("neutral while ArduSub is asked")
        };
        assert_eq!((n.x, n.y, n.z, n.r), (0, 0, 500, 0));
        heartbeat(&mut b, true, mode::MANUAL);
        let Some(MavMessage::MANUAL_CONTROL(m)) = b.command(&cmd(0.2)) else {
            panic!("sticks once confirmed")
        };
        assert!(m.x < -100, "M1, M2 forward and M3, M4 back push aft: {m:?}");
        assert!(commands(&b.sync(t0 + RETRY_PERIOD, &status(true, Mode::PosHold))).is_empty());
        assert!(b.take_events().is_empty());
    }

    #[test]
    fn an_unanswered_request_is_retried_then_disarms_naming_the_refusal() {
        let mut b = bridge();
        let t0 = Instant::now();
        heartbeat(&mut b, false, mode::ALT_HOLD);
        let mut sent = 0;
        for k in 0..10 {
            let now = t0 + RETRY_PERIOD * k;
            sent += commands(&b.sync(now, &status(true, Mode::Guided))).len();
            b.on_frame(
                &FromArduSub::CommandAck {
                    command: 400,
                    accepted: false,
                    result: "DENIED".into(),
                },
                1,
                1,
            );
        }
        assert_eq!(sent, 2 * TRIES as usize, "mode + arm, {TRIES} times");
        let events = b.take_events();
        let disarms: Vec<_> = events.iter().filter(|e| e.disarm).collect();
        assert_eq!(disarms.len(), 1, "{events:?}");
        assert!(
            disarms[0].text.contains("did not arm in MANUAL"),
            "{disarms:?}"
        );
        assert!(disarms[0].text.contains("DENIED"), "{disarms:?}");
        assert_eq!(b.command(&cmd(0.2)), None, "yielded: nothing sent");
    }

    #[test]
    fn a_takeover_after_confirmation_disarms_holdfast_and_is_left_alone_until_a_fresh_arm() {
        let mut b = bridge();
        let t0 = Instant::now();
        heartbeat(&mut b, false, mode::MANUAL);
        b.sync(t0, &status(true, Mode::Guided));
        heartbeat(&mut b, true, mode::MANUAL);
        heartbeat(&mut b, true, mode::MANUAL);
        assert!(b.take_events().is_empty());
        heartbeat(&mut b, true, mode::POSHOLD);
        let e = b.take_events();
        assert!(
            e.len() == 1 && e[0].disarm && e[0].text.contains("POSHOLD"),
            "{e:?}"
        );
        // holdfast disarmed: nothing asked of ArduSub, which flies on in POSHOLD.
        let out = b.sync(t0 + RETRY_PERIOD * 2, &status(false, Mode::Guided));
        assert!(
            commands(&out).is_empty(),
            "no disarm sent to a vehicle someone else flies"
        );
        assert_eq!(b.command(&cmd(0.2)), None);
        assert!(b.release().is_empty(), "stopping does not touch it either");
        // A fresh arm takes it back.
        let out = b.sync(t0 + RETRY_PERIOD * 3, &status(true, Mode::Guided));
        assert_eq!(commands(&out).len(), 1, "mode only: ArduSub is armed");
    }

    #[test]
    fn ardusub_disarming_itself_or_rebooting_disarms_holdfast() {
        let mut b = bridge();
        let t0 = Instant::now();
        heartbeat(&mut b, true, mode::MANUAL);
        b.sync(t0, &status(true, Mode::Guided));
        heartbeat(&mut b, false, mode::MANUAL);
        let e = b.take_events();
        assert!(
            e.len() == 1 && e[0].disarm && e[0].text.contains("disarmed itself"),
            "{e:?}"
        );

        let mut b = bridge();
        heartbeat(&mut b, true, mode::MANUAL);
        b.sync(t0, &status(true, Mode::Guided));
        for ms in [50_000, 50_040] {
            b.on_frame(&FromArduSub::OdometryHalf { time_boot_ms: ms }, 1, 1);
        }
        assert!(b.take_events().is_empty());
        b.on_frame(&FromArduSub::OdometryHalf { time_boot_ms: 120 }, 1, 1);
        let e = b.take_events();
        assert!(
            e.len() == 1 && e[0].disarm && e[0].text.contains("restarted"),
            "{e:?}"
        );
    }

    #[test]
    fn disarm_surface_and_stop_each_ask_their_state() {
        let mut b = bridge();
        let t0 = Instant::now();
        heartbeat(&mut b, true, mode::MANUAL);
        b.sync(t0, &status(true, Mode::Guided));
        let c = commands(&b.sync(t0, &status(true, Mode::Surface)));
        assert_eq!(
            (c[0].0, c[0].2),
            (MavCmd::MAV_CMD_DO_SET_MODE, mode::SURFACE as f32)
        );
        heartbeat(&mut b, true, mode::SURFACE);
        let c = commands(&b.sync(t0, &status(false, Mode::Surface)));
        assert_eq!(c, vec![(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 0.0)]);
        heartbeat(&mut b, false, mode::SURFACE);
        assert!(b.release().is_empty(), "disarmed: nothing to hand over");
        assert!(b.take_events().is_empty());

        let mut b = bridge();
        heartbeat(&mut b, true, mode::MANUAL);
        b.sync(t0, &status(true, Mode::Guided));
        let out = b.release();
        assert!(matches!(out[0], MavMessage::MANUAL_CONTROL(ref m) if m.z == 500 && m.x == 0));
        assert_eq!(
            commands(&out),
            vec![(MavCmd::MAV_CMD_DO_SET_MODE, 1.0, mode::ALT_HOLD as f32)]
        );
    }

    #[test]
    fn ardusub_statustext_reaches_the_ground_station_prefixed() {
        let mut b = bridge();
        b.on_frame(
            &FromArduSub::StatusText {
                severity: Severity::Warning,
                text: "PreArm: Compass not calibrated".into(),
            },
            1,
            1,
        );
        let e = b.take_events();
        assert_eq!(e[0].text, "ArduSub: PreArm: Compass not calibrated");
        assert!(!e[0].disarm);
    }
}
