//! Integral LQG law (paper eq. 12-14, interface contract u = -K [x - x_ref; e]) and the plain
//! LQG baseline u = -K0 (x - x_ref) (paper eq. 11 with the setpoint subtracted).
//!
//! Both laws are pure: they map the body-aligned error and (for integral LQG) the body-aligned
//! integral e = int(ref - y) to tau. Ke is negative with this sign of e (REPORT sec. 6, 10.2).

use nalgebra::{DMatrix, DVector};

use super::ControlError;
use crate::fixed::{arr, arr_mut, by_dofs, cols};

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
        let (err, e, u) = (err_body.as_slice(), e_body.as_slice(), u.as_mut_slice());
        by_dofs!(self.n(), ilqg_output(self, err, e, u));
    }

    /// [`output`](Self::output) for n = N, M = 2N. The numbers of nalgebra's
    /// `u.gemv(-1, Kx, err, 0)` then `u.gemv(-1, Ke, e, 1)`: column by column,
    /// u <- (-K[:, j]) x_j + u, which is u - K[:, j] x_j exactly (IEEE negation commutes
    /// with the product and a - b is a + (-b)).
    pub(super) fn output_fixed<const N: usize, const M: usize>(
        &self,
        err: &[f64; M],
        e: &[f64; N],
    ) -> [f64; N] {
        let mut u = neg_mul_first(cols::<N, M>(self.kx.as_slice()), err);
        sub_mul_cols(&mut u, cols::<N, N>(self.ke.as_slice()), e);
        u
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
/// (paper sec. 4.2, REPORT sec. 7: about 1 m in the paper's current).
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
        let (err, u) = (err_body.as_slice(), u.as_mut_slice());
        by_dofs!(self.n(), lqg_output(self, err, u));
    }

    /// [`output`](Self::output) for n = N, M = 2N: the numbers of `u.gemv(-1, K0, err, 0)`
    /// (see [`IlqgLaw::output_fixed`]).
    pub(super) fn output_fixed<const N: usize, const M: usize>(&self, err: &[f64; M]) -> [f64; N] {
        neg_mul_first(cols::<N, M>(self.k0.as_slice()), err)
    }
}

fn ilqg_output<const N: usize, const M: usize>(
    law: &IlqgLaw,
    err: &[f64],
    e: &[f64],
    u: &mut [f64],
) {
    *arr_mut::<N>(u) = law.output_fixed::<N, M>(arr(err), arr(e));
}

fn lqg_output<const N: usize, const M: usize>(law: &LqgLaw, err: &[f64], u: &mut [f64]) {
    *arr_mut::<N>(u) = law.output_fixed::<N, M>(arr(err));
}

/// -K x for K given by its columns: u = (-K[:, 0]) x_0 (gemv with beta = 0), then the other
/// columns as in [`sub_mul_cols`].
fn neg_mul_first<const N: usize, const C: usize>(k: &[[f64; N]; C], x: &[f64; C]) -> [f64; N] {
    let mut u = [0.0; N];
    if let (Some(k0), Some(&x0)) = (k.first(), x.first()) {
        for (ui, &kij) in u.iter_mut().zip(k0) {
            *ui = -(kij * x0);
        }
        sub_mul_cols(&mut u, &k[1..], &x[1..]);
    }
    u
}

/// u <- u - K[:, j] x_j for each column j in order (gemv's axpys with alpha = -1, beta = 1).
fn sub_mul_cols<const N: usize>(u: &mut [f64; N], k: &[[f64; N]], x: &[f64]) {
    for (kc, &xj) in k.iter().zip(x) {
        for (ui, &kij) in u.iter_mut().zip(kc) {
            *ui -= kij * xj;
        }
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
    fn outputs_are_the_numbers_of_nalgebras_gemv() {
        // deterministic entries with exact zeros and both signs, n = 1..=6
        let mut state = 0x2545_f491_4f6c_dd1d_u64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let u = (state >> 11) as f64 / (1u64 << 53) as f64;
            if u < 0.15 { 0.0 } else { (u - 0.5) * 2e3 }
        };
        for n in 1..=6 {
            for _ in 0..50 {
                let kx = DMatrix::from_fn(n, 2 * n, |_, _| next());
                let ke = DMatrix::from_fn(n, n, |_, _| next());
                let err = DVector::from_fn(2 * n, |_, _| next());
                let e = DVector::from_fn(n, |_, _| next());
                let mut want = DVector::zeros(n);
                want.gemv(-1.0, &kx, &err, 0.0);
                let want_lqg = want.clone();
                want.gemv(-1.0, &ke, &e, 1.0);
                let mut got = DVector::zeros(n);
                IlqgLaw::new(kx.clone(), ke)
                    .unwrap()
                    .output(&err, &e, &mut got);
                let bits = |v: &DVector<f64>| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&got), bits(&want), "integral LQG, n = {n}");
                LqgLaw::new(kx).unwrap().output(&err, &mut got);
                assert_eq!(bits(&got), bits(&want_lqg), "plain LQG, n = {n}");
            }
        }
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
