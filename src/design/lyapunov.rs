//! Lyapunov equations for stable matrices (python-control's `lyap` and `dlyap` meanings),
//! on nalgebra matrices (no Rust crate solves them):
//!
//! * `dlyap`: A X A^T - X + Q = 0 by the squared Smith iteration (doubling),
//!   X = sum_k A^k Q (A^T)^k, summed 2^j terms at a time.
//! * `lyap`: A X + X A^T + Q = 0 through the Cayley transform
//!   Ad = (A - g I)^-1 (A + g I), Qd = 2g (A - g I)^-1 Q (A - g I)^-T, then the same iteration.
//!
//! Both need a stable A (Re < 0, resp. |z| < 1), which is the case for closed-loop covariances.

use nalgebra::{DMatrix, LU};
use thiserror::Error;

use super::linalg::{eigenvalues, relative_residual, spectral_abscissa, spectral_radius};
use crate::model::{MatrixError, check_square};

/// Largest accepted relative residual of a Lyapunov solution.
pub const LYAPUNOV_RESIDUAL_TOL: f64 = 1e-9;
const MAX_DOUBLING: usize = 64;
const DOUBLING_TOL: f64 = 1e-15;

/// Why a Lyapunov equation was not solved.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum LyapunovError {
    /// An input failed a shape or finiteness check.
    #[error(transparent)]
    Matrix(#[from] MatrixError),
    /// A is not stable (continuous: max Re >= 0; discrete: max |z| >= 1).
    #[error("A is not stable: spectral margin {margin}")]
    NotStable { margin: f64 },
    /// The doubling did not settle.
    #[error("Smith doubling did not converge in {iterations} steps")]
    NoConvergence { iterations: usize },
    /// A - g I was singular for every Cayley shift tried.
    #[error("singular matrix: {what}")]
    Singular { what: &'static str },
    /// The solution does not satisfy the equation closely enough.
    #[error("relative residual {relative:e} exceeds {LYAPUNOV_RESIDUAL_TOL:e}")]
    Residual { relative: f64 },
}

/// Squared Smith iteration X = sum_k A^k Q (A^T)^k: X_{j+1} = X_j + A_j X_j A_j^T,
/// A_{j+1} = A_j^2 (each step doubles the number of terms summed). `None` if it overflows or
/// does not settle, as for a matrix that is not stable.
fn smith(a: &DMatrix<f64>, q: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let mut ak = a.clone();
    let mut x = q.clone();
    for _ in 0..MAX_DOUBLING {
        let inc = &ak * &x * ak.transpose();
        x += &inc;
        let (xn, dn) = (x.norm(), inc.norm());
        if !(xn.is_finite() && dn.is_finite()) {
            return None;
        }
        if dn <= DOUBLING_TOL * xn {
            return Some(x);
        }
        ak = &ak * &ak;
    }
    None
}

/// `NotStable` when A is not stable (discrete: max |z| >= 1; continuous: max Re >= 0), the
/// given error otherwise.
fn not_stable_or(a: &DMatrix<f64>, discrete: bool, otherwise: LyapunovError) -> LyapunovError {
    let Some(ev) = eigenvalues(a) else {
        return otherwise;
    };
    let (margin, limit) = if discrete {
        (spectral_radius(&ev), 1.0)
    } else {
        (spectral_abscissa(&ev), 0.0)
    };
    if margin >= limit {
        LyapunovError::NotStable { margin }
    } else {
        otherwise
    }
}

/// Solves A X A^T - X + Q = 0 (stable A).
pub fn dlyap(a: &DMatrix<f64>, q: &DMatrix<f64>) -> Result<DMatrix<f64>, LyapunovError> {
    let n = a.nrows();
    check_square("A", a, n)?;
    check_square("Q", q, n)?;
    let x = smith(a, q).ok_or_else(|| {
        not_stable_or(
            a,
            true,
            LyapunovError::NoConvergence {
                iterations: MAX_DOUBLING,
            },
        )
    })?;
    let axa = a * &x * a.transpose();
    let res = &axa - &x + q;
    let scale = axa.norm() + x.norm() + q.norm();
    let relative = relative_residual(res.norm(), scale);
    if relative.is_nan() || relative > LYAPUNOV_RESIDUAL_TOL {
        return Err(not_stable_or(a, true, LyapunovError::Residual { relative }));
    }
    Ok(x)
}

/// Solves A X + X A^T + Q = 0 (Hurwitz A).
pub fn lyap(a: &DMatrix<f64>, q: &DMatrix<f64>) -> Result<DMatrix<f64>, LyapunovError> {
    let n = a.nrows();
    check_square("A", a, n)?;
    check_square("Q", q, n)?;
    let x = lyap_raw(a, q)?;
    let ax = a * &x;
    let res = &ax + ax.transpose() + q;
    let scale = 2.0 * ax.norm() + q.norm();
    let relative = relative_residual(res.norm(), scale);
    if relative.is_nan() || relative > LYAPUNOV_RESIDUAL_TOL {
        return Err(not_stable_or(
            a,
            false,
            LyapunovError::Residual { relative },
        ));
    }
    Ok(x)
}

/// The Cayley/Smith solution without the residual check (for Newton refinement, where the
/// caller checks its own residual).
pub(crate) fn lyap_raw(a: &DMatrix<f64>, q: &DMatrix<f64>) -> Result<DMatrix<f64>, LyapunovError> {
    let n = a.nrows();
    let mut gamma = a.norm() / (n.max(1) as f64).sqrt();
    if gamma.is_nan() || gamma <= 1e-12 {
        gamma = 1.0;
    }
    let id = DMatrix::<f64>::identity(n, n);
    let mut cayley = None;
    for _ in 0..4 {
        if let Some(f) = LU::new(a - &id * gamma).try_inverse() {
            let ad = &f * (a + &id * gamma);
            let qd = &f * q * f.transpose() * (2.0 * gamma);
            cayley = Some((ad, qd));
            break;
        }
        gamma *= 1.618;
    }
    let (ad, qd) = cayley.ok_or(LyapunovError::Singular { what: "A - g I" })?;
    let x = smith(&ad, &qd).ok_or_else(|| {
        not_stable_or(
            a,
            false,
            LyapunovError::NoConvergence {
                iterations: MAX_DOUBLING,
            },
        )
    })?;
    Ok(x)
}

/// The Smith solution of A X A^T - X + Q = 0 without the residual check (for Newton
/// refinement, where the caller checks its own residual).
pub(crate) fn dlyap_raw(a: &DMatrix<f64>, q: &DMatrix<f64>) -> Result<DMatrix<f64>, LyapunovError> {
    smith(a, q).ok_or(LyapunovError::NoConvergence {
        iterations: MAX_DOUBLING,
    })
}
