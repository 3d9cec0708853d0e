//! The filter's per-sample products on column-major slices (2n states, n measured DOFs).
//!
//! Each kernel is instantiated for n = 1..=6 (`by_dofs!`), so every loop has a length the
//! compiler knows (unrolled, vectorized, no bounds checks), and sums every element in the
//! order of the nalgebra call it replaces: the numbers are those of the dense calls
//! (tests below, `==` element by element; tests/step_exact.rs bit for bit). The time
//! update also skips Ad's exact zeros (a decoupled design's ZOH is per-DOF 2x2 blocks: 3n
//! of its 4n^2 entries are non-zero); a skipped product is a signed zero added to a sum,
//! which changes at most the sign of an exactly zero result.

use nalgebra::DMatrix;

use super::RejectReason;
use crate::control::frame::{DofLayout, HeadingTrig};
use crate::fixed::{arr, arr_mut, by_dofs, cols, cols_mut};

/// A matrix's non-zero entries, row by row, columns ascending.
#[derive(Debug, Clone)]
pub(super) struct SparseRows {
    /// Row i's entries are `entries[start[i]..start[i + 1]]`.
    start: Vec<usize>,
    /// (column, value).
    entries: Vec<(usize, f64)>,
}

impl SparseRows {
    pub(super) fn new(a: &DMatrix<f64>) -> SparseRows {
        let mut start = Vec::with_capacity(a.nrows() + 1);
        let mut entries = Vec::new();
        for row in a.row_iter() {
            start.push(entries.len());
            entries.extend(row.iter().copied().enumerate().filter(|&(_, v)| v != 0.0));
        }
        start.push(entries.len());
        SparseRows { start, entries }
    }

    fn row(&self, i: usize) -> &[(usize, f64)] {
        &self.entries[self.start[i]..self.start[i + 1]]
    }
}

/// out <- Wd + Ad Pb Ad^T (2n x 2n), the time update's covariance (REPORT sec. 5). Each
/// element is summed in the order of nalgebra's `quadform_tr_with_workspace` (W = Ad Pb over
/// k ascending, then out = Wd + sum over j ascending of W[:, j] Ad[c, j]), here as axpys
/// over Ad's non-zero rows: W^T[:, i] = sum_k Ad[i, k] Pb^T[:, k], then
/// out[:, c] = Wd[:, c] + sum_j Ad[c, j] W[:, j].
fn quadform_fixed<const N: usize, const M: usize>(
    out: &mut [f64],
    wd: &[f64],
    ad: &SparseRows,
    pb: &[f64],
) {
    let pbt = transpose(cols::<M, M>(pb));
    let mut wt = [[0.0; M]; M];
    for (i, wti) in wt.iter_mut().enumerate() {
        for &(k, a) in ad.row(i) {
            axpy(wti, a, &pbt[k]);
        }
    }
    let w = transpose(&wt);
    out.copy_from_slice(wd);
    for (c, oc) in cols_mut::<M, M>(out).iter_mut().enumerate() {
        for &(j, a) in ad.row(c) {
            axpy(oc, a, &w[j]);
        }
    }
}

fn transpose<const M: usize>(a: &[[f64; M]; M]) -> [[f64; M]; M] {
    let mut t = [[0.0; M]; M];
    for (c, ac) in a.iter().enumerate() {
        for (r, &x) in ac.iter().enumerate() {
            t[r][c] = x;
        }
    }
    t
}

/// The operands of one nominal time update (REPORT sec. 5) besides the state.
pub(super) struct TimeUpdate<'a> {
    pub ad: &'a SparseRows,
    pub wd: &'a [f64],
    /// Bd tau (2n).
    pub bu: &'a [f64],
    pub layout: &'a DofLayout,
    /// T(psi_hat) of the state before the update.
    pub psi: HeadingTrig,
}

/// One time update in NED through body-aligned coordinates: x_b = T_s^T x, P_b = T_s^T P T_s;
/// x_b+ = Ad x_b + Bd tau, P_b+ = Ad P_b Ad^T + Wd; back with T_s; P+ symmetrized. The
/// operations of `DofLayout::rotate_state_*`, [`add_mul_vec`], [`quadform_fixed`] and
/// [`symmetrize`] in that order, on stack copies.
pub(super) fn time_update(
    x_out: &mut [f64],
    p_out: &mut [f64],
    x: &[f64],
    p: &[f64],
    t: &TimeUpdate<'_>,
    n: usize,
) {
    by_dofs!(n, time_update_fixed(x_out, p_out, x, p, t))
}

fn time_update_fixed<const N: usize, const M: usize>(
    x_out: &mut [f64],
    p_out: &mut [f64],
    x: &[f64],
    p: &[f64],
    t: &TimeUpdate<'_>,
) {
    let mut xb = *arr::<M>(x);
    t.layout.rotate_state_slice(&mut xb, t.psi, true);
    let mut pb = *cols::<M, M>(p);
    t.layout.rotate_cov_cols(&mut pb, t.psi, true, &[0, N]);
    x_out.copy_from_slice(t.bu);
    add_mul_vec(x_out, t.ad, &xb);
    quadform_fixed::<N, M>(p_out, t.wd, t.ad, pb.as_flattened());
    t.layout.rotate_state_slice(x_out, t.psi, false);
    t.layout
        .rotate_cov_cols(cols_mut::<M, M>(p_out), t.psi, false, &[0, N]);
    symmetrize_fixed::<N, M>(p_out);
}

/// x <- x + Ad xb (2n), nalgebra's `gemv` order (k ascending in each row).
pub(super) fn add_mul_vec(x: &mut [f64], ad: &SparseRows, xb: &[f64]) {
    for (i, xi) in x.iter_mut().enumerate() {
        for &(k, a) in ad.row(i) {
            *xi += a * xb[k];
        }
    }
}

/// Joseph form for C = [I 0] (REPORT sec. 5): P <- (I - K C) P (I - K C)^T + K V K^T, with
/// kt = K^T (n x 2n) and v = V (n x n). Each factor I - K C is a rank-n update (M C^T = the
/// first n columns of M); every element is summed in the order of
/// `tmp.gemm_tr(-1, kt, P[0..n, :], 1)`, `P.gemm(-1, tmp[:, 0..n], kt, 1)`,
/// `vkt.gemm(1, V, kt, 0)` and `P.gemm_tr(1, kt, vkt, 1)` (nalgebra's own loops for
/// n <= 5), here as column axpys.
pub(super) fn joseph(p: &mut [f64], kt: &[f64], v: &[f64], n: usize) {
    by_dofs!(n, joseph_fixed(p, kt, v))
}

fn joseph_fixed<const N: usize, const M: usize>(p: &mut [f64], kt: &[f64], v: &[f64]) {
    let p = cols_mut::<M, M>(p);
    let kt = cols::<N, M>(kt);
    let v = cols::<N, N>(v);
    let mut k = [[0.0; M]; N];
    for (r, ktr) in kt.iter().enumerate() {
        for (ki, &x) in k.iter_mut().zip(ktr) {
            ki[r] = x;
        }
    }
    // tmp = P - K (C P): tmp[:, c] = P[:, c] - sum_i K[:, i] P[i, c] (the sum from +0)
    let mut tmp = [[0.0; M]; M];
    for (tc, pc) in tmp.iter_mut().zip(p.iter()) {
        let mut acc = [0.0; M];
        for (ki, &pic) in k.iter().zip(pc) {
            axpy(&mut acc, pic, ki);
        }
        for ((t, &x), &a) in tc.iter_mut().zip(pc).zip(&acc) {
            *t = x - a;
        }
    }
    for ((pc, ktc), tc) in p.iter_mut().zip(kt).zip(&tmp) {
        // P = tmp - (tmp C^T) K^T: P[:, c] = tmp[:, c] + sum_i (-tmp[:, i]) kt[i, c]
        *pc = *tc;
        for (ti, &x) in tmp.iter().zip(ktc) {
            for (y, &t) in pc.iter_mut().zip(ti) {
                *y += -t * x;
            }
        }
        // (V K^T)[:, c] = V[:, 0] kt[0, c] + sum_{i >= 1} V[:, i] kt[i, c]
        let mut vk = [0.0; N];
        for (y, &x) in vk.iter_mut().zip(&v[0]) {
            *y = x * ktc[0];
        }
        for (vi, &x) in v.iter().zip(ktc).skip(1) {
            axpy(&mut vk, x, vi);
        }
        // P[:, c] += K (V K^T)[:, c] (the sum from +0)
        let mut acc = [0.0; M];
        for (ki, &x) in k.iter().zip(&vk) {
            axpy(&mut acc, x, ki);
        }
        for (y, &a) in pc.iter_mut().zip(&acc) {
            *y += a;
        }
    }
}

/// The operands of one measurement update besides x_hat^- and P^- (REPORT sec. 5), checked
/// by the caller (lengths, finite values, variances > 0).
pub(super) struct MeasurementUpdate<'a> {
    /// The measured pose y (n).
    pub y: &'a [f64],
    /// Per-axis variances (n) that replace the design's Vd for this sample.
    pub variance: Option<&'a [f64]>,
    /// The design's Vd (n x n), body-aligned.
    pub vd: &'a [f64],
    pub layout: &'a DofLayout,
    /// Heading of x_hat^- (rad): V = T Vd T^T.
    pub psi_rad: f64,
    pub gate_sigma: f64,
}

/// What an update leaves for the covariance half and the report (column-major).
pub(super) struct UpdateWork<'a> {
    /// Innovation nu = y - C x_hat^-, angles wrapped (n).
    pub nu: &'a mut [f64],
    /// |nu_i| / sqrt(S_ii) (n).
    pub normalized: &'a mut [f64],
    /// V in NED (n x n).
    pub v: &'a mut [f64],
    /// S = C P C^T + V, then its Cholesky factor (n x n).
    pub s: &'a mut [f64],
    /// K^T = S^-1 C P (n x 2n).
    pub kt: &'a mut [f64],
}

/// The state half of the measurement update: nu, V, S, the innovation gate, K^T and
/// x_hat^+ = x_hat^- + K nu; the numbers of the nalgebra calls it replaces (`nu = y - x[..n]`,
/// `s = P[..n, ..n] + V`, [`gain`], then `x.gemv_tr(1, K^T, nu, 1)`, whose dot for n < 8 sums
/// 0 + k_0 nu_0 + k_1 nu_1 + ... left to right). On a refusal x is unchanged.
pub(super) fn measurement_update(
    x: &mut [f64],
    p: &[f64],
    u: &MeasurementUpdate<'_>,
    w: &mut UpdateWork<'_>,
) -> Result<(), RejectReason> {
    by_dofs!(u.layout.n(), measurement_update_fixed(x, p, u, w))
}

fn measurement_update_fixed<const N: usize, const M: usize>(
    x: &mut [f64],
    p: &[f64],
    u: &MeasurementUpdate<'_>,
    w: &mut UpdateWork<'_>,
) -> Result<(), RejectReason> {
    let x = arr_mut::<M>(x);
    let nu = arr_mut::<N>(w.nu);
    for ((d, &y), &xi) in nu.iter_mut().zip(arr::<N>(u.y)).zip(&x[..N]) {
        *d = y - xi;
    }
    u.layout.wrap_angles_slice(nu);
    match u.variance {
        Some(var) => {
            let v = cols_mut::<N, N>(w.v);
            *v = [[0.0; N]; N];
            for (i, &vi) in arr::<N>(var).iter().enumerate() {
                v[i][i] = vi;
            }
        }
        None => {
            w.v.copy_from_slice(u.vd);
            let psi = HeadingTrig::new(u.psi_rad);
            u.layout.rotate_cov_n_slice(w.v, psi, false);
        }
    }
    let pc = cols::<M, M>(p);
    let s = cols_mut::<N, N>(w.s);
    for ((sc, vc), pcol) in s.iter_mut().zip(cols::<N, N>(w.v)).zip(pc) {
        for ((sr, &v), &pv) in sc.iter_mut().zip(vc).zip(&pcol[..N]) {
            *sr = pv + v;
        }
    }
    let normalized = arr_mut::<N>(w.normalized);
    for (i, z) in normalized.iter_mut().enumerate() {
        *z = nu[i].abs() / s[i][i].sqrt();
    }
    if let Some((axis, &z)) = normalized
        .iter()
        .enumerate()
        .find(|(_, z)| !z.is_finite() || **z > u.gate_sigma)
    {
        return Err(RejectReason::Gate {
            axis,
            normalized: z,
            gate_sigma: u.gate_sigma,
        });
    }
    if !gain_fixed::<N, M>(w.s, w.kt, p) {
        return Err(RejectReason::Singular);
    }
    for (xj, kc) in x.iter_mut().zip(cols::<N, M>(w.kt)) {
        let mut d = 0.0;
        for (&k, &n) in kc.iter().zip(nu.iter()) {
            d += k * n;
        }
        *xj += d; // d + x_j, commutative
    }
    Ok(())
}

/// K^T = S^-1 C P for C = [I 0] (the gain K = P C^T S^-1 transposed, S symmetric): the
/// Cholesky factor L of S (n x n) in place in `s`'s lower triangle, then each column of kt
/// (n x 2n) = the column's first n entries of P, solved by L y = b, L^T x = y. False (kt
/// unspecified) unless S is positive definite: a pivot <= 0 or NaN, as
/// `nalgebra::Cholesky::new`.
#[cfg(test)]
fn gain(s: &mut [f64], kt: &mut [f64], p: &[f64], n: usize) -> bool {
    by_dofs!(n, gain_fixed(s, kt, p))
}

fn gain_fixed<const N: usize, const M: usize>(s: &mut [f64], kt: &mut [f64], p: &[f64]) -> bool {
    let l = cols_mut::<N, N>(s);
    if !cholesky(l) {
        return false;
    }
    for (b, pc) in cols_mut::<N, M>(kt).iter_mut().zip(cols::<M, M>(p)) {
        b.copy_from_slice(&pc[..N]);
        cholesky_solve(l, b);
    }
    true
}

/// Left-looking Cholesky on the columns: column j -= sum_{k < j} L[j, k] L[:, k] (rows j..),
/// then divided by its pivot's square root.
fn cholesky<const N: usize>(a: &mut [[f64; N]; N]) -> bool {
    for j in 0..N {
        let (done, rest) = a.split_at_mut(j);
        let col = &mut rest[0];
        for lk in done.iter() {
            let ljk = lk[j];
            for (x, l) in col[j..].iter_mut().zip(&lk[j..]) {
                *x -= l * ljk;
            }
        }
        let d = col[j];
        if d.is_nan() || d <= 0.0 {
            return false;
        }
        let ljj = d.sqrt();
        col[j] = ljj;
        for x in &mut col[j + 1..] {
            *x /= ljj;
        }
    }
    true
}

/// x <- S^-1 x with L from [`cholesky`]: L y = x forward, then L^T x = y backward.
fn cholesky_solve<const N: usize>(l: &[[f64; N]; N], x: &mut [f64; N]) {
    for (k, lk) in l.iter().enumerate() {
        let xk = x[k] / lk[k];
        x[k] = xk;
        for (xi, li) in x[k + 1..].iter_mut().zip(&lk[k + 1..]) {
            *xi -= li * xk;
        }
    }
    for (i, li) in l.iter().enumerate().rev() {
        let mut v = x[i];
        for (xk, lki) in x[i + 1..].iter().zip(&li[i + 1..]) {
            v -= lki * xk;
        }
        x[i] = v / li[i];
    }
}

/// P <- (P + P^T) / 2 in place, 2n x 2n (the diagonal is unchanged).
pub(super) fn symmetrize(p: &mut [f64], n: usize) {
    by_dofs!(n, symmetrize_fixed(p))
}

// (r, c) and (c, r) are both indexed: a range loop reads plainest.
#[allow(clippy::needless_range_loop)]
fn symmetrize_fixed<const N: usize, const M: usize>(p: &mut [f64]) {
    let p = cols_mut::<M, M>(p);
    for c in 0..M {
        for r in 0..c {
            let m = (p[c][r] + p[r][c]) * 0.5;
            p[c][r] = m;
            p[r][c] = m;
        }
    }
}

/// y += a x (each element: y + x_i a).
fn axpy<const L: usize>(y: &mut [f64; L], a: f64, x: &[f64; L]) {
    for (yi, &xi) in y.iter_mut().zip(x) {
        *yi += xi * a;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DVector;

    /// Deterministic entries in [-1, 1), a fraction of them exact zeros (splitmix64).
    fn filler(seed: u64, zeros: f64) -> impl FnMut(usize, usize) -> f64 {
        let mut state = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ 0xd1b5_4a32_d192_ed03;
        move |_, _| {
            state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            let u = (z ^ (z >> 31)) as f64 / u64::MAX as f64;
            if u < zeros { 0.0 } else { 2.0 * u - 1.0 }
        }
    }

    /// Element by element `==` (so +0 equals -0: the one difference skipping zeros allows).
    fn assert_same(got: &DMatrix<f64>, want: &DMatrix<f64>, what: &str, n: usize) {
        for (g, w) in got.iter().zip(want.iter()) {
            assert!(g == w, "{what}, n = {n}: {g:e} != {w:e}");
        }
    }

    #[test]
    fn kernels_give_the_numbers_of_the_dense_nalgebra_calls() {
        for n in 1..=6 {
            let m = 2 * n;
            for seed in 0..20 {
                let seed = seed + 100 * n as u64;
                let ad = DMatrix::from_fn(m, m, filler(seed, 0.5));
                let pb = DMatrix::from_fn(m, m, filler(seed + 1, 0.0));
                let wd = DMatrix::from_fn(m, m, filler(seed + 2, 0.2));
                let sparse = SparseRows::new(&ad);

                let mut want = wd.clone();
                let mut work = DVector::zeros(m);
                want.quadform_tr_with_workspace(&mut work, 1.0, &ad, &pb, 1.0);
                let mut got = DMatrix::zeros(m, m);
                let out = got.as_mut_slice();
                by_dofs!(
                    n,
                    quadform_fixed(out, wd.as_slice(), &sparse, pb.as_slice())
                );
                assert_same(&got, &want, "quadform", n);

                let xb = DVector::from_fn(m, filler(seed + 3, 0.0));
                let mut want = DVector::from_fn(m, filler(seed + 4, 0.0));
                let mut got = want.clone();
                want.gemv(1.0, &ad, &xb, 1.0);
                add_mul_vec(got.as_mut_slice(), &sparse, xb.as_slice());
                assert!(got == want, "add_mul_vec, n = {n}");

                // The Joseph update as the nalgebra calls it replaces.
                let kt = DMatrix::from_fn(n, m, filler(seed + 5, 0.0));
                let v = DMatrix::from_fn(n, n, filler(seed + 6, 0.0));
                let p = pb.clone();
                let mut tmp = p.clone();
                tmp.gemm_tr(-1.0, &kt, &p.rows(0, n), 1.0);
                let mut want = tmp.clone();
                want.gemm(-1.0, &tmp.columns(0, n), &kt, 1.0);
                let mut vkt = DMatrix::zeros(n, m);
                vkt.gemm(1.0, &v, &kt, 0.0);
                want.gemm_tr(1.0, &kt, &vkt, 1.0);
                let mut got = p.clone();
                joseph(got.as_mut_slice(), kt.as_slice(), v.as_slice(), n);
                if n <= 5 {
                    assert_same(&got, &want, "joseph", n);
                } else {
                    // nalgebra hands 12 x 12 x 6 products to matrixmultiply (another order)
                    assert!(
                        (&got - &want).amax() <= 1e-14 * want.amax(),
                        "joseph, n = 6"
                    );
                }
            }
        }
    }

    /// nu, the normalized innovations and K^T of an accepted update.
    type Updated = (DVector<f64>, DVector<f64>, DMatrix<f64>);

    /// The state half of the update as the nalgebra calls it replaced (before the kernel).
    #[allow(clippy::too_many_arguments)]
    fn update_by_nalgebra(
        x: &mut DVector<f64>,
        p: &DMatrix<f64>,
        y: &DVector<f64>,
        variance: Option<&DVector<f64>>,
        vd: &DMatrix<f64>,
        layout: &DofLayout,
        psi: f64,
        gate: f64,
    ) -> Result<Updated, RejectReason> {
        let n = layout.n();
        let mut nu = y.clone();
        nu -= x.rows(0, n);
        layout.wrap_angles(&mut nu);
        let mut v = DMatrix::zeros(n, n);
        super::super::noise_ned_into(vd, layout, psi, variance, &mut v);
        let mut s = p.view((0, 0), (n, n)).into_owned();
        s += &v;
        let normalized = DVector::from_fn(n, |i, _| nu[i].abs() / s[(i, i)].sqrt());
        if let Some((axis, &z)) = normalized
            .iter()
            .enumerate()
            .find(|(_, z)| !z.is_finite() || **z > gate)
        {
            return Err(RejectReason::Gate {
                axis,
                normalized: z,
                gate_sigma: gate,
            });
        }
        let mut kt = DMatrix::zeros(n, 2 * n);
        if !gain(s.as_mut_slice(), kt.as_mut_slice(), p.as_slice(), n) {
            return Err(RejectReason::Singular);
        }
        x.gemv_tr(1.0, &kt, &nu, 1.0);
        Ok((nu, normalized, kt))
    }

    #[test]
    fn measurement_update_gives_the_numbers_of_the_nalgebra_calls() {
        use crate::config::Dof;
        let all = [Dof::X, Dof::Y, Dof::Yaw, Dof::Z, Dof::Roll, Dof::Pitch];
        let (mut fused, mut gated) = (0, 0);
        for n in 1..=6 {
            let layout = DofLayout::new(&all[..n]).unwrap();
            for seed in 0..40 {
                let seed = seed + 1000 * n as u64;
                let f = DMatrix::from_fn(2 * n, 2 * n, filler(seed, 0.3));
                let p = &f * f.transpose() + DMatrix::identity(2 * n, 2 * n) * 0.5;
                let g = DMatrix::from_fn(n, n, filler(seed + 1, 0.3));
                let vd = &g * g.transpose() + DMatrix::identity(n, n) * 0.1;
                let x0 = DVector::from_fn(2 * n, filler(seed + 2, 0.0)) * 4.0;
                // innovations up to ~3 (some beyond the gate), angles across +-pi
                let y = x0.rows(0, n) + DVector::from_fn(n, filler(seed + 3, 0.1)) * 3.0;
                let variance = seed
                    .is_multiple_of(3)
                    .then(|| DVector::from_fn(n, |i, _| 0.01 + 0.1 * (i + 1) as f64));
                let psi = x0[0] * 2.0;
                let gate = 1.5;

                let mut want_x = x0.clone();
                let want = update_by_nalgebra(
                    &mut want_x,
                    &p,
                    &y,
                    variance.as_ref(),
                    &vd,
                    &layout,
                    psi,
                    gate,
                );
                let mut got_x = x0.clone();
                let (mut nu, mut normalized) = (vec![0.0; n], vec![0.0; n]);
                let (mut v, mut s, mut kt) =
                    (vec![0.0; n * n], vec![0.0; n * n], vec![0.0; 2 * n * n]);
                let got = measurement_update(
                    got_x.as_mut_slice(),
                    p.as_slice(),
                    &MeasurementUpdate {
                        y: y.as_slice(),
                        variance: variance.as_ref().map(|v| v.as_slice()),
                        vd: vd.as_slice(),
                        layout: &layout,
                        psi_rad: psi,
                        gate_sigma: gate,
                    },
                    &mut UpdateWork {
                        nu: &mut nu,
                        normalized: &mut normalized,
                        v: &mut v,
                        s: &mut s,
                        kt: &mut kt,
                    },
                );
                let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                match want {
                    Ok((w_nu, w_norm, w_kt)) => {
                        assert_eq!(got, Ok(()), "n = {n}, seed {seed}");
                        assert_eq!(bits(&nu), bits(w_nu.as_slice()), "nu, n = {n}");
                        assert_eq!(bits(&normalized), bits(w_norm.as_slice()), "n = {n}");
                        assert_eq!(bits(&kt), bits(w_kt.as_slice()), "K^T, n = {n}");
                        assert_eq!(
                            bits(got_x.as_slice()),
                            bits(want_x.as_slice()),
                            "x, n = {n}"
                        );
                        fused += 1;
                    }
                    Err(e) => {
                        assert_eq!(got, Err(e), "n = {n}, seed {seed}");
                        assert_eq!(got_x, x0, "a refused update leaves x");
                        gated += 1;
                    }
                }
            }
        }
        assert!(
            fused > 40 && gated > 40,
            "both outcomes: {fused} fused, {gated} gated"
        );
    }

    #[test]
    fn gain_matches_nalgebra_and_rejects_indefinite() {
        let f = DMatrix::from_fn(4, 4, |r, c| ((r * 5 + c * 3) as f64).sin());
        let s = &f * f.transpose() + DMatrix::identity(4, 4) * 0.3;
        let p = DMatrix::from_fn(8, 8, |r, c| (r as f64 - 0.5 * c as f64).cos());
        let mut l = s.clone();
        let mut kt = DMatrix::zeros(4, 8);
        assert!(gain(l.as_mut_slice(), kt.as_mut_slice(), p.as_slice(), 4));
        let want = s
            .clone()
            .cholesky()
            .unwrap()
            .solve(&p.rows(0, 4).into_owned());
        assert!((&kt - &want).norm() <= 1e-12 * want.norm());
        let mut bad = s - DMatrix::identity(4, 4) * 100.0;
        assert!(!gain(
            bad.as_mut_slice(),
            kt.as_mut_slice(),
            p.as_slice(),
            4
        ));
    }

    #[test]
    fn symmetrize_averages_the_triangles() {
        let mut p = DMatrix::from_fn(6, 6, |r, c| (r * 6 + c) as f64);
        symmetrize(p.as_mut_slice(), 3);
        assert_eq!(p, p.transpose());
        assert_eq!(p[(1, 4)], (10.0 + 25.0) / 2.0);
        assert_eq!(p[(2, 2)], 14.0);
    }
}
