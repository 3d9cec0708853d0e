//! Rigid-body kinetics about the body origin CO with the CG at r_g (Fossen 2021 ch. 3).

use holdfast_config::skew;
use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};

/// M_RB about CO: [[m I, -m S(r_g)], [m S(r_g), I_g - m S²(r_g)]] (Fossen 2021 eq. 3.44).
pub fn m_rb(mass_kg: f64, inertia_cg: &Matrix3<f64>, r_g_m: &Vector3<f64>) -> Matrix6<f64> {
    let s = skew(r_g_m);
    let mut out = Matrix6::zeros();
    out.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&(Matrix3::identity() * mass_kg));
    out.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-mass_kg * s));
    out.fixed_view_mut::<3, 3>(3, 0).copy_from(&(mass_kg * s));
    out.fixed_view_mut::<3, 3>(3, 3)
        .copy_from(&(inertia_cg - mass_kg * s * s));
    out
}

/// C_RB(ν), linear-velocity-independent form:
/// [[m S(ν₂), -m S(ν₂) S(r_g)], [m S(r_g) S(ν₂), -S(I_b ν₂)]] (Fossen 2021 eq. 3.57).
pub fn c_rb(
    mass_kg: f64,
    inertia_co: &Matrix3<f64>,
    r_g_m: &Vector3<f64>,
    nu: &Vector6<f64>,
) -> Matrix6<f64> {
    let nu2 = Vector3::new(nu[3], nu[4], nu[5]);
    let s2 = skew(&nu2);
    let sg = skew(r_g_m);
    let mut c = Matrix6::zeros();
    c.fixed_view_mut::<3, 3>(0, 0).copy_from(&(mass_kg * s2));
    c.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&(-mass_kg * s2 * sg));
    c.fixed_view_mut::<3, 3>(3, 0)
        .copy_from(&(mass_kg * sg * s2));
    c.fixed_view_mut::<3, 3>(3, 3)
        .copy_from(&(-skew(&(inertia_co * nu2))));
    c
}

/// C_RB(ν) ν by cross products, the same as `c_rb(..) * nu` (Fossen 2021 eq. 3.57).
pub fn c_rb_times(
    mass_kg: f64,
    inertia_co: &Matrix3<f64>,
    r_g_m: &Vector3<f64>,
    nu: &Vector6<f64>,
) -> Vector6<f64> {
    let nu1 = Vector3::new(nu[0], nu[1], nu[2]);
    let nu2 = Vector3::new(nu[3], nu[4], nu[5]);
    let top = mass_kg * (nu2.cross(&nu1) - nu2.cross(&r_g_m.cross(&nu2)));
    let bottom = mass_kg * r_g_m.cross(&nu2.cross(&nu1)) - (inertia_co * nu2).cross(&nu2);
    Vector6::new(top.x, top.y, top.z, bottom.x, bottom.y, bottom.z)
}
