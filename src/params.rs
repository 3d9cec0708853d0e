//! The one table of runtime parameters: name, unit, range, effect and config path of every
//! tunable, serving both the TOML defaults and MAVLink PARAM_* (every value REAL32 there).
//! Pure and synchronous: no I/O, no MAVLink types.
//!
//! - **Names**: ArduPilot style, upper case, at most 16 ASCII characters. Per-DOF entries end
//!   in `_X`, `_Y`, `_Z`, `_YAW` (only the controlled DOFs appear); per-thruster entries are
//!   `THR<i>_FWD_N` / `THR<i>_REV_N` with i = 1.. in `[[vehicle.thrusters]]` order.
//! - **Index order**: the table order below (groups in a fixed order, per-DOF entries in the
//!   order of `controller.dofs`, thrusters in file order). It is a pure function of the
//!   config's DOF list and thruster count, so `param_count` and `param_index` are identical
//!   across restarts for the same config.
//! - **Ranges**: the ones `holdfast-config` validates (`validate_*` in its `domain.rs`), so
//!   every config default is inside its range.
//! - **f32 -> f64**: a PARAM_SET value equal (as f32) to the current value, the config default
//!   or a range bound means exactly that f64; otherwise the shortest decimal of the f32 is
//!   taken (0.02f32 is stored as 0.02, not 0.0199999995), so "write back what you read" is a
//!   no-op and the state file reads like the TOML.
//! - **`SYSID_THISMAV`**: read-only 1 (the interface fixes system id 1). Writing the current
//!   value of a read-only parameter is accepted as a no-op (parameter-file loads write every
//!   entry); any other value is refused.

use std::collections::BTreeMap;
use std::fmt;

use crate::config::{Config, ControlMode, Dof};
use crate::link::{OUR_SYSTEM_ID, PARAM_NAME_MAX_BYTES, STATUSTEXT_MAX_BYTES};

/// What the daemon must do after a parameter changes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Effect {
    /// A weight or noise level: re-run `design::for_config` (off the control path) and swap the
    /// gains and filter in.
    Redesign,
    /// Takes effect at once from the applied config (mode, PID gains, reference model,
    /// tau_max, innovation gate, failsafe timeout).
    Live,
    /// Thrust limits: rebuild the allocator (`Allocator::new(&cfg.vehicle, &dofs)`, cheap and
    /// pure) and swap it in; no restart is needed.
    Reallocate,
    /// Never changes at run time.
    ReadOnly,
}

impl Effect {
    pub fn name(self) -> &'static str {
        match self {
            Effect::Redesign => "redesign",
            Effect::Live => "live",
            Effect::Reallocate => "reallocate",
            Effect::ReadOnly => "read-only",
        }
    }
}

/// Allowed values: [min, max], or (min, max] when `min_exclusive`; `integer` for whole
/// numbers only.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Range {
    pub min: f64,
    pub max: f64,
    pub min_exclusive: bool,
    pub integer: bool,
}

impl Range {
    const fn closed(min: f64, max: f64) -> Range {
        Range {
            min,
            max,
            min_exclusive: false,
            integer: false,
        }
    }
    const fn positive() -> Range {
        Range {
            min: 0.0,
            max: f64::INFINITY,
            min_exclusive: true,
            integer: false,
        }
    }
    const fn integer(min: f64, max: f64) -> Range {
        Range {
            min,
            max,
            min_exclusive: false,
            integer: true,
        }
    }

    /// True when `v` is finite and allowed.
    pub fn contains(&self, v: f64) -> bool {
        v.is_finite()
            && (if self.min_exclusive {
                v > self.min
            } else {
                v >= self.min
            })
            && v <= self.max
            && (!self.integer || v.fract() == 0.0)
    }
}

impl fmt::Display for Range {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let open = if self.min_exclusive { '(' } else { '[' };
        let close = if self.max.is_infinite() { ')' } else { ']' };
        write!(f, "{open}{}, {}{close}", num(self.min), num(self.max))
    }
}

/// Compact number for messages: 1e12, 1e-6, 0.01, 60, inf.
fn num(v: f64) -> String {
    if v.is_infinite() {
        "inf".to_string()
    } else if v != 0.0 && (v.abs() >= 1e5 || v.abs() < 1e-3) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

/// Where a parameter lives in the [`Config`] (index into the per-DOF or thruster vectors).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Target {
    QPos(usize),
    QVel(usize),
    QInt(usize),
    R(usize),
    TauMax(usize),
    Kp(usize),
    Ki(usize),
    Kd(usize),
    EstW(usize),
    EstV(usize),
    EstGate,
    RefEnable,
    RefOmega,
    RefZeta,
    RefVmax,
    RefAmax,
    RefYawRate,
    RefYawAcc,
    FsOdomTmo,
    FsManTmo,
    FsGcsTmo,
    FsGcsAct,
    FsFrzCnt,
    FsGateCnt,
    ThrFwd(usize),
    ThrHealthy(usize),
    ThrRev(usize),
    CtrlMode,
    SysId,
}

impl Target {
    /// The value in `c`; None if `c` has no such DOF or thruster.
    fn read(self, c: &Config) -> Option<f64> {
        let k = &c.controller;
        let r = &k.reference;
        let e = &c.estimator;
        let th = &c.vehicle.thrusters;
        Some(match self {
            Target::QPos(i) => *k.q_position.get(i)?,
            Target::QVel(i) => *k.q_velocity.get(i)?,
            Target::QInt(i) => *k.q_integral.get(i)?,
            Target::R(i) => *k.r.get(i)?,
            Target::TauMax(i) => *k.tau_max.get(i)?,
            Target::Kp(i) => *k.pid.kp.get(i)?,
            Target::Ki(i) => *k.pid.ki.get(i)?,
            Target::Kd(i) => *k.pid.kd.get(i)?,
            Target::EstW(i) => *e.process_noise_std.get(i)?,
            Target::EstV(i) => *e.measurement_noise_std.get(i)?,
            Target::EstGate => e.innovation_gate_sigma,
            Target::RefEnable => f64::from(u8::from(r.enabled)),
            Target::RefOmega => r.omega_rad_s,
            Target::RefZeta => r.zeta,
            Target::RefVmax => r.max_speed_mps,
            Target::RefAmax => r.max_accel_mps2,
            Target::RefYawRate => r.max_yaw_rate_radps,
            Target::RefYawAcc => r.max_yaw_accel_radps2,
            Target::FsOdomTmo => c.failsafe.odometry_timeout_s,
            Target::FsManTmo => c.failsafe.manual_timeout_s,
            Target::FsGcsTmo => c.failsafe.gcs_timeout_s,
            Target::FsGcsAct => f64::from(c.failsafe.gcs_action.param_value()),
            Target::FsFrzCnt => f64::from(c.failsafe.frozen_samples),
            Target::FsGateCnt => f64::from(c.failsafe.gate_warn_samples),
            Target::ThrHealthy(i) => f64::from(u8::from(th.get(i)?.healthy)),
            Target::ThrFwd(i) => th.get(i)?.max_forward_n,
            Target::ThrRev(i) => th.get(i)?.max_reverse_n,
            Target::CtrlMode => f64::from(k.mode.param_value()),
            Target::SysId => f64::from(OUR_SYSTEM_ID),
        })
    }

    /// Writes an already validated value; false if `c` has no such DOF or thruster.
    fn write(self, c: &mut Config, v: f64) -> bool {
        fn put(slot: Option<&mut f64>, v: f64) -> bool {
            slot.map(|s| *s = v).is_some()
        }
        let k = &mut c.controller;
        let e = &mut c.estimator;
        let th = &mut c.vehicle.thrusters;
        match self {
            Target::QPos(i) => put(k.q_position.get_mut(i), v),
            Target::QVel(i) => put(k.q_velocity.get_mut(i), v),
            Target::QInt(i) => put(k.q_integral.get_mut(i), v),
            Target::R(i) => put(k.r.get_mut(i), v),
            Target::TauMax(i) => put(k.tau_max.get_mut(i), v),
            Target::Kp(i) => put(k.pid.kp.get_mut(i), v),
            Target::Ki(i) => put(k.pid.ki.get_mut(i), v),
            Target::Kd(i) => put(k.pid.kd.get_mut(i), v),
            Target::EstW(i) => put(e.process_noise_std.get_mut(i), v),
            Target::EstV(i) => put(e.measurement_noise_std.get_mut(i), v),
            Target::EstGate => put(Some(&mut e.innovation_gate_sigma), v),
            Target::RefEnable => {
                k.reference.enabled = v != 0.0;
                true
            }
            Target::RefOmega => put(Some(&mut k.reference.omega_rad_s), v),
            Target::RefZeta => put(Some(&mut k.reference.zeta), v),
            Target::RefVmax => put(Some(&mut k.reference.max_speed_mps), v),
            Target::RefAmax => put(Some(&mut k.reference.max_accel_mps2), v),
            Target::RefYawRate => put(Some(&mut k.reference.max_yaw_rate_radps), v),
            Target::RefYawAcc => put(Some(&mut k.reference.max_yaw_accel_radps2), v),
            Target::FsOdomTmo => put(Some(&mut c.failsafe.odometry_timeout_s), v),
            Target::FsManTmo => put(Some(&mut c.failsafe.manual_timeout_s), v),
            Target::FsGcsTmo => put(Some(&mut c.failsafe.gcs_timeout_s), v),
            Target::FsGcsAct => match crate::config::GcsAction::from_param(v) {
                Some(a) => {
                    c.failsafe.gcs_action = a;
                    true
                }
                None => false,
            },
            Target::FsFrzCnt => {
                c.failsafe.frozen_samples = v as u32;
                true
            }
            Target::FsGateCnt => {
                c.failsafe.gate_warn_samples = v as u32;
                true
            }
            Target::ThrHealthy(i) => th.get_mut(i).map(|t| t.healthy = v != 0.0).is_some(),
            Target::ThrFwd(i) => put(th.get_mut(i).map(|t| &mut t.max_forward_n), v),
            Target::ThrRev(i) => put(th.get_mut(i).map(|t| &mut t.max_reverse_n), v),
            Target::CtrlMode => match ControlMode::from_param(v) {
                Some(m) => {
                    k.mode = m;
                    true
                }
                None => false,
            },
            Target::SysId => true,
        }
    }
}

/// One table row: everything about a parameter except its current value.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamSpec {
    /// At most 16 ASCII characters.
    pub name: String,
    /// SI unit ("" when dimensionless).
    pub unit: &'static str,
    pub range: Range,
    pub description: String,
    /// Dotted TOML key it maps to, e.g. `controller.r[0]`; None for `SYSID_THISMAV`.
    pub config_path: Option<String>,
    pub effect: Effect,
    /// The value the config gave (what `overrides` compares against).
    pub default: f64,
    target: Target,
}

/// One parameter as PARAM_VALUE reports it.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamEntry {
    pub name: String,
    pub value: f32,
    /// Position in the table, 0-based (param_index).
    pub index: u16,
    /// Number of parameters (param_count).
    pub count: u16,
}

/// An accepted set.
#[derive(Debug, Clone, PartialEq)]
pub struct SetOutcome {
    pub index: u16,
    pub name: String,
    /// Value before, as reported.
    pub old: f32,
    /// Value now, as reported.
    pub new: f32,
    /// Exact stored value now.
    pub new_f64: f64,
    pub effect: Effect,
}

impl SetOutcome {
    /// False for a write of the value already held (nothing to redesign or rebuild).
    pub fn changed(&self) -> bool {
        self.old.to_bits() != self.new.to_bits()
    }
}

/// A refused set; Display is at most 50 ASCII characters (a STATUSTEXT) except for
/// [`ParamError::Rejected`], whose text [`ParamError::status_text`] cuts to 50.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamError {
    #[error("unknown parameter {}", short(name))]
    Unknown { name: String },
    #[error("{name}: NaN/Inf refused")]
    NotFinite { name: String },
    #[error("{name} must be in {range}")]
    OutOfRange { name: String, range: Range },
    #[error("{name} must be a whole number")]
    NotInteger { name: String },
    #[error("{name} <= 0 would make {matrix} singular")]
    Singular { name: String, matrix: &'static str },
    #[error("{name} is read-only")]
    ReadOnly { name: String },
    /// The caller's check (e.g. `design::for_config` on the applied config) failed.
    #[error("{name}: {reason}")]
    Rejected { name: String, reason: String },
}

/// First 16 characters of an unknown (possibly long or non-ASCII) name.
fn short(name: &str) -> String {
    name.chars().take(PARAM_NAME_MAX_BYTES).collect()
}

impl ParamError {
    /// The parameter it is about.
    pub fn name(&self) -> &str {
        match self {
            ParamError::Unknown { name }
            | ParamError::NotFinite { name }
            | ParamError::OutOfRange { name, .. }
            | ParamError::NotInteger { name }
            | ParamError::Singular { name, .. }
            | ParamError::ReadOnly { name }
            | ParamError::Rejected { name, .. } => name,
        }
    }

    /// The reason as a STATUSTEXT: at most 50 bytes, cut at a character boundary.
    pub fn status_text(&self) -> String {
        let mut s = self.to_string();
        if s.len() > STATUSTEXT_MAX_BYTES {
            let mut cut = STATUSTEXT_MAX_BYTES;
            while !s.is_char_boundary(cut) {
                cut -= 1;
            }
            s.truncate(cut);
        }
        s
    }
}

/// A checked change not yet in the table: `config()` is the current config with it applied
/// (hand it to `design::for_config`), [`ParamTable::commit`] stores it.
#[derive(Debug, Clone)]
pub struct Proposal {
    index: usize,
    value: f64,
    config: Config,
}

impl Proposal {
    /// The config as it would be after the change.
    pub fn config(&self) -> &Config {
        &self.config
    }
    /// The exact value to be stored.
    pub fn value(&self) -> f64 {
        self.value
    }
}

/// The runtime parameters of one config. The current values live in [`ParamTable::config`].
#[derive(Debug, Clone)]
pub struct ParamTable {
    specs: Vec<ParamSpec>,
    config: Config,
}

fn dof_suffix(d: Dof) -> &'static str {
    match d {
        Dof::X => "X",
        Dof::Y => "Y",
        Dof::Z => "Z",
        Dof::Roll => "ROLL",
        Dof::Pitch => "PITCH",
        Dof::Yaw => "YAW",
    }
}

/// One per-DOF group of the table: `<prefix><DOF>` for each controlled DOF.
struct PerDof {
    prefix: &'static str,
    /// (linear DOF unit, angular DOF unit).
    units: (&'static str, &'static str),
    range: Range,
    key: &'static str,
    what: &'static str,
    effect: Effect,
    target: fn(usize) -> Target,
}

/// `> 0` (holdfast-config `each_positive`).
const POSITIVE: Range = Range::positive();
/// Weights and PID gains: [0, 1e12] (holdfast-config `validate_controller`).
const WEIGHT: Range = Range::closed(0.0, 1e12);

const PER_DOF: [PerDof; 10] = [
    PerDof {
        prefix: "Q_POS_",
        units: ("1/m^2", "1/rad^2"),
        range: WEIGHT,
        key: "controller.q_position",
        what: "Q weight on the pose error",
        effect: Effect::Redesign,
        target: Target::QPos,
    },
    PerDof {
        prefix: "Q_VEL_",
        units: ("s^2/m^2", "s^2/rad^2"),
        range: WEIGHT,
        key: "controller.q_velocity",
        what: "Q weight on the velocity",
        effect: Effect::Redesign,
        target: Target::QVel,
    },
    PerDof {
        prefix: "Q_INT_",
        units: ("1/(m s)^2", "1/(rad s)^2"),
        range: WEIGHT,
        key: "controller.q_integral",
        what: "Qe weight on the error integral",
        effect: Effect::Redesign,
        target: Target::QInt,
    },
    PerDof {
        prefix: "R_",
        units: ("1/N^2", "1/(N m)^2"),
        range: POSITIVE,
        key: "controller.r",
        what: "R weight on the force",
        effect: Effect::Redesign,
        target: Target::R,
    },
    PerDof {
        prefix: "TAU_MAX_",
        units: ("N", "N m"),
        range: POSITIVE,
        key: "controller.tau_max",
        what: "force the controller may demand",
        effect: Effect::Live,
        target: Target::TauMax,
    },
    PerDof {
        prefix: "PID_KP_",
        units: ("N/m", "N m/rad"),
        range: WEIGHT,
        key: "controller.pid.kp",
        what: "PID proportional gain",
        effect: Effect::Live,
        target: Target::Kp,
    },
    PerDof {
        prefix: "PID_KI_",
        units: ("N/(m s)", "N m/(rad s)"),
        range: WEIGHT,
        key: "controller.pid.ki",
        what: "PID integral gain",
        effect: Effect::Live,
        target: Target::Ki,
    },
    PerDof {
        prefix: "PID_KD_",
        units: ("N s/m", "N m s/rad"),
        range: WEIGHT,
        key: "controller.pid.kd",
        what: "PID derivative gain",
        effect: Effect::Live,
        target: Target::Kd,
    },
    PerDof {
        prefix: "EST_W_",
        units: ("N", "N m"),
        range: POSITIVE,
        key: "estimator.process_noise_std",
        what: "disturbance force std per step",
        effect: Effect::Redesign,
        target: Target::EstW,
    },
    PerDof {
        prefix: "EST_V_",
        units: ("m", "rad"),
        range: POSITIVE,
        key: "estimator.measurement_noise_std",
        what: "measurement noise std",
        effect: Effect::Redesign,
        target: Target::EstV,
    },
];

/// One entry that is not per DOF or per thruster.
struct Single {
    name: &'static str,
    unit: &'static str,
    range: Range,
    key: Option<&'static str>,
    what: &'static str,
    effect: Effect,
    target: Target,
}

const SINGLES_EST_REF_FS: [Single; 14] = [
    Single {
        name: "EST_GATE",
        unit: "sigma",
        range: Range::closed(1.0, 1e6),
        key: Some("estimator.innovation_gate_sigma"),
        what: "innovation gate, standard deviations",
        effect: Effect::Live,
        target: Target::EstGate,
    },
    Single {
        name: "REF_ENABLE",
        unit: "",
        range: Range::integer(0.0, 1.0),
        key: Some("controller.reference.enabled"),
        what: "reference model on (1) or off (0)",
        effect: Effect::Live,
        target: Target::RefEnable,
    },
    Single {
        name: "REF_OMEGA",
        unit: "rad/s",
        range: Range::closed(1e-3, 100.0),
        key: Some("controller.reference.omega_rad_s"),
        what: "reference model natural frequency",
        effect: Effect::Live,
        target: Target::RefOmega,
    },
    Single {
        name: "REF_ZETA",
        unit: "",
        range: Range::closed(0.1, 10.0),
        key: Some("controller.reference.zeta"),
        what: "reference model damping ratio",
        effect: Effect::Live,
        target: Target::RefZeta,
    },
    Single {
        name: "REF_VMAX",
        unit: "m/s",
        range: Range::positive(),
        key: Some("controller.reference.max_speed_mps"),
        what: "reference speed limit",
        effect: Effect::Live,
        target: Target::RefVmax,
    },
    Single {
        name: "REF_AMAX",
        unit: "m/s^2",
        range: Range::positive(),
        key: Some("controller.reference.max_accel_mps2"),
        what: "reference acceleration limit",
        effect: Effect::Live,
        target: Target::RefAmax,
    },
    Single {
        name: "REF_YAW_RATE",
        unit: "rad/s",
        range: Range::positive(),
        key: Some("controller.reference.max_yaw_rate_radps"),
        what: "reference yaw rate limit",
        effect: Effect::Live,
        target: Target::RefYawRate,
    },
    Single {
        name: "REF_YAW_ACC",
        unit: "rad/s^2",
        range: Range::positive(),
        key: Some("controller.reference.max_yaw_accel_radps2"),
        what: "reference yaw acceleration limit",
        effect: Effect::Live,
        target: Target::RefYawAcc,
    },
    Single {
        name: "FS_ODOM_TMO",
        unit: "s",
        range: Range::closed(0.01, 60.0),
        key: Some("failsafe.odometry_timeout_s"),
        what: "odometry age that enters SURFACE",
        effect: Effect::Live,
        target: Target::FsOdomTmo,
    },
    Single {
        name: "FS_MAN_TMO",
        unit: "s",
        range: Range::closed(0.05, 60.0),
        key: Some("failsafe.manual_timeout_s"),
        what: "MANUAL_CONTROL age that zeroes thrust",
        effect: Effect::Live,
        target: Target::FsManTmo,
    },
    Single {
        name: "FS_GCS_TMO",
        unit: "s",
        range: Range::closed(0.0, 600.0),
        key: Some("failsafe.gcs_timeout_s"),
        what: "GCS silence that runs FS_GCS_ACT (0 off)",
        effect: Effect::Live,
        target: Target::FsGcsTmo,
    },
    Single {
        name: "FS_GCS_ACT",
        unit: "",
        range: Range::integer(0.0, 2.0),
        key: Some("failsafe.gcs_action"),
        what: "GCS loss: 0 warn, 1 poshold, 2 surface",
        effect: Effect::Live,
        target: Target::FsGcsAct,
    },
    Single {
        name: "FS_FRZ_CNT",
        unit: "",
        range: Range::integer(2.0, 1000.0),
        key: Some("failsafe.frozen_samples"),
        what: "identical odometry samples = frozen",
        effect: Effect::Live,
        target: Target::FsFrzCnt,
    },
    Single {
        name: "FS_GATE_CNT",
        unit: "",
        range: Range::integer(1.0, 10000.0),
        key: Some("failsafe.gate_warn_samples"),
        what: "consecutive gated samples: jump stage 1",
        effect: Effect::Live,
        target: Target::FsGateCnt,
    },
];

const SINGLES_LAST: [Single; 2] = [
    Single {
        name: "CTRL_MODE",
        unit: "",
        range: Range::integer(0.0, 2.0),
        key: Some("controller.mode"),
        what: "control law: 0 PID, 1 LQG, 2 integral LQG",
        effect: Effect::Live,
        target: Target::CtrlMode,
    },
    Single {
        name: "SYSID_THISMAV",
        unit: "",
        range: Range::integer(1.0, 255.0),
        key: None,
        what: "MAVLink system id (fixed at 1)",
        effect: Effect::ReadOnly,
        target: Target::SysId,
    },
];

/// Thrust limit range (holdfast-config: vehicle.thrusters[i].max_*_n).
const THRUST_RANGE: Range = Range::closed(1e-6, 1e7);

impl ParamTable {
    /// The table of `config`, its values the config's. Order: the per-DOF groups Q_POS,
    /// Q_VEL, Q_INT, R, TAU_MAX, PID_KP, PID_KI, PID_KD, EST_W, EST_V (each in `dofs`
    /// order), EST_GATE, REF_*, FS_* (ODOM_TMO, MAN_TMO, GCS_TMO, GCS_ACT, FRZ_CNT, GATE_CNT), `THR<i>_FWD_N`/`THR<i>_REV_N`/`THR<i>_HEALTHY` per thruster,
    /// CTRL_MODE, SYSID_THISMAV.
    pub fn new(config: &Config) -> ParamTable {
        let mut specs = Vec::new();
        let dofs = &config.controller.dofs;
        let row = |name: String,
                   unit: &'static str,
                   range: Range,
                   config_path: Option<String>,
                   description: String,
                   effect: Effect,
                   target: Target| {
            let default = target
                .read(config)
                .expect("a table entry reads the config it was built from");
            ParamSpec {
                name,
                unit,
                range,
                description,
                config_path,
                effect,
                default,
                target,
            }
        };
        let single = |s: &Single| {
            row(
                s.name.to_string(),
                s.unit,
                s.range,
                s.key.map(str::to_string),
                s.what.to_string(),
                s.effect,
                s.target,
            )
        };
        for g in &PER_DOF {
            for (i, &d) in dofs.iter().enumerate() {
                let unit = if d.is_angular() { g.units.1 } else { g.units.0 };
                specs.push(row(
                    format!("{}{}", g.prefix, dof_suffix(d)),
                    unit,
                    g.range,
                    Some(format!("{}[{i}]", g.key)),
                    format!("{}, {}", g.what, d.name()),
                    g.effect,
                    (g.target)(i),
                ));
            }
        }
        specs.extend(SINGLES_EST_REF_FS.iter().map(single));
        for (i, t) in config.vehicle.thrusters.iter().enumerate() {
            for (end, key, what, target) in [
                ("FWD", "max_forward_n", "forward", Target::ThrFwd(i)),
                ("REV", "max_reverse_n", "reverse", Target::ThrRev(i)),
            ] {
                specs.push(row(
                    format!("THR{}_{end}_N", i + 1),
                    "N",
                    THRUST_RANGE,
                    Some(format!("vehicle.thrusters[{i}].{key}")),
                    format!("max {what} thrust of {}", t.name),
                    Effect::Reallocate,
                    target,
                ));
            }
            specs.push(row(
                format!("THR{}_HEALTHY", i + 1),
                "",
                Range::integer(0.0, 1.0),
                Some(format!("vehicle.thrusters[{i}].healthy")),
                format!("{} healthy (0 = dead, not allocated)", t.name),
                Effect::Reallocate,
                Target::ThrHealthy(i),
            ));
        }
        specs.extend(SINGLES_LAST.iter().map(single));
        debug_assert!(specs.len() <= usize::from(u16::MAX));
        ParamTable {
            specs,
            config: config.clone(),
        }
    }

    /// Number of parameters (param_count).
    pub fn len(&self) -> usize {
        self.specs.len()
    }

    pub fn is_empty(&self) -> bool {
        self.specs.is_empty()
    }

    /// param_count as MAVLink carries it.
    pub fn count(&self) -> u16 {
        self.specs.len() as u16
    }

    /// The config with the current values (what `design::for_config` and the core use).
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// Every row, in index order.
    pub fn specs(&self) -> &[ParamSpec] {
        &self.specs
    }

    /// The row at `index`.
    pub fn spec(&self, index: u16) -> Option<&ParamSpec> {
        self.specs.get(usize::from(index))
    }

    /// Index of `name` (exact, case-sensitive; trailing NULs of a param_id ignored).
    pub fn index_of(&self, name: &str) -> Option<u16> {
        let name = name.trim_end_matches('\0');
        self.specs
            .iter()
            .position(|s| s.name == name)
            .map(|i| i as u16)
    }

    /// Current exact value at `index`.
    pub fn value_f64(&self, index: u16) -> Option<f64> {
        let s = self.spec(index)?;
        s.target.read(&self.config)
    }

    /// The parameter at `index` as PARAM_VALUE reports it.
    pub fn get(&self, index: u16) -> Option<ParamEntry> {
        let s = self.spec(index)?;
        Some(ParamEntry {
            name: s.name.clone(),
            value: self.value_f64(index)? as f32,
            index,
            count: self.count(),
        })
    }

    /// The parameter called `name`.
    pub fn get_by_name(&self, name: &str) -> Option<ParamEntry> {
        self.get(self.index_of(name)?)
    }

    /// Every parameter in index order (PARAM_REQUEST_LIST).
    pub fn entries(&self) -> impl Iterator<Item = ParamEntry> + '_ {
        (0..self.count()).filter_map(|i| self.get(i))
    }

    /// The f64 a PARAM_SET f32 means (see the module docs).
    fn widen(spec: &ParamSpec, current: f64, v: f32) -> f64 {
        for c in [current, spec.default, spec.range.min, spec.range.max] {
            if c.is_finite() && (c as f32).to_bits() == v.to_bits() {
                return c;
            }
        }
        let d = format!("{v}").parse::<f64>().unwrap_or(f64::from(v));
        if (d as f32).to_bits() == v.to_bits() {
            d
        } else {
            f64::from(v)
        }
    }

    /// Checks `v` against the row; the f64 to store.
    fn check(spec: &ParamSpec, current: f64, v: f64) -> Result<f64, ParamError> {
        let name = || spec.name.clone();
        if spec.effect == Effect::ReadOnly {
            return if v == current {
                Ok(current)
            } else {
                Err(ParamError::ReadOnly { name: name() })
            };
        }
        if !v.is_finite() {
            return Err(ParamError::NotFinite { name: name() });
        }
        if spec.range.integer && v.fract() != 0.0 {
            return Err(ParamError::NotInteger { name: name() });
        }
        let singular = match spec.target {
            Target::R(_) => Some("R"),
            Target::EstV(_) => Some("V"),
            _ => None,
        };
        if let Some(matrix) = singular
            && v <= 0.0
        {
            return Err(ParamError::Singular {
                name: name(),
                matrix,
            });
        }
        if !spec.range.contains(v) {
            return Err(ParamError::OutOfRange {
                name: name(),
                range: spec.range,
            });
        }
        // -0.0 is stored as 0.0.
        Ok(if v == 0.0 { 0.0 } else { v })
    }

    fn lookup(&self, name: &str) -> Result<usize, ParamError> {
        self.index_of(name)
            .map(usize::from)
            .ok_or_else(|| ParamError::Unknown {
                name: name.trim_end_matches('\0').to_string(),
            })
    }

    fn propose_f64(&self, index: usize, v: f64) -> Result<Proposal, ParamError> {
        let spec = &self.specs[index];
        let current = spec.target.read(&self.config).unwrap_or(spec.default);
        let value = Self::check(spec, current, v)?;
        let mut config = self.config.clone();
        spec.target.write(&mut config, value);
        Ok(Proposal {
            index,
            value,
            config,
        })
    }

    /// Checks a PARAM_SET without storing it; the table is unchanged.
    pub fn propose(&self, name: &str, value: f32) -> Result<Proposal, ParamError> {
        let index = self.lookup(name)?;
        let spec = &self.specs[index];
        let current = spec.target.read(&self.config).unwrap_or(spec.default);
        self.propose_f64(index, Self::widen(spec, current, value))
    }

    /// Stores a proposal: writes only its one value into the current config (so other
    /// changes made since it was proposed are kept).
    pub fn commit(&mut self, p: Proposal) -> SetOutcome {
        let spec = &self.specs[p.index];
        let old = spec.target.read(&self.config).unwrap_or(spec.default);
        spec.target.write(&mut self.config, p.value);
        SetOutcome {
            index: p.index as u16,
            name: spec.name.clone(),
            old: old as f32,
            new: p.value as f32,
            new_f64: p.value,
            effect: spec.effect,
        }
    }

    /// PARAM_SET: checks and stores `value`; a refusal changes nothing.
    pub fn set(&mut self, name: &str, value: f32) -> Result<SetOutcome, ParamError> {
        let p = self.propose(name, value)?;
        Ok(self.commit(p))
    }

    /// Like [`ParamTable::set`], but also refuses when `validate` fails on the config with
    /// the change applied (e.g. `|c| design::for_config(c).map(|_| ()).map_err(|e| e.to_string())`),
    /// its message becoming the reason.
    pub fn try_set_with(
        &mut self,
        name: &str,
        value: f32,
        validate: impl FnOnce(&Config) -> Result<(), String>,
    ) -> Result<SetOutcome, ParamError> {
        let p = self.propose(name, value)?;
        validate(p.config()).map_err(|reason| ParamError::Rejected {
            name: self.specs[p.index].name.clone(),
            reason,
        })?;
        Ok(self.commit(p))
    }

    /// Writes the current values into `config`, which must have the DOFs and thrusters of
    /// the config this table was built from (entries it lacks are skipped).
    pub fn apply(&self, config: &mut Config) {
        for s in &self.specs {
            if let Some(v) = s.target.read(&self.config) {
                s.target.write(config, v);
            }
        }
    }

    /// The values that differ from the config's, for `state::StateDir::save_params`.
    pub fn overrides(&self) -> BTreeMap<String, f64> {
        self.specs
            .iter()
            .filter_map(|s| {
                let v = s.target.read(&self.config)?;
                (v.to_bits() != s.default.to_bits()).then(|| (s.name.clone(), v))
            })
            .collect()
    }

    /// Restores saved overrides at start, all or nothing: an unknown name or an invalid
    /// value is an error naming the parameter and leaves the table unchanged.
    pub fn load_overrides(&mut self, saved: &BTreeMap<String, f64>) -> Result<(), ParamError> {
        let mut next = self.config.clone();
        for (name, &v) in saved {
            let index = self.lookup(name)?;
            let spec = &self.specs[index];
            let current = spec.target.read(&next).unwrap_or(spec.default);
            let value = Self::check(spec, current, v)?;
            spec.target.write(&mut next, value);
        }
        self.config = next;
        Ok(())
    }

    /// Every value back to the config's.
    pub fn reset_to_defaults(&mut self) {
        for s in &self.specs {
            s.target.write(&mut self.config, s.default);
        }
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use proptest::prelude::*;

    use super::*;

    fn paper() -> Config {
        Config::builtin_default().expect("built-in default")
    }

    fn heavy() -> Config {
        Config::from_file(&Path::new(env!("CARGO_MANIFEST_DIR")).join("config/bluerov2-heavy.toml"))
            .expect("bluerov2-heavy.toml")
    }

    fn names(t: &ParamTable) -> Vec<String> {
        t.entries().map(|e| e.name).collect()
    }

    fn value(t: &ParamTable, name: &str) -> f64 {
        t.value_f64(t.index_of(name).expect(name)).unwrap()
    }

    #[test]
    fn names_are_short_ascii_upper_and_unique() {
        for cfg in [paper(), heavy()] {
            let t = ParamTable::new(&cfg);
            let mut seen = std::collections::BTreeSet::new();
            for s in t.specs() {
                assert!(s.name.len() <= PARAM_NAME_MAX_BYTES, "{} too long", s.name);
                assert!(
                    s.name
                        .bytes()
                        .all(|b| b.is_ascii_uppercase() || b.is_ascii_digit() || b == b'_'),
                    "{}",
                    s.name
                );
                assert!(seen.insert(s.name.clone()), "{} twice", s.name);
                assert!(s.description.len() <= 60, "{}", s.description);
            }
        }
    }

    #[test]
    fn paper_auv_has_the_expected_table() {
        let t = ParamTable::new(&paper());
        let n = names(&t);
        for want in [
            "Q_POS_X",
            "Q_POS_Y",
            "Q_POS_YAW",
            "Q_VEL_YAW",
            "Q_INT_X",
            "R_X",
            "R_YAW",
            "TAU_MAX_YAW",
            "PID_KP_X",
            "PID_KI_Y",
            "PID_KD_YAW",
            "EST_W_X",
            "EST_V_YAW",
            "EST_GATE",
            "REF_ENABLE",
            "REF_OMEGA",
            "REF_ZETA",
            "REF_VMAX",
            "REF_AMAX",
            "REF_YAW_RATE",
            "REF_YAW_ACC",
            "FS_ODOM_TMO",
            "FS_MAN_TMO",
            "THR1_FWD_N",
            "THR1_REV_N",
            "CTRL_MODE",
            "SYSID_THISMAV",
        ] {
            assert!(n.iter().any(|x| x == want), "{want} missing from {n:?}");
        }
        assert!(!n.iter().any(|x| x.ends_with("_Z")), "{n:?}");
        let thr = paper().vehicle.thrusters.len();
        assert_eq!(t.len(), 10 * 3 + 14 + 3 * thr + 2);
        assert_eq!(value(&t, "CTRL_MODE"), 2.0);
        assert_eq!(value(&t, "SYSID_THISMAV"), 1.0);
        let r = t.spec(t.index_of("R_YAW").unwrap()).unwrap();
        assert_eq!(r.unit, "1/(N m)^2");
        assert_eq!(r.config_path.as_deref(), Some("controller.r[2]"));
        assert_eq!(r.effect, Effect::Redesign);
        let thr1 = t.spec(t.index_of("THR1_REV_N").unwrap()).unwrap();
        assert_eq!(
            thr1.config_path.as_deref(),
            Some("vehicle.thrusters[0].max_reverse_n")
        );
        assert_eq!(thr1.effect, Effect::Reallocate);
    }

    #[test]
    fn bluerov2_heavy_has_depth_entries_and_eight_thrusters() {
        let cfg = heavy();
        assert_eq!(cfg.vehicle.thrusters.len(), 8);
        let t = ParamTable::new(&cfg);
        let n = names(&t);
        for p in [
            "Q_POS_", "Q_VEL_", "Q_INT_", "R_", "TAU_MAX_", "PID_KP_", "PID_KI_", "PID_KD_",
            "EST_W_", "EST_V_",
        ] {
            assert!(n.contains(&format!("{p}Z")), "{p}Z missing");
        }
        for i in 1..=8 {
            for end in ["FWD", "REV"] {
                let name = format!("THR{i}_{end}_N");
                assert_eq!(value(&t, &name), 30.4, "{name}");
            }
        }
        assert!(t.index_of("THR9_FWD_N").is_none());
        assert_eq!(t.len(), 10 * 4 + 14 + 24 + 2);
    }

    #[test]
    fn index_and_count_are_stable() {
        for cfg in [paper(), heavy()] {
            let a = ParamTable::new(&cfg);
            let b = ParamTable::new(&cfg.clone());
            assert_eq!(a.specs(), b.specs());
            for (i, e) in a.entries().enumerate() {
                assert_eq!(usize::from(e.index), i);
                assert_eq!(usize::from(e.count), a.len());
                assert_eq!(a.index_of(&e.name), Some(e.index));
                assert_eq!(b.get(e.index), Some(e.clone()));
            }
            assert!(a.get(a.count()).is_none());
            // A change of value moves no index.
            let mut c = a.clone();
            c.set("R_X", 1e-4).unwrap();
            assert_eq!(names(&a), names(&c));
        }
    }

    #[test]
    fn defaults_equal_the_config() {
        let cfg = heavy();
        let t = ParamTable::new(&cfg);
        let k = &cfg.controller;
        let per = |p: &str, v: &[f64]| {
            for (i, d) in k.dofs.iter().enumerate() {
                let name = format!("{p}{}", dof_suffix(*d));
                assert_eq!(value(&t, &name), v[i], "{name}");
                let s = t.spec(t.index_of(&name).unwrap()).unwrap();
                assert_eq!(s.default, v[i], "{name}");
            }
        };
        per("Q_POS_", &k.q_position);
        per("Q_VEL_", &k.q_velocity);
        per("Q_INT_", &k.q_integral);
        per("R_", &k.r);
        per("TAU_MAX_", &k.tau_max);
        per("PID_KP_", &k.pid.kp);
        per("PID_KI_", &k.pid.ki);
        per("PID_KD_", &k.pid.kd);
        per("EST_W_", &cfg.estimator.process_noise_std);
        per("EST_V_", &cfg.estimator.measurement_noise_std);
        let r = &k.reference;
        for (name, v) in [
            ("EST_GATE", cfg.estimator.innovation_gate_sigma),
            ("REF_ENABLE", if r.enabled { 1.0 } else { 0.0 }),
            ("REF_OMEGA", r.omega_rad_s),
            ("REF_ZETA", r.zeta),
            ("REF_VMAX", r.max_speed_mps),
            ("REF_AMAX", r.max_accel_mps2),
            ("REF_YAW_RATE", r.max_yaw_rate_radps),
            ("REF_YAW_ACC", r.max_yaw_accel_radps2),
            ("FS_ODOM_TMO", cfg.failsafe.odometry_timeout_s),
            ("CTRL_MODE", f64::from(k.mode.param_value())),
        ] {
            assert_eq!(value(&t, name), v, "{name}");
        }
        for s in t.specs() {
            assert!(s.range.contains(s.default), "{} = {}", s.name, s.default);
        }
        assert!(t.overrides().is_empty());
    }

    #[test]
    fn set_get_round_trip() {
        let mut t = ParamTable::new(&paper());
        let out = t.set("Q_POS_X", 2.5).unwrap();
        assert_eq!((out.old, out.new, out.effect), (1.0, 2.5, Effect::Redesign));
        assert!(out.changed());
        assert_eq!(t.get_by_name("Q_POS_X").unwrap().value, 2.5);
        assert_eq!(t.config().controller.q_position[0], 2.5);
        // The shortest decimal of the f32 is stored, not its binary expansion.
        t.set("Q_INT_Y", 0.02).unwrap();
        assert_eq!(t.config().controller.q_integral[1], 0.02);
        // Writing back what was read keeps the config's exact f64 (no spurious override).
        let r_yaw = t.get_by_name("R_YAW").unwrap().value;
        let out = t.set("R_YAW", r_yaw).unwrap();
        assert!(!out.changed());
        assert_eq!(t.config().controller.r[2], paper().controller.r[2]);
        // Integer and live parameters.
        let out = t.set("CTRL_MODE", 0.0).unwrap();
        assert_eq!((out.old, out.new, out.effect), (2.0, 0.0, Effect::Live));
        assert_eq!(t.config().controller.mode, ControlMode::Pid);
        t.set("REF_ENABLE", 0.0).unwrap();
        assert!(!t.config().controller.reference.enabled);
        let out = t.set("THR1_FWD_N", 123.0).unwrap();
        assert_eq!(out.effect, Effect::Reallocate);
        assert_eq!(t.config().vehicle.thrusters[0].max_forward_n, 123.0);
        // Trailing NULs of a MAVLink param_id are ignored.
        assert_eq!(t.index_of("R_X\0\0\0"), t.index_of("R_X"));
        // A range bound given as f32 means exactly the bound.
        t.set("THR1_REV_N", 1e-6).unwrap();
        assert_eq!(t.config().vehicle.thrusters[0].max_reverse_n, 1e-6);
        t.reset_to_defaults();
        assert!(t.overrides().is_empty());
    }

    #[test]
    fn every_refusal_is_typed_short_and_changes_nothing() {
        let mut t = ParamTable::new(&heavy());
        let before = t.clone();
        let cases: Vec<(&str, f32, ParamError)> = vec![
            (
                "NO_SUCH_PARAM",
                1.0,
                ParamError::Unknown {
                    name: "NO_SUCH_PARAM".into(),
                },
            ),
            (
                "Q_POS_X",
                f32::NAN,
                ParamError::NotFinite {
                    name: "Q_POS_X".into(),
                },
            ),
            (
                "Q_POS_YAW",
                f32::INFINITY,
                ParamError::NotFinite {
                    name: "Q_POS_YAW".into(),
                },
            ),
            (
                "Q_POS_YAW",
                -1.0,
                ParamError::OutOfRange {
                    name: "Q_POS_YAW".into(),
                    range: Range::closed(0.0, 1e12),
                },
            ),
            (
                "THR8_FWD_N",
                2e7,
                ParamError::OutOfRange {
                    name: "THR8_FWD_N".into(),
                    range: THRUST_RANGE,
                },
            ),
            (
                "TAU_MAX_YAW",
                0.0,
                ParamError::OutOfRange {
                    name: "TAU_MAX_YAW".into(),
                    range: Range::positive(),
                },
            ),
            (
                "CTRL_MODE",
                3.0,
                ParamError::OutOfRange {
                    name: "CTRL_MODE".into(),
                    range: Range::integer(0.0, 2.0),
                },
            ),
            (
                "R_YAW",
                0.0,
                ParamError::Singular {
                    name: "R_YAW".into(),
                    matrix: "R",
                },
            ),
            (
                "R_X",
                -1e-5,
                ParamError::Singular {
                    name: "R_X".into(),
                    matrix: "R",
                },
            ),
            (
                "EST_V_Z",
                0.0,
                ParamError::Singular {
                    name: "EST_V_Z".into(),
                    matrix: "V",
                },
            ),
            (
                "SYSID_THISMAV",
                2.0,
                ParamError::ReadOnly {
                    name: "SYSID_THISMAV".into(),
                },
            ),
            (
                "CTRL_MODE",
                1.5,
                ParamError::NotInteger {
                    name: "CTRL_MODE".into(),
                },
            ),
            (
                "REF_ENABLE",
                0.5,
                ParamError::NotInteger {
                    name: "REF_ENABLE".into(),
                },
            ),
        ];
        for (name, v, want) in cases {
            let got = t.set(name, v).unwrap_err();
            assert_eq!(got, want, "{name} = {v}");
            let text = got.to_string();
            assert!(
                text.len() <= STATUSTEXT_MAX_BYTES,
                "{text:?} is {}",
                text.len()
            );
            assert!(text.is_ascii(), "{text:?}");
            assert!(text.contains(name), "{text:?}");
            assert_eq!(got.status_text(), text);
            assert_eq!(got.name(), name);
            assert_eq!(t.overrides(), before.overrides());
            assert_eq!(names(&t), names(&before));
        }
        // The exact texts a GCS sees.
        let text = |n: &str, v: f32| ParamTable::new(&heavy()).set(n, v).unwrap_err().to_string();
        assert_eq!(text("R_X", 0.0), "R_X <= 0 would make R singular");
        assert_eq!(text("Q_POS_X", -1.0), "Q_POS_X must be in [0, 1e12]");
        assert_eq!(text("THR1_FWD_N", 0.0), "THR1_FWD_N must be in [1e-6, 1e7]");
        assert_eq!(text("REF_VMAX", 0.0), "REF_VMAX must be in (0, inf)");
        assert_eq!(
            text("FS_ODOM_TMO", 61.0),
            "FS_ODOM_TMO must be in [0.01, 60]"
        );
        assert_eq!(text("CTRL_MODE", 7.0), "CTRL_MODE must be in [0, 2]");
        assert_eq!(text("CTRL_MODE", 0.5), "CTRL_MODE must be a whole number");
        assert_eq!(text("EST_GATE", f32::NAN), "EST_GATE: NaN/Inf refused");
        assert_eq!(text("SYSID_THISMAV", 7.0), "SYSID_THISMAV is read-only");
        assert_eq!(text("FOO", 1.0), "unknown parameter FOO");
        let long = "A_VERY_LONG_UNKNOWN_PARAMETER_NAME_INDEED_YES";
        assert!(text(long, 1.0).len() <= STATUSTEXT_MAX_BYTES);
        // Writing a read-only parameter's own value is a no-op, not a refusal.
        let out = t.set("SYSID_THISMAV", 1.0).unwrap();
        assert!(!out.changed());
        assert_eq!(out.effect, Effect::ReadOnly);
    }

    #[test]
    fn validator_refusal_carries_its_reason_and_changes_nothing() {
        let mut t = ParamTable::new(&paper());
        let e = t
            .try_set_with("Q_POS_X", 3.0, |_| {
                Err("design failed: the Riccati iteration did not converge in 500 steps".into())
            })
            .unwrap_err();
        assert!(matches!(e, ParamError::Rejected { .. }));
        assert_eq!(e.name(), "Q_POS_X");
        assert_eq!(e.status_text().len(), STATUSTEXT_MAX_BYTES);
        assert!(e.status_text().starts_with("Q_POS_X: design failed"));
        assert_eq!(value(&t, "Q_POS_X"), 1.0);
        // The validator sees the config with the change applied.
        let out = t
            .try_set_with("Q_POS_X", 3.0, |c| {
                assert_eq!(c.controller.q_position[0], 3.0);
                Ok(())
            })
            .unwrap();
        assert_eq!(out.new, 3.0);
        assert_eq!(value(&t, "Q_POS_X"), 3.0);
        // Checks before the validator: the validator is not called for a bad value.
        let e = t
            .try_set_with("R_X", 0.0, |_| panic!("called for a refused value"))
            .unwrap_err();
        assert!(matches!(e, ParamError::Singular { .. }));
        // A stale proposal commits only its own value.
        let p = t.propose("R_X", 2e-5).unwrap();
        t.set("Q_VEL_X", 4.0).unwrap();
        t.commit(p);
        assert_eq!(value(&t, "R_X"), 2e-5);
        assert_eq!(value(&t, "Q_VEL_X"), 4.0);
    }

    #[test]
    fn apply_reproduces_the_design_and_r_lowers_the_gain() {
        let cfg = paper();
        let base = crate::design::for_config(&cfg).unwrap();
        let t = ParamTable::new(&cfg);
        let mut applied = cfg.clone();
        t.apply(&mut applied);
        assert_eq!(crate::design::for_config(&applied).unwrap(), base);
        assert_eq!(crate::design::for_config(t.config()).unwrap(), base);

        let mut t = ParamTable::new(&cfg);
        let r0 = t.config().controller.r[0];
        let out = t
            .try_set_with("R_X", (r0 * 10.0) as f32, |c| {
                crate::design::for_config(c)
                    .map(|_| ())
                    .map_err(|e| e.to_string())
            })
            .unwrap();
        assert_eq!(out.effect, Effect::Redesign);
        let mut applied = cfg.clone();
        t.apply(&mut applied);
        let d = crate::design::for_config(&applied).unwrap();
        let (k0, k1) = (base.discrete.k[(0, 0)], d.discrete.k[(0, 0)]);
        assert!(k0 > 0.0 && k1 > 0.0 && k1 < k0, "K(0,0): {k0} -> {k1}");
        // The other DOFs' weights are untouched.
        assert_eq!(applied.controller.r[1], cfg.controller.r[1]);
    }

    #[test]
    fn overrides_round_trip() {
        let cfg = heavy();
        let mut t = ParamTable::new(&cfg);
        t.set("R_Z", 3e-4).unwrap();
        t.set("CTRL_MODE", 1.0).unwrap();
        t.set("THR5_REV_N", 20.0).unwrap();
        t.set("REF_VMAX", 0.3).unwrap(); // equal to the default: no override
        let saved = t.overrides();
        let keys: Vec<_> = saved.keys().map(String::as_str).collect();
        assert_eq!(keys, ["CTRL_MODE", "R_Z", "THR5_REV_N"]);
        assert_eq!(saved["R_Z"], 3e-4);

        let mut restored = ParamTable::new(&cfg);
        restored.load_overrides(&saved).unwrap();
        assert_eq!(restored.overrides(), saved);
        let a: Vec<_> = t.entries().collect();
        let b: Vec<_> = restored.entries().collect();
        assert_eq!(a, b);
        assert_eq!(restored.config().controller.mode, ControlMode::Lqg);

        // A bad saved entry names the parameter and changes nothing.
        let mut fresh = ParamTable::new(&paper());
        let mut bad = BTreeMap::new();
        bad.insert("CTRL_MODE".to_string(), 0.0);
        bad.insert("Q_POS_Z".to_string(), 1.0);
        let e = fresh.load_overrides(&bad).unwrap_err();
        assert_eq!(
            e,
            ParamError::Unknown {
                name: "Q_POS_Z".into()
            }
        );
        assert!(fresh.overrides().is_empty());
        let mut bad = BTreeMap::new();
        bad.insert("R_X".to_string(), -1.0);
        let e = fresh.load_overrides(&bad).unwrap_err();
        assert_eq!(e.name(), "R_X");
        assert!(matches!(e, ParamError::Singular { .. }));
        let mut bad = BTreeMap::new();
        bad.insert("SYSID_THISMAV".to_string(), 3.0);
        assert!(matches!(
            fresh.load_overrides(&bad),
            Err(ParamError::ReadOnly { .. })
        ));
        assert!(fresh.overrides().is_empty());
    }

    #[test]
    fn overrides_survive_the_state_file() {
        let dir =
            std::env::temp_dir().join(format!("holdfast-params-state-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let s = crate::state::StateDir::open(&dir).unwrap();
        let mut t = ParamTable::new(&paper());
        t.set("Q_INT_X", 0.02).unwrap();
        t.set("R_YAW", 3.3e-5).unwrap();
        s.save_params(&t.overrides()).unwrap();
        let mut back = ParamTable::new(&paper());
        back.load_overrides(&s.load_params().unwrap()).unwrap();
        assert_eq!(back.overrides(), t.overrides());
        let _ = std::fs::remove_dir_all(&dir);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        /// Random PARAM_SET sequences (any f32, including NaN, Inf, subnormals, huge) never
        /// leave a value outside its range or non-finite, and a refusal changes nothing.
        #[test]
        fn random_sets_stay_in_range(
            ops in prop::collection::vec((0usize..80, prop::num::f32::ANY, any::<bool>()), 1..60)
        ) {
            let mut t = ParamTable::new(&heavy());
            for (i, v, snap) in ops {
                let idx = (i % t.len()) as u16;
                let name = t.spec(idx).unwrap().name.clone();
                // Half the time pick a small integer so CTRL_MODE/REF_ENABLE get accepted.
                let v = if snap { (v.abs() % 3.0).floor() } else { v };
                let before = t.overrides();
                match t.set(&name, v) {
                    Ok(out) => prop_assert_eq!(out.new, t.get(idx).unwrap().value),
                    Err(e) => {
                        prop_assert!(e.status_text().len() <= STATUSTEXT_MAX_BYTES);
                        prop_assert_eq!(t.overrides(), before);
                    }
                }
                for s in t.specs() {
                    let x = t.value_f64(t.index_of(&s.name).unwrap()).unwrap();
                    prop_assert!(s.range.contains(x), "{} = {}", s.name, x);
                    prop_assert!((x as f32).is_finite(), "{} = {}", s.name, x);
                }
            }
        }
    }
}
