//! The design at a station-keeping operating point: a constant current and the held heading
//! (docs/theory.md, "Design at the operating point").
//!
//! The linear model is the truth model's linearization about nu = 0, psi = psi0 in that
//! current ([`super::linearize`]), in deviations: x = [eta - eta_op; nu] with
//! eta_op = [.., psi0] and u = tau - tau_op, where tau_op = -f0 is the force that cancels
//! the current's at the operating point. D = -df/dnu (coupled, non-symmetric: the Munk terms)
//! and K = -df/dpsi in the yaw column, on the controlled DOFs. Everything of the design
//! (integral LQR, Kalman filter, predicted RMS) is on that one model; at run time the filter
//! predicts with the heading deviation psi - psi0 and tau - tau_op, and the model-based laws
//! add tau_op as feed-forward (src/estimator, src/control).

use nalgebra::{DMatrix, DVector, Vector3};
use serde::Serialize;

use super::linearize::linearize_hydro;
use super::{Design, DesignError, design_full, spec_for_config};
use crate::config::{Config, Dof};

/// Where a design is made: the current and the heading held.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct OperatingPoint {
    /// Current speed, m/s (>= 0).
    pub current_speed_mps: f64,
    /// Direction the current flows toward, rad from north (NED).
    pub current_toward_rad: f64,
    /// The heading held, rad (NED).
    pub heading_rad: f64,
}

impl OperatingPoint {
    /// No current, holding `heading_rad`: the design equals the still-water one.
    pub fn still_water(heading_rad: f64) -> OperatingPoint {
        OperatingPoint {
            current_speed_mps: 0.0,
            current_toward_rad: 0.0,
            heading_rad,
        }
    }

    /// The current's velocity, NED, m/s.
    pub fn current_ned_mps(&self) -> Vector3<f64> {
        let (s, c) = self.current_toward_rad.sin_cos();
        Vector3::new(self.current_speed_mps * c, self.current_speed_mps * s, 0.0)
    }

    fn check(&self) -> Result<(), DesignError> {
        let bad = |what: &'static str, value: f64| DesignError::OperatingPoint { what, value };
        let u = self.current_speed_mps;
        if !(u.is_finite() && u >= 0.0) {
            return Err(bad("current speed (m/s, finite and >= 0)", u));
        }
        if !self.current_toward_rad.is_finite() {
            return Err(bad(
                "current direction (rad, finite)",
                self.current_toward_rad,
            ));
        }
        if !self.heading_rad.is_finite() {
            return Err(bad("heading (rad, finite)", self.heading_rad));
        }
        Ok(())
    }
}

/// The linear model of the controlled DOFs at `op`: (D, K, tau_op), in `dofs` order.
pub(crate) fn model_at(
    config: &Config,
    op: &OperatingPoint,
) -> (DMatrix<f64>, DMatrix<f64>, DVector<f64>) {
    let lin = linearize_hydro(&config.vehicle, &op.current_ned_mps(), op.heading_rad);
    let dofs = &config.controller.dofs;
    let n = dofs.len();
    let d = DMatrix::from_fn(n, n, |i, j| {
        -lin.d_force_d_nu[(dofs[i].index(), dofs[j].index())]
    });
    let mut k = DMatrix::zeros(n, n);
    if let Some(iy) = dofs.iter().position(|&x| x == Dof::Yaw) {
        for (i, dof) in dofs.iter().enumerate() {
            k[(i, iy)] = -lin.d_force_d_psi[dof.index()];
        }
    }
    let tau_op = DVector::from_fn(n, |i, _| -lin.force[dofs[i].index()]);
    (d, k, tau_op)
}

/// The full integral-LQG design of `config` at the operating point `op` (module docs). With
/// zero current it has the numbers of [`super::for_config`]. A bad `op` (negative or
/// non-finite speed, non-finite angle) or a failed solve is an error.
pub fn for_operating_point(config: &Config, op: &OperatingPoint) -> Result<Design, DesignError> {
    op.check()?;
    let (d, k, tau_op) = model_at(config, op);
    let mut spec = spec_for_config(config);
    spec.d = d;
    spec.k = k;
    let mut design = design_full(&spec)?;
    design.plant.tau_op = tau_op;
    design.operating_point = Some(*op);
    Ok(design)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::design::for_config;

    fn config() -> Config {
        Config::builtin_default().expect("the built-in configuration")
    }

    /// The design's numbers with the operating point cleared.
    fn numbers(d: &Design) -> Design {
        Design {
            operating_point: None,
            ..d.clone()
        }
    }

    #[test]
    fn zero_current_is_the_still_water_design() {
        let c = config();
        let still = for_config(&c).expect("still-water design");
        assert_eq!(still.operating_point, None);
        for &psi in &[0.0, 0.7, -3.0] {
            let op = OperatingPoint::still_water(psi);
            let d = for_operating_point(&c, &op).expect("design in still water");
            assert_eq!(d.operating_point, Some(op));
            assert_eq!(numbers(&d), still, "heading {psi}");
        }
    }

    #[test]
    fn head_current_stiffens_the_yaw_gain_past_the_munk_spring() {
        let c = config();
        let op = OperatingPoint {
            current_speed_mps: 0.5,
            current_toward_rad: std::f64::consts::PI,
            heading_rad: 0.0,
        };
        let d = for_operating_point(&c, &op).expect("design in a head current");
        // The plant's yaw stiffness is the negative Munk spring.
        let k_yaw = d.plant.k[(2, 2)];
        assert!((k_yaw + 322.6).abs() < 0.1, "K yaw {k_yaw}");
        // A head current: drag pushes aft, so tau_op pushes forward; no side force or moment.
        assert!(d.plant.tau_op[0] > 0.0 && d.plant.tau_op[1].abs() < 1e-9);
        assert!(d.plant.tau_op[2].abs() < 1e-9);
        // The loop gain on heading (regulator plus stiffness) is a restoring spring again.
        let kp_yaw = d.continuous.k[(2, 2)];
        let still = for_config(&c).expect("still-water design").continuous.k[(2, 2)];
        assert!(kp_yaw + k_yaw > 0.0, "Kp {kp_yaw} + K {k_yaw}");
        assert!(kp_yaw > still + 300.0, "Kp {kp_yaw} vs still water {still}");
        // Every pole of both closed loops inside the unit circle.
        for p in d
            .discrete
            .poles_regulator
            .iter()
            .chain(&d.discrete.poles_estimator)
        {
            assert!(p[0].hypot(p[1]) < 1.0, "pole {p:?}");
        }
        assert!(d.predicted.rms_heading_rad.is_some_and(|r| r < 0.1));
    }

    #[test]
    fn bad_operating_points_are_errors_naming_the_value() {
        let c = config();
        for (op, needle) in [
            (
                OperatingPoint {
                    current_speed_mps: -0.1,
                    ..OperatingPoint::still_water(0.0)
                },
                "current speed",
            ),
            (
                OperatingPoint {
                    current_speed_mps: f64::NAN,
                    ..OperatingPoint::still_water(0.0)
                },
                "current speed",
            ),
            (
                OperatingPoint {
                    current_toward_rad: f64::INFINITY,
                    ..OperatingPoint::still_water(0.0)
                },
                "current direction",
            ),
            (OperatingPoint::still_water(f64::NAN), "heading"),
        ] {
            let e = for_operating_point(&c, &op).expect_err("a bad operating point");
            assert!(e.to_string().contains(needle), "{e}");
        }
    }
}
