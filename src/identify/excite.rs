//! The excitation of `holdfast identify --vehicle`: one DOF at a time, a relay on its own
//! position, while the base design holds the others. Pure: the core feeds it the sample time
//! and the estimate, it answers with the force of the excited DOF (or none: hold).
//!
//! Why a relay: the force flips sign each time the DOF's offset from the start, plus the
//! distance the next half cycle's force needs to stop it (m_eff v^2 / 2F with the base
//! model's m_eff, drag ignored: an overestimate), reaches `relay_fraction` of the box. So the
//! vehicle stays inside the box whatever its (unknown) damping, and every half cycle has an
//! acceleration, a near-steady run and a braking phase: rich in both m_eff and damping. The
//! amplitude steps through [`LEVELS`] of the cap from cycle to cycle, so the damping is seen at
//! several speeds. A half cycle that does not reach the threshold flips after
//! `half_cycle_max_s`.

use crate::config::Dof;
use crate::control::wrap_pi;

/// Amplitudes of successive cycles (both halves of a cycle alike, so the vehicle does not
/// drift to one side), as fractions of the thrust cap.
pub const LEVELS: [f64; 4] = [1.0, 0.4, 0.7, 0.25];

/// A settle ends once the vehicle is back within this fraction of the box of the start...
pub const RETURNED_FRACTION: f64 = 0.1;
/// ... and this close to the start heading, rad.
pub const RETURNED_ANGLE_RAD: f64 = 0.1;
/// Not back after this many settle times: the run stops.
pub const RETURN_MAX_FACTOR: f64 = 6.0;
/// The slowest descent to the start depth allowed for, m/s (the time given is this plus the
/// return time).
pub const APPROACH_MIN_SPEED_MPS: f64 = 0.1;

/// Saturated this long while exciting, the amplitude is lowered by [`BACKOFF_FACTOR`], s.
pub const BACKOFF_AFTER_S: f64 = 1.0;
/// Factor of each back-off.
pub const BACKOFF_FACTOR: f64 = 0.8;
/// Free of saturation this long, one back-off is undone, s.
pub const RECOVER_AFTER_S: f64 = 5.0;
/// Below this fraction of the cap the run stops instead.
pub const MIN_AMPLITUDE: f64 = 0.25;

/// What to excite and within which limits.
#[derive(Debug, Clone, PartialEq)]
pub struct ExcitePlan {
    /// The DOFs to excite, in order (each must be controlled by the base design).
    pub dofs: Vec<Dof>,
    /// The DOFs the base design holds (the return to the start is judged on these).
    pub held: Vec<Dof>,
    /// Half-width of the safety box around the start point, m, in each NED axis.
    pub box_m: f64,
    /// Excitation force cap, fraction of the DOF's `controller.tau_max`.
    pub max_thrust: f64,
    /// Length of one DOF's excitation, s.
    pub excite_s: f64,
    /// Hold before the first and after each DOF, s: at least this long, and until the vehicle
    /// is back at the start.
    pub settle_s: f64,
    /// The relay flips at this fraction of the box (position DOFs).
    pub relay_fraction: f64,
    /// The relay's heading threshold for yaw (roll, pitch: the same angle), rad.
    pub relay_angle_rad: f64,
    /// A half cycle flips after this long even below the threshold, s.
    pub half_cycle_max_s: f64,
    /// Saturated allocation for this long while holding (not exciting) aborts the run, s.
    pub saturation_abort_s: f64,
    /// Roll or pitch beyond this aborts the run, rad (they may be uncontrolled).
    pub max_tilt_rad: f64,
    /// The depth to excite at (NED z, m): the base design takes the vehicle there from where
    /// it armed before the first settle. `None`: where it armed.
    pub start_depth_m: Option<f64>,
}

impl ExcitePlan {
    /// The plan with the defaults for `dofs`, `box_m`, `max_thrust`.
    pub fn new(dofs: Vec<Dof>, box_m: f64, max_thrust: f64) -> ExcitePlan {
        ExcitePlan {
            held: dofs.clone(),
            dofs,
            box_m,
            max_thrust,
            excite_s: 120.0,
            settle_s: 10.0,
            relay_fraction: 0.5,
            relay_angle_rad: 1.0,
            half_cycle_max_s: 20.0,
            saturation_abort_s: 30.0,
            max_tilt_rad: 0.5,
            start_depth_m: None,
        }
    }
}

/// What the excitation reads each sample: NED position (m), Euler angles (rad, measured
/// even where uncontrolled) and the
/// estimated body velocity of the DOF being excited (m/s or rad/s).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Pose {
    pub position_ned_m: [f64; 3],
    pub roll_rad: f64,
    pub pitch_rad: f64,
    pub yaw_rad: f64,
    pub velocity: f64,
}

/// One DOF's excitation and the settle after it: sample times (s) of its start and end.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Window {
    pub dof: Dof,
    pub start_s: f64,
    pub end_s: f64,
}

/// Where the run stands.
#[derive(Debug, Clone, PartialEq)]
pub enum Phase {
    /// Not started: waiting for the estimate and the arming.
    Waiting,
    /// Going to the start depth (`ExcitePlan::start_depth_m`) from `from_m`; given up at
    /// `give_up_s`.
    Approach { from_m: f64, give_up_s: f64 },
    /// Holding before DOF `k` (or, with `k` = the number of DOFs, before the end).
    Settle { k: usize, until_s: f64 },
    /// Exciting DOF `k`.
    Excite {
        k: usize,
        until_s: f64,
        sign: f64,
        level: usize,
        half_started_s: f64,
    },
    /// Every DOF excited and the vehicle settled.
    Done,
    /// Stopped early; the reason says why.
    Aborted(String),
}

/// What the core does this sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Action {
    /// Hold the start pose with the base design.
    Hold,
    /// Hold, but apply `tau` (N or N m, body) in `dof` instead of the law's value.
    Force { dof: Dof, tau: f64 },
}

/// The excitation's state.
#[derive(Debug, Clone)]
pub struct Excitation {
    plan: ExcitePlan,
    /// `controller.tau_max` of each planned DOF.
    tau_max: Vec<f64>,
    /// The base model's m_eff (rigid body plus added) of each planned DOF.
    m_eff: Vec<f64>,
    phase: Phase,
    start: Pose,
    windows: Vec<Window>,
    saturated_since_s: Option<f64>,
    /// The excited DOF's amplitude, fraction of the cap: lowered while the thrusters saturate.
    amplitude: f64,
    /// Since when (s) no saturation was reported, for the recovery.
    clear_since_s: f64,
}

impl Excitation {
    /// `tau_max[k]` is the force limit of `plan.dofs[k]`, `m_eff[k]` its base model's mass
    /// (or inertia) with the added mass.
    pub fn new(plan: ExcitePlan, tau_max: Vec<f64>, m_eff: Vec<f64>) -> Excitation {
        Excitation {
            plan,
            tau_max,
            m_eff,
            phase: Phase::Waiting,
            start: Pose::default(),
            windows: Vec::new(),
            saturated_since_s: None,
            amplitude: 1.0,
            clear_since_s: 0.0,
        }
    }

    pub fn plan(&self) -> &ExcitePlan {
        &self.plan
    }

    pub fn phase(&self) -> &Phase {
        &self.phase
    }

    /// The excitation windows so far (the one in progress is not among them).
    pub fn windows(&self) -> &[Window] {
        &self.windows
    }

    /// The DOF being excited now, if any.
    pub fn excited(&self) -> Option<Dof> {
        match self.phase {
            Phase::Excite { k, .. } => self.plan.dofs.get(k).copied(),
            _ => None,
        }
    }

    /// Done or aborted.
    pub fn finished(&self) -> bool {
        matches!(self.phase, Phase::Done | Phase::Aborted(_))
    }

    /// The start pose: where the vehicle armed, at `start_depth_m` when given.
    pub fn start(&self) -> &Pose {
        &self.start
    }

    /// The start: the vehicle is armed and holding `pose` at sample time `t_s`.
    pub fn begin(&mut self, t_s: f64, pose: Pose) {
        if self.phase != Phase::Waiting {
            return;
        }
        self.start = pose;
        self.phase = match self.plan.start_depth_m {
            Some(depth_m) => {
                self.start.position_ned_m[2] = depth_m;
                let dz_m = (depth_m - pose.position_ned_m[2]).abs();
                Phase::Approach {
                    from_m: pose.position_ned_m[2],
                    give_up_s: t_s
                        + RETURN_MAX_FACTOR * self.plan.settle_s
                        + dz_m / APPROACH_MIN_SPEED_MPS,
                }
            }
            None => Phase::Settle {
                k: 0,
                until_s: t_s + self.plan.settle_s,
            },
        };
    }

    /// The approach to the start depth: done once back at the start, the box around the
    /// path (depth between the arming depth and the start, widened by the box).
    fn approach(&mut self, t_s: f64, pose: &Pose, from_m: f64, give_up_s: f64) -> Action {
        let z = pose.position_ned_m[2];
        let to = self.start.position_ned_m[2];
        let (lo, hi) = (
            from_m.min(to) - self.plan.box_m,
            from_m.max(to) + self.plan.box_m,
        );
        if z < lo || z > hi {
            self.phase = Phase::Aborted(format!(
                "left the safety box on the way to the start depth {to:.2} m: depth {z:.2} m"
            ));
        } else if (z - to).abs() <= RETURNED_FRACTION * self.plan.box_m && self.back_at_start(pose)
        {
            self.phase = Phase::Settle {
                k: 0,
                until_s: t_s + self.plan.settle_s,
            };
        } else if t_s >= give_up_s {
            self.phase = Phase::Aborted(format!(
                "the hold did not bring the vehicle to the start depth {to:.2} m (now {z:.2} m) in time (is --depth below the surface and above the floor?)"
            ));
        }
        Action::Hold
    }

    /// Stops at once (a GCS disarm, a failsafe, lost odometry); the reason is kept.
    pub fn abort(&mut self, reason: String) {
        if !self.finished() {
            self.phase = Phase::Aborted(reason);
        }
    }

    /// The offset of `dof` from the start: along the start heading for x and y (body axes
    /// at the start), depth for z, wrapped angle for the rotations.
    fn offset(&self, dof: Dof, pose: &Pose) -> f64 {
        let d = [0, 1, 2].map(|i| pose.position_ned_m[i] - self.start.position_ned_m[i]);
        let (s, c) = self.start.yaw_rad.sin_cos();
        match dof {
            Dof::X => c * d[0] + s * d[1],
            Dof::Y => -s * d[0] + c * d[1],
            Dof::Z => d[2],
            Dof::Roll => wrap_pi(pose.roll_rad - self.start.roll_rad),
            Dof::Pitch => wrap_pi(pose.pitch_rad - self.start.pitch_rad),
            Dof::Yaw => wrap_pi(pose.yaw_rad - self.start.yaw_rad),
        }
    }

    /// The offset of `dof` from the start in NED (positions) or as a wrapped angle.
    fn offset_ned(&self, dof: Dof, pose: &Pose) -> f64 {
        match dof {
            Dof::X | Dof::Y | Dof::Z => {
                pose.position_ned_m[dof.index()] - self.start.position_ned_m[dof.index()]
            }
            d => self.offset(d, pose),
        }
    }

    /// One sample: `saturated` = a DOF the allocation saturated at the last sample.
    pub fn step(&mut self, t_s: f64, pose: &Pose, saturated: Option<Dof>) -> Action {
        if self.finished() || self.phase == Phase::Waiting {
            return Action::Hold;
        }
        if let Phase::Approach { from_m, give_up_s } = self.phase {
            let mut level = *pose;
            level.position_ned_m[2] = self.start.position_ned_m[2];
            if let Some(reason) = self.outside_box(&level) {
                self.phase = Phase::Aborted(format!("{reason}, going to the start depth"));
                return Action::Hold;
            }
            return self.approach(t_s, pose, from_m, give_up_s);
        }
        if let Some(reason) = self.outside_box(pose) {
            self.phase = Phase::Aborted(format!("{reason}, {}", self.context(t_s)));
            return Action::Hold;
        }
        let exciting = matches!(self.phase, Phase::Excite { .. });
        if let Some(dof) = saturated {
            let since = *self.saturated_since_s.get_or_insert(t_s);
            if exciting && t_s - since >= BACKOFF_AFTER_S {
                // Back off: the holding DOFs need the thrust the excitation takes.
                self.amplitude *= BACKOFF_FACTOR;
                self.saturated_since_s = Some(t_s);
                if self.amplitude < MIN_AMPLITUDE {
                    self.phase = Phase::Aborted(format!(
                        "the thrusters saturated in {} even at {:.0} % of --max-thrust, {} (lower --max-thrust or excite fewer DOFs at once)",
                        dof.name(),
                        100.0 * self.amplitude / BACKOFF_FACTOR,
                        self.context(t_s)
                    ));
                    return Action::Hold;
                }
            } else if !exciting && t_s - since >= self.plan.saturation_abort_s {
                self.phase = Phase::Aborted(format!(
                    "the thrusters saturated for {:.1} s, last in {}, {} (lower --max-thrust)",
                    t_s - since,
                    dof.name(),
                    self.context(t_s)
                ));
                return Action::Hold;
            }
        } else {
            if self.saturated_since_s.take().is_some() {
                self.clear_since_s = t_s;
            }
            if exciting && self.amplitude < 1.0 && t_s - self.clear_since_s >= RECOVER_AFTER_S {
                // Free of saturation for a while: recover one back-off step.
                self.amplitude = (self.amplitude / BACKOFF_FACTOR).min(1.0);
                self.clear_since_s = t_s;
            }
        }
        let n = self.plan.dofs.len();
        if let (Phase::Settle { k, .. }, Some(w)) = (&self.phase, self.windows.last_mut())
            && *k > 0
        {
            // The return and settling after an excitation belong to its window too.
            w.end_s = t_s;
        }
        match self.phase.clone() {
            Phase::Settle { until_s, .. } if t_s >= until_s && !self.back_at_start(pose) => {
                let late = t_s - until_s;
                if late >= RETURN_MAX_FACTOR * self.plan.settle_s {
                    self.phase = Phase::Aborted(format!(
                        "the hold did not bring the vehicle back to the start within {:.0} s, {}",
                        late + self.plan.settle_s,
                        self.context(t_s)
                    ));
                }
                Action::Hold
            }
            Phase::Settle { k, until_s } if t_s >= until_s => {
                if k >= n {
                    self.phase = Phase::Done;
                    return Action::Hold;
                }
                self.amplitude = 1.0;
                self.clear_since_s = t_s;
                self.windows.push(Window {
                    dof: self.plan.dofs[k],
                    start_s: t_s,
                    end_s: t_s,
                });
                self.phase = Phase::Excite {
                    k,
                    until_s: t_s + self.plan.excite_s,
                    sign: 1.0,
                    level: 0,
                    half_started_s: t_s,
                };
                self.step(t_s, pose, saturated)
            }
            Phase::Excite { k, until_s, .. } if t_s >= until_s => {
                if let Some(w) = self.windows.last_mut() {
                    w.end_s = t_s;
                }
                self.phase = Phase::Settle {
                    k: k + 1,
                    until_s: t_s + self.plan.settle_s,
                };
                Action::Hold
            }
            Phase::Excite {
                k,
                until_s,
                mut sign,
                mut level,
                mut half_started_s,
            } => {
                let dof = self.plan.dofs[k];
                let threshold = if dof.is_angular() {
                    self.plan.relay_angle_rad
                } else {
                    self.plan.relay_fraction * self.plan.box_m
                };
                // A cycle starts with the positive half: the level changes there.
                let next_level = if sign < 0.0 {
                    (level + 1) % LEVELS.len()
                } else {
                    level
                };
                let next = LEVELS[next_level];
                let cap = self.amplitude * self.plan.max_thrust * self.tau_max[k];
                let brake = (next * cap).max(f64::MIN_POSITIVE);
                let v = sign * pose.velocity;
                let stopping = if v > 0.0 {
                    self.m_eff[k] * v * v / (2.0 * brake)
                } else {
                    0.0
                };
                let reached = sign * self.offset(dof, pose) + stopping >= threshold;
                if reached || t_s - half_started_s >= self.plan.half_cycle_max_s {
                    sign = -sign;
                    level = next_level;
                    half_started_s = t_s;
                }
                if let Some(w) = self.windows.last_mut() {
                    w.end_s = t_s;
                }
                self.phase = Phase::Excite {
                    k,
                    until_s,
                    sign,
                    level,
                    half_started_s,
                };
                Action::Force {
                    dof,
                    tau: sign * LEVELS[level] * cap,
                }
            }
            _ => Action::Hold,
        }
    }

    /// Where the run stands at `t_s`, for an abort message.
    fn context(&self, t_s: f64) -> String {
        match (&self.phase, self.windows.last()) {
            (Phase::Excite { .. }, Some(w)) => {
                format!("exciting {}, {:.0} s in", w.dof.name(), t_s - w.start_s)
            }
            (_, Some(w)) => format!("settling after {}", w.dof.name()),
            (_, None) => "settling before the first DOF".to_string(),
        }
    }

    /// Within [`RETURNED_FRACTION`] of the box of the start (position) and
    /// [`RETURNED_ANGLE_RAD`] of its attitude: the next DOF starts from rest at the start.
    fn back_at_start(&self, pose: &Pose) -> bool {
        let near = RETURNED_FRACTION * self.plan.box_m;
        self.plan.held.iter().all(|&d| {
            let off = self.offset_ned(d, pose).abs();
            if d.is_angular() {
                off <= RETURNED_ANGLE_RAD
            } else {
                off <= near
            }
        })
    }

    fn outside_box(&self, pose: &Pose) -> Option<String> {
        let max = self.plan.max_tilt_rad;
        for (name, a) in [("roll", pose.roll_rad), ("pitch", pose.pitch_rad)] {
            if a.abs() > max {
                return Some(format!(
                    "tilted: {name} {a:+.2} rad beyond {max:.2} rad (lower --max-thrust)"
                ));
            }
        }
        (0..3).find_map(|i| {
            let d = pose.position_ned_m[i] - self.start.position_ned_m[i];
            (d.abs() > self.plan.box_m).then(|| {
                format!(
                    "left the safety box: {} offset {d:+.2} m beyond {:.2} m",
                    ["north", "east", "down"][i],
                    self.plan.box_m
                )
            })
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose_x(x: f64) -> Pose {
        Pose {
            position_ned_m: [x, 0.0, 0.0],
            ..Pose::default()
        }
    }

    fn plan() -> ExcitePlan {
        ExcitePlan {
            excite_s: 60.0,
            ..ExcitePlan::new(vec![Dof::X, Dof::Yaw], 2.0, 0.5)
        }
    }

    #[test]
    fn goes_to_the_start_depth_first_within_a_box_around_the_way() {
        let at = |x: f64, z: f64| Pose {
            position_ned_m: [x, 0.0, z],
            ..Pose::default()
        };
        let p = ExcitePlan {
            start_depth_m: Some(5.0),
            ..plan()
        };
        let mut e = Excitation::new(p.clone(), vec![40.0, 10.0], vec![20.0, 0.5]);
        e.begin(0.0, at(0.0, 0.0));
        assert_eq!(e.start().position_ned_m, [0.0, 0.0, 5.0]);
        // On the way down: no box trip at 3 m, no excitation; there: the first settle.
        assert_eq!(e.step(10.0, &at(0.0, 3.0), None), Action::Hold);
        assert!(matches!(e.phase(), Phase::Approach { .. }));
        assert_eq!(e.step(20.0, &at(0.0, 4.9), None), Action::Hold);
        assert_eq!(
            e.phase(),
            &Phase::Settle {
                k: 0,
                until_s: 30.0
            }
        );
        assert!(matches!(
            e.step(30.0, &at(0.0, 5.0), None),
            Action::Force { .. }
        ));
        // Sideways out of the box on the way, or below it, or never there: stopped.
        let mut side = Excitation::new(p.clone(), vec![40.0, 10.0], vec![20.0, 0.5]);
        side.begin(0.0, at(0.0, 0.0));
        side.step(1.0, &at(2.5, 1.0), None);
        assert!(
            matches!(side.phase(), Phase::Aborted(w) if w.contains("north")),
            "{:?}",
            side.phase()
        );
        let mut deep = Excitation::new(p.clone(), vec![40.0, 10.0], vec![20.0, 0.5]);
        deep.begin(0.0, at(0.0, 0.0));
        deep.step(1.0, &at(0.0, 7.5), None);
        assert!(matches!(deep.phase(), Phase::Aborted(w) if w.contains("depth 7.50")));
        let mut stuck = Excitation::new(p, vec![40.0, 10.0], vec![20.0, 0.5]);
        stuck.begin(0.0, at(0.0, 0.0));
        stuck.step(109.0, &at(0.0, 0.5), None);
        assert!(matches!(stuck.phase(), Phase::Approach { .. }));
        stuck.step(110.0, &at(0.0, 0.5), None); // 6 x 10 s + 5 m at 0.1 m/s
        assert!(matches!(stuck.phase(), Phase::Aborted(w) if w.contains("start depth 5.00")));
    }

    #[test]
    fn settles_then_excites_each_dof_and_ends() {
        let mut e = Excitation::new(plan(), vec![40.0, 10.0], vec![20.0, 0.5]);
        assert_eq!(e.step(0.0, &pose_x(0.0), None), Action::Hold);
        e.begin(0.0, pose_x(0.0));
        assert_eq!(e.step(5.0, &pose_x(0.0), None), Action::Hold);
        assert_eq!(
            e.step(10.0, &pose_x(0.0), None),
            Action::Force {
                dof: Dof::X,
                tau: 20.0
            }
        );
        // The relay flips at half the box; the cycle's second half has its first's size...
        assert_eq!(
            e.step(11.0, &pose_x(1.0), None),
            Action::Force {
                dof: Dof::X,
                tau: -20.0
            }
        );
        // ... and the next cycle the next size.
        assert_eq!(
            e.step(13.0, &pose_x(-1.0), None),
            Action::Force {
                dof: Dof::X,
                tau: LEVELS[1] * 20.0
            }
        );
        assert_eq!(e.step(70.0, &pose_x(0.0), None), Action::Hold);
        assert_eq!(
            e.step(80.0, &pose_x(0.0), None),
            Action::Force {
                dof: Dof::Yaw,
                tau: 5.0
            }
        );
        assert_eq!(e.step(140.0, &pose_x(0.0), None), Action::Hold);
        assert_eq!(e.step(150.0, &pose_x(0.0), None), Action::Hold);
        assert_eq!(e.phase(), &Phase::Done);
        let w: Vec<(Dof, f64, f64)> = e
            .windows()
            .iter()
            .map(|w| (w.dof, w.start_s, w.end_s))
            .collect();
        assert_eq!(w, vec![(Dof::X, 10.0, 80.0), (Dof::Yaw, 80.0, 150.0)]);
    }

    #[test]
    fn the_relay_flips_early_enough_to_stop_in_time() {
        let mut e = Excitation::new(plan(), vec![40.0, 10.0], vec![20.0, 0.5]);
        e.begin(0.0, pose_x(0.0));
        e.step(10.0, &pose_x(0.0), None);
        // At 0.5 m, 1.2 m/s: stopping with 20 N takes 20 x 1.44 / 40 = 0.72 m > 0.5 m left.
        let fast = Pose {
            velocity: 1.2,
            ..pose_x(0.5)
        };
        let Action::Force { tau, .. } = e.step(10.5, &fast, None) else {
            panic!("hold during the excitation");
        };
        assert!(tau < 0.0, "{tau}");
        let mut e = Excitation::new(plan(), vec![40.0, 10.0], vec![20.0, 0.5]);
        e.begin(0.0, pose_x(0.0));
        e.step(10.0, &pose_x(0.0), None);
        let slow = Pose {
            velocity: 0.2,
            ..pose_x(0.5)
        };
        assert_eq!(
            e.step(10.5, &slow, None),
            Action::Force {
                dof: Dof::X,
                tau: 20.0
            }
        );
    }

    #[test]
    fn the_next_dof_waits_until_the_vehicle_is_back() {
        let mut e = Excitation::new(plan(), vec![40.0, 10.0], vec![20.0, 0.5]);
        e.begin(0.0, pose_x(0.5));
        assert_eq!(e.step(10.0, &pose_x(0.0), None), Action::Hold);
        assert!(matches!(e.phase(), Phase::Settle { k: 0, .. }));
        assert!(matches!(
            e.step(11.0, &pose_x(0.45), None),
            Action::Force { .. }
        ));
        let mut e = Excitation::new(plan(), vec![40.0, 10.0], vec![20.0, 0.5]);
        e.begin(0.0, pose_x(0.5));
        e.step(70.0, &pose_x(0.0), None);
        assert!(
            matches!(e.phase(), Phase::Aborted(w) if w.contains("did not bring the vehicle back"))
        );
    }

    #[test]
    fn a_slow_half_cycle_flips_on_time() {
        let mut e = Excitation::new(plan(), vec![40.0, 10.0], vec![20.0, 0.5]);
        e.begin(0.0, pose_x(0.0));
        e.step(10.0, &pose_x(0.0), None);
        let Action::Force { tau, .. } = e.step(30.5, &pose_x(0.1), None) else {
            panic!("hold during the excitation");
        };
        assert!(tau < 0.0, "{tau}");
    }

    #[test]
    fn leaving_the_box_or_saturating_aborts() {
        let mut e = Excitation::new(plan(), vec![40.0, 10.0], vec![20.0, 0.5]);
        e.begin(0.0, pose_x(0.0));
        e.step(10.0, &pose_x(0.0), None);
        assert_eq!(e.step(11.0, &pose_x(2.5), None), Action::Hold);
        let Phase::Aborted(why) = e.phase() else {
            panic!("{:?}", e.phase());
        };
        assert!(why.contains("north offset +2.50 m"), "{why}");
        assert!(e.windows().len() == 1);

        let mut e = Excitation::new(plan(), vec![40.0, 10.0], vec![20.0, 0.5]);
        e.begin(0.0, pose_x(0.0));
        e.step(10.0, &pose_x(0.0), None);
        let tilted = Pose {
            pitch_rad: -0.6,
            ..pose_x(0.0)
        };
        assert_eq!(e.step(11.0, &tilted, None), Action::Hold);
        assert!(matches!(e.phase(), Phase::Aborted(w) if w.contains("pitch -0.60 rad")));

        // Saturated while holding: stop after saturation_abort_s.
        let long_settle = ExcitePlan {
            settle_s: 50.0,
            ..plan()
        };
        let mut e = Excitation::new(long_settle, vec![40.0, 10.0], vec![20.0, 0.5]);
        e.begin(0.0, pose_x(0.0));
        e.step(1.0, &pose_x(0.0), Some(Dof::X));
        e.step(2.0, &pose_x(0.0), None);
        e.step(2.5, &pose_x(0.0), Some(Dof::X));
        assert!(!e.finished(), "saturation was interrupted");
        e.step(32.6, &pose_x(0.0), Some(Dof::X));
        assert!(matches!(e.phase(), Phase::Aborted(w) if w.contains("saturated")));
    }

    #[test]
    fn saturation_while_exciting_backs_off_then_stops() {
        let mut e = Excitation::new(plan(), vec![40.0, 10.0], vec![20.0, 0.5]);
        e.begin(0.0, pose_x(0.0));
        e.step(10.0, &pose_x(0.0), None);
        e.step(10.1, &pose_x(0.0), Some(Dof::Yaw));
        let Action::Force { tau, .. } = e.step(11.1, &pose_x(0.0), Some(Dof::Yaw)) else {
            panic!("hold during the excitation");
        };
        assert!((tau - 0.8 * 20.0).abs() < 1e-9, "{tau}");
        // Five seconds free of saturation undo the back-off.
        e.step(11.2, &pose_x(0.0), None);
        let Action::Force { tau, .. } = e.step(16.3, &pose_x(0.0), None) else {
            panic!("hold during the excitation");
        };
        assert!((tau - 20.0).abs() < 1e-9, "{tau}");
        let mut t = 16.3;
        e.step(t, &pose_x(0.0), Some(Dof::Yaw));
        while !e.finished() {
            t += 0.5;
            e.step(t, &pose_x(0.0), Some(Dof::Yaw));
            assert!(t < 30.0, "never stopped");
        }
        assert!(matches!(e.phase(), Phase::Aborted(w) if w.contains("saturated in yaw even at")));
    }

    #[test]
    fn the_offset_is_along_the_start_heading() {
        let mut e = Excitation::new(
            ExcitePlan::new(vec![Dof::Y], 2.0, 0.5),
            vec![40.0],
            vec![20.0],
        );
        let start = Pose {
            yaw_rad: std::f64::consts::FRAC_PI_2,
            ..Pose::default()
        };
        e.begin(0.0, start);
        // Heading east: sway (body y) points south, so moving south is +y.
        let south = Pose {
            position_ned_m: [-0.7, 0.0, 0.0],
            ..start
        };
        assert!((e.offset(Dof::Y, &south) - 0.7).abs() < 1e-12);
        assert!(e.offset(Dof::X, &south).abs() < 1e-12);
    }
}
