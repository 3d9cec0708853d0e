//! `holdfast identify --vehicle`: the core arms itself (the command is the operator's
//! consent), holds the start pose in POSHOLD and lets [`Excitation`] replace the law's force
//! in one DOF at a time; a disarm, a mode change or a failsafe stops it at once.

use std::time::{Duration, Instant};

use nalgebra::DVector;

use super::Core;
use crate::config::Dof;
use crate::identify::excite::{Action, Excitation, Phase, Pose, Window};
use crate::supervisor::FailsafeReason;
use crate::types::{GcsOut, Mode, Severity};

/// The innovation gate while a DOF is forced, sigma: open, bar a broken sensor.
const FORCED_GATE_SIGMA: f64 = 1.0e3;

/// No estimate this long after the start: the run ends before arming.
const NO_ODOMETRY_TIMEOUT: Duration = Duration::from_secs(30);

/// How a live identification ended.
#[derive(Debug, Clone, PartialEq)]
pub struct ExcitationOutcome {
    /// The DOFs excited, with their sample-time windows.
    pub windows: Vec<Window>,
    /// Why it stopped early, if it did.
    pub aborted: Option<String>,
}

/// The core's side of a live identification.
pub(super) struct LiveExcitation {
    pub excitation: Excitation,
    /// The last sample applied an excitation force (its end resets the reference).
    forcing: bool,
    /// The law's force in the forced DOF when the forcing began (buoyancy residue, current):
    /// the relay swings about it.
    bias: Option<f64>,
    announced_windows: usize,
    ended_at: Option<Instant>,
    /// First tick without an estimate, before the start.
    waiting_since: Option<Instant>,
}

impl Core {
    /// Installs the excitation of a live identification: from the next valid estimate the
    /// core switches to POSHOLD, arms and runs it.
    pub fn set_excitation(&mut self, excitation: Excitation) {
        self.excitation = Some(LiveExcitation {
            excitation,
            forcing: false,
            bias: None,
            announced_windows: 0,
            ended_at: None,
            waiting_since: None,
        });
    }

    /// The outcome once the excitation has ended and the vehicle has held for the settle
    /// time after it; `None` while it runs (or without one).
    pub fn excitation_outcome(&self, now: Instant) -> Option<ExcitationOutcome> {
        let live = self.excitation.as_ref()?;
        let ended = live.ended_at?;
        let e = &live.excitation;
        let aborted = match e.phase() {
            Phase::Aborted(why) => Some(why.clone()),
            _ => None,
        };
        let hold = if aborted.is_some() {
            Duration::try_from_secs_f64(e.plan().settle_s).unwrap_or(Duration::ZERO)
        } else {
            Duration::ZERO
        };
        (now.saturating_duration_since(ended) >= hold).then(|| ExcitationOutcome {
            windows: e.windows().to_vec(),
            aborted,
        })
    }

    /// The estimated body velocity in `dof` (0 if it is not controlled).
    fn body_velocity(&self, dof: Dof) -> f64 {
        let v_body = self
            .controller
            .layout()
            .ned_to_body(&self.filter.velocity_ned(), self.filter.heading_rad());
        self.dof_index(dof).map_or(0.0, |i| v_body[i])
    }

    /// The pose measured this sample (`y`, controlled DOFs' order), else the estimate; the
    /// axes not controlled as the last odometry reported them.
    fn excitation_pose(&self, y: Option<&DVector<f64>>) -> Pose {
        let estimate;
        let pose = match y {
            Some(y) => y,
            None => {
                estimate = self.filter.pose_ned();
                &estimate
            }
        };
        let mut p = Pose {
            position_ned_m: self.last_position_ned_m,
            roll_rad: self.last_tilt_rad[0],
            pitch_rad: self.last_tilt_rad[1],
            ..Pose::default()
        };
        for (i, d) in self.dofs.iter().enumerate() {
            match d {
                Dof::X | Dof::Y | Dof::Z => p.position_ned_m[d.index()] = pose[i],
                Dof::Roll => p.roll_rad = pose[i],
                Dof::Pitch => p.pitch_rad = pose[i],
                Dof::Yaw => p.yaw_rad = pose[i],
            }
        }
        p
    }

    /// The tick's part: arm once the estimate is valid, stop on a disarm, a mode change or a
    /// failsafe, and tell the GCS what runs.
    pub(super) fn excitation_tick(&mut self, now: Instant, out: &mut Vec<GcsOut>) {
        let t = self.t(now);
        let Some(live) = self.excitation.as_ref() else {
            return;
        };
        let waiting = *live.excitation.phase() == Phase::Waiting;
        if waiting {
            if !self.supervisor.estimate_valid(t) || !self.filter.is_initialized() {
                let Some(since) = self
                    .excitation
                    .as_mut()
                    .map(|l| *l.waiting_since.get_or_insert(now))
                else {
                    return;
                };
                if now.saturating_duration_since(since) >= NO_ODOMETRY_TIMEOUT
                    && let Some(live) = self.excitation.as_mut()
                {
                    live.excitation.abort(format!(
                        "no odometry from the vehicle within {} s (is --vehicle the right URL, the vehicle on?)",
                        NO_ODOMETRY_TIMEOUT.as_secs()
                    ));
                    live.ended_at = Some(now);
                    out.push(text(
                        Severity::Critical,
                        "identify: no odometry, not started",
                    ));
                }
                return;
            }
            let mode = self.supervisor.request_mode(t, Mode::PosHold.custom_mode());
            let arm = self.supervisor.request_arm(t, false);
            for d in [&mode, &arm] {
                let mut o = super::Outputs::default();
                self.decision(&mut o, d);
                out.extend(o.out.into_iter().map(|(_, m)| m));
            }
            if self.supervisor.armed() && self.supervisor.mode() == Mode::PosHold {
                self.home = Some(self.filter.pose_ned());
                let t_s = self.last_time_usec as f64 * 1e-6;
                let pose = self.excitation_pose(None);
                if let Some(live) = self.excitation.as_mut() {
                    live.excitation.begin(t_s, pose);
                }
                out.push(text(Severity::Info, "identify: armed, holding the start"));
            }
            return;
        }
        let stop = if let Some(f) = self.supervisor.failsafe() {
            Some(
                match f {
                    FailsafeReason::OdometryTimeout { .. } => "failsafe: odometry lost",
                    FailsafeReason::GcsLost { .. } => "failsafe: ground station lost",
                    FailsafeReason::Thrusters => "failsafe: the thrusters cannot hold",
                }
                .to_string(),
            )
        } else if !self.supervisor.armed() {
            Some("disarmed".to_string())
        } else if self.supervisor.mode() != Mode::PosHold {
            Some(format!("mode changed to {}", self.supervisor.mode().name()))
        } else {
            None
        };
        let Some(live) = self.excitation.as_mut() else {
            return;
        };
        if let Some(why) = stop {
            live.excitation.abort(why);
        }
        let windows = live.excitation.windows();
        if windows.len() > live.announced_windows {
            live.announced_windows = windows.len();
            if let Some(w) = windows.last() {
                out.push(text(
                    Severity::Info,
                    &format!(
                        "identify: exciting {} for {:.0} s",
                        w.dof.name(),
                        live.excitation.plan().excite_s
                    ),
                ));
            }
        }
        if live.excitation.finished() && live.ended_at.is_none() {
            live.ended_at = Some(now);
            out.push(match live.excitation.phase() {
                Phase::Aborted(why) => text(
                    Severity::Critical,
                    &format!("identify: stopped, holding: {why}"),
                ),
                _ => text(Severity::Info, "identify: excitation done"),
            });
        }
    }

    /// The control step's part, before the law: the action for this sample. On a forced DOF
    /// the law's integrator is held (marked saturated); when forcing ends the reference
    /// restarts at the estimate toward the start pose, so the return is smooth.
    pub(super) fn excitation_action(&mut self, time_usec: u64, y: Option<&DVector<f64>>) -> Action {
        if self.excitation.is_none() {
            // The daemon's own path: nothing to do, nothing allocated.
            return Action::Hold;
        }
        self.approach_start_depth();
        let mut pose = self.excitation_pose(y);
        if let Some(dof) = self
            .excitation
            .as_ref()
            .and_then(|l| l.excitation.excited())
        {
            pose.velocity = self.body_velocity(dof);
        }
        let saturated = self.saturated.iter().position(|&s| s).map(|i| self.dofs[i]);
        let Some(live) = self.excitation.as_mut() else {
            return Action::Hold;
        };
        let action = live
            .excitation
            .step(time_usec as f64 * 1e-6, &pose, saturated);
        let forcing = matches!(action, Action::Force { .. });
        let (started, stopped) = (!live.forcing && forcing, live.forcing && !forcing);
        live.forcing = forcing;
        if !forcing {
            live.bias = None;
        }
        // While forced the gate stays open: the filter's model is least right there.
        if started {
            self.filter.set_gate_sigma(FORCED_GATE_SIGMA);
        }
        if let Action::Force { dof, .. } = action
            && let Some(i) = self.dof_index(dof)
        {
            self.saturated[i] = true;
        }
        if stopped {
            self.filter
                .set_gate_sigma(self.config.estimator.innovation_gate_sigma);
            let (p, v) = (self.filter.pose_ned(), self.filter.velocity_ned());
            let _ = self.reference.reset(&p, &v);
            if let Some(target) = &self.target {
                let _ = self.reference.set_target(target);
            }
        }
        action
    }

    /// On the way to the start depth, the hold's target depth is the start's (set after the
    /// arming's hold request, which targets where the vehicle armed).
    fn approach_start_depth(&mut self) {
        let Some(live) = self.excitation.as_ref() else {
            return;
        };
        if !matches!(live.excitation.phase(), Phase::Approach { .. }) {
            return;
        }
        let depth_m = live.excitation.start().position_ned_m[2];
        let (Some(i), Some(target)) = (self.dof_index(Dof::Z), self.target.as_mut()) else {
            return;
        };
        if target[i] != depth_m {
            target[i] = depth_m;
            let _ = self.reference.set_target(target);
        }
    }

    /// Whether an excitation force is being applied.
    pub(super) fn excitation_forcing(&self) -> bool {
        self.excitation.as_ref().is_some_and(|l| l.forcing)
    }

    /// After the allocation of a forced sample: the filter's input in the forced DOF less the
    /// base model's quadratic damping at the estimated speed. The design's model is linear
    /// (right at rest, where it holds); forced to 0.3-0.5 m/s its prediction would run far
    /// ahead of the vehicle and the gate would refuse every sample.
    pub(super) fn excitation_filter_input(&mut self, action: Action) {
        let Action::Force { dof, .. } = action else {
            return;
        };
        let Some(i) = self.dof_index(dof) else {
            return;
        };
        let v = self.body_velocity(dof);
        let d_quad = self.config.vehicle.damping_quadratic[dof.index()];
        self.tau_applied[i] -= d_quad * v.abs() * v;
    }

    /// Replaces the law's force in the forced DOF by the relay's, about the law's force when
    /// the forcing began.
    pub(super) fn apply_excitation(&mut self, action: Action, tau: &mut DVector<f64>) {
        let Action::Force { dof, tau: f } = action else {
            return;
        };
        let (Some(i), Some(live)) = (self.dof_index(dof), self.excitation.as_mut()) else {
            return;
        };
        tau[i] = *live.bias.get_or_insert(tau[i]) + f;
    }
}

fn text(severity: Severity, text: &str) -> GcsOut {
    GcsOut::StatusText {
        severity,
        text: text.to_string(),
    }
}
