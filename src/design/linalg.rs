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
    let key = |p: &[f64; 2]| ((p[0] * 1e9).round(), p[1]);
    v.sort_by(|a, b| {
        let (ka, kb) = (key(a), key(b));
        ka.0.total_cmp(&kb.0).then(ka.1.total_cmp(&kb.1))
    });
    v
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

/// X + s I in place.
pub(crate) fn add_identity(x: &mut DMatrix<f64>, s: f64) {
    for i in 0..x.nrows().min(x.ncols()) {
        x[(i, i)] += s;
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

// ---------------------------------------------------------------------------------------
// LU kernels for the Riccati doubling (SDA steps and the CARE Cayley start). At n = 6..18
// `nalgebra::LU::solve` clones its right-hand side and sweeps one short column at a time;
// these work in place on column-major slices and do not allocate. Each has one portable
// body, compiled a second time with AVX2+FMA enabled and picked at run time when the CPU has
// them (the only `unsafe` here is that call, behind the feature check). The products stay
// with nalgebra's `gemm` into preallocated buffers: `matrixmultiply` beat plain loop kernels
// from n = 9 on in our measurements.
// ---------------------------------------------------------------------------------------

/// True when the AVX2+FMA builds of the kernels may run on this CPU.
#[inline]
fn simd() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Runs `$body` (an expression using only safe code) through a copy compiled with AVX2+FMA
/// when available.
macro_rules! dispatch {
    ($name:ident ( $($arg:ident : $ty:ty),* ) -> $ret:ty $body:block) => {
        #[inline(always)]
        fn portable($($arg: $ty),*) -> $ret $body
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma")]
        fn accelerated($($arg: $ty),*) -> $ret {
            portable($($arg),*)
        }
        #[cfg(target_arch = "x86_64")]
        if simd() {
            // SAFETY: the CPU supports AVX2 and FMA (checked just above).
            return unsafe { accelerated($($arg),*) };
        }
        return portable($($arg),*);
    };
}

/// `dst` = `src`^T without allocating.
pub(crate) fn transpose_into(src: &DMatrix<f64>, dst: &mut DMatrix<f64>) {
    src.transpose_to(dst);
}

/// In-place LU factorization with partial pivoting of a square matrix, and multi-column
/// solves with it, for the doubling loops: no allocation once the pivot buffer exists.
///
/// Same pivoting rule and singularity test as `nalgebra::LU` (largest |entry| in the column;
/// singular when a pivot is exactly zero).
pub(crate) struct LuWork {
    piv: Vec<usize>,
}

impl LuWork {
    pub(crate) fn new(n: usize) -> Self {
        Self { piv: vec![0; n] }
    }

    /// Factors `a` (n x n) in place into L (unit lower, below the diagonal) and U; false if
    /// singular.
    pub(crate) fn factor(&mut self, a: &mut DMatrix<f64>) -> bool {
        let n = a.nrows();
        debug_assert_eq!(a.ncols(), n);
        self.piv.resize(n, 0);
        lu_factor(a.as_mut_slice(), n, &mut self.piv)
    }

    /// Overwrites every column of `b` with the solution of A x = b, A factored by `factor`.
    pub(crate) fn solve_in_place(&self, lu: &DMatrix<f64>, b: &mut DMatrix<f64>) {
        debug_assert_eq!(b.nrows(), lu.nrows());
        lu_solve(lu.as_slice(), lu.nrows(), &self.piv, b.as_mut_slice());
    }

    /// Solves A X = B for the transposed right-hand side: `bt` holds B^T (r x n) on entry and
    /// X^T on return. Every elimination step is then one contiguous axpy over all r
    /// right-hand sides, which is what the doubling loops want (r = 2n).
    pub(crate) fn solve_transposed_in_place(&self, lu: &DMatrix<f64>, bt: &mut DMatrix<f64>) {
        debug_assert_eq!(bt.ncols(), lu.nrows());
        let r = bt.nrows();
        lu_solve_t(lu.as_slice(), lu.nrows(), &self.piv, bt.as_mut_slice(), r);
    }

    /// A^-1 into `out` (A factored by `factor`).
    pub(crate) fn inverse_into(&self, lu: &DMatrix<f64>, out: &mut DMatrix<f64>) {
        out.fill_with_identity();
        self.solve_in_place(lu, out);
    }
}

fn lu_factor(s: &mut [f64], n: usize, piv: &mut [usize]) -> bool {
    dispatch!(kernel(s: &mut [f64], n: usize, piv: &mut [usize]) -> bool {
        for k in 0..n {
            let col = &s[k * n..(k + 1) * n];
            let mut p = k;
            let mut best = col[k].abs();
            for (i, v) in col.iter().enumerate().skip(k + 1) {
                if v.abs() > best {
                    best = v.abs();
                    p = i;
                }
            }
            piv[k] = p;
            if s[k * n + p] == 0.0 {
                return false;
            }
            if p != k {
                for c in 0..n {
                    s.swap(c * n + k, c * n + p);
                }
            }
            let inv = 1.0 / s[k * n + k];
            for v in &mut s[k * n + k + 1..(k + 1) * n] {
                *v *= inv;
            }
            // rank-1 update of the trailing block, column by column
            let (left, right) = s.split_at_mut((k + 1) * n);
            let lk = &left[k * n + k + 1..(k + 1) * n];
            for cj in right.chunks_exact_mut(n) {
                let ukj = cj[k];
                for (x, l) in cj[k + 1..].iter_mut().zip(lk) {
                    *x -= l * ukj;
                }
            }
        }
        true
    });
}

fn lu_solve(f: &[f64], n: usize, piv: &[usize], b: &mut [f64]) {
    dispatch!(kernel(f: &[f64], n: usize, piv: &[usize], b: &mut [f64]) -> () {
        if n == 0 {
            return;
        }
        for x in b.chunks_exact_mut(n) {
            for (k, &p) in piv.iter().enumerate() {
                if p != k {
                    x.swap(k, p);
                }
            }
        }
        // Each elimination step is applied to every right-hand side before the next one,
        // so the updates in flight are independent.
        // forward: unit lower triangular
        for k in 0..n {
            let lk = &f[k * n + k + 1..(k + 1) * n];
            for x in b.chunks_exact_mut(n) {
                let xk = x[k];
                for (xi, l) in x[k + 1..].iter_mut().zip(lk) {
                    *xi -= l * xk;
                }
            }
        }
        // backward: upper triangular
        for k in (0..n).rev() {
            let uk = &f[k * n..k * n + k];
            let ukk = f[k * n + k];
            for x in b.chunks_exact_mut(n) {
                let xk = x[k] / ukk;
                x[k] = xk;
                for (xi, u) in x[..k].iter_mut().zip(uk) {
                    *xi -= u * xk;
                }
            }
        }
    });
}

fn lu_solve_t(f: &[f64], n: usize, piv: &[usize], bt: &mut [f64], r: usize) {
    dispatch!(kernel(f: &[f64], n: usize, piv: &[usize], bt: &mut [f64], r: usize) -> () {
        if n == 0 || r == 0 {
            return;
        }
        // column k of bt = row k of B (length r, contiguous)
        for (k, &p) in piv.iter().enumerate() {
            if p != k {
                let (lo, hi) = bt.split_at_mut(p * r);
                lo[k * r..(k + 1) * r].swap_with_slice(&mut hi[..r]);
            }
        }
        // forward: unit lower triangular, row_i -= L[i, k] row_k
        for k in 0..n {
            let (head, tail) = bt.split_at_mut((k + 1) * r);
            let xk = &head[k * r..];
            for (i, xi) in tail.chunks_exact_mut(r).enumerate() {
                let l = f[k * n + k + 1 + i];
                for (v, w) in xi.iter_mut().zip(xk) {
                    *v -= l * w;
                }
            }
        }
        // backward: upper triangular, row_k /= U[k, k]; row_i -= U[i, k] row_k (i < k)
        for k in (0..n).rev() {
            let (head, tail) = bt.split_at_mut(k * r);
            let xk = &mut tail[..r];
            let ukk = f[k * n + k];
            for v in xk.iter_mut() {
                *v /= ukk;
            }
            for (i, xi) in head.chunks_exact_mut(r).enumerate() {
                let u = f[k * n + i];
                for (v, w) in xi.iter_mut().zip(xk.iter()) {
                    *v -= u * w;
                }
            }
        }
    });
}
