//! PID baseline (paper eq. 5-6) per DOF on the same body-aligned errors as the LQG laws:
//! P on the estimate's position error, D on the estimate's velocity error (reference velocity
//! minus estimated velocity, so no derivative kick on setpoint steps), I on the integral of
//! the *measured* error e = int(ref - y) dt.

use nalgebra::DVector;

use super::ControlError;

/// u_i = Kp_i (ref_i - eta_i) + Kd_i (nu_ref_i - nu_i) + Ki_i e_i (paper eq. 6).
#[derive(Debug, Clone)]
pub struct PidLaw {
    kp: DVector<f64>,
    ki: DVector<f64>,
    kd: DVector<f64>,
}

impl PidLaw {
    /// Gains per DOF in the order of `dofs`, each finite and >= 0, all of length n.
    pub fn new(kp: &[f64], ki: &[f64], kd: &[f64]) -> Result<PidLaw, ControlError> {
        let n = kp.len();
        for (what, g) in [("pid.kp", kp), ("pid.ki", ki), ("pid.kd", kd)] {
            if g.len() != n {
                return Err(ControlError::Shape {
                    what,
                    expected: (n, 1),
                    got: (g.len(), 1),
                });
            }
            if g.iter().any(|v| !v.is_finite() || *v < 0.0) {
                return Err(ControlError::NonFinite(what));
            }
        }
        Ok(PidLaw {
            kp: DVector::from_column_slice(kp),
            ki: DVector::from_column_slice(ki),
            kd: DVector::from_column_slice(kd),
        })
    }

    pub fn n(&self) -> usize {
        self.kp.len()
    }

    /// u into `u` (n) from err = x - x_ref (2n, body-aligned) and e = int(ref - y) (n,
    /// body-aligned).
    pub fn output(&self, err_body: &DVector<f64>, e_body: &DVector<f64>, u: &mut DVector<f64>) {
        let n = self.n();
        super::ensure_len(u, n);
        let err = err_body.as_slice();
        self.terms(u.as_mut_slice(), &err[..n], &err[n..], e_body.as_slice());
    }

    /// u_i = -Kp_i err_eta_i - Kd_i err_nu_i + Ki_i e_i.
    fn terms(&self, u: &mut [f64], eta: &[f64], nu: &[f64], e: &[f64]) {
        let (kp, ki, kd) = (self.kp.as_slice(), self.ki.as_slice(), self.kd.as_slice());
        for (i, ui) in u.iter_mut().enumerate() {
            *ui = -kp[i] * eta[i] - kd[i] * nu[i] + ki[i] * e[i];
        }
    }

    /// Bumpless entry: e_i = (u_i - P_i - D_i) / Ki_i. A DOF with Ki_i = 0 has no integral
    /// state to absorb the difference and starts at e_i = 0 (its output may jump).
    pub fn integral_for_output(&self, u: &DVector<f64>, err_body: &DVector<f64>) -> DVector<f64> {
        let n = self.n();
        DVector::from_fn(n, |i, _| {
            if self.ki[i] > 0.0 {
                let pd = -self.kp[i] * err_body[i] - self.kd[i] * err_body[n + i];
                (u[i] - pd) / self.ki[i]
            } else {
                0.0
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pid_terms_and_bumpless_solve() {
        let pid = PidLaw::new(
            &[300.0, 300.0, 200.0],
            &[20.0, 20.0, 10.0],
            &[900.0, 1300.0, 400.0],
        )
        .unwrap();
        // 1 m short of the setpoint in x, moving at 0.1 m/s toward it.
        let err = DVector::from_vec(vec![-1.0, 0.0, 0.0, -0.1, 0.0, 0.0]);
        let mut u = DVector::zeros(3);
        pid.output(&err, &DVector::from_vec(vec![0.5, 0.0, 0.0]), &mut u);
        assert!((u[0] - (300.0 + 90.0 + 10.0)).abs() < 1e-9);
        let want = DVector::from_vec(vec![-50.0, 10.0, 7.0]);
        let e = pid.integral_for_output(&want, &err);
        pid.output(&err, &e, &mut u);
        assert!((u - want).norm() < 1e-9);
        assert!(PidLaw::new(&[1.0], &[1.0, 2.0], &[1.0]).is_err());
        assert!(PidLaw::new(&[-1.0], &[1.0], &[1.0]).is_err());
    }
}
