//! The synchronous, deterministic core of the daemon: per odometry sample, estimator ->
//! reference -> control -> allocation; around it the supervisor (arming, modes,
//! failsafes), the ground stations' requests and the parameter table. Time is an input
//! (`now`, a monotonic instant from the server; the samples' own `time_usec` for the
//! filter), so tests drive it without sockets or clocks.
//!
//! This file holds the core's state and the odometry step; each other concern is its own
//! file: [`law`] (hold targets, the control law, allocation), [`faults`] (frozen stream,
//! position jumps, GCS loss, thrusters), [`commands`] (arming, modes, COMMAND_*, the other
//! GCS requests), [`params`] (PARAM_*), [`redesign`] (re-designs off the control path:
//! weight changes and the gain schedule), [`mission`] (the mission protocol and AUTO),
//! [`telemetry`] (the 10 Hz tick).

mod commands;
mod excite;
mod faults;
mod law;
mod mission;
mod params;
mod redesign;
mod telemetry;

pub use commands::STREAMED;
pub use excite::ExcitationOutcome;
pub use redesign::Redesign;

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use nalgebra::DVector;

use commands::event_text;
use faults::FaultWatch;

use crate::allocation::{Allocation, AllocationError, Allocator};
use crate::config::{Config, ControlMode, Dof};
use crate::control::{
    ControlError, ControlGains, ControlOutput, Controller, RefState, ReferenceModel,
};
use crate::design::OperatingPoint;
use crate::estimator::{EstimatorError, KalmanFilter, KalmanMatrices, Measurement};
use crate::mission::{Mission, MissionConfig, MissionOutput};
use crate::params::ParamTable;
use crate::schedule::Scheduler;
use crate::supervisor::Supervisor;
use crate::types::{GcsOut, Odometry, Setpoint, ThrusterCommand, VehicleStatus};

/// Start-up errors of the core.
#[derive(Debug, thiserror::Error)]
pub enum CoreError {
    #[error("the controller design failed: {0}")]
    Design(#[from] crate::design::DesignError),
    #[error("estimator: {0}")]
    Estimator(#[from] EstimatorError),
    #[error("controller: {0}")]
    Control(#[from] ControlError),
    #[error("allocation: {0}")]
    Allocation(#[from] AllocationError),
    #[error("saved parameter {name}: {reason}")]
    SavedParam { name: String, reason: String },
}

/// Who sent a GCS request (its MAVLink system and component), for the COMMAND_ACK target.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sender {
    pub system: u8,
    pub component: u8,
}

/// Where a reply goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Route {
    /// Back to the peer that asked.
    Sender,
    /// To every GCS.
    All,
}

/// What one input produced.
#[derive(Debug, Default)]
pub struct Outputs {
    /// A thruster command for the vehicle.
    pub command: Option<ThrusterCommand>,
    /// Messages to ground stations.
    pub out: Vec<(Route, GcsOut)>,
    /// Message-rate requests for the sender: (message id, interval µs; -1 = off, 0 = default).
    pub intervals: Vec<(u32, i64)>,
    /// A design to run off the control path ([`Redesign::run`]); hand the result to
    /// [`Core::finish_redesign`].
    pub redesign: Option<Redesign>,
    /// Mission-protocol replies addressed to one peer (`Peer::link` says which).
    pub mission: Vec<MissionOutput>,
}

/// What a tick produced: the heartbeat for the vehicle link too.
#[derive(Debug, Default)]
pub struct TickOut {
    /// The 1 Hz HEARTBEAT's status, when one is due.
    pub heartbeat: Option<VehicleStatus>,
    /// The status now (every tick), for a vehicle autopilot that follows holdfast's mode.
    pub status: Option<VehicleStatus>,
    pub command: Option<ThrusterCommand>,
    pub out: Vec<GcsOut>,
    /// Mission-protocol retries addressed to one peer.
    pub mission: Vec<MissionOutput>,
    /// The gain schedule asks for a design at a new operating point: run it off the control
    /// path as [`Outputs::redesign`].
    pub redesign: Option<Redesign>,
}

/// One step's result for the vehicle and telemetry.
#[derive(Debug, Default)]
pub struct Step {
    pub command: Option<ThrusterCommand>,
    pub out: Vec<GcsOut>,
}

/// The sample's measurement, in buffers reused from sample to sample.
#[derive(Default)]
struct MeasurementBuf {
    meas: Measurement,
    spare_variance: Option<DVector<f64>>,
}

/// What the control law reads and writes each sample, in buffers reused from sample to
/// sample.
#[derive(Default)]
struct LawInputs {
    reference: RefState,
    x_hat_ned: DVector<f64>,
    out: ControlOutput,
}

/// The autopilot core.
pub struct Core {
    config: Config,
    dofs: Vec<Dof>,
    dt_s: f64,
    epoch_instant: Instant,
    filter: KalmanFilter,
    controller: Controller,
    reference: ReferenceModel,
    reference_live: bool,
    allocator: Allocator,
    /// The last allocation, its vectors reused by the next.
    alloc: Allocation,
    supervisor: Supervisor,
    /// Epoch of the supervisor's hold request last applied.
    applied_epoch: Option<u64>,
    /// Pose target in NED (dofs order), what the reference model moves toward.
    target: Option<DVector<f64>>,
    /// The latest accepted GUIDED setpoint (axes it ignores keep the current target).
    setpoint: Option<Setpoint>,
    manual: Option<(Instant, [f64; 4])>,
    /// tau actually applied since the last sample (body, N / N m): the filter's input.
    tau_applied: DVector<f64>,
    /// The control step's reference and estimate, kept between samples (no allocation).
    law_inputs: LawInputs,
    measurement_buf: MeasurementBuf,
    saturated: Vec<bool>,
    last_time_usec: u64,
    thruster_count: usize,
    last_heartbeat: Option<Instant>,
    last_refusal_text: Option<Instant>,
    refused_since_text: u64,
    allocation_faults: u64,
    params_dirty: bool,
    /// Geodetic anchor of the local frame (SET_GPS_GLOBAL_ORIGIN).
    origin: Option<crate::types::GlobalOrigin>,
    /// Home: the pose at the first estimate, then at each arming (as ArduPilot does).
    home: Option<DVector<f64>>,
    /// Integral gain of the running discrete design (n x n), for the disturbance estimate.
    ke: nalgebra::DMatrix<f64>,
    /// Gains of the running design.
    gains: ControlGains,
    /// The runtime parameters; `params.config()` is the configuration in force.
    params: ParamTable,
    /// A re-design is running off the control path; later weight changes wait in the queue
    /// and the schedule asks again after it.
    redesign_in_flight: bool,
    /// The gain schedule: the filtered current and the operating point of the running design.
    schedule: Scheduler,
    redesign_queue: std::collections::VecDeque<(String, f32)>,
    /// Mission store, protocol and executor.
    mission: Mission,
    /// AUTO is executing the mission (started on entry).
    mission_running: bool,
    mission_dirty: bool,
    /// Predicted stationary RMS from the design (position m, heading rad).
    predicted_rms: (Option<f64>, Option<f64>),
    /// Exponentially weighted mean squared error to the reference: (position m^2, heading rad^2).
    measured_ms: (f64, f64),
    manual_lost_reported: bool,
    /// STATUSTEXTs raised inside the control step, sent with the step's outputs.
    pending_texts: Vec<GcsOut>,
    /// Sensor and link fault detection (frozen stream, gate run, GCS loss, thrusters).
    faults: FaultWatch,
    /// A live identification's excitation (`holdfast identify --vehicle`).
    excitation: Option<excite::LiveExcitation>,
    /// Roll and pitch of the last odometry sample, rad (measured even where uncontrolled).
    last_tilt_rad: [f64; 2],
    /// NED position of the last odometry sample, m (measured even where uncontrolled).
    last_position_ned_m: [f64; 3],
}

/// The allocator of `cfg` over its healthy thrusters. If they cannot produce the controlled
/// DOFs, the allocator keeps every thruster and the reason comes back (the core surfaces and
/// [`Core::finish`] still gives the dead ones 0).
fn healthy_allocator(
    cfg: &Config,
    dofs: &[Dof],
) -> Result<(Allocator, Option<String>), AllocationError> {
    let mut a = Allocator::new(&cfg.vehicle, dofs)?;
    let mask: Vec<bool> = cfg.vehicle.thrusters.iter().map(|t| t.healthy).collect();
    if mask.iter().all(|&h| h) {
        return Ok((a, None));
    }
    let insufficient = a.set_healthy(&mask).err().map(|e| e.to_string());
    Ok((a, insufficient))
}

impl Core {
    /// Builds the core from a validated config and the parameter values saved earlier (they
    /// override the file's; a saved value that is unknown or invalid is an error naming it),
    /// and runs the controller design for the result.
    pub fn new(config: Config, saved: &BTreeMap<String, f64>) -> Result<Core, CoreError> {
        Core::with_operating_point(config, saved, None)
    }

    /// [`Core::new`] with the design made at `op` (a current and a heading,
    /// [`crate::design::for_operating_point`]) instead of in still water when `op` is given.
    pub fn with_operating_point(
        config: Config,
        saved: &BTreeMap<String, f64>,
        op: Option<&OperatingPoint>,
    ) -> Result<Core, CoreError> {
        let mut params = ParamTable::new(&config);
        params
            .load_overrides(saved)
            .map_err(|e| CoreError::SavedParam {
                name: e.name().to_string(),
                reason: e.to_string(),
            })?;
        let config = params.config().clone();
        let design = match op {
            Some(op) => crate::design::for_operating_point(&config, op)?,
            None => crate::design::for_config(&config)?,
        };
        let dofs = config.controller.dofs.clone();
        let n = dofs.len();
        let filter = KalmanFilter::new(
            KalmanMatrices::from_design(&design),
            &dofs,
            config.estimator.innovation_gate_sigma,
        )?;
        let gains = ControlGains::from_design(&design);
        let controller = Controller::new(&config.controller, gains.clone())?;
        let reference = ReferenceModel::new(&config.controller.reference, &dofs)?;
        let (allocator, thrusters_insufficient) = healthy_allocator(&config, &dofs)?;
        let depth_controlled = dofs.contains(&Dof::Z);
        let config_origin = config.origin.map(|o| crate::types::GlobalOrigin {
            lat_deg: o.lat_deg,
            lon_deg: o.lon_deg,
            alt_m: o.alt_m,
        });
        let supervisor = Supervisor::new(&config.failsafe, depth_controlled);
        let thruster_count = config.vehicle.thrusters.len();
        // The configuration's design is the still-water one (at any heading).
        let schedule = Scheduler::new(
            &config.schedule,
            crate::design::OperatingPoint::still_water(0.0),
        );
        Ok(Core {
            dt_s: design.dt_s,
            predicted_rms: (
                design.predicted.rms_position_m,
                design.predicted.rms_heading_rad,
            ),
            ke: gains.ke.clone(),
            gains,
            params,
            config,
            dofs,
            epoch_instant: Instant::now(),
            filter,
            controller,
            reference,
            reference_live: false,
            allocator,
            alloc: Allocation::default(),
            supervisor,
            applied_epoch: None,
            target: None,
            setpoint: None,
            manual: None,
            tau_applied: DVector::zeros(n),
            law_inputs: LawInputs {
                reference: RefState::hold(DVector::zeros(n)),
                x_hat_ned: DVector::zeros(2 * n),
                out: ControlOutput::default(),
            },
            measurement_buf: MeasurementBuf::default(),
            saturated: vec![false; n],
            last_time_usec: 0,
            thruster_count,
            last_heartbeat: None,
            last_refusal_text: None,
            refused_since_text: 0,
            allocation_faults: 0,
            params_dirty: false,
            origin: config_origin,
            home: None,
            measured_ms: (0.0, 0.0),
            manual_lost_reported: false,
            pending_texts: Vec::new(),
            faults: FaultWatch {
                thrusters_insufficient,
                ..FaultWatch::default()
            },
            redesign_in_flight: false,
            schedule,
            redesign_queue: std::collections::VecDeque::new(),
            mission: {
                let mut m = Mission::new(MissionConfig {
                    depth_controlled,
                    ..Default::default()
                });
                m.set_origin(config_origin);
                m
            },
            mission_running: false,
            mission_dirty: false,
            excitation: None,
            last_tilt_rad: [0.0; 2],
            last_position_ned_m: [0.0; 3],
        })
    }

    /// Where `dof` sits in the controlled DOFs' vectors, if it is controlled.
    fn dof_index(&self, dof: Dof) -> Option<usize> {
        self.dofs.iter().position(|d| *d == dof)
    }

    /// Monotonic time for the supervisor.
    fn t(&self, now: Instant) -> Duration {
        now.saturating_duration_since(self.epoch_instant)
    }

    /// The active control law.
    pub fn control_mode(&self) -> ControlMode {
        self.controller.mode()
    }

    /// Zero thrust, stamped with the last sample time (sent at shutdown and on failsafe).
    pub fn zero_command(&self) -> ThrusterCommand {
        ThrusterCommand {
            time_usec: self.last_time_usec,
            controls: [0.0; 8],
            count: self.thruster_count,
        }
    }

    /// The controlled DOFs of `o` into `buf.meas`: the pose, and the per-axis variance only
    /// when every axis reports one > 0 (else the design's Vd applies). The vectors are
    /// reused (a variance vector not needed this time waits in `buf.spare_variance`).
    fn measurement_into(&self, o: &Odometry, buf: &mut MeasurementBuf) {
        let n = self.dofs.len();
        let m = &mut buf.meas;
        m.time_usec = o.time_usec;
        if m.y.len() != n {
            m.y = DVector::zeros(n);
        }
        let mut var = m
            .variance
            .take()
            .or_else(|| buf.spare_variance.take())
            .filter(|v| v.len() == n)
            .unwrap_or_else(|| DVector::zeros(n));
        let mut every_axis = true;
        for (i, d) in self.dofs.iter().enumerate() {
            let (value, v) = match d {
                Dof::X => (o.position_ned_m.x, o.position_variance_m2.map(|p| p.x)),
                Dof::Y => (o.position_ned_m.y, o.position_variance_m2.map(|p| p.y)),
                Dof::Z => (o.position_ned_m.z, o.position_variance_m2.map(|p| p.z)),
                Dof::Roll => (o.roll_rad, None),
                Dof::Pitch => (o.pitch_rad, None),
                Dof::Yaw => (o.yaw_rad, o.yaw_variance_rad2),
            };
            m.y[i] = value;
            match v {
                Some(v) if v > 0.0 => var[i] = v,
                _ => every_axis = false,
            }
        }
        if every_axis {
            m.variance = Some(var);
        } else {
            buf.spare_variance = Some(var);
        }
    }

    /// One odometry sample: fuse, control, allocate. Always answers with exactly one command.
    pub fn on_odometry(&mut self, now: Instant, o: &Odometry) -> Step {
        self.on_odometry_with(now, o, |_| {})
    }

    /// [`on_odometry`](Self::on_odometry) that hands the command to `send` as soon as it
    /// exists, before the work it does not depend on (the filter's covariance update and
    /// next time update, the supervisor's tick): the vehicle link's latency is only the
    /// path to the command. The returned step still carries the command (do not send it
    /// twice).
    pub fn on_odometry_with(
        &mut self,
        now: Instant,
        o: &Odometry,
        send: impl FnOnce(&ThrusterCommand),
    ) -> Step {
        let t = self.t(now);
        if o.roll_rad.is_finite() && o.pitch_rad.is_finite() {
            self.last_tilt_rad = [o.roll_rad, o.pitch_rad];
        }
        if o.position_ned_m.iter().all(|v| v.is_finite()) {
            self.last_position_ned_m = o.position_ned_m.into();
        }
        // Taken out for the sample (the vectors stay allocated) and put back at its end.
        let mut mbuf = std::mem::take(&mut self.measurement_buf);
        self.measurement_into(o, &mut mbuf);
        let meas = &mbuf.meas;
        let mut out = Vec::new();
        let mut result = if self.check_frozen(o, &mut out) {
            Err(None)
        } else if let Some(e) = self.stage1_gate(meas) {
            Err(Some(e))
        } else {
            self.filter
                .step_deferred(meas, &self.tau_applied)
                .map_err(Some)
        };
        self.reset_if_model_lost(&mut result, meas, &mut out);
        self.gate_outcome(&result, &mut out);
        let (fused, steps) = match result {
            Ok(report) => {
                self.supervisor.odometry_fused(t);
                if self.home.is_none() {
                    self.home = Some(self.filter.pose_ned());
                }
                (true, report.predicted_steps.max(1))
            }
            Err(e) => {
                let reason = e.map_or_else(
                    || "frozen (identical values)".to_string(),
                    |e| e.to_string(),
                );
                self.supervisor.odometry_refused(t, &reason);
                self.refusal_text(now, &reason, &mut out);
                (false, 1)
            }
        };
        if o.time_usec > self.last_time_usec || !fused {
            self.last_time_usec = self.last_time_usec.max(o.time_usec);
        }
        let y = fused.then_some(&meas.y);
        let command = self.control(now, o.time_usec, y, steps as f64 * self.dt_s);
        self.measurement_buf = mbuf;
        send(&command);
        self.filter.finish();
        out.append(&mut self.pending_texts);
        for e in self.supervisor.tick(t) {
            out.push(event_text(&e));
        }
        Step {
            command: Some(command),
            out,
        }
    }

    /// A sample that could not even be decoded into odometry: counted, answered if its time
    /// stamp is known (with the filter's prediction, no measurement fused).
    pub fn on_refused(&mut self, now: Instant, time_usec: Option<u64>, reason: &str) -> Step {
        let t = self.t(now);
        self.supervisor.odometry_refused(t, reason);
        self.faults.link_refused += 1;
        let mut out = Vec::new();
        self.refusal_text(now, reason, &mut out);
        let command = time_usec.map(|ts| self.control(now, ts, None, self.dt_s));
        // Texts the control step raised go out now (not only after the next fused sample).
        out.append(&mut self.pending_texts);
        Step { command, out }
    }
}
