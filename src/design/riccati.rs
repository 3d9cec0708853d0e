//! Algebraic Riccati equations by the structured doubling algorithm (SDA).
//!
//! * DARE A^T X A - X - A^T X B (R + B^T X B)^-1 B^T X A + Q = 0: SDA of Chu, Fan, Lin and
//!   Wang (2004), started from (A, G = B R^-1 B^T, Q) after a Moebius shift of the pencil
//!   (`dare_start`: the discrete counterpart of the CARE's Cayley shift).
//! * CARE A^T X + X A - X B R^-1 B^T X + Q = 0: the Cayley transform of the Hamiltonian
//!   (Chu, Fan and Lin 2005, SDA-1) gives a symplectic pencil in standard form, then the same
//!   doubling.
//!
//! A problem whose A, B, Q, R split into independent index sets (`split`; e.g. per DOF for a
//! vehicle with diagonal M, D and weights) is solved block by block, then checked whole.
//!
//! Both converge quadratically to the stabilizing solution when it exists. Every result is
//! checked: the relative residual must be <= 1e-9 and the closed loop A - B K stable; otherwise
//! a typed error is returned (after a PBH test to tell an unstabilizable pair apart).

use nalgebra::{Cholesky, Complex, DMatrix, Dyn, SVD};
use thiserror::Error;

use super::linalg::{
    Cols, LuWork, add_identity, components, eigenvalues, gemm, mul, nonzeros, poles_list,
    relative_residual, scatter, select, sort_poles, spectral_abscissa, spectral_radius, symmetrize,
    transpose_into,
};
use super::lyapunov::{dlyap_raw, lyap_raw};
use super::small::{self, Col, Sq};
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
    /// Doubling steps taken (the most of any block when solved by blocks).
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

/// SDA on a symplectic pencil in standard form (A0, G0, H0); returns H_k -> X.
///
/// One doubling step, with W = I + G H and [Y1 Y2] = W^-1 [A G]:
/// A <- A Y1, G <- G + A Y2 A^T, H <- H + A^T H Y1 (five products, A [Y1 Y2] as one).
/// Every product goes into a buffer allocated once before the loop (the loop itself does
/// not allocate); W is factored in place by LU with partial pivoting.
fn sda(
    mut a: DMatrix<f64>,
    mut g: DMatrix<f64>,
    mut h: DMatrix<f64>,
) -> Result<(DMatrix<f64>, usize), RiccatiError> {
    let n = a.nrows();
    match n {
        1 => return sda_small::<1>(&a, &g, &h),
        2 => return sda_small::<2>(&a, &g, &h),
        3 => return sda_small::<3>(&a, &g, &h),
        4 => return sda_small::<4>(&a, &g, &h),
        _ => {}
    }
    let mut w = DMatrix::zeros(n, n);
    let mut y = DMatrix::zeros(n, 2 * n);
    let mut yt = DMatrix::zeros(2 * n, n);
    let mut ay = DMatrix::zeros(n, 2 * n);
    let mut at = DMatrix::zeros(n, n);
    let mut t = DMatrix::zeros(n, n);
    let mut dh = DMatrix::zeros(n, n);
    let mut lu = LuWork::new(n);
    let mut last = f64::INFINITY;
    for it in 1..=MAX_DOUBLING {
        gemm(&mut w, 1.0, &g, &h, 0.0);
        add_identity(&mut w, 1.0);
        // [Y1 Y2] = W^-1 [A G], solved in transposed form (rows of [A G] contiguous)
        transpose_into(&a, &mut at);
        yt.rows_mut(0, n).copy_from(&at);
        yt.rows_mut(n, n).tr_copy_from(&g);
        if !lu.factor(&mut w) {
            return Err(RiccatiError::Singular {
                what: "I + G H in a doubling step",
            });
        }
        lu.solve_transposed_in_place(&w, &mut yt);
        yt.transpose_to(&mut y);
        // [A Y1, A Y2] = A [Y1 Y2] in one product
        gemm(&mut ay, 1.0, &a, &y, 0.0);
        // dH = A^T (H Y1)
        gemm(&mut t, 1.0, &h, Cols::of(&y, 0, n), 0.0);
        gemm(&mut dh, 1.0, &at, &t, 0.0);
        // G += (A Y2) A^T
        gemm(&mut g, 1.0, Cols::of(&ay, n, n), &at, 1.0);
        // A <- A Y1
        a.copy_from(&ay.columns(0, n));
        h += &dh;
        symmetrize(&mut g);
        symmetrize(&mut h);
        let hn = h.norm();
        let dn = dh.norm();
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

/// [`sda`] for a block of N <= 4 states (a split problem's per-DOF block) in stack arrays:
/// the same step, tolerance and errors.
fn sda_small<const N: usize>(
    a: &DMatrix<f64>,
    g: &DMatrix<f64>,
    h: &DMatrix<f64>,
) -> Result<(DMatrix<f64>, usize), RiccatiError> {
    let (h, it) = sda_core(
        small::from_dm::<N>(a),
        small::from_dm::<N>(g),
        small::from_dm::<N>(h),
    )?;
    Ok((small::to_dm(&h), it))
}

/// The doubling of [`sda`] on stack arrays.
fn sda_core<const N: usize>(
    mut a: Sq<N>,
    mut g: Sq<N>,
    mut h: Sq<N>,
) -> Result<(Sq<N>, usize), RiccatiError> {
    let mut last = f64::INFINITY;
    for it in 1..=MAX_DOUBLING {
        let mut w = small::mul(&g, &h);
        small::add_identity(&mut w, 1.0);
        let (mut y1, mut y2) = (a, g);
        if !small::solve2(w, &mut y1, &mut y2) {
            return Err(RiccatiError::Singular {
                what: "I + G H in a doubling step",
            });
        }
        let at = small::transpose(&a);
        let dh = small::mul_tn(&a, &small::mul(&h, &y1));
        small::add_assign(&mut g, &small::mul(&small::mul(&a, &y2), &at));
        a = small::mul(&a, &y1);
        small::add_assign(&mut h, &dh);
        small::symmetrize(&mut g);
        small::symmetrize(&mut h);
        let hn = small::norm(&h);
        let dn = small::norm(&dh);
        if !(hn.is_finite() && dn.is_finite() && small::finite(&g)) {
            return Err(RiccatiError::NoConvergence {
                iterations: it,
                relative_change: f64::INFINITY,
            });
        }
        let prev = last;
        last = if hn > 0.0 { dn / hn } else { 0.0 };
        // Quadratic convergence: the error left after a step is about the square of the
        // step's relative size, so a step below sqrt(DOUBLING_TOL) that is clearly
        // superlinear (below prev^1.5) leaves less than DOUBLING_TOL; the caller's residual
        // test checks the result either way.
        let settled = last <= DOUBLING_TOL.sqrt() && last <= prev.powf(1.5);
        if dn <= DOUBLING_TOL * hn || settled {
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
    gamma_of_norms(a.nrows(), a.norm(), g.norm(), q.norm())
}

/// [`cayley_gamma`] from n and the Frobenius norms of A, G and Q.
fn gamma_of_norms(n: usize, an: f64, gn: f64, qn: f64) -> f64 {
    let s = an.max((gn * qn).sqrt()) / (n.max(1) as f64).sqrt();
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
    let xa = mul(x, a);
    let xgx = mul(&mul(x, g), x);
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
    let xa = mul(x, a);
    let atxa = mul(&a.transpose(), &xa);
    let corr = mul(&mul(&xa.transpose(), b), &k);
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
    let solved = match split(a, b, q, r) {
        Some(parts) => by_blocks(a, b, q, r, &chk.g, &parts, |a, b, q, r, g| {
            solve_care(a, b, q, &block_checked(r, g)?)
        })
        .and_then(|sol| {
            let relative = care_residual(a, &chk.g, q, &sol.x).1;
            within_tol(sol, relative)
        }),
        None => solve_care(a, b, q, &chk),
    };
    solved.map_err(|e| diagnose(e, a, b, false))
}

/// Independent sub-problems (state indices, input indices): states and inputs are linked
/// wherever A or Q (state-state), B (state-input) or R (input-input) has a nonzero entry.
/// `None` unless there are at least two and each has an input. The stabilizing solution of
/// a problem that splits so is block diagonal (it is unique, and the blocks' stabilizing
/// solutions together solve the whole), its gain block structured, and its poles the union
/// of the blocks'; e.g. a vehicle with diagonal M, D and weights splits per DOF.
fn split(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> Option<Vec<(Vec<usize>, Vec<usize>)>> {
    let n = a.nrows();
    let edges = nonzeros(a)
        .chain(nonzeros(q))
        .chain(nonzeros(b).map(|(i, c)| (i, n + c)))
        .chain(nonzeros(r).map(|(c, d)| (n + c, n + d)));
    let parts: Vec<(Vec<usize>, Vec<usize>)> = components(n + b.ncols(), edges)
        .into_iter()
        .map(|nodes| {
            let (states, inputs): (Vec<usize>, Vec<usize>) =
                nodes.into_iter().partition(|&i| i < n);
            (states, inputs.into_iter().map(|i| i - n).collect())
        })
        // an input that reaches no state has a zero gain row and no sub-problem
        .filter(|(states, _)| !states.is_empty())
        .collect();
    (parts.len() > 1 && parts.iter().all(|(_, u)| !u.is_empty())).then_some(parts)
}

/// Solves each block of [`split`] with `solve` (given the block of G) and assembles X, K and
/// the poles; the caller checks the residual of the whole.
fn by_blocks(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    g: &DMatrix<f64>,
    parts: &[(Vec<usize>, Vec<usize>)],
    solve: impl Fn(
        &DMatrix<f64>,
        &DMatrix<f64>,
        &DMatrix<f64>,
        &DMatrix<f64>,
        DMatrix<f64>,
    ) -> Result<RiccatiSolution, RiccatiError>,
) -> Result<RiccatiSolution, RiccatiError> {
    let (n, m) = (a.nrows(), b.ncols());
    let mut x = DMatrix::zeros(n, n);
    let mut k = DMatrix::zeros(m, n);
    let mut poles = Vec::with_capacity(n);
    let mut iterations = 0;
    for (s, u) in parts {
        let sol = solve(
            &select(a, s, s),
            &select(b, s, u),
            &select(q, s, s),
            &select(r, u, u),
            select(g, s, s),
        )?;
        scatter(&mut x, s, s, &sol.x);
        scatter(&mut k, u, s, &sol.k);
        poles.extend(sol.poles);
        iterations = iterations.max(sol.iterations);
    }
    Ok(RiccatiSolution {
        x,
        k,
        poles: sort_poles(poles),
        relative_residual: f64::NAN,
        iterations,
    })
}

/// The block's R factor and G = B R^-1 B^T (the block of the whole problem's G). The whole
/// A, B, Q, R passed [`check_inputs`], and principal blocks of symmetric PSD (SPD) matrices
/// are PSD (SPD), so only the factor of R is left to compute.
fn block_checked(r: &DMatrix<f64>, g: DMatrix<f64>) -> Result<Checked, RiccatiError> {
    let chol_r = Cholesky::new(r.clone()).ok_or(RiccatiError::Singular { what: "block of R" })?;
    Ok(Checked { chol_r, g })
}

/// `sol` with its whole-problem relative residual, or the residual error above the tolerance.
fn within_tol(mut sol: RiccatiSolution, relative: f64) -> Result<RiccatiSolution, RiccatiError> {
    if relative.is_nan() || relative > RICCATI_RESIDUAL_TOL {
        return Err(RiccatiError::Residual { relative });
    }
    sol.relative_residual = relative;
    Ok(sol)
}

fn solve_care(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    chk: &Checked,
) -> Result<RiccatiSolution, RiccatiError> {
    let g = &chk.g;
    let mut gamma = cayley_gamma(a, g, q);
    // A_gamma = A - gamma I must be invertible; nudge gamma off an eigenvalue of A.
    let n = a.nrows();
    let mut lu = LuWork::new(n);
    let mut fac = DMatrix::zeros(n, n);
    let mut agi = DMatrix::zeros(n, n);
    let mut wi = DMatrix::zeros(n, n);
    let mut start = None;
    for _ in 0..4 {
        let mut ag = a.clone();
        add_identity(&mut ag, -gamma);
        fac.copy_from(&ag);
        if lu.factor(&mut fac) {
            lu.inverse_into(&fac, &mut agi);
            // W = A_g + G A_g^-T Q; A0 = I + 2g W^-1; G0 = 2g W^-1 G A_g^-T; H0 = 2g W^-T Q A_g^-1
            let y = agi.tr_mul(q);
            fac.copy_from(&ag);
            fac.gemm(1.0, g, &y, 1.0);
            if lu.factor(&mut fac) {
                lu.inverse_into(&fac, &mut wi);
                let mut a0 = &wi * (2.0 * gamma);
                add_identity(&mut a0, 1.0);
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

/// Standard-form start of the DARE doubling after the Moebius map z -> (z - alpha) / (1 - alpha z)
/// of the symplectic pencil (M, L) = ([A 0; -Q I], [I G; 0 A^T]).
///
/// The map keeps the unit circle, the pairing z <-> 1/z and the stable deflating subspace
/// [I; X], so SDA on the new pencil converges to the same X; it is the discrete reading of
/// the CARE's Cayley shift (s = (z - 1) / (z + 1), gamma = (1 - alpha) / (1 + alpha)), and
/// moves poles near z = 1 (slow modes at a short step) inward, which cuts the doubling steps.
/// With K = [I - alpha A, -alpha G; alpha Q, I - alpha A^T], the pencil (M - alpha L,
/// L - alpha M) in standard form is K^-1 [A - alpha I, G; -Q, A^T - alpha I] =
/// [A0, G0; -H0, A0^T]. Falls back to alpha = 0 (the plain pencil) when K is singular.
fn dare_start(
    a: &DMatrix<f64>,
    g: &DMatrix<f64>,
    q: &DMatrix<f64>,
) -> (DMatrix<f64>, DMatrix<f64>, DMatrix<f64>) {
    let n = a.nrows();
    let plain = || (a.clone(), g.clone(), q.clone());
    // gamma as for the CARE, in the units of s = (z - 1) / (z + 1) ~ (A - I) / 2
    let mut ami = a.clone();
    add_identity(&mut ami, -1.0);
    let gamma = 0.5 * cayley_gamma(&ami, g, q);
    if !(gamma > 0.0 && gamma < 1.0) {
        return plain();
    }
    let alpha = (1.0 - gamma) / (1.0 + gamma);
    let mut k = DMatrix::zeros(2 * n, 2 * n);
    let mut rhs = DMatrix::zeros(2 * n, 2 * n);
    for c in 0..n {
        for r in 0..n {
            let id = if r == c { 1.0 } else { 0.0 };
            k[(r, c)] = id - alpha * a[(r, c)];
            k[(r, n + c)] = -alpha * g[(r, c)];
            k[(n + r, c)] = alpha * q[(r, c)];
            k[(n + r, n + c)] = id - alpha * a[(c, r)];
            rhs[(r, c)] = a[(r, c)] - alpha * id;
            rhs[(r, n + c)] = g[(r, c)];
            rhs[(n + r, c)] = -q[(r, c)];
            rhs[(n + r, n + c)] = a[(c, r)] - alpha * id;
        }
    }
    let mut lu = LuWork::new(2 * n);
    if !lu.factor(&mut k) {
        return plain();
    }
    lu.solve_in_place(&k, &mut rhs);
    let a0 = rhs.view((0, 0), (n, n)).into_owned();
    let mut g0 = rhs.view((0, n), (n, n)).into_owned();
    let mut h0 = -rhs.view((n, 0), (n, n));
    symmetrize(&mut g0);
    symmetrize(&mut h0);
    if a0
        .iter()
        .chain(g0.iter())
        .chain(h0.iter())
        .all(|v| v.is_finite())
    {
        (a0, g0, h0)
    } else {
        plain()
    }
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
    let solved = match split(a, b, q, r) {
        Some(parts) => by_blocks(a, b, q, r, &chk.g, &parts, |a, b, q, r, g| {
            solve_dare(a, b, q, r, &block_checked(r, g)?)
        })
        .and_then(|sol| {
            let relative = dare_residual(a, b, q, r, &sol.x)?.2;
            within_tol(sol, relative)
        }),
        None => solve_dare(a, b, q, r, &chk),
    };
    solved.map_err(|e| diagnose(e, a, b, true))
}

fn solve_dare(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    chk: &Checked,
) -> Result<RiccatiSolution, RiccatiError> {
    let (a0, g0, h0) = dare_start(a, &chk.g, q);
    let (mut x, iterations) = sda(a0, g0, h0)?;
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

// ---------------------------------------------------------------------------------------
// Single-input problems of N states on stack arrays: the per-DOF blocks of a decoupled
// design (`super::per_dof`). The same start, doubling, residual scale and stability test as
// `solve_care` / `solve_dare`, without the Newton polish: a block whose residual after the
// doubling is above POLISH_THRESHOLD (or that fails any step) returns `None`, and the caller
// solves the whole problem on the general path instead, which polishes and names the error.
// ---------------------------------------------------------------------------------------

/// A stabilizing single-input Riccati solution on stack arrays.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Siso<const N: usize> {
    /// Stabilizing solution X.
    pub x: Sq<N>,
    /// Gain row K (u = -K x).
    pub k: Col<N>,
    /// Eigenvalues of A - B K (unsorted).
    pub poles: [Complex<f64>; N],
}

/// G = B R^-1 B^T for a scalar R as [`check_inputs`] forms it (F = B^T / sqrt(R), G = F^T F),
/// and sqrt(R); `None` unless R > 0.
fn siso_g<const N: usize>(b: &Col<N>, r: f64) -> Option<(Sq<N>, f64)> {
    if !(r.is_finite() && r > 0.0) {
        return None;
    }
    let l = r.sqrt();
    let f = b.map(|v| v / l);
    Some((small::outer(&f, &f), l))
}

/// The poles of A - B K if they lie in the stability region.
fn siso_poles<const N: usize>(
    a: &Sq<N>,
    b: &Col<N>,
    k: &Col<N>,
    time: Time,
) -> Option<[Complex<f64>; N]> {
    let ev = small::eigenvalues(&small::sub(a, &small::outer(b, k)))?;
    let stable = match time {
        Time::Continuous => spectral_abscissa(&ev) < 0.0,
        // |z|^2 < 1: the spectral radius test without a hypot per pole
        Time::Discrete => ev.iter().all(|z| z.norm_sqr() < 1.0),
    };
    stable.then_some(ev)
}

/// [`care`] for a single input (R = r > 0) on stack arrays; see the section comment.
pub(crate) fn care_siso<const N: usize>(
    a: &Sq<N>,
    b: &Col<N>,
    q: &Sq<N>,
    r: f64,
) -> Option<Siso<N>> {
    let (g, l) = siso_g(b, r)?;
    let (an, gn, qn) = (small::norm(a), small::norm(&g), small::norm(q));
    let mut gamma = gamma_of_norms(N, an, gn, qn);
    let mut start = None;
    for _ in 0..4 {
        let mut ag = *a;
        small::add_identity(&mut ag, -gamma);
        if let Some(agi) = small::inverse(&ag) {
            // W = A_g + G A_g^-T Q; A0 = I + 2g W^-1; G0 = 2g W^-1 G A_g^-T; H0 = 2g W^-T Q A_g^-1
            let mut fac = ag;
            small::add_assign(&mut fac, &small::mul(&g, &small::mul_tn(&agi, q)));
            if let Some(wi) = small::inverse(&fac) {
                let mut a0 = small::scale(&wi, 2.0 * gamma);
                small::add_identity(&mut a0, 1.0);
                let gat = small::mul(&g, &small::transpose(&agi));
                let mut g0 = small::scale(&small::mul(&wi, &gat), 2.0 * gamma);
                let mut h0 = small::scale(&small::mul_tn(&wi, &small::mul(q, &agi)), 2.0 * gamma);
                small::symmetrize(&mut g0);
                small::symmetrize(&mut h0);
                start = Some((a0, g0, h0));
                break;
            }
        }
        gamma *= 1.618;
    }
    let (a0, g0, h0) = start?;
    let (mut x, _) = sda_core(a0, g0, h0).ok()?;
    small::symmetrize(&mut x);
    care_siso_accept(a, b, q, &g, l, x)
}

/// The checks of [`accept`] on a single-input CARE candidate X: residual
/// A^T X + X A - X G X + Q over [`care_residual_scale`] at most POLISH_THRESHOLD and
/// A - B K Hurwitz, with K = R^-1 B^T X through the factor l = sqrt(R) (as `Cholesky::solve`).
fn care_siso_accept<const N: usize>(
    a: &Sq<N>,
    b: &Col<N>,
    q: &Sq<N>,
    g: &Sq<N>,
    l: f64,
    x: Sq<N>,
) -> Option<Siso<N>> {
    let xa = small::mul(&x, a);
    let mut res = small::transpose(&xa);
    small::add_assign(&mut res, &xa);
    let mut res = small::sub(&res, &small::mul(&small::mul(&x, g), &x));
    small::add_assign(&mut res, q);
    let xn = small::norm(&x);
    let scale = small::norm(q) + 2.0 * small::norm(a) * xn + small::norm(g) * xn * xn;
    let relative = relative_residual(small::norm(&res), scale);
    if relative.is_nan() || relative > POLISH_THRESHOLD {
        return None;
    }
    let k = small::mul_tv(&x, b).map(|v| v / l / l);
    let poles = siso_poles(a, b, &k, Time::Continuous)?;
    Some(Siso { x, k, poles })
}

/// [`dare_start`] on stack arrays; `M` = 2 N (the pencil's size).
fn dare_start_small<const N: usize, const M: usize>(
    a: &Sq<N>,
    g: &Sq<N>,
    q: &Sq<N>,
) -> (Sq<N>, Sq<N>, Sq<N>) {
    debug_assert_eq!(M, 2 * N);
    let plain = (*a, *g, *q);
    let mut ami = *a;
    small::add_identity(&mut ami, -1.0);
    let gamma = 0.5 * gamma_of_norms(N, small::norm(&ami), small::norm(g), small::norm(q));
    if !(gamma > 0.0 && gamma < 1.0) {
        return plain;
    }
    let alpha = (1.0 - gamma) / (1.0 + gamma);
    let (mut k, mut rhs) = ([[0.0; M]; M], [[0.0; M]; M]);
    for c in 0..N {
        for r in 0..N {
            let id = if r == c { 1.0 } else { 0.0 };
            k[c][r] = id - alpha * a[c][r];
            k[N + c][r] = -alpha * g[c][r];
            k[c][N + r] = alpha * q[c][r];
            k[N + c][N + r] = id - alpha * a[r][c];
            rhs[c][r] = a[c][r] - alpha * id;
            rhs[N + c][r] = g[c][r];
            rhs[c][N + r] = -q[c][r];
            rhs[N + c][N + r] = a[r][c] - alpha * id;
        }
    }
    if !small::solve(k, &mut rhs) {
        return plain;
    }
    let (mut a0, mut g0, mut h0) = ([[0.0; N]; N], [[0.0; N]; N], [[0.0; N]; N]);
    for c in 0..N {
        for r in 0..N {
            a0[c][r] = rhs[c][r];
            g0[c][r] = rhs[N + c][r];
            h0[c][r] = -rhs[c][N + r];
        }
    }
    small::symmetrize(&mut g0);
    small::symmetrize(&mut h0);
    if small::finite(&a0) && small::finite(&g0) && small::finite(&h0) {
        (a0, g0, h0)
    } else {
        plain
    }
}

/// [`dare`] for a single input (R = r > 0) on stack arrays; `M` = 2 N. See the section
/// comment.
pub(crate) fn dare_siso<const N: usize, const M: usize>(
    a: &Sq<N>,
    b: &Col<N>,
    q: &Sq<N>,
    r: f64,
) -> Option<Siso<N>> {
    let (g, _) = siso_g(b, r)?;
    let (a0, g0, h0) = dare_start_small::<N, M>(a, &g, q);
    let (mut x, _) = sda_core(a0, g0, h0).ok()?;
    small::symmetrize(&mut x);
    dare_siso_accept(a, b, q, r, x)
}

/// The checks of [`accept`] on a single-input DARE candidate X: its gain
/// K = (R + B^T X B)^-1 B^T X A (through the factor of R + B^T X B, as `dare_residual`),
/// the residual A^T X A - X - A^T X B K + Q over [`dare_residual_scale`] at most
/// POLISH_THRESHOLD, and A - B K Schur stable.
fn dare_siso_accept<const N: usize>(
    a: &Sq<N>,
    b: &Col<N>,
    q: &Sq<N>,
    r: f64,
    x: Sq<N>,
) -> Option<Siso<N>> {
    let xb = small::mul_v(&x, b);
    let rbxb = r + b.iter().zip(&xb).map(|(u, v)| u * v).sum::<f64>();
    if rbxb.is_nan() || rbxb <= 0.0 {
        return None;
    }
    let l = rbxb.sqrt();
    let k = small::mul_tv(a, &xb).map(|v| v / l / l);
    let xa = small::mul(&x, a);
    let corr = small::outer(&small::mul_tv(&xa, b), &k);
    let mut res = small::sub(&small::sub(&small::mul_tn(a, &xa), &x), &corr);
    small::add_assign(&mut res, q);
    let (an, xn) = (small::norm(a), small::norm(&x));
    let scale = small::norm(q) + xn + an * an * xn + an * xn * small::norm_v(b) * small::norm_v(&k);
    let relative = relative_residual(small::norm(&res), scale);
    if relative.is_nan() || relative > POLISH_THRESHOLD {
        return None;
    }
    let poles = siso_poles(a, b, &k, Time::Discrete)?;
    Some(Siso { x, k, poles })
}

/// The stable poles z = 1 + delta of the pairs (z, 1/z) behind the roots v of a return
/// difference in v = z + 1/z - 2: delta = (v +- sqrt(v^2 + 4 v)) / 2 (delta^2 - v delta - v
/// = 0), the one inside the unit circle; `None` if one is not strictly inside.
fn stable_deltas<const N: usize>(v: [Complex<f64>; N]) -> Option<[Complex<f64>; N]> {
    let delta = v.map(|v| {
        let s = small::csqrt(v * (v + 4.0));
        let (d1, d2) = ((v + s) * 0.5, (v - s) * 0.5);
        if (d1 + 1.0).norm_sqr() < (d2 + 1.0).norm_sqr() {
            d1
        } else {
            d2
        }
    });
    let inside = delta.iter().all(|d| (d + 1.0).norm_sqr() < 1.0);
    inside.then_some(delta)
}

/// The decay rate alpha of a DOF's integral-augmented plant (states eta, nu, e; paper eq. 3
/// and 12) when A = [[0, 1, 0], [0, -alpha, 0], [-1, 0, 0]] and B = [0, b, 0] exactly.
pub(crate) fn integral_plant_alpha(a: &Sq<3>, b: &Col<3>) -> Option<f64> {
    let shaped = a[0] == [0.0, 0.0, -1.0]
        && a[1][0] == 1.0
        && a[1][2] == 0.0
        && a[2] == [0.0, 0.0, 0.0]
        && b[0] == 0.0
        && b[2] == 0.0;
    shaped.then_some(-a[1][1])
}

/// [`dare_siso`] for a DOF's 2-state discrete plant: the gain of [`dare2_gain`] when the
/// problem has its structure, X from the closed loop's Stein equation
/// X = (A - B K)^T X (A - B K) + Q + R K^T K, checked like the doubling's result; the
/// doubling otherwise.
pub(crate) fn dare_siso_2(a: &Sq<2>, b: &Col<2>, q: &Sq<2>, r: f64) -> Option<Siso<2>> {
    dare2_closed(a, b, q, r).or_else(|| dare_siso::<2, 4>(a, b, q, r))
}

/// The closed-form half of [`dare_siso_2`]; `None` when it does not apply or fails a check.
pub(super) fn dare2_closed(a: &Sq<2>, b: &Col<2>, q: &Sq<2>, r: f64) -> Option<Siso<2>> {
    let k = dare2_gain(a, b, q, r)?;
    let acl = small::sub(a, &small::outer(b, &k));
    let mut qk = small::outer(&k.map(|v| v * r), &k);
    small::add_assign(&mut qk, q);
    let mut x = super::lyapunov::stein_direct::<2, 3>(&small::transpose(&acl), &qk)?;
    small::symmetrize(&mut x);
    dare_siso_accept(a, b, q, r, x)
}

/// The stabilizing gain of a 2-state single-input DARE by discrete spectral factorization,
/// for the two structures of a DOF's ZOH plant (rho = e^{-alpha h}, phi = its velocity
/// integral): the regulator, A = [[1, phi], [0, rho]] with any B = [b1, b2] and Q, and the
/// filter's dual, A = [[1, 0], [phi, rho]], B = [c1, 0] with any Q (= Wd).
///
/// The return difference of discrete SISO LQR, R a(z) a(1/z) + n(1/z)^T Q n(z) =
/// (R + B^T X B) d(z) d(1/z) with a(z) = det(zI - A), n(z) = adj(zI - A) B and
/// d(z) = det(zI - A + B K), is a polynomial in v = z + 1/z - 2 = (z - 1)^2 / z because
/// (z - 1)(1/z - 1) = -v and (z - rho)(1/z - rho) = (1 - rho)^2 - rho v; written in v (and
/// delta = z - 1) nothing cancels for the poles near z = 1 that a short step gives. Its two
/// roots give the stable poles 1 + delta, delta^2 - v delta - v = 0, and K follows from
/// matching d(z) = (z - z1)(z - z2) (the coefficients in the code). `None` for any other
/// structure or a degenerate case.
fn dare2_gain(a: &Sq<2>, b: &Col<2>, q: &Sq<2>, r: f64) -> Option<Col<2>> {
    if !(r.is_finite() && r > 0.0) {
        return None;
    }
    let (q1, q12, q2) = (q[0][0], q[1][0], q[1][1]);
    let regulator = a[0] == [1.0, 0.0];
    let filter = a[1][0] == 0.0 && a[0][0] == 1.0 && b[1] == 0.0 && b[0] != 0.0;
    let (phi, rho) = if regulator {
        (a[1][0], a[1][1])
    } else if filter {
        (a[0][1], a[1][1])
    } else {
        return None;
    };
    let omr = 1.0 - rho;
    // p(v) = c2 v^2 + c1 v + c0
    let (c2, c1, c0) = if regulator {
        let (b1, b2) = (b[0], b[1]);
        let c = phi * b2 - rho * b1;
        (
            r * rho,
            -r * omr * omr + q1 * b1 * c - q2 * b2 * b2 - q12 * b2 * (b1 - c),
            q1 * (b1 + c) * (b1 + c),
        )
    } else {
        let cc = b[0] * b[0];
        (
            r * rho,
            -r * omr * omr + cc * (q12 * phi - q1 * rho),
            cc * (q1 * omr * omr + 2.0 * q12 * phi * omr + q2 * phi * phi),
        )
    };
    if !(c2 > 0.0 && c0 > 0.0) {
        return None;
    }
    let disc = c1 * c1 - 4.0 * c2 * c0;
    let v = if disc >= 0.0 {
        let qq = -0.5 * (c1 + disc.sqrt().copysign(c1));
        [Complex::new(qq / c2, 0.0), Complex::new(c0 / qq, 0.0)]
    } else {
        let im = 0.5 * (-disc).sqrt() / c2;
        let re = -0.5 * c1 / c2;
        [Complex::new(re, im), Complex::new(re, -im)]
    };
    let delta = stable_deltas(v)?;
    let sum = (delta[0] + delta[1]).re;
    let prod = (delta[0] * delta[1]).re;
    let k = if regulator {
        // k1 (b1 + c) = delta1 delta2, k1 b1 + k2 b2 = -(1 - rho) - delta1 - delta2
        let (b1, b2) = (b[0], b[1]);
        let bc = b1 + phi * b2 - rho * b1;
        let k1 = prod / bc;
        [k1, (-omr - sum - k1 * b1) / b2]
    } else {
        // k1 c1 = -(1 - rho) - delta1 - delta2, k2 phi c1 = (1 - rho + delta1)(1 - rho + delta2)
        let k2 = ((delta[0] + omr) * (delta[1] + omr)).re / (phi * b[0]);
        [(-omr - sum) / b[0], k2]
    };
    k.iter().all(|v| v.is_finite()).then_some(k)
}

/// [`care_siso`] for a DOF's 2-state plant: the closed forms below when the problem has
/// their structure (checked exactly like the doubling's result), the doubling otherwise.
pub(crate) fn care_siso_2(a: &Sq<2>, b: &Col<2>, q: &Sq<2>, r: f64) -> Option<Siso<2>> {
    let (g, l) = siso_g(b, r)?;
    care2_regulator(a, b, q, r)
        .or_else(|| care2_filter(a, b, q, r))
        .and_then(|x| care_siso_accept(a, b, q, &g, l, x))
        .or_else(|| care_siso(a, b, q, r))
}

/// CARE of the damped double integrator A = [[0, 1], [0, -alpha]], B = [0, b] with any
/// Q = [[q1, q12], [q12, q2]], q1 > 0 (a DOF's plain regulator). With beta = b^2 / R and
/// X = [[x1, x2], [x2, x3]] the equation's entries read
/// (1,1) q1 - beta x2^2 = 0, (2,2) 2 (x2 - alpha x3) - beta x3^2 + q2 = 0,
/// (1,2) x1 - alpha x2 - beta x2 x3 + q12 = 0; A - B K has the characteristic polynomial
/// s^2 + (alpha + beta x3) s + beta x2, so the stabilizing roots are x2 > 0 and
/// alpha + beta x3 = sqrt(alpha^2 + beta (2 x2 + q2)) > 0.
pub(super) fn care2_regulator(a: &Sq<2>, b: &Col<2>, q: &Sq<2>, r: f64) -> Option<Sq<2>> {
    let alpha = -a[1][1];
    if !(a[0] == [0.0, 0.0] && a[1][0] == 1.0 && b[0] == 0.0 && q[0][0] > 0.0) {
        return None;
    }
    let beta = b[1] * b[1] / r;
    let x2 = (q[0][0] / beta).sqrt();
    let c = 2.0 * x2 + q[1][1];
    let root = (alpha * alpha + beta * c).sqrt();
    // the root without cancellation
    let x3 = if alpha >= 0.0 {
        c / (alpha + root)
    } else {
        (root - alpha) / beta
    };
    let x1 = alpha * x2 + beta * x2 * x3 - q[1][0];
    let x = [[x1, x2], [x2, x3]];
    small::finite(&x).then_some(x)
}

/// The dual CARE of a DOF's filter: A^T, C^T = [c, 0] and W = [[0, 0], [0, w]], w > 0 (the
/// disturbance enters with the force), i.e. A S + S A^T - S C^T C S / V + W = 0 with
/// v = V / c^2. With S = [[s1, s2], [s2, s3]]: (1,1) 2 s2 = s1^2 / v,
/// (1,2) s3 = s2 (alpha + s1 / v), and (2,2) -2 alpha s3 - s2^2 / v + w = 0 becomes
/// (s1^2 / (2 v) + alpha s1)^2 = w v; the stabilizing root has s1 > 0.
pub(super) fn care2_filter(a: &Sq<2>, b: &Col<2>, q: &Sq<2>, r: f64) -> Option<Sq<2>> {
    let alpha = -a[1][1];
    let w = q[1][1];
    if !(a[0] == [0.0, 1.0] && a[1][0] == 0.0 && b[1] == 0.0 && b[0] != 0.0)
        || !(q[0] == [0.0, 0.0] && q[1][0] == 0.0 && w > 0.0)
    {
        return None;
    }
    let v = r / (b[0] * b[0]);
    let t2v = 2.0 * v * (w * v).sqrt();
    let root = (alpha * alpha * v * v + t2v).sqrt();
    let s1 = if alpha >= 0.0 {
        t2v / (alpha * v + root)
    } else {
        root - alpha * v
    };
    let s2 = s1 * s1 / (2.0 * v);
    let s3 = s2 * (alpha + s1 / v);
    let x = [[s1, s2], [s2, s3]];
    small::finite(&x).then_some(x)
}

/// [`care_siso`] for a DOF's integral-augmented plant: [`care3_integral`] when the problem
/// has its structure (checked exactly like the doubling's result), the doubling otherwise.
pub(crate) fn care_siso_3(a: &Sq<3>, b: &Col<3>, q: &Sq<3>, r: f64) -> Option<Siso<3>> {
    let (g, l) = siso_g(b, r)?;
    care3_integral(a, b, q, r)
        .and_then(|x| care_siso_accept(a, b, q, &g, l, x))
        .or_else(|| care_siso(a, b, q, r))
}

/// CARE of a DOF's integral-augmented plant (paper eq. 12 and 15) in closed form: states
/// (eta, nu, e), A = [[0, 1, 0], [0, -alpha, 0], [-1, 0, 0]], B = [0, b, 0],
/// Q = [[q1, q12, 0], [q12, q2, 0], [0, 0, qe]], qe > 0.
///
/// Spectral factorization (the return-difference equality of SISO LQR, e.g. Anderson &
/// Moore, *Optimal Control: Linear Quadratic Methods*, sec. 5.2): with
/// (sI - A)^-1 B = b [s, s^2, -1] / (s^2 (s + alpha)) and beta = b^2 / R, the closed-loop
/// polynomial d(s) satisfies d(s) d(-s) = a(s) a(-s) + beta n(-s)^T Q n(s)
/// = -s^6 + (alpha^2 + beta q2) s^4 - beta q1 s^2 + beta qe (q12 drops out), a cubic in
/// w = -s^2 whose roots give the poles s = -sqrt(-w). Matching d(s) = s^3 + d2 s^2 + d1 s + d0
/// with det(sI - A + B K) = s^3 + (alpha + b k2) s^2 + b k1 s - b k3 gives K; X's row for nu
/// is R K / b, and the equation's (u,e), (x,e), (x,u) entries give the rest:
/// x13 = x23 d2, x33 = -beta x12 x23, x11 = x23 + x12 d2 - q12.
pub(super) fn care3_integral(a: &Sq<3>, b: &Col<3>, q: &Sq<3>, r: f64) -> Option<Sq<3>> {
    let alpha = integral_plant_alpha(a, b)?;
    let shaped = b[1] != 0.0 && q[2][0] == 0.0 && q[2][1] == 0.0 && q[2][2] > 0.0;
    if !shaped {
        return None;
    }
    let (bb, q1, q12, q2, qe) = (b[1], q[0][0], q[1][0], q[1][1], q[2][2]);
    let beta = bb * bb / r;
    let w = small::cubic_roots(alpha * alpha + beta * q2, beta * q1, beta * qe)?;
    let s = w.map(|wk| -small::csqrt(-wk));
    if s.iter().any(|z| z.re.is_nan() || z.re >= 0.0) {
        return None;
    }
    let d2 = -(s[0] + s[1] + s[2]).re;
    let d1 = (s[0] * s[1] + s[0] * s[2] + s[1] * s[2]).re;
    let d0 = -(s[0] * s[1] * s[2]).re;
    // K = [d1, d2 - alpha, -d0] / b, and X's nu row R K / b
    let x12 = r * d1 / (bb * bb);
    let x22 = r * (d2 - alpha) / (bb * bb);
    let x23 = -r * d0 / (bb * bb);
    let x13 = x23 * d2;
    let x33 = -beta * x12 * x23;
    let x11 = x23 + x12 * d2 - q12;
    let x = [[x11, x12, x13], [x12, x22, x23], [x13, x23, x33]];
    small::finite(&x).then_some(x)
}

/// [`dare_siso`] for a DOF's 3-state (integral-augmented) discrete plant: [`dare3_closed`],
/// the doubling when it declines.
pub(crate) fn dare_siso_3(a: &Sq<3>, b: &Col<3>, q: &Sq<3>, r: f64) -> Option<Siso<3>> {
    dare3_closed(a, b, q, r).or_else(|| dare_siso::<3, 6>(a, b, q, r))
}

/// Product of two polynomials in v (coefficients from v^0), truncated to degree 3.
fn poly_mul(p: &[f64; 4], q: &[f64; 4]) -> [f64; 4] {
    let mut out = [0.0; 4];
    for (i, &pi) in p.iter().enumerate() {
        for (j, &qj) in q.iter().enumerate().take(4 - i) {
            out[i + j] += pi * qj;
        }
    }
    out
}

/// A 3-state single-input DARE by discrete spectral factorization in delta = z - 1, for
/// any A, B, Q and R > 0 whose closed-loop poles are distinct (the doubling takes the rest).
///
/// With Delta = A - I (Faddeev-LeVerrier: c1 = tr Delta, c2 its principal 2 x 2 minors,
/// c3 = det Delta), a(z) = det(delta I - Delta) = delta^3 - c1 delta^2 + c2 delta - c3 and
/// n(z) = adj(delta I - Delta) B = delta^2 m_2 + delta m_1 + m_0 with m_2 = B,
/// m_1 = Delta B - c1 B and m_0 = Delta^2 B - c1 Delta B + c2 B, all from Delta's entries
/// (no cancellation near z = 1). The return difference
/// R a(z) a(1/z) + n(1/z)^T Q n(z) = (R + B^T X B) d(z) d(1/z) is the sum over j, k of
/// C_jk delta*^j delta^k with C_jk = R e_j e_k + m_j^T Q m_k and delta* = 1/z - 1; since
/// delta delta* = -v and delta^m + delta*^m = s_m (s_0 = 2, s_1 = v,
/// s_m = v (s_(m-1) + s_(m-2))) it is a cubic in v = z + 1/z - 2. Its roots give the stable poles 1 + delta_k
/// (delta^2 - v delta - v = 0), and K solves the matching d(z) = a(z) + K n(z) coefficient
/// by coefficient; X follows from the closed loop's Stein equation, then the doubling's checks.
pub(super) fn dare3_closed(a: &Sq<3>, b: &Col<3>, q: &Sq<3>, r: f64) -> Option<Siso<3>> {
    if !(r.is_finite() && r > 0.0) {
        return None;
    }
    let mut d = *a;
    small::add_identity(&mut d, -1.0);
    let c1 = d[0][0] + d[1][1] + d[2][2];
    let c2 = d[0][0] * d[1][1] - d[1][0] * d[0][1] + d[0][0] * d[2][2] - d[2][0] * d[0][2]
        + d[1][1] * d[2][2]
        - d[2][1] * d[1][2];
    let c3 = d[0][0] * (d[1][1] * d[2][2] - d[2][1] * d[1][2])
        - d[1][0] * (d[0][1] * d[2][2] - d[2][1] * d[0][2])
        + d[2][0] * (d[0][1] * d[1][2] - d[1][1] * d[0][2]);
    // a(delta) = sum e_k delta^k; n(delta) = sum m_k delta^k
    let e = [-c3, c2, -c1, 1.0];
    let db = small::mul_v(&d, b);
    let ddb = small::mul_v(&d, &db);
    let m: [Col<3>; 4] = [
        [0, 1, 2].map(|i| ddb[i] - c1 * db[i] + c2 * b[i]),
        [0, 1, 2].map(|i| db[i] - c1 * b[i]),
        *b,
        [0.0; 3],
    ];
    let s_m: [[f64; 4]; 4] = [
        [2.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 2.0, 1.0, 0.0],
        [0.0, 0.0, 3.0, 1.0],
    ];
    let mut p = [0.0; 4];
    for j in 0..4 {
        let qm = small::mul_v(q, &m[j]);
        // (-v)^j
        let mut pj = [0.0; 4];
        pj[j] = if j % 2 == 0 { 1.0 } else { -1.0 };
        for k in j..4 {
            let cjk = r * e[j] * e[k] + m[k].iter().zip(&qm).map(|(x, y)| x * y).sum::<f64>();
            let basis = if k == j {
                pj
            } else {
                poly_mul(&pj, &s_m[k - j])
            };
            for (pi, bi) in p.iter_mut().zip(basis) {
                *pi += cjk * bi;
            }
        }
    }
    if p[3] == 0.0 || !p.iter().all(|v| v.is_finite()) {
        return None;
    }
    let v = small::cubic_roots(p[2] / p[3], p[1] / p[3], p[0] / p[3])?;
    let delta = stable_deltas(v)?;
    // d(delta) = delta^3 - sigma1 delta^2 + sigma2 delta - sigma3
    let sigma1 = (delta[0] + delta[1] + delta[2]).re;
    let sigma2 = (delta[0] * delta[1] + delta[0] * delta[2] + delta[1] * delta[2]).re;
    let sigma3 = (delta[0] * delta[1] * delta[2]).re;
    let target = [-sigma3, sigma2, -sigma1];
    // rows k = 0, 1, 2: m_k^T K = target_k - e_k (column-major: column i holds (m_k)_i)
    let mat: Sq<3> = [0, 1, 2].map(|i| [m[0][i], m[1][i], m[2][i]]);
    let mut rhs = [[target[0] - e[0], target[1] - e[1], target[2] - e[2]]];
    if !small::solve(mat, &mut rhs) {
        return None;
    }
    let k = rhs[0];
    let acl = small::sub(a, &small::outer(b, &k));
    let mut qk = small::outer(&k.map(|v| v * r), &k);
    small::add_assign(&mut qk, q);
    let mut x = super::lyapunov::stein_direct::<3, 6>(&small::transpose(&acl), &qk)?;
    small::symmetrize(&mut x);
    dare_siso_accept(a, b, q, r, x)
}
