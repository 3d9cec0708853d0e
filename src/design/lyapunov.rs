//! Lyapunov equations for stable matrices (python-control's `lyap` and `dlyap` meanings).
//!
//! * `dlyap`: A X A^T - X + Q = 0 by the squared Smith iteration (doubling):
//!   X = sum_k A^k Q (A^T)^k, summed 2^j terms at a time, on a Moebius-shifted equation
//!   (`stein`) so that slow modes near z = 1 take fewer doublings, block by block where A
//!   and Q split into independent index sets (`stein_by_blocks`).
//! * `lyap`: A X + X A^T + Q = 0 through the Cayley transform
//!   Ad = (A - g I)^-1 (A + g I), Qd = 2g (A - g I)^-1 Q (A - g I)^-T, then `dlyap`.
//!
//! Both need a stable A (Re < 0, resp. |z| < 1), which is the case for closed-loop covariances.

use nalgebra::{DMatrix, LU};
use thiserror::Error;

use super::linalg::{
    Cols, LuWork, add_identity, components, eigenvalues, gemm, mul, nonzeros, relative_residual,
    scatter, select, spectral_abscissa, spectral_radius, symmetrize, transpose_into,
};
use super::small::{self, Sq};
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
/// A_{j+1} = A_j^2. [X_j, A_j] live side by side in one buffer so that A_j X_j and A_j^2 are
/// one product; nothing is allocated inside the loop.
fn smith(a: &DMatrix<f64>, q: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let n = a.nrows();
    match n {
        1 => return smith_small::<1>(a, q),
        2 => return smith_small::<2>(a, q),
        3 => return smith_small::<3>(a, q),
        4 => return smith_small::<4>(a, q),
        5 => return smith_small::<5>(a, q),
        6 => return smith_small::<6>(a, q),
        _ => {}
    }
    let mut xa = DMatrix::zeros(n, 2 * n);
    xa.columns_mut(0, n).copy_from(q);
    xa.columns_mut(n, n).copy_from(a);
    let mut ak = a.clone();
    let mut akt = DMatrix::zeros(n, n);
    let mut prod = DMatrix::zeros(n, 2 * n);
    let mut inc = DMatrix::zeros(n, n);
    for _ in 0..MAX_DOUBLING {
        transpose_into(&ak, &mut akt);
        // [A_j X_j, A_j^2]
        gemm(&mut prod, 1.0, &ak, &xa, 0.0);
        gemm(&mut inc, 1.0, Cols::of(&prod, 0, n), &akt, 0.0);
        let mut x = xa.columns_mut(0, n);
        x += &inc;
        let (xn, dn) = (x.norm(), inc.norm());
        if !(xn.is_finite() && dn.is_finite()) {
            return None;
        }
        if dn <= DOUBLING_TOL * xn {
            return Some(x.into_owned());
        }
        ak.copy_from(&prod.columns(n, n));
        xa.columns_mut(n, n).copy_from(&ak);
    }
    None
}

/// [`smith`] for N <= 6 (a split problem's block) in stack arrays: the same step and test.
fn smith_small<const N: usize>(a: &DMatrix<f64>, q: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    smith_core(small::from_dm::<N>(a), small::from_dm::<N>(q)).map(|x| small::to_dm(&x))
}

/// The squared Smith iteration of [`smith`] on stack arrays.
fn smith_core<const N: usize>(mut ak: Sq<N>, mut x: Sq<N>) -> Option<Sq<N>> {
    for _ in 0..MAX_DOUBLING {
        let inc = small::mul(&small::mul(&ak, &x), &small::transpose(&ak));
        small::add_assign(&mut x, &inc);
        let (xn, dn) = (small::norm(&x), small::norm(&inc));
        if !(xn.is_finite() && dn.is_finite()) {
            return None;
        }
        if dn <= DOUBLING_TOL * xn {
            return Some(x);
        }
        ak = small::mul(&ak, &ak);
    }
    None
}

/// [`dlyap`] for one block of N states on stack arrays (a per-DOF closed loop of
/// `super::per_dof`), `M` = N (N + 1) / 2: [`stein_direct`], then [`dlyap`]'s residual test.
/// `None` on any failure; the caller then solves the whole equation with [`dlyap`], which
/// names the error.
pub(crate) fn dlyap_small<const N: usize, const M: usize>(a: &Sq<N>, q: &Sq<N>) -> Option<Sq<N>> {
    let x = stein_direct::<N, M>(a, q)?;
    let axa = small::mul(&small::mul(a, &x), &small::transpose(a));
    let mut res = small::sub(&axa, &x);
    small::add_assign(&mut res, q);
    let scale = small::norm(&axa) + small::norm(&x) + small::norm(q);
    let relative = relative_residual(small::norm(&res), scale);
    (relative <= LYAPUNOV_RESIDUAL_TOL).then_some(x)
}

/// The Stein equation X = A X A^T + Q for N states on stack arrays, `M` = N (N + 1) / 2:
/// written for the M entries of X on and above the diagonal (its vech/Kronecker form) and
/// solved directly by LU with partial pivoting, which for N <= 5 costs a fraction of the
/// doubling's products. No residual test: for callers that check a stronger equation on the
/// result (the Riccati closed forms); `None` if the system is singular.
#[allow(clippy::needless_range_loop)] // subscripts read as the equation's indices
pub(crate) fn stein_direct<const N: usize, const M: usize>(a: &Sq<N>, q: &Sq<N>) -> Option<Sq<N>> {
    debug_assert_eq!(M, N * (N + 1) / 2);
    // unknown u <-> (i, j), i <= j, in column order of the upper triangle
    let mut pairs = [(0usize, 0usize); M];
    let mut at = [[0usize; N]; N];
    let mut u = 0;
    for j in 0..N {
        for i in 0..=j {
            pairs[u] = (i, j);
            at[i][j] = u;
            at[j][i] = u;
            u += 1;
        }
    }
    // row (i, j): X_ij - sum_kl A_ik A_jl X_kl = Q_ij; a[c][r] = A_rc
    let mut k = [[0.0; M]; M];
    let mut rhs = [[0.0; M]; 1];
    for (row, &(i, j)) in pairs.iter().enumerate() {
        k[row][row] = 1.0;
        for kk in 0..N {
            let aik = a[kk][i];
            for l in 0..N {
                k[at[kk][l]][row] -= aik * a[l][j];
            }
        }
        rhs[0][row] = q[j][i];
    }
    if !small::solve(k, &mut rhs) {
        return None;
    }
    let mut x = [[0.0; N]; N];
    for (c, col) in x.iter_mut().enumerate() {
        for (r, v) in col.iter_mut().enumerate() {
            *v = rhs[0][at[r][c]];
        }
    }
    Some(x)
}

/// Smith on the Moebius-shifted Stein equation: with E = I - alpha A and
/// Psi = (A - alpha I) E^-1, A X A^T - X + Q = 0 is Psi X Psi^T - X + (1 - alpha^2) E^-1 Q E^-T
/// = 0 (expand (A - alpha I) X (A - alpha I)^T - E X E^T = (1 - alpha^2) (A X A^T - X)).
/// Eigenvalues map by z -> (z - alpha) / (1 - alpha z), which keeps |z| < 1 and pulls slow
/// modes (z near 1) inward: the doubling steps needed fall from log2(1 / (1 - rho)) to about
/// that minus log2(1 / gamma). alpha = (1 - gamma) / (1 + gamma) with gamma the size of
/// (A - I) / 2 (the continuous reading s = (z - 1) / (z + 1), as the CARE's Cayley shift).
/// Plain Smith when the shift does not apply (gamma >= 1) or E is singular.
fn stein(a: &DMatrix<f64>, q: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let n = a.nrows();
    let mut ami = a.clone();
    add_identity(&mut ami, -1.0);
    let gamma = 0.5 * ami.norm() / (n.max(1) as f64).sqrt();
    if !(gamma > 1e-12 && gamma < 1.0) {
        return smith(a, q);
    }
    let alpha = (1.0 - gamma) / (1.0 + gamma);
    let mut e = a * -alpha;
    add_identity(&mut e, 1.0);
    let mut lu = LuWork::new(n);
    let mut einv = DMatrix::zeros(n, n);
    if !lu.factor(&mut e) {
        return smith(a, q);
    }
    lu.inverse_into(&e, &mut einv);
    let mut am = a.clone();
    add_identity(&mut am, -alpha);
    let psi = mul(&am, &einv);
    let mut einv_t = DMatrix::zeros(n, n);
    transpose_into(&einv, &mut einv_t);
    let mut qs = mul(&mul(&einv, q), &einv_t);
    qs *= 1.0 - alpha * alpha;
    symmetrize(&mut qs);
    if !psi.iter().chain(qs.iter()).all(|v| v.is_finite()) {
        return smith(a, q);
    }
    smith(&psi, &qs)
}

/// [`stein`] on each independent block: where A and Q are block diagonal under one
/// permutation (no nonzero entry links the index sets), so is X, and each block is its own
/// Stein equation. The caller checks the residual of the assembled X.
fn stein_by_blocks(a: &DMatrix<f64>, q: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let n = a.nrows();
    let parts = components(n, nonzeros(a).chain(nonzeros(q)));
    if parts.len() <= 1 {
        return stein(a, q);
    }
    let mut x = DMatrix::zeros(n, n);
    for s in &parts {
        let xs = stein(&select(a, s, s), &select(q, s, s))?;
        scatter(&mut x, s, s, &xs);
    }
    Some(x)
}

fn not_stable_or(a: &DMatrix<f64>, discrete: bool, otherwise: LyapunovError) -> LyapunovError {
    match eigenvalues(a) {
        Some(ev) => {
            let margin = if discrete {
                spectral_radius(&ev)
            } else {
                spectral_abscissa(&ev)
            };
            let unstable = if discrete {
                margin >= 1.0
            } else {
                margin >= 0.0
            };
            if unstable {
                LyapunovError::NotStable { margin }
            } else {
                otherwise
            }
        }
        None => otherwise,
    }
}

/// Solves A X A^T - X + Q = 0 (stable A).
pub fn dlyap(a: &DMatrix<f64>, q: &DMatrix<f64>) -> Result<DMatrix<f64>, LyapunovError> {
    let n = a.nrows();
    check_square("A", a, n)?;
    check_square("Q", q, n)?;
    let x = stein_by_blocks(a, q).ok_or_else(|| {
        not_stable_or(
            a,
            true,
            LyapunovError::NoConvergence {
                iterations: MAX_DOUBLING,
            },
        )
    })?;
    let axa = mul(&mul(a, &x), &a.transpose());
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
    let ax = mul(a, &x);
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
    let mut cayley = None;
    for _ in 0..4 {
        let mut am = a.clone();
        add_identity(&mut am, -gamma);
        if let Some(f) = LU::new(am).try_inverse() {
            let mut ap = a.clone();
            add_identity(&mut ap, gamma);
            let ad = &f * ap;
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
    stein(a, q).ok_or(LyapunovError::NoConvergence {
        iterations: MAX_DOUBLING,
    })
}

/// The Stein-type Sylvester equation X = F X E^T + C for an R x C block X on stack arrays
/// (the cross term of a block triangular closed loop, `super::per_dof`), `M` = R C: its
/// Kronecker form (I - E (x) F) vec X = vec C solved directly by LU with partial pivoting,
/// then the residual test of [`dlyap`] (||X - F X E^T - C|| over
/// ||F X E^T|| + ||X|| + ||C||). `None` on any failure.
#[allow(clippy::needless_range_loop)] // subscripts read as the equation's indices
pub(crate) fn sylvester_small<const R: usize, const C: usize, const M: usize>(
    f: &Sq<R>,
    e: &Sq<C>,
    c: &small::Mat<R, C>,
) -> Option<small::Mat<R, C>> {
    debug_assert_eq!(M, R * C);
    // unknown (i, j) at j R + i; row (i, j): X_ij - sum_kl F_ik E_jl X_kl = C_ij
    let mut k = [[0.0; M]; M];
    let mut rhs = [[0.0; M]; 1];
    for j in 0..C {
        for i in 0..R {
            let row = j * R + i;
            k[row][row] = 1.0;
            for l in 0..C {
                let ejl = e[l][j];
                for kk in 0..R {
                    k[l * R + kk][row] -= f[kk][i] * ejl;
                }
            }
            rhs[0][row] = c[j][i];
        }
    }
    if !small::solve(k, &mut rhs) {
        return None;
    }
    let mut x = [[0.0; R]; C];
    for (j, col) in x.iter_mut().enumerate() {
        col.copy_from_slice(&rhs[0][j * R..(j + 1) * R]);
    }
    let fxe = small::mat_mul(&small::mat_mul(f, &x), &small::mat_t(e));
    let mut res = x;
    for ((rc, fc), cc) in res.iter_mut().zip(&fxe).zip(c) {
        for ((r, fv), cv) in rc.iter_mut().zip(fc).zip(cc) {
            *r -= fv + cv;
        }
    }
    let scale = small::mat_norm(&fxe) + small::mat_norm(&x) + small::mat_norm(c);
    let relative = relative_residual(small::mat_norm(&res), scale);
    (relative <= LYAPUNOV_RESIDUAL_TOL).then_some(x)
}
