//! The truth model: Fossen's nonlinear 6-DOF equations of motion (paper eq. 1-2), pure and
//! synchronous. State η = [x y z φ θ ψ] (NED, ZYX Euler), ν = [u v w p q r] (body FRD).
//!
//! Relative-velocity form for an irrotational current (Fossen 2021 sec. 10.3):
//! M_RB ν̇ + C_RB(ν) ν + M_A ν̇_r + C_A(ν_r) ν_r + D(ν_r) ν_r + g(η) = τ,
//! ν_r = ν - ν_c, ν_c = [R(Θ)ᵀ v_c; 0]. Integrated by classical fixed-step RK4.

pub mod hydro;
pub mod kinematics;
pub mod rigid_body;

use holdfast_config::{Truth, Vehicle};
use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};

/// Why a truth model cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DynamicsError {
    /// M = M_RB + M_A (after the truth scale factors) is not symmetric positive definite.
    #[error("the truth mass matrix M_RB + M_A is not positive definite")]
    MassNotPositiveDefinite,
}

/// Position and velocity of the vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct State {
    /// η = [x y z (NED, m), φ θ ψ (ZYX Euler, rad)].
    pub eta: Vector6<f64>,
    /// ν = [u v w (body FRD, m/s), p q r (rad/s)].
    pub nu: Vector6<f64>,
}

impl State {
    /// At rest at `eta`.
    pub fn at_rest(eta: Vector6<f64>) -> State {
        State {
            eta,
            nu: Vector6::zeros(),
        }
    }
}

/// What drives the vehicle at one instant: generalized force and the current.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Forcing {
    /// τ, body FRD [X Y Z (N), K M N (N m)]: thrusters plus disturbance.
    pub tau: Vector6<f64>,
    /// Current velocity v_c, NED, m/s.
    pub current_ned_mps: Vector3<f64>,
    /// Its time derivative, NED, m/s².
    pub current_rate_ned_mps2: Vector3<f64>,
}

impl Forcing {
    /// No force, still water.
    pub fn none() -> Forcing {
        Forcing {
            tau: Vector6::zeros(),
            current_ned_mps: Vector3::zeros(),
            current_rate_ned_mps2: Vector3::zeros(),
        }
    }
}

/// Parameters of the 6-DOF truth model, with M⁻¹ precomputed (M is constant).
#[derive(Debug, Clone)]
pub struct Model {
    pub mass_kg: f64,
    /// Inertia about CO, I_b = I_g - m S²(r_g) (Fossen 2021 eq. 3.44).
    pub inertia_co: Matrix3<f64>,
    /// CG relative to CO, body FRD, m.
    pub r_g_m: Vector3<f64>,
    /// CB relative to CO, body FRD, m.
    pub r_b_m: Vector3<f64>,
    /// Diagonal of M_A, kg and kg m².
    pub added_mass: Vector6<f64>,
    /// Diagonal linear damping, N s/m and N m s/rad.
    pub damping_linear: Vector6<f64>,
    /// Diagonal quadratic damping, N s²/m² and N m s²/rad².
    pub damping_quadratic: Vector6<f64>,
    pub weight_n: f64,
    pub buoyancy_n: f64,
    /// M_RB about CO (Fossen 2021 eq. 3.44).
    pub m_rb: Matrix6<f64>,
    /// M_A = diag(added_mass).
    pub m_a: Matrix6<f64>,
    /// (M_RB + M_A)⁻¹.
    pub m_inv: Matrix6<f64>,
}

impl Model {
    /// The nominal vehicle of the configuration (no mismatch).
    pub fn nominal(v: &Vehicle) -> Result<Model, DynamicsError> {
        Model::truth(
            v,
            &Truth {
                mass_scale: 1.0,
                added_mass_scale: 1.0,
                damping_scale: 1.0,
                buoyancy_offset_n: 0.0,
            },
        )
    }

    /// The truth vehicle: mass, inertia and weight times `mass_scale` (W = m g stays consistent),
    /// M_A times `added_mass_scale`, both dampings times `damping_scale`, B + `buoyancy_offset_n`.
    pub fn truth(v: &Vehicle, t: &Truth) -> Result<Model, DynamicsError> {
        Model::from_parts(
            v.mass_kg * t.mass_scale,
            &(v.inertia_cg() * t.mass_scale),
            v.r_g_m,
            v.r_b_m,
            v.added_mass * t.added_mass_scale,
            v.damping_linear * t.damping_scale,
            v.damping_quadratic * t.damping_scale,
            v.weight_n * t.mass_scale,
            v.buoyancy_n + t.buoyancy_offset_n,
        )
    }

    /// From explicit parameters (inertia about the CG).
    #[allow(clippy::too_many_arguments)]
    pub fn from_parts(
        mass_kg: f64,
        inertia_cg: &Matrix3<f64>,
        r_g_m: Vector3<f64>,
        r_b_m: Vector3<f64>,
        added_mass: Vector6<f64>,
        damping_linear: Vector6<f64>,
        damping_quadratic: Vector6<f64>,
        weight_n: f64,
        buoyancy_n: f64,
    ) -> Result<Model, DynamicsError> {
        let m_rb = rigid_body::m_rb(mass_kg, inertia_cg, &r_g_m);
        let m_a = Matrix6::from_diagonal(&added_mass);
        let m_inv = (m_rb + m_a)
            .cholesky()
            .ok_or(DynamicsError::MassNotPositiveDefinite)?
            .inverse();
        let sg = holdfast_config::skew(&r_g_m);
        Ok(Model {
            mass_kg,
            inertia_co: inertia_cg - mass_kg * sg * sg,
            r_g_m,
            r_b_m,
            added_mass,
            damping_linear,
            damping_quadratic,
            weight_n,
            buoyancy_n,
            m_rb,
            m_a,
            m_inv,
        })
    }

    /// M = M_RB + M_A (paper eq. 1).
    pub fn mass_matrix(&self) -> Matrix6<f64> {
        self.m_rb + self.m_a
    }

    /// Kinetic energy ½ νᵀ M ν, J (Fossen 2021 eq. 3.3 plus the fluid's share).
    pub fn kinetic_energy_j(&self, nu: &Vector6<f64>) -> f64 {
        0.5 * nu.dot(&(self.mass_matrix() * nu))
    }

    /// Current in the body frame ν_c = [R(Θ)ᵀ v_c; 0] and its rate
    /// ν̇_c = [Rᵀ v̇_c - S(ν₂) Rᵀ v_c; 0] (Fossen 2021 sec. 10.3; Ṙ = R S(ν₂), eq. 2.30).
    fn current_body(
        eta: &Vector6<f64>,
        nu: &Vector6<f64>,
        f: &Forcing,
    ) -> (Vector6<f64>, Vector6<f64>) {
        let rt = kinematics::rotation(eta[3], eta[4], eta[5]).transpose();
        let vc = rt * f.current_ned_mps;
        let nu2 = Vector3::new(nu[3], nu[4], nu[5]);
        let vc_dot = rt * f.current_rate_ned_mps2 - nu2.cross(&vc);
        (
            Vector6::new(vc.x, vc.y, vc.z, 0.0, 0.0, 0.0),
            Vector6::new(vc_dot.x, vc_dot.y, vc_dot.z, 0.0, 0.0, 0.0),
        )
    }

    /// ν̇ = M⁻¹ (τ + M_A ν̇_c - C_RB(ν) ν - C_A(ν_r) ν_r - D(ν_r) ν_r - g(η)) (paper eq. 1).
    pub fn nu_dot(&self, eta: &Vector6<f64>, nu: &Vector6<f64>, f: &Forcing) -> Vector6<f64> {
        let (nu_c, nu_c_dot) = Model::current_body(eta, nu, f);
        let nu_r = nu - nu_c;
        let rhs = f.tau + self.added_mass.component_mul(&nu_c_dot)
            - self.coupling_and_restoring(nu, &nu_r, eta[3], eta[4])
            - hydro::damping_times(&self.damping_linear, &self.damping_quadratic, &nu_r);
        self.m_inv * rhs
    }

    /// C_RB(ν) ν + C_A(ν_r) ν_r + g(η): the Coriolis, centripetal and Munk terms and the
    /// restoring forces, body frame (what acts besides τ, damping and the current's inertia).
    pub fn coupling_and_restoring(
        &self,
        nu: &Vector6<f64>,
        nu_r: &Vector6<f64>,
        phi_rad: f64,
        theta_rad: f64,
    ) -> Vector6<f64> {
        rigid_body::c_rb_times(self.mass_kg, &self.inertia_co, &self.r_g_m, nu)
            + hydro::c_a_times(&self.added_mass, nu_r)
            + hydro::restoring(
                self.weight_n,
                self.buoyancy_n,
                &self.r_g_m,
                &self.r_b_m,
                phi_rad,
                theta_rad,
            )
    }

    /// (η̇, ν̇) of paper eq. 1-2.
    pub fn derivative(&self, s: &State, f: &Forcing) -> State {
        State {
            eta: kinematics::eta_dot(&s.eta, &s.nu),
            nu: self.nu_dot(&s.eta, &s.nu, f),
        }
    }

    /// One classical RK4 step of length `h_s`; `forcing` = [at t, at t + h/2, at t + h]
    /// (classical 4th-order Runge-Kutta; local error O(h⁵)).
    pub fn rk4_step(&self, s: &State, h_s: f64, forcing: &[Forcing; 3]) -> State {
        let add = |a: &State, k: &State, c: f64| State {
            eta: a.eta + k.eta * c,
            nu: a.nu + k.nu * c,
        };
        let k1 = self.derivative(s, &forcing[0]);
        let k2 = self.derivative(&add(s, &k1, 0.5 * h_s), &forcing[1]);
        let k3 = self.derivative(&add(s, &k2, 0.5 * h_s), &forcing[1]);
        let k4 = self.derivative(&add(s, &k3, h_s), &forcing[2]);
        let w = h_s / 6.0;
        State {
            eta: s.eta + (k1.eta + k2.eta * 2.0 + k3.eta * 2.0 + k4.eta) * w,
            nu: s.nu + (k1.nu + k2.nu * 2.0 + k3.nu * 2.0 + k4.nu) * w,
        }
    }
}
