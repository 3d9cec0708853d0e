//! Kinematics with ZYX Euler angles Θ = [φ, θ, ψ] (Fossen 2021 sec. 2.2.1): NED position,
//! body FRD velocities.

use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};

/// R(Θ) = Rz(ψ) Ry(θ) Rx(φ), body FRD -> NED (Fossen 2021 eq. 2.18).
pub fn rotation(phi_rad: f64, theta_rad: f64, psi_rad: f64) -> Matrix3<f64> {
    let (sphi, cphi) = phi_rad.sin_cos();
    let (sth, cth) = theta_rad.sin_cos();
    let (spsi, cpsi) = psi_rad.sin_cos();
    Matrix3::new(
        cpsi * cth,
        -spsi * cphi + cpsi * sth * sphi,
        spsi * sphi + cpsi * cphi * sth,
        spsi * cth,
        cpsi * cphi + sphi * sth * spsi,
        -cpsi * sphi + sth * spsi * cphi,
        -sth,
        cth * sphi,
        cth * cphi,
    )
}

/// T(Θ), Θ̇ = T(Θ) ν₂, singular at θ = ±90° (Fossen 2021 eq. 2.41).
pub fn t_theta(phi_rad: f64, theta_rad: f64) -> Matrix3<f64> {
    let (sphi, cphi) = phi_rad.sin_cos();
    let (sth, cth) = theta_rad.sin_cos();
    let tth = sth / cth;
    Matrix3::new(
        1.0,
        sphi * tth,
        cphi * tth,
        0.0,
        cphi,
        -sphi,
        0.0,
        sphi / cth,
        cphi / cth,
    )
}

/// J(η) = diag(R(Θ), T(Θ)), η̇ = J(η) ν (Fossen 2021 eq. 2.40).
pub fn j_eta(eta: &Vector6<f64>) -> Matrix6<f64> {
    let mut j = Matrix6::zeros();
    j.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&rotation(eta[3], eta[4], eta[5]));
    j.fixed_view_mut::<3, 3>(3, 3)
        .copy_from(&t_theta(eta[3], eta[4]));
    j
}

/// η̇ = J(η) ν without forming the 6x6 matrix (Fossen 2021 eq. 2.40).
pub fn eta_dot(eta: &Vector6<f64>, nu: &Vector6<f64>) -> Vector6<f64> {
    let r = rotation(eta[3], eta[4], eta[5]);
    let t = t_theta(eta[3], eta[4]);
    let p = r * Vector3::new(nu[0], nu[1], nu[2]);
    let a = t * Vector3::new(nu[3], nu[4], nu[5]);
    Vector6::new(p.x, p.y, p.z, a.x, a.y, a.z)
}

/// Unit quaternion [w, x, y, z] of R(Θ) (ZYX order, Fossen 2021 eq. 2.18 / 2.64).
pub fn quaternion_wxyz(phi_rad: f64, theta_rad: f64, psi_rad: f64) -> [f64; 4] {
    let (sr, cr) = (0.5 * phi_rad).sin_cos();
    let (sp, cp) = (0.5 * theta_rad).sin_cos();
    let (sy, cy) = (0.5 * psi_rad).sin_cos();
    [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]
}

/// Wraps an angle to (-π, π].
pub fn wrap_pi(a_rad: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    let mut a = a_rad % two_pi;
    if a > std::f64::consts::PI {
        a -= two_pi;
    } else if a <= -std::f64::consts::PI {
        a += two_pi;
    }
    a
}
