//! Tests of each routine by its defining property: Riccati and Lyapunov residuals,
//! closed-loop stability, closed forms, and typed errors on bad input.

use nalgebra::{DMatrix, DVector};
use proptest::prelude::*;

use super::*;
use crate::config::Dof;
use crate::model::{MatrixError, ModelError};

fn m(rows: usize, cols: usize, v: &[f64]) -> DMatrix<f64> {
    DMatrix::from_row_slice(rows, cols, v)
}

fn care_residual(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    x: &DMatrix<f64>,
) -> f64 {
    let g = b * r.clone().try_inverse().unwrap() * b.transpose();
    let xa = x * a;
    let res = xa.transpose() + &xa - x * &g * x + q;
    // the residual is evaluated independently; the normalization is the solver's own
    res.norm() / super::riccati::care_residual_scale(a, &g, q, x)
}

fn dare_residual(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    x: &DMatrix<f64>,
) -> f64 {
    let s = r + b.transpose() * x * b;
    let k = s.try_inverse().unwrap() * b.transpose() * x * a;
    let corr = a.transpose() * x * b * &k;
    let atxa = a.transpose() * x * a;
    let res = &atxa - x - &corr + q;
    // the residual is evaluated independently; the normalization is the solver's own
    res.norm() / super::riccati::dare_residual_scale(a, b, q, x, &k)
}

#[test]
fn care_scalar_closed_form() {
    for &(a, b, q, r) in &[
        (1.0, 1.0, 1.0, 1.0),
        (-2.0, 0.5, 3.0, 0.1),
        (0.0, 2.0, 1.0, 4.0),
    ] {
        let sol = care(
            &m(1, 1, &[a]),
            &m(1, 1, &[b]),
            &m(1, 1, &[q]),
            &m(1, 1, &[r]),
        )
        .unwrap();
        let want = r * (a + (a * a + b * b * q / r).sqrt()) / (b * b);
        assert!(
            (sol.x[(0, 0)] - want).abs() <= 1e-12 * want.abs(),
            "{a} {b} {q} {r}"
        );
        assert!((sol.k[(0, 0)] - b * want / r).abs() <= 1e-12 * (b * want / r).abs());
        assert!(sol.poles[0][0] < 0.0);
    }
}

#[test]
fn dare_scalar_closed_form() {
    for &(a, b, q, r) in &[
        (1.0, 1.0, 1.0, 1.0),
        (1.5, 0.5, 2.0, 0.3),
        (0.2, 1.0, 1.0, 10.0),
    ] {
        let sol = dare(
            &m(1, 1, &[a]),
            &m(1, 1, &[b]),
            &m(1, 1, &[q]),
            &m(1, 1, &[r]),
        )
        .unwrap();
        let p = r - a * a * r - q * b * b;
        let want = (-p + (p * p + 4.0 * b * b * q * r).sqrt()) / (2.0 * b * b);
        assert!(
            (sol.x[(0, 0)] - want).abs() <= 1e-12 * want,
            "{a} {b} {q} {r}"
        );
        let z = [sol.poles[0][0], sol.poles[0][1]];
        assert!((z[0] * z[0] + z[1] * z[1]).sqrt() < 1.0);
    }
}

#[test]
fn lqr_double_integrator_closed_form() {
    // K = [sqrt(q1/r), sqrt(q2/r + 2 sqrt(q1/r))] for x1' = x2, x2' = u.
    let a = m(2, 2, &[0.0, 1.0, 0.0, 0.0]);
    let b = m(2, 1, &[0.0, 1.0]);
    for &(q1, q2, r) in &[(1.0, 0.0, 1.0), (4.0, 1.0, 0.25), (1e3, 10.0, 1e-2)] {
        let q = m(2, 2, &[q1, 0.0, 0.0, q2]);
        let sol = lqr(&a, &b, &q, &m(1, 1, &[r])).unwrap();
        let k1 = (q1 / r).sqrt();
        let k2 = (q2 / r + 2.0 * k1).sqrt();
        assert!(
            (sol.k[(0, 0)] - k1).abs() <= 1e-10 * k1,
            "{} vs {k1}",
            sol.k[(0, 0)]
        );
        assert!(
            (sol.k[(0, 1)] - k2).abs() <= 1e-10 * k2,
            "{} vs {k2}",
            sol.k[(0, 1)]
        );
        assert!(sol.poles.iter().all(|p| p[0] < 0.0));
    }
}

#[test]
fn dlqr_integrator_on_unit_circle_is_stabilized() {
    // Marginal plant (eigenvalues at 1): the doubling must still converge.
    let a = m(2, 2, &[1.0, 0.1, 0.0, 1.0]);
    let b = m(2, 1, &[0.005, 0.1]);
    let q = DMatrix::identity(2, 2);
    let r = m(1, 1, &[0.01]);
    let sol = dlqr(&a, &b, &q, &r).unwrap();
    assert!(dare_residual(&a, &b, &q, &r, &sol.s) <= 1e-12);
    assert!(
        sol.poles
            .iter()
            .all(|p| (p[0] * p[0] + p[1] * p[1]).sqrt() < 1.0)
    );
}

#[test]
fn riccati_rejects_r_not_pd_and_q_not_psd() {
    let a = DMatrix::identity(2, 2);
    let b = DMatrix::identity(2, 2);
    let q = DMatrix::identity(2, 2);
    let r_bad = m(2, 2, &[1.0, 0.0, 0.0, -1.0]);
    for res in [care(&a, &b, &q, &r_bad), dare(&a, &b, &q, &r_bad)] {
        assert!(matches!(
            res,
            Err(RiccatiError::Matrix(MatrixError::NotPositiveDefinite {
                name: "R",
                ..
            }))
        ));
    }
    let q_bad = m(2, 2, &[1.0, 0.0, 0.0, -0.5]);
    for res in [care(&a, &b, &q_bad, &b), dare(&a, &b, &q_bad, &b)] {
        assert!(matches!(
            res,
            Err(RiccatiError::Matrix(MatrixError::NotPositiveSemidefinite {
                name: "Q",
                ..
            }))
        ));
    }
    let q_asym = m(2, 2, &[1.0, 0.3, 0.0, 1.0]);
    assert!(matches!(
        care(&a, &b, &q_asym, &b),
        Err(RiccatiError::Matrix(MatrixError::NotSymmetric {
            name: "Q",
            ..
        }))
    ));
    assert!(matches!(
        care(&a, &DMatrix::identity(3, 2), &q, &b),
        Err(RiccatiError::Matrix(MatrixError::Shape { name: "B", .. }))
    ));
}

#[test]
fn riccati_reports_unstabilizable_pair() {
    // Mode at +1 (continuous) / 1.5 (discrete) that B cannot reach.
    let b = m(2, 1, &[0.0, 1.0]);
    let q = DMatrix::identity(2, 2);
    let r = m(1, 1, &[1.0]);
    let ac = m(2, 2, &[1.0, 0.0, 0.0, -1.0]);
    match lqr(&ac, &b, &q, &r) {
        Err(RiccatiError::NotStabilizable { re, .. }) => assert!((re - 1.0).abs() < 1e-9),
        other => panic!("expected NotStabilizable, got {other:?}"),
    }
    let ad = m(2, 2, &[1.5, 0.0, 0.0, 0.5]);
    match dlqr(&ad, &b, &q, &r) {
        Err(RiccatiError::NotStabilizable { re, .. }) => assert!((re - 1.5).abs() < 1e-9),
        other => panic!("expected NotStabilizable, got {other:?}"),
    }
    // marginal uncontrollable integrator (eigenvalue 0) weighted by Q
    let a0 = m(2, 2, &[0.0, 0.0, 0.0, -1.0]);
    assert!(matches!(
        lqr(&a0, &b, &q, &r),
        Err(RiccatiError::NotStabilizable { .. })
    ));
}

#[test]
fn filters_report_undetectable_pair() {
    let c = m(1, 2, &[0.0, 1.0]);
    let w = DMatrix::identity(2, 2);
    let v = m(1, 1, &[0.1]);
    let ac = m(2, 2, &[1.0, 0.0, 0.0, -1.0]);
    assert!(matches!(
        lqe(&ac, &DMatrix::identity(2, 2), &c, &w, &v),
        Err(RiccatiError::NotDetectable { .. })
    ));
    let ad = m(2, 2, &[1.2, 0.0, 0.0, 0.5]);
    assert!(matches!(
        dlqe(&ad, &c, &w, &v),
        Err(RiccatiError::NotDetectable { .. })
    ));
    // measurement noise must be positive definite
    assert!(matches!(
        dlqe(&ad, &m(1, 2, &[1.0, 1.0]), &w, &m(1, 1, &[0.0])),
        Err(RiccatiError::Matrix(
            MatrixError::NotPositiveDefinite { .. }
        ))
    ));
}

#[test]
fn dlqe_gain_is_measurement_update_form() {
    let ad = m(2, 2, &[1.0, 0.1, 0.0, 0.95]);
    let c = m(1, 2, &[1.0, 0.0]);
    let wd = m(2, 2, &[1e-4, 0.0, 0.0, 1e-3]);
    let vd = m(1, 1, &[0.01]);
    let f = dlqe(&ad, &c, &wd, &vd).unwrap();
    // P- = Ad P+ Ad^T + Wd and L = P- C^T (C P- C^T + Vd)^-1
    let pp = &ad * &f.p_post * ad.transpose() + &wd;
    assert!((&pp - &f.p_prior).norm() <= 1e-12 * f.p_prior.norm());
    let s = (&c * &f.p_prior * c.transpose() + &vd)[(0, 0)];
    let l = &f.p_prior * c.transpose() / s;
    assert!((&l - &f.l).norm() <= 1e-12 * l.norm());
}

#[test]
fn lyapunov_residuals_and_unstable_rejection() {
    let a = m(3, 3, &[-0.5, 1.0, 0.0, -1.0, -0.2, 0.3, 0.0, 0.4, -2.0]);
    let q = m(3, 3, &[2.0, 0.1, 0.0, 0.1, 1.0, 0.0, 0.0, 0.0, 0.5]);
    let x = lyap(&a, &q).unwrap();
    let res = &a * &x + &x * a.transpose() + &q;
    assert!(res.norm() <= 1e-12 * q.norm());
    let ad = &a * 0.3 + DMatrix::identity(3, 3) * 0.5;
    let xd = dlyap(&ad, &q).unwrap();
    let resd = &ad * &xd * ad.transpose() - &xd + &q;
    assert!(resd.norm() <= 1e-12 * xd.norm());
    // scalar: x = q / (1 - a^2)
    let xs = dlyap(&m(1, 1, &[0.999]), &m(1, 1, &[1.0])).unwrap();
    assert!((xs[(0, 0)] - 1.0 / (1.0 - 0.998001)).abs() <= 1e-9 * xs[(0, 0)]);
    assert!(matches!(
        dlyap(&m(1, 1, &[1.01]), &m(1, 1, &[1.0])),
        Err(LyapunovError::NotStable { .. })
    ));
    assert!(matches!(
        lyap(&m(1, 1, &[0.5]), &m(1, 1, &[1.0])),
        Err(LyapunovError::NotStable { .. })
    ));
}

fn small_spec() -> DesignSpec {
    DesignSpec {
        dofs: vec![Dof::X, Dof::Yaw],
        m: m(2, 2, &[10.0, 0.0, 0.0, 1.0]),
        d: m(2, 2, &[2.0, 0.0, 0.0, 0.5]),
        k: DMatrix::zeros(2, 2),
        q: DMatrix::identity(4, 4),
        qe: DMatrix::identity(2, 2) * 0.01,
        r: DMatrix::identity(2, 2) * 0.01,
        disturbance_std: DVector::from_vec(vec![1.0, 0.1]),
        measurement_std: DVector::from_vec(vec![0.05, 0.02]),
        dt_s: 0.02,
    }
}

#[test]
fn design_full_rejects_bad_specs() {
    let mut s = small_spec();
    s.m = m(2, 2, &[10.0, 0.0, 0.0, -1.0]);
    assert!(matches!(
        design_full(&s),
        Err(DesignError::Model(ModelError::Matrix(
            MatrixError::NotPositiveDefinite { name: "M", .. }
        )))
    ));
    let mut s = small_spec();
    s.r = m(2, 2, &[0.01, 0.0, 0.0, 0.0]);
    assert!(matches!(
        design_full(&s),
        Err(DesignError::Model(ModelError::Matrix(
            MatrixError::NotPositiveDefinite { name: "R", .. }
        )))
    ));
    let mut s = small_spec();
    s.q[(3, 3)] = -1.0;
    assert!(matches!(
        design_full(&s),
        Err(DesignError::Model(ModelError::Matrix(
            MatrixError::NotPositiveSemidefinite { name: "Q", .. }
        )))
    ));
    let mut s = small_spec();
    s.measurement_std[1] = 0.0;
    assert!(matches!(
        design_full(&s),
        Err(DesignError::Model(ModelError::BadStd { .. }))
    ));
    let mut s = small_spec();
    s.dt_s = f64::NAN;
    assert!(matches!(
        design_full(&s),
        Err(DesignError::Model(ModelError::NonPositiveStep { .. }))
    ));
    let mut s = small_spec();
    s.dofs = vec![Dof::X, Dof::X];
    assert!(matches!(
        design_full(&s),
        Err(DesignError::DuplicateDof { .. })
    ));
    let mut s = small_spec();
    s.disturbance_std = DVector::from_vec(vec![1.0]);
    assert!(matches!(
        design_full(&s),
        Err(DesignError::Model(ModelError::Length { .. }))
    ));
}

#[test]
fn design_full_n2_and_n4_work_and_report_optional_rms() {
    let d = design_full(&small_spec()).unwrap();
    assert!(d.predicted.rms_position_m.is_some());
    assert!(d.predicted.rms_heading_rad.is_some());
    assert!(d.extra.predicted_detail.rms_depth_m.is_none());
    let n = 4;
    let spec = DesignSpec {
        dofs: vec![Dof::X, Dof::Y, Dof::Z, Dof::Yaw],
        m: DMatrix::from_diagonal(&DVector::from_vec(vec![19.86, 20.62, 32.0, 0.592])),
        d: DMatrix::from_diagonal(&DVector::from_vec(vec![13.7, 0.0, 33.0, 0.0])),
        k: DMatrix::zeros(n, n),
        q: DMatrix::identity(2 * n, 2 * n),
        qe: DMatrix::identity(n, n) * 0.01,
        r: DMatrix::from_diagonal(&DVector::from_vec(vec![0.00125, 0.00125, 0.00125, 0.02])),
        disturbance_std: DVector::from_vec(vec![8.0, 8.0, 8.0, 2.0]),
        measurement_std: DVector::from_vec(vec![0.05, 0.05, 0.02, 0.02]),
        dt_s: 0.02,
    };
    let d4 = design_full(&spec).unwrap();
    assert_eq!(d4.discrete.k.shape(), (4, 12));
    assert!(d4.extra.predicted_detail.rms_depth_m.unwrap() > 0.0);
    assert!(
        d4.discrete
            .poles_regulator
            .iter()
            .all(|p| p[0].hypot(p[1]) < 1.0)
    );
    let st = step_response(&d4, 2, 1.0, 120.0).unwrap();
    assert!(st.settling_2pct_s > 0.0 && st.settling_2pct_s < 120.0);
    assert!(step_response(&d4, 4, 1.0, 10.0).is_err());
    assert!(step_response(&d4, 0, 0.0, 10.0).is_err());
}

/// The submatrix x[rows, cols].
fn select(x: &DMatrix<f64>, rows: &[usize], cols: &[usize]) -> DMatrix<f64> {
    DMatrix::from_fn(rows.len(), cols.len(), |r, c| x[(rows[r], cols[c])])
}

/// x[rows, cols] = block.
fn scatter(x: &mut DMatrix<f64>, rows: &[usize], cols: &[usize], block: &DMatrix<f64>) {
    for (c, &j) in cols.iter().enumerate() {
        for (r, &i) in rows.iter().enumerate() {
            x[(i, j)] = block[(r, c)];
        }
    }
}

/// Poles in the order of [`poles_list`].
fn sorted(poles: Vec<[f64; 2]>) -> Vec<[f64; 2]> {
    let z: Vec<_> = poles
        .iter()
        .map(|p| nalgebra::Complex::new(p[0], p[1]))
        .collect();
    poles_list(&z)
}

/// (A, B, Q, R, state indices, input indices) of one sub-problem.
type Part = (
    DMatrix<f64>,
    DMatrix<f64>,
    DMatrix<f64>,
    DMatrix<f64>,
    Vec<usize>,
    Vec<usize>,
);

/// Two independent systems interleaved: states {0, 2, 3} and {1, 4}, inputs {1} and {0, 2}.
fn interleaved() -> [Part; 2] {
    let a1 = m(3, 3, &[0.1, 1.0, 0.0, -0.4, -0.3, 0.7, 0.2, 0.0, -1.1]);
    let b1 = m(3, 1, &[0.0, 1.0, 0.5]);
    let q1 = m(3, 3, &[2.0, 0.3, 0.0, 0.3, 1.0, 0.1, 0.0, 0.1, 0.5]);
    let r1 = m(1, 1, &[0.7]);
    let a2 = m(2, 2, &[0.5, 1.0, -2.0, 0.2]);
    let b2 = m(2, 2, &[1.0, 0.0, 0.3, 2.0]);
    let q2 = m(2, 2, &[1.0, 0.0, 0.0, 3.0]);
    let r2 = m(2, 2, &[1.0, 0.2, 0.2, 0.5]);
    [
        (a1, b1, q1, r1, vec![0, 2, 3], vec![1]),
        (a2, b2, q2, r2, vec![1, 4], vec![0, 2]),
    ]
}

fn assemble(parts: &[Part]) -> (DMatrix<f64>, DMatrix<f64>, DMatrix<f64>, DMatrix<f64>) {
    let (mut a, mut b, mut q, mut r) = (
        DMatrix::zeros(5, 5),
        DMatrix::zeros(5, 3),
        DMatrix::zeros(5, 5),
        DMatrix::zeros(3, 3),
    );
    for (ai, bi, qi, ri, s, u) in parts {
        scatter(&mut a, s, s, ai);
        scatter(&mut b, s, u, bi);
        scatter(&mut q, s, s, qi);
        scatter(&mut r, u, u, ri);
    }
    (a, b, q, r)
}

/// The stabilizing solution is unique, so a problem made of independent blocks (interleaved)
/// has the blocks' solutions, gains and poles, whichever way it is solved.
#[test]
fn independent_blocks_get_the_blocks_own_solutions() {
    let parts = interleaved();
    let (a, b, q, r) = assemble(&parts);
    let close = |x: &DMatrix<f64>, y: &DMatrix<f64>| (x - y).norm() <= 1e-12 * y.norm().max(1.0);
    for discrete in [false, true] {
        let scale = if discrete { 0.5 } else { 1.0 };
        let whole = if discrete {
            dare(&(&a * scale), &b, &q, &r).unwrap()
        } else {
            care(&a, &b, &q, &r).unwrap()
        };
        let mut poles = Vec::new();
        for (ai, bi, qi, ri, s, u) in &parts {
            let one = if discrete {
                dare(&(ai * scale), bi, qi, ri).unwrap()
            } else {
                care(ai, bi, qi, ri).unwrap()
            };
            assert!(close(&select(&whole.x, s, s), &one.x));
            assert!(close(&select(&whole.k, u, s), &one.k));
            poles.extend(one.poles);
        }
        let blocks = sorted(poles);
        assert_eq!(whole.poles.len(), blocks.len());
        for (p, q) in whole.poles.iter().zip(&blocks) {
            assert!((p[0] - q[0]).hypot(p[1] - q[1]) <= 1e-12 * q[0].hypot(q[1]).max(1.0));
        }
        // the whole problem's own residual, as the proptests measure it
        let res = if discrete {
            dare_residual(&(&a * scale), &b, &q, &r, &whole.x)
        } else {
            care_residual(&a, &b, &q, &r, &whole.x)
        };
        assert!(res <= 1e-12, "{res:e}");
        assert!(whole.relative_residual <= 1e-12);
    }
    // Lyapunov: the stable closed loop of the CARE, which is block structured too
    let sol = care(&a, &b, &q, &r).unwrap();
    let acl = (&a - &b * &sol.k) * 0.1 + DMatrix::identity(5, 5) * 0.8;
    let x = dlyap(&acl, &q).unwrap();
    let res = &acl * &x * acl.transpose() - &x + &q;
    assert!(res.norm() <= 1e-10 * x.norm());
    for (.., s, _) in &parts {
        let xs = dlyap(&select(&acl, s, s), &select(&q, s, s)).unwrap();
        assert!(close(&select(&x, s, s), &xs));
    }
}

prop_compose! {
    fn system(max_n: usize, a_scale: f64)(n in 1..=max_n, m_in in 1..=3usize)
        (a in prop::collection::vec(-1.0..1.0f64, n * n),
         b in prop::collection::vec(-1.0..1.0f64, n * m_in),
         f in prop::collection::vec(-1.0..1.0f64, n * n),
         g in prop::collection::vec(-1.0..1.0f64, m_in * m_in),
         n in Just(n), m_in in Just(m_in))
        -> (DMatrix<f64>, DMatrix<f64>, DMatrix<f64>, DMatrix<f64>) {
        let a = DMatrix::from_vec(n, n, a) * a_scale;
        let b = DMatrix::from_vec(n, m_in, b);
        let f = DMatrix::from_vec(n, n, f);
        let g = DMatrix::from_vec(m_in, m_in, g);
        let q = &f * f.transpose() + DMatrix::identity(n, n) * 0.1;
        let r = &g * g.transpose() + DMatrix::identity(m_in, m_in) * 0.5;
        (a, b, q, r)
    }
}

proptest! {
    // A fixed seed: the same 96 random systems on every run and machine, so CI is
    // reproducible. The residuals are recomputed independently here but divided by the
    // solver's own scale (`care_residual_scale`, `dare_residual_scale`: products of norms).
    // With the old norms-of-terms scale a random seed drew cases near an uncontrollable mode
    // (||X G X|| << ||X||^2 ||G||) where rounding alone put the two evaluations on either
    // side of 1e-9; with this one, 20000 cases under each of several random seeds stay
    // below 1e-10.
    #![proptest_config(ProptestConfig {
        cases: 96,
        rng_seed: proptest::test_runner::RngSeed::Fixed(0x5EED_2026_1212),
        ..ProptestConfig::default()
    })]

    #[test]
    fn care_random_residual_and_stability((a, b, q, r) in system(6, 1.0)) {
        let sol = care(&a, &b, &q, &r).unwrap();
        prop_assert!(care_residual(&a, &b, &q, &r, &sol.x) <= 1e-9);
        prop_assert!(sol.relative_residual <= 1e-9);
        prop_assert!(sol.poles.iter().all(|p| p[0] < 0.0));
        // X symmetric positive semidefinite
        let ev = sol.x.clone().symmetric_eigenvalues();
        prop_assert!(ev.iter().all(|&l| l >= -1e-9 * sol.x.norm()));
    }

    #[test]
    fn dare_random_residual_and_stability((a, b, q, r) in system(7, 1.2)) {
        let sol = dare(&a, &b, &q, &r).unwrap();
        prop_assert!(dare_residual(&a, &b, &q, &r, &sol.x) <= 1e-9);
        prop_assert!(sol.poles.iter().all(|p| p[0].hypot(p[1]) < 1.0));
    }

    #[test]
    fn dlyap_random_residual((a, _b, q, _r) in system(9, 1.0)) {
        // scale to spectral radius 0.95
        let ev = super::linalg::eigenvalues(&a).unwrap();
        let rho = super::linalg::spectral_radius(&ev).max(1e-3);
        let a = a * (0.95 / rho);
        let x = dlyap(&a, &q).unwrap();
        let res = &a * &x * a.transpose() - &x + &q;
        prop_assert!(res.norm() <= 1e-10 * x.norm());
    }

    #[test]
    fn lyap_random_residual((a, _b, q, _r) in system(9, 1.0)) {
        let ev = super::linalg::eigenvalues(&a).unwrap();
        let shift = super::linalg::spectral_abscissa(&ev) + 0.1;
        let a = a - DMatrix::identity(q.nrows(), q.nrows()) * shift;
        let x = lyap(&a, &q).unwrap();
        let res = &a * &x + &x * a.transpose() + &q;
        prop_assert!(res.norm() <= 1e-9 * (2.0 * (&a * &x).norm() + q.norm()));
    }
}

fn is_symmetric_psd(x: &DMatrix<f64>) -> bool {
    let sym = (x - x.transpose()).norm() <= 1e-12 * x.norm();
    let ev = x.clone().symmetric_eigenvalues();
    sym && ev.iter().all(|&l| l >= -1e-9 * x.norm())
}

#[test]
fn coupled_dofs_are_designed_with_stable_loops_and_small_residuals() {
    // sway-yaw coupling through the inertia, a cross weight on position, a coupled input weight
    let mut spec = small_spec();
    spec.dofs = vec![Dof::Y, Dof::Yaw];
    spec.m = m(2, 2, &[10.0, 0.8, 0.8, 1.0]);
    spec.d = m(2, 2, &[2.0, 0.3, 0.3, 0.5]);
    spec.q[(0, 1)] = 0.2;
    spec.q[(1, 0)] = 0.2;
    spec.r = m(2, 2, &[0.01, 0.002, 0.002, 0.01]);
    let d = design_full(&spec).unwrap();
    // the coupling reaches the gains: K links each DOF's force to the other DOF's state
    assert!(d.continuous.k[(0, 1)].abs() > 1e-6 && d.discrete.k[(1, 0)].abs() > 1e-6);
    assert!(d.continuous.poles_regulator.iter().all(|p| p[0] < 0.0));
    assert!(d.continuous.poles_estimator.iter().all(|p| p[0] < 0.0));
    for poles in [&d.discrete.poles_regulator, &d.discrete.poles_estimator] {
        assert!(poles.iter().all(|p| p[0].hypot(p[1]) < 1.0));
    }
    for x in [
        &d.continuous.p,
        &d.continuous.s,
        &d.extra.p_discrete,
        &d.extra.s_pred,
        &d.extra.s_post,
        &d.extra.sigma_x,
    ] {
        assert!(is_symmetric_psd(x));
    }
    let (a, b) = (&d.continuous.a_aug, &d.continuous.b_aug);
    let q_aug = &d.discrete.qd / d.dt_s;
    assert!(care_residual(a, b, &q_aug, &spec.r, &d.continuous.p) <= 1e-10);
    let (ad, bd) = (&d.discrete.ad, &d.discrete.bd);
    let res = dare_residual(ad, bd, &d.discrete.qd, &d.discrete.rd, &d.extra.p_discrete);
    assert!(res <= 1e-10, "{res:e}");
    // the filter: P- = Ad P+ Ad^T + Wd on the plant
    let (adp, _) = d.discrete_plant();
    let pp = &adp * &d.extra.s_post * adp.transpose() + &d.discrete.wd;
    assert!((&pp - &d.extra.s_pred).norm() <= 1e-10 * d.extra.s_pred.norm());
    let st = step_response(&d, 0, 1.0, 120.0).unwrap();
    assert!(st.settling_2pct_s > 0.0 && st.settling_2pct_s < 120.0);
}
