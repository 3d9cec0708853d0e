//! Regulator and filter gains with python-control's names and meanings; the filters are the
//! regulators of the dual system (A^T, C^T), so one Riccati solver serves both.

use nalgebra::DMatrix;

use super::riccati::{RiccatiError, care, dare};
use crate::model::{MatrixError, check_finite, check_psd, check_shape, check_spd, check_square};

/// Continuous LQR (paper eq. 14-15).
#[derive(Debug, Clone, PartialEq)]
pub struct Lqr {
    /// K = R^-1 B^T S, for u = -K x.
    pub k: DMatrix<f64>,
    /// Stabilizing CARE solution S.
    pub s: DMatrix<f64>,
    /// Eigenvalues of A - B K as `[re, im]`, sorted.
    pub poles: Vec<[f64; 2]>,
}

/// Discrete LQR.
#[derive(Debug, Clone, PartialEq)]
pub struct Dlqr {
    /// K = (R + B^T S B)^-1 B^T S A, for u_k = -K x_k.
    pub k: DMatrix<f64>,
    /// Stabilizing DARE solution S.
    pub s: DMatrix<f64>,
    /// Eigenvalues of A - B K as `[re, im]`, sorted.
    pub poles: Vec<[f64; 2]>,
}

/// Continuous Kalman filter (paper eq. 9-11).
#[derive(Debug, Clone, PartialEq)]
pub struct Lqe {
    /// L = P C^T V^-1, for d/dt x_hat = A x_hat + B u + L (y - C x_hat).
    pub l: DMatrix<f64>,
    /// Stationary error covariance P.
    pub p: DMatrix<f64>,
    /// Eigenvalues of A - L C as `[re, im]`, sorted.
    pub poles: Vec<[f64; 2]>,
}

/// Discrete steady-state Kalman filter in measurement-update form.
///
/// Unlike python-control's `dlqe`, which returns the predictor gain Ad L (MATLAB `kalman`
/// convention), `l` here is the measurement-update gain: x+ = x- + L (y - C x-).
#[derive(Debug, Clone, PartialEq)]
pub struct Dlqe {
    /// L = P- C^T (C P- C^T + Vd)^-1.
    pub l: DMatrix<f64>,
    /// A-priori (predicted) error covariance P-, the filter DARE's solution.
    pub p_prior: DMatrix<f64>,
    /// A-posteriori error covariance P+ = (I - L C) P-.
    pub p_post: DMatrix<f64>,
    /// Eigenvalues of the error dynamics Ad - Ad L C as `[re, im]`, sorted.
    pub poles: Vec<[f64; 2]>,
}

/// Continuous LQR: minimizes int x^T Q x + u^T R u (paper eq. 13-15).
pub fn lqr(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<Lqr, RiccatiError> {
    let sol = care(a, b, q, r)?;
    Ok(Lqr {
        k: sol.k,
        s: sol.x,
        poles: sol.poles,
    })
}

/// Discrete LQR: minimizes sum x_k^T Q x_k + u_k^T R u_k.
pub fn dlqr(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<Dlqr, RiccatiError> {
    let sol = dare(a, b, q, r)?;
    Ok(Dlqr {
        k: sol.k,
        s: sol.x,
        poles: sol.poles,
    })
}

fn check_filter(
    a: &DMatrix<f64>,
    c: &DMatrix<f64>,
    qn: &DMatrix<f64>,
    rn: &DMatrix<f64>,
) -> Result<(), MatrixError> {
    let n = a.nrows();
    check_square("A", a, n)?;
    let p = c.nrows();
    check_shape("C", c, p, n)?;
    check_finite("C", c)?;
    check_psd("process noise", qn, n)?;
    check_spd("measurement noise", rn, p)?;
    Ok(())
}

/// Continuous Kalman filter for x_dot = A x + B u + G w, y = C x + v, with E[w w^T] = QN
/// and E[v v^T] = RN (intensities). Dual CARE: (A^T, C^T, G QN G^T, RN).
pub fn lqe(
    a: &DMatrix<f64>,
    g: &DMatrix<f64>,
    c: &DMatrix<f64>,
    qn: &DMatrix<f64>,
    rn: &DMatrix<f64>,
) -> Result<Lqe, RiccatiError> {
    let n = a.nrows();
    check_shape("G", g, n, qn.nrows())?;
    check_finite("G", g)?;
    check_psd("QN", qn, g.ncols())?;
    let mut w = g * qn * g.transpose();
    super::linalg::symmetrize(&mut w);
    check_filter(a, c, &w, rn)?;
    let sol = care(&a.transpose(), &c.transpose(), &w, rn).map_err(RiccatiError::dualize)?;
    Ok(Lqe {
        l: sol.k.transpose(),
        p: sol.x,
        poles: sol.poles,
    })
}

/// Discrete steady-state Kalman filter for x_{k+1} = Ad x_k + B u_k + w_k, y_k = C x_k + v_k,
/// with cov(w) = Wd and cov(v) = Vd per sample. Dual DARE: (Ad^T, C^T, Wd, Vd).
pub fn dlqe(
    ad: &DMatrix<f64>,
    c: &DMatrix<f64>,
    wd: &DMatrix<f64>,
    vd: &DMatrix<f64>,
) -> Result<Dlqe, RiccatiError> {
    check_filter(ad, c, wd, vd)?;
    let sol = dare(&ad.transpose(), &c.transpose(), wd, vd).map_err(RiccatiError::dualize)?;
    let p_prior = sol.x;
    let pct = &p_prior * c.transpose();
    let mut innov = c * &pct + vd;
    super::linalg::symmetrize(&mut innov);
    let chol = nalgebra::Cholesky::new(innov).ok_or(RiccatiError::Singular {
        what: "innovation covariance C P C^T + Vd",
    })?;
    // L = P C^T S^-1  <=>  L^T = S^-1 C P
    let l = chol.solve(&pct.transpose()).transpose();
    let n = ad.nrows();
    let ilc = DMatrix::identity(n, n) - &l * c;
    let mut p_post = &ilc * &p_prior;
    super::linalg::symmetrize(&mut p_post);
    Ok(Dlqe {
        l,
        p_prior,
        p_post,
        poles: sol.poles,
    })
}
