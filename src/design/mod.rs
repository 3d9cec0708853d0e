//! Controller design: Riccati equations (CARE/DARE by structured doubling), LQR and Kalman
//! gains with python-control's names and meanings, Lyapunov equations, and the full
//! integral-LQG design behind `holdfast design` (paper eq. 9-15).
//!
//! | item | what |
//! |---|---|
//! | [`care`], [`dare`] | stabilizing Riccati solutions, residual- and stability-checked |
//! | [`lqr`], [`dlqr`], [`lqe`], [`dlqe`] | regulator and Kalman gains (filters by duality) |
//! | [`lyap`], [`dlyap`] | Lyapunov equations of stable matrices |
//! | [`design_full`] | [`DesignSpec`] -> [`Design`] (serializes to the `--json` object) |
//! | [`step_response`] | setpoint step metrics of the discrete law |
//!
//! One path for every vehicle: the solvers take any coupling between DOFs (nalgebra's
//! LU, Cholesky, Schur and matrix exponential under the structured doubling of `riccati` and
//! the Smith iteration of `lyapunov`).

mod from_config;
mod full;
mod gains;
pub mod json;
mod linalg;
mod lyapunov;
mod operating_point;
mod riccati;
mod step;

#[cfg(test)]
mod tests;

use thiserror::Error;

pub use from_config::{for_config, spec_for_config};
pub use full::{
    ContinuousDesign, Design, DesignExtra, DesignSpec, DiscreteDesign, Plant, Predicted,
    RmsPrediction, Weights, design_full,
};
pub use gains::{Dlqe, Dlqr, Lqe, Lqr, dlqe, dlqr, lqe, lqr};
pub use linalg::poles_list;
pub use lyapunov::{LYAPUNOV_RESIDUAL_TOL, LyapunovError, dlyap, lyap};
pub use operating_point::{OperatingPoint, for_operating_point};
pub use riccati::{RICCATI_RESIDUAL_TOL, RiccatiError, RiccatiSolution, care, dare};
pub use step::{StepMetrics, step_response};

use crate::model::ModelError;

/// Why a full design failed; `stage` names the solve.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum DesignError {
    /// The model or an input matrix/vector failed a check.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// No controlled DOF.
    #[error("no controlled DOF")]
    NoDofs,
    /// A DOF listed twice.
    #[error("DOF {dof} listed twice")]
    DuplicateDof { dof: &'static str },
    /// A Riccati solve failed.
    #[error("{stage}: {source}")]
    Riccati {
        stage: &'static str,
        #[source]
        source: RiccatiError,
    },
    /// A Lyapunov solve failed.
    #[error("{stage}: {source}")]
    Lyapunov {
        stage: &'static str,
        #[source]
        source: LyapunovError,
    },
    /// A bad argument to `step_response`.
    #[error("step response: bad {what} = {value}")]
    StepInput { what: &'static str, value: f64 },
}
