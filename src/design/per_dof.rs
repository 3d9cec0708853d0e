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
use super::linalg::poles_list;
use super::lyapunov::dlyap_small;
use super::riccati::{Siso, care_siso, dare_siso};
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
    let reg = care_siso(&a3, &b3, &q3, r)?;
    let plain = care_siso(&a2, &b2, &q2, r)?;
    let bw = pick_col(&inp.model.bw, &xi, i);
    let mut w = small::outer(&bw.map(|v| v * inp.w[(i, i)]), &bw);
    small::symmetrize(&mut w);
    let kf = care_siso(&small::transpose(&a2), &c2, &w, inp.v[(i, i)])?;

    // ZOH: expm([[A_aug, B_aug], [0, 0]] dt) = [[Ad, Bd], [0, 1]]
    let mut big = [[0.0; 4]; 4];
    for c in 0..3 {
        for r in 0..3 {
            big[c][r] = a3[c][r] * dt;
        }
        big[3][c] = b3[c] * dt;
    }
    let e = small::expm(&big)?;
    let ad = [0, 1, 2].map(|c| [e[c][0], e[c][1], e[c][2]]);
    let bd = [e[3][0], e[3][1], e[3][2]];
    let (ad2, bd2) = (lead2(&ad), [bd[0], bd[1]]);

    // discrete regulators and filter (Gw = Bd disturbance_std)
    let rd = r * dt;
    let dreg = dare_siso::<3, 6>(&ad, &bd, &small::scale(&q3, dt), rd)?;
    let dplain = dare_siso::<2, 4>(&ad2, &bd2, &small::scale(&q2, dt), rd)?;
    let gw = bd2.map(|v| v * spec.disturbance_std[i]);
    let wd = small::outer(&gw, &gw);
    let vd = inp.vd[(i, i)];
    let dkf = dare_siso::<2, 4>(&small::transpose(&ad2), &c2, &wd, vd)?;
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
    };
    let sx = lp.cov::<5>(&kx, Some(dreg.k[2]), dt)?;
    let sx_plain = lp.cov::<4>(&dplain.k, None, dt)?;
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

/// One DOF's discrete plant, noise and filter gain.
struct Loop<'a> {
    ad: &'a Sq<2>,
    bd: &'a Col<2>,
    c: &'a Col<2>,
    wd: &'a Sq<2>,
    vd: f64,
    l: &'a Col<2>,
}

impl Loop<'_> {
    /// `closed_loop_cov` of [`super::full`] for one DOF: z = [x; e; x_hat-] (N = 5) or
    /// [x; x_hat-] without the integrator (N = 4, `ke = None`); the leading 2 x 2 block.
    fn cov<const N: usize>(&self, kx: &Col<2>, ke: Option<f64>, dt_s: f64) -> Option<Sq<2>> {
        let (ie, ih) = (2, N - 2);
        let lc = small::outer(self.l, self.c);
        let ilc = small::sub(&small::identity::<2>(), &lc);
        let bkx = small::outer(self.bd, kx);
        let ambk = small::sub(self.ad, &bkx);
        let blocks = [
            (0, 0, small::sub(self.ad, &small::mul(&bkx, &lc))),
            (0, ih, small::scale(&small::mul(&bkx, &ilc), -1.0)),
            (ih, 0, small::mul(&ambk, &lc)),
            (ih, ih, small::mul(&ambk, &ilc)),
        ];
        let mut phi = [[0.0; N]; N];
        for (r0, c0, blk) in blocks {
            for c in 0..2 {
                for r in 0..2 {
                    phi[c0 + c][r0 + r] = blk[c][r];
                }
            }
        }
        // noise input for v: [-Bd Kx L; -dt; (Ad - Bd Kx) L]
        let mut gv = [0.0; N];
        let (top, bottom) = (small::mul_v(&bkx, self.l), small::mul_v(&ambk, self.l));
        for r in 0..2 {
            gv[r] = -top[r];
            gv[ih + r] = bottom[r];
        }
        if let Some(ke) = ke {
            for r in 0..2 {
                let bke = -(self.bd[r] * ke);
                phi[ie][r] = bke;
                phi[ie][ih + r] = bke;
                phi[r][ie] = self.c[r] * -dt_s;
            }
            phi[ie][ie] = 1.0;
            gv[ie] = -dt_s;
        }
        let mut qcl = small::outer(&gv.map(|v| v * self.vd), &gv);
        for c in 0..2 {
            for r in 0..2 {
                qcl[c][r] += self.wd[c][r];
            }
        }
        dlyap_small(&phi, &qcl).map(|s| lead2(&s))
    }
}

/// Every solve of the design per DOF, assembled as the general path would return it;
/// `None` when the DOFs are coupled or a block fails (the caller then runs the general path).
pub(super) fn solve(spec: &DesignSpec, inp: &Inputs) -> Option<Solved> {
    if !decoupled(spec, inp) {
        return None;
    }
    let n = spec.dofs.len();
    let dofs = (0..n)
        .map(|i| solve_dof(spec, inp, i))
        .collect::<Option<Vec<_>>>()?;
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
    let mut poles: [Vec<Complex<f64>>; 6] = Default::default();
    for (i, d) in dofs.iter().enumerate() {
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
            all.extend_from_slice(p);
        }
    }
    let [p_reg, p_plain, p_kf, p_dreg, p_dplain, p_dkf] = poles.map(|p| poles_list(&p));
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
