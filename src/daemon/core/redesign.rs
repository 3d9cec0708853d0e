//! Re-designs off the control path: a weight or noise change (PARAM_SET) and a new operating
//! point from the gain schedule ([`crate::schedule`]) are both a [`Redesign`] handed out in
//! [`Outputs::redesign`](super::Outputs) or [`TickOut::redesign`](super::TickOut); the
//! server runs [`Redesign::run`] on a blocking thread (the in-process scenario at the step
//! it is asked) and gives the result to [`Core::finish_redesign`], which swaps the gains and
//! filter in bumplessly. One design is in flight at a time: weight changes made meanwhile
//! queue, and the schedule asks again at the next tick after it ends, so neither is lost.

use super::{Core, Outputs, Route};
use crate::config::{Config, Dof};
use crate::control::{ControlGains, Controller};
use crate::design::{Design, DesignError, OperatingPoint};
use crate::estimator::KalmanMatrices;
use crate::params::Proposal;
use crate::supervisor::Target;
use crate::types::{GcsOut, Severity};

/// A design to run off the control path.
#[derive(Debug, Clone)]
pub enum Redesign {
    /// A weight or noise change, designed at the schedule's operating point.
    Params {
        proposal: Proposal,
        op: OperatingPoint,
    },
    /// The schedule's operating point moved: the configuration in force, designed there.
    OperatingPoint { config: Config, op: OperatingPoint },
}

impl Redesign {
    /// The configuration the design is made from.
    pub fn config(&self) -> &Config {
        match self {
            Redesign::Params { proposal, .. } => proposal.config(),
            Redesign::OperatingPoint { config, .. } => config,
        }
    }

    /// The operating point the design is made at.
    pub fn operating_point(&self) -> OperatingPoint {
        match self {
            Redesign::Params { op, .. } | Redesign::OperatingPoint { op, .. } => *op,
        }
    }

    /// Runs the design (seconds of CPU at most: never on the control thread).
    pub fn run(&self) -> Result<Design, DesignError> {
        crate::design::for_operating_point(self.config(), &self.operating_point())
    }
}

/// Largest reference speed (m/s, rad/s, any axis) at which the hold counts as at rest.
const REFERENCE_AT_REST: f64 = 1e-3;

/// The operator's words for an operating point.
pub(super) fn op_text(op: &OperatingPoint) -> String {
    let heading_deg = op.heading_rad.to_degrees().rem_euclid(360.0);
    if op.current_speed_mps > 0.0 {
        format!(
            "design at current {:.2} m/s toward {:.0} deg, heading {heading_deg:.0} deg",
            op.current_speed_mps,
            op.current_toward_rad.to_degrees().rem_euclid(360.0),
        )
    } else {
        format!("design for still water, heading {heading_deg:.0} deg")
    }
}

impl Core {
    /// The heading the hold keeps: the target's when yaw is controlled and a hold is
    /// running, else the estimate's.
    pub(super) fn held_heading_rad(&self) -> f64 {
        let yaw = self.dof_index(Dof::Yaw);
        match (yaw, &self.target) {
            (Some(i), Some(t)) if self.reference_live => t[i],
            _ => self.filter.heading_rad(),
        }
    }

    /// The current that pushes on the vehicle while it holds station (NED m/s): the force
    /// the thrusters apply, read as the current it balances (the inversion of the CUR_SPD
    /// telemetry, [`Self::equivalent_current_ned`]). Only while armed, holding a pose or
    /// setpoint with the reference at rest, where the applied force balances the
    /// disturbance on average. The integrator's force alone (`disturbance_ned`) is not used:
    /// the filter's model lacks the disturbance, so part of the balance sits in the state
    /// feedback and the integrator's share over-reads the current (0.75 m/s for the SITL's
    /// 0.5 m/s of paper sec. 4.2, against 0.5 from the applied force).
    /// Only under integral LQG: the feed-forward of a design at the operating point cancels
    /// the current, which in plain LQG would act as a slow integrator, and plain LQG is kept
    /// as the law without integral action (paper sec. 4.2's baseline).
    fn holding_current_ned_mps(&self) -> Option<[f64; 2]> {
        if self.control_mode() != crate::config::ControlMode::Ilqg {
            return None;
        }
        let holding = matches!(
            self.supervisor.hold_request().target,
            Target::HoldCurrentPose | Target::Setpoint
        );
        let reference_at_rest = self.law_inputs.reference.velocity.amax() < REFERENCE_AT_REST;
        if !(self.supervisor.thrust_allowed()
            && self.filter.is_initialized()
            && self.reference_live
            && holding
            && reference_at_rest)
        {
            return None;
        }
        let psi = self.filter.heading_rad();
        let tau_ned = self.controller.layout().body_to_ned(&self.tau_applied, psi);
        let get = |want: Dof| {
            self.dofs
                .iter()
                .position(|d| *d == want)
                .map(|i| tau_ned[i])
        };
        // The disturbance is what the applied force cancels.
        let (f_n, f_e) = (-get(Dof::X)?, -get(Dof::Y)?);
        Some(self.equivalent_current_ned(f_n, f_e))
    }

    /// The schedule's part of the tick: takes the current estimate and, when no design is in
    /// flight and the operating point moved, asks for one. Its clock is the vehicle's (the
    /// latest sample's `time_usec`), so a lockstep run schedules the same at any speed.
    pub(super) fn schedule_tick(&mut self) -> Option<Redesign> {
        let t_s = self.last_time_usec as f64 * 1e-6;
        match self.holding_current_ned_mps() {
            Some(v) => {
                self.schedule.observe(t_s, v);
            }
            None => self.schedule.pause(),
        }
        if self.redesign_in_flight {
            return None;
        }
        let op = self.schedule.poll(t_s, self.held_heading_rad())?;
        tracing::debug!("gain schedule: {}", op_text(&op));
        self.redesign_in_flight = true;
        Some(Redesign::OperatingPoint {
            config: self.params.config().clone(),
            op,
        })
    }

    /// Swaps a design in: the law (checked first, nothing changes if it refuses the gains),
    /// the filter's matrices, then the rest rebuilt by `apply_live` so the law takes over
    /// bumplessly. On a refusal the previous gains stay.
    pub(super) fn swap_design(&mut self, design: &Design) -> Result<(), String> {
        let gains = ControlGains::from_design(design);
        Controller::new(&self.params.config().controller, gains.clone())
            .map_err(|e| e.to_string())?;
        self.filter
            .replace_matrices(KalmanMatrices::from_design(design))
            .map_err(|e| e.to_string())?;
        let previous = std::mem::replace(&mut self.gains, gains);
        if let Err(reason) = self.apply_live() {
            self.gains = previous;
            let _ = self.apply_live();
            return Err(reason);
        }
        self.ke = self.gains.ke.clone();
        self.predicted_rms = (
            design.predicted.rms_position_m,
            design.predicted.rms_heading_rad,
        );
        Ok(())
    }

    /// The end of a re-design: swaps it in bumplessly (or keeps the previous gains and says
    /// why), then starts the next queued weight change, if any.
    pub fn finish_redesign(&mut self, r: Redesign, result: Result<Design, DesignError>) -> Outputs {
        self.redesign_in_flight = false;
        let mut o = match r {
            Redesign::Params { proposal, op } => self.finish_param_redesign(proposal, op, result),
            Redesign::OperatingPoint { op, .. } => self.finish_schedule_redesign(op, result),
        };
        while let Some((next, value)) = self.redesign_queue.pop_front() {
            let mut more = Outputs::default();
            self.param_set(&mut more, &next, value);
            o.out.append(&mut more.out);
            if more.redesign.is_some() {
                o.redesign = more.redesign;
                break;
            }
        }
        o
    }

    fn finish_schedule_redesign(
        &mut self,
        op: OperatingPoint,
        result: Result<Design, DesignError>,
    ) -> Outputs {
        let mut o = Outputs::default();
        let failure = match result {
            Ok(design) => match self.swap_design(&design) {
                Ok(()) => {
                    self.schedule.adopted(op);
                    let text = op_text(&op);
                    tracing::info!("gain schedule: {text}");
                    o.out.push((
                        Route::All,
                        GcsOut::StatusText {
                            severity: Severity::Info,
                            text,
                        },
                    ));
                    return o;
                }
                Err(reason) => reason,
            },
            Err(e) => e.to_string(),
        };
        tracing::warn!(
            "gain schedule: {} failed, previous gains kept: {failure}",
            op_text(&op)
        );
        if self.schedule.failed() {
            let mut text = format!("schedule: design failed, gains kept: {failure}");
            text.truncate(text.char_indices().nth(100).map_or(text.len(), |(i, _)| i));
            o.out.push((
                Route::All,
                GcsOut::StatusText {
                    severity: Severity::Warning,
                    text,
                },
            ));
        }
        o
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;
    use std::time::{Duration, Instant};

    use nalgebra::Vector3;

    use super::*;
    use crate::daemon::core::{Sender, TickOut};
    use crate::link::LinkStats;
    use crate::types::{GcsRequest, Mode, Odometry, ThrusterCommand};

    const GCS: Sender = Sender {
        system: 255,
        component: 190,
    };

    /// The core at 50 Hz with its own clock.
    struct Rig {
        core: Core,
        base: Instant,
        k: u64,
    }

    impl Rig {
        fn new() -> Rig {
            let config = Config::builtin_default().expect("built-in config");
            let mut r = Rig {
                core: Core::new(config, &BTreeMap::new()).expect("core"),
                base: Instant::now(),
                k: 0,
            };
            for _ in 0..5 {
                r.sample(0.0);
            }
            r
        }

        fn armed_holding() -> Rig {
            let mut r = Rig::new();
            r.gcs(GcsRequest::Arm { force: false });
            r.gcs(GcsRequest::SetMode(Mode::PosHold));
            r.sample(0.0);
            assert!(r.core.supervisor.armed(), "armed");
            r
        }

        fn now(&self) -> Instant {
            self.base + Duration::from_millis(20 * self.k)
        }

        /// A sample of the vehicle at rest, `north_m` north of the origin, heading north, with
        /// a millimetre of sensor jitter (identical samples are a frozen sensor).
        fn sample(&mut self, north_m: f64) -> ThrusterCommand {
            self.k += 1;
            let jitter_m = 1e-3 * ((self.k * 7 % 13) as f64 - 6.0) / 6.0;
            let o = Odometry {
                time_usec: 20_000 * self.k,
                position_ned_m: Vector3::new(north_m + jitter_m, -jitter_m, 0.0),
                roll_rad: 0.0,
                pitch_rad: 0.0,
                yaw_rad: 0.0,
                velocity_body_mps: Vector3::zeros(),
                rates_body_radps: Vector3::zeros(),
                position_variance_m2: None,
                yaw_variance_rad2: None,
                velocity_variance: None,
            };
            let step = self.core.on_odometry(self.now(), &o);
            step.command.expect("every sample is answered")
        }

        fn gcs(&mut self, req: GcsRequest) -> Outputs {
            self.core.on_gcs(self.now(), GCS, req, None)
        }

        fn tick(&mut self) -> TickOut {
            self.core.tick(self.now(), 0, &LinkStats::default(), 0)
        }

        /// Puts the schedule's filtered current at `current_ned_mps` (settled).
        fn settle_current(&mut self, current_ned_mps: [f64; 2]) {
            self.core.schedule.pause();
            self.core.schedule.observe(0.0, current_ned_mps);
            self.core.schedule.observe(1e6, current_ned_mps);
            self.core.schedule.pause();
        }

        /// Lets the minimum interval between requests pass (in samples: the schedule runs on
        /// the vehicle's clock).
        fn wait_interval(&mut self) {
            let s = self.core.config.schedule.min_interval_s;
            for _ in 0..=(s * 50.0).ceil() as u64 {
                self.sample(0.0);
            }
        }
    }

    fn texts(o: &Outputs) -> Vec<(Severity, String)> {
        o.out
            .iter()
            .filter_map(|(_, m)| match m {
                GcsOut::StatusText { severity, text } => Some((*severity, text.clone())),
                _ => None,
            })
            .collect()
    }

    fn asked(t: TickOut) -> Redesign {
        t.redesign.expect("the schedule asks for a design")
    }

    #[test]
    fn a_failed_operating_point_design_keeps_the_gains_and_says_so_once_per_episode() {
        let mut r = Rig::new();
        r.settle_current([0.5, 0.0]);
        let first = asked(r.tick());
        let op = first.operating_point();
        assert!((op.current_speed_mps - 0.5).abs() < 1e-9, "{op:?}");
        assert!(
            r.tick().redesign.is_none(),
            "a second request while one runs"
        );
        let kx = r.core.gains.kx.clone();
        let rms = r.core.predicted_rms;
        let o = r.core.finish_redesign(first, Err(DesignError::NoDofs));
        let said = texts(&o);
        assert_eq!(said.len(), 1, "{said:?}");
        assert_eq!(said[0].0, Severity::Warning);
        assert!(said[0].1.contains("gains kept"), "{said:?}");
        assert_eq!(r.core.gains.kx, kx, "the failed design's gains were taken");
        assert_eq!(r.core.predicted_rms, rms);
        assert_eq!(r.core.schedule.designed(), OperatingPoint::still_water(0.0));
        // Inside the minimum interval: no retry. After it: a retry, which fails silently.
        assert!(
            r.tick().redesign.is_none(),
            "retried inside the minimum interval"
        );
        r.wait_interval();
        let again = asked(r.tick());
        let o = r.core.finish_redesign(again, Err(DesignError::NoDofs));
        assert!(texts(&o).is_empty(), "a second text in one failure episode");
        // A success ends the episode: swapped in and said.
        r.wait_interval();
        let third = asked(r.tick());
        let result = third.run();
        let o = r.core.finish_redesign(third, result);
        let said = texts(&o);
        assert_eq!(
            said,
            vec![(
                Severity::Info,
                "design at current 0.50 m/s toward 0 deg, heading 0 deg".to_string()
            )]
        );
        assert_eq!(r.core.schedule.designed(), op);
        // Settled: nothing more to ask.
        r.wait_interval();
        assert!(r.tick().redesign.is_none());
    }

    #[test]
    fn a_swap_is_bumpless_for_a_vehicle_at_rest() {
        let mut r = Rig::armed_holding();
        // Moved 0.2 m off the target over 4 s, held there for 40 s: the integrator pushes
        // back, thrust well off zero.
        for k in 0..200 {
            r.sample(0.2 * f64::from(k) / 200.0);
        }
        let mut before = r.sample(0.2);
        let mut step_change = 0.0f32;
        for _ in 0..2000 {
            let c = r.sample(0.2);
            step_change = before
                .controls
                .iter()
                .zip(&c.controls)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f32::max);
            before = c;
        }
        let push = before.controls.iter().map(|c| c.abs()).fold(0.0, f32::max);
        assert!(push > 0.1, "thrust {push} too small to show a bump");
        // Other gains: ten times the integral and position weights.
        let mut stiffer = r.core.params.config().clone();
        for q in stiffer.controller.q_integral.iter_mut() {
            *q *= 10.0;
        }
        for q in stiffer.controller.q_position.iter_mut() {
            *q *= 10.0;
        }
        let design = crate::design::for_config(&stiffer).expect("design");
        let new_ke = ControlGains::from_design(&design).ke;
        assert!(
            (&new_ke - &r.core.gains.ke).norm() > 0.5 * r.core.gains.ke.norm(),
            "the gains hardly change"
        );
        let op = OperatingPoint {
            current_speed_mps: 0.4,
            current_toward_rad: 1.0,
            heading_rad: 0.0,
        };
        let swap = Redesign::OperatingPoint {
            config: r.core.params.config().clone(),
            op,
        };
        let o = r.core.finish_redesign(swap, Ok(design));
        assert_eq!(texts(&o).len(), 1);
        assert_eq!(r.core.gains.ke, new_ke, "not swapped in");
        let after = r.sample(0.2);
        let jump = before
            .controls
            .iter()
            .zip(&after.controls)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max);
        assert!(
            jump <= step_change + 0.01,
            "swap moved a thruster by {jump} (a step without swap: {step_change})"
        );
    }

    #[test]
    fn weight_changes_and_operating_point_designs_do_not_lose_each_other() {
        let mut r = Rig::new();
        let east = std::f64::consts::FRAC_PI_2;
        r.settle_current([0.0, 0.5]);
        let op_design = asked(r.tick());
        // A weight change while the operating-point design runs: queued, not lost.
        let o = r.gcs(GcsRequest::ParamSet {
            name: "Q_POS_X".into(),
            value: 5.0,
        });
        assert!(o.redesign.is_none(), "a second design while one runs");
        let result = op_design.run();
        let o = r.core.finish_redesign(op_design, result);
        let Some(Redesign::Params { proposal, op }) = o.redesign else {
            panic!("the queued weight change did not start: {:?}", o.redesign);
        };
        assert_eq!(proposal.config().controller.q_position[0], 5.0);
        assert!(
            (op.current_speed_mps - 0.5).abs() < 1e-9
                && (op.current_toward_rad - east).abs() < 1e-9,
            "the weight change is not designed at the operating point: {op:?}"
        );
        let p = Redesign::Params { proposal, op };
        let result = p.run();
        let o = r.core.finish_redesign(p, result);
        assert!(o.redesign.is_none());
        assert_eq!(r.core.params.config().controller.q_position[0], 5.0);
        // The other way: the current moves while a weight change runs; the schedule asks
        // after it, with the new weights.
        let o = r.gcs(GcsRequest::ParamSet {
            name: "Q_POS_Y".into(),
            value: 3.0,
        });
        let weights = o.redesign.expect("a weight change designs");
        r.settle_current([1.0, 0.0]);
        r.wait_interval();
        assert!(r.tick().redesign.is_none(), "asked while a design runs");
        let result = weights.run();
        r.core.finish_redesign(weights, result);
        let next = asked(r.tick());
        assert!(matches!(next, Redesign::OperatingPoint { .. }));
        assert_eq!(next.config().controller.q_position, vec![5.0, 3.0, 1.0]);
        assert!((next.operating_point().current_speed_mps - 1.0).abs() < 1e-9);
    }
}
