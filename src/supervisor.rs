//! Arming, modes and failsafes: a pure state machine.
//!
//! Time is an input: every `now` is a [`Duration`] since an arbitrary epoch the caller picks
//! (the daemon's monotonic clock). A `now` earlier than a stored time counts as no time
//! passed. Every request returns exactly one [`Decision`] (one COMMAND_ACK); state changes it
//! causes come back in [`Decision::events`]; background changes (the failsafe, estimate
//! lost/valid) come from [`Supervisor::tick`]. Each event and each refusal carries one
//! STATUSTEXT (≤ 50 characters) and a severity.
//!
//! # Rules
//! - Boot: disarmed, [`INITIAL_MODE`] (POSHOLD: arming holds station where armed).
//! - The estimate is valid while the last fused odometry is at most `odometry_timeout_s` old.
//! - Arming needs a valid estimate unless forced (TEMPORARILY_REJECTED with the reason).
//!   Disarming is always accepted. Disarmed means zero thrust in every mode.
//! - Modes may change while disarmed. The position modes (POSHOLD, GUIDED, AUTO) are
//!   TEMPORARILY_REJECTED without a valid estimate while armed or while the failsafe holds.
//!   MANUAL and SURFACE never need one: MANUAL is the pilot's takeover from the failsafe
//!   (ArduSub lets the pilot fly manually without a position estimate). Unknown mode numbers
//!   are DENIED (a supported command with an invalid parameter).
//! - Failsafe: armed in a position mode with a stale estimate ⇒ SURFACE, system status
//!   CRITICAL, one STATUSTEXT. It holds until a mode command is accepted (which for a
//!   position mode needs fresh odometry); fresh odometry alone only says so.
//! - Setpoints are accepted in GUIDED only; elsewhere TEMPORARILY_REJECTED (the message is
//!   valid, the mode is wrong right now), with a STATUSTEXT once per mode entry, not per message.
//! - Redundant requests (arm when armed, the current mode) are ACCEPTED with no event.

use std::time::Duration;

use crate::config::Failsafe;

/// The mode at boot.
pub const INITIAL_MODE: Mode = Mode::PosHold;
/// STATUSTEXT carries at most this many characters in one message.
pub const STATUSTEXT_MAX_CHARS: usize = 50;

pub use crate::types::{CommandResult, Mode, Severity, SystemStatus};

/// What the control target should be; the daemon owns the pose numbers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    /// Capture the current estimated pose and hold it (POSHOLD, AUTO without a mission,
    /// GUIDED before any setpoint).
    HoldCurrentPose,
    /// Follow the latest GUIDED setpoint.
    Setpoint,
    /// SURFACE: no horizontal thrust; ascend when `ascend` (depth is controlled).
    Surface { ascend: bool },
    /// MANUAL: sticks to thrust, no position control.
    Manual,
}

/// The current target and a counter bumped on every new request (mode entry, arming,
/// setpoint, failsafe): when `epoch` changes, the daemon applies `target` afresh (captures
/// the pose for [`Target::HoldCurrentPose`], resets the law bumplessly). Starts at 0.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HoldRequest {
    pub target: Target,
    pub epoch: u64,
}

/// Why the failsafe fired.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FailsafeReason {
    /// No odometry fused for longer than the timeout; `age` is `None` if none ever was.
    /// `cause` names a detected odometry fault that kept it from being fused ("frozen",
    /// "gated"), if the daemon reported one ([`Supervisor::set_odometry_fault`]).
    OdometryTimeout {
        age: Option<Duration>,
        cause: Option<&'static str>,
    },
    /// No message from any ground station for `age` with `failsafe.gcs_action = "surface"`.
    GcsLost { age: Duration },
    /// The healthy thrusters cannot produce the controlled DOFs.
    Thrusters,
}

/// Something that happened, for one STATUSTEXT and the log.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    Armed {
        /// Armed by force without a valid estimate.
        forced: bool,
    },
    Disarmed,
    /// A commanded mode change; `cleared_failsafe` when it ended the failsafe.
    ModeChanged {
        from: Mode,
        to: Mode,
        cleared_failsafe: bool,
    },
    /// The failsafe switched `from` to SURFACE (one event: no separate ModeChanged).
    FailsafeEntered {
        from: Mode,
        reason: FailsafeReason,
    },
    /// The estimate went stale without entering the failsafe (disarmed, MANUAL, SURFACE).
    EstimateLost {
        age: Duration,
    },
    /// Odometry fused again (or for the first time); `failsafe_holds` if a mode command is
    /// still needed to resume.
    EstimateValid {
        failsafe_holds: bool,
    },
}

impl Event {
    /// The STATUSTEXT, at most [`STATUSTEXT_MAX_CHARS`] characters.
    pub fn text(&self) -> String {
        let s = match self {
            Event::Armed { forced: false } => "Armed".to_string(),
            Event::Armed { forced: true } => "Armed by force: no valid estimate".to_string(),
            Event::Disarmed => "Disarmed".to_string(),
            Event::ModeChanged {
                to: Mode::Auto,
                cleared_failsafe,
                ..
            } => format!(
                "Mode AUTO: no mission, holding position{}",
                if *cleared_failsafe { ", FS clear" } else { "" }
            ),
            Event::ModeChanged {
                to,
                cleared_failsafe,
                ..
            } => format!(
                "Mode {}{}",
                to.name(),
                if *cleared_failsafe {
                    ", failsafe cleared"
                } else {
                    ""
                }
            ),
            Event::FailsafeEntered { reason, .. } => {
                format!("Failsafe: {}, SURFACE", reason_text(reason))
            }
            Event::EstimateLost { age } => format!("Odometry lost ({})", age_text(Some(*age))),
            Event::EstimateValid {
                failsafe_holds: false,
            } => "Odometry OK".to_string(),
            Event::EstimateValid {
                failsafe_holds: true,
            } => "Odometry OK: set a mode to resume".to_string(),
        };
        fit(s)
    }

    pub fn severity(&self) -> Severity {
        match self {
            Event::Armed { forced: true } => Severity::Warning,
            Event::Armed { forced: false } | Event::Disarmed => Severity::Info,
            Event::ModeChanged { .. } => Severity::Info,
            Event::FailsafeEntered { .. } => Severity::Critical,
            Event::EstimateLost { .. } => Severity::Warning,
            Event::EstimateValid { .. } => Severity::Notice,
        }
    }
}

/// The answer to one request: exactly one per request (one COMMAND_ACK).
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    pub result: CommandResult,
    /// A STATUSTEXT explaining a refusal (≤ 50 characters); `None` when nothing to say.
    pub text: Option<String>,
    /// Severity for `text`.
    pub severity: Severity,
    /// State changes the request caused, each its own STATUSTEXT.
    pub events: Vec<Event>,
}

impl Decision {
    fn accepted(events: Vec<Event>) -> Decision {
        Decision {
            result: CommandResult::Accepted,
            text: None,
            severity: Severity::Info,
            events,
        }
    }

    fn refused(result: CommandResult, severity: Severity, text: Option<String>) -> Decision {
        Decision {
            result,
            text: text.map(fit),
            severity,
            events: Vec::new(),
        }
    }
}

/// The arming/mode/failsafe state machine.
#[derive(Debug, Clone)]
pub struct Supervisor {
    odometry_timeout: Duration,
    depth_controlled: bool,
    armed: bool,
    mode: Mode,
    failsafe: Option<FailsafeReason>,
    last_fused: Option<Duration>,
    last_refusal: Option<String>,
    refusals: u64,
    /// Estimate validity as last reported by `tick` (for edge events).
    reported_valid: bool,
    target: Target,
    epoch: u64,
    /// A setpoint rejection was already announced since the last mode entry.
    setpoint_reject_announced: bool,
    /// A detected odometry fault the daemon reported (quoted if the timeout fires).
    odometry_fault: Option<&'static str>,
}

impl Supervisor {
    /// Disarmed in [`INITIAL_MODE`], no estimate yet. `depth_controlled`: z is a controlled
    /// DOF, so SURFACE ascends. A timeout that is not a finite non-negative number of seconds
    /// (impossible after config validation) is taken as zero, the strict side.
    pub fn new(failsafe: &Failsafe, depth_controlled: bool) -> Supervisor {
        let odometry_timeout =
            Duration::try_from_secs_f64(failsafe.odometry_timeout_s).unwrap_or(Duration::ZERO);
        Supervisor {
            odometry_timeout,
            depth_controlled,
            armed: false,
            mode: INITIAL_MODE,
            failsafe: None,
            last_fused: None,
            last_refusal: None,
            refusals: 0,
            reported_valid: false,
            target: entry_target(INITIAL_MODE, depth_controlled),
            epoch: 0,
            setpoint_reject_announced: false,
            odometry_fault: None,
        }
    }

    /// Changes the odometry timeout (parameter `FS_ODOM_TMO`); other state is kept.
    pub fn set_failsafe(&mut self, failsafe: &Failsafe) {
        if let Ok(d) = Duration::try_from_secs_f64(failsafe.odometry_timeout_s) {
            self.odometry_timeout = d;
        }
    }

    pub fn armed(&self) -> bool {
        self.armed
    }

    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// Thrust may be non-zero only when armed, in every mode.
    pub fn thrust_allowed(&self) -> bool {
        self.armed
    }

    /// CRITICAL while the failsafe holds, else ACTIVE when armed, else STANDBY.
    pub fn system_status(&self) -> SystemStatus {
        if self.failsafe.is_some() {
            SystemStatus::Critical
        } else if self.armed {
            SystemStatus::Active
        } else {
            SystemStatus::Standby
        }
    }

    /// The failsafe that holds, if any.
    pub fn failsafe(&self) -> Option<FailsafeReason> {
        self.failsafe
    }

    /// What the control target should be, with its epoch.
    pub fn hold_request(&self) -> HoldRequest {
        HoldRequest {
            target: self.target,
            epoch: self.epoch,
        }
    }

    /// Odometry samples the estimator refused so far.
    pub fn odometry_refusals(&self) -> u64 {
        self.refusals
    }

    /// The last fused odometry is at most `odometry_timeout_s` old.
    pub fn estimate_valid(&self, now: Duration) -> bool {
        self.estimate_age(now)
            .is_some_and(|age| age <= self.odometry_timeout)
    }

    /// Time since the last fused odometry; `None` if none ever was.
    pub fn estimate_age(&self, now: Duration) -> Option<Duration> {
        self.last_fused.map(|t| now.saturating_sub(t))
    }

    /// The estimator fused an odometry sample at `now`.
    pub fn odometry_fused(&mut self, now: Duration) {
        self.last_fused = Some(self.last_fused.map_or(now, |t| t.max(now)));
        self.last_refusal = None;
    }

    /// The estimator refused an odometry sample (non-finite, outlier...): it does not
    /// refresh the estimate; the reason is quoted if arming is then refused.
    pub fn odometry_refused(&mut self, _now: Duration, reason: &str) {
        self.refusals = self.refusals.saturating_add(1);
        if self.last_refusal.as_deref() != Some(reason) {
            self.last_refusal = Some(reason.to_string());
        }
    }

    /// MAV_CMD_COMPONENT_ARM_DISARM with param1 = 1; `force` = the 21196 magic was given.
    pub fn request_arm(&mut self, now: Duration, force: bool) -> Decision {
        if self.armed {
            return Decision::accepted(Vec::new());
        }
        let valid = self.estimate_valid(now);
        if !valid && !force {
            return Decision::refused(
                CommandResult::TemporarilyRejected,
                Severity::Critical,
                Some(format!("Arm refused: {}", self.no_estimate_text(now))),
            );
        }
        self.armed = true;
        self.new_target(self.target);
        Decision::accepted(vec![Event::Armed { forced: !valid }])
    }

    /// MAV_CMD_COMPONENT_ARM_DISARM with param1 = 0: always accepted.
    pub fn request_disarm(&mut self, _now: Duration, _force: bool) -> Decision {
        if !self.armed {
            return Decision::accepted(Vec::new());
        }
        self.armed = false;
        Decision::accepted(vec![Event::Disarmed])
    }

    /// MAV_CMD_DO_SET_MODE / SET_MODE with ArduSub's custom_mode number.
    pub fn request_mode(&mut self, now: Duration, custom_mode: u32) -> Decision {
        let Some(to) = Mode::from_custom_mode(custom_mode) else {
            return Decision::refused(
                CommandResult::Denied,
                Severity::Warning,
                Some(format!("Mode {custom_mode} unknown")),
            );
        };
        if to == self.mode {
            return Decision::accepted(Vec::new());
        }
        if to.needs_estimate()
            && (self.armed || self.failsafe.is_some())
            && !self.estimate_valid(now)
        {
            return Decision::refused(
                CommandResult::TemporarilyRejected,
                Severity::Warning,
                Some(format!(
                    "{} refused: {}",
                    to.name(),
                    self.no_estimate_text(now)
                )),
            );
        }
        let from = self.mode;
        let cleared_failsafe = self.failsafe.take().is_some();
        self.mode = to;
        self.setpoint_reject_announced = false;
        self.new_target(entry_target(to, self.depth_controlled));
        Decision::accepted(vec![Event::ModeChanged {
            from,
            to,
            cleared_failsafe,
        }])
    }

    /// SET_POSITION_TARGET_LOCAL_NED arrived (already validated by the link layer).
    pub fn setpoint_received(&mut self, _now: Duration) -> Decision {
        if self.mode == Mode::Guided {
            self.new_target(Target::Setpoint);
            return Decision::accepted(Vec::new());
        }
        let text = if self.setpoint_reject_announced {
            None
        } else {
            self.setpoint_reject_announced = true;
            Some(format!("Setpoint ignored: {} not GUIDED", self.mode.name()))
        };
        Decision::refused(CommandResult::TemporarilyRejected, Severity::Warning, text)
    }

    /// The daemon detected an odometry fault (a frozen stream, persistent gate refusals) or
    /// saw it clear (`None`): quoted in the failsafe the odometry timeout then enters.
    pub fn set_odometry_fault(&mut self, cause: Option<&'static str>) {
        self.odometry_fault = cause;
    }

    /// Enters the failsafe SURFACE for `reason` (GCS loss with the surface action, thrusters
    /// insufficient): armed, in any mode but SURFACE, no failsafe holding yet. Leaving it
    /// needs a mode command, as for the odometry failsafe.
    pub fn enter_failsafe(&mut self, reason: FailsafeReason) -> Option<Event> {
        if !self.armed || self.failsafe.is_some() || self.mode == Mode::Surface {
            return None;
        }
        let from = self.mode;
        self.failsafe = Some(reason);
        self.mode = Mode::Surface;
        self.setpoint_reject_announced = false;
        self.new_target(entry_target(Mode::Surface, self.depth_controlled));
        Some(Event::FailsafeEntered { from, reason })
    }

    /// GCS link loss with the poshold action: MANUAL (whose sticks came over the link)
    /// switches to POSHOLD if the estimate is valid; the position modes keep their fixed
    /// targets; nothing changes otherwise.
    pub fn gcs_lost_hold(&mut self, now: Duration) -> Option<Event> {
        if !self.armed || self.mode != Mode::Manual || !self.estimate_valid(now) {
            return None;
        }
        let from = self.mode;
        self.mode = Mode::PosHold;
        self.setpoint_reject_announced = false;
        self.new_target(entry_target(Mode::PosHold, self.depth_controlled));
        Some(Event::ModeChanged {
            from,
            to: Mode::PosHold,
            cleared_failsafe: false,
        })
    }

    /// Failsafe checks; call every control step (and on a timer when odometry stops).
    pub fn tick(&mut self, now: Duration) -> Vec<Event> {
        let mut events = Vec::new();
        let valid = self.estimate_valid(now);
        let mut entered = false;
        if !valid && self.armed && self.failsafe.is_none() && self.mode.needs_estimate() {
            let reason = FailsafeReason::OdometryTimeout {
                age: self.estimate_age(now),
                cause: self.odometry_fault,
            };
            let from = self.mode;
            self.failsafe = Some(reason);
            self.mode = Mode::Surface;
            self.setpoint_reject_announced = false;
            self.new_target(entry_target(Mode::Surface, self.depth_controlled));
            events.push(Event::FailsafeEntered { from, reason });
            entered = true;
        }
        if valid != self.reported_valid {
            self.reported_valid = valid;
            if valid {
                events.push(Event::EstimateValid {
                    failsafe_holds: self.failsafe.is_some(),
                });
            } else if !entered {
                events.push(Event::EstimateLost {
                    age: self.estimate_age(now).unwrap_or(Duration::ZERO),
                });
            }
        }
        events
    }

    fn new_target(&mut self, target: Target) {
        self.target = target;
        self.epoch = self.epoch.wrapping_add(1);
    }

    fn no_estimate_text(&self, now: Duration) -> String {
        match (&self.last_refusal, self.estimate_age(now)) {
            (Some(r), _) => format!("odometry refused ({r})"),
            (None, age) => format!("no odometry ({})", age_text(age)),
        }
    }
}

/// The target a mode starts with.
fn entry_target(mode: Mode, depth_controlled: bool) -> Target {
    match mode {
        Mode::PosHold | Mode::Guided | Mode::Auto => Target::HoldCurrentPose,
        Mode::Manual => Target::Manual,
        Mode::Surface => Target::Surface {
            ascend: depth_controlled,
        },
    }
}

fn reason_text(reason: &FailsafeReason) -> String {
    match reason {
        FailsafeReason::OdometryTimeout { age, cause: None } => {
            format!("no odometry ({})", age_text(*age))
        }
        FailsafeReason::OdometryTimeout {
            age,
            cause: Some(c),
        } => format!("odometry {c} ({})", age_text(*age)),
        FailsafeReason::GcsLost { age } => format!("GCS lost ({})", age_text(Some(*age))),
        FailsafeReason::Thrusters => "thrusters insufficient".to_string(),
    }
}

fn age_text(age: Option<Duration>) -> String {
    match age {
        None => "never".to_string(),
        Some(a) => format!("{:.1} s", a.as_secs_f64()),
    }
}

/// Truncates to [`STATUSTEXT_MAX_CHARS`] characters.
fn fit(s: String) -> String {
    match s.char_indices().nth(STATUSTEXT_MAX_CHARS) {
        Some((i, _)) => s[..i].to_string(),
        None => s,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const POSHOLD: u32 = 16;
    const GUIDED: u32 = 4;
    const AUTO: u32 = 3;
    const MANUAL: u32 = 19;
    const SURFACE: u32 = 9;

    fn s(secs: f64) -> Duration {
        Duration::from_secs_f64(secs)
    }

    fn sup() -> Supervisor {
        Supervisor::new(
            &Failsafe {
                odometry_timeout_s: 1.0,
                manual_timeout_s: 0.5,
                ..Default::default()
            },
            false,
        )
    }

    /// Armed in GUIDED with fresh odometry at t = 10 s.
    fn armed_guided() -> Supervisor {
        let mut sv = sup();
        sv.odometry_fused(s(10.0));
        assert_eq!(
            sv.request_mode(s(10.0), GUIDED).result,
            CommandResult::Accepted
        );
        assert_eq!(
            sv.request_arm(s(10.0), false).result,
            CommandResult::Accepted
        );
        sv.tick(s(10.0));
        sv
    }

    fn check_text(text: &str) {
        assert!(!text.is_empty());
        assert!(
            text.chars().count() <= STATUSTEXT_MAX_CHARS,
            "too long: {text:?}"
        );
    }

    #[test]
    fn mode_numbers_are_ardusubs() {
        for (n, m) in [
            (16, Mode::PosHold),
            (4, Mode::Guided),
            (3, Mode::Auto),
            (19, Mode::Manual),
            (9, Mode::Surface),
        ] {
            assert_eq!(Mode::from_custom_mode(n), Some(m));
            assert_eq!(m.custom_mode(), n);
        }
        for n in [0, 1, 2, 5, 7, 17, 20, u32::MAX] {
            assert_eq!(Mode::from_custom_mode(n), None);
        }
        assert_eq!(Mode::PosHold.name(), "POSHOLD");
    }

    #[test]
    fn boot_state_is_disarmed_standby_poshold() {
        let sv = sup();
        assert!(!sv.armed() && !sv.thrust_allowed());
        assert_eq!(sv.mode(), INITIAL_MODE);
        assert_eq!(sv.system_status(), SystemStatus::Standby);
        assert_eq!(
            sv.hold_request(),
            HoldRequest {
                target: Target::HoldCurrentPose,
                epoch: 0
            }
        );
    }

    #[test]
    fn arm_refused_without_estimate_then_accepted_after_odometry() {
        let mut sv = sup();
        let d = sv.request_arm(s(1.0), false);
        assert_eq!(d.result, CommandResult::TemporarilyRejected);
        let text = d.text.expect("a reason");
        check_text(&text);
        assert!(text.contains("no odometry"), "{text}");
        assert!(d.events.is_empty() && !sv.armed());
        sv.odometry_fused(s(1.5));
        let d = sv.request_arm(s(2.0), false);
        assert_eq!(d.result, CommandResult::Accepted);
        assert_eq!(d.events, vec![Event::Armed { forced: false }]);
        assert!(sv.armed() && sv.thrust_allowed());
        assert_eq!(sv.system_status(), SystemStatus::Active);
    }

    #[test]
    fn arm_refused_on_stale_or_refused_odometry_forced_arm_accepted() {
        let mut sv = sup();
        sv.odometry_fused(s(1.0));
        let d = sv.request_arm(s(2.5), false);
        assert_eq!(d.result, CommandResult::TemporarilyRejected);
        assert!(d.text.as_deref().unwrap_or("").contains("1.5 s"), "{d:?}");
        sv.odometry_refused(s(2.6), "innovation gate");
        assert_eq!(sv.odometry_refusals(), 1);
        let d = sv.request_arm(s(2.7), false);
        let text = d.text.expect("reason");
        check_text(&text);
        assert!(text.contains("innovation gate"), "{text}");
        let d = sv.request_arm(s(2.8), true);
        assert_eq!(d.result, CommandResult::Accepted);
        assert_eq!(d.events, vec![Event::Armed { forced: true }]);
        assert_eq!(d.events[0].severity(), Severity::Warning);
    }

    #[test]
    fn redundant_requests_are_accepted_without_events() {
        let mut sv = armed_guided();
        let epoch = sv.hold_request().epoch;
        for d in [
            sv.request_arm(s(10.1), false),
            sv.request_mode(s(10.1), GUIDED),
        ] {
            assert_eq!(d, Decision::accepted(Vec::new()));
        }
        assert_eq!(sv.hold_request().epoch, epoch);
        sv.request_disarm(s(10.2), false);
        assert_eq!(
            sv.request_disarm(s(10.3), false),
            Decision::accepted(Vec::new())
        );
    }

    #[test]
    fn disarm_always_accepted() {
        for force in [false, true] {
            let mut sv = armed_guided();
            let d = sv.request_disarm(s(10.5), force);
            assert_eq!(
                (d.result, d.events),
                (CommandResult::Accepted, vec![Event::Disarmed])
            );
            assert!(!sv.thrust_allowed());
            // In the failsafe, with no odometry at all.
            let mut sv = armed_guided();
            sv.tick(s(20.0));
            assert!(sv.failsafe().is_some());
            let d = sv.request_disarm(s(20.1), force);
            assert_eq!(d.result, CommandResult::Accepted);
            assert_eq!(sv.mode(), Mode::Surface);
            assert_eq!(
                sv.system_status(),
                SystemStatus::Critical,
                "the failsafe still holds"
            );
        }
    }

    #[test]
    fn disarmed_means_no_thrust_in_every_mode() {
        let mut sv = sup();
        for m in Mode::ALL {
            let d = sv.request_mode(s(0.0), m.custom_mode());
            assert_eq!(d.result, CommandResult::Accepted, "{m:?} while disarmed");
            assert_eq!(sv.mode(), m);
            assert!(!sv.thrust_allowed());
        }
    }

    #[test]
    fn unknown_mode_denied_with_reason() {
        let mut sv = armed_guided();
        let d = sv.request_mode(s(10.1), 7);
        assert_eq!(d.result, CommandResult::Denied);
        assert_eq!(d.text.as_deref(), Some("Mode 7 unknown"));
        assert!(d.events.is_empty());
        assert_eq!(sv.mode(), Mode::Guided);
    }

    #[test]
    fn guided_before_any_setpoint_holds_current_pose_then_follows_setpoints() {
        let mut sv = sup();
        sv.odometry_fused(s(1.0));
        let e0 = sv.hold_request().epoch;
        let d = sv.request_mode(s(1.0), GUIDED);
        assert_eq!(
            d.events,
            vec![Event::ModeChanged {
                from: Mode::PosHold,
                to: Mode::Guided,
                cleared_failsafe: false
            }]
        );
        assert_eq!(d.events[0].text(), "Mode GUIDED");
        let h = sv.hold_request();
        assert_eq!(h.target, Target::HoldCurrentPose);
        assert!(h.epoch > e0);
        let d = sv.setpoint_received(s(1.1));
        assert_eq!((d.result, d.text), (CommandResult::Accepted, None));
        let h2 = sv.hold_request();
        assert_eq!(h2.target, Target::Setpoint);
        assert!(h2.epoch > h.epoch);
        sv.setpoint_received(s(1.2));
        assert!(
            sv.hold_request().epoch > h2.epoch,
            "each setpoint is applied"
        );
        // Arming keeps the setpoint but asks for it to be applied afresh.
        let e = sv.hold_request().epoch;
        sv.request_arm(s(1.3), false);
        assert_eq!(sv.hold_request().target, Target::Setpoint);
        assert!(sv.hold_request().epoch > e);
    }

    #[test]
    fn setpoint_outside_guided_rejected_text_once_per_mode() {
        let mut sv = sup();
        sv.odometry_fused(s(1.0));
        let d = sv.setpoint_received(s(1.0));
        assert_eq!(d.result, CommandResult::TemporarilyRejected);
        let text = d.text.expect("first rejection explained");
        check_text(&text);
        assert!(text.contains("GUIDED"), "{text}");
        let d = sv.setpoint_received(s(1.1));
        assert_eq!(
            (d.result, d.text),
            (CommandResult::TemporarilyRejected, None)
        );
        assert_eq!(sv.hold_request().target, Target::HoldCurrentPose);
        sv.request_mode(s(1.2), MANUAL);
        let d = sv.setpoint_received(s(1.3));
        assert!(d.text.is_some(), "announced again after a mode change");
    }

    #[test]
    fn auto_accepted_without_mission_holds_and_says_so() {
        let mut sv = armed_guided();
        let d = sv.request_mode(s(10.1), AUTO);
        assert_eq!(d.result, CommandResult::Accepted);
        let text = d.events[0].text();
        check_text(&text);
        assert!(
            text.contains("no mission") && text.contains("holding"),
            "{text}"
        );
        assert_eq!(sv.hold_request().target, Target::HoldCurrentPose);
    }

    #[test]
    fn detected_odometry_fault_is_quoted_by_the_timeout_failsafe() {
        let mut sv = armed_guided();
        sv.set_odometry_fault(Some("frozen"));
        let ev = sv.tick(s(12.0));
        let text = ev
            .iter()
            .find(|e| matches!(e, Event::FailsafeEntered { .. }))
            .expect("failsafe")
            .text();
        assert!(text.contains("odometry frozen"), "{text}");
        check_text(&text);
        assert_eq!(sv.mode(), Mode::Surface);
    }

    #[test]
    fn external_failsafe_surfaces_once_and_needs_a_mode_command() {
        let mut sv = armed_guided();
        let e = sv.enter_failsafe(FailsafeReason::GcsLost { age: s(5.0) });
        assert!(matches!(
            e,
            Some(Event::FailsafeEntered {
                from: Mode::Guided,
                ..
            })
        ));
        check_text(&e.unwrap().text());
        assert_eq!(sv.mode(), Mode::Surface);
        assert_eq!(sv.system_status(), SystemStatus::Critical);
        assert!(sv.enter_failsafe(FailsafeReason::Thrusters).is_none());
        let mut disarmed = sup();
        assert!(disarmed.enter_failsafe(FailsafeReason::Thrusters).is_none());
    }

    #[test]
    fn gcs_loss_hold_switches_manual_to_poshold_only() {
        let mut sv = armed_guided();
        assert!(
            sv.gcs_lost_hold(s(10.1)).is_none(),
            "GUIDED keeps its setpoint"
        );
        assert_eq!(sv.request_mode(s(10.1), 19).result, CommandResult::Accepted);
        let e = sv.gcs_lost_hold(s(10.2));
        assert!(matches!(
            e,
            Some(Event::ModeChanged {
                to: Mode::PosHold,
                ..
            })
        ));
        assert_eq!(sv.hold_request().target, Target::HoldCurrentPose);
    }

    #[test]
    fn manual_and_surface_targets() {
        let mut sv = armed_guided();
        sv.request_mode(s(10.1), MANUAL);
        assert_eq!(sv.hold_request().target, Target::Manual);
        sv.request_mode(s(10.2), SURFACE);
        assert_eq!(sv.hold_request().target, Target::Surface { ascend: false });
        assert_eq!(
            sv.system_status(),
            SystemStatus::Active,
            "commanded, not a failsafe"
        );
        let mut deep = Supervisor::new(
            &Failsafe {
                odometry_timeout_s: 1.0,
                manual_timeout_s: 0.5,
                ..Default::default()
            },
            true,
        );
        deep.request_mode(s(0.0), SURFACE);
        assert_eq!(deep.hold_request().target, Target::Surface { ascend: true });
    }

    #[test]
    fn failsafe_enters_surface_once() {
        let mut sv = armed_guided();
        assert!(sv.tick(s(10.9)).is_empty());
        assert!(
            sv.tick(s(11.0)).is_empty(),
            "exactly the timeout is not older"
        );
        let e = sv.hold_request().epoch;
        let events = sv.tick(s(11.2));
        assert_eq!(events.len(), 1, "{events:?}");
        match &events[0] {
            Event::FailsafeEntered {
                from: Mode::Guided,
                reason:
                    FailsafeReason::OdometryTimeout {
                        age: Some(age),
                        cause: None,
                    },
            } => assert!((age.as_secs_f64() - 1.2).abs() < 1e-9),
            other => panic!("want FailsafeEntered, got {other:?}"),
        }
        check_text(&events[0].text());
        assert_eq!(events[0].severity(), Severity::Critical);
        assert_eq!(sv.mode(), Mode::Surface);
        assert_eq!(sv.system_status(), SystemStatus::Critical);
        assert_eq!(sv.hold_request().target, Target::Surface { ascend: false });
        assert!(sv.hold_request().epoch > e);
        assert!(sv.armed(), "the failsafe surfaces, it does not disarm");
        for t in 0..100 {
            assert!(sv.tick(s(11.3 + t as f64 * 0.02)).is_empty(), "no repeat");
        }
    }

    #[test]
    fn no_recovery_without_a_mode_command() {
        let mut sv = armed_guided();
        sv.tick(s(12.0));
        sv.odometry_fused(s(13.0));
        let events = sv.tick(s(13.0));
        assert_eq!(
            events,
            vec![Event::EstimateValid {
                failsafe_holds: true
            }]
        );
        check_text(&events[0].text());
        for t in 0..50 {
            sv.odometry_fused(s(13.0 + t as f64 * 0.02));
            assert!(sv.tick(s(13.0 + t as f64 * 0.02)).is_empty());
        }
        assert_eq!(sv.mode(), Mode::Surface);
        assert_eq!(sv.system_status(), SystemStatus::Critical);
        // Requesting SURFACE again is redundant: it does not clear the failsafe either.
        sv.request_mode(s(14.0), SURFACE);
        assert_eq!(sv.system_status(), SystemStatus::Critical);
        let d = sv.request_mode(s(14.0), POSHOLD);
        assert_eq!(d.result, CommandResult::Accepted);
        assert_eq!(
            d.events,
            vec![Event::ModeChanged {
                from: Mode::Surface,
                to: Mode::PosHold,
                cleared_failsafe: true
            }]
        );
        assert_eq!(sv.system_status(), SystemStatus::Active);
        assert_eq!(sv.hold_request().target, Target::HoldCurrentPose);
    }

    #[test]
    fn stale_odometry_mode_request_rejected() {
        let mut sv = armed_guided();
        sv.tick(s(12.0));
        for m in [GUIDED, POSHOLD, AUTO] {
            let d = sv.request_mode(s(12.5), m);
            assert_eq!(d.result, CommandResult::TemporarilyRejected);
            let text = d.text.expect("reason");
            check_text(&text);
            assert!(text.contains("no odometry"), "{text}");
        }
        assert_eq!(sv.mode(), Mode::Surface);
        // Also when disarmed: leaving the failsafe into a position mode needs odometry.
        sv.request_disarm(s(12.6), false);
        assert_eq!(
            sv.request_mode(s(12.7), GUIDED).result,
            CommandResult::TemporarilyRejected
        );
        // Armed without failsafe (MANUAL) and stale: position modes refused too.
        let mut sv = armed_guided();
        sv.request_mode(s(10.1), MANUAL);
        assert_eq!(
            sv.tick(s(12.0)),
            vec![Event::EstimateLost { age: s(2.0) }],
            "no failsafe in MANUAL"
        );
        assert_eq!(
            sv.request_mode(s(12.1), POSHOLD).result,
            CommandResult::TemporarilyRejected
        );
    }

    #[test]
    fn manual_is_the_pilot_takeover_from_the_failsafe() {
        let mut sv = armed_guided();
        sv.tick(s(12.0));
        let d = sv.request_mode(s(12.5), MANUAL);
        assert_eq!(d.result, CommandResult::Accepted);
        assert_eq!(sv.system_status(), SystemStatus::Active);
        assert_eq!(sv.hold_request().target, Target::Manual);
        assert!(sv.tick(s(13.0)).is_empty(), "no failsafe in MANUAL");
    }

    #[test]
    fn mode_change_while_disarmed_allowed_without_odometry() {
        let mut sv = sup();
        for m in [GUIDED, AUTO, POSHOLD, MANUAL, SURFACE] {
            assert_eq!(sv.request_mode(s(0.5), m).result, CommandResult::Accepted);
        }
    }

    #[test]
    fn no_failsafe_while_disarmed_forced_arm_without_estimate_fails_safe() {
        let mut sv = sup();
        sv.request_mode(s(0.0), GUIDED);
        assert!(sv.tick(s(5.0)).is_empty());
        assert_eq!(sv.system_status(), SystemStatus::Standby);
        assert_eq!(sv.request_arm(s(5.0), true).result, CommandResult::Accepted);
        let events = sv.tick(s(5.0));
        assert!(
            matches!(
                events.as_slice(),
                [Event::FailsafeEntered {
                    reason: FailsafeReason::OdometryTimeout {
                        age: None,
                        cause: None
                    },
                    ..
                }]
            ),
            "{events:?}"
        );
        check_text(&events[0].text());
    }

    #[test]
    fn estimate_edges_are_reported_once() {
        let mut sv = sup();
        sv.odometry_fused(s(1.0));
        assert_eq!(
            sv.tick(s(1.0)),
            vec![Event::EstimateValid {
                failsafe_holds: false
            }]
        );
        assert!(sv.tick(s(1.5)).is_empty());
        assert_eq!(sv.tick(s(2.5)), vec![Event::EstimateLost { age: s(1.5) }]);
        assert!(sv.tick(s(3.0)).is_empty());
    }

    #[test]
    fn time_going_backwards_does_not_panic_or_age() {
        let mut sv = sup();
        sv.odometry_fused(s(10.0));
        sv.odometry_fused(s(5.0));
        assert!(sv.estimate_valid(s(10.5)));
        assert!(sv.estimate_valid(s(0.0)));
        assert_eq!(sv.estimate_age(s(0.0)), Some(Duration::ZERO));
        let bad = Supervisor::new(
            &Failsafe {
                odometry_timeout_s: f64::NAN,
                manual_timeout_s: 0.5,
                ..Default::default()
            },
            false,
        );
        assert!(!bad.estimate_valid(s(1.0)));
    }

    #[derive(Debug, Clone)]
    enum Op {
        Arm(bool),
        Disarm(bool),
        Mode(u32),
        Setpoint,
        Fused,
        Refused,
        Tick,
    }

    fn op() -> impl Strategy<Value = Op> {
        prop_oneof![
            any::<bool>().prop_map(Op::Arm),
            any::<bool>().prop_map(Op::Disarm),
            prop_oneof![
                Just(3u32),
                Just(4),
                Just(9),
                Just(16),
                Just(19),
                any::<u32>()
            ]
            .prop_map(Op::Mode),
            Just(Op::Setpoint),
            Just(Op::Fused),
            Just(Op::Refused),
            Just(Op::Tick),
        ]
    }

    proptest! {
        #[test]
        fn prop_invariants_hold_for_any_sequence(
            ops in proptest::collection::vec((op(), 0u64..3_000_000), 0..60)
        ) {
            let mut sv = sup();
            let mut now = Duration::ZERO;
            for (op, dt_us) in ops {
                now += Duration::from_micros(dt_us);
                let decision = match op {
                    Op::Arm(f) => Some(sv.request_arm(now, f)),
                    Op::Disarm(f) => Some(sv.request_disarm(now, f)),
                    Op::Mode(m) => Some(sv.request_mode(now, m)),
                    Op::Setpoint => Some(sv.setpoint_received(now)),
                    Op::Fused => { sv.odometry_fused(now); None }
                    Op::Refused => { sv.odometry_refused(now, "gate"); None }
                    Op::Tick => {
                        for e in sv.tick(now) { check_text(&e.text()); }
                        None
                    }
                };
                if let Some(d) = decision {
                    if let Some(t) = &d.text { check_text(t); }
                    for e in &d.events { check_text(&e.text()); }
                    if d.result != CommandResult::Accepted {
                        prop_assert!(d.events.is_empty());
                    }
                }
                prop_assert_eq!(sv.thrust_allowed(), sv.armed());
                if sv.failsafe().is_some() {
                    prop_assert_eq!(sv.mode(), Mode::Surface);
                    prop_assert_eq!(sv.system_status(), SystemStatus::Critical);
                } else if sv.armed() {
                    prop_assert_eq!(sv.system_status(), SystemStatus::Active);
                } else {
                    prop_assert_eq!(sv.system_status(), SystemStatus::Standby);
                }
                if sv.hold_request().target == Target::Setpoint {
                    prop_assert_eq!(sv.mode(), Mode::Guided);
                }
            }
        }
    }
}
