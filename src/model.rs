//! Nominal linear model of the controlled DOFs (paper eq. 3-4), the integral augmentation
//! (eq. 12), and exact discretization: zero-order hold and Van Loan's integral, both through
//! nalgebra's matrix exponential.
//!
//! State x = [eta; nu] (n positions/angles, then n velocities), input u = tau (n forces and
//! moments), output y = eta. The number of DOFs n is not fixed. In still water (paper eq. 3)
//! M nu_dot = tau - D nu; about an operating point in a current
//! ([`crate::design::OperatingPoint`]) the model is in deviations from it and gains a
//! stiffness, M nu_dot = tau - D nu - K eta, with a general (non-symmetric, possibly
//! indefinite) D and K (docs/theory.md, "Design at the operating point").

use nalgebra::{Cholesky, DMatrix, DVector, Dyn, SymmetricEigen};
use thiserror::Error;

/// A failed check on an input matrix: which matrix, which check, the offending value.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum MatrixError {
    /// Wrong dimensions.
    #[error("{name}: expected {expected_rows}x{expected_cols}, got {rows}x{cols}")]
    Shape {
        name: &'static str,
        expected_rows: usize,
        expected_cols: usize,
        rows: usize,
        cols: usize,
    },
    /// A NaN or infinite entry.
    #[error("{name}: non-finite entry {value} at ({row}, {col})")]
    NonFinite {
        name: &'static str,
        row: usize,
        col: usize,
        value: f64,
    },
    /// Not symmetric to working precision.
    #[error("{name}: not symmetric, ||X - X^T||_F / ||X||_F = {relative_asymmetry:e}")]
    NotSymmetric {
        name: &'static str,
        relative_asymmetry: f64,
    },
    /// Symmetric but not positive definite.
    #[error("{name}: not positive definite, smallest eigenvalue {min_eigenvalue:e}")]
    NotPositiveDefinite {
        name: &'static str,
        min_eigenvalue: f64,
    },
    /// Symmetric but with a clearly negative eigenvalue.
    #[error("{name}: not positive semidefinite, smallest eigenvalue {min_eigenvalue:e}")]
    NotPositiveSemidefinite {
        name: &'static str,
        min_eigenvalue: f64,
    },
    /// A matrix that must be inverted is singular to working precision.
    #[error("{name}: singular to working precision")]
    Singular { name: &'static str },
}

/// Errors building or discretizing the linear model.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ModelError {
    /// An input matrix failed a check.
    #[error(transparent)]
    Matrix(#[from] MatrixError),
    /// The sample period is not a positive finite number.
    #[error("dt_s must be positive and finite, got {dt_s}")]
    NonPositiveStep { dt_s: f64 },
    /// A vector had the wrong length.
    #[error("{name}: expected length {expected}, got {len}")]
    Length {
        name: &'static str,
        expected: usize,
        len: usize,
    },
    /// A standard deviation was negative or non-finite.
    #[error("{name}[{index}] = {value} is not a finite non-negative standard deviation")]
    BadStd {
        name: &'static str,
        index: usize,
        value: f64,
    },
}

/// Relative tolerance for the symmetry check of weight and inertia matrices.
const SYMMETRY_TOL: f64 = 1e-10;
/// Relative tolerance for "positive semidefinite": smallest eigenvalue >= -tol ||X||_F.
const PSD_TOL: f64 = 1e-10;

pub(crate) fn check_shape(
    name: &'static str,
    x: &DMatrix<f64>,
    rows: usize,
    cols: usize,
) -> Result<(), MatrixError> {
    if x.nrows() != rows || x.ncols() != cols {
        return Err(MatrixError::Shape {
            name,
            expected_rows: rows,
            expected_cols: cols,
            rows: x.nrows(),
            cols: x.ncols(),
        });
    }
    Ok(())
}

pub(crate) fn check_finite(name: &'static str, x: &DMatrix<f64>) -> Result<(), MatrixError> {
    for c in 0..x.ncols() {
        for r in 0..x.nrows() {
            let v = x[(r, c)];
            if !v.is_finite() {
                return Err(MatrixError::NonFinite {
                    name,
                    row: r,
                    col: c,
                    value: v,
                });
            }
        }
    }
    Ok(())
}

/// Square `n x n`, finite.
pub(crate) fn check_square(
    name: &'static str,
    x: &DMatrix<f64>,
    n: usize,
) -> Result<(), MatrixError> {
    check_shape(name, x, n, n)?;
    check_finite(name, x)
}

pub(crate) fn check_symmetric(name: &'static str, x: &DMatrix<f64>) -> Result<(), MatrixError> {
    let norm = x.norm();
    let mut asym = 0.0;
    for c in 0..x.ncols() {
        for r in 0..c {
            let d = x[(r, c)] - x[(c, r)];
            asym += 2.0 * d * d;
        }
    }
    let rel = if norm > 0.0 { asym.sqrt() / norm } else { 0.0 };
    if rel > SYMMETRY_TOL {
        return Err(MatrixError::NotSymmetric {
            name,
            relative_asymmetry: rel,
        });
    }
    Ok(())
}

fn min_eigenvalue(x: &DMatrix<f64>) -> f64 {
    SymmetricEigen::new(x.clone())
        .eigenvalues
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min)
}

/// Symmetric positive definite (Cholesky succeeds); returns the factor.
pub(crate) fn check_spd(
    name: &'static str,
    x: &DMatrix<f64>,
    n: usize,
) -> Result<Cholesky<f64, Dyn>, MatrixError> {
    check_square(name, x, n)?;
    check_symmetric(name, x)?;
    Cholesky::new(x.clone()).ok_or_else(|| MatrixError::NotPositiveDefinite {
        name,
        min_eigenvalue: min_eigenvalue(x),
    })
}

/// Symmetric positive semidefinite: smallest eigenvalue >= -1e-10 ||X||_F. The fast path is a
/// Cholesky factorization of X + 1e-10 ||X||_F I; the eigenvalues are computed only if it fails.
pub(crate) fn check_psd(name: &'static str, x: &DMatrix<f64>, n: usize) -> Result<(), MatrixError> {
    check_square(name, x, n)?;
    check_symmetric(name, x)?;
    let norm = x.norm();
    if norm == 0.0 {
        return Ok(());
    }
    let mut shifted = x.clone();
    for i in 0..n {
        shifted[(i, i)] += PSD_TOL * norm;
    }
    if Cholesky::new(shifted).is_some() {
        return Ok(());
    }
    let lmin = min_eigenvalue(x);
    if lmin < -PSD_TOL * norm {
        return Err(MatrixError::NotPositiveSemidefinite {
            name,
            min_eigenvalue: lmin,
        });
    }
    Ok(())
}

/// Continuous linear model of paper eq. 3-4: x_dot = A x + B u + Bw w, y = C x.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearModel {
    /// Number of controlled DOFs n (state dimension 2n).
    pub n: usize,
    /// Rigid-body plus added-mass inertia M (n x n).
    pub m: DMatrix<f64>,
    /// Linear damping D (n x n): symmetric PSD in still water, general at an operating point.
    pub d: DMatrix<f64>,
    /// Stiffness K (n x n): zero in still water; at an operating point the force of the
    /// current changing with the heading (a column at the yaw DOF).
    pub k: DMatrix<f64>,
    /// A = [[0, I], [-M^-1 K, -M^-1 D]] (2n x 2n).
    pub a: DMatrix<f64>,
    /// B = [[0], [M^-1]] (2n x n).
    pub b: DMatrix<f64>,
    /// C = [I, 0] (n x 2n).
    pub c: DMatrix<f64>,
    /// Bw = B diag(disturbance_std) (2n x n): the disturbance is a force entering where tau
    /// does, w of unit variance per control step.
    pub bw: DMatrix<f64>,
}

impl LinearModel {
    /// Builds eq. 3-4 from M (symmetric positive definite), D (symmetric positive
    /// semidefinite) and the per-DOF disturbance standard deviation (N or N m); K = 0.
    pub fn new(
        m: &DMatrix<f64>,
        d: &DMatrix<f64>,
        disturbance_std: &DVector<f64>,
    ) -> Result<Self, ModelError> {
        let n = m.nrows();
        check_spd("M", m, n)?;
        check_psd("D", d, n)?;
        Self::with_stiffness(m, d, &DMatrix::zeros(n, n), disturbance_std)
    }

    /// The model about an operating point: M symmetric positive definite, D and K any finite
    /// n x n matrices (the linearization of the current's force need not be symmetric nor
    /// dissipative; whether a design exists is for the Riccati solvers to say).
    pub fn with_stiffness(
        m: &DMatrix<f64>,
        d: &DMatrix<f64>,
        k: &DMatrix<f64>,
        disturbance_std: &DVector<f64>,
    ) -> Result<Self, ModelError> {
        let n = m.nrows();
        let chol = check_spd("M", m, n)?;
        check_square("D", d, n)?;
        check_square("K", k, n)?;
        if disturbance_std.len() != n {
            return Err(ModelError::Length {
                name: "disturbance_std",
                expected: n,
                len: disturbance_std.len(),
            });
        }
        for (i, &s) in disturbance_std.iter().enumerate() {
            if !(s.is_finite() && s >= 0.0) {
                return Err(ModelError::BadStd {
                    name: "disturbance_std",
                    index: i,
                    value: s,
                });
            }
        }
        let m_inv = chol.inverse();
        let m_inv_d = chol.solve(d);
        let m_inv_k = chol.solve(k);
        let mut a = DMatrix::zeros(2 * n, 2 * n);
        let mut b = DMatrix::zeros(2 * n, n);
        let mut c = DMatrix::zeros(n, 2 * n);
        for i in 0..n {
            a[(i, n + i)] = 1.0;
            c[(i, i)] = 1.0;
        }
        a.view_mut((n, 0), (n, n)).copy_from(&(-m_inv_k));
        a.view_mut((n, n), (n, n)).copy_from(&(-m_inv_d));
        b.view_mut((n, 0), (n, n)).copy_from(&m_inv);
        let mut bw = b.clone();
        for (j, &s) in disturbance_std.iter().enumerate() {
            bw.column_mut(j).scale_mut(s);
        }
        Ok(Self {
            n,
            m: m.clone(),
            d: d.clone(),
            k: k.clone(),
            a,
            b,
            c,
            bw,
        })
    }
}

/// Integral augmentation of paper eq. 12 (e_dot = ref - y).
#[derive(Debug, Clone, PartialEq)]
pub struct Augmented {
    /// A_aug = [[A, 0], [-C, 0]].
    pub a_aug: DMatrix<f64>,
    /// B_aug = [[B], [0]].
    pub b_aug: DMatrix<f64>,
}

/// Paper eq. 12: A_aug = [[A, 0], [-C, 0]], B_aug = [[B], [0]] with e = integral of (ref - y).
pub fn augment_integral(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    c: &DMatrix<f64>,
) -> Result<Augmented, MatrixError> {
    let nx = a.nrows();
    check_square("A", a, nx)?;
    check_shape("B", b, nx, b.ncols())?;
    check_finite("B", b)?;
    let p = c.nrows();
    check_shape("C", c, p, nx)?;
    check_finite("C", c)?;
    let mut a_aug = DMatrix::zeros(nx + p, nx + p);
    a_aug.view_mut((0, 0), (nx, nx)).copy_from(a);
    a_aug.view_mut((nx, 0), (p, nx)).copy_from(&(-c));
    let mut b_aug = DMatrix::zeros(nx + p, b.ncols());
    b_aug.view_mut((0, 0), (nx, b.ncols())).copy_from(b);
    Ok(Augmented { a_aug, b_aug })
}

/// A zero-order-hold discretization x_{k+1} = Ad x_k + Bd u_k.
#[derive(Debug, Clone, PartialEq)]
pub struct Zoh {
    /// Ad = e^{A dt}.
    pub ad: DMatrix<f64>,
    /// Bd = int_0^dt e^{A s} ds B.
    pub bd: DMatrix<f64>,
}

fn check_dt(dt_s: f64) -> Result<(), ModelError> {
    if !(dt_s.is_finite() && dt_s > 0.0) {
        return Err(ModelError::NonPositiveStep { dt_s });
    }
    Ok(())
}

/// Exact ZOH: expm([[A, B], [0, 0]] dt) = [[Ad, Bd], [0, I]].
pub fn zoh(a: &DMatrix<f64>, b: &DMatrix<f64>, dt_s: f64) -> Result<Zoh, ModelError> {
    check_dt(dt_s)?;
    let n = a.nrows();
    check_square("A", a, n)?;
    let m = b.ncols();
    check_shape("B", b, n, m)?;
    check_finite("B", b)?;
    let mut big = DMatrix::zeros(n + m, n + m);
    big.view_mut((0, 0), (n, n)).copy_from(&(a * dt_s));
    big.view_mut((0, n), (n, m)).copy_from(&(b * dt_s));
    let e = expm(&big)?;
    Ok(Zoh {
        ad: e.view((0, 0), (n, n)).into_owned(),
        bd: e.view((0, n), (n, m)).into_owned(),
    })
}

/// Van Loan (1978): Wd = int_0^dt e^{A s} G W G^T e^{A^T s} ds, from
/// expm([[-A, G W G^T], [0, A^T]] dt) = [[., F12], [0, F22]], Wd = F22^T F12.
pub fn van_loan(
    a: &DMatrix<f64>,
    g: &DMatrix<f64>,
    w: &DMatrix<f64>,
    dt_s: f64,
) -> Result<DMatrix<f64>, ModelError> {
    check_dt(dt_s)?;
    let n = a.nrows();
    check_square("A", a, n)?;
    let q = g.ncols();
    check_shape("G", g, n, q)?;
    check_finite("G", g)?;
    check_psd("W", w, q)?;
    let gwg = g * w * g.transpose();
    let mut big = DMatrix::zeros(2 * n, 2 * n);
    big.view_mut((0, 0), (n, n)).copy_from(&(-a * dt_s));
    big.view_mut((0, n), (n, n)).copy_from(&(gwg * dt_s));
    big.view_mut((n, n), (n, n))
        .copy_from(&(a.transpose() * dt_s));
    let e = expm(&big)?;
    let f12 = e.view((0, n), (n, n));
    let f22 = e.view((n, n), (n, n));
    let wd = f22.transpose() * f12;
    Ok((&wd + wd.transpose()) * 0.5)
}

/// Largest 1-norm handed to nalgebra's `exp` in one piece: its degree estimates take powers
/// up to A^10, which overflow (and then mis-size its squaring count) for norms near 1e30.
const EXP_NORM_LIMIT: f64 = 1e3;

/// Matrix exponential: nalgebra's `exp` (Padé scaling and squaring, Al-Mohy and Higham 2009),
/// checked. An argument of 1-norm above [`EXP_NORM_LIMIT`] is scaled by 2^-s first and the
/// result squared s times, so that no finite input can overflow inside `exp`; a result that
/// overflows is an error, not infinities.
pub fn expm(a: &DMatrix<f64>) -> Result<DMatrix<f64>, ModelError> {
    let n = a.nrows();
    check_square("expm argument", a, n)?;
    if n == 0 {
        return Ok(DMatrix::zeros(0, 0));
    }
    let norm1 = a
        .column_iter()
        .map(|c| c.iter().map(|v| v.abs()).sum::<f64>())
        .fold(0.0, f64::max);
    let squarings = if norm1 > EXP_NORM_LIMIT {
        (norm1 / EXP_NORM_LIMIT).log2().ceil() as i32
    } else {
        0
    };
    let mut e = (a * 0.5f64.powi(squarings)).exp();
    for _ in 0..squarings {
        e = &e * &e;
    }
    check_finite("expm result", &e)?;
    Ok(e)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn max_abs_diff(a: &DMatrix<f64>, b: &DMatrix<f64>) -> f64 {
        (a - b).abs().max()
    }

    #[test]
    fn expm_diagonal_matches_scalar_exponentials() {
        for &s in &[1e-4, 0.1, 1.0, 5.0, 30.0] {
            let d = DVector::from_vec(vec![-1.0, 0.0, 0.5, 2.0]) * s;
            let e = expm(&DMatrix::from_diagonal(&d)).unwrap();
            let want = DMatrix::from_diagonal(&d.map(f64::exp));
            let rel = max_abs_diff(&e, &want) / want.abs().max();
            assert!(rel < 1e-13, "scale {s}: rel err {rel:e}");
        }
    }

    #[test]
    fn expm_nilpotent_is_finite_series() {
        // N strictly upper triangular 3x3: e^N = I + N + N^2/2.
        let nmat = DMatrix::from_row_slice(3, 3, &[0.0, 2.0, -3.0, 0.0, 0.0, 4.0, 0.0, 0.0, 0.0]);
        let want = DMatrix::identity(3, 3) + &nmat + &nmat * &nmat * 0.5;
        let e = expm(&nmat).unwrap();
        assert!(max_abs_diff(&e, &want) < 1e-13);
    }

    #[test]
    fn expm_rotation_generator_gives_rotation() {
        for &t in &[0.01, 0.7, 3.0, 20.0] {
            let g = DMatrix::from_row_slice(2, 2, &[0.0, -t, t, 0.0]);
            let e = expm(&g).unwrap();
            let want = DMatrix::from_row_slice(2, 2, &[t.cos(), -t.sin(), t.sin(), t.cos()]);
            assert!(max_abs_diff(&e, &want) < 1e-12, "t {t}");
        }
    }

    #[test]
    fn expm_of_huge_arguments_is_zero_or_an_error() {
        let e = expm(&DMatrix::from_diagonal_element(2, 2, -1e200)).unwrap();
        assert_eq!(e, DMatrix::zeros(2, 2));
        assert!(matches!(
            expm(&DMatrix::from_diagonal_element(2, 2, 1e200)),
            Err(ModelError::Matrix(MatrixError::NonFinite {
                name: "expm result",
                ..
            }))
        ));
    }

    #[test]
    fn expm_rejects_nan() {
        let mut a = DMatrix::zeros(2, 2);
        a[(0, 1)] = f64::NAN;
        assert!(matches!(
            expm(&a),
            Err(ModelError::Matrix(MatrixError::NonFinite { .. }))
        ));
    }

    #[test]
    fn zoh_double_integrator_closed_form() {
        let a = DMatrix::from_row_slice(2, 2, &[0.0, 1.0, 0.0, 0.0]);
        let b = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
        let h = 0.3;
        let z = zoh(&a, &b, h).unwrap();
        let ad = DMatrix::from_row_slice(2, 2, &[1.0, h, 0.0, 1.0]);
        let bd = DMatrix::from_row_slice(2, 1, &[h * h / 2.0, h]);
        assert!(max_abs_diff(&z.ad, &ad) < 1e-15);
        assert!(max_abs_diff(&z.bd, &bd) < 1e-15);
    }

    #[test]
    fn van_loan_matches_fine_quadrature() {
        let a = DMatrix::from_row_slice(3, 3, &[-0.5, 1.0, 0.0, -1.0, -0.2, 0.3, 0.0, 0.4, -2.0]);
        let g = DMatrix::from_row_slice(3, 2, &[1.0, 0.0, 0.5, 1.0, 0.0, 2.0]);
        let w = DMatrix::from_row_slice(2, 2, &[2.0, 0.3, 0.3, 1.0]);
        let h = 0.5;
        let wd = van_loan(&a, &g, &w, h).unwrap();
        // composite Simpson on 2000 intervals
        let gwg = &g * &w * g.transpose();
        let nint = 2000;
        let mut acc = DMatrix::zeros(3, 3);
        for k in 0..=nint {
            let s = h * k as f64 / nint as f64;
            let e = expm(&(&a * s)).unwrap();
            let f = &e * &gwg * e.transpose();
            let wgt = if k == 0 || k == nint {
                1.0
            } else if k % 2 == 1 {
                4.0
            } else {
                2.0
            };
            acc += f * wgt;
        }
        acc *= h / (3.0 * nint as f64);
        let rel = max_abs_diff(&wd, &acc) / acc.abs().max();
        assert!(rel < 1e-10, "rel {rel:e}");
    }

    #[test]
    fn model_from_m_d_has_eq3_structure() {
        let m = DMatrix::from_diagonal(&DVector::from_vec(vec![2.0, 4.0]));
        let d = DMatrix::from_diagonal(&DVector::from_vec(vec![1.0, 0.0]));
        let sd = DVector::from_vec(vec![10.0, 3.0]);
        let lm = LinearModel::new(&m, &d, &sd).unwrap();
        let close = |got: f64, want: f64| assert!((got - want).abs() < 1e-15, "{got} vs {want}");
        close(lm.a[(0, 2)], 1.0);
        close(lm.a[(2, 2)], -0.5);
        close(lm.b[(3, 1)], 0.25);
        close(lm.c[(1, 1)], 1.0);
        close(lm.bw[(2, 0)], 5.0);
        close(lm.bw[(3, 1)], 0.75);
    }

    #[test]
    fn stiffness_enters_the_velocity_rows_of_the_eta_columns() {
        let m = DMatrix::from_diagonal(&DVector::from_vec(vec![2.0, 4.0]));
        // A non-symmetric, indefinite D is accepted at an operating point.
        let d = DMatrix::from_row_slice(2, 2, &[1.0, 3.0, -2.0, -0.5]);
        let k = DMatrix::from_row_slice(2, 2, &[0.0, 6.0, 0.0, -8.0]);
        let sd = DVector::from_vec(vec![1.0, 1.0]);
        let lm = LinearModel::with_stiffness(&m, &d, &k, &sd).unwrap();
        let want_a = DMatrix::from_row_slice(
            4,
            4,
            &[
                0.0, 0.0, 1.0, 0.0, //
                0.0, 0.0, 0.0, 1.0, //
                0.0, -3.0, -0.5, -1.5, //
                0.0, 2.0, 0.5, 0.125,
            ],
        );
        assert!(max_abs_diff(&lm.a, &want_a) < 1e-15, "A = {}", lm.a);
        // Still water through `new` is the same as a zero stiffness.
        let d_sym = DMatrix::from_diagonal(&DVector::from_vec(vec![1.0, 0.5]));
        let still = LinearModel::new(&m, &d_sym, &sd).unwrap();
        let zero_k = LinearModel::with_stiffness(&m, &d_sym, &DMatrix::zeros(2, 2), &sd).unwrap();
        assert_eq!(still, zero_k);
        let mut k_nan = k.clone();
        k_nan[(1, 1)] = f64::INFINITY;
        assert!(matches!(
            LinearModel::with_stiffness(&m, &d, &k_nan, &sd),
            Err(ModelError::Matrix(MatrixError::NonFinite { name: "K", .. }))
        ));
        assert!(matches!(
            LinearModel::with_stiffness(&m, &d, &DMatrix::zeros(3, 2), &sd),
            Err(ModelError::Matrix(MatrixError::Shape { name: "K", .. }))
        ));
    }

    #[test]
    fn model_rejects_bad_m_and_d() {
        let sd = DVector::from_vec(vec![1.0, 1.0]);
        let d = DMatrix::identity(2, 2);
        let m_indef = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        assert!(matches!(
            LinearModel::new(&m_indef, &d, &sd),
            Err(ModelError::Matrix(MatrixError::NotPositiveDefinite {
                name: "M",
                ..
            }))
        ));
        let m_asym = DMatrix::from_row_slice(2, 2, &[1.0, 0.5, 0.0, 1.0]);
        assert!(matches!(
            LinearModel::new(&m_asym, &d, &sd),
            Err(ModelError::Matrix(MatrixError::NotSymmetric {
                name: "M",
                ..
            }))
        ));
        let d_neg = DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, -1.0]);
        assert!(matches!(
            LinearModel::new(&DMatrix::identity(2, 2), &d_neg, &sd),
            Err(ModelError::Matrix(MatrixError::NotPositiveSemidefinite {
                name: "D",
                ..
            }))
        ));
        let m_nan = DMatrix::from_row_slice(2, 2, &[f64::NAN, 0.0, 0.0, 1.0]);
        assert!(matches!(
            LinearModel::new(&m_nan, &d, &sd),
            Err(ModelError::Matrix(MatrixError::NonFinite { name: "M", .. }))
        ));
        assert!(matches!(
            LinearModel::new(&DMatrix::identity(3, 3), &d, &sd),
            Err(ModelError::Matrix(MatrixError::Shape { name: "D", .. }))
        ));
        assert!(zoh(&DMatrix::identity(2, 2), &DMatrix::zeros(2, 1), 0.0).is_err());
    }
}
