//! From the estimate to the thruster command: the hold target the supervisor asks for, the
//! reference model, the control law (or MANUAL's sticks) and the allocation.

use std::time::{Duration, Instant};

use nalgebra::DVector;

use super::Core;
use crate::config::Dof;
use crate::control::ControlInput;
use crate::supervisor::Target;
use crate::types::{GcsOut, Severity, ThrusterCommand};

impl Core {
    /// Applies a new hold request from the supervisor (mode entry, arming, setpoint).
    pub(super) fn apply_hold_request(&mut self) {
        let req = self.supervisor.hold_request();
        if self.applied_epoch == Some(req.epoch) {
            return;
        }
        if !self.filter.is_initialized() {
            return;
        }
        self.applied_epoch = Some(req.epoch);
        let pose = self.filter.pose_ned();
        let vel = self.filter.velocity_ned();
        let restart = !self.reference_live;
        match req.target {
            Target::HoldCurrentPose | Target::Manual => {
                // Hold where we are: start the reference at the estimate (bumpless).
                let _ = self.reference.reset(&pose, &vel);
                let _ = self.reference.set_target(&pose);
                self.target = Some(pose);
                self.setpoint = None;
            }
            Target::Setpoint => {
                let mut tgt = self.target.clone().unwrap_or_else(|| pose.clone());
                if let Some(sp) = self.setpoint {
                    for (i, d) in self.dofs.iter().enumerate() {
                        let v = match d {
                            Dof::X => sp.position_ned_m[0],
                            Dof::Y => sp.position_ned_m[1],
                            Dof::Z => sp.position_ned_m[2],
                            Dof::Yaw => sp.yaw_rad,
                            Dof::Roll | Dof::Pitch => None,
                        };
                        if let Some(v) = v {
                            tgt[i] = v;
                        }
                    }
                }
                if restart {
                    let _ = self.reference.reset(&pose, &vel);
                }
                let _ = self.reference.set_target(&tgt);
                self.target = Some(tgt);
            }
            Target::Surface { .. } => {
                let mut tgt = pose.clone();
                if let Some(i) = self.dof_index(Dof::Z) {
                    tgt[i] = 0.0;
                }
                let _ = self.reference.reset(&pose, &vel);
                let _ = self.reference.set_target(&tgt);
                self.target = Some(tgt);
            }
        }
        self.reference_live = true;
    }

    /// The control step for the sample at `time_usec` (`y` = the fused measurement).
    pub(super) fn control(
        &mut self,
        now: Instant,
        time_usec: u64,
        y: Option<&DVector<f64>>,
        dt_s: f64,
    ) -> ThrusterCommand {
        let n = self.dofs.len();
        if !self.supervisor.thrust_allowed() || !self.filter.is_initialized() {
            // Disarmed: zero thrust, and the next arming starts the law afresh.
            self.controller.reset();
            self.reference_live = false;
            self.applied_epoch = None;
            return self.finish(time_usec, &DVector::zeros(n));
        }
        self.apply_hold_request();
        if self.supervisor.mode() == crate::types::Mode::Auto && !self.mission.items().is_empty() {
            self.run_mission(now, time_usec);
        } else {
            self.mission_running = false;
        }
        let hold = self.supervisor.hold_request().target;
        let tau = match hold {
            Target::Manual => {
                let manual_timeout =
                    Duration::try_from_secs_f64(self.config.failsafe.manual_timeout_s)
                        .unwrap_or(Duration::ZERO);
                let sticks = match self.manual {
                    Some((at, s)) if now.saturating_duration_since(at) <= manual_timeout => {
                        self.manual_lost_reported = false;
                        s
                    }
                    _ => {
                        if !self.manual_lost_reported {
                            self.manual_lost_reported = true;
                            tracing::warn!(
                                "MANUAL: no MANUAL_CONTROL for {manual_timeout:?}: zero thrust"
                            );
                            self.pending_texts.push(GcsOut::StatusText {
                                severity: Severity::Warning,
                                text: "MANUAL: sticks lost, zero thrust".to_string(),
                            });
                        }
                        [0.0; 4]
                    }
                };
                let mut tau = DVector::zeros(n);
                for (i, d) in self.dofs.iter().enumerate() {
                    let s = match d {
                        Dof::X => sticks[0],
                        Dof::Y => sticks[1],
                        Dof::Z => sticks[2],
                        Dof::Yaw => sticks[3],
                        Dof::Roll | Dof::Pitch => 0.0,
                    };
                    tau[i] = s * self.config.controller.tau_max[i];
                }
                // The position law rests; re-entering a position mode starts it bumplessly.
                self.controller.reset();
                tau
            }
            Target::HoldCurrentPose | Target::Setpoint | Target::Surface { .. } => {
                // Taken out for the step (the buffers stay allocated) and put back.
                let mut law = std::mem::take(&mut self.law_inputs);
                let excitation = self.excitation_action(time_usec, y);
                self.reference.step_into(dt_s, &mut law.reference);
                if let Some(y) = y {
                    self.record_error(y, &law.reference.position, dt_s);
                }
                self.filter.state_ned_into(&mut law.x_hat_ned);
                let input = ControlInput {
                    x_hat_ned: &law.x_hat_ned,
                    y_ned: y,
                    reference: &law.reference,
                    heading_rad: self.filter.heading_rad(),
                    saturated: &self.saturated,
                    dt_s,
                };
                let command = match self.controller.step_into(&input, &mut law.out) {
                    Ok(()) => {
                        let tau = &mut law.out.tau_body;
                        self.apply_excitation(excitation, tau);
                        if let Target::Surface { .. } = hold {
                            // SURFACE: no horizontal thrust and no yaw; depth (if controlled)
                            // ascends under the law.
                            for (i, d) in self.dofs.iter().enumerate() {
                                if *d != Dof::Z {
                                    tau[i] = 0.0;
                                }
                            }
                        }
                        let command = self.finish(time_usec, tau);
                        self.excitation_filter_input(excitation);
                        command
                    }
                    Err(e) => {
                        tracing::error!("control step refused its inputs: {e}; zero thrust");
                        self.finish(time_usec, &DVector::zeros(n))
                    }
                };
                self.law_inputs = law;
                return command;
            }
        };
        self.finish(time_usec, &tau)
    }

    pub(super) fn finish(&mut self, time_usec: u64, tau: &DVector<f64>) -> ThrusterCommand {
        self.allocator.allocate_into(tau, &mut self.alloc);
        let alloc = &mut self.alloc;
        if alloc.fault.is_some() {
            self.allocation_faults += 1;
        }
        // swapped, not cloned: `alloc` is used only for its commands below, and its next
        // call refills both vectors
        std::mem::swap(&mut self.saturated, &mut alloc.saturated_dofs);
        std::mem::swap(&mut self.tau_applied, &mut alloc.achieved_tau);
        let mut controls = [0.0f32; 8];
        let healthy = self.config.vehicle.thrusters.iter().map(|t| t.healthy);
        for ((c, v), ok) in controls.iter_mut().zip(alloc.commands.iter()).zip(healthy) {
            // Allocation keeps commands finite and in [-1, 1]; the clamp is a last guard.
            // A thruster marked dead gets 0 even when the rest could not take over.
            *c = if !ok {
                0.0
            } else if v.is_finite() {
                v.clamp(-1.0, 1.0) as f32
            } else {
                0.0
            };
        }
        ThrusterCommand {
            time_usec,
            controls,
            count: self.thruster_count.min(8),
        }
    }
}
