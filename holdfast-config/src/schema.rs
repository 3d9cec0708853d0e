//! The TOML file as written (serde shapes). `deny_unknown_fields` everywhere: a misspelt key
//! is an error, never silently ignored. Units, ranges and defaults are documented in
//! `config/default.toml`; validation into domain types is in `crate::domain`.

use serde::Deserialize;

use crate::Dof;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FileToml {
    pub vehicle: VehicleToml,
    pub controller: ControllerToml,
    pub estimator: EstimatorToml,
    #[serde(default)]
    pub failsafe: FailsafeToml,
    #[serde(default)]
    pub sitl: SitlToml,
    #[serde(default)]
    pub signing: SigningToml,
    #[serde(default)]
    pub schedule: ScheduleToml,
    pub origin: Option<OriginToml>,
    pub ardusub: Option<ArduSubToml>,
}

/// `[ardusub]`: what crosses the link to an ArduSub vehicle (`holdfast run --backend ardusub`).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArduSubToml {
    #[serde(default = "default_gcs_sysid")]
    pub gcs_sysid: u8,
    #[serde(default = "default_half")]
    pub js_gain: f64,
    #[serde(default = "default_one")]
    pub throttle_gain: f64,
    #[serde(default = "default_two")]
    pub thrust_exponent: f64,
    #[serde(default)]
    pub motor_deadband: f64,
    pub frame_config: Option<u8>,
    pub motors: Vec<[f64; 4]>,
    #[serde(default = "default_connect_timeout")]
    pub connect_timeout_s: f64,
}

fn default_gcs_sysid() -> u8 {
    255
}
fn default_half() -> f64 {
    0.5
}
fn default_one() -> f64 {
    1.0
}
fn default_two() -> f64 {
    2.0
}
fn default_connect_timeout() -> f64 {
    30.0
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OriginToml {
    pub lat_deg: f64,
    pub lon_deg: f64,
    #[serde(default)]
    pub alt_m: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleToml {
    #[serde(default = "default_name")]
    pub name: String,
    pub mass_kg: f64,
    pub inertia_kgm2: [f64; 3],
    #[serde(default)]
    pub r_g_m: [f64; 3],
    #[serde(default)]
    pub r_b_m: [f64; 3],
    pub added_mass: [f64; 6],
    pub damping_linear: [f64; 6],
    #[serde(default)]
    pub damping_quadratic: [f64; 6],
    pub weight_n: f64,
    pub buoyancy_n: f64,
    pub thrusters: Vec<ThrusterToml>,
}

fn default_name() -> String {
    "vehicle".to_string()
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ThrusterToml {
    pub name: Option<String>,
    pub position_m: [f64; 3],
    pub axis: [f64; 3],
    pub max_forward_n: f64,
    pub max_reverse_n: f64,
    #[serde(default = "default_thruster_tau")]
    pub time_constant_s: f64,
    #[serde(default)]
    pub deadband: f64,
    #[serde(default = "default_true")]
    pub healthy: bool,
}

fn default_thruster_tau() -> f64 {
    0.1
}

#[derive(Debug, Deserialize, Clone, Copy, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum ModeToml {
    Ilqg,
    Lqg,
    Pid,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerToml {
    #[serde(default = "default_mode")]
    pub mode: ModeToml,
    #[serde(default = "default_rate")]
    pub rate_hz: f64,
    pub dofs: Vec<Dof>,
    pub q_position: Vec<f64>,
    pub q_velocity: Vec<f64>,
    pub q_integral: Vec<f64>,
    pub r: Vec<f64>,
    pub tau_max: Vec<f64>,
    pub pid: PidToml,
    #[serde(default)]
    pub reference: ReferenceToml,
}

fn default_mode() -> ModeToml {
    ModeToml::Ilqg
}
fn default_rate() -> f64 {
    50.0
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PidToml {
    pub kp: Vec<f64>,
    pub ki: Vec<f64>,
    pub kd: Vec<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReferenceToml {
    pub enabled: bool,
    pub omega_rad_s: f64,
    pub zeta: f64,
    pub max_speed_mps: f64,
    pub max_accel_mps2: f64,
    pub max_yaw_rate_radps: f64,
    pub max_yaw_accel_radps2: f64,
}

impl Default for ReferenceToml {
    fn default() -> Self {
        ReferenceToml {
            enabled: true,
            omega_rad_s: 0.3,
            zeta: 1.0,
            max_speed_mps: 0.25,
            max_accel_mps2: 0.05,
            max_yaw_rate_radps: 0.15,
            max_yaw_accel_radps2: 0.05,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EstimatorToml {
    pub process_noise_std: Vec<f64>,
    pub measurement_noise_std: Vec<f64>,
    #[serde(default = "default_gate")]
    pub innovation_gate_sigma: f64,
}

fn default_gate() -> f64 {
    6.0
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FailsafeToml {
    pub odometry_timeout_s: f64,
    pub manual_timeout_s: f64,
    pub gcs_timeout_s: f64,
    pub gcs_action: GcsActionToml,
    pub frozen_samples: u32,
    pub gate_warn_samples: u32,
}

impl Default for FailsafeToml {
    fn default() -> Self {
        FailsafeToml {
            odometry_timeout_s: 1.0,
            manual_timeout_s: 0.5,
            gcs_timeout_s: 5.0,
            gcs_action: GcsActionToml::Poshold,
            frozen_samples: 10,
            gate_warn_samples: 10,
        }
    }
}

#[derive(Debug, Deserialize, Clone, Copy, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum GcsActionToml {
    Warn,
    Poshold,
    Surface,
}

fn default_true() -> bool {
    true
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SigningToml {
    pub vehicle_link: bool,
    pub allow_unsigned: Vec<String>,
}

impl Default for SigningToml {
    fn default() -> Self {
        SigningToml {
            vehicle_link: false,
            allow_unsigned: vec!["RADIO_STATUS".to_string()],
        }
    }
}

/// `[schedule]`: the design scheduled on the estimated current.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScheduleToml {
    pub enabled: bool,
    pub flow_threshold_mps: f64,
    pub heading_threshold_deg: f64,
    pub filter_time_constant_s: f64,
    pub max_speed_mps: f64,
    pub min_interval_s: f64,
    pub still_water_below_mps: f64,
}

impl Default for ScheduleToml {
    fn default() -> Self {
        ScheduleToml {
            enabled: true,
            flow_threshold_mps: 0.1,
            heading_threshold_deg: 20.0,
            filter_time_constant_s: 20.0,
            max_speed_mps: 2.0,
            min_interval_s: 10.0,
            still_water_below_mps: 0.05,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SitlToml {
    pub scenario: String,
    pub seed: u64,
    pub physics_step_s: f64,
    pub odometry_rate_hz: f64,
    pub lockstep_timeout_s: f64,
    pub disturbance_std: [f64; 6],
    pub position_noise_m: f64,
    pub heading_noise_rad: f64,
    pub attitude_noise_rad: f64,
    pub velocity_noise_mps: f64,
    pub rate_noise_radps: f64,
    pub latency_s: f64,
    pub dropout_probability: f64,
    pub initial_position_ned_m: [f64; 3],
    pub initial_yaw_rad: f64,
    pub current: CurrentToml,
    pub truth: TruthToml,
    pub faults: FaultsToml,
}

/// `[sitl.faults]`: injected sensor and actuator faults (all off by default).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FaultsToml {
    pub duplicate_probability: f64,
    pub reorder_probability: f64,
    pub freeze_at_s: f64,
    pub freeze_for_s: f64,
    pub nan_at_s: f64,
    pub nan_for_s: f64,
    pub jump_at_s: f64,
    pub jump_for_s: f64,
    pub jump_m: [f64; 3],
    pub dead_thruster: u32,
    pub dead_at_s: f64,
}

impl Default for FaultsToml {
    fn default() -> Self {
        FaultsToml {
            duplicate_probability: 0.0,
            reorder_probability: 0.0,
            freeze_at_s: -1.0,
            freeze_for_s: 0.0,
            nan_at_s: -1.0,
            nan_for_s: 0.0,
            jump_at_s: -1.0,
            jump_for_s: 0.0,
            jump_m: [0.0; 3],
            dead_thruster: 0,
            dead_at_s: 0.0,
        }
    }
}

impl Default for SitlToml {
    fn default() -> Self {
        SitlToml {
            scenario: "station-keeping".to_string(),
            seed: 1,
            physics_step_s: 0.005,
            odometry_rate_hz: 50.0,
            lockstep_timeout_s: 1.0,
            disturbance_std: [0.0; 6],
            position_noise_m: 0.05,
            heading_noise_rad: 0.02,
            attitude_noise_rad: 0.005,
            velocity_noise_mps: 0.01,
            rate_noise_radps: 0.005,
            latency_s: 0.0,
            dropout_probability: 0.0,
            initial_position_ned_m: [0.0; 3],
            initial_yaw_rad: 0.0,
            current: CurrentToml::default(),
            truth: TruthToml::default(),
            faults: FaultsToml::default(),
        }
    }
}

#[derive(Debug, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct CurrentToml {
    pub speed_mps: f64,
    pub direction_deg: f64,
    pub variation_mps: f64,
    pub variation_period_s: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TruthToml {
    pub mass_scale: f64,
    pub added_mass_scale: f64,
    pub damping_scale: f64,
    pub buoyancy_offset_n: f64,
}

impl Default for TruthToml {
    fn default() -> Self {
        TruthToml {
            mass_scale: 1.0,
            added_mass_scale: 1.0,
            damping_scale: 1.0,
            buoyancy_offset_n: 0.0,
        }
    }
}
