//! The 10 Hz housekeeping tick (failsafe checks, heartbeat, telemetry) and the operator's
//! performance figures: disturbance, equivalent current, designed vs measured RMS.

use std::time::{Duration, Instant};

use nalgebra::DVector;

use super::commands::event_text;
use super::{Core, TickOut};
use crate::config::{ControlMode, Dof};
use crate::link::LinkStats;
use crate::mission::MissionInput;
use crate::supervisor::Event;
use crate::types::{EstimateTelemetry, GcsOut, TargetTelemetry, VehicleStatus};

/// Heartbeat and SYS_STATUS period.
const HEARTBEAT_PERIOD: Duration = Duration::from_secs(1);

/// Low-pass time constant of the measured-error RMS shown to the operator, s.
const RMS_WINDOW_S: f64 = 60.0;

impl Core {
    /// The 10 Hz housekeeping: failsafe checks, heartbeat at 1 Hz, telemetry.
    pub fn tick(
        &mut self,
        now: Instant,
        unix_time_usec: u64,
        stats: &LinkStats,
        dropped_datagrams: u64,
    ) -> TickOut {
        let t = self.t(now);
        let mut tick = TickOut {
            redesign: self.schedule_tick(),
            ..TickOut::default()
        };
        let mission_outs = self.mission.handle(t, MissionInput::Tick);
        let mut routed = Vec::new();
        self.mission_outputs(mission_outs, &mut tick.mission, &mut routed);
        tick.out.extend(routed.into_iter().map(|(_, o)| o));
        let was_failsafe = self.supervisor.failsafe().is_some();
        for e in self.supervisor.tick(t) {
            if let Event::FailsafeEntered { .. } = e {
                tracing::warn!("{}", e.text());
            }
            tick.out.push(event_text(&e));
        }
        self.check_gcs(now, &mut tick.out);
        self.check_thrusters(&mut tick.out);
        self.excitation_tick(now, &mut tick.out);
        if !was_failsafe && self.supervisor.failsafe().is_some() {
            // The vehicle may have gone silent: stop the thrusters now, do not wait for a sample.
            tick.command = Some(self.zero_command());
        }
        let due = self
            .last_heartbeat
            .is_none_or(|h| now.saturating_duration_since(h) >= HEARTBEAT_PERIOD);
        let mut status = self.status(stats);
        if dropped_datagrams > 0 {
            status.errors_comm = status
                .errors_comm
                .saturating_add(dropped_datagrams.min(u64::from(u16::MAX)) as u16);
        }
        let time_boot_ms = (self.last_time_usec / 1000).min(u64::from(u32::MAX)) as u32;
        tick.status = Some(status);
        if due {
            self.last_heartbeat = Some(now);
            tick.heartbeat = Some(status);
            tick.out.push(GcsOut::Heartbeat(status));
            tick.out.push(GcsOut::SysStatus(status));
            tick.out.push(GcsOut::SystemTime {
                time_unix_usec: unix_time_usec,
                time_boot_ms,
            });
            tick.out.push(GcsOut::CurrentMode(self.supervisor.mode()));
            tick.out
                .push(GcsOut::Mission(self.mission.current_status()));
            if self.filter.is_initialized() {
                self.performance_telemetry(time_boot_ms, &mut tick.out);
            }
        }
        if self.filter.is_initialized() {
            tick.out.push(GcsOut::Estimate(self.estimate(time_boot_ms)));
            if let Some(tgt) = &self.target {
                let mut pos = [None; 3];
                let mut yaw = None;
                for (i, d) in self.dofs.iter().enumerate() {
                    match d {
                        Dof::X => pos[0] = Some(tgt[i]),
                        Dof::Y => pos[1] = Some(tgt[i]),
                        Dof::Z => pos[2] = Some(tgt[i]),
                        Dof::Yaw => yaw = Some(tgt[i]),
                        Dof::Roll | Dof::Pitch => {}
                    }
                }
                tick.out.push(GcsOut::Target(TargetTelemetry {
                    time_boot_ms,
                    position_ned_m: pos,
                    yaw_rad: yaw,
                }));
            }
        }
        tick
    }

    pub(super) fn status(&self, stats: &LinkStats) -> VehicleStatus {
        VehicleStatus {
            armed: self.supervisor.armed(),
            mode: self.supervisor.mode(),
            system_status: self.supervisor.system_status(),
            errors_comm: stats.errors_comm(),
            drop_rate_comm_centipercent: stats.drop_rate_comm(),
        }
    }

    /// Operator telemetry (NAMED_VALUE_FLOAT, 1 Hz): the disturbance the integrator cancels
    /// (DIST_N, DIST_E in N; DIST_YAW in N m), its equivalent current (CUR_SPD m/s, CUR_DIR
    /// deg toward), the operating point the running design was made for (OP_SPD m/s, OP_DIR
    /// deg toward, OP_HDG deg), and the designed vs measured RMS error (RMS_PRED, RMS_MEAS
    /// in m; HDG_PRED, HDG_MEAS in rad), so one sees whether the vehicle performs as designed.
    pub(super) fn performance_telemetry(&self, time_boot_ms: u32, out: &mut Vec<GcsOut>) {
        let mut push = |name: &'static str, v: f64| {
            if v.is_finite() {
                out.push(GcsOut::NamedFloat {
                    name,
                    value: v as f32,
                    time_boot_ms,
                });
            }
        };
        if let Some(dist) = self.disturbance_ned() {
            let get = |want: Dof| self.dof_index(want).map(|i| dist[i]);
            let (fn_, fe) = (get(Dof::X).unwrap_or(0.0), get(Dof::Y).unwrap_or(0.0));
            push("DIST_N", fn_);
            push("DIST_E", fe);
            if let Some(m) = get(Dof::Yaw) {
                push("DIST_YAW", m);
            }
            let [vn, ve] = self.equivalent_current_ned(fn_, fe);
            push("CUR_SPD", vn.hypot(ve));
            push("CUR_DIR", ve.atan2(vn).to_degrees().rem_euclid(360.0));
        }
        let op = self.schedule.designed();
        push("OP_SPD", op.current_speed_mps);
        push(
            "OP_DIR",
            op.current_toward_rad.to_degrees().rem_euclid(360.0),
        );
        push("OP_HDG", op.heading_rad.to_degrees().rem_euclid(360.0));
        if let Some(p) = self.predicted_rms.0 {
            push("RMS_PRED", p);
        }
        push("RMS_MEAS", self.measured_ms.0.sqrt());
        if let Some(h) = self.predicted_rms.1 {
            push("HDG_PRED", h);
        }
        push("HDG_MEAS", self.measured_ms.1.sqrt());
        // Refused odometry by cause, counts since start: out of order (incl. duplicates),
        // non-finite or undecodable (at the link or in the filter), gated, frozen.
        let r = self.filter.rejects();
        push("ODOM_OOO", r.out_of_order as f64);
        push("ODOM_NAN", (r.non_finite + self.faults.link_refused) as f64);
        push("ODOM_GATE", (r.gate + self.faults.stage1_refused) as f64);
        push("ODOM_FRZ", self.faults.frozen_refused as f64);
    }

    /// The disturbance the integrator is cancelling, in NED (N, N, [N,] N m), from its
    /// steady force: tau_int = -Ke e (integral LQG, paper eq. 14) or Ki e (PID), body axes,
    /// rotated to NED; the disturbance is its opposite. `None` for plain LQG (no integrator).
    pub(super) fn disturbance_ned(&self) -> Option<DVector<f64>> {
        let layout = self.controller.layout();
        let psi = self.filter.heading_rad();
        let e_b = layout.ned_to_body(&self.controller.integral_ned(), psi);
        let tau_int_b = match self.controller.mode() {
            ControlMode::Ilqg => -(&self.ke * e_b),
            ControlMode::Pid => {
                DVector::from_fn(e_b.len(), |i, _| self.config.controller.pid.ki[i] * e_b[i])
            }
            ControlMode::Lqg => return None,
        };
        Some(-layout.body_to_ned(&tau_int_b, psi))
    }

    /// The horizontal current that would push with `force` (NED, N) on a vehicle at rest:
    /// per body axis F = d_l v + d_q |v| v solved for v (paper eq. 1 damping, Fossen 2021
    /// sec. 6.4), back in NED: the current's velocity [north, east], m/s.
    pub(super) fn equivalent_current_ned(&self, force_n: f64, force_e: f64) -> [f64; 2] {
        let psi = self.filter.heading_rad();
        let (c, s) = (psi.cos(), psi.sin());
        let f_body = [c * force_n + s * force_e, -s * force_n + c * force_e];
        let mut v_body = [0.0; 2];
        for (k, f) in f_body.iter().enumerate() {
            let dl = self.config.vehicle.damping_linear[k];
            let dq = self.config.vehicle.damping_quadratic[k];
            let a = f.abs();
            let v = if dq > 0.0 {
                (-dl + (dl * dl + 4.0 * dq * a).sqrt()) / (2.0 * dq)
            } else if dl > 0.0 {
                a / dl
            } else {
                f64::NAN
            };
            v_body[k] = v.copysign(*f);
        }
        [c * v_body[0] - s * v_body[1], s * v_body[0] + c * v_body[1]]
    }

    /// Updates the measured error statistics with one fused sample (reference vs measurement).
    pub(super) fn record_error(&mut self, y: &DVector<f64>, reference: &DVector<f64>, dt_s: f64) {
        let mut pos2 = 0.0;
        let mut hdg2 = 0.0;
        for (i, d) in self.dofs.iter().enumerate() {
            let e = y[i] - reference[i];
            match d {
                Dof::X | Dof::Y => pos2 += e * e,
                Dof::Yaw => hdg2 += crate::control::wrap_pi(e).powi(2),
                _ => {}
            }
        }
        let a = (dt_s / RMS_WINDOW_S).clamp(0.0, 1.0);
        self.measured_ms.0 += a * (pos2 - self.measured_ms.0);
        self.measured_ms.1 += a * (hdg2 - self.measured_ms.1);
    }

    pub(super) fn estimate(&self, time_boot_ms: u32) -> EstimateTelemetry {
        let pose = self.filter.pose_ned();
        let vel = self.filter.velocity_ned();
        let mut p = nalgebra::Vector3::zeros();
        let mut v = nalgebra::Vector3::zeros();
        let mut yaw = 0.0;
        let mut r = 0.0;
        for (i, d) in self.dofs.iter().enumerate() {
            match d {
                Dof::X => (p.x, v.x) = (pose[i], vel[i]),
                Dof::Y => (p.y, v.y) = (pose[i], vel[i]),
                Dof::Z => (p.z, v.z) = (pose[i], vel[i]),
                Dof::Yaw => (yaw, r) = (pose[i], vel[i]),
                Dof::Roll | Dof::Pitch => {}
            }
        }
        EstimateTelemetry {
            time_boot_ms,
            position_ned_m: p,
            velocity_ned_mps: v,
            roll_rad: 0.0,
            pitch_rad: 0.0,
            yaw_rad: crate::control::wrap_pi(yaw),
            rates_body_radps: nalgebra::Vector3::new(0.0, 0.0, r),
        }
    }
}
