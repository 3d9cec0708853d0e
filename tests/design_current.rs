//! Paper sec. 4.2 in miniature, on the linear discrete model: a constant current force the
//! filter does not model. The integral law (integrating the measurement) drives y to the
//! setpoint; plain LQG settles at an offset (about 1.0 m).

use holdfast::config::Dof;
use holdfast::design::{Design, DesignSpec, design_full};
use nalgebra::{DMatrix, DVector};

fn paper_design() -> Design {
    let diag = |v: &[f64]| DMatrix::from_diagonal(&DVector::from_row_slice(v));
    let spec = DesignSpec {
        dofs: vec![Dof::X, Dof::Y, Dof::Yaw],
        m: diag(&[1297.7065280261193, 2588.057634326864, 628.098272355417]),
        d: diag(&[64.88532640130596, 129.4028817163432, 125.6196544710834]),
        k: DMatrix::zeros(3, 3),
        q: DMatrix::identity(6, 6),
        qe: DMatrix::identity(3, 3) * 0.01,
        r: diag(&[1e-5, 1e-5, 2.777777777777778e-05]),
        disturbance_std: DVector::from_row_slice(&[100.0, 100.0, 100.0]),
        measurement_std: DVector::from_row_slice(&[0.05, 0.05, 0.02]),
        dt_s: 0.02,
    };
    design_full(&spec).unwrap()
}

/// Runs the implemented loop (measurement update, law, Euler integral of y, time update)
/// with a constant force `tau_c` added at the plant input; returns (final y, final u).
fn run(
    design: &Design,
    integral: bool,
    tau_c: &DVector<f64>,
    t_s: f64,
) -> (DVector<f64>, DVector<f64>) {
    let (ad, bd) = design.discrete_plant();
    let (kx, ke) = design.discrete_gains();
    let k_plain = &design.extra.k_plain_discrete;
    let c = &design.plant.c;
    let l = &design.discrete.l;
    let dt = design.dt_s;
    let n = design.n_dof();
    let mut x = DVector::zeros(2 * n);
    let mut xh_minus = DVector::zeros(2 * n);
    let mut e = DVector::zeros(n);
    let mut u = DVector::zeros(n);
    let mut y = DVector::zeros(n);
    for _ in 0..(t_s / dt).round() as usize {
        y = c * &x;
        let xh = &xh_minus + l * (&y - c * &xh_minus);
        u = if integral {
            -(&kx * &xh) - &ke * &e
        } else {
            -(k_plain * &xh)
        };
        if integral {
            e -= &y * dt;
        }
        x = &ad * &x + &bd * (&u + tau_c);
        xh_minus = &ad * &xh + &bd * &u;
    }
    (y, u)
}

#[test]
fn integral_lqg_rejects_constant_current_and_plain_lqg_does_not() {
    let design = paper_design();
    let tau_c = DVector::from_row_slice(&[52.63, 160.12, -161.29]);
    let (y, u) = run(&design, true, &tau_c, 400.0);
    assert!(y.amax() < 1e-6, "integral LQG offset {y}");
    // steady thrust cancels the current
    assert!((&u + &tau_c).amax() < 1e-3, "steady tau {u}");

    let (y0, _) = run(&design, false, &tau_c, 400.0);
    let offset = (y0[0] * y0[0] + y0[1] * y0[1]).sqrt();
    assert!(offset > 0.5, "plain LQG offset {offset}");
    // analytic steady state of the plain loop: 1.000 m (0.3201, 0.9476), heading -1.149 rad
    assert!((offset - 1.0002).abs() < 0.01, "plain LQG offset {offset}");
    assert!((y0[2] + 1.1489).abs() < 0.01, "plain LQG heading {}", y0[2]);
}
