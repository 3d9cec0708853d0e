//! Hydrodynamics and hydrostatics: added mass, damping and restoring (Fossen 2021 ch. 4, 6).

use holdfast_config::skew;
use nalgebra::{Matrix6, Vector3, Vector6};

/// C_A(ν_r) for diagonal M_A = diag(A): [[0, -S(a₁)], [-S(a₁), -S(a₂)]] with
/// a₁ = A₁₋₃ ν_r1, a₂ = A₄₋₆ ν_r2; the yaw row gives the Munk moment (Fossen 2021 eq. 6.43).
pub fn c_a(added_mass: &Vector6<f64>, nu_r: &Vector6<f64>) -> Matrix6<f64> {
    let a = added_mass.component_mul(nu_r);
    let s1 = skew(&Vector3::new(a[0], a[1], a[2]));
    let s2 = skew(&Vector3::new(a[3], a[4], a[5]));
    let mut c = Matrix6::zeros();
    c.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-s1));
    c.fixed_view_mut::<3, 3>(3, 0).copy_from(&(-s1));
    c.fixed_view_mut::<3, 3>(3, 3).copy_from(&(-s2));
    c
}

/// C_A(ν_r) ν_r by cross products, the same as `c_a(..) * nu_r` (Fossen 2021 eq. 6.43).
pub fn c_a_times(added_mass: &Vector6<f64>, nu_r: &Vector6<f64>) -> Vector6<f64> {
    let a = added_mass.component_mul(nu_r);
    let a1 = Vector3::new(a[0], a[1], a[2]);
    let a2 = Vector3::new(a[3], a[4], a[5]);
    let v1 = Vector3::new(nu_r[0], nu_r[1], nu_r[2]);
    let v2 = Vector3::new(nu_r[3], nu_r[4], nu_r[5]);
    let top = -a1.cross(&v2);
    let bottom = -a1.cross(&v1) - a2.cross(&v2);
    Vector6::new(top.x, top.y, top.z, bottom.x, bottom.y, bottom.z)
}

/// D(ν_r) ν_r = D_l ν_r + D_q |ν_r| ν_r, diagonal (Fossen 2021 eq. 6.62 / 6.66).
pub fn damping_times(
    d_lin: &Vector6<f64>,
    d_quad: &Vector6<f64>,
    nu_r: &Vector6<f64>,
) -> Vector6<f64> {
    Vector6::from_fn(|i, _| (d_lin[i] + d_quad[i] * nu_r[i].abs()) * nu_r[i])
}

/// Restoring forces g(η) from W, B, r_g, r_b, body frame (Fossen 2021 eq. 4.6).
pub fn restoring(
    weight_n: f64,
    buoyancy_n: f64,
    r_g_m: &Vector3<f64>,
    r_b_m: &Vector3<f64>,
    phi_rad: f64,
    theta_rad: f64,
) -> Vector6<f64> {
    let (sphi, cphi) = phi_rad.sin_cos();
    let (sth, cth) = theta_rad.sin_cos();
    let (w, b) = (weight_n, buoyancy_n);
    let (xg, yg, zg) = (r_g_m.x, r_g_m.y, r_g_m.z);
    let (xb, yb, zb) = (r_b_m.x, r_b_m.y, r_b_m.z);
    Vector6::new(
        (w - b) * sth,
        -(w - b) * cth * sphi,
        -(w - b) * cth * cphi,
        -(yg * w - yb * b) * cth * cphi + (zg * w - zb * b) * cth * sphi,
        (zg * w - zb * b) * sth + (xg * w - xb * b) * cth * cphi,
        -(xg * w - xb * b) * cth * sphi - (yg * w - yb * b) * sth,
    )
}
