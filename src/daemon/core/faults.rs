//! Sensor and link fault detection: a frozen odometry stream, the staged position-jump
//! failsafe (told from a filter that lost the vehicle), GCS link loss, thrusters that cannot
//! hold, and the refusal notices.

use std::time::{Duration, Instant};

use nalgebra::DVector;

use super::commands::event_text;
use super::{Core, Outputs, Route};
use crate::config::Dof;
use crate::control::wrap_pi;
use crate::estimator::{Fused, Measurement, RejectReason};
use crate::supervisor::FailsafeReason;
use crate::types::{GcsOut, Odometry, Severity, VehicleEvent};

/// At most one STATUSTEXT about refused odometry per this period.
const REFUSAL_TEXT_PERIOD: Duration = Duration::from_secs(5);

/// At most one STATUSTEXT about re-initializing the estimate per this much vehicle time, us.
const MODEL_RESET_TEXT_EVERY_USEC: u64 = 10_000_000;

/// Values of one odometry sample compared for the frozen-stream check (pose, velocities,
/// rates), as received.
type OdomValues = [f64; 12];

/// The state of the fault detectors (see [`Core::check_frozen`], [`Core::gate_outcome`],
/// [`Core::check_gcs`], [`Core::check_thrusters`]).
#[derive(Debug, Default)]
pub(super) struct FaultWatch {
    /// The values of the last in-order sample.
    pub(super) last_values: Option<OdomValues>,
    /// Consecutive in-order samples identical to their predecessor.
    pub(super) identical_run: u32,
    /// The frozen stream was announced (until a sample differs).
    pub(super) frozen: bool,
    /// Samples refused as frozen so far.
    pub(super) frozen_refused: u64,
    /// Samples refused before the filter (non-finite fields, undecodable), so far.
    pub(super) link_refused: u64,
    /// Samples refused by the stage-1 fixed gate, so far.
    pub(super) stage1_refused: u64,
    /// Consecutive samples refused by the innovation gate.
    pub(super) gate_run: u32,
    /// Stage 1 of the position-jump failsafe was announced (until a sample is fused).
    pub(super) gate_warned: bool,
    /// The last fused measurement (position and heading, NED), for telling a jump from a
    /// filter that lost the vehicle.
    pub(super) last_fused_y: Option<DVector<f64>>,
    /// The current run of gated samples began without a step from the last fused
    /// measurement (the vehicle moved smoothly; the prediction went off).
    pub(super) gate_run_smooth: bool,
    /// Re-initializations on the fix so far, and the sample time of the last announced one.
    pub(super) model_resets: u64,
    pub(super) model_reset_announced_usec: Option<u64>,
    /// Last message from any ground station.
    pub(super) last_gcs: Option<Instant>,
    /// The GCS link-loss action ran (until a GCS is heard again).
    pub(super) gcs_lost: bool,
    /// The healthy thrusters cannot produce the controlled DOFs (the reason).
    pub(super) thrusters_insufficient: Option<String>,
}

impl Core {
    /// What the vehicle's autopilot reported: told to every GCS; holdfast disarms when the
    /// vehicle stopped obeying (it never fights the vehicle's own failsafes).
    pub fn on_vehicle_event(&mut self, now: Instant, event: &VehicleEvent) -> super::Step {
        let t = self.t(now);
        match event.severity {
            Severity::Info | Severity::Notice | Severity::Debug => tracing::info!("{}", event.text),
            _ => tracing::warn!("{}", event.text),
        }
        let mut out = vec![GcsOut::StatusText {
            severity: event.severity,
            text: event.text.clone(),
        }];
        let mut command = None;
        if event.disarm && self.supervisor.armed() {
            let d = self.supervisor.request_disarm(t, true);
            let mut o = Outputs::default();
            self.decision(&mut o, &d);
            out.extend(o.out.into_iter().map(|(_, m)| m));
            command = Some(self.zero_command());
        }
        super::Step { command, out }
    }

    /// Frozen-stream detection: an in-order sample whose values (pose, velocities, rates)
    /// equal its predecessor's, the `failsafe.frozen_samples`-th such in a row or later, while
    /// the sensor reports noise or thrust is applied, is refused (a real sensor's noise or the
    /// vehicle's motion changes some value every sample). Announced once per episode; the
    /// odometry timeout then surfaces, quoting "frozen". Out-of-order samples are left to the
    /// filter (a stream frozen with its time stamps is refused as out of order).
    pub(super) fn check_frozen(&mut self, o: &Odometry, out: &mut Vec<GcsOut>) -> bool {
        if self.filter.is_initialized() && o.time_usec <= self.last_time_usec {
            return false;
        }
        let p = &o.position_ned_m;
        let v = &o.velocity_body_mps;
        let w = &o.rates_body_radps;
        let values: OdomValues = [
            p.x,
            p.y,
            p.z,
            o.roll_rad,
            o.pitch_rad,
            o.yaw_rad,
            v.x,
            v.y,
            v.z,
            w.x,
            w.y,
            w.z,
        ];
        let same = self.faults.last_values == Some(values);
        self.faults.last_values = Some(values);
        let noise_reported = o.position_variance_m2.is_some_and(|v| v.max() > 0.0)
            || o.yaw_variance_rad2.is_some_and(|v| v > 0.0);
        let thrust = self
            .tau_applied
            .iter()
            .zip(self.config.controller.tau_max.iter())
            .any(|(t, m)| t.abs() > 0.05 * m);
        let n = self.config.failsafe.frozen_samples.max(2);
        if same && (noise_reported || thrust) {
            self.faults.identical_run = self.faults.identical_run.saturating_add(1);
        } else {
            self.faults.identical_run = 0;
            if self.faults.frozen {
                self.faults.frozen = false;
                out.push(GcsOut::StatusText {
                    severity: Severity::Notice,
                    text: "Odometry no longer frozen".to_string(),
                });
            }
        }
        let frozen = self.faults.identical_run + 1 >= n;
        if frozen {
            self.faults.frozen_refused += 1;
            if !self.faults.frozen {
                self.faults.frozen = true;
                self.supervisor.set_odometry_fault(Some("frozen"));
                tracing::warn!("odometry frozen: {n} identical samples; refused until it changes");
                out.push(GcsOut::StatusText {
                    severity: Severity::Warning,
                    text: format!("Odometry frozen: {n} identical samples"),
                });
            }
        }
        frozen
    }

    /// The position-jump failsafe, staged: every gated sample is refused and counted (the
    /// filter's reject counts, ODOM_GATE telemetry) and answered from the prediction; stage 1,
    /// `failsafe.gate_warn_samples` refusals in a row: one STATUSTEXT, the filter keeps
    /// holding on its prediction; stage 2, no sample fused for `failsafe.odometry_timeout_s`:
    /// the supervisor's timeout enters SURFACE quoting "gated". A fused sample ends it.
    pub(super) fn gate_outcome(
        &mut self,
        result: &Result<Fused, Option<RejectReason>>,
        out: &mut Vec<GcsOut>,
    ) {
        match result {
            Ok(_) => {
                if self.faults.gate_warned {
                    out.push(GcsOut::StatusText {
                        severity: Severity::Notice,
                        text: "Position fix accepted again".to_string(),
                    });
                }
                self.faults.gate_run = 0;
                self.faults.gate_warned = false;
                self.supervisor.set_odometry_fault(None);
            }
            Err(Some(RejectReason::Gate { .. })) => {
                self.faults.gate_run = self.faults.gate_run.saturating_add(1);
                let k = self.config.failsafe.gate_warn_samples.max(1);
                if self.faults.gate_run >= k && !self.faults.gate_warned {
                    self.faults.gate_warned = true;
                    self.supervisor.set_odometry_fault(Some("gated"));
                    tracing::warn!(
                        "position jump: {k} samples gated in a row; holding on the prediction"
                    );
                    out.push(GcsOut::StatusText {
                        severity: Severity::Warning,
                        text: format!("Position jump: {k} gated, holding on prediction"),
                    });
                }
            }
            Err(_) => {}
        }
    }

    /// A run of gated samples is a position jump when its first sample stepped away from the
    /// last fused one by more than the noise allows (`innovation_gate_sigma` x sqrt 2 x the
    /// measurement noise, the difference of two samples); without such a step the vehicle
    /// moved smoothly and it is the filter's prediction that went off (a force its model
    /// lacks, such as a current that has just started). Such a run, `failsafe.gate_warn_samples`
    /// long, re-initializes the filter on the fix (zero velocity, initial covariance) instead of
    /// holding on the prediction into the odometry timeout: this sample counts as fused. One
    /// STATUSTEXT per 10 s of vehicle time. Call before [`Self::gate_outcome`].
    pub(super) fn reset_if_model_lost(
        &mut self,
        result: &mut Result<Fused, Option<RejectReason>>,
        meas: &Measurement,
        out: &mut Vec<GcsOut>,
    ) {
        match result {
            Ok(_) => {
                match &mut self.faults.last_fused_y {
                    Some(y) if y.len() == meas.y.len() => y.copy_from(&meas.y),
                    slot => *slot = Some(meas.y.clone()),
                }
                return;
            }
            Err(Some(RejectReason::Gate { .. })) if !self.faults.gate_warned => {}
            Err(_) => return,
        }
        if self.faults.gate_run == 0 {
            self.faults.gate_run_smooth = self.no_step_from_last_fused(meas);
        }
        let k = self.config.failsafe.gate_warn_samples.max(1);
        if !self.faults.gate_run_smooth || self.faults.gate_run + 1 < k {
            return;
        }
        self.filter.initialize(meas.time_usec, &meas.y);
        *result = Ok(Fused {
            time_usec: meas.time_usec,
            predicted_steps: 1,
            initialized: true,
        });
        self.faults.model_resets += 1;
        let quiet = self
            .faults
            .model_reset_announced_usec
            .is_some_and(|t| meas.time_usec.saturating_sub(t) < MODEL_RESET_TEXT_EVERY_USEC);
        tracing::warn!(
            "estimate reset on the position fix: {k} samples outside the gate without a jump \
             ({} resets so far)",
            self.faults.model_resets
        );
        if !quiet {
            self.faults.model_reset_announced_usec = Some(meas.time_usec);
            out.push(GcsOut::StatusText {
                severity: Severity::Warning,
                text: format!("Estimate reset on fix: {k} gated, no jump"),
            });
        }
    }

    /// Whether `meas` is within the noise of the last fused measurement on every axis.
    fn no_step_from_last_fused(&self, meas: &Measurement) -> bool {
        let Some(last) = &self.faults.last_fused_y else {
            return false;
        };
        let gate = self.config.estimator.innovation_gate_sigma;
        (0..self.dofs.len()).all(|i| {
            let Some((step, std)) = self.axis_difference(i, meas, last) else {
                return false;
            };
            step.is_finite() && step.abs() <= gate * std::f64::consts::SQRT_2 * std
        })
    }

    /// Axis `i` of `meas` minus `reference` (the heading the short way) and that axis's
    /// configured measurement noise; None when either lacks the axis.
    fn axis_difference(
        &self,
        i: usize,
        meas: &Measurement,
        reference: &DVector<f64>,
    ) -> Option<(f64, f64)> {
        let mut r = meas.y.get(i)? - reference.get(i)?;
        if self.dofs.get(i) == Some(&Dof::Yaw) {
            r = wrap_pi(r);
        }
        let std = self
            .config
            .estimator
            .measurement_noise_std
            .get(i)
            .copied()
            .unwrap_or(0.0);
        Some((r, std))
    }

    /// Stage 1 of the position-jump failsafe holds a fixed gate: the filter's own gate widens
    /// as its covariance grows on prediction alone and would soon let the jumped fix in (the
    /// estimate would step by the jump and the vehicle follow it). While stage 1 holds, a
    /// sample farther from the prediction than `gate_sigma` x 2 x the configured measurement
    /// noise on any axis is refused here (as gated, counted); one inside is left to the filter
    /// and, if fused, ends the episode.
    pub(super) fn stage1_gate(&mut self, meas: &Measurement) -> Option<RejectReason> {
        if !self.faults.gate_warned || !self.filter.is_initialized() || self.excitation_forcing() {
            return None;
        }
        let pose = self.filter.pose_ned();
        let gate = self.config.estimator.innovation_gate_sigma;
        for i in 0..self.dofs.len() {
            let (r, std) = self.axis_difference(i, meas, &pose)?;
            let limit = gate * 2.0 * std;
            if !r.is_finite() || r.abs() <= limit {
                continue;
            }
            self.faults.stage1_refused += 1;
            return Some(RejectReason::Gate {
                axis: i,
                normalized: r.abs() / (2.0 * std).max(f64::MIN_POSITIVE),
                gate_sigma: gate,
            });
        }
        None
    }

    /// A ground station was heard: the link-loss timer restarts.
    pub(super) fn gcs_heard(&mut self, now: Instant, out: &mut Vec<(Route, GcsOut)>) {
        self.faults.last_gcs = Some(now);
        if self.faults.gcs_lost {
            self.faults.gcs_lost = false;
            tracing::info!("GCS link regained");
            out.push((
                Route::All,
                GcsOut::StatusText {
                    severity: Severity::Notice,
                    text: "GCS link regained".to_string(),
                },
            ));
        }
    }

    /// GCS link loss: armed, a GCS heard once, none for `failsafe.gcs_timeout_s` (0 = off):
    /// one STATUSTEXT and `failsafe.gcs_action` (warn; poshold: MANUAL -> POSHOLD, the position
    /// modes keep their targets; surface: the failsafe SURFACE). Once per loss.
    pub(super) fn check_gcs(&mut self, now: Instant, out: &mut Vec<GcsOut>) {
        let fs = &self.config.failsafe;
        if fs.gcs_timeout_s <= 0.0 || self.faults.gcs_lost || !self.supervisor.armed() {
            return;
        }
        let Some(last) = self.faults.last_gcs else {
            return;
        };
        let age = now.saturating_duration_since(last);
        if age.as_secs_f64() < fs.gcs_timeout_s {
            return;
        }
        let action = fs.gcs_action;
        self.faults.gcs_lost = true;
        tracing::warn!("no GCS message for {age:?}: {}", action.name());
        out.push(GcsOut::StatusText {
            severity: Severity::Warning,
            text: format!("GCS lost {:.1} s: {}", age.as_secs_f64(), action.name()),
        });
        let t = self.t(now);
        let event = match action {
            crate::config::GcsAction::Warn => None,
            crate::config::GcsAction::PosHold => self.supervisor.gcs_lost_hold(t),
            crate::config::GcsAction::Surface => self
                .supervisor
                .enter_failsafe(FailsafeReason::GcsLost { age }),
        };
        if let Some(e) = event {
            out.push(event_text(&e));
        }
    }

    /// Armed with thrusters that cannot produce the controlled DOFs: the failsafe SURFACE.
    pub(super) fn check_thrusters(&mut self, out: &mut Vec<GcsOut>) {
        if let Some(reason) = &self.faults.thrusters_insufficient
            && let Some(e) = self.supervisor.enter_failsafe(FailsafeReason::Thrusters)
        {
            tracing::error!("{reason}");
            out.push(event_text(&e));
        }
    }

    /// The STATUSTEXT after a THR<i>_HEALTHY change.
    pub(super) fn health_text(&self, o: &mut Outputs, name: &str) {
        let healthy = self.allocator.healthy().iter().filter(|&&h| h).count();
        let marked = self
            .config
            .vehicle
            .thrusters
            .iter()
            .filter(|t| t.healthy)
            .count();
        if self.faults.thrusters_insufficient.is_some() {
            Self::text(
                o,
                Severity::Critical,
                format!("{name}: {marked} thrusters cannot hold, SURFACE"),
            );
        } else {
            Self::text(
                o,
                Severity::Warning,
                format!("{name}: allocating over {healthy} thrusters"),
            );
        }
    }

    pub(super) fn refusal_text(&mut self, now: Instant, reason: &str, out: &mut Vec<GcsOut>) {
        self.refused_since_text += 1;
        let due = self
            .last_refusal_text
            .is_none_or(|t| now.saturating_duration_since(t) >= REFUSAL_TEXT_PERIOD);
        if due {
            tracing::warn!(
                "odometry refused ({} since last report): {reason}",
                self.refused_since_text
            );
            out.push(GcsOut::StatusText {
                severity: Severity::Warning,
                text: format!("Odometry refused x{}: {reason}", self.refused_since_text),
            });
            self.last_refusal_text = Some(now);
            self.refused_since_text = 0;
        }
    }
}
