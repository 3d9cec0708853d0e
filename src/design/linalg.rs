//! Small dense helpers shared by the solvers: eigenvalues, pole lists, symmetrization.

use nalgebra::{Complex, DMatrix, DMatrixView, Schur};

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
    sort_poles(ev.iter().map(|z| [z.re, z.im]).collect())
}

/// The order of [`poles_list`].
pub(crate) fn sort_poles(mut v: Vec<[f64; 2]>) -> Vec<[f64; 2]> {
    // insertion sort (stable; at most 3 poles per DOF, a few dozen), each rounded key
    // computed once
    let (mut stack, mut heap) = ([0.0f64; 32], Vec::new());
    let keys: &mut [f64] = if v.len() <= stack.len() {
        &mut stack[..v.len()]
    } else {
        heap.resize(v.len(), 0.0);
        &mut heap
    };
    for (k, p) in keys.iter_mut().zip(&v) {
        *k = round_half_away(p[0] * 1e9);
    }
    for i in 1..v.len() {
        let (p, kp) = (v[i], keys[i]);
        let mut j = i;
        while j > 0
            && kp
                .total_cmp(&keys[j - 1])
                .then(p[1].total_cmp(&v[j - 1][1]))
                .is_lt()
        {
            v[j] = v[j - 1];
            keys[j] = keys[j - 1];
            j -= 1;
        }
        v[j] = p;
        keys[j] = kp;
    }
    v
}

/// `f64::round` (half away from zero, the sign of zero kept) by a truncating conversion:
/// `round` is a library call on x86-64 without SSE4.1. Exact for every finite value (from
/// 2^52 on every double is an integer); NaN stays NaN.
fn round_half_away(y: f64) -> f64 {
    if y.is_nan() || y.abs() >= 4_503_599_627_370_496.0 {
        return y;
    }
    let t = y as i64 as f64;
    let f = y - t;
    let r = if f >= 0.5 {
        t + 1.0
    } else if f <= -0.5 {
        t - 1.0
    } else {
        t
    };
    r.copysign(y)
}

/// Connected components of the graph on `n` nodes with the given edges, each as its sorted
/// node list, ordered by their smallest node (union-find with path halving).
pub(crate) fn components(
    n: usize,
    edges: impl IntoIterator<Item = (usize, usize)>,
) -> Vec<Vec<usize>> {
    let mut parent: Vec<usize> = (0..n).collect();
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    for (i, j) in edges {
        let (ri, rj) = (root(&mut parent, i), root(&mut parent, j));
        if ri != rj {
            parent[ri.max(rj)] = ri.min(rj);
        }
    }
    let mut out: Vec<Vec<usize>> = Vec::new();
    let mut slot = vec![usize::MAX; n];
    for i in 0..n {
        let r = root(&mut parent, i);
        if slot[r] == usize::MAX {
            slot[r] = out.len();
            out.push(Vec::new());
        }
        out[slot[r]].push(i);
    }
    out
}

/// (row, column) of every nonzero entry of `x`.
pub(crate) fn nonzeros(x: &DMatrix<f64>) -> impl Iterator<Item = (usize, usize)> + '_ {
    x.column_iter().enumerate().flat_map(|(c, col)| {
        col.into_iter()
            .enumerate()
            .filter(|(_, v)| **v != 0.0)
            .map(move |(r, _)| (r, c))
    })
}

/// The submatrix x[rows, cols].
pub(crate) fn select(x: &DMatrix<f64>, rows: &[usize], cols: &[usize]) -> DMatrix<f64> {
    DMatrix::from_fn(rows.len(), cols.len(), |r, c| x[(rows[r], cols[c])])
}

/// x[rows, cols] = block.
pub(crate) fn scatter(x: &mut DMatrix<f64>, rows: &[usize], cols: &[usize], block: &DMatrix<f64>) {
    for (c, &j) in cols.iter().enumerate() {
        for (r, &i) in rows.iter().enumerate() {
            x[(i, j)] = block[(r, c)];
        }
    }
}

/// A residual's norm over its equation's scale (0 for a zero scale: every term is zero).
#[inline]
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
/// when available. Inside the body the constant `FUSED` tells which copy runs; pass it to
/// [`madd`] so that the accelerated copy uses fused multiply-adds (Rust never contracts
/// `x + y * z` on its own, and `mul_add` without hardware FMA is a slow library call).
macro_rules! dispatch {
    ($name:ident ( $($arg:ident : $ty:ty),* ) -> $ret:ty $body:block) => {
        #[inline(always)]
        fn portable($($arg: $ty),*) -> $ret {
            #[allow(dead_code)]
            const FUSED: bool = false;
            $body
        }
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma")]
        fn accelerated($($arg: $ty),*) -> $ret {
            #[allow(dead_code)]
            const FUSED: bool = true;
            $body
        }
        #[cfg(target_arch = "x86_64")]
        if simd() {
            // SAFETY: the CPU supports AVX2 and FMA (checked just above).
            return unsafe { accelerated($($arg),*) };
        }
        return portable($($arg),*);
    };
}

/// x + y z: one fused multiply-add in the FMA build, a multiply and an add otherwise.
#[inline(always)]
fn madd<const FUSED: bool>(x: f64, y: f64, z: f64) -> f64 {
    if FUSED { y.mul_add(z, x) } else { x + y * z }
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
                    *x = madd::<FUSED>(*x, -l, ukj);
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
                    *xi = madd::<FUSED>(*xi, -l, xk);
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
                    *xi = madd::<FUSED>(*xi, -u, xk);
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
                    *v = madd::<FUSED>(*v, -l, *w);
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
                    *v = madd::<FUSED>(*v, -u, *w);
                }
            }
        }
    });
}

// ---------------------------------------------------------------------------------------
// Small matrix products. `matrixmultiply` (behind nalgebra's `gemm` and `*`) packs both
// operands into a freshly allocated, aligned buffer on every call; at n = 6..18 that
// allocation and the packing cost more than the arithmetic. This kernel works on the
// column-major storage in place: register tiles of 8 x 6 and 8 x 4 (then 4-row tiles, and
// single rows/columns below 4), each accumulated over the whole inner dimension and written
// once.
// ---------------------------------------------------------------------------------------

/// A column-major block of contiguous columns: `cols` columns of `rows` entries, column j at
/// `s[j * rows..]`.
#[derive(Clone, Copy)]
pub(crate) struct Cols<'a> {
    s: &'a [f64],
    rows: usize,
    cols: usize,
}

impl<'a> Cols<'a> {
    /// Columns `c0..c0 + w` of `x`.
    pub(crate) fn of(x: &'a DMatrix<f64>, c0: usize, w: usize) -> Self {
        let rows = x.nrows();
        Self {
            s: &x.as_slice()[c0 * rows..(c0 + w) * rows],
            rows,
            cols: w,
        }
    }
}

impl<'a> From<&'a DMatrix<f64>> for Cols<'a> {
    fn from(x: &'a DMatrix<f64>) -> Self {
        Self::of(x, 0, x.ncols())
    }
}

/// C <- beta C + alpha A B with A m x k, B k x n, C m x n (all column-major, contiguous).
/// `beta = 0` overwrites C (its old entries are not read).
///
/// Ragged edges (m or n not a multiple of the tile) are covered by one more full tile
/// shifted back to end at the last row/column, which writes only the entries not yet done.
fn gemm_raw(c: &mut [f64], alpha: f64, a: Cols<'_>, b: Cols<'_>, beta: f64) {
    dispatch!(kernel(c: &mut [f64], alpha: f64, a: Cols<'_>, b: Cols<'_>, beta: f64) -> () {
        let n = b.cols;
        debug_assert_eq!(b.rows, a.cols);
        debug_assert_eq!(c.len(), a.rows * n);
        if n < 4 {
            for j in 0..n {
                column_block::<1, FUSED>(c, alpha, a, b, beta, j, 0);
            }
            return;
        }
        let mut j = 0;
        while j + 6 <= n {
            column_block::<6, FUSED>(c, alpha, a, b, beta, j, 0);
            j += 6;
        }
        if n - j > 4 {
            column_block::<4, FUSED>(c, alpha, a, b, beta, j, 0);
            j += 4;
        }
        if j < n {
            // n >= 4 here: a 4-wide tile ending at column n - 1 covers the rest
            column_block::<4, FUSED>(c, alpha, a, b, beta, n - 4, j - (n - 4));
        }
    });
}

/// Rows of columns `j..j + NR`; only columns from `j + skip_cols` on are written.
#[inline(always)]
fn column_block<const NR: usize, const FUSED: bool>(
    c: &mut [f64],
    alpha: f64,
    a: Cols<'_>,
    b: Cols<'_>,
    beta: f64,
    j: usize,
    skip_cols: usize,
) {
    let m = a.rows;
    let at = Tile {
        i: 0,
        j,
        skip_rows: 0,
        skip_cols,
    };
    if m < 4 {
        for i in 0..m {
            tile::<1, NR, FUSED>(c, alpha, a, b, beta, Tile { i, ..at });
        }
        return;
    }
    let mut i = 0;
    while i + 8 <= m {
        tile::<8, NR, FUSED>(c, alpha, a, b, beta, Tile { i, ..at });
        i += 8;
    }
    if i + 4 <= m {
        tile::<4, NR, FUSED>(c, alpha, a, b, beta, Tile { i, ..at });
        i += 4;
    }
    if i < m {
        let skip_rows = i - (m - 4);
        tile::<4, NR, FUSED>(
            c,
            alpha,
            a,
            b,
            beta,
            Tile {
                i: m - 4,
                skip_rows,
                ..at
            },
        );
    }
}

/// Where an MR x NR tile starts, and how many of its leading rows/columns are already done.
#[derive(Clone, Copy)]
struct Tile {
    i: usize,
    j: usize,
    skip_rows: usize,
    skip_cols: usize,
}

#[inline(always)]
fn tile<const MR: usize, const NR: usize, const FUSED: bool>(
    c: &mut [f64],
    alpha: f64,
    a: Cols<'_>,
    b: Cols<'_>,
    beta: f64,
    t: Tile,
) {
    let (m, k) = (a.rows, a.cols);
    let (i, j) = (t.i, t.j);
    let mut acc = [[0.0f64; MR]; NR];
    for p in 0..k {
        let mut av = [0.0f64; MR];
        av.copy_from_slice(&a.s[p * m + i..p * m + i + MR]);
        for (jj, col) in acc.iter_mut().enumerate() {
            let bv = b.s[(j + jj) * k + p];
            for (x, y) in col.iter_mut().zip(av) {
                *x = madd::<FUSED>(*x, y, bv);
            }
        }
    }
    for (jj, col) in acc.iter().enumerate().skip(t.skip_cols) {
        let dst = &mut c[(j + jj) * m + i + t.skip_rows..(j + jj) * m + i + MR];
        let src = &col[t.skip_rows..];
        if beta == 0.0 {
            for (d, x) in dst.iter_mut().zip(src) {
                *d = alpha * x;
            }
        } else {
            for (d, x) in dst.iter_mut().zip(src) {
                *d = beta * *d + alpha * x;
            }
        }
    }
}

/// From this many multiply-adds on, `matrixmultiply`'s packed AVX-512/AVX2 kernels win over
/// the tile kernel despite their buffer allocation (measured: 18x18x18 about even, 15x15x30
/// 25 % faster there, 9x9x18 20 % slower).
const LARGE_PRODUCT: usize = 6000;

/// `c` <- beta `c` + alpha A B for small matrices, without allocating (see above).
pub(crate) fn gemm<'a, 'b>(
    c: &mut DMatrix<f64>,
    alpha: f64,
    a: impl Into<Cols<'a>>,
    b: impl Into<Cols<'b>>,
    beta: f64,
) {
    let (a, b) = (a.into(), b.into());
    assert!(
        a.cols == b.rows && c.nrows() == a.rows && c.ncols() == b.cols,
        "gemm: shape mismatch"
    );
    if a.rows * a.cols * b.cols >= LARGE_PRODUCT {
        let av = DMatrixView::from_slice(a.s, a.rows, a.cols);
        let bv = DMatrixView::from_slice(b.s, b.rows, b.cols);
        c.gemm(alpha, &av, &bv, beta);
        return;
    }
    gemm_raw(c.as_mut_slice(), alpha, a, b, beta);
}

/// A B into a new matrix.
pub(crate) fn mul<'a, 'b>(a: impl Into<Cols<'a>>, b: impl Into<Cols<'b>>) -> DMatrix<f64> {
    let (a, b) = (a.into(), b.into());
    let mut c = DMatrix::zeros(a.rows, b.cols);
    gemm(&mut c, 1.0, a, b, 0.0);
    c
}

#[cfg(test)]
mod kernel_tests {
    use super::*;

    #[test]
    fn round_half_away_is_f64_round() {
        let mut seed = 0x9e37_79b9_7f4a_7c15u64;
        let mut cases = vec![
            0.5,
            -0.5,
            1.5,
            -1.5,
            2.5,
            0.49999999999999994,
            -0.3,
            -0.0,
            0.0,
            4.5e15,
            -4.6e15,
            1e300,
            f64::MAX,
            f64::MIN_POSITIVE,
            4503599627370495.5,
            -4503599627370495.5,
        ];
        for _ in 0..20000 {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            let x = f64::from_bits(seed);
            if x.is_finite() {
                cases.push(x);
                cases.push((x * 1e-300).clamp(-1e12, 1e12));
            }
        }
        for y in cases {
            assert_eq!(
                round_half_away(y).to_bits(),
                y.round().to_bits(),
                "{y:e} {} {}",
                round_half_away(y),
                y.round()
            );
        }
        assert!(round_half_away(f64::NAN).is_nan());
    }

    #[test]
    fn gemm_matches_nalgebra_for_every_tile_shape_and_the_large_path() {
        for (m, k, n) in [
            (1, 1, 1),
            (3, 5, 2),
            (8, 4, 4),
            (9, 9, 9),
            (13, 7, 18),
            (15, 15, 6),
            (5, 3, 5),
            (7, 6, 7),
            (11, 4, 10),
            (18, 18, 20),
        ] {
            let a = DMatrix::from_fn(m, k, |r, c| (r as f64 * 0.7 - c as f64 * 0.3).sin());
            let b = DMatrix::from_fn(k, n, |r, c| (r as f64 * 0.2 + c as f64 * 1.1).cos());
            let c0 = DMatrix::from_fn(m, n, |r, c| (r + 2 * c) as f64);
            let mut c = c0.clone();
            gemm(&mut c, -0.5, &a, &b, 2.0);
            let want = &c0 * 2.0 - (&a * &b) * 0.5;
            assert!((c - &want).norm() <= 1e-13 * want.norm(), "{m}x{k}x{n}");
            assert!((mul(&a, &b) - &a * &b).norm() <= 1e-13 * (&a * &b).norm());
        }
    }
}
