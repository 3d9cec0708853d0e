//! Config -> the controller design: picks the controlled DOFs' rows of M and D (paper eq. 3)
//! and the weights of eq. 13 out of the validated configuration, and runs the design core.

use nalgebra::DVector;

use crate::config::Config;
use crate::design::{Design, DesignError, DesignSpec, design_full};

/// The design inputs a configuration describes.
pub fn design_spec(config: &Config) -> DesignSpec {
    let c = &config.controller;
    DesignSpec {
        dofs: c.dofs.clone(),
        m: config.vehicle.mass_matrix_of(&c.dofs),
        d: config.vehicle.damping_of(&c.dofs),
        q: c.q_matrix(),
        qe: c.qe_matrix(),
        r: c.r_matrix(),
        disturbance_std: DVector::from_vec(config.estimator.process_noise_std.clone()),
        measurement_std: DVector::from_vec(config.estimator.measurement_noise_std.clone()),
        dt_s: c.dt_s(),
    }
}

/// Runs the full design (CARE, DARE, both Kalman filters, Lyapunov) for a configuration.
pub fn design(config: &Config) -> Result<Design, DesignError> {
    design_full(&design_spec(config))
}
