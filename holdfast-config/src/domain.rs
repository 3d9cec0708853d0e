//! Validated domain types: what the rest of holdfast works with. Built once from the TOML
//! shapes in `crate::schema`; every check names the key it refers to.

use nalgebra::{DMatrix, Matrix3, Matrix6, Unit, Vector3, Vector6};

use crate::Dof;
use crate::error::{ConfigError, Ctx};
use crate::schema::{self, FileToml, ModeToml};

/// The whole configuration of one vehicle set-up.
#[derive(Debug, Clone)]
pub struct Config {
    /// Where it came from (a path, or `<built-in default>`), for messages.
    pub source: String,
    pub vehicle: Vehicle,
    pub controller: Controller,
    pub estimator: Estimator,
    pub failsafe: Failsafe,
    pub sitl: Sitl,
    pub signing: Signing,
    /// The design scheduled on the estimated current (`[schedule]`).
    pub schedule: Schedule,
    /// Geodetic anchor of the local NED frame for global-frame mission items (`[origin]`;
    /// SET_GPS_GLOBAL_ORIGIN replaces it at run time).
    pub origin: Option<Origin>,
    /// The link to an ArduSub vehicle (`[ardusub]`), for `holdfast run --backend ardusub`.
    pub ardusub: Option<ArduSub>,
}

/// What crosses the link to an ArduSub vehicle: holdfast is its pilot, sending MANUAL_CONTROL
/// through ArduSub's joystick path and mixer (docs/interface.md, "ArduSub backend").
#[derive(Debug, Clone, PartialEq)]
pub struct ArduSub {
    /// System id holdfast uses on the link; ArduSub obeys only `MAV_GCS_SYSID` (255).
    pub gcs_sysid: u8,
    /// ArduSub's joystick gain (`JS_GAIN_DEFAULT`): a full stick is this share of the motor range.
    pub js_gain: f64,
    /// ArduSub's throttle gain (`JS_THR_GAIN`), on top of `js_gain` for the vertical stick.
    pub throttle_gain: f64,
    /// Thrust grows as |motor output|^exponent (2 for ArduSub's simulator).
    pub thrust_exponent: f64,
    /// Motor output (share of the range) at or below which the ESC gives no thrust: its deadzone.
    pub motor_deadband: f64,
    /// ArduSub's `FRAME_CONFIG` the motor table was written for; checked at start when given.
    pub frame_config: Option<u8>,
    /// Per thruster, in `vehicle.thrusters` order: ArduSub's mixer factors
    /// [forward, lateral, throttle, yaw] (motor output per unit of each stick input).
    pub motors: Vec<[f64; 4]>,
    /// How long to wait for ArduSub's first HEARTBEAT and parameters at start, s.
    pub connect_timeout_s: f64,
}

/// A point on WGS-84: degrees, and metres above mean sea level.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Origin {
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub alt_m: f64,
}

/// Rigid body, hydrodynamics and thrusters (Fossen 2021, ch. 3 and 6). Body frame FRD with
/// the origin CO at the centre of buoyancy unless `r_b_m` says otherwise.
#[derive(Debug, Clone)]
pub struct Vehicle {
    pub name: String,
    pub mass_kg: f64,
    /// Principal moments about the CG [Ix, Iy, Iz] (products of inertia taken as zero).
    pub inertia_kgm2: Vector3<f64>,
    /// CG relative to CO, body FRD.
    pub r_g_m: Vector3<f64>,
    /// CB relative to CO, body FRD.
    pub r_b_m: Vector3<f64>,
    /// Diagonal of M_A (added mass, positive magnitudes: M_A = diag(added_mass)).
    pub added_mass: Vector6<f64>,
    /// Diagonal of the linear damping D_lin (positive magnitudes).
    pub damping_linear: Vector6<f64>,
    /// Diagonal of the quadratic damping: force = -d_q |nu_r| nu_r.
    pub damping_quadratic: Vector6<f64>,
    pub weight_n: f64,
    pub buoyancy_n: f64,
    pub thrusters: Vec<Thruster>,
}

/// One thruster: force along `axis` (body FRD) applied at `position_m`.
#[derive(Debug, Clone)]
pub struct Thruster {
    pub name: String,
    pub position_m: Vector3<f64>,
    pub axis: Unit<Vector3<f64>>,
    pub max_forward_n: f64,
    pub max_reverse_n: f64,
    pub time_constant_s: f64,
    /// Normalized commands with |u| below this produce no thrust.
    pub deadband: f64,
    /// The autopilot allocates over healthy thrusters only (`THR<i>_HEALTHY`); a thruster
    /// marked unhealthy gets command 0. The simulator ignores it (`sitl.faults` kills one).
    pub healthy: bool,
}

/// Skew-symmetric cross-product matrix S(a), S(a) b = a x b (Fossen 2021 eq. 2.10).
pub fn skew(a: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -a.z, a.y, a.z, 0.0, -a.x, -a.y, a.x, 0.0)
}

impl Vehicle {
    /// Inertia tensor about the CG.
    pub fn inertia_cg(&self) -> Matrix3<f64> {
        Matrix3::from_diagonal(&self.inertia_kgm2)
    }

    /// Rigid-body mass matrix about CO (Fossen 2021 eq. 3.44):
    /// [[m I, -m S(r_g)], [m S(r_g), I_g - m S(r_g)^2]].
    pub fn m_rb(&self) -> Matrix6<f64> {
        let m = self.mass_kg;
        let s = skew(&self.r_g_m);
        let mut out = Matrix6::zeros();
        out.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(Matrix3::identity() * m));
        out.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-m * s));
        out.fixed_view_mut::<3, 3>(3, 0).copy_from(&(m * s));
        out.fixed_view_mut::<3, 3>(3, 3)
            .copy_from(&(self.inertia_cg() - m * s * s));
        out
    }

    /// Added-mass matrix M_A = diag(added_mass).
    pub fn m_a(&self) -> Matrix6<f64> {
        Matrix6::from_diagonal(&self.added_mass)
    }

    /// M = M_RB + M_A (paper eq. 1).
    pub fn mass_matrix(&self) -> Matrix6<f64> {
        self.m_rb() + self.m_a()
    }

    /// Linear damping D = diag(damping_linear).
    pub fn d_lin(&self) -> Matrix6<f64> {
        Matrix6::from_diagonal(&self.damping_linear)
    }

    /// Thrust configuration matrix T (6 x n): column i = [axis_i; r_i x axis_i], so the
    /// generalized force is tau = T f for thruster forces f (Fossen 2021 eq. 11.4).
    pub fn thrust_configuration(&self) -> DMatrix<f64> {
        let mut t = DMatrix::zeros(6, self.thrusters.len());
        for (i, th) in self.thrusters.iter().enumerate() {
            let e = th.axis.into_inner();
            let moment = th.position_m.cross(&e);
            for k in 0..3 {
                t[(k, i)] = e[k];
                t[(k + 3, i)] = moment[k];
            }
        }
        t
    }

    /// Rows/columns of M for the controlled DOFs (the M of paper eq. 3).
    pub fn mass_matrix_of(&self, dofs: &[Dof]) -> DMatrix<f64> {
        sub_matrix(&self.mass_matrix(), dofs)
    }

    /// Rows/columns of D_lin for the controlled DOFs (the D of paper eq. 3).
    pub fn damping_of(&self, dofs: &[Dof]) -> DMatrix<f64> {
        sub_matrix(&self.d_lin(), dofs)
    }
}

fn sub_matrix(m: &Matrix6<f64>, dofs: &[Dof]) -> DMatrix<f64> {
    DMatrix::from_fn(dofs.len(), dofs.len(), |i, j| {
        m[(dofs[i].index(), dofs[j].index())]
    })
}

/// Which law runs (parameter `CTRL_MODE`: 0 = PID, 1 = LQG, 2 = integral LQG).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControlMode {
    Pid,
    Lqg,
    Ilqg,
}

impl ControlMode {
    /// The `CTRL_MODE` parameter value.
    pub fn param_value(self) -> u8 {
        match self {
            ControlMode::Pid => 0,
            ControlMode::Lqg => 1,
            ControlMode::Ilqg => 2,
        }
    }

    /// From a `CTRL_MODE` value; None for anything but 0, 1, 2.
    pub fn from_param(v: f64) -> Option<ControlMode> {
        if v == 0.0 {
            Some(ControlMode::Pid)
        } else if v == 1.0 {
            Some(ControlMode::Lqg)
        } else if v == 2.0 {
            Some(ControlMode::Ilqg)
        } else {
            None
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            ControlMode::Pid => "pid",
            ControlMode::Lqg => "lqg",
            ControlMode::Ilqg => "ilqg",
        }
    }
}

/// Controller set-up. Per-DOF vectors are in the order of `dofs`.
#[derive(Debug, Clone)]
pub struct Controller {
    pub mode: ControlMode,
    pub rate_hz: f64,
    pub dofs: Vec<Dof>,
    /// Q diagonal on eta (position/angle error) per DOF.
    pub q_position: Vec<f64>,
    /// Q diagonal on nu (velocity) per DOF.
    pub q_velocity: Vec<f64>,
    /// Qe diagonal on the integral states (paper eq. 13).
    pub q_integral: Vec<f64>,
    /// R diagonal on tau (paper eq. 13).
    pub r: Vec<f64>,
    /// Generalized-force box the controller may demand, N or N m per DOF.
    pub tau_max: Vec<f64>,
    pub pid: Pid,
    pub reference: ReferenceModel,
}

impl Controller {
    /// Control period dt = 1 / rate.
    pub fn dt_s(&self) -> f64 {
        1.0 / self.rate_hz
    }

    /// Q on x = [eta; nu] (2n x 2n, diagonal).
    pub fn q_matrix(&self) -> DMatrix<f64> {
        let mut d = self.q_position.clone();
        d.extend_from_slice(&self.q_velocity);
        DMatrix::from_diagonal(&nalgebra::DVector::from_vec(d))
    }

    /// Qe (n x n, diagonal).
    pub fn qe_matrix(&self) -> DMatrix<f64> {
        DMatrix::from_diagonal(&nalgebra::DVector::from_vec(self.q_integral.clone()))
    }

    /// R (n x n, diagonal).
    pub fn r_matrix(&self) -> DMatrix<f64> {
        DMatrix::from_diagonal(&nalgebra::DVector::from_vec(self.r.clone()))
    }
}

/// Baseline PID gains per DOF (paper eq. 6).
#[derive(Debug, Clone)]
pub struct Pid {
    pub kp: Vec<f64>,
    pub ki: Vec<f64>,
    pub kd: Vec<f64>,
}

/// Reference model: Fossen's third-order filter (Fossen 2021 sec. 12.1.1) with rate and
/// acceleration limits, between the setpoint and the controller.
#[derive(Debug, Clone)]
pub struct ReferenceModel {
    pub enabled: bool,
    pub omega_rad_s: f64,
    pub zeta: f64,
    pub max_speed_mps: f64,
    pub max_accel_mps2: f64,
    pub max_yaw_rate_radps: f64,
    pub max_yaw_accel_radps2: f64,
}

/// Kalman filter noise levels per controlled DOF.
#[derive(Debug, Clone)]
pub struct Estimator {
    /// Std of the disturbance force per control period, N or N m (docs/theory.md sec. 5).
    pub process_noise_std: Vec<f64>,
    /// Std of the position/angle measurement per sample, m or rad.
    pub measurement_noise_std: Vec<f64>,
    /// Innovations beyond this many standard deviations are refused.
    pub innovation_gate_sigma: f64,
}

/// Failsafe timing.
#[derive(Debug, Clone)]
pub struct Failsafe {
    pub odometry_timeout_s: f64,
    /// MANUAL without MANUAL_CONTROL for this long: zero thrust and a STATUSTEXT, s.
    pub manual_timeout_s: f64,
    /// No message from any ground station for this long while armed: `gcs_action`, s;
    /// 0 disables the GCS failsafe.
    pub gcs_timeout_s: f64,
    pub gcs_action: GcsAction,
    /// This many consecutive odometry samples with identical values (while noise is reported
    /// or thrust applied) mean a frozen sensor: refused from then on.
    pub frozen_samples: u32,
    /// This many consecutive samples refused by the innovation gate: stage 1 of the
    /// position-jump failsafe (STATUSTEXT, hold on the prediction). Stage 2 is
    /// `odometry_timeout_s` without a fused sample: SURFACE.
    pub gate_warn_samples: u32,
}

impl Default for Failsafe {
    /// The documented defaults (`config/default.toml`).
    fn default() -> Self {
        Failsafe {
            odometry_timeout_s: 1.0,
            manual_timeout_s: 0.5,
            gcs_timeout_s: 5.0,
            gcs_action: GcsAction::PosHold,
            frozen_samples: 10,
            gate_warn_samples: 10,
        }
    }
}

/// Gain scheduling on the estimated current: when the current seen in body axes at the
/// held heading moves from the one the running design was made for, the daemon designs at
/// the new operating point off the control path and swaps it in bumplessly.
#[derive(Debug, Clone, PartialEq)]
pub struct Schedule {
    pub enabled: bool,
    /// Re-design when the relative flow vector (current in body axes at the held heading)
    /// differs from the designed one by more than this, m/s.
    pub flow_threshold_mps: f64,
    /// ... or the held heading by more than this (with a current), rad.
    pub heading_threshold_rad: f64,
    /// Time constant of the first-order low-pass on the current estimate, s.
    pub filter_time_constant_s: f64,
    /// Current estimates are bounded to this speed, m/s.
    pub max_speed_mps: f64,
    /// Shortest time between two operating-point design requests, s.
    pub min_interval_s: f64,
    /// A filtered current slower than this counts as still water, m/s.
    pub still_water_below_mps: f64,
}

impl Default for Schedule {
    /// The documented defaults (`config/default.toml`).
    fn default() -> Self {
        Schedule {
            enabled: true,
            flow_threshold_mps: 0.1,
            heading_threshold_rad: 20f64.to_radians(),
            filter_time_constant_s: 20.0,
            max_speed_mps: 2.0,
            min_interval_s: 10.0,
            still_water_below_mps: 0.05,
        }
    }
}

/// What the GCS link-loss failsafe does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GcsAction {
    /// STATUSTEXT and log only.
    Warn,
    /// Keep station: POSHOLD, GUIDED and AUTO keep their fixed targets; MANUAL (whose sticks
    /// come over the lost link) switches to POSHOLD.
    PosHold,
    /// The failsafe SURFACE (system status CRITICAL).
    Surface,
}

impl GcsAction {
    /// Parameter value: 0 warn, 1 poshold, 2 surface.
    pub fn param_value(self) -> u8 {
        match self {
            GcsAction::Warn => 0,
            GcsAction::PosHold => 1,
            GcsAction::Surface => 2,
        }
    }

    pub fn from_param(v: f64) -> Option<GcsAction> {
        if v == 0.0 {
            Some(GcsAction::Warn)
        } else if v == 1.0 {
            Some(GcsAction::PosHold)
        } else if v == 2.0 {
            Some(GcsAction::Surface)
        } else {
            None
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            GcsAction::Warn => "warn",
            GcsAction::PosHold => "poshold",
            GcsAction::Surface => "surface",
        }
    }
}

/// MAVLink 2 signing policy (used only with `holdfast run --signing-key`).
#[derive(Debug, Clone, PartialEq)]
pub struct Signing {
    /// Sign the vehicle link too (and act only on verified vehicle frames).
    pub vehicle_link: bool,
    /// MAVLink message names a GCS endpoint may still pass unsigned (e.g. RADIO_STATUS).
    pub allow_unsigned: Vec<String>,
}

/// Most entries in `signing.allow_unsigned`: the list is meant to stay short.
pub const MAX_ALLOW_UNSIGNED: usize = 8;

/// Simulator set-up (only `holdfast-sitl` and `--vehicle sim` use it).
#[derive(Debug, Clone)]
pub struct Sitl {
    pub scenario: String,
    pub seed: u64,
    pub physics_step_s: f64,
    pub odometry_rate_hz: f64,
    pub lockstep_timeout_s: f64,
    /// Std of the held body-frame disturbance [X Y Z K M N] per sensor period.
    pub disturbance_std: Vector6<f64>,
    pub position_noise_m: f64,
    pub heading_noise_rad: f64,
    pub attitude_noise_rad: f64,
    pub velocity_noise_mps: f64,
    pub rate_noise_radps: f64,
    pub latency_s: f64,
    pub dropout_probability: f64,
    pub initial_position_ned_m: Vector3<f64>,
    pub initial_yaw_rad: f64,
    pub current: Current,
    pub truth: Truth,
    pub faults: Faults,
}

/// Injected faults (`[sitl.faults]`), drawn from their own random stream so a run without
/// them is bit-identical to one before they existed. Times are simulated seconds; a negative
/// `*_at_s` means never.
#[derive(Debug, Clone, PartialEq)]
pub struct Faults {
    /// Probability that a delivered sample is sent twice (same time stamp).
    pub duplicate_probability: f64,
    /// Probability that the previous sample is sent again after this one (older time stamp).
    pub reorder_probability: f64,
    /// From `freeze_at_s` for `freeze_for_s`: the sensor repeats its last values with new
    /// time stamps (a stuck driver republishing the last fix).
    pub freeze_at_s: f64,
    pub freeze_for_s: f64,
    /// From `nan_at_s` for `nan_for_s`: the position fields are NaN.
    pub nan_at_s: f64,
    pub nan_for_s: f64,
    /// From `jump_at_s` for `jump_for_s`: the measured position is offset by `jump_m` (NED).
    pub jump_at_s: f64,
    pub jump_for_s: f64,
    pub jump_m: Vector3<f64>,
    /// Thruster (1-based, config order; 0 = none) that produces no thrust from `dead_at_s`.
    pub dead_thruster: usize,
    pub dead_at_s: f64,
}

impl Faults {
    /// Whether any fault is configured.
    pub fn any(&self) -> bool {
        self.duplicate_probability > 0.0
            || self.reorder_probability > 0.0
            || self.freeze_at_s >= 0.0
            || self.nan_at_s >= 0.0
            || self.jump_at_s >= 0.0
            || self.dead_thruster > 0
    }
}

/// Irrotational ocean current in NED.
#[derive(Debug, Clone)]
pub struct Current {
    pub speed_mps: f64,
    /// Direction it flows toward, degrees clockwise from north.
    pub direction_deg: f64,
    /// Amplitude of a slow sinusoidal speed variation (0 = constant).
    pub variation_mps: f64,
    pub variation_period_s: f64,
}

/// Truth-model scale factors: the simulated vehicle differs from the nominal one.
#[derive(Debug, Clone)]
pub struct Truth {
    pub mass_scale: f64,
    pub added_mass_scale: f64,
    pub damping_scale: f64,
    pub buoyancy_offset_n: f64,
}

/// The built-in default (the paper's AUV), compiled into every binary.
pub const DEFAULT_TOML: &str = include_str!("../../config/default.toml");
/// Name used in messages about the built-in default.
pub const DEFAULT_SOURCE: &str = "<built-in default: config/default.toml>";

impl Config {
    /// Parse and validate TOML text; `file` names it in errors.
    pub fn from_toml_str(text: &str, file: &str) -> Result<Config, ConfigError> {
        let ctx = Ctx {
            file: file.to_string(),
        };
        let de = toml::Deserializer::parse(text).map_err(|e| toml_error(&ctx, text, e))?;
        let raw: FileToml = serde_path_to_error::deserialize(de).map_err(|e| {
            let key = e.path().to_string();
            let inner = e.into_inner();
            let mut reason = inner.message().to_string();
            if let Some(span) = inner.span() {
                let (line, col) = line_col(text, span.start);
                reason = format!("{reason} (line {line}, column {col})");
            }
            ctx.err(if key == "." { String::new() } else { key }, reason)
        })?;
        validate(&ctx, raw)
    }

    /// Read, parse and validate a file.
    pub fn from_file(path: &std::path::Path) -> Result<Config, ConfigError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
            file: file.clone(),
            key: String::new(),
            reason: format!("cannot read: {e}"),
        })?;
        Config::from_toml_str(&text, &file)
    }

    /// The built-in default configuration.
    pub fn builtin_default() -> Result<Config, ConfigError> {
        Config::from_toml_str(DEFAULT_TOML, DEFAULT_SOURCE)
    }

    /// `Some(path)` loads that file, `None` the built-in default.
    pub fn load(path: Option<&std::path::Path>) -> Result<Config, ConfigError> {
        match path {
            Some(p) => Config::from_file(p),
            None => Config::builtin_default(),
        }
    }
}

fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let col = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, col)
}

fn toml_error(ctx: &Ctx, text: &str, e: toml::de::Error) -> ConfigError {
    let mut reason = format!("TOML syntax error: {}", e.message());
    if let Some(span) = e.span() {
        let (line, col) = line_col(text, span.start);
        reason = format!("{reason} (line {line}, column {col})");
    }
    ctx.err("", reason)
}

fn validate(ctx: &Ctx, raw: FileToml) -> Result<Config, ConfigError> {
    let vehicle = validate_vehicle(ctx, raw.vehicle)?;
    let controller = validate_controller(ctx, raw.controller, &vehicle)?;
    let n = controller.dofs.len();
    let estimator = validate_estimator(ctx, raw.estimator, n)?;
    let gcs_timeout_s = raw.failsafe.gcs_timeout_s;
    if gcs_timeout_s != 0.0 {
        ctx.range("failsafe.gcs_timeout_s", gcs_timeout_s, 0.5, 600.0)?;
    }
    if !(2..=1000).contains(&raw.failsafe.frozen_samples) {
        return Err(ctx.err(
            "failsafe.frozen_samples",
            format!("must be in [2, 1000], got {}", raw.failsafe.frozen_samples),
        ));
    }
    if !(1..=10000).contains(&raw.failsafe.gate_warn_samples) {
        return Err(ctx.err(
            "failsafe.gate_warn_samples",
            format!(
                "must be in [1, 10000], got {}",
                raw.failsafe.gate_warn_samples
            ),
        ));
    }
    let failsafe = Failsafe {
        gcs_timeout_s,
        gcs_action: match raw.failsafe.gcs_action {
            schema::GcsActionToml::Warn => GcsAction::Warn,
            schema::GcsActionToml::Poshold => GcsAction::PosHold,
            schema::GcsActionToml::Surface => GcsAction::Surface,
        },
        frozen_samples: raw.failsafe.frozen_samples,
        gate_warn_samples: raw.failsafe.gate_warn_samples,
        odometry_timeout_s: ctx.range(
            "failsafe.odometry_timeout_s",
            raw.failsafe.odometry_timeout_s,
            0.01,
            60.0,
        )?,
        manual_timeout_s: ctx.range(
            "failsafe.manual_timeout_s",
            raw.failsafe.manual_timeout_s,
            0.05,
            60.0,
        )?,
    };
    let sitl = validate_sitl(ctx, raw.sitl, vehicle.thrusters.len())?;
    let signing = validate_signing(ctx, raw.signing)?;
    let schedule = validate_schedule(ctx, &raw.schedule)?;
    let origin = match raw.origin {
        Some(o) => Some(Origin {
            lat_deg: ctx.range("origin.lat_deg", o.lat_deg, -85.0, 85.0)?,
            lon_deg: ctx.range("origin.lon_deg", o.lon_deg, -180.0, 180.0)?,
            alt_m: ctx.range("origin.alt_m", o.alt_m, -12_000.0, 10_000.0)?,
        }),
        None => None,
    };
    let ardusub = match raw.ardusub {
        Some(a) => Some(validate_ardusub(ctx, a, vehicle.thrusters.len())?),
        None => None,
    };
    Ok(Config {
        source: ctx.file.clone(),
        ardusub,
        vehicle,
        controller,
        estimator,
        failsafe,
        sitl,
        signing,
        schedule,
        origin,
    })
}

fn validate_schedule(ctx: &Ctx, s: &schema::ScheduleToml) -> Result<Schedule, ConfigError> {
    let max_speed_mps = ctx.range("schedule.max_speed_mps", s.max_speed_mps, 0.01, 10.0)?;
    let still_water_below_mps = ctx.range(
        "schedule.still_water_below_mps",
        s.still_water_below_mps,
        0.0,
        max_speed_mps,
    )?;
    Ok(Schedule {
        enabled: s.enabled,
        flow_threshold_mps: ctx.range(
            "schedule.flow_threshold_mps",
            s.flow_threshold_mps,
            0.001,
            10.0,
        )?,
        heading_threshold_rad: ctx
            .range(
                "schedule.heading_threshold_deg",
                s.heading_threshold_deg,
                0.1,
                180.0,
            )?
            .to_radians(),
        filter_time_constant_s: ctx.range(
            "schedule.filter_time_constant_s",
            s.filter_time_constant_s,
            0.1,
            3600.0,
        )?,
        max_speed_mps,
        min_interval_s: ctx.range("schedule.min_interval_s", s.min_interval_s, 0.0, 3600.0)?,
        still_water_below_mps,
    })
}

fn validate_ardusub(
    ctx: &Ctx,
    a: schema::ArduSubToml,
    thrusters: usize,
) -> Result<ArduSub, ConfigError> {
    if a.motors.len() != thrusters {
        return Err(ctx.err(
            "ardusub.motors",
            format!(
                "{} rows for {thrusters} [[vehicle.thrusters]]: one [forward, lateral, throttle, yaw] row per thruster, in the same order",
                a.motors.len()
            ),
        ));
    }
    for (i, row) in a.motors.iter().enumerate() {
        ctx.each(&format!("ardusub.motors[{i}]"), row, -1.0, 1.0)?;
    }
    if a.gcs_sysid == 0 {
        return Err(ctx.err(
            "ardusub.gcs_sysid",
            "0 is the broadcast id; ArduSub's default is 255",
        ));
    }
    Ok(ArduSub {
        gcs_sysid: a.gcs_sysid,
        js_gain: ctx.range("ardusub.js_gain", a.js_gain, 0.1, 1.0)?,
        throttle_gain: ctx.range("ardusub.throttle_gain", a.throttle_gain, 0.1, 4.0)?,
        thrust_exponent: ctx.range("ardusub.thrust_exponent", a.thrust_exponent, 1.0, 3.0)?,
        motor_deadband: ctx.range("ardusub.motor_deadband", a.motor_deadband, 0.0, 0.3)?,
        frame_config: a.frame_config,
        motors: a.motors,
        connect_timeout_s: ctx.range(
            "ardusub.connect_timeout_s",
            a.connect_timeout_s,
            0.5,
            600.0,
        )?,
    })
}

fn validate_signing(ctx: &Ctx, s: schema::SigningToml) -> Result<Signing, ConfigError> {
    let key = "signing.allow_unsigned";
    if s.allow_unsigned.len() > MAX_ALLOW_UNSIGNED {
        return Err(ctx.err(
            key,
            format!(
                "{} entries; at most {MAX_ALLOW_UNSIGNED} (the allow-list is meant to be short)",
                s.allow_unsigned.len()
            ),
        ));
    }
    for name in &s.allow_unsigned {
        let ok = !name.is_empty()
            && name.len() <= 50
            && name
                .bytes()
                .all(|b| b.is_ascii_uppercase() || b.is_ascii_digit() || b == b'_');
        if !ok {
            return Err(ctx.err(
                key,
                format!(
                    "{name:?} is not a MAVLink message name (upper case, e.g. \"RADIO_STATUS\")"
                ),
            ));
        }
    }
    Ok(Signing {
        vehicle_link: s.vehicle_link,
        allow_unsigned: s.allow_unsigned,
    })
}

fn v3(a: [f64; 3]) -> Vector3<f64> {
    Vector3::from(a)
}

fn validate_vehicle(ctx: &Ctx, v: schema::VehicleToml) -> Result<Vehicle, ConfigError> {
    ctx.range("vehicle.mass_kg", v.mass_kg, 1e-3, 1e7)?;
    ctx.each_positive("vehicle.inertia_kgm2", &v.inertia_kgm2)?;
    ctx.each("vehicle.r_g_m", &v.r_g_m, -100.0, 100.0)?;
    ctx.each("vehicle.r_b_m", &v.r_b_m, -100.0, 100.0)?;
    ctx.each("vehicle.added_mass", &v.added_mass, 0.0, 1e8)?;
    ctx.each("vehicle.damping_linear", &v.damping_linear, 0.0, 1e8)?;
    ctx.each("vehicle.damping_quadratic", &v.damping_quadratic, 0.0, 1e8)?;
    ctx.positive("vehicle.weight_n", v.weight_n)?;
    ctx.non_negative("vehicle.buoyancy_n", v.buoyancy_n)?;
    if v.thrusters.is_empty() {
        return Err(ctx.err(
            "vehicle.thrusters",
            "at least one [[vehicle.thrusters]] is needed",
        ));
    }
    if v.thrusters.len() > 8 {
        return Err(ctx.err(
            "vehicle.thrusters",
            format!(
                "{} thrusters given; SET_ACTUATOR_CONTROL_TARGET carries at most 8",
                v.thrusters.len()
            ),
        ));
    }
    let mut thrusters = Vec::with_capacity(v.thrusters.len());
    for (i, t) in v.thrusters.into_iter().enumerate() {
        let k = |f: &str| format!("vehicle.thrusters[{i}].{f}");
        ctx.each(&k("position_m"), &t.position_m, -100.0, 100.0)?;
        ctx.each(&k("axis"), &t.axis, -1e3, 1e3)?;
        let axis = Unit::try_new(v3(t.axis), 1e-9)
            .ok_or_else(|| ctx.err(k("axis"), "must be a non-zero direction vector"))?;
        ctx.range(&k("max_forward_n"), t.max_forward_n, 1e-6, 1e7)?;
        ctx.range(&k("max_reverse_n"), t.max_reverse_n, 1e-6, 1e7)?;
        ctx.range(&k("time_constant_s"), t.time_constant_s, 0.0, 10.0)?;
        ctx.range(&k("deadband"), t.deadband, 0.0, 0.5)?;
        thrusters.push(Thruster {
            name: t.name.unwrap_or_else(|| format!("T{}", i + 1)),
            position_m: v3(t.position_m),
            axis,
            max_forward_n: t.max_forward_n,
            max_reverse_n: t.max_reverse_n,
            time_constant_s: t.time_constant_s,
            deadband: t.deadband,
            healthy: t.healthy,
        });
    }
    let vehicle = Vehicle {
        name: v.name,
        mass_kg: v.mass_kg,
        inertia_kgm2: v3(v.inertia_kgm2),
        r_g_m: v3(v.r_g_m),
        r_b_m: v3(v.r_b_m),
        added_mass: Vector6::from(v.added_mass),
        damping_linear: Vector6::from(v.damping_linear),
        damping_quadratic: Vector6::from(v.damping_quadratic),
        weight_n: v.weight_n,
        buoyancy_n: v.buoyancy_n,
        thrusters,
    };
    // M_RB + M_A must be symmetric positive definite (Fossen 2021 property 3.1).
    if vehicle.mass_matrix().cholesky().is_none() {
        return Err(ctx.err(
            "vehicle",
            "M_RB + M_A is not positive definite: check mass_kg, inertia_kgm2, r_g_m and added_mass",
        ));
    }
    Ok(vehicle)
}

fn per_dof(ctx: &Ctx, key: &str, v: &[f64], n: usize) -> Result<(), ConfigError> {
    if v.len() != n {
        return Err(ctx.err(
            key,
            format!(
                "has {} entries but controller.dofs has {n}; give one per controlled DOF",
                v.len()
            ),
        ));
    }
    Ok(())
}

fn validate_controller(
    ctx: &Ctx,
    c: schema::ControllerToml,
    vehicle: &Vehicle,
) -> Result<Controller, ConfigError> {
    let mode = match c.mode {
        ModeToml::Ilqg => ControlMode::Ilqg,
        ModeToml::Lqg => ControlMode::Lqg,
        ModeToml::Pid => ControlMode::Pid,
    };
    ctx.range("controller.rate_hz", c.rate_hz, 1.0, 1000.0)?;
    if c.dofs.is_empty() {
        return Err(ctx.err("controller.dofs", "name at least one controlled DOF"));
    }
    for (i, d) in c.dofs.iter().enumerate() {
        if c.dofs[..i].contains(d) {
            return Err(ctx.err(
                format!("controller.dofs[{i}]"),
                format!("`{}` is listed twice", d.name()),
            ));
        }
        if matches!(d, Dof::Roll | Dof::Pitch) {
            return Err(ctx.err(
                format!("controller.dofs[{i}]"),
                "roll and pitch are left to the vehicle's restoring moments; control x, y, z and yaw",
            ));
        }
    }
    let n = c.dofs.len();
    for (key, v) in [
        ("controller.q_position", &c.q_position),
        ("controller.q_velocity", &c.q_velocity),
        ("controller.q_integral", &c.q_integral),
        ("controller.pid.kp", &c.pid.kp),
        ("controller.pid.ki", &c.pid.ki),
        ("controller.pid.kd", &c.pid.kd),
    ] {
        per_dof(ctx, key, v, n)?;
        ctx.each(key, v, 0.0, 1e12)?;
    }
    for (key, v) in [("controller.r", &c.r), ("controller.tau_max", &c.tau_max)] {
        per_dof(ctx, key, v, n)?;
        ctx.each_positive(key, v)?;
    }
    // The thrusters must be able to produce every controlled DOF: the rows of T for those
    // DOFs need full row rank.
    let t = vehicle.thrust_configuration();
    let rows = DMatrix::from_fn(n, t.ncols(), |i, j| t[(c.dofs[i].index(), j)]);
    let sv = rows.clone().svd(false, false).singular_values;
    let smax = sv.max();
    for (i, d) in c.dofs.iter().enumerate() {
        let row_norm = rows.row(i).norm();
        if row_norm <= 1e-9 * smax.max(1.0) {
            return Err(ctx.err(
                "vehicle.thrusters",
                format!(
                    "no thruster produces a force in controlled DOF `{}`",
                    d.name()
                ),
            ));
        }
    }
    let rank = sv.iter().filter(|s| **s > 1e-9 * smax).count();
    if rank < n {
        return Err(ctx.err(
            "vehicle.thrusters",
            format!(
                "the thruster layout cannot produce the controlled DOFs independently (rank {rank} < {n})"
            ),
        ));
    }
    let r = c.reference;
    ctx.range(
        "controller.reference.omega_rad_s",
        r.omega_rad_s,
        1e-3,
        100.0,
    )?;
    ctx.range("controller.reference.zeta", r.zeta, 0.1, 10.0)?;
    ctx.positive("controller.reference.max_speed_mps", r.max_speed_mps)?;
    ctx.positive("controller.reference.max_accel_mps2", r.max_accel_mps2)?;
    ctx.positive(
        "controller.reference.max_yaw_rate_radps",
        r.max_yaw_rate_radps,
    )?;
    ctx.positive(
        "controller.reference.max_yaw_accel_radps2",
        r.max_yaw_accel_radps2,
    )?;
    Ok(Controller {
        mode,
        rate_hz: c.rate_hz,
        dofs: c.dofs,
        q_position: c.q_position,
        q_velocity: c.q_velocity,
        q_integral: c.q_integral,
        r: c.r,
        tau_max: c.tau_max,
        pid: Pid {
            kp: c.pid.kp,
            ki: c.pid.ki,
            kd: c.pid.kd,
        },
        reference: ReferenceModel {
            enabled: r.enabled,
            omega_rad_s: r.omega_rad_s,
            zeta: r.zeta,
            max_speed_mps: r.max_speed_mps,
            max_accel_mps2: r.max_accel_mps2,
            max_yaw_rate_radps: r.max_yaw_rate_radps,
            max_yaw_accel_radps2: r.max_yaw_accel_radps2,
        },
    })
}

fn validate_estimator(
    ctx: &Ctx,
    e: schema::EstimatorToml,
    n: usize,
) -> Result<Estimator, ConfigError> {
    per_dof(ctx, "estimator.process_noise_std", &e.process_noise_std, n)?;
    ctx.each_positive("estimator.process_noise_std", &e.process_noise_std)?;
    per_dof(
        ctx,
        "estimator.measurement_noise_std",
        &e.measurement_noise_std,
        n,
    )?;
    ctx.each_positive("estimator.measurement_noise_std", &e.measurement_noise_std)?;
    ctx.range(
        "estimator.innovation_gate_sigma",
        e.innovation_gate_sigma,
        1.0,
        1e6,
    )?;
    Ok(Estimator {
        process_noise_std: e.process_noise_std,
        measurement_noise_std: e.measurement_noise_std,
        innovation_gate_sigma: e.innovation_gate_sigma,
    })
}

fn validate_sitl(
    ctx: &Ctx,
    s: schema::SitlToml,
    raw_thruster_count: usize,
) -> Result<Sitl, ConfigError> {
    ctx.range("sitl.physics_step_s", s.physics_step_s, 1e-5, 0.05)?;
    ctx.range("sitl.odometry_rate_hz", s.odometry_rate_hz, 1.0, 1000.0)?;
    let period = 1.0 / s.odometry_rate_hz;
    let steps = period / s.physics_step_s;
    if (steps - steps.round()).abs() > 1e-6 {
        return Err(ctx.err(
            "sitl.physics_step_s",
            format!(
                "the sensor period {period} s must be a whole number of physics steps ({} s)",
                s.physics_step_s
            ),
        ));
    }
    ctx.range("sitl.lockstep_timeout_s", s.lockstep_timeout_s, 1e-3, 60.0)?;
    ctx.each("sitl.disturbance_std", &s.disturbance_std, 0.0, 1e7)?;
    ctx.range("sitl.position_noise_m", s.position_noise_m, 0.0, 100.0)?;
    ctx.range("sitl.heading_noise_rad", s.heading_noise_rad, 0.0, 3.0)?;
    ctx.range("sitl.attitude_noise_rad", s.attitude_noise_rad, 0.0, 3.0)?;
    ctx.range("sitl.velocity_noise_mps", s.velocity_noise_mps, 0.0, 100.0)?;
    ctx.range("sitl.rate_noise_radps", s.rate_noise_radps, 0.0, 100.0)?;
    ctx.range("sitl.latency_s", s.latency_s, 0.0, 10.0)?;
    ctx.range("sitl.dropout_probability", s.dropout_probability, 0.0, 0.99)?;
    ctx.each(
        "sitl.initial_position_ned_m",
        &s.initial_position_ned_m,
        -1e6,
        1e6,
    )?;
    ctx.range("sitl.initial_yaw_rad", s.initial_yaw_rad, -10.0, 10.0)?;
    let c = s.current;
    ctx.range("sitl.current.speed_mps", c.speed_mps, 0.0, 10.0)?;
    ctx.range("sitl.current.direction_deg", c.direction_deg, -360.0, 360.0)?;
    ctx.range("sitl.current.variation_mps", c.variation_mps, 0.0, 10.0)?;
    if c.variation_mps > 0.0 {
        ctx.positive("sitl.current.variation_period_s", c.variation_period_s)?;
    } else {
        ctx.non_negative("sitl.current.variation_period_s", c.variation_period_s)?;
    }
    let faults = validate_faults(ctx, &s.faults, raw_thruster_count)?;
    let t = s.truth;
    ctx.range("sitl.truth.mass_scale", t.mass_scale, 0.05, 20.0)?;
    ctx.range("sitl.truth.added_mass_scale", t.added_mass_scale, 0.0, 20.0)?;
    ctx.range("sitl.truth.damping_scale", t.damping_scale, 0.0, 100.0)?;
    ctx.range(
        "sitl.truth.buoyancy_offset_n",
        t.buoyancy_offset_n,
        -1e7,
        1e7,
    )?;
    Ok(Sitl {
        scenario: s.scenario,
        seed: s.seed,
        physics_step_s: s.physics_step_s,
        odometry_rate_hz: s.odometry_rate_hz,
        lockstep_timeout_s: s.lockstep_timeout_s,
        disturbance_std: Vector6::from(s.disturbance_std),
        position_noise_m: s.position_noise_m,
        heading_noise_rad: s.heading_noise_rad,
        attitude_noise_rad: s.attitude_noise_rad,
        velocity_noise_mps: s.velocity_noise_mps,
        rate_noise_radps: s.rate_noise_radps,
        latency_s: s.latency_s,
        dropout_probability: s.dropout_probability,
        initial_position_ned_m: v3(s.initial_position_ned_m),
        initial_yaw_rad: s.initial_yaw_rad,
        current: Current {
            speed_mps: c.speed_mps,
            direction_deg: c.direction_deg,
            variation_mps: c.variation_mps,
            variation_period_s: c.variation_period_s,
        },
        faults,
        truth: Truth {
            mass_scale: t.mass_scale,
            added_mass_scale: t.added_mass_scale,
            damping_scale: t.damping_scale,
            buoyancy_offset_n: t.buoyancy_offset_n,
        },
    })
}

fn validate_faults(
    ctx: &Ctx,
    f: &schema::FaultsToml,
    thrusters: usize,
) -> Result<Faults, ConfigError> {
    ctx.range(
        "sitl.faults.duplicate_probability",
        f.duplicate_probability,
        0.0,
        0.99,
    )?;
    ctx.range(
        "sitl.faults.reorder_probability",
        f.reorder_probability,
        0.0,
        0.99,
    )?;
    for (key, at, dur) in [
        ("freeze", f.freeze_at_s, f.freeze_for_s),
        ("nan", f.nan_at_s, f.nan_for_s),
        ("jump", f.jump_at_s, f.jump_for_s),
    ] {
        ctx.range(&format!("sitl.faults.{key}_at_s"), at, -1.0, 1e6)?;
        ctx.range(&format!("sitl.faults.{key}_for_s"), dur, 0.0, 1e6)?;
    }
    ctx.each("sitl.faults.jump_m", &f.jump_m, -1e4, 1e4)?;
    if f.dead_thruster as usize > thrusters {
        return Err(ctx.err(
            "sitl.faults.dead_thruster",
            format!(
                "must be 0 (none) or a thruster number in [1, {thrusters}], got {}",
                f.dead_thruster
            ),
        ));
    }
    ctx.range("sitl.faults.dead_at_s", f.dead_at_s, 0.0, 1e6)?;
    Ok(Faults {
        duplicate_probability: f.duplicate_probability,
        reorder_probability: f.reorder_probability,
        freeze_at_s: f.freeze_at_s,
        freeze_for_s: f.freeze_for_s,
        nan_at_s: f.nan_at_s,
        nan_for_s: f.nan_for_s,
        jump_at_s: f.jump_at_s,
        jump_for_s: f.jump_for_s,
        jump_m: v3(f.jump_m),
        dead_thruster: f.dead_thruster as usize,
        dead_at_s: f.dead_at_s,
    })
}
