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

/// Longest parameter name MAVLink carries (param_id is char[16], no NUL needed at 16).
pub const MAX_NAME_LEN: usize = 16;
/// Longest STATUSTEXT text (char[50]).
pub const MAX_REASON_LEN: usize = 50;
/// The daemon's MAVLink system id (interface.md: system 1).
pub const SYSTEM_ID: u8 = 1;

/// What the daemon must do after a parameter changes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Effect {
    /// A weight or noise level: re-run `plan::design` (off the control path) and swap the
    /// gains and filter in.
    Redesign,
    /// Takes effect at once from the applied config (mode, PID gains, reference model,
    /// tau_max, innovation gate, failsafe timeout).
    Live,
    /// Thrust limits: rebuild the allocator (`Allocator::new(&cfg.vehicle, &dofs)`, cheap and
    /// pure) and swap it in; no restart is needed. The brief's `Restart` class.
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
    ThrFwd(usize),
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
            Target::ThrFwd(i) => th.get(i)?.max_forward_n,
            Target::ThrRev(i) => th.get(i)?.max_reverse_n,
            Target::CtrlMode => f64::from(k.mode.param_value()),
            Target::SysId => f64::from(SYSTEM_ID),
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
    /// The caller's check (e.g. `plan::design` on the applied config) failed.
    #[error("{name}: {reason}")]
    Rejected { name: String, reason: String },
}

/// First 16 characters of an unknown (possibly long or non-ASCII) name.
fn short(name: &str) -> String {
    name.chars().take(MAX_NAME_LEN).collect()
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
        if s.len() > MAX_REASON_LEN {
            let mut cut = MAX_REASON_LEN;
            while !s.is_char_boundary(cut) {
                cut -= 1;
            }
            s.truncate(cut);
        }
        s
    }
}

/// A checked change not yet in the table: `config()` is the current config with it applied
/// (hand it to `plan::design`), [`ParamTable::commit`] stores it.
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

/// (linear unit, angular unit) pairs for per-DOF groups.
struct PerDof {
    prefix: &'static str,
    units: (&'static str, &'static str),
    range: Range,
    key: &'static str,
    what: &'static str,
    effect: Effect,
    target: fn(usize) -> Target,
}

const W_POSITIVE: Range = Range::positive();
const W_WEIGHT: Range = Range::closed(0.0, 1e12);

const PER_DOF: [PerDof; 10] = [
    PerDof {
        prefix: "Q_POS_",
        units: ("1/m^2", "1/rad^2"),
        range: W_WEIGHT,
        key: "controller.q_position",
        what: "Q weight on the pose error",
        effect: Effect::Redesign,
        target: Target::QPos,
    },
    PerDof {
        prefix: "Q_VEL_",
        units: ("s^2/m^2", "s^2/rad^2"),
        range: W_WEIGHT,
        key: "controller.q_velocity",
        what: "Q weight on the velocity",
        effect: Effect::Redesign,
        target: Target::QVel,
    },
    PerDof {
        prefix: "Q_INT_",
        units: ("1/(m s)^2", "1/(rad s)^2"),
        range: W_WEIGHT,
        key: "controller.q_integral",
        what: "Qe weight on the error integral",
        effect: Effect::Redesign,
        target: Target::QInt,
    },
    PerDof {
        prefix: "R_",
        units: ("1/N^2", "1/(N m)^2"),
        range: W_POSITIVE,
        key: "controller.r",
        what: "R weight on the force",
        effect: Effect::Redesign,
        target: Target::R,
    },
    PerDof {
        prefix: "TAU_MAX_",
        units: ("N", "N m"),
        range: W_POSITIVE,
        key: "controller.tau_max",
        what: "force the controller may demand",
        effect: Effect::Live,
        target: Target::TauMax,
    },
    PerDof {
        prefix: "PID_KP_",
        units: ("N/m", "N m/rad"),
        range: W_WEIGHT,
        key: "controller.pid.kp",
        what: "PID proportional gain",
        effect: Effect::Live,
        target: Target::Kp,
    },
    PerDof {
        prefix: "PID_KI_",
        units: ("N/(m s)", "N m/(rad s)"),
        range: W_WEIGHT,
        key: "controller.pid.ki",
        what: "PID integral gain",
        effect: Effect::Live,
        target: Target::Ki,
    },
    PerDof {
        prefix: "PID_KD_",
        units: ("N s/m", "N m s/rad"),
        range: W_WEIGHT,
        key: "controller.pid.kd",
        what: "PID derivative gain",
        effect: Effect::Live,
        target: Target::Kd,
    },
    PerDof {
        prefix: "EST_W_",
        units: ("N", "N m"),
        range: W_POSITIVE,
        key: "estimator.process_noise_std",
        what: "disturbance force std per step",
        effect: Effect::Redesign,
        target: Target::EstW,
    },
    PerDof {
        prefix: "EST_V_",
        units: ("m", "rad"),
        range: W_POSITIVE,
        key: "estimator.measurement_noise_std",
        what: "measurement noise std",
        effect: Effect::Redesign,
        target: Target::EstV,
    },
];

/// (name, unit, range, config key, description, effect, target) of the single entries.
type Single = (
    &'static str,
    &'static str,
    Range,
    Option<&'static str>,
    &'static str,
    Effect,
    Target,
);

const SINGLES_EST_REF_FS: [Single; 9] = [
    (
        "EST_GATE",
        "sigma",
        Range::closed(1.0, 1e6),
        Some("estimator.innovation_gate_sigma"),
        "innovation gate, standard deviations",
        Effect::Live,
        Target::EstGate,
    ),
    (
        "REF_ENABLE",
        "",
        Range::integer(0.0, 1.0),
        Some("controller.reference.enabled"),
        "reference model on (1) or off (0)",
        Effect::Live,
        Target::RefEnable,
    ),
    (
        "REF_OMEGA",
        "rad/s",
        Range::closed(1e-3, 100.0),
        Some("controller.reference.omega_rad_s"),
        "reference model natural frequency",
        Effect::Live,
        Target::RefOmega,
    ),
    (
        "REF_ZETA",
        "",
        Range::closed(0.1, 10.0),
        Some("controller.reference.zeta"),
        "reference model damping ratio",
        Effect::Live,
        Target::RefZeta,
    ),
    (
        "REF_VMAX",
        "m/s",
        Range::positive(),
        Some("controller.reference.max_speed_mps"),
        "reference speed limit",
        Effect::Live,
        Target::RefVmax,
    ),
    (
        "REF_AMAX",
        "m/s^2",
        Range::positive(),
        Some("controller.reference.max_accel_mps2"),
        "reference acceleration limit",
        Effect::Live,
        Target::RefAmax,
    ),
    (
        "REF_YAW_RATE",
        "rad/s",
        Range::positive(),
        Some("controller.reference.max_yaw_rate_radps"),
        "reference yaw rate limit",
        Effect::Live,
        Target::RefYawRate,
    ),
    (
        "REF_YAW_ACC",
        "rad/s^2",
        Range::positive(),
        Some("controller.reference.max_yaw_accel_radps2"),
        "reference yaw acceleration limit",
        Effect::Live,
        Target::RefYawAcc,
    ),
    (
        "FS_ODOM_TMO",
        "s",
        Range::closed(0.01, 60.0),
        Some("failsafe.odometry_timeout_s"),
        "odometry age that enters SURFACE",
        Effect::Live,
        Target::FsOdomTmo,
    ),
];

const SINGLES_LAST: [Single; 2] = [
    (
        "CTRL_MODE",
        "",
        Range::integer(0.0, 2.0),
        Some("controller.mode"),
        "control law: 0 PID, 1 LQG, 2 integral LQG",
        Effect::Live,
        Target::CtrlMode,
    ),
    (
        "SYSID_THISMAV",
        "",
        Range::integer(1.0, 255.0),
        None,
        "MAVLink system id (fixed at 1)",
        Effect::ReadOnly,
        Target::SysId,
    ),
];

/// Thrust limit range (holdfast-config: vehicle.thrusters[i].max_*_n).
const THRUST_RANGE: Range = Range::closed(1e-6, 1e7);

impl ParamTable {
    /// The table of `config`, its values the config's. Order: the per-DOF groups Q_POS,
    /// Q_VEL, Q_INT, R, TAU_MAX, PID_KP, PID_KI, PID_KD, EST_W, EST_V (each in `dofs`
    /// order), EST_GATE, REF_*, FS_ODOM_TMO, THR<i>_FWD_N/THR<i>_REV_N per thruster,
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
                s.0.to_string(),
                s.1,
                s.2,
                s.3.map(str::to_string),
                s.4.to_string(),
                s.5,
                s.6,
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

    /// The config with the current values (what `plan::design` and the core use).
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
    /// the change applied (e.g. `|c| plan::design(c).map(|_| ()).map_err(|e| e.to_string())`),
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
