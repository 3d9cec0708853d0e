//! Fixed-size N x N matrices on the stack for the per-block doubling loops (blocks of a
//! split problem are 2..5 wide): no allocation, no bounds checks, loops the compiler unrolls.
//! Column-major, `m[c][r]`.

// Index loops: the elimination reads clearer as the textbook's subscripts.
#![allow(clippy::needless_range_loop)]

use nalgebra::{Complex, DMatrix};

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

/// Overwrites `b1`, `b2` with W^-1 `b1`, W^-1 `b2` ([`solve_blocks`]); false if W is
/// singular (a zero pivot).
#[inline(always)]
pub(crate) fn solve2<const N: usize>(w: Sq<N>, b1: &mut Sq<N>, b2: &mut Sq<N>) -> bool {
    solve_blocks(w, [b1, b2])
}

/// A vector of N entries.
pub(crate) type Col<const N: usize> = [f64; N];

/// The N x N identity.
#[inline(always)]
pub(crate) fn identity<const N: usize>() -> Sq<N> {
    let mut m = [[0.0; N]; N];
    for (i, col) in m.iter_mut().enumerate() {
        col[i] = 1.0;
    }
    m
}

/// X + s I in place.
#[inline(always)]
pub(crate) fn add_identity<const N: usize>(x: &mut Sq<N>, s: f64) {
    for (i, col) in x.iter_mut().enumerate() {
        col[i] += s;
    }
}

/// s X.
#[inline(always)]
pub(crate) fn scale<const N: usize>(x: &Sq<N>, s: f64) -> Sq<N> {
    x.map(|col| col.map(|v| v * s))
}

/// X - Y.
#[inline(always)]
pub(crate) fn sub<const N: usize>(x: &Sq<N>, y: &Sq<N>) -> Sq<N> {
    let mut out = *x;
    for (oc, yc) in out.iter_mut().zip(y) {
        for (u, v) in oc.iter_mut().zip(yc) {
            *u -= v;
        }
    }
    out
}

/// u v^T.
#[inline(always)]
pub(crate) fn outer<const N: usize>(u: &Col<N>, v: &Col<N>) -> Sq<N> {
    v.map(|vc| u.map(|ur| ur * vc))
}

/// A v.
#[inline(always)]
pub(crate) fn mul_v<const N: usize>(a: &Sq<N>, v: &Col<N>) -> Col<N> {
    let mut out = [0.0; N];
    for (col, &vc) in a.iter().zip(v) {
        for (o, &x) in out.iter_mut().zip(col) {
            *o += x * vc;
        }
    }
    out
}

/// A^T v (v^T A as a column).
#[inline(always)]
pub(crate) fn mul_tv<const N: usize>(a: &Sq<N>, v: &Col<N>) -> Col<N> {
    a.map(|col| col.iter().zip(v).map(|(x, y)| x * y).sum())
}

/// Euclidean norm of a vector.
#[inline(always)]
pub(crate) fn norm_v<const N: usize>(v: &Col<N>) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// True when every entry is finite.
#[inline(always)]
pub(crate) fn finite<const N: usize>(x: &Sq<N>) -> bool {
    x.iter().flatten().all(|v| v.is_finite())
}

/// Overwrites the K columns of `b` (N x K, column-major) with W^-1 `b` ([`solve_blocks`]);
/// false if W is singular.
#[inline(always)]
pub(crate) fn solve<const N: usize, const K: usize>(w: Sq<N>, b: &mut [[f64; N]; K]) -> bool {
    solve_blocks(w, [b])
}

/// Overwrites every column of the B blocks of right-hand sides (each N x K, column-major)
/// with W^-1 times it: Gaussian elimination with partial pivoting (the pivot rule of
/// `nalgebra::LU`), each row operation applied to W and then to every column in turn;
/// false if W is singular (a zero pivot).
#[inline(always)]
fn solve_blocks<const N: usize, const K: usize, const B: usize>(
    mut w: Sq<N>,
    mut bs: [&mut [[f64; N]; K]; B],
) -> bool {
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
            }
            for b in bs.iter_mut() {
                for col in b.iter_mut() {
                    col.swap(k, p);
                }
            }
        }
        let inv = 1.0 / w[k][k];
        for i in k + 1..N {
            let l = w[k][i] * inv;
            for c in k + 1..N {
                w[c][i] -= l * w[c][k];
            }
            for b in bs.iter_mut() {
                for col in b.iter_mut() {
                    col[i] -= l * col[k];
                }
            }
        }
    }
    for k in (0..N).rev() {
        let inv = 1.0 / w[k][k];
        for b in bs.iter_mut() {
            for col in b.iter_mut() {
                col[k] *= inv;
                for i in 0..k {
                    col[i] -= w[k][i] * col[k];
                }
            }
        }
    }
    true
}

/// W^-1, or `None` if W is singular.
#[inline(always)]
pub(crate) fn inverse<const N: usize>(w: &Sq<N>) -> Option<Sq<N>> {
    let mut x = identity::<N>();
    solve(*w, &mut x).then_some(x)
}

/// Eigenvalues of a real N x N matrix: closed forms for N <= 3 ([`eigenvalues3`]), the real
/// Schur form of `linalg` above; `None` if an entry is not finite or QR did not converge.
pub(crate) fn eigenvalues<const N: usize>(a: &Sq<N>) -> Option<[Complex<f64>; N]> {
    if !finite(a) {
        return None;
    }
    let mut out = [Complex::new(0.0, 0.0); N];
    match N {
        1 => out[0] = Complex::new(a[0][0], 0.0),
        2 => {
            // [[p, q], [r, s]]: (p + s) / 2 +- sqrt(((p - s) / 2)^2 + q r), the larger real
            // root first and the other from the determinant (no cancellation)
            let (p, q, r, s) = (a[0][0], a[1][0], a[0][1], a[1][1]);
            let half = 0.5 * (p + s);
            let disc = (0.5 * (p - s)).powi(2) + q * r;
            if disc >= 0.0 {
                let root = disc.sqrt();
                let big = half + root.copysign(half);
                let other = if big != 0.0 {
                    (p * s - q * r) / big
                } else {
                    half - root.copysign(half)
                };
                out[0] = Complex::new(big, 0.0);
                out[1] = Complex::new(other, 0.0);
            } else {
                let im = (-disc).sqrt();
                out[0] = Complex::new(half, im);
                out[1] = Complex::new(half, -im);
            }
        }
        3 => {
            let a3 = [0, 1, 2].map(|c| [a[c][0], a[c][1], a[c][2]]);
            match eigenvalues3(&a3) {
                Some(ev) => out.copy_from_slice(&ev),
                None => {
                    let m = nalgebra::Matrix3::from_fn(|r, c| a3[c][r]);
                    let schur = nalgebra::Schur::try_new(m, f64::EPSILON, 600)?;
                    out.copy_from_slice(schur.complex_eigenvalues().as_slice());
                }
            }
        }
        _ => {
            let ev = super::linalg::eigenvalues(&to_dm(a))?;
            out.copy_from_slice(&ev);
        }
    }
    Some(out)
}

/// Eigenvalues of a 3 x 3 matrix from its characteristic polynomial, centred first on
/// tr(A) / 3 so that a cluster (the poles of a discrete loop near z = 1) becomes roots of
/// similar size around 0. The depressed cubic t^3 + p t + q = 0 is solved by Cardano's
/// formula (one real root; the larger cube root first, so no cancellation) or the
/// trigonometric one (three real roots), and each real root gets two Newton steps on the
/// cubic. Accurate to a few ulps of ||A|| for the well-separated poles of a regulator or
/// filter (`tests::eigenvalues3_match_schur`). `None` when the roots are close to a multiple
/// root (the polynomial's roots then carry only sqrt(eps) of accuracy; the caller uses the
/// Schur form) or not finite.
fn eigenvalues3(a: &Sq<3>) -> Option<[Complex<f64>; 3]> {
    let sigma = (a[0][0] + a[1][1] + a[2][2]) / 3.0;
    let mut b = *a;
    add_identity(&mut b, -sigma);
    // b_rc = b[c][r]; t^3 + c2 t^2 + c1 t + c0 = det(t I - B)
    let c2 = -(b[0][0] + b[1][1] + b[2][2]);
    let c1 = b[0][0] * b[1][1] - b[1][0] * b[0][1] + b[0][0] * b[2][2] - b[2][0] * b[0][2]
        + b[1][1] * b[2][2]
        - b[2][1] * b[1][2];
    let det = b[0][0] * (b[1][1] * b[2][2] - b[2][1] * b[1][2])
        - b[1][0] * (b[0][1] * b[2][2] - b[2][1] * b[0][2])
        + b[2][0] * (b[0][1] * b[1][2] - b[1][1] * b[0][2]);
    let c0 = -det;
    cubic_roots(c2, c1, c0).map(|t| t.map(|z| Complex::new(sigma + z.re, z.im)))
}

/// The roots of t^3 + c2 t^2 + c1 t + c0 (see [`eigenvalues3`]); `None` near a multiple
/// root or when not finite.
pub(crate) fn cubic_roots(c2: f64, c1: f64, c0: f64) -> Option<[Complex<f64>; 3]> {
    let f = |t: f64| ((t + c2) * t + c1) * t + c0;
    let df = |t: f64| (3.0 * t + 2.0 * c2) * t + c1;
    let polish = |mut t: f64| {
        for _ in 0..2 {
            let d = df(t);
            if d != 0.0 {
                let next = t - f(t) / d;
                if next.is_finite() && f(next).abs() <= f(t).abs() {
                    t = next;
                }
            }
        }
        t
    };
    // t = s - c2 / 3: s^3 + p s + q = 0
    let shift = -c2 / 3.0;
    let p = c1 - c2 * c2 / 3.0;
    let q = (2.0 * c2 * c2 * c2 - 9.0 * c2 * c1) / 27.0 + c0;
    let disc = (q / 2.0).powi(2) + (p / 3.0).powi(3);
    if disc.abs() <= 1e-6 * ((q / 2.0).powi(2) + (p / 3.0).abs().powi(3)) {
        return None;
    }
    let out = if disc > 0.0 {
        let u = (-q / 2.0 - disc.sqrt().copysign(q)).cbrt();
        let v = if u != 0.0 { -p / (3.0 * u) } else { 0.0 };
        let t1 = polish(u + v + shift);
        // the other two: t^2 + e1 t + e0 = cubic / (t - t1)
        let e1 = c2 + t1;
        let e0 = if t1 != 0.0 { -c0 / t1 } else { c1 + t1 * e1 };
        let re = -e1 / 2.0;
        let im2 = e0 - re * re;
        let t1 = Complex::new(t1, 0.0);
        if im2 > 0.0 {
            let im = im2.sqrt();
            [t1, Complex::new(re, im), Complex::new(re, -im)]
        } else {
            let root = (-im2).sqrt();
            let big = re + root.copysign(re);
            let other = if big != 0.0 {
                e0 / big
            } else {
                re - root.copysign(re)
            };
            [t1, Complex::new(big, 0.0), Complex::new(other, 0.0)]
        }
    } else {
        let m = 2.0 * (-p / 3.0).sqrt();
        let arg = (3.0 * q / (p * m)).clamp(-1.0, 1.0);
        let theta = arg.acos() / 3.0;
        let tau = 2.0 * std::f64::consts::PI / 3.0;
        [0.0, 1.0, 2.0].map(|k| Complex::new(polish(m * (theta - tau * k).cos() + shift), 0.0))
    };
    out.iter()
        .all(|z| z.re.is_finite() && z.im.is_finite())
        .then_some(out)
}

/// An R x C matrix on the stack, column-major (`m[c][r]`); `Sq<N>` is `Mat<N, N>`.
pub(crate) type Mat<const R: usize, const C: usize> = [[f64; R]; C];

/// A B for rectangular blocks.
#[inline(always)]
pub(crate) fn mat_mul<const R: usize, const K: usize, const C: usize>(
    a: &Mat<R, K>,
    b: &Mat<K, C>,
) -> Mat<R, C> {
    let mut out = [[0.0; R]; C];
    for (o, bc) in out.iter_mut().zip(b) {
        for (p, &bp) in bc.iter().enumerate() {
            for (x, &ap) in o.iter_mut().zip(&a[p]) {
                *x += ap * bp;
            }
        }
    }
    out
}

/// A^T for a rectangular block.
#[inline(always)]
pub(crate) fn mat_t<const R: usize, const C: usize>(a: &Mat<R, C>) -> Mat<C, R> {
    let mut out = [[0.0; C]; R];
    for (c, col) in a.iter().enumerate() {
        for (r, &v) in col.iter().enumerate() {
            out[r][c] = v;
        }
    }
    out
}

/// X + Y for rectangular blocks, in place.
#[inline(always)]
pub(crate) fn mat_add<const R: usize, const C: usize>(x: &mut Mat<R, C>, y: &Mat<R, C>) {
    for (xc, yc) in x.iter_mut().zip(y) {
        for (u, v) in xc.iter_mut().zip(yc) {
            *u += v;
        }
    }
}

/// Frobenius norm of a rectangular block.
#[inline(always)]
pub(crate) fn mat_norm<const R: usize, const C: usize>(x: &Mat<R, C>) -> f64 {
    x.iter().flatten().map(|v| v * v).sum::<f64>().sqrt()
}

/// The principal square root of a complex number with real square roots only (no polar
/// form: `Complex::sqrt` goes through atan2, hypot and sincos).
#[inline]
pub(crate) fn csqrt(z: Complex<f64>) -> Complex<f64> {
    if z.im == 0.0 {
        return if z.re >= 0.0 {
            Complex::new(z.re.sqrt(), z.im)
        } else {
            Complex::new(0.0, (-z.re).sqrt().copysign(z.im))
        };
    }
    // |z| by hypot only where squaring could overflow or underflow
    let big = z.re.abs().max(z.im.abs());
    let m = if (1e-150..1e150).contains(&big) {
        (z.re * z.re + z.im * z.im).sqrt()
    } else {
        z.re.hypot(z.im)
    };
    let t = (0.5 * (m + z.re.abs())).sqrt();
    if z.re >= 0.0 {
        Complex::new(t, z.im / (2.0 * t))
    } else {
        Complex::new(z.im.abs() / (2.0 * t), t.copysign(z.im))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eigenvalues3_match_schur() {
        let sorted = |mut v: Vec<Complex<f64>>| {
            v.sort_by(|a, b| a.re.total_cmp(&b.re).then(a.im.total_cmp(&b.im)));
            v
        };
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        };
        let mut cases: Vec<Sq<3>> = vec![
            // a continuous integral regulator's closed loop, and the discrete one near z = 1
            [[0.0, -0.16, -1.0], [1.0, -0.63, 0.0], [0.0, 0.004, 0.0]],
            [
                [1.0, -0.0032, -0.02],
                [0.02, 0.9874, 0.0],
                [0.0, 0.00008, 1.0],
            ],
            // three real roots, a double root, diagonal
            [[2.0, 0.0, 0.0], [1.0, 3.0, 0.0], [0.5, 0.2, -1.0]],
            [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 2.0]],
        ];
        for _ in 0..2000 {
            cases.push([
                [next(), next(), next()],
                [next(), next(), next()],
                [next(), next(), next()],
            ]);
        }
        // the loops' poles are distinct: the closed form itself answers
        assert!(eigenvalues3(&cases[0]).is_some() && eigenvalues3(&cases[1]).is_some());
        assert!(
            eigenvalues3(&cases[3]).is_none(),
            "a double root goes to the Schur form"
        );
        for a in &cases {
            let got = sorted(eigenvalues(a).unwrap().to_vec());
            let want = sorted(crate::design::linalg::eigenvalues(&to_dm(a)).unwrap());
            let size = norm(a);
            for (g, w) in got.iter().zip(&want) {
                assert!((g - w).norm() <= 1e-9 * size, "{a:?}: {got:?} vs {want:?}");
            }
        }
    }

    #[test]
    fn csqrt_matches_the_polar_form() {
        for (re, im) in [
            (4.0, 0.0),
            (-4.0, 0.0),
            (-4.0, -0.0),
            (0.0, 2.0),
            (3.0, -4.0),
            (-3.0, 4.0),
            (-1e-9, 3e-12),
            (1e-300, 1e-300),
        ] {
            let z = Complex::new(re, im);
            let (got, want) = (csqrt(z), z.sqrt());
            assert!(
                (got - want).norm() <= 1e-15 * want.norm(),
                "{z}: {got} vs {want}"
            );
        }
    }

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
