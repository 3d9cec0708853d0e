//! The hydrodynamic force of the truth model (sitl/src/dynamics, Fossen 2021 sec. 10.3) and
//! its first derivatives at rest in a constant current, in closed form.
//!
//! At station keeping nu = 0, phi = theta = 0 and the body current is nu_c = [v_c; 0] with
//! v_c = Rz(psi)^T v_c,ned. The force on the vehicle (body FRD) is
//! f(nu, psi) = M_A nu_c_dot - C_A(nu_r) nu_r - D(nu_r) nu_r, nu_r = nu - nu_c, with
//! nu_c_dot = [-omega x v_c; 0] for a constant current. Rigid-body Coriolis is quadratic in nu
//! and restoring does not depend on nu or psi, so neither enters the derivatives. With
//! diagonal M_A = diag(A), a = A_1..3 o v_c (o: element-wise) and d = d_lin + 2 d_quad |nu_r|:
//!
//! - f0 = [(d_lin + d_quad |v_c|) o v_c; a x v_c] (drag along the current, and the Munk
//!   moment, yaw (A_u - A_v) v_cx v_cy);
//! - df/dnu = [[-diag(d_1..3), diag(A_1..3) S(v_c) - S(a)], [S(v_c) diag(A_1..3) - S(a),
//!   -diag(d_4..6)]] (the off-diagonal blocks: the M_A nu_c_dot term and C_A);
//! - df/dpsi = -(df/dnu)[:, 0..3] dv_c/dpsi, dv_c/dpsi = -e3 x v_c = [v_cy, -v_cx, 0].
//!
//! The yaw entry of -df/dpsi is (A_u - A_v)(v_cy^2 - v_cx^2) = (Y_vdot - X_udot) U^2 cos(2 beta)
//! (beta: the angle between the bow and where the current comes from): the Munk spring,
//! negative in a head or tail current.

use holdfast_config::skew;
use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};

use crate::config::Vehicle;

/// The force of the current on the vehicle at rest and its derivatives (body FRD, 6 DOF,
/// [X Y Z N N N] in N and N m).
#[derive(Debug, Clone, PartialEq)]
pub struct HydroLinearization {
    /// f at nu = 0 (N, N m): what the thrusters must cancel to hold station.
    pub force: Vector6<f64>,
    /// df/dnu at nu = 0 (N s/m, N m s/rad and the cross terms); the damping of the linear
    /// model is its negative.
    pub d_force_d_nu: Matrix6<f64>,
    /// df/dpsi at nu = 0 (N/rad, N m/rad); the stiffness column of the yaw DOF is its
    /// negative.
    pub d_force_d_psi: Vector6<f64>,
}

/// v_c in body axes at heading `heading_rad`, phi = theta = 0: Rz(psi)^T v_c,ned.
pub fn current_body(current_ned_mps: &Vector3<f64>, heading_rad: f64) -> Vector3<f64> {
    let (s, c) = heading_rad.sin_cos();
    let v = current_ned_mps;
    Vector3::new(c * v.x + s * v.y, -s * v.x + c * v.y, v.z)
}

/// Linearizes the hydrodynamic force of `vehicle` at rest at heading `heading_rad` in the
/// constant current `current_ned_mps` (NED, m/s); see the module docs for the formulas.
pub fn linearize_hydro(
    vehicle: &Vehicle,
    current_ned_mps: &Vector3<f64>,
    heading_rad: f64,
) -> HydroLinearization {
    let vc = current_body(current_ned_mps, heading_rad);
    let am = &vehicle.added_mass;
    let (dl, dq) = (&vehicle.damping_linear, &vehicle.damping_quadratic);
    let a_lin = Matrix3::from_diagonal(&Vector3::new(am[0], am[1], am[2]));
    let a = a_lin * vc;
    let mut force = Vector6::zeros();
    let mut jac = Matrix6::zeros();
    for i in 0..3 {
        force[i] = (dl[i] + dq[i] * vc[i].abs()) * vc[i];
        jac[(i, i)] = -(dl[i] + 2.0 * dq[i] * vc[i].abs());
        // angular nu_r = 0: only the linear damping
        jac[(i + 3, i + 3)] = -dl[i + 3];
    }
    force.fixed_rows_mut::<3>(3).copy_from(&a.cross(&vc));
    let s_vc = skew(&vc);
    let s_a = skew(&a);
    jac.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&(a_lin * s_vc - s_a));
    jac.fixed_view_mut::<3, 3>(3, 0)
        .copy_from(&(s_vc * a_lin - s_a));
    let dvc_dpsi = Vector3::new(vc.y, -vc.x, 0.0);
    let d_force_d_psi = -(jac.fixed_columns::<3>(0) * dvc_dpsi);
    HydroLinearization {
        force,
        d_force_d_nu: jac,
        d_force_d_psi,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use holdfast_sitl::dynamics::{Forcing, Model, hydro, kinematics};

    fn vehicle() -> Vehicle {
        crate::config::Config::builtin_default()
            .expect("the built-in configuration")
            .vehicle
    }

    fn ned(speed_mps: f64, toward_deg: f64) -> Vector3<f64> {
        let (s, c) = toward_deg.to_radians().sin_cos();
        Vector3::new(speed_mps * c, speed_mps * s, 0.0)
    }

    /// M nu_dot of the SITL's nonlinear model at rest-plus-`nu`, heading `psi`, no thrust.
    fn m_nu_dot(
        model: &Model,
        current: &Vector3<f64>,
        psi: f64,
        nu: &Vector6<f64>,
    ) -> Vector6<f64> {
        let eta = Vector6::new(0.0, 0.0, 0.0, 0.0, 0.0, psi);
        let f = Forcing {
            current_ned_mps: *current,
            ..Forcing::none()
        };
        model.mass_matrix() * model.nu_dot(&eta, nu, &f)
    }

    #[test]
    fn closed_form_matches_central_differences_of_the_sitl_model() {
        let v = vehicle();
        let model = Model::nominal(&v).expect("the built-in vehicle has an SPD mass matrix");
        let h = 1e-7;
        let mut cases = 0;
        for &speed in &[0.2, 0.5, 1.0] {
            for &toward in &[0.0, 16.0, 90.0, 180.0, 235.0] {
                for &heading in &[0.0, 16.0, 90.0, 180.0, -70.0] {
                    let cur = ned(speed, toward);
                    let psi = f64::to_radians(heading);
                    let lin = linearize_hydro(&v, &cur, psi);
                    let tag = format!("{speed} m/s toward {toward} deg, heading {heading} deg");
                    // the force at rest, from the SITL's own C_A and damping
                    let vc = kinematics::rotation(0.0, 0.0, psi).transpose() * cur;
                    let nu_r = -Vector6::new(vc.x, vc.y, vc.z, 0.0, 0.0, 0.0);
                    let f0 = -hydro::c_a_times(&v.added_mass, &nu_r)
                        - hydro::damping_times(&v.damping_linear, &v.damping_quadratic, &nu_r);
                    assert!(
                        (lin.force - f0).amax() < 1e-9,
                        "{tag}: f0 {} vs {f0}",
                        lin.force
                    );
                    // d/dnu, column by column
                    for j in 0..6 {
                        let mut e = Vector6::zeros();
                        e[j] = h;
                        let fd = (m_nu_dot(&model, &cur, psi, &e)
                            - m_nu_dot(&model, &cur, psi, &(-e)))
                            / (2.0 * h);
                        let col = lin.d_force_d_nu.column(j).into_owned();
                        assert!((col - fd).amax() < 2e-3, "{tag}: column {j}: {col} vs {fd}");
                    }
                    // d/dpsi
                    let z = Vector6::zeros();
                    let fd = (m_nu_dot(&model, &cur, psi + h, &z)
                        - m_nu_dot(&model, &cur, psi - h, &z))
                        / (2.0 * h);
                    assert!(
                        (lin.d_force_d_psi - fd).amax() < 2e-3,
                        "{tag}: d/dpsi {} vs {fd}",
                        lin.d_force_d_psi
                    );
                    cases += 1;
                }
            }
        }
        assert_eq!(cases, 75);
    }

    #[test]
    fn yaw_stiffness_is_the_munk_spring() {
        let v = vehicle();
        let (a_u, a_v) = (v.added_mass[0], v.added_mass[1]);
        for &u in &[0.25, 0.5] {
            // head current (comes from the bow: flows toward 180 deg for heading 0), tail,
            // and beam: -df/dpsi of yaw = (Y_vdot - X_udot) U^2 cos(2 beta), Y_vdot = -A_v.
            for (toward, beta) in [
                (180.0f64, 0.0f64),
                (0.0, 180.0),
                (90.0, 90.0),
                (225.0, 45.0),
            ] {
                let lin = linearize_hydro(&v, &ned(u, toward), 0.0);
                let k = -lin.d_force_d_psi[5];
                let want = (a_u - a_v) * u * u * (2.0 * beta.to_radians()).cos();
                assert!(
                    (k - want).abs() < 1e-9 * want.abs().max(1.0),
                    "{u} {toward}: {k} vs {want}"
                );
            }
        }
        // The figure of docs/results.md: a negative spring of about 323 N m/rad at 0.5 m/s.
        let k = -linearize_hydro(&v, &ned(0.5, 180.0), 0.0).d_force_d_psi[5];
        assert!((k + 322.6).abs() < 0.1, "Munk spring {k}");
    }

    #[test]
    fn still_water_gives_the_linear_damping_and_nothing_else() {
        let v = vehicle();
        for &psi in &[0.0, 1.0, -2.5] {
            let lin = linearize_hydro(&v, &Vector3::zeros(), psi);
            assert_eq!(lin.force, Vector6::zeros());
            assert_eq!(lin.d_force_d_psi, Vector6::zeros());
            assert_eq!(lin.d_force_d_nu, -Matrix6::from_diagonal(&v.damping_linear));
        }
    }
}
