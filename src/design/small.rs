//! Fixed-size N x N matrices on the stack for the per-block doubling loops (blocks of a
//! split problem are 2..5 wide): no allocation, no bounds checks, loops the compiler unrolls.
//! Column-major, `m[c][r]`.

// Index loops: the elimination reads clearer as the textbook's subscripts.
#![allow(clippy::needless_range_loop)]

use nalgebra::DMatrix;

pub(crate) type Sq<const N: usize> = [[f64; N]; N];

pub(crate) fn from_dm<const N: usize>(x: &DMatrix<f64>) -> Sq<N> {
    debug_assert_eq!(x.shape(), (N, N));
    let mut m = [[0.0; N]; N];
    for (c, col) in m.iter_mut().enumerate() {
        col.copy_from_slice(&x.as_slice()[c * N..(c + 1) * N]);
    }
    m
}

pub(crate) fn to_dm<const N: usize>(m: &Sq<N>) -> DMatrix<f64> {
    DMatrix::from_fn(N, N, |r, c| m[c][r])
}

/// A B.
#[inline(always)]
pub(crate) fn mul<const N: usize>(a: &Sq<N>, b: &Sq<N>) -> Sq<N> {
    let mut out = [[0.0; N]; N];
    for (o, bc) in out.iter_mut().zip(b) {
        for (p, &bp) in bc.iter().enumerate() {
            for (x, &ap) in o.iter_mut().zip(&a[p]) {
                *x += ap * bp;
            }
        }
    }
    out
}

/// A^T B.
#[inline(always)]
pub(crate) fn mul_tn<const N: usize>(a: &Sq<N>, b: &Sq<N>) -> Sq<N> {
    let mut out = [[0.0; N]; N];
    for (o, bc) in out.iter_mut().zip(b) {
        for (x, ac) in o.iter_mut().zip(a) {
            *x = ac.iter().zip(bc).map(|(u, v)| u * v).sum();
        }
    }
    out
}

/// A^T.
#[inline(always)]
pub(crate) fn transpose<const N: usize>(a: &Sq<N>) -> Sq<N> {
    let mut out = [[0.0; N]; N];
    for (c, col) in a.iter().enumerate() {
        for (r, &v) in col.iter().enumerate() {
            out[r][c] = v;
        }
    }
    out
}

/// (X + X^T) / 2 in place.
#[inline(always)]
pub(crate) fn symmetrize<const N: usize>(x: &mut Sq<N>) {
    for c in 0..N {
        for r in 0..c {
            let m = 0.5 * (x[c][r] + x[r][c]);
            x[c][r] = m;
            x[r][c] = m;
        }
    }
}

/// Frobenius norm.
#[inline(always)]
pub(crate) fn norm<const N: usize>(x: &Sq<N>) -> f64 {
    x.iter().flatten().map(|v| v * v).sum::<f64>().sqrt()
}

/// X + Y in place.
#[inline(always)]
pub(crate) fn add_assign<const N: usize>(x: &mut Sq<N>, y: &Sq<N>) {
    for (xc, yc) in x.iter_mut().zip(y) {
        for (u, v) in xc.iter_mut().zip(yc) {
            *u += v;
        }
    }
}

/// Overwrites `b1`, `b2` with W^-1 `b1`, W^-1 `b2` (Gaussian elimination with partial
/// pivoting, the pivot rule of `nalgebra::LU`); false if W is singular (a zero pivot).
#[inline(always)]
pub(crate) fn solve2<const N: usize>(mut w: Sq<N>, b1: &mut Sq<N>, b2: &mut Sq<N>) -> bool {
    for k in 0..N {
        let mut p = k;
        let mut best = w[k][k].abs();
        for i in k + 1..N {
            if w[k][i].abs() > best {
                best = w[k][i].abs();
                p = i;
            }
        }
        if w[k][p] == 0.0 {
            return false;
        }
        if p != k {
            for c in 0..N {
                w[c].swap(k, p);
                b1[c].swap(k, p);
                b2[c].swap(k, p);
            }
        }
        let inv = 1.0 / w[k][k];
        for i in k + 1..N {
            let l = w[k][i] * inv;
            for c in k + 1..N {
                w[c][i] -= l * w[c][k];
            }
            for c in 0..N {
                b1[c][i] -= l * b1[c][k];
                b2[c][i] -= l * b2[c][k];
            }
        }
    }
    for k in (0..N).rev() {
        let inv = 1.0 / w[k][k];
        for c in 0..N {
            b1[c][k] *= inv;
            b2[c][k] *= inv;
        }
        for i in 0..k {
            let u = w[k][i];
            for c in 0..N {
                b1[c][i] -= u * b1[c][k];
                b2[c][i] -= u * b2[c][k];
            }
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kernels_match_nalgebra() {
        // a dominant cyclic off-diagonal: the pivoting swaps rows, the matrix is well conditioned
        let a = DMatrix::from_fn(3, 3, |r, c| {
            (r as f64 * 0.7 - c as f64 * 0.3).sin() + if (r + 1) % 3 == c { 5.0 } else { 0.0 }
        });
        let b = DMatrix::from_fn(3, 3, |r, c| (r as f64 * 0.2 + c as f64 * 1.1).cos());
        let (sa, sb) = (from_dm::<3>(&a), from_dm::<3>(&b));
        assert!((to_dm(&mul(&sa, &sb)) - &a * &b).norm() < 1e-14);
        assert!((to_dm(&mul_tn(&sa, &sb)) - a.transpose() * &b).norm() < 1e-14);
        assert_eq!(to_dm(&transpose(&sa)), a.transpose());
        let (mut x1, mut x2) = (sb, sa);
        assert!(solve2(sa, &mut x1, &mut x2));
        let inv = a.clone().try_inverse().unwrap();
        assert!((to_dm(&x1) - &inv * &b).norm() < 1e-12);
        assert!((to_dm(&x2) - &inv * &a).norm() < 1e-12);
        assert!(!solve2(
            [[0.0; 2]; 2],
            &mut [[1.0; 2]; 2],
            &mut [[1.0; 2]; 2]
        ));
    }
}
