//! Small dense helpers shared by the solvers: eigenvalues, pole lists, symmetrization.

use nalgebra::{Complex, DMatrix, Schur};

/// Eigenvalues of a real square matrix (real Schur form); `None` if QR did not converge.
pub(crate) fn eigenvalues(a: &DMatrix<f64>) -> Option<Vec<Complex<f64>>> {
    let n = a.nrows();
    if n == 0 {
        return Some(Vec::new());
    }
    if a.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let schur = Schur::try_new(a.clone(), f64::EPSILON, 200 * n)?;
    Some(schur.complex_eigenvalues().iter().copied().collect())
}

/// Poles as `[re, im]`, sorted like ilqg.py `poles_list`: by (re rounded to 1e-9, im).
pub fn poles_list(ev: &[Complex<f64>]) -> Vec<[f64; 2]> {
    let mut v: Vec<[f64; 2]> = ev.iter().map(|z| [z.re, z.im]).collect();
    let key = |p: &[f64; 2]| (p[0] * 1e9).round();
    v.sort_by(|p, q| key(p).total_cmp(&key(q)).then(p[1].total_cmp(&q[1])));
    v
}

/// A residual's norm over its equation's scale (0 for a zero scale: every term is zero).
pub(crate) fn relative_residual(res_norm: f64, scale: f64) -> f64 {
    if scale > 0.0 { res_norm / scale } else { 0.0 }
}

/// (X + X^T) / 2 in place.
pub(crate) fn symmetrize(x: &mut DMatrix<f64>) {
    let n = x.nrows();
    for c in 0..n {
        for r in 0..c {
            let m = 0.5 * (x[(r, c)] + x[(c, r)]);
            x[(r, c)] = m;
            x[(c, r)] = m;
        }
    }
}

/// Largest real part (continuous stability margin, < 0 means stable).
pub(crate) fn spectral_abscissa(ev: &[Complex<f64>]) -> f64 {
    ev.iter().map(|z| z.re).fold(f64::NEG_INFINITY, f64::max)
}

/// Largest modulus (discrete stability margin, < 1 means stable).
pub(crate) fn spectral_radius(ev: &[Complex<f64>]) -> f64 {
    ev.iter().map(|z| z.norm()).fold(0.0, f64::max)
}
