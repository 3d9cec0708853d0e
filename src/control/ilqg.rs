//! Integral LQG law (paper eq. 12-14, docs/interface.md: u = -K [x - x_ref; e]) and the plain
//! LQG baseline u = -K0 (x - x_ref) (paper eq. 11 with the setpoint subtracted).
//!
//! Both laws are pure: they map the body-aligned error and (for integral LQG) the body-aligned
//! integral e = int(ref - y) to tau. Ke is negative with this sign of e.

use nalgebra::{DMatrix, DVector};

use super::ControlError;

fn check_shape(
    what: &'static str,
    m: &DMatrix<f64>,
    rows: usize,
    cols: usize,
) -> Result<(), ControlError> {
    if m.nrows() != rows || m.ncols() != cols {
        return Err(ControlError::Shape {
            what,
            expected: (rows, cols),
            got: (m.nrows(), m.ncols()),
        });
    }
    if m.iter().any(|v| !v.is_finite()) {
        return Err(ControlError::NonFinite(what));
    }
    Ok(())
}

/// Integral LQG: u = -Kx (x - x_ref) - Ke e, e = int(ref - y) dt (paper eq. 14).
#[derive(Debug, Clone)]
pub struct IlqgLaw {
    kx: DMatrix<f64>,
    ke: DMatrix<f64>,
}

impl IlqgLaw {
    /// `kx` is n x 2n (columns [eta; nu]), `ke` n x n: the split of the design's K = [Kx Ke].
    pub fn new(kx: DMatrix<f64>, ke: DMatrix<f64>) -> Result<IlqgLaw, ControlError> {
        let n = ke.nrows();
        check_shape("Kx", &kx, n, 2 * n)?;
        check_shape("Ke", &ke, n, n)?;
        Ok(IlqgLaw { kx, ke })
    }

    /// Split a design's n x 3n K = [Kx Ke] (the `discrete.K` of `holdfast design --json`).
    pub fn from_augmented(k: &DMatrix<f64>) -> Result<IlqgLaw, ControlError> {
        let n = k.nrows();
        check_shape("K", k, n, 3 * n)?;
        IlqgLaw::new(
            k.columns(0, 2 * n).into_owned(),
            k.columns(2 * n, n).into_owned(),
        )
    }

    pub fn n(&self) -> usize {
        self.ke.nrows()
    }

    pub fn kx(&self) -> &DMatrix<f64> {
        &self.kx
    }

    pub fn ke(&self) -> &DMatrix<f64> {
        &self.ke
    }

    /// u = -Kx err - Ke e into `u` (n), with err = x - x_ref (2n) and e (n), both
    /// body-aligned. Lengths are the caller's to check (a wrong one panics).
    pub fn output(&self, err_body: &DVector<f64>, e_body: &DVector<f64>, u: &mut DVector<f64>) {
        super::ensure_len(u, self.n());
        u.gemv(-1.0, &self.kx, err_body, 0.0);
        u.gemv(-1.0, &self.ke, e_body, 1.0);
    }

    /// Bumpless entry: the e with -Kx err - Ke e = u, i.e. -Ke e = u + Kx err. None when Ke is
    /// singular (a DOF without integral weight); the caller then starts from e = 0.
    pub fn integral_for_output(
        &self,
        u: &DVector<f64>,
        err_body: &DVector<f64>,
    ) -> Option<DVector<f64>> {
        let rhs = -(u + &self.kx * err_body);
        let e = self.ke.clone().lu().solve(&rhs)?;
        e.iter().all(|v| v.is_finite()).then_some(e)
    }
}

/// Plain LQG: u = -K0 (x - x_ref), no integral action. A constant disturbance leaves an offset
/// (paper sec. 4.2: about 1 m in the paper's current).
#[derive(Debug, Clone)]
pub struct LqgLaw {
    k0: DMatrix<f64>,
}

impl LqgLaw {
    /// `k0` is n x 2n (the plain regulator's gain, columns [eta; nu]).
    pub fn new(k0: DMatrix<f64>) -> Result<LqgLaw, ControlError> {
        let n = k0.nrows();
        check_shape("K0", &k0, n, 2 * n)?;
        Ok(LqgLaw { k0 })
    }

    pub fn n(&self) -> usize {
        self.k0.nrows()
    }

    pub fn k0(&self) -> &DMatrix<f64> {
        &self.k0
    }

    /// u = -K0 err into `u` (n), err = x - x_ref body-aligned (2n).
    pub fn output(&self, err_body: &DVector<f64>, u: &mut DVector<f64>) {
        super::ensure_len(u, self.n());
        u.gemv(-1.0, &self.k0, err_body, 0.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::test_support::paper;

    #[test]
    fn ilqg_bumpless_solve_reproduces_the_output() {
        let law = IlqgLaw::new(paper::kx(), paper::ke()).unwrap();
        let err = DVector::from_vec(vec![0.3, -0.2, 0.1, 0.05, 0.0, -0.01]);
        let u = DVector::from_vec(vec![120.0, -40.0, 33.0]);
        let e = law.integral_for_output(&u, &err).unwrap();
        let mut out = DVector::zeros(3);
        law.output(&err, &e, &mut out);
        assert!((out - u).norm() < 1e-9);
    }

    #[test]
    fn ke_sign_pushes_against_a_positive_integral() {
        // e = int(ref - y) > 0 means the vehicle sat short of the setpoint: push forward.
        let law = IlqgLaw::new(paper::kx(), paper::ke()).unwrap();
        let mut u = DVector::zeros(3);
        law.output(
            &DVector::zeros(6),
            &DVector::from_vec(vec![1.0, 0.0, 0.0]),
            &mut u,
        );
        assert!(u[0] > 0.0);
    }

    #[test]
    fn shapes_are_checked() {
        assert!(IlqgLaw::new(DMatrix::zeros(3, 5), DMatrix::zeros(3, 3)).is_err());
        assert!(LqgLaw::new(DMatrix::zeros(3, 3)).is_err());
        let mut k = DMatrix::zeros(3, 9);
        k[(0, 0)] = f64::NAN;
        assert!(IlqgLaw::from_augmented(&k).is_err());
    }
}
