//! Config -> the controller design: picks the controlled DOFs' rows of M and D (paper eq. 3)
//! and the weights of eq. 13 out of the validated configuration, and runs the design core.

use nalgebra::{DMatrix, DVector};

use super::{Design, DesignError, DesignSpec, design_full};
use crate::config::Config;

/// The design inputs a configuration describes.
pub fn spec_for_config(config: &Config) -> DesignSpec {
    let c = &config.controller;
    DesignSpec {
        dofs: c.dofs.clone(),
        m: config.vehicle.mass_matrix_of(&c.dofs),
        d: config.vehicle.damping_of(&c.dofs),
        k: DMatrix::zeros(c.dofs.len(), c.dofs.len()),
        q: c.q_matrix(),
        qe: c.qe_matrix(),
        r: c.r_matrix(),
        disturbance_std: DVector::from_vec(config.estimator.process_noise_std.clone()),
        measurement_std: DVector::from_vec(config.estimator.measurement_noise_std.clone()),
        dt_s: c.dt_s(),
    }
}

/// Runs the full design (CARE, DARE, both Kalman filters, Lyapunov) for a configuration.
pub fn for_config(config: &Config) -> Result<Design, DesignError> {
    design_full(&spec_for_config(config))
}
