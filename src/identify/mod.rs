//! System identification of one decoupled DOF (issue 18): the least-squares core behind a
//! future `holdfast identify`. Pure: samples in, estimates out; no I/O, no clock.
//!
//! Model (Fossen, one DOF, decoupled): m_eff nu_dot = tau - d_lin nu - d_quad |nu| nu + bias,
//! m_eff = m_rb + m_a, bias constant (buoyancy residue, current).
//!
//! | item | what |
//! |---|---|
//! | [`Sample`] | one time-stamped (velocity, force) pair of a DOF |
//! | [`FitOptions`] | window length, train/validation split, excitation thresholds |
//! | [`fit_dof`] | samples of one DOF -> [`DofFit`]: estimates, standard errors, R^2 |
//! | [`IdentifyError`] | why a fit was refused: which DOF, what to change |
//! | [`Record`], [`samples`] | a recorded vehicle link -> the samples of one DOF |
//! | [`excite`] | the live run's excitation: a relay per DOF inside a safety box |
//! | [`write_identified`] | the base configuration's text with the fitted values written in |
//!
//! Method (details in [`fit_dof`]): the equation weighted by a smooth window and integrated
//! (modulating functions), so the noisy velocity is never differentiated; validation by
//! free-run simulation on the last 25 %.

mod config_out;
pub mod excite;
mod fit;
mod record;

use thiserror::Error;

pub use crate::config::Dof;
pub use config_out::{WriteError, write_identified};
pub use fit::fit_dof;
pub use record::{Record, RecordItem, samples};

/// Parameters fitted: 1/m_eff, d_lin/m_eff, d_quad/m_eff, bias/m_eff.
const N_PARAMS: usize = 4;

/// One sample of a DOF: time, body velocity (m/s or rad/s), generalized force (N or N m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Time stamp, s; strictly increasing, roughly uniform.
    pub t_s: f64,
    /// Measured body velocity of the DOF (u, v, w in m/s; p, q, r in rad/s).
    pub velocity: f64,
    /// Generalized force applied in the DOF (X, Y, Z in N; K, M, N in N m).
    pub force: f64,
}

/// Tuning of the fit. `Default` suits 10-50 Hz odometry of ROV/AUV-sized vehicles.
#[derive(Debug, Clone, PartialEq)]
pub struct FitOptions {
    /// Window of the weighted integrals, s: about one to two velocity time constants
    /// m_eff / d_lin; longer averages more noise, but leaves fewer windows.
    pub window_s: f64,
    /// Fraction of the record (by time, from the start) used for the fit; the rest validates.
    pub train_fraction: f64,
    /// A sample interval longer than this is a dropout: no window spans it, s.
    pub max_step_s: f64,
    /// Least number of training windows (4 parameters are fitted).
    pub min_train_windows: usize,
    /// Least number of validation samples.
    pub min_validation_samples: usize,
    /// The largest window-mean |velocity| must reach this (m/s or rad/s).
    pub min_peak_velocity: f64,
    /// Largest accepted condition number of the column-scaled regressor.
    pub max_condition: f64,
    /// Largest accepted standard error of m_eff relative to m_eff.
    pub max_mass_relative_std_error: f64,
    /// Least accepted R^2 of the free run on the held-out data.
    pub min_heldout_r2: f64,
    /// The DOF's rigid-body mass (inertia): added mass cannot be negative, so a fit below it
    /// by at most `max_below_rigid` (a fraction) is held at it and the rest refitted; further
    /// below is an error (the thrust map, the mass or the sensor's scale is wrong).
    pub rigid_mass: Option<f64>,
    /// See `rigid_mass`.
    pub max_below_rigid: f64,
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions {
            window_s: 3.0,
            train_fraction: 0.75,
            max_step_s: 0.25,
            min_train_windows: 20,
            min_validation_samples: 50,
            min_peak_velocity: 0.05,
            max_condition: 1.0e3,
            max_mass_relative_std_error: 0.1,
            min_heldout_r2: 0.9,
            rigid_mass: None,
            max_below_rigid: 0.1,
        }
    }
}

/// A fitted parameter and its standard error (same unit).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    pub value: f64,
    pub std_error: f64,
}

/// The fit of one DOF.
#[derive(Debug, Clone, PartialEq)]
pub struct DofFit {
    pub dof: Dof,
    /// Rigid-body plus added mass (inertia), kg (kg m^2).
    pub m_eff: Estimate,
    /// Linear damping, N s/m (N m s/rad).
    pub d_lin: Estimate,
    /// Quadratic damping, N s^2/m^2 (N m s^2/rad^2).
    pub d_quad: Estimate,
    /// Constant force, N (N m).
    pub bias: Estimate,
    /// Terms the free fit put beyond their physical bound (damping below zero, mass below
    /// the rigid body's), held there while the others were refitted, with the free fit's
    /// estimate.
    pub held: Vec<(&'static str, Estimate)>,
    /// R^2 of a free-run simulation of the fitted model against the held-out velocity.
    pub heldout_r2: f64,
    /// R^2 of the windowed regression (equation error) on the training windows.
    pub train_r2: f64,
    /// Condition number (2-norm) of the regressor with unit-norm columns.
    pub condition_number: f64,
    /// Number of training windows.
    pub train_windows: usize,
    /// Number of held-out samples.
    pub validation_samples: usize,
}

/// Names of the fitted terms, as [`DofFit::held`] lists them.
pub const MASS: &str = "mass (rigid + added)";
pub const LINEAR: &str = "linear damping";
pub const QUADRATIC: &str = "quadratic damping";

impl DofFit {
    /// `e`, the term `what` ([`MASS`], [`LINEAR`], [`QUADRATIC`]), as "value +- s.e.", or
    /// as held at its bound with the free fit's value. `offset` is taken off both values
    /// (the rigid mass, to show added mass).
    pub fn show(&self, what: &str, e: &Estimate, offset: f64) -> String {
        match self.held.iter().find(|(w, _)| *w == what) {
            Some((_, free)) => format!(
                "{:.4} (held at its bound; free fit {:.4} +- {:.4})",
                e.value - offset,
                free.value - offset,
                free.std_error
            ),
            None => format!("{:.4} +- {:.4}", e.value - offset, e.std_error),
        }
    }
}

/// Why a DOF could not be fitted. Each message names the DOF and what to change.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum IdentifyError {
    /// An option is out of range.
    #[error("fit option {name} = {value} is out of range ({expected})")]
    BadOption {
        name: &'static str,
        value: f64,
        expected: &'static str,
    },
    /// Too short a record.
    #[error("{dof}: {got} {what}, need at least {need}; record a longer run")]
    TooFewSamples {
        dof: &'static str,
        what: &'static str,
        got: usize,
        need: usize,
    },
    /// A NaN or infinite entry.
    #[error("{dof}: sample {index} has non-finite {field} = {value}")]
    NonFinite {
        dof: &'static str,
        index: usize,
        field: &'static str,
        value: f64,
    },
    /// Time stamps not strictly increasing.
    #[error("{dof}: time not increasing at sample {index} ({t_s} s after {prev_t_s} s)")]
    TimeNotIncreasing {
        dof: &'static str,
        index: usize,
        t_s: f64,
        prev_t_s: f64,
    },
    /// The vehicle hardly moved.
    #[error(
        "{dof}: {segment}velocity never exceeded {peak:.3} {unit} (window mean), need {need} \
         {unit}; raise the excitation amplitude"
    )]
    LowVelocity {
        dof: &'static str,
        /// "" for the training segment, "held-out " for the validation one.
        segment: &'static str,
        peak: f64,
        need: f64,
        unit: &'static str,
    },
    /// Regressor columns nearly collinear: force and velocity histories do not separate the
    /// parameters.
    #[error(
        "{dof}: regressor condition number {condition:.3e} exceeds {max:.1e}; excite with steps \
         or a multisine reaching both directions and several speeds, faster than the time \
         constant, or shorten window_s"
    )]
    IllConditioned {
        dof: &'static str,
        condition: f64,
        max: f64,
    },
    /// The mass is too uncertain: the excitation is too slow to show the inertia.
    #[error(
        "{dof}: m_eff = {m_eff:.4} +- {std_error:.4} {unit}, more than {max_percent} % uncertain; \
         excite faster than the time constant (steps, or a multisine up to about 0.5 Hz)"
    )]
    PoorlyDetermined {
        dof: &'static str,
        m_eff: f64,
        std_error: f64,
        max_percent: f64,
        unit: &'static str,
    },
    /// Fitted mass well below the rigid body's.
    #[error(
        "{dof}: the fitted mass (rigid + added) {m_eff:.4} +- {std_error:.4} {unit} is {percent:.0} % \
         below the rigid body's {rigid:.4}; check vehicle.mass_kg and inertia_kgm2, the thrusters' \
         max force (or the [ardusub] stick map) and the scale of the position sensor"
    )]
    BelowRigid {
        dof: &'static str,
        m_eff: f64,
        std_error: f64,
        rigid: f64,
        percent: f64,
        unit: &'static str,
    },
    /// Fitted mass not positive: the data do not follow the model.
    #[error(
        "{dof}: fitted mass {m_eff} {unit} is not positive; check the force sign and units, \
         and the time stamps"
    )]
    NegativeMass {
        dof: &'static str,
        m_eff: f64,
        unit: &'static str,
    },
    /// The fitted model blew up on the validation segment.
    #[error(
        "{dof}: the fitted model diverged in simulation at {t_s} s (d_lin {d_lin}, d_quad \
         {d_quad}); the fit is not trustworthy"
    )]
    ValidationDiverged {
        dof: &'static str,
        t_s: f64,
        d_lin: f64,
        d_quad: f64,
    },
    /// The fitted model does not predict the data it was not fitted on.
    #[error(
        "{dof}: the fitted model predicts the held-out velocity with R^2 {r2:.3}, need {need}; \
         the DOF is coupled to others in this record (move one DOF at a time, the others still) \
         or the thrust map is wrong"
    )]
    PoorPrediction {
        dof: &'static str,
        r2: f64,
        need: f64,
    },
}

/// Velocity unit of a DOF.
fn velocity_unit(dof: Dof) -> &'static str {
    if dof.is_angular() { "rad/s" } else { "m/s" }
}

/// Mass (inertia) unit of a DOF.
fn mass_unit(dof: Dof) -> &'static str {
    if dof.is_angular() { "kg m^2" } else { "kg" }
}

fn too_few(dof: &'static str, what: &'static str, got: usize, need: usize) -> IdentifyError {
    IdentifyError::TooFewSamples {
        dof,
        what,
        got,
        need,
    }
}

/// Options in range.
fn check_options(o: &FitOptions) -> Result<(), IdentifyError> {
    let bad = |name, value, expected| {
        Err(IdentifyError::BadOption {
            name,
            value,
            expected,
        })
    };
    if !(o.window_s > 0.0 && o.window_s.is_finite()) {
        return bad("window_s", o.window_s, "positive, finite");
    }
    if !(o.train_fraction > 0.0 && o.train_fraction < 1.0) {
        return bad("train_fraction", o.train_fraction, "between 0 and 1");
    }
    if o.max_step_s.is_nan() || o.max_step_s <= 0.0 {
        return bad("max_step_s", o.max_step_s, "positive");
    }
    if o.min_train_windows <= N_PARAMS {
        return bad(
            "min_train_windows",
            o.min_train_windows as f64,
            "more than 4",
        );
    }
    if o.min_validation_samples < 2 {
        return bad(
            "min_validation_samples",
            o.min_validation_samples as f64,
            "2 or more",
        );
    }
    if !(o.min_peak_velocity.is_finite() && o.min_peak_velocity >= 0.0) {
        return bad(
            "min_peak_velocity",
            o.min_peak_velocity,
            "finite, non-negative",
        );
    }
    if o.max_condition.is_nan() || o.max_condition < 1.0 {
        return bad("max_condition", o.max_condition, "1 or more");
    }
    let rel = o.max_mass_relative_std_error;
    if rel.is_nan() || rel <= 0.0 {
        return bad("max_mass_relative_std_error", rel, "positive");
    }
    if let Some(m) = o.rigid_mass
        && !(m > 0.0 && m.is_finite())
    {
        return bad("rigid_mass", m, "positive, finite");
    }
    if !(0.0..1.0).contains(&o.max_below_rigid) {
        return bad("max_below_rigid", o.max_below_rigid, "in [0, 1)");
    }
    Ok(())
}

/// Count, finiteness and strictly increasing time.
fn check_samples(
    dof: &'static str,
    samples: &[Sample],
    options: &FitOptions,
) -> Result<(), IdentifyError> {
    // Each window holds at least two samples.
    let need = 2 * options.min_train_windows + options.min_validation_samples;
    if samples.len() < need {
        return Err(too_few(dof, "samples", samples.len(), need));
    }
    for (index, s) in samples.iter().enumerate() {
        for (field, value) in [("t_s", s.t_s), ("velocity", s.velocity), ("force", s.force)] {
            if !value.is_finite() {
                return Err(IdentifyError::NonFinite {
                    dof,
                    index,
                    field,
                    value,
                });
            }
        }
    }
    for (i, pair) in samples.windows(2).enumerate() {
        if pair[1].t_s <= pair[0].t_s {
            return Err(IdentifyError::TimeNotIncreasing {
                dof,
                index: i + 1,
                t_s: pair[1].t_s,
                prev_t_s: pair[0].t_s,
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests;
