//! The design when every DOF is its own problem (M, D, Q, Qe and R link no two DOFs, as for
//! the shipped vehicles): each DOF's plant [eta_i; nu_i] is a damped double integrator with
//! one input, so every Riccati, Lyapunov and ZOH solve of [`super::design_full`] splits into
//! per-DOF blocks of 2 to 5 states. They are solved here on stack arrays with the general
//! path's algorithms (Cayley/Moebius-shifted doubling, Padé expm, shifted Smith) and checks,
//! then scattered into the whole matrices.
//!
//! The blocks are read from the whole matrices the general path uses (`Inputs`), so both
//! paths start from the same numbers. Any block that fails a step or a check returns `None`
//! and the caller runs the general path, which refines (Newton) or names the error.

// Index loops: the blocks' placement reads clearer as subscripts.
#![allow(clippy::needless_range_loop)]

use nalgebra::{Complex, DMatrix};

use super::full::{DesignSpec, Inputs, Solved};
use super::gains::{Dlqe, Dlqr, Lqe, Lqr};
use super::linalg::sort_poles;
use super::lyapunov::{dlyap_small, sylvester_small};
use super::riccati::{
    Siso, care_siso_2, care_siso_3, dare_siso_2, dare_siso_3, integral_plant_alpha,
};
use super::small::{self, Col, Sq};
use crate::model::Zoh;

/// True when no nonzero entry of A, B (from M, D), Q, Qe or R links two DOFs; index k of
/// a state, input or integral belongs to DOF k mod n.
fn decoupled(spec: &DesignSpec, inp: &Inputs) -> bool {
    let n = spec.dofs.len();
    let links = |x: &DMatrix<f64>| {
        x.column_iter().enumerate().any(|(c, col)| {
            col.iter()
                .enumerate()
                .any(|(r, v)| *v != 0.0 && r % n != c % n)
        })
    };
    ![&inp.model.a, &inp.model.b, &spec.q, &spec.qe, &spec.r]
        .into_iter()
        .any(links)
}

/// x[idx, idx] on the stack.
fn pick<const N: usize>(x: &DMatrix<f64>, idx: &[usize; N]) -> Sq<N> {
    idx.map(|c| idx.map(|r| x[(r, c)]))
}

/// x[idx, col] on the stack.
fn pick_col<const N: usize>(x: &DMatrix<f64>, idx: &[usize; N], col: usize) -> Col<N> {
    idx.map(|r| x[(r, col)])
}

/// x[idx, idx] = blk.
fn put<const N: usize>(x: &mut DMatrix<f64>, idx: &[usize; N], blk: &Sq<N>) {
    for (&c, col) in idx.iter().zip(blk) {
        for (&r, &v) in idx.iter().zip(col) {
            x[(r, c)] = v;
        }
    }
}

/// x[row, idx] = v.
fn put_row<const N: usize>(x: &mut DMatrix<f64>, row: usize, idx: &[usize; N], v: &Col<N>) {
    for (&c, &e) in idx.iter().zip(v) {
        x[(row, c)] = e;
    }
}

/// x[idx, col] = v.
fn put_col<const N: usize>(x: &mut DMatrix<f64>, idx: &[usize; N], col: usize, v: &Col<N>) {
    for (&r, &e) in idx.iter().zip(v) {
        x[(r, col)] = e;
    }
}

/// The leading 2 x 2 block.
fn lead2<const N: usize>(x: &Sq<N>) -> Sq<2> {
    [[x[0][0], x[0][1]], [x[1][0], x[1][1]]]
}

/// Every solve of one DOF; plant states [eta_i, nu_i], augmented [eta_i, nu_i, e_i].
struct DofSolved {
    reg: Siso<3>,
    plain: Siso<2>,
    /// Dual of the continuous filter: k is L^T, x the error covariance.
    kf: Siso<2>,
    ad: Sq<3>,
    bd: Col<3>,
    dreg: Siso<3>,
    dplain: Siso<2>,
    wd: Sq<2>,
    /// Dual of the discrete filter: x is the a-priori covariance.
    dkf: Siso<2>,
    l: Col<2>,
    p_post: Sq<2>,
    sx: Sq<2>,
    sx_plain: Sq<2>,
}

/// The solves of [`super::full`]'s `solve_whole` for DOF `i` alone.
fn solve_dof(spec: &DesignSpec, inp: &Inputs, i: usize) -> Option<DofSolved> {
    let n = spec.dofs.len();
    let dt = spec.dt_s;
    let xi = [i, n + i];
    let ai = [i, n + i, 2 * n + i];
    let (a2, b2, q2) = (
        pick(&inp.model.a, &xi),
        pick_col(&inp.model.b, &xi, i),
        pick(&spec.q, &xi),
    );
    let (a3, b3, q3) = (
        pick(&inp.aug.a_aug, &ai),
        pick_col(&inp.aug.b_aug, &ai, i),
        pick(&inp.q_aug, &ai),
    );
    let c2 = [inp.model.c[(i, i)], inp.model.c[(i, n + i)]];
    let r = spec.r[(i, i)];

    // continuous: regulators, and the filter as the regulator of (A^T, C^T, Bw W Bw^T, V)
    let reg = care_siso_3(&a3, &b3, &q3, r)?;
    let plain = care_siso_2(&a2, &b2, &q2, r)?;
    let bw = pick_col(&inp.model.bw, &xi, i);
    let mut w = small::outer(&bw.map(|v| v * inp.w[(i, i)]), &bw);
    small::symmetrize(&mut w);
    let kf = care_siso_2(&small::transpose(&a2), &c2, &w, inp.v[(i, i)])?;

    // A DOF block of `Inputs::aug` always has the integral plant's shape (eq. 3, 12)
    let (ad, bd) = zoh_integral(&a3, &b3, dt)?;
    let (ad2, bd2) = (lead2(&ad), [bd[0], bd[1]]);

    // discrete regulators and filter (Gw = Bd disturbance_std)
    let rd = r * dt;
    let dreg = dare_siso_3(&ad, &bd, &small::scale(&q3, dt), rd)?;
    let dplain = dare_siso_2(&ad2, &bd2, &small::scale(&q2, dt), rd)?;
    let gw = bd2.map(|v| v * spec.disturbance_std[i]);
    let wd = small::outer(&gw, &gw);
    let vd = inp.vd[(i, i)];
    let dkf = dare_siso_2(&small::transpose(&ad2), &c2, &wd, vd)?;
    // L = P- C^T (C P- C^T + Vd)^-1 and P+ = (I - L C) P-, as `dlqe`
    let pct = small::mul_v(&dkf.x, &c2);
    let innov = c2[0] * pct[0] + c2[1] * pct[1] + vd;
    if innov.is_nan() || innov <= 0.0 {
        return None;
    }
    let li = innov.sqrt();
    let l = pct.map(|v| v / li / li);
    let mut ilc = small::identity::<2>();
    ilc = small::sub(&ilc, &small::outer(&l, &c2));
    let mut p_post = small::mul(&ilc, &dkf.x);
    small::symmetrize(&mut p_post);

    let kx = [dreg.k[0], dreg.k[1]];
    let lp = Loop {
        ad: &ad2,
        bd: &bd2,
        c: &c2,
        wd: &wd,
        vd,
        l: &l,
        p_prior: &dkf.x,
    };
    let sx = lp.cov::<3, 6, 6>(&kx, Some(dreg.k[2]), dt)?;
    let sx_plain = lp.cov::<2, 4, 3>(&dplain.k, None, dt)?;
    Some(DofSolved {
        reg,
        plain,
        kf,
        ad,
        bd,
        dreg,
        dplain,
        wd,
        dkf,
        l,
        p_post,
        sx,
        sx_plain,
    })
}

/// phi_k(z) = sum_j (-z)^j / (j + k)! for k = 1, 2, 3: the ZOH integrals of e^{-alpha s}
/// (int_0^h e^{-alpha s} ds = h phi_1(alpha h), and so on). The series for z < 1 (20 terms
/// leave < 1e-19), the closed forms through expm1 above (their cancellation is at most a
/// few ulps there).
fn phi123(z: f64) -> [f64; 3] {
    if z.abs() < 1.0 {
        let mut out = [0.0; 3];
        for (k, o) in out.iter_mut().enumerate() {
            // term_j = (-z)^j / (j + k + 1)!
            let mut term = 1.0 / [1.0, 2.0, 6.0][k];
            for j in 0..20 {
                *o += term;
                term *= -z / (j + k + 2) as f64;
            }
        }
        out
    } else {
        let em = (-z).exp_m1(); // e^{-z} - 1
        [
            -em / z,
            (z + em) / (z * z),
            (z * z / 2.0 - z - em) / (z * z * z),
        ]
    }
}

/// The exact ZOH of a DOF's integral-augmented plant (states eta, nu, e; paper eq. 3 and
/// 12) in closed form, when A_aug = [[0, 1, 0], [0, -alpha, 0], [-1, 0, 0]] and
/// B_aug = [0, b, 0]: with rho = e^{-alpha h} and phi_k = h^k phi_k(alpha h),
/// Ad = [[1, phi_1, 0], [0, rho, 0], [-h, -phi_2, 1]], Bd = b [phi_2, phi_1, -phi_3]
/// (integrate nu, then eta, then e_dot = -eta over one step). `None` for any other
/// structure.
fn zoh_integral(a: &Sq<3>, b: &Col<3>, h: f64) -> Option<(Sq<3>, Col<3>)> {
    let alpha = integral_plant_alpha(a, b)?;
    let [p1, p2, p3] = phi123(alpha * h);
    let (f1, f2, f3) = (h * p1, h * h * p2, h * h * h * p3);
    let rho = (-alpha * h).exp();
    // columns: d/d eta, d/d nu, d/d e
    let ad = [[1.0, 0.0, -h], [f1, rho, -f2], [0.0, 0.0, 1.0]];
    let bd = [b[1] * f2, b[1] * f1, -b[1] * f3];
    (small::finite(&ad) && bd.iter().all(|v| v.is_finite())).then_some((ad, bd))
}

/// One DOF's discrete plant, noise and filter gain.
struct Loop<'a> {
    ad: &'a Sq<2>,
    bd: &'a Col<2>,
    c: &'a Col<2>,
    wd: &'a Sq<2>,
    vd: f64,
    l: &'a Col<2>,
    /// The filter's a-priori error covariance (its DARE solution).
    p_prior: &'a Sq<2>,
}

impl Loop<'_> {
    /// The stationary covariance of x in the implemented discrete loop (`closed_loop_cov` of
    /// [`super::full`]: measurement update, u = -Kx x_hat+ - Ke e, e+ = e - dt y) for one
    /// DOF, by the separation structure: in z = [x; e; eps] with eps = x - x_hat- the a-priori
    /// filter error, x_hat+ = x - (I - L C) eps + L v and
    ///
    /// [x; e]+ = F [x; e] + H eps + noise, eps+ = E eps + w - Ad L v,
    /// F = [[Ad - Bd Kx, -Bd Ke], [-dt C, 1]], H = [Bd Kx (I - L C); 0], E = Ad (I - L C),
    ///
    /// a block triangular loop, so its Stein equation splits into E's (X22: the filter's
    /// a-priori covariance), a Sylvester equation for the cross block X12 and F's (X11), with
    /// 2 R and R (R + 1) / 2 unknowns instead of the 15 of the whole; Cov(x) is the leading
    /// block of X11. `ke = None` drops
    /// the integrator (R = 2). `MY` = 2 R, `MS` = R (R + 1) / 2.
    fn cov<const R: usize, const MY: usize, const MS: usize>(
        &self,
        kx: &Col<2>,
        ke: Option<f64>,
        dt_s: f64,
    ) -> Option<Sq<2>> {
        let ilc = small::sub(&small::identity::<2>(), &small::outer(self.l, self.c));
        let bkx = small::outer(self.bd, kx);
        let e = small::mul(self.ad, &ilc);
        let hx = small::mul(&bkx, &ilc);
        let ambk = small::sub(self.ad, &bkx);
        let (mut f, mut h) = ([[0.0; R]; R], [[0.0; R]; 2]);
        for c in 0..2 {
            for r in 0..2 {
                f[c][r] = ambk[c][r];
                h[c][r] = hx[c][r];
            }
        }
        // noise input for v: [-Bd Kx L; -dt] on [x; e], -Ad L on eps; w enters x and eps
        let (bkl, al) = (small::mul_v(&bkx, self.l), small::mul_v(self.ad, self.l));
        let mut g1 = [0.0; R];
        g1[0] = -bkl[0];
        g1[1] = -bkl[1];
        if let Some(ke) = ke {
            for r in 0..2 {
                f[2][r] = -(self.bd[r] * ke);
                f[r][2] = self.c[r] * -dt_s;
            }
            f[2][2] = 1.0;
            g1[2] = -dt_s;
        }
        let g2 = [-al[0], -al[1]];
        let (mut q11, mut q12) = ([[0.0; R]; R], [[0.0; R]; 2]);
        for c in 0..R {
            for r in 0..R {
                q11[c][r] = g1[r] * self.vd * g1[c];
            }
        }
        for c in 0..2 {
            for r in 0..R {
                q12[c][r] = g1[r] * self.vd * g2[c];
            }
            for r in 0..2 {
                q11[c][r] += self.wd[c][r];
                q12[c][r] += self.wd[c][r];
            }
        }

        // X22 = E X22 E^T + Wd + Ad L Vd L^T Ad^T is the a-priori filter covariance: for the
        // optimal L, (I - L C) P (I - L C)^T + L Vd L^T = (I - L C) P (Joseph form), so the
        // filter DARE P = Ad (I - L C) P Ad^T + Wd is this equation.
        let x22 = *self.p_prior;
        let mut c12 = small::mat_mul(&small::mat_mul(&h, &x22), &small::transpose(&e));
        small::mat_add(&mut c12, &q12);
        let x12 = sylvester_small::<R, 2, MY>(&f, &e, &c12)?;
        let fxh = small::mat_mul(&small::mat_mul(&f, &x12), &small::mat_t(&h));
        let mut c11 = small::mat_mul(&small::mat_mul(&h, &x22), &small::mat_t(&h));
        small::mat_add(&mut c11, &fxh);
        small::mat_add(&mut c11, &small::mat_t(&fxh));
        small::mat_add(&mut c11, &q11);
        small::symmetrize(&mut c11);
        let x11 = dlyap_small::<R, MS>(&f, &c11)?;
        Some(lead2(&x11))
    }
}

/// Every solve of the design per DOF, assembled as the general path would return it;
/// `None` when the DOFs are coupled or a block fails (the caller then runs the general path).
pub(super) fn solve(spec: &DesignSpec, inp: &Inputs) -> Option<Solved> {
    if !decoupled(spec, inp) {
        return None;
    }
    let n = spec.dofs.len();
    let (nx, na) = (2 * n, 3 * n);
    let z = || DMatrix::zeros(nx, nx);
    let mut reg = Lqr {
        k: DMatrix::zeros(n, na),
        s: DMatrix::zeros(na, na),
        poles: Vec::new(),
    };
    let mut plain = Lqr {
        k: DMatrix::zeros(n, nx),
        s: z(),
        poles: Vec::new(),
    };
    let mut kf = Lqe {
        l: DMatrix::zeros(nx, n),
        p: z(),
        poles: Vec::new(),
    };
    let mut zoh = Zoh {
        ad: DMatrix::zeros(na, na),
        bd: DMatrix::zeros(na, n),
    };
    let mut dreg = Dlqr {
        k: DMatrix::zeros(n, na),
        s: DMatrix::zeros(na, na),
        poles: Vec::new(),
    };
    let mut dplain = Dlqr {
        k: DMatrix::zeros(n, nx),
        s: z(),
        poles: Vec::new(),
    };
    let mut dkf = Dlqe {
        l: DMatrix::zeros(nx, n),
        p_prior: z(),
        p_post: z(),
        poles: Vec::new(),
    };
    let (mut wd, mut sx, mut sx_plain) = (z(), z(), z());
    // regulators 3 n, 2 n, filter 2 n poles (continuous, then discrete)
    let mut poles: [Vec<[f64; 2]>; 6] = [3, 2, 2, 3, 2, 2].map(|k| Vec::with_capacity(k * n));
    for i in 0..n {
        let d = solve_dof(spec, inp, i)?;
        let xi = [i, n + i];
        let ai = [i, n + i, 2 * n + i];
        put(&mut reg.s, &ai, &d.reg.x);
        put_row(&mut reg.k, i, &ai, &d.reg.k);
        put(&mut plain.s, &xi, &d.plain.x);
        put_row(&mut plain.k, i, &xi, &d.plain.k);
        put(&mut kf.p, &xi, &d.kf.x);
        put_col(&mut kf.l, &xi, i, &d.kf.k);
        put(&mut zoh.ad, &ai, &d.ad);
        put_col(&mut zoh.bd, &ai, i, &d.bd);
        put(&mut dreg.s, &ai, &d.dreg.x);
        put_row(&mut dreg.k, i, &ai, &d.dreg.k);
        put(&mut dplain.s, &xi, &d.dplain.x);
        put_row(&mut dplain.k, i, &xi, &d.dplain.k);
        put(&mut wd, &xi, &d.wd);
        put(&mut dkf.p_prior, &xi, &d.dkf.x);
        put(&mut dkf.p_post, &xi, &d.p_post);
        put_col(&mut dkf.l, &xi, i, &d.l);
        put(&mut sx, &xi, &d.sx);
        put(&mut sx_plain, &xi, &d.sx_plain);
        let each: [&[Complex<f64>]; 6] = [
            &d.reg.poles,
            &d.plain.poles,
            &d.kf.poles,
            &d.dreg.poles,
            &d.dplain.poles,
            &d.dkf.poles,
        ];
        for (all, p) in poles.iter_mut().zip(each) {
            all.extend(p.iter().map(|z| [z.re, z.im]));
        }
    }
    let [p_reg, p_plain, p_kf, p_dreg, p_dplain, p_dkf] = poles.map(sort_poles);
    (reg.poles, plain.poles, kf.poles) = (p_reg, p_plain, p_kf);
    (dreg.poles, dplain.poles, dkf.poles) = (p_dreg, p_dplain, p_dkf);
    Some(Solved {
        reg,
        plain,
        kf,
        z: zoh,
        dreg,
        dplain,
        wd,
        dkf,
        sx,
        sx_plain,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn closed_form_two_state_dares_equal_the_doubling() {
        use crate::design::riccati::{dare_siso, dare2_closed};
        // (alpha, b, h, weights): paper AUV surge and yaw, BlueROV2 sway (alpha = 0, rho = 1),
        // a fast DOF, a position-velocity cross weight
        for (alpha, b, h, q1, q12, q2, r) in [
            (0.05, 1.0 / 1297.7, 0.02, 1.0, 0.0, 1.0, 1e-5),
            (0.2, 1.0 / 628.1, 0.02, 1.0, 0.0, 1.0, 2.78e-5),
            (0.0, 1.0 / 20.6, 0.02, 1.0, 0.0, 1.0, 0.00125),
            (3.0, 0.5, 0.1, 5.0, 0.0, 0.1, 0.3),
            (0.3, 0.5, 0.05, 2.0, 0.4, 1.0, 0.01),
        ] {
            let a3: Sq<3> = [[0.0, 0.0, -1.0], [1.0, -alpha, 0.0], [0.0; 3]];
            let (ad, bd) = zoh_integral(&a3, &[0.0, b, 0.0], h).expect("structure");
            let (ad2, bd2) = (lead2(&ad), [bd[0], bd[1]]);
            let q = small::scale(&[[q1, q12], [q12, q2]], h);
            // the plain regulator, and the filter's dual (Ad^T, C^T, Wd = Gw Gw^T, Vd)
            let gw = bd2.map(|v| v * 100.0);
            let cases = [
                (ad2, bd2, q, r * h),
                (
                    small::transpose(&ad2),
                    [1.0, 0.0],
                    small::outer(&gw, &gw),
                    0.05f64.powi(2),
                ),
            ];
            for (a, bv, qq, rr) in cases {
                let got = dare2_closed(&a, &bv, &qq, rr).expect("closed form");
                let want = dare_siso::<2, 4>(&a, &bv, &qq, rr).expect("doubling");
                let dx = small::norm(&small::sub(&got.x, &want.x));
                assert!(
                    dx <= 1e-10 * small::norm(&want.x),
                    "{alpha} {b}: X off by {dx:e}"
                );
                let dk = small::norm_v(&[got.k[0] - want.k[0], got.k[1] - want.k[1]]);
                assert!(
                    dk <= 1e-10 * small::norm_v(&want.k),
                    "{alpha} {b}: K off by {dk:e}"
                );
            }
        }
        // another structure is declined
        let other = [[0.9, 0.1], [0.1, 0.8]];
        assert!(dare2_closed(&other, &[0.0, 1.0], &small::identity(), 1.0).is_none());
        assert!(dare_siso_2(&other, &[0.0, 1.0], &small::identity(), 1.0).is_some());
    }

    #[test]
    fn closed_form_integral_dare_equals_the_doubling() {
        use crate::design::riccati::{dare_siso, dare3_closed};
        for (alpha, b, h, q1, q12, q2, qe, r) in [
            (0.05, 1.0 / 1297.7, 0.02, 1.0, 0.0, 1.0, 0.01, 1e-5),
            (0.2, 1.0 / 628.1, 0.02, 1.0, 0.0, 1.0, 0.01, 2.78e-5),
            (0.0, 1.0 / 20.6, 0.02, 1.0, 0.0, 1.0, 0.01, 0.00125),
            (3.0, 0.5, 0.1, 5.0, 0.0, 0.1, 2.0, 0.3),
            (0.3, 0.5, 0.05, 2.0, 0.4, 1.0, 0.2, 0.01),
        ] {
            let a3: Sq<3> = [[0.0, 0.0, -1.0], [1.0, -alpha, 0.0], [0.0; 3]];
            let (ad, bd) = zoh_integral(&a3, &[0.0, b, 0.0], h).expect("structure");
            let q = small::scale(&[[q1, q12, 0.0], [q12, q2, 0.0], [0.0, 0.0, qe]], h);
            let got = dare3_closed(&ad, &bd, &q, r * h).expect("closed form");
            let want = dare_siso::<3, 6>(&ad, &bd, &q, r * h).expect("doubling");
            let dx = small::norm(&small::sub(&got.x, &want.x));
            assert!(
                dx <= 1e-10 * small::norm(&want.x),
                "{alpha} {b}: X off by {dx:e}"
            );
            let dk: f64 = got
                .k
                .iter()
                .zip(&want.k)
                .map(|(u, v)| (u - v).powi(2))
                .sum();
            assert!(
                dk.sqrt() <= 1e-10 * small::norm_v(&want.k),
                "{alpha} {b}: K off"
            );
        }
    }

    #[test]
    fn closed_form_zoh_equals_the_pade_expm() {
        // alpha h across the series / closed-form boundary at 1, alpha = 0 included
        for (alpha, h) in [
            (0.0, 0.02),
            (0.05, 0.02),
            (0.69, 0.02),
            (45.0, 0.02),
            (49.0, 0.02),
            (51.0, 0.02),
            (3.0, 1.0),
            (0.4, 60.0),
        ] {
            let b = 0.37;
            let a: Sq<3> = [[0.0, 0.0, -1.0], [1.0, -alpha, 0.0], [0.0; 3]];
            let (ad, bd) = zoh_integral(&a, &[0.0, b, 0.0], h).expect("structure");
            let mut big = nalgebra::DMatrix::zeros(4, 4);
            for c in 0..3 {
                for r in 0..3 {
                    big[(r, c)] = a[c][r] * h;
                }
            }
            big[(1, 3)] = b * h;
            let e = small::from_dm::<4>(&crate::model::expm(&big).expect("expm"));
            let scale = small::norm(&e);
            for c in 0..3 {
                for r in 0..3 {
                    let d = (ad[c][r] - e[c][r]).abs();
                    assert!(d <= 1e-14 * scale, "Ad {alpha} {h} ({r},{c}): {d:e}");
                }
                let d = (bd[c] - e[3][c]).abs();
                assert!(d <= 1e-14 * scale.max(1.0), "Bd {alpha} {h} {c}: {d:e}");
            }
        }
        let coupled: Sq<3> = [[0.0, 0.1, -1.0], [1.0, -0.2, 0.0], [0.0; 3]];
        assert!(zoh_integral(&coupled, &[0.0, 1.0, 0.0], 0.02).is_none());
    }
}
