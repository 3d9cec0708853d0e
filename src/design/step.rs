//! Setpoint step responses of a design's discrete law on its linear discrete plant.

use nalgebra::DVector;
use serde::Serialize;

use super::DesignError;
use super::full::Design;

/// Setpoint step metrics of the discrete law on the linear discrete plant, exact state.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StepMetrics {
    /// Peak |tau| per DOF over the run (N or N m).
    pub peak_abs_tau: Vec<f64>,
    /// max(y / amplitude) - 1.
    pub overshoot_frac: f64,
    /// Time after which |y - amplitude| <= 2 % of |amplitude| (s).
    pub settling_2pct_s: f64,
}

/// Step of `amplitude` (m or rad) in DOF `dof_index` under u = -Kx (x - x_ref) - Ke e,
/// e+ = e + dt (ref - y), x+ = Ad x + Bd u (ilqg.py `step_response_discrete`, form "error").
pub fn step_response(
    design: &Design,
    dof_index: usize,
    amplitude: f64,
    duration_s: f64,
) -> Result<StepMetrics, DesignError> {
    let n = design.n_dof();
    if dof_index >= n {
        return Err(DesignError::StepInput {
            what: "dof_index",
            value: dof_index as f64,
        });
    }
    if !(amplitude.is_finite() && amplitude != 0.0) {
        return Err(DesignError::StepInput {
            what: "amplitude",
            value: amplitude,
        });
    }
    let dt = design.dt_s;
    let steps_f = (duration_s / dt).round();
    if !(steps_f.is_finite() && (1.0..=1e8).contains(&steps_f)) {
        return Err(DesignError::StepInput {
            what: "duration_s",
            value: duration_s,
        });
    }
    let steps = steps_f as usize;
    let (ad, bd) = design.discrete_plant();
    let (kx, ke) = design.discrete_gains();
    let nx = 2 * n;
    let mut xref = DVector::zeros(nx);
    xref[dof_index] = amplitude;
    let mut x = DVector::zeros(nx);
    let mut e = DVector::zeros(n);
    let mut peak = vec![0.0f64; n];
    let mut ymax = f64::NEG_INFINITY;
    let mut last_out: Option<usize> = None;
    let mut u = DVector::zeros(n);
    let mut xn = DVector::zeros(nx);
    for k in 0..steps {
        let dx = &x - &xref;
        u.gemv(-1.0, &kx, &dx, 0.0);
        u.gemv(-1.0, &ke, &e, 1.0);
        for (p, ui) in peak.iter_mut().zip(u.iter()) {
            *p = p.max(ui.abs());
        }
        let y = x[dof_index];
        ymax = ymax.max(y / amplitude);
        if (y - amplitude).abs() > 0.02 * amplitude.abs() {
            last_out = Some(k);
        }
        for i in 0..n {
            let r = if i == dof_index { amplitude } else { 0.0 };
            e[i] += dt * (r - x[i]);
        }
        xn.gemv(1.0, &ad, &x, 0.0);
        xn.gemv(1.0, &bd, &u, 1.0);
        std::mem::swap(&mut x, &mut xn);
    }
    Ok(StepMetrics {
        peak_abs_tau: peak,
        overshoot_frac: ymax - 1.0,
        settling_2pct_s: last_out.map_or(0.0, |k| (k + 1) as f64 * dt),
    })
}
