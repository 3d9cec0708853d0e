//! Algebraic Riccati equations by the structured doubling algorithm (SDA), on nalgebra
//! matrices (no Rust crate solves them):
//!
//! * DARE A^T X A - X - A^T X B (R + B^T X B)^-1 B^T X A + Q = 0: SDA of Chu, Fan, Lin and
//!   Wang (2004), started from (A, G = B R^-1 B^T, Q).
//! * CARE A^T X + X A - X B R^-1 B^T X + Q = 0: the Cayley transform of the Hamiltonian
//!   (Chu, Fan and Lin 2005, SDA-1) gives a symplectic pencil in standard form, then the same
//!   doubling.
//!
//! Both converge quadratically to the stabilizing solution when it exists, for any coupling
//! between states and inputs; a few Newton steps refine the result when its residual is not
//! yet at roundoff. Every result is checked: the relative residual must be <= 1e-9 and the
//! closed loop A - B K stable; otherwise a typed error is returned (after a PBH test to tell
//! an unstabilizable pair apart).

use nalgebra::{Cholesky, Complex, DMatrix, Dyn, LU, SVD};
use thiserror::Error;

use super::linalg::{
    eigenvalues, poles_list, relative_residual, spectral_abscissa, spectral_radius, symmetrize,
};
use super::lyapunov::{dlyap_raw, lyap_raw};
use crate::model::{MatrixError, check_finite, check_psd, check_shape, check_spd, check_square};

/// Largest accepted relative residual of a Riccati solution.
pub const RICCATI_RESIDUAL_TOL: f64 = 1e-9;
/// Doubling steps before giving up (each squares the contraction factor).
const MAX_DOUBLING: usize = 60;
/// Stop when the update of X is this small relative to X (quadratic convergence: the
/// remaining error is then far below roundoff).
const DOUBLING_TOL: f64 = 1e-14;
/// Above this relative residual the doubling result is refined by Newton steps.
const POLISH_THRESHOLD: f64 = 1e-13;
/// At most this many Newton refinement steps.
const MAX_NEWTON: usize = 8;

/// Why a Riccati equation was not solved.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum RiccatiError {
    /// An input failed a shape, symmetry or definiteness check.
    #[error(transparent)]
    Matrix(#[from] MatrixError),
    /// (A, B) has an uncontrollable mode that is not stable (PBH test).
    #[error("(A, B) is not stabilizable: uncontrollable mode {re} + {im}i")]
    NotStabilizable { re: f64, im: f64 },
    /// (A, C) has an unobservable mode that is not stable (PBH test on the dual).
    #[error("(A, C) is not detectable: unobservable mode {re} + {im}i")]
    NotDetectable { re: f64, im: f64 },
    /// The doubling did not settle.
    #[error(
        "doubling did not converge in {iterations} steps (last relative change {relative_change:e})"
    )]
    NoConvergence {
        iterations: usize,
        relative_change: f64,
    },
    /// A matrix that had to be inverted was singular.
    #[error("singular matrix: {what}")]
    Singular { what: &'static str },
    /// The solution does not satisfy the equation closely enough.
    #[error("relative residual {relative:e} exceeds {RICCATI_RESIDUAL_TOL:e}")]
    Residual { relative: f64 },
    /// The solution does not stabilize the closed loop (continuous: max Re; discrete: max |z|).
    #[error("closed loop not stable: spectral margin {margin}")]
    NotStabilizing { margin: f64 },
}

impl RiccatiError {
    /// Maps the regulator reading of a dual (filter) problem: NotStabilizable of (A^T, C^T)
    /// is NotDetectable of (A, C).
    pub(crate) fn dualize(self) -> Self {
        match self {
            RiccatiError::NotStabilizable { re, im } => RiccatiError::NotDetectable { re, im },
            e => e,
        }
    }
}

/// A stabilizing Riccati solution with its gain and closed-loop poles.
#[derive(Debug, Clone, PartialEq)]
pub struct RiccatiSolution {
    /// Stabilizing solution X (symmetric positive semidefinite).
    pub x: DMatrix<f64>,
    /// Gain: CARE K = R^-1 B^T X; DARE K = (R + B^T X B)^-1 B^T X A.
    pub k: DMatrix<f64>,
    /// Eigenvalues of A - B K as `[re, im]`, sorted.
    pub poles: Vec<[f64; 2]>,
    /// ||residual||_F relative to the equation's size in products of norms (bounds on the
    /// rounding of each term): CARE ||Q|| + 2 ||A|| ||X|| + ||G|| ||X||^2
    /// (`care_residual_scale`), DARE ||Q|| + ||X|| + ||A||^2 ||X|| + ||A|| ||X|| ||B|| ||K||
    /// (`dare_residual_scale`).
    pub relative_residual: f64,
    /// Doubling steps taken.
    pub iterations: usize,
}

struct Checked {
    chol_r: Cholesky<f64, Dyn>,
    g: DMatrix<f64>,
}

fn check_inputs(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<Checked, MatrixError> {
    let n = a.nrows();
    check_square("A", a, n)?;
    let m = b.ncols();
    check_shape("B", b, n, m)?;
    check_finite("B", b)?;
    check_psd("Q", q, n)?;
    let chol_r = check_spd("R", r, m)?;
    // G = B R^-1 B^T = F^T F with F = L^-1 B^T: symmetric PSD by construction.
    let f = chol_r
        .l_dirty()
        .solve_lower_triangular(&b.transpose())
        .ok_or(MatrixError::Singular {
            name: "Cholesky factor of R",
        })?;
    let mut g = f.transpose() * f;
    symmetrize(&mut g);
    Ok(Checked { chol_r, g })
}

/// SDA on a symplectic pencil in standard form (A0, G0, H0); returns H_k -> X and the
/// number of doubling steps.
///
/// One doubling step, with W = I + G H and [Y1 Y2] = W^-1 [A G]:
/// A <- A Y1, G <- G + A Y2 A^T, H <- H + A^T H Y1.
fn sda(
    mut a: DMatrix<f64>,
    mut g: DMatrix<f64>,
    mut h: DMatrix<f64>,
) -> Result<(DMatrix<f64>, usize), RiccatiError> {
    let n = a.nrows();
    let singular = RiccatiError::Singular {
        what: "I + G H in a doubling step",
    };
    let mut last = f64::INFINITY;
    for it in 1..=MAX_DOUBLING {
        let w = LU::new(DMatrix::identity(n, n) + &g * &h);
        let y1 = w.solve(&a).ok_or(singular.clone())?;
        let y2 = w.solve(&g).ok_or(singular.clone())?;
        let dh = a.tr_mul(&(&h * &y1));
        g += &a * y2 * a.transpose();
        a = &a * y1;
        h += &dh;
        symmetrize(&mut g);
        symmetrize(&mut h);
        let (hn, dn) = (h.norm(), dh.norm());
        if !(hn.is_finite() && dn.is_finite() && g.iter().all(|v| v.is_finite())) {
            return Err(RiccatiError::NoConvergence {
                iterations: it,
                relative_change: f64::INFINITY,
            });
        }
        last = if hn > 0.0 { dn / hn } else { 0.0 };
        if dn <= DOUBLING_TOL * hn {
            return Ok((h, it));
        }
    }
    Err(RiccatiError::NoConvergence {
        iterations: MAX_DOUBLING,
        relative_change: last,
    })
}

/// PBH test: the first eigenvalue of A outside the stable region (continuous Re >= -tol,
/// discrete |z| >= 1 - tol) at which [A - lambda I, B] loses rank.
pub(crate) fn unstabilizable_mode(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    discrete: bool,
) -> Option<Complex<f64>> {
    let n = a.nrows();
    let m = b.ncols();
    let an = a.norm().max(1.0);
    let bn = b.norm();
    // Column scaling of B does not change the rank; bring it to the size of A.
    let bscale = if bn > 0.0 { an / bn } else { 0.0 };
    let ev = eigenvalues(a)?;
    let tol_l = 1e-8 * an;
    for lam in ev {
        let suspect = if discrete {
            lam.norm() >= 1.0 - tol_l
        } else {
            lam.re >= -tol_l
        };
        if !suspect {
            continue;
        }
        let mut mat = DMatrix::<Complex<f64>>::zeros(n, n + m);
        for r in 0..n {
            for c in 0..n {
                mat[(r, c)] = Complex::new(a[(r, c)], 0.0);
            }
            mat[(r, r)] -= lam;
            for c in 0..m {
                mat[(r, n + c)] = Complex::new(b[(r, c)] * bscale, 0.0);
            }
        }
        let svd = SVD::try_new(mat, false, false, f64::EPSILON, 1000 * (n + m))?;
        let smin = svd
            .singular_values
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min);
        if smin <= 1e-6 * an {
            return Some(lam);
        }
    }
    None
}

fn diagnose(err: RiccatiError, a: &DMatrix<f64>, b: &DMatrix<f64>, discrete: bool) -> RiccatiError {
    match unstabilizable_mode(a, b, discrete) {
        Some(l) => RiccatiError::NotStabilizable { re: l.re, im: l.im },
        None => err,
    }
}

/// Cayley shift for the CARE: an estimate of the closed-loop spectrum's size.
fn cayley_gamma(a: &DMatrix<f64>, g: &DMatrix<f64>, q: &DMatrix<f64>) -> f64 {
    let s = a.norm().max((g.norm() * q.norm()).sqrt()) / (a.nrows().max(1) as f64).sqrt();
    if s.is_finite() && s > 1e-12 { s } else { 1.0 }
}

/// Denominator of the relative CARE residual, ||Q||_F + 2 ||A||_F ||X||_F + ||G||_F ||X||_F^2.
///
/// Products of norms, not norms of products: this bounds the rounding error of evaluating
/// the residual in floating point (the normwise backward-error scaling, cf. Higham,
/// *Accuracy and Stability of Numerical Algorithms*, 2nd ed., sec. 16.2 for the Sylvester
/// case), so two independent evaluations of ||Res||_F / scale agree to a few ulps even when
/// ||X G X|| << ||X||^2 ||G|| (large X near an uncontrollable mode). The solver's check and
/// the property tests both divide by this.
pub(crate) fn care_residual_scale(
    a: &DMatrix<f64>,
    g: &DMatrix<f64>,
    q: &DMatrix<f64>,
    x: &DMatrix<f64>,
) -> f64 {
    let xn = x.norm();
    q.norm() + 2.0 * a.norm() * xn + g.norm() * xn * xn
}

/// CARE residual A^T X + X A - X G X + Q (symmetrized, for the Newton step) and
/// ||Res||_F / [`care_residual_scale`] of the residual as evaluated (before symmetrizing).
fn care_residual(
    a: &DMatrix<f64>,
    g: &DMatrix<f64>,
    q: &DMatrix<f64>,
    x: &DMatrix<f64>,
) -> (DMatrix<f64>, f64) {
    let xa = x * a;
    let xgx = x * g * x;
    let mut res = xa.transpose() + &xa - &xgx + q;
    let scale = care_residual_scale(a, g, q, x);
    let relative = relative_residual(res.norm(), scale);
    symmetrize(&mut res);
    (res, relative)
}

/// DARE gain K = (R + B^T X B)^-1 B^T X A, residual A^T X A - X - A^T X B K + Q (symmetrized,
/// for the Newton step) and ||Res||_F / [`dare_residual_scale`] as evaluated.
fn dare_residual(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    x: &DMatrix<f64>,
) -> Result<(DMatrix<f64>, DMatrix<f64>, f64), RiccatiError> {
    let xb = x * b;
    let mut rbxb = r + b.transpose() * &xb;
    symmetrize(&mut rbxb);
    let chol = Cholesky::new(rbxb).ok_or(RiccatiError::Singular {
        what: "R + B^T X B",
    })?;
    let k = chol.solve(&(xb.transpose() * a));
    let xa = x * a;
    let atxa = a.tr_mul(&xa);
    let corr = xa.tr_mul(b) * &k;
    let mut res = &atxa - x - &corr + q;
    let scale = dare_residual_scale(a, b, q, x, &k);
    let relative = relative_residual(res.norm(), scale);
    symmetrize(&mut res);
    Ok((k, res, relative))
}

/// Denominator of the relative DARE residual,
/// ||Q||_F + ||X||_F + ||A||_F^2 ||X||_F + ||A||_F ||X||_F ||B||_F ||K||_F (K the DARE gain):
/// the products-of-norms scaling of [`care_residual_scale`], term by term
/// (A^T X A, X, A^T X B K, Q).
pub(crate) fn dare_residual_scale(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    x: &DMatrix<f64>,
    k: &DMatrix<f64>,
) -> f64 {
    let (an, xn) = (a.norm(), x.norm());
    q.norm() + xn + an * an * xn + an * xn * b.norm() * k.norm()
}

/// Solves the CARE A^T X + X A - X B R^-1 B^T X + Q = 0 (paper eq. 15) for the stabilizing X.
///
/// Returns X, K = R^-1 B^T X (paper eq. 14) and the poles of A - B K.
pub fn care(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<RiccatiSolution, RiccatiError> {
    let chk = check_inputs(a, b, q, r)?;
    solve_care(a, b, q, &chk).map_err(|e| diagnose(e, a, b, false))
}

fn solve_care(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    chk: &Checked,
) -> Result<RiccatiSolution, RiccatiError> {
    let g = &chk.g;
    let n = a.nrows();
    let id = DMatrix::<f64>::identity(n, n);
    let mut gamma = cayley_gamma(a, g, q);
    let mut start = None;
    // A_gamma = A - gamma I must be invertible; nudge gamma off an eigenvalue of A.
    for _ in 0..4 {
        let ag = a - &id * gamma;
        if let Some(agi) = ag.clone().try_inverse() {
            // W = A_g + G A_g^-T Q; A0 = I + 2g W^-1; G0 = 2g W^-1 G A_g^-T; H0 = 2g W^-T Q A_g^-1
            if let Some(wi) = (ag + g * agi.tr_mul(q)).try_inverse() {
                let a0 = &id + &wi * (2.0 * gamma);
                let mut g0 = &wi * (g * agi.transpose()) * (2.0 * gamma);
                let mut h0 = wi.tr_mul(&(q * &agi)) * (2.0 * gamma);
                symmetrize(&mut g0);
                symmetrize(&mut h0);
                start = Some((a0, g0, h0));
                break;
            }
        }
        gamma *= 1.618;
    }
    let (a0, g0, h0) = start.ok_or(RiccatiError::Singular {
        what: "Cayley transform of the Hamiltonian",
    })?;
    let (mut x, iterations) = sda(a0, g0, h0)?;
    symmetrize(&mut x);
    let (mut res, mut relative) = care_residual(a, g, q, &x);
    // Newton (Kleinman) polish: (A - G X)^T dX + dX (A - G X) + Res(X) = 0.
    for _ in 0..MAX_NEWTON {
        if relative <= POLISH_THRESHOLD {
            break;
        }
        let ac = a - g * &x;
        let Ok(dx) = lyap_raw(&ac.transpose(), &res) else {
            break;
        };
        let mut xn = &x + dx;
        symmetrize(&mut xn);
        let (rn, reln) = care_residual(a, g, q, &xn);
        if reln.is_nan() || reln >= relative {
            break;
        }
        (x, res, relative) = (xn, rn, reln);
    }
    let k = chk.chol_r.solve(&(b.transpose() * &x));
    accept(a, b, x, k, relative, iterations, Time::Continuous)
}

/// Solves the DARE A^T X A - X - A^T X B (R + B^T X B)^-1 B^T X A + Q = 0 for the stabilizing X.
///
/// Returns X, K = (R + B^T X B)^-1 B^T X A and the poles of A - B K.
pub fn dare(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Result<RiccatiSolution, RiccatiError> {
    let chk = check_inputs(a, b, q, r)?;
    solve_dare(a, b, q, r, &chk).map_err(|e| diagnose(e, a, b, true))
}

fn solve_dare(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    chk: &Checked,
) -> Result<RiccatiSolution, RiccatiError> {
    let (mut x, iterations) = sda(a.clone(), chk.g.clone(), q.clone())?;
    symmetrize(&mut x);
    let (mut k, mut res, mut relative) = dare_residual(a, b, q, r, &x)?;
    // Newton (Hewer) polish: Ac^T dX Ac - dX + Res(X) = 0 with Ac = A - B K.
    for _ in 0..MAX_NEWTON {
        if relative <= POLISH_THRESHOLD {
            break;
        }
        let ac = a - b * &k;
        let Ok(dx) = dlyap_raw(&ac.transpose(), &res) else {
            break;
        };
        let mut xn = &x + dx;
        symmetrize(&mut xn);
        let Ok((kn, rn, reln)) = dare_residual(a, b, q, r, &xn) else {
            break;
        };
        if reln.is_nan() || reln >= relative {
            break;
        }
        (x, k, res, relative) = (xn, kn, rn, reln);
    }
    accept(a, b, x, k, relative, iterations, Time::Discrete)
}

/// Which stability region the closed loop must lie in.
#[derive(Clone, Copy)]
enum Time {
    /// Re(s) < 0.
    Continuous,
    /// |z| < 1.
    Discrete,
}

/// The checks every Riccati solution passes before it is returned: relative residual within
/// [`RICCATI_RESIDUAL_TOL`] and a stable closed loop A - B K (the stabilizing solution).
fn accept(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    x: DMatrix<f64>,
    k: DMatrix<f64>,
    relative: f64,
    iterations: usize,
    time: Time,
) -> Result<RiccatiSolution, RiccatiError> {
    if relative.is_nan() || relative > RICCATI_RESIDUAL_TOL {
        return Err(RiccatiError::Residual { relative });
    }
    let acl = a - b * &k;
    let ev = eigenvalues(&acl).ok_or(RiccatiError::NoConvergence {
        iterations: 0,
        relative_change: f64::NAN,
    })?;
    let (margin, limit) = match time {
        Time::Continuous => (spectral_abscissa(&ev), 0.0),
        Time::Discrete => (spectral_radius(&ev), 1.0),
    };
    if margin.is_nan() || margin >= limit {
        return Err(RiccatiError::NotStabilizing { margin });
    }
    Ok(RiccatiSolution {
        x,
        k,
        poles: poles_list(&ev),
        relative_residual: relative,
        iterations,
    })
}
