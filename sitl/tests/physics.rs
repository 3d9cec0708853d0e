//! The truth model tested by its defining properties (Fossen 2021 ch. 2-6).

use holdfast_config::{Config, skew};
use holdfast_sitl::dynamics::kinematics::{quaternion_wxyz, rotation, t_theta};
use holdfast_sitl::dynamics::rigid_body::{c_rb, c_rb_times, m_rb};
use holdfast_sitl::dynamics::{Forcing, Model, State, hydro};
use holdfast_sitl::{SimOptions, Simulator};
use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};
use proptest::prelude::*;

fn paper() -> Config {
    Config::builtin_default().expect("built-in config")
}

fn bluerov() -> Config {
    let p = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/bluerov2-heavy.toml");
    Config::from_file(std::path::Path::new(p)).expect("bluerov2-heavy.toml")
}

fn calm(cfg: &Config) -> Simulator {
    Simulator::new(
        cfg,
        SimOptions {
            calm: true,
            ..SimOptions::default()
        },
    )
    .expect("simulator")
}

fn assert_spd(name: &str, m: &Matrix6<f64>) {
    let asym = (m - m.transpose()).abs().max();
    assert!(asym < 1e-9 * m.abs().max(), "{name} not symmetric: {asym}");
    assert!(m.cholesky().is_some(), "{name} not positive definite: {m}");
}

#[test]
fn mass_matrices_are_symmetric_positive_definite() {
    for cfg in [paper(), bluerov()] {
        let model = Model::nominal(&cfg.vehicle).expect("model");
        assert_spd("M_RB", &model.m_rb);
        assert_spd("M_A", &model.m_a);
        assert_spd("M", &model.mass_matrix());
        // Same M_RB as the config crate's (Fossen 2021 eq. 3.44), written independently.
        let d = (model.m_rb - cfg.vehicle.m_rb()).abs().max();
        assert!(d < 1e-9, "M_RB differs from holdfast-config's by {d}");
    }
}

fn v6(a: [f64; 6]) -> Vector6<f64> {
    Vector6::from(a)
}

proptest! {
    #[test]
    fn m_rb_spd_for_any_cg_offset(m in 1.0f64..5000.0, ix in 0.1f64..500.0, iy in 0.1f64..500.0,
                                  iz in 0.1f64..500.0, gx in -0.5f64..0.5, gy in -0.5f64..0.5, gz in -0.5f64..0.5) {
        let mrb = m_rb(m, &Matrix3::from_diagonal(&Vector3::new(ix, iy, iz)), &Vector3::new(gx, gy, gz));
        assert_spd("M_RB", &mrb);
    }

    #[test]
    fn coriolis_matrices_are_skew_symmetric(nu in proptest::array::uniform6(-3.0f64..3.0),
                                             g in proptest::array::uniform3(-0.3f64..0.3)) {
        let cfg = paper();
        let mut model = Model::nominal(&cfg.vehicle).expect("model");
        model.r_g_m = Vector3::from(g);
        let sg = skew(&model.r_g_m);
        model.inertia_co = cfg.vehicle.inertia_cg() - model.mass_kg * sg * sg;
        let nu = v6(nu);
        let crb = c_rb(model.mass_kg, &model.inertia_co, &model.r_g_m, &nu);
        let ca = hydro::c_a(&model.added_mass, &nu);
        for (name, c) in [("C_RB", crb), ("C_A", ca)] {
            let s = (c + c.transpose()).abs().max();
            prop_assert!(s < 1e-9 * (1.0 + c.abs().max()), "{} + {}ᵀ = {}", name, name, s);
        }
        // The fast cross-product forms equal the matrices times ν.
        let e1 = (crb * nu - c_rb_times(model.mass_kg, &model.inertia_co, &model.r_g_m, &nu)).abs().max();
        let e2 = (ca * nu - hydro::c_a_times(&model.added_mass, &nu)).abs().max();
        prop_assert!(e1 < 1e-9 && e2 < 1e-9, "C ν forms differ: {} {}", e1, e2);
        // Skew-symmetry means no work: νᵀ C ν = 0.
        prop_assert!(nu.dot(&(crb * nu)).abs() < 1e-8 && nu.dot(&(ca * nu)).abs() < 1e-8);
    }

    #[test]
    fn kinematics_match_finite_differences(phi in -1.2f64..1.2, theta in -1.2f64..1.2, psi in -3.1f64..3.1,
                                           nu2 in proptest::array::uniform3(-1.0f64..1.0)) {
        // Euler rates Θ̇ = T(Θ) ν₂ must reproduce the body rates: S(ν₂) = Rᵀ Ṙ (Fossen 2021 eq. 2.30, 2.41).
        let w = Vector3::from(nu2);
        let rate = t_theta(phi, theta) * w;
        let dt = 1e-6;
        let rp = rotation(phi + rate.x * dt, theta + rate.y * dt, psi + rate.z * dt);
        let rm = rotation(phi - rate.x * dt, theta - rate.y * dt, psi - rate.z * dt);
        let r = rotation(phi, theta, psi);
        let s = r.transpose() * (rp - rm) / (2.0 * dt);
        prop_assert!((s - skew(&w)).abs().max() < 1e-6, "Rᵀ Ṙ = {} vs S(ν₂) = {}", s, skew(&w));
        // R is a rotation, and its quaternion (Fossen eq. 2.64) gives the same matrix.
        prop_assert!((r.transpose() * r - Matrix3::identity()).abs().max() < 1e-12);
        prop_assert!((r.determinant() - 1.0).abs() < 1e-12);
        let q = quaternion_wxyz(phi, theta, psi);
        let uq = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]));
        prop_assert!((uq.to_rotation_matrix().into_inner() - r).abs().max() < 1e-12);
        // Position rate = R ν₁: a finite difference of the integrated position at fixed attitude.
        let nu1 = Vector3::new(0.3, -0.2, 0.1);
        let model = Model::nominal(&paper().vehicle).expect("model");
        let eta = Vector6::new(1.0, 2.0, 3.0, phi, theta, psi);
        let d = model.derivative(&State { eta, nu: Vector6::new(nu1.x, nu1.y, nu1.z, 0.0, 0.0, 0.0) }, &Forcing::none());
        prop_assert!((Vector3::new(d.eta[0], d.eta[1], d.eta[2]) - r * nu1).abs().max() < 1e-12);
    }
}

/// Undamped, unforced, no restoring: the model without D and g.
fn conservative_model() -> Model {
    let v = paper().vehicle;
    let r = Vector3::new(0.05, -0.03, 0.08);
    Model::from_parts(
        v.mass_kg,
        &v.inertia_cg(),
        r,
        r,
        v.added_mass,
        Vector6::zeros(),
        Vector6::zeros(),
        v.weight_n,
        v.weight_n,
    )
    .expect("model")
}

#[test]
fn rk4_conserves_kinetic_energy_without_damping_or_forces() {
    let model = conservative_model();
    let h = 0.01;
    let mut s = State {
        eta: Vector6::zeros(),
        nu: v6([0.8, -0.4, 0.3, 0.2, -0.15, 0.25]),
    };
    let e0 = model.kinetic_energy_j(&s.nu);
    let f = [Forcing::none(); 3];
    let mut worst = 0.0f64;
    for _ in 0..(100.0 / h) as usize {
        s = model.rk4_step(&s, h, &f);
        worst = worst.max(((model.kinetic_energy_j(&s.nu) - e0) / e0).abs());
    }
    // Stated tolerance: 1e-8 relative over 100 s at h = 10 ms.
    assert!(
        worst < 1e-8,
        "kinetic energy drifted by {worst:e} (relative) over 100 s"
    );
    println!("max relative kinetic-energy drift over 100 s at h = {h} s: {worst:e}");
}

#[test]
fn still_calm_neutral_vehicle_stays_at_rest() {
    for cfg in [paper()] {
        let mut sim = calm(&cfg);
        for _ in 0..(60.0 / sim.period_s()) as usize {
            sim.advance(&[0.0; 4]);
        }
        let s = sim.state();
        assert!(s.eta.abs().max() < 1e-12, "moved: η = {}", s.eta);
        assert!(s.nu.abs().max() < 1e-12, "moved: ν = {}", s.nu);
    }
}

#[test]
fn zero_thrust_drifts_with_the_current() {
    let cfg = paper();
    let mut sim = Simulator::new(
        &cfg,
        SimOptions {
            calm: true,
            current_speed_mps: Some(0.5),
            current_dir_deg: Some(45.0),
            ..SimOptions::default()
        },
    )
    .expect("simulator");
    for _ in 0..(400.0 / sim.period_s()) as usize {
        sim.advance(&[0.0; 4]);
    }
    let s = sim.state();
    let r = rotation(s.eta[3], s.eta[4], s.eta[5]);
    let v_ned = r * Vector3::new(s.nu[0], s.nu[1], s.nu[2]);
    let want = Vector3::new(0.5, 0.5, 0.0) * std::f64::consts::FRAC_1_SQRT_2;
    let err = (v_ned - want).norm();
    assert!(
        err < 1e-3,
        "NED velocity {v_ned} after 400 s, want the current {want} (error {err})"
    );
}

#[test]
fn constant_surge_thrust_reaches_the_damping_balance_speed() {
    // [c, c, -c, -c] on the vectored-X layout is pure surge: X = 4 · 180 c / √2, Y = N = 0.
    // Kept below ~0.55 m/s: faster, the pitch Munk moment (A33 - A11) u² exceeds the BG
    // restoring moment z_g W and the finless hull pitches away (real physics, not a bug).
    let cfg = paper();
    let mut sim = calm(&cfg);
    let c = 0.15;
    let f = 4.0 * 180.0 * c * std::f64::consts::FRAC_1_SQRT_2;
    let (dl, dq) = (
        cfg.vehicle.damping_linear[0],
        cfg.vehicle.damping_quadratic[0],
    );
    // F = d_l u + d_q u² (Fossen 2021 eq. 6.62 at steady state).
    let u_want = (-dl + (dl * dl + 4.0 * dq * f).sqrt()) / (2.0 * dq);
    for _ in 0..(200.0 / sim.period_s()) as usize {
        sim.advance(&[c, c, -c, -c]);
    }
    let u = sim.state().nu[0];
    assert!(
        ((u - u_want) / u_want).abs() < 1e-6,
        "surge {u} m/s, want {u_want} m/s"
    );
    assert!(
        sim.state().nu.remove_row(0).abs().max() < 1e-8,
        "other DOFs moved: {}",
        sim.state().nu
    );
}

#[test]
fn thruster_lag_is_exact_first_order() {
    let cfg = paper();
    let mut sim = calm(&cfg);
    sim.advance(&[1.0, 0.0, 0.0, 0.0]);
    let t = sim.period_s();
    let want = 180.0 * (1.0 - (-t / 0.1f64).exp());
    let got = sim.truth().thrust_n[0];
    assert!(
        (got - want).abs() < 1e-9,
        "thrust {got} N after {t} s, want {want} N"
    );
    // Clamp, NaN -> 0 (counted), asymmetric limits come from the config.
    sim.set_command(&[f64::NAN, 7.0, -7.0]);
    let tr = sim.truth();
    assert_eq!(tr.command, vec![0.0, 1.0, -1.0, 0.0]);
    assert_eq!(sim.stats().non_finite_commands, 1);
}

/// Error of x(T) at step h against a fine reference, on the full nonlinear model (damping,
/// restoring, Coriolis, constant forcing), from a generic state.
fn rk4_error(model: &Model, h: f64, reference: &State, t_end: f64) -> f64 {
    let mut s = initial();
    let f = [forcing(); 3];
    for _ in 0..(t_end / h).round() as usize {
        s = model.rk4_step(&s, h, &f);
    }
    (s.eta - reference.eta)
        .abs()
        .max()
        .max((s.nu - reference.nu).abs().max())
}

fn initial() -> State {
    State {
        eta: v6([0.0, 0.0, 0.0, 0.3, -0.2, 0.5]),
        nu: v6([0.6, -0.3, 0.2, 0.4, -0.3, 0.3]),
    }
}

fn forcing() -> Forcing {
    Forcing {
        tau: v6([200.0, -100.0, 50.0, 10.0, -20.0, 60.0]),
        current_ned_mps: Vector3::new(0.3, 0.2, 0.0),
        current_rate_ned_mps2: Vector3::zeros(),
    }
}

#[test]
fn rk4_error_falls_at_fourth_order() {
    for cfg in [paper(), bluerov()] {
        let model = Model::nominal(&cfg.vehicle).expect("model");
        let t_end: f64 = 10.0;
        let h_ref = 0.01 / 16.0;
        let mut r = initial();
        for _ in 0..(t_end / h_ref).round() as usize {
            r = model.rk4_step(&r, h_ref, &[forcing(); 3]);
        }
        let hs = [0.04, 0.02, 0.01];
        let e: Vec<f64> = hs
            .iter()
            .map(|&h| rk4_error(&model, h, &r, t_end))
            .collect();
        for i in 0..2 {
            let ratio = e[i] / e[i + 1];
            assert!(
                (11.0..24.0).contains(&ratio),
                "{}: error({}) / error({}) = {ratio}, want ~16 (errors {e:?})",
                cfg.vehicle.name,
                hs[i],
                hs[i + 1]
            );
        }
        let e_default = rk4_error(&model, cfg.sitl.physics_step_s, &r, t_end);
        println!(
            "{}: RK4 global error over 10 s: h=0.04 {:.2e}, 0.02 {:.2e}, 0.01 {:.2e}; default h={} {:.2e}",
            cfg.vehicle.name, e[0], e[1], e[2], cfg.sitl.physics_step_s, e_default
        );
    }
}
