//! The synchronous, deterministic core of the daemon: estimator -> reference -> control ->
//! allocation per odometry sample, the supervisor for arming/modes/failsafes, and the
//! parameter table. Time is an input (`now`, a monotonic instant from the shell; the samples'
//! own `time_usec` for the filter), so tests drive it without sockets or clocks.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use nalgebra::DVector;

use crate::allocation::{Allocation, AllocationError, Allocator};
use crate::config::{Config, ControlMode, Dof};
use crate::control::{
    ControlError, ControlGains, ControlInput, ControlOutput, Controller, RefState, ReferenceModel,
};
use crate::design::{Design, DesignError};
use crate::estimator::{
    EstimatorError, Fused, KalmanFilter, KalmanMatrices, Measurement, RejectReason,
};
use crate::link::LinkStats;
use crate::mission::{ExecEvent, Mission, MissionConfig, MissionInput, MissionOutput, Pose};
use crate::params::{Effect, ParamTable, Proposal};
use crate::state::SavedMission;
use crate::supervisor::{Decision, Event, FailsafeReason, Supervisor, Target};
use crate::types::{
    CommandResult, EstimateTelemetry, GcsOut, GcsRequest, Odometry, ParamRef, Rejection, Setpoint,
    Severity, TargetTelemetry, ThrusterCommand, VehicleStatus,
};

/// Heartbeat and SYS_STATUS period.
const HEARTBEAT_PERIOD: Duration = Duration::from_secs(1);
/// At most one STATUSTEXT about refused odometry per this period.
const REFUSAL_TEXT_PERIOD: Duration = Duration::from_secs(5);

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

/// Low-pass time constant of the measured-error RMS shown to the operator, s.
const RMS_WINDOW_S: f64 = 60.0;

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
    /// A weight change to design off the control path: run `plan::design(p.config())` and
    /// hand the result to [`Core::finish_redesign`].
    pub redesign: Option<Proposal>,
    /// Mission-protocol replies addressed to one peer (`Peer::link` says which).
    pub mission: Vec<MissionOutput>,
}

/// What a tick produced: the heartbeat for the vehicle link too.
#[derive(Debug, Default)]
pub struct TickOut {
    pub heartbeat: Option<VehicleStatus>,
    pub command: Option<ThrusterCommand>,
    pub out: Vec<GcsOut>,
    /// Mission-protocol retries addressed to one peer.
    pub mission: Vec<MissionOutput>,
}

/// One step's result for the vehicle and telemetry.
#[derive(Debug, Default)]
pub struct Step {
    pub command: Option<ThrusterCommand>,
    pub out: Vec<GcsOut>,
}

/// The sample's measurement, in buffers reused from sample to sample.
#[derive(Clone, Default)]
struct MeasurementBuf {
    meas: Measurement,
    spare_variance: Option<DVector<f64>>,
}

/// What the control law reads and writes each sample, in buffers reused from sample to
/// sample.
#[derive(Clone, Default)]
struct LawInputs {
    reference: RefState,
    x_hat_ned: DVector<f64>,
    out: ControlOutput,
}

/// The autopilot core.
#[derive(Clone)]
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
    /// A re-design is running off the control path; later weight changes wait in the queue.
    redesign_in_flight: bool,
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
}

/// Values of one odometry sample compared for the frozen-stream check (pose, velocities,
/// rates), as received.
type OdomValues = [f64; 12];

/// The state of the fault detectors (see [`Core::check_frozen`], [`Core::gate_outcome`],
/// [`Core::check_gcs`], [`Core::check_thrusters`]).
#[derive(Clone, Debug, Default)]
struct FaultWatch {
    /// The values of the last in-order sample.
    last_values: Option<OdomValues>,
    /// Consecutive in-order samples identical to their predecessor.
    identical_run: u32,
    /// The frozen stream was announced (until a sample differs).
    frozen: bool,
    /// Samples refused as frozen so far.
    frozen_refused: u64,
    /// Samples refused before the filter (non-finite fields, undecodable), so far.
    link_refused: u64,
    /// Samples refused by the stage-1 fixed gate, so far.
    stage1_refused: u64,
    /// Consecutive samples refused by the innovation gate.
    gate_run: u32,
    /// Stage 1 of the position-jump failsafe was announced (until a sample is fused).
    gate_warned: bool,
    /// Last message from any ground station.
    last_gcs: Option<Instant>,
    /// The GCS link-loss action ran (until a GCS is heard again).
    gcs_lost: bool,
    /// The healthy thrusters cannot produce the controlled DOFs (the reason).
    thrusters_insufficient: Option<String>,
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

/// The filter's matrices from a design (the plant part of the discrete design).
fn kalman_matrices(design: &Design) -> KalmanMatrices {
    let (ad, bd) = design.discrete_plant();
    KalmanMatrices {
        ad,
        bd,
        c: design.plant.c.clone(),
        wd: design.discrete.wd.clone(),
        vd: design.discrete.vd.clone(),
        p0: design.extra.s_pred.clone(),
        dt_s: design.dt_s,
    }
}

/// The control gains of a design: discrete integral LQG and plain LQG.
fn control_gains(design: &Design) -> ControlGains {
    let (kx, ke) = design.discrete_gains();
    ControlGains {
        kx,
        ke,
        k0: design.extra.k_plain_discrete.clone(),
    }
}

impl Core {
    /// Builds the core from a validated config and the parameter values saved earlier (they
    /// override the file's; a saved value that is unknown or invalid is an error naming it),
    /// and runs the controller design for the result.
    pub fn new(config: Config, saved: &BTreeMap<String, f64>) -> Result<Core, CoreError> {
        let mut params = ParamTable::new(&config);
        params
            .load_overrides(saved)
            .map_err(|e| CoreError::SavedParam {
                name: e.name().to_string(),
                reason: e.to_string(),
            })?;
        let config = params.config().clone();
        let design = crate::plan::design(&config)?;
        let dofs = config.controller.dofs.clone();
        let n = dofs.len();
        let filter = KalmanFilter::new(
            kalman_matrices(&design),
            &dofs,
            config.estimator.innovation_gate_sigma,
        )?;
        let gains = control_gains(&design);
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
        })
    }

    /// Restores the mission and origin saved in `--state-dir`.
    pub fn restore_mission(&mut self, saved: SavedMission) {
        // An origin set over MAVLink and saved wins over the configuration's.
        self.origin = saved.origin.or(self.origin);
        let cfg = MissionConfig {
            depth_controlled: self.dofs.contains(&Dof::Z),
            ..Default::default()
        };
        self.mission = Mission::with_items(cfg, saved.items);
        self.mission.set_origin(self.origin);
    }

    /// The mission and origin to persist, once after each change.
    pub fn take_dirty_mission(&mut self) -> Option<SavedMission> {
        std::mem::take(&mut self.mission_dirty).then(|| SavedMission {
            origin: self.origin,
            items: self.mission.items().to_vec(),
        })
    }

    /// A mission-protocol message from a ground station.
    pub fn on_mission(&mut self, now: Instant, input: MissionInput) -> Outputs {
        let t = self.t(now);
        let outs = self.mission.handle(t, input);
        let mut o = Outputs::default();
        self.gcs_heard(now, &mut o.out);
        self.mission_outputs(outs, &mut o.mission, &mut o.out);
        o
    }

    /// Sorts mission outputs: peer replies, broadcasts, persistence, notices.
    fn mission_outputs(
        &mut self,
        outs: Vec<MissionOutput>,
        replies: &mut Vec<MissionOutput>,
        out: &mut Vec<(Route, GcsOut)>,
    ) {
        for m in outs {
            match m {
                MissionOutput::Stored(items) => {
                    tracing::info!("mission stored: {} items", items.len());
                    self.mission_dirty = true;
                    self.mission_running = false;
                }
                MissionOutput::Notice(text) => {
                    tracing::info!("mission: {text}");
                    out.push((
                        Route::All,
                        GcsOut::StatusText {
                            severity: Severity::Warning,
                            text,
                        },
                    ));
                }
                MissionOutput::SendCurrent { .. } => out.push((Route::All, GcsOut::Mission(m))),
                other => replies.push(other),
            }
        }
    }

    /// AUTO: the executor picks the target; arrivals and completion are reported, and the end
    /// of the mission (or an item that cannot be executed) switches to POSHOLD.
    fn run_mission(&mut self, now: Instant, time_usec: u64) {
        let t = self.t(now);
        let mut events = Vec::new();
        if !self.mission_running {
            self.mission_running = true;
            events.extend(self.mission.start());
        }
        let pose_v = self.filter.pose_ned();
        let mut pose = Pose {
            position_ned_m: [0.0; 3],
            yaw_rad: 0.0,
        };
        for (i, d) in self.dofs.iter().enumerate() {
            match d {
                Dof::X => pose.position_ned_m[0] = pose_v[i],
                Dof::Y => pose.position_ned_m[1] = pose_v[i],
                Dof::Z => pose.position_ned_m[2] = pose_v[i],
                Dof::Yaw => pose.yaw_rad = pose_v[i],
                Dof::Roll | Dof::Pitch => {}
            }
        }
        // Vehicle time, so holds run in simulated time in lockstep.
        let step = self.mission.step(Duration::from_micros(time_usec), pose);
        events.extend(step.events);
        if let Some(tp) = step.target {
            let mut tgt = pose_v.clone();
            for (i, d) in self.dofs.iter().enumerate() {
                match d {
                    Dof::X => tgt[i] = tp.position_ned_m[0],
                    Dof::Y => tgt[i] = tp.position_ned_m[1],
                    Dof::Z => tgt[i] = tp.position_ned_m[2],
                    Dof::Yaw => tgt[i] = tp.yaw_rad,
                    Dof::Roll | Dof::Pitch => {}
                }
            }
            if self.target.as_ref() != Some(&tgt) {
                let _ = self.reference.set_target(&tgt);
                self.target = Some(tgt);
            }
        }
        for e in events {
            match e {
                ExecEvent::Reached { seq } => {
                    tracing::info!("mission item {seq} reached");
                    self.pending_texts.push(GcsOut::MissionReached { seq });
                }
                ExecEvent::Current { .. } => {
                    self.pending_texts
                        .push(GcsOut::Mission(self.mission.current_status()));
                }
                ExecEvent::Finished | ExecEvent::NoOrigin { .. } => {
                    let why = match e {
                        ExecEvent::NoOrigin { seq } => {
                            format!("Mission item {seq}: no global origin")
                        }
                        _ => "Mission complete".to_string(),
                    };
                    tracing::info!("{why}: POSHOLD");
                    self.pending_texts.push(GcsOut::StatusText {
                        severity: Severity::Info,
                        text: format!("{why}: POSHOLD"),
                    });
                    self.pending_texts
                        .push(GcsOut::Mission(self.mission.current_status()));
                    let d = self
                        .supervisor
                        .request_mode(t, crate::types::Mode::PosHold.custom_mode());
                    for ev in &d.events {
                        self.pending_texts.push(event_text(ev));
                    }
                    self.mission_running = false;
                }
            }
        }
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

    /// Parameters to persist (the values that differ from the configuration), once after
    /// each change.
    pub fn take_dirty_params(&mut self) -> Option<BTreeMap<String, f64>> {
        std::mem::take(&mut self.params_dirty).then(|| self.params.overrides())
    }

    /// The parameter table (read-only view).
    pub fn params(&self) -> &ParamTable {
        &self.params
    }

    fn status(&self, stats: &LinkStats) -> VehicleStatus {
        VehicleStatus {
            armed: self.supervisor.armed(),
            mode: self.supervisor.mode(),
            system_status: self.supervisor.system_status(),
            errors_comm: stats.errors_comm(),
            drop_rate_comm_centipercent: stats.drop_rate_comm(),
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
        // Taken out for the sample (the vectors stay allocated) and put back at its end.
        let mut mbuf = std::mem::take(&mut self.measurement_buf);
        self.measurement_into(o, &mut mbuf);
        let meas = &mbuf.meas;
        let mut out = Vec::new();
        let result = if self.check_frozen(o, &mut out) {
            Err(None)
        } else if let Some(e) = self.stage1_gate(meas) {
            Err(Some(e))
        } else {
            self.filter
                .step_deferred(meas, &self.tau_applied)
                .map_err(Some)
        };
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

    /// Frozen-stream detection: an in-order sample whose values (pose, velocities, rates)
    /// equal its predecessor's, the `failsafe.frozen_samples`-th such in a row or later, while
    /// the sensor reports noise or thrust is applied, is refused (a real sensor's noise or the
    /// vehicle's motion changes some value every sample). Announced once per episode; the
    /// odometry timeout then surfaces, quoting "frozen". Out-of-order samples are left to the
    /// filter (a stream frozen with its time stamps is refused as out of order).
    fn check_frozen(&mut self, o: &Odometry, out: &mut Vec<GcsOut>) -> bool {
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
    fn gate_outcome(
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

    /// Stage 1 of the position-jump failsafe holds a fixed gate: the filter's own gate widens
    /// as its covariance grows on prediction alone and would soon let the jumped fix in (the
    /// estimate would step by the jump and the vehicle follow it). While stage 1 holds, a
    /// sample farther from the prediction than `gate_sigma` x 2 x the configured measurement
    /// noise on any axis is refused here (as gated, counted); one inside is left to the filter
    /// and, if fused, ends the episode.
    fn stage1_gate(&mut self, meas: &Measurement) -> Option<RejectReason> {
        if !self.faults.gate_warned || !self.filter.is_initialized() {
            return None;
        }
        let pose = self.filter.pose_ned();
        let gate = self.config.estimator.innovation_gate_sigma;
        for (i, d) in self.dofs.iter().enumerate() {
            let mut r = meas.y.get(i).copied()? - pose[i];
            if *d == Dof::Yaw {
                r = (r + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                    - std::f64::consts::PI;
            }
            let std = self
                .config
                .estimator
                .measurement_noise_std
                .get(i)
                .copied()
                .unwrap_or(0.0);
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
    fn gcs_heard(&mut self, now: Instant, out: &mut Vec<(Route, GcsOut)>) {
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
    fn check_gcs(&mut self, now: Instant, out: &mut Vec<GcsOut>) {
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
    fn check_thrusters(&mut self, out: &mut Vec<GcsOut>) {
        if let Some(reason) = &self.faults.thrusters_insufficient
            && let Some(e) = self.supervisor.enter_failsafe(FailsafeReason::Thrusters)
        {
            tracing::error!("{reason}");
            out.push(event_text(&e));
        }
    }

    /// The STATUSTEXT after a THR<i>_HEALTHY change.
    fn health_text(&self, o: &mut Outputs, name: &str) {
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

    fn refusal_text(&mut self, now: Instant, reason: &str, out: &mut Vec<GcsOut>) {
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

    /// Applies a new hold request from the supervisor (mode entry, arming, setpoint).
    fn apply_hold_request(&mut self) {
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
                if let Some(i) = self.dofs.iter().position(|d| *d == Dof::Z) {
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
    fn control(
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
                        if let Target::Surface { .. } = hold {
                            // SURFACE: no horizontal thrust and no yaw; depth (if controlled)
                            // ascends under the law.
                            for (i, d) in self.dofs.iter().enumerate() {
                                if *d != Dof::Z {
                                    tau[i] = 0.0;
                                }
                            }
                        }
                        self.finish(time_usec, tau)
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

    fn finish(&mut self, time_usec: u64, tau: &DVector<f64>) -> ThrusterCommand {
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

    fn decision(&mut self, o: &mut Outputs, d: &Decision) {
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

    fn text(o: &mut Outputs, severity: Severity, text: String) {
        o.out
            .push((Route::All, GcsOut::StatusText { severity, text }));
    }

    /// PARAM_SET: every one is answered by a PARAM_VALUE with the value in force (the old
    /// one when refused, with a STATUSTEXT saying why). Weight and noise changes are
    /// re-designed off the control path first ([`Outputs::redesign`]).
    fn param_set(&mut self, o: &mut Outputs, name: &str, value: f32) {
        let Some(index) = self.params.index_of(name) else {
            Self::text(
                o,
                Severity::Warning,
                format!("PARAM_SET: unknown parameter {name}"),
            );
            return;
        };
        let effect = self.params.spec(index).map(|s| s.effect);
        let proposal = match self.params.propose(name, value) {
            Ok(p) => p,
            Err(e) => {
                tracing::info!("PARAM_SET refused: {e}");
                Self::text(o, Severity::Warning, e.status_text());
                self.push_param(o, index);
                return;
            }
        };
        match effect {
            Some(Effect::Redesign) => {
                if self.redesign_in_flight {
                    // Latest value wins per parameter, so the queue is bounded by the
                    // table (a PARAM_SET storm cannot grow it).
                    match self.redesign_queue.iter_mut().find(|(n, _)| n == name) {
                        Some(queued) => queued.1 = value,
                        None => self.redesign_queue.push_back((name.to_string(), value)),
                    }
                } else {
                    self.redesign_in_flight = true;
                    o.redesign = Some(proposal);
                }
            }
            _ => {
                let before = self.params.clone();
                let outcome = self.params.commit(proposal);
                if let Err(reason) = self.apply_live() {
                    // Put everything back as it was: the change is refused.
                    self.params = before;
                    let _ = self.apply_live();
                    Self::text(o, Severity::Warning, format!("{name} refused: {reason}"));
                } else if outcome.changed() {
                    tracing::info!("{name} {} -> {}", outcome.old, outcome.new);
                    self.params_dirty = true;
                    if name.ends_with("_HEALTHY") {
                        self.health_text(o, name);
                    }
                    if name == "CTRL_MODE" {
                        let m = self.controller.mode();
                        Self::text(
                            o,
                            Severity::Info,
                            format!("CTRL_MODE {} ({})", m.param_value(), m.name()),
                        );
                    }
                }
                self.push_param(o, index);
            }
        }
    }

    fn push_param(&self, o: &mut Outputs, index: u16) {
        if let Some(e) = self.params.get(index) {
            o.out.push((Route::All, param_out(&e)));
        }
    }

    /// Applies the parameter table's configuration to the running parts without a jump:
    /// the law is rebuilt with the same gains and takes over bumplessly, the reference model
    /// continues from its state, the allocator is rebuilt, gate and failsafe set.
    fn apply_live(&mut self) -> Result<(), String> {
        let cfg = self.params.config().clone();
        let dofs = &self.dofs;
        let mut controller =
            Controller::new(&cfg.controller, self.gains.clone()).map_err(|e| e.to_string())?;
        let mut reference =
            ReferenceModel::new(&cfg.controller.reference, dofs).map_err(|e| e.to_string())?;
        let (allocator, thrusters_insufficient) =
            healthy_allocator(&cfg, dofs).map_err(|e| e.to_string())?;
        let state = self.reference.state();
        let target = self.reference.target();
        if self.reference_live {
            reference
                .reset(&state.position, &state.velocity)
                .map_err(|e| e.to_string())?;
            reference.set_target(&target).map_err(|e| e.to_string())?;
        }
        controller.adopt(&self.controller);
        controller.set_mode(cfg.controller.mode);
        self.controller = controller;
        self.reference = reference;
        self.allocator = allocator;
        self.filter
            .set_gate_sigma(cfg.estimator.innovation_gate_sigma);
        self.supervisor.set_failsafe(&cfg.failsafe);
        self.faults.thrusters_insufficient = thrusters_insufficient;
        self.config = cfg;
        Ok(())
    }

    /// The end of a re-design started by a weight change: swaps the new gains and filter in
    /// bumplessly and reports the new predicted RMS, or refuses the change (the old value
    /// stays and a STATUSTEXT says why). Starts the next queued change, if any.
    pub fn finish_redesign(&mut self, p: Proposal, result: Result<Design, DesignError>) -> Outputs {
        let mut o = Outputs::default();
        self.redesign_in_flight = false;
        let before = self.params.clone();
        let outcome = self.params.commit(p);
        let name = outcome.name.clone();
        match result {
            Ok(design) => {
                let old_rms = self.predicted_rms.0;
                let gains = control_gains(&design);
                let swap = (|| -> Result<(), String> {
                    self.filter
                        .replace_matrices(kalman_matrices(&design))
                        .map_err(|e| e.to_string())?;
                    self.gains = gains.clone();
                    self.apply_live()
                })();
                match swap {
                    Ok(()) => {
                        self.ke = gains.ke;
                        self.predicted_rms = (
                            design.predicted.rms_position_m,
                            design.predicted.rms_heading_rad,
                        );
                        self.params_dirty |= outcome.changed();
                        let fmt = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.4}"));
                        let text = format!(
                            "{name} set: RMS pos {} -> {} m",
                            fmt(old_rms),
                            fmt(self.predicted_rms.0)
                        );
                        tracing::info!("{text}");
                        Self::text(&mut o, Severity::Info, text);
                    }
                    Err(reason) => {
                        self.params = before;
                        let _ = self.apply_live();
                        Self::text(
                            &mut o,
                            Severity::Warning,
                            format!("{name} refused: {reason}"),
                        );
                    }
                }
            }
            Err(e) => {
                self.params = before;
                tracing::warn!("{name} refused: the design failed: {e}");
                let mut text = format!("{name} refused: design failed: {e}");
                text.truncate(text.char_indices().nth(50).map_or(text.len(), |(i, _)| i));
                Self::text(&mut o, Severity::Warning, text);
            }
        }
        if let Some(index) = self.params.index_of(&name) {
            self.push_param(&mut o, index);
        }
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

    /// The 10 Hz housekeeping: failsafe checks, heartbeat at 1 Hz, telemetry.
    pub fn tick(
        &mut self,
        now: Instant,
        unix_time_usec: u64,
        stats: &LinkStats,
        dropped_datagrams: u64,
    ) -> TickOut {
        let t = self.t(now);
        let mut tick = TickOut::default();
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

    /// Operator telemetry (NAMED_VALUE_FLOAT, 1 Hz): the disturbance the integrator cancels
    /// (DIST_N, DIST_E in N; DIST_YAW in N m), its equivalent current (CUR_SPD m/s, CUR_DIR
    /// deg toward), and the designed vs measured RMS error (RMS_PRED, RMS_MEAS in m;
    /// HDG_PRED, HDG_MEAS in rad), so one sees whether the vehicle performs as designed.
    fn performance_telemetry(&self, time_boot_ms: u32, out: &mut Vec<GcsOut>) {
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
            let get = |want: Dof| self.dofs.iter().position(|d| *d == want).map(|i| dist[i]);
            let (fn_, fe) = (get(Dof::X).unwrap_or(0.0), get(Dof::Y).unwrap_or(0.0));
            push("DIST_N", fn_);
            push("DIST_E", fe);
            if let Some(m) = get(Dof::Yaw) {
                push("DIST_YAW", m);
            }
            let (speed, dir) = self.equivalent_current(fn_, fe);
            push("CUR_SPD", speed);
            push("CUR_DIR", dir);
        }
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

    /// HOME_POSITION for the GCS, once there is a home.
    fn home_out(&self) -> Option<GcsOut> {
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

    /// The disturbance the integrator is cancelling, in NED (N, N, [N,] N m), from its
    /// steady force: tau_int = -Ke e (integral LQG, paper eq. 14) or Ki e (PID), body axes,
    /// rotated to NED; the disturbance is its opposite. `None` for plain LQG (no integrator).
    fn disturbance_ned(&self) -> Option<DVector<f64>> {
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
    /// sec. 6.4), back in NED. Returns (speed m/s, direction it flows toward, deg from north).
    fn equivalent_current(&self, force_n: f64, force_e: f64) -> (f64, f64) {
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
        let vn = c * v_body[0] - s * v_body[1];
        let ve = s * v_body[0] + c * v_body[1];
        let dir = ve.atan2(vn).to_degrees().rem_euclid(360.0);
        (vn.hypot(ve), dir)
    }

    /// Updates the measured error statistics with one fused sample (reference vs measurement).
    fn record_error(&mut self, y: &DVector<f64>, reference: &DVector<f64>, dt_s: f64) {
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

    fn estimate(&self, time_boot_ms: u32) -> EstimateTelemetry {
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

fn param_out(e: &crate::params::ParamEntry) -> GcsOut {
    GcsOut::ParamValue {
        name: e.name.clone(),
        value: e.value,
        index: e.index,
        count: e.count,
    }
}

fn event_text(e: &Event) -> GcsOut {
    GcsOut::StatusText {
        severity: e.severity(),
        text: e.text(),
    }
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
