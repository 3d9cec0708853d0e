//! Control laws: integral LQG (paper eq. 12-14, the default), plain LQG and PID baselines,
//! anti-windup tied to saturation, bumpless switching, and the reference model.
//!
//! # Frames
//! The gains are designed at psi = 0 with eta_dot = nu (paper eq. 3). Every law runs in
//! body-aligned coordinates ([`frame`]): with T(psi) = blockdiag(R2(psi) on (x, y), 1 for z
//! and yaw), the error is err_b = blockdiag(T, T)^T (x_hat_n - x_ref_n) with the heading
//! error wrapped to (-pi, pi], and tau comes out in body axes (N, N m). The integral state e
//! is stored in NED, so a world-fixed current force stays put while the vehicle turns, and is
//! rotated into body axes for the law.
//!
//! # One control step ([`Controller::step`]), REPORT sec. 5 order
//! The caller has already fused y_k into the filter (current-estimator form). Then:
//! 1. err_b = T^T (x_hat_k - x_ref_k), heading wrapped;
//! 2. u_k = law(err_b, e_b), clipped per DOF to `tau_max`;
//! 3. e_{k+1} = e_k + dt T^T (ref_k - y_k) (forward Euler of the **measurement**, REPORT
//!    sec. 10.1; heading wrapped), with the anti-windup rule below;
//! 4. the caller applies u_k and uses the tau actually applied in the filter's time update.
//!
//! # Anti-windup
//! A DOF counts as saturated when this step's clip hit `tau_max` on it, or the last
//! allocation reported it saturated. On a saturated DOF the integrator may only shrink: an
//! update that would grow |e_b,i| is skipped (conditional integration, as
//! ArduPilot's `AC_PID` limit flag). Unsaturated DOFs integrate normally.
//!
//! # Bumpless switching
//! [`Controller::set_mode`] takes effect at the next step, which initialises the new law's
//! integrator so that its first (clipped) output equals the last output:
//! integral LQG solves -Ke e = u_prev + Kx err_b; PID sets Ki e = u_prev - P - D per DOF.
//! Plain LQG has no state: its first output jumps by u_lqg - u_prev, at most the distance
//! between two points of the tau_max box (2 tau_max per DOF). A PID DOF with Ki = 0 (or a
//! singular Ke) can also jump. Setpoint changes are made bumpless by the reference model
//! ([`reference`]), which starts from the estimate and moves continuously.

pub mod frame;
pub mod ilqg;
pub mod pid;
pub mod reference;

#[cfg(test)]
pub(crate) mod test_support;

use nalgebra::{DMatrix, DVector};

use crate::config::{self, ControlMode, Dof};

pub use frame::{DofLayout, wrap_pi};
pub use ilqg::{IlqgLaw, LqgLaw};
pub use pid::PidLaw;
pub use reference::{RefState, ReferenceModel};

/// Errors of construction and of malformed inputs.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ControlError {
    #[error("no controlled DOFs")]
    NoDofs,
    #[error("DOF {0} listed twice")]
    DuplicateDof(&'static str),
    #[error("{what}: expected {expected:?} (rows, cols), got {got:?}")]
    Shape {
        what: &'static str,
        expected: (usize, usize),
        got: (usize, usize),
    },
    #[error("{0}: non-finite or out-of-range value")]
    NonFinite(&'static str),
}

/// Gains from the design (n = number of controlled DOFs, columns of Kx and K0 are [eta; nu]).
#[derive(Debug, Clone)]
pub struct ControlGains {
    /// Integral LQG state gain, n x 2n.
    pub kx: DMatrix<f64>,
    /// Integral LQG integral gain, n x n (negative with e = int(ref - y)).
    pub ke: DMatrix<f64>,
    /// Plain LQG gain, n x 2n.
    pub k0: DMatrix<f64>,
}

/// Inputs of one control step. All NED, in the order of `dofs`.
#[derive(Debug, Clone, Copy)]
pub struct ControlInput<'a> {
    /// Filter estimate x_hat = [eta; R nu] (2n) after fusing this sample.
    pub x_hat_ned: &'a DVector<f64>,
    /// This sample's measured pose y (n), or None when it was not fused (refused by the
    /// filter): the integrator then holds.
    pub y_ned: Option<&'a DVector<f64>>,
    /// Reference state from [`ReferenceModel::step`].
    pub reference: &'a RefState,
    /// Heading used for the body-aligned transform (the estimate's, rad).
    pub heading_rad: f64,
    /// Per-DOF saturation reported by the last allocation (empty = none).
    pub saturated: &'a [bool],
    /// Step length, s (the integrator's dt).
    pub dt_s: f64,
}

/// Outputs of one control step.
#[derive(Debug, Clone, PartialEq)]
pub struct ControlOutput {
    /// Generalized force in body axes, N / N m, clipped to `tau_max`.
    pub tau_body: DVector<f64>,
    /// The law's demand before the clip.
    pub tau_demand_body: DVector<f64>,
    /// Per DOF: the clip was active.
    pub clipped: Vec<bool>,
}

/// An integral state stored in NED (see module docs), with the anti-windup rule.
#[derive(Debug, Clone)]
struct Integrator {
    e_ned: DVector<f64>,
}

impl Integrator {
    fn zeros(n: usize) -> Integrator {
        Integrator {
            e_ned: DVector::zeros(n),
        }
    }

    fn body(&self, layout: &DofLayout, psi: f64) -> DVector<f64> {
        layout.ned_to_body(&self.e_ned, psi)
    }

    fn set_body(&mut self, layout: &DofLayout, psi: f64, e_body: &DVector<f64>) {
        self.e_ned = layout.body_to_ned(e_body, psi);
    }

    /// e_b += inc_b, except where saturated and the update would grow |e_b,i|.
    fn advance(
        &mut self,
        layout: &DofLayout,
        psi: f64,
        inc_body: &DVector<f64>,
        saturated: &[bool],
        anti_windup: bool,
    ) {
        let mut e = self.body(layout, psi);
        for i in 0..e.len() {
            let next = e[i] + inc_body[i];
            let sat = saturated.get(i).copied().unwrap_or(false);
            if !(anti_windup && sat && next.abs() > e[i].abs()) {
                e[i] = next;
            }
        }
        self.set_body(layout, psi, &e);
    }
}

/// The active law behind one interface (parameter `CTRL_MODE`).
#[derive(Debug, Clone)]
pub struct Controller {
    layout: DofLayout,
    mode: ControlMode,
    ilqg: IlqgLaw,
    lqg: LqgLaw,
    pid: PidLaw,
    tau_max: DVector<f64>,
    e_ilqg: Integrator,
    e_pid: Integrator,
    last_tau: DVector<f64>,
    /// A mode switch waiting for the next step's bumpless initialisation.
    pending_switch: bool,
    anti_windup: bool,
}

impl Controller {
    /// From the validated config (`dofs`, `mode`, `tau_max`, `pid`) and the design's gains.
    pub fn new(cfg: &config::Controller, gains: ControlGains) -> Result<Controller, ControlError> {
        Controller::with_parts(
            &cfg.dofs,
            cfg.mode,
            &cfg.tau_max,
            IlqgLaw::new(gains.kx, gains.ke)?,
            LqgLaw::new(gains.k0)?,
            PidLaw::new(&cfg.pid.kp, &cfg.pid.ki, &cfg.pid.kd)?,
        )
    }

    /// From explicit parts; every law must have n = `dofs.len()`, `tau_max` > 0.
    pub fn with_parts(
        dofs: &[Dof],
        mode: ControlMode,
        tau_max: &[f64],
        ilqg: IlqgLaw,
        lqg: LqgLaw,
        pid: PidLaw,
    ) -> Result<Controller, ControlError> {
        let layout = DofLayout::new(dofs)?;
        let n = layout.n();
        for (what, m) in [
            ("IlqgLaw", ilqg.n()),
            ("LqgLaw", lqg.n()),
            ("PidLaw", pid.n()),
            ("tau_max", tau_max.len()),
        ] {
            if m != n {
                return Err(ControlError::Shape {
                    what,
                    expected: (n, 1),
                    got: (m, 1),
                });
            }
        }
        if tau_max.iter().any(|t| !t.is_finite() || *t <= 0.0) {
            return Err(ControlError::NonFinite("tau_max"));
        }
        Ok(Controller {
            layout,
            mode,
            ilqg,
            lqg,
            pid,
            tau_max: DVector::from_column_slice(tau_max),
            e_ilqg: Integrator::zeros(n),
            e_pid: Integrator::zeros(n),
            last_tau: DVector::zeros(n),
            pending_switch: false,
            anti_windup: true,
        })
    }

    pub fn mode(&self) -> ControlMode {
        self.mode
    }

    pub fn layout(&self) -> &DofLayout {
        &self.layout
    }

    /// Switch law; bumpless from the last output at the next [`step`](Self::step). Setting the
    /// active mode again does nothing.
    pub fn set_mode(&mut self, mode: ControlMode) {
        if mode != self.mode {
            self.mode = mode;
            self.pending_switch = true;
        }
    }

    /// Zero the integrators and the last output (e.g. on arming, after zero thrust).
    pub fn reset(&mut self) {
        let n = self.layout.n();
        self.e_ilqg = Integrator::zeros(n);
        self.e_pid = Integrator::zeros(n);
        self.last_tau = DVector::zeros(n);
        self.pending_switch = false;
    }

    /// The last clipped output, body axes.
    pub fn last_tau_body(&self) -> &DVector<f64> {
        &self.last_tau
    }

    /// The active law's integral state e = int(ref - y) in NED (zeros for plain LQG).
    pub fn integral_ned(&self) -> DVector<f64> {
        match self.mode {
            ControlMode::Ilqg => self.e_ilqg.e_ned.clone(),
            ControlMode::Pid => self.e_pid.e_ned.clone(),
            ControlMode::Lqg => DVector::zeros(self.layout.n()),
        }
    }

    /// One control step (see the module docs for the order and the anti-windup rule).
    /// Malformed or non-finite inputs are refused and change nothing.
    pub fn step(&mut self, input: &ControlInput<'_>) -> Result<ControlOutput, ControlError> {
        let n = self.layout.n();
        let psi = input.heading_rad;
        self.check(input)?;

        // err_b = T^T (x_hat - x_ref), heading wrapped.
        let mut err_n = DVector::zeros(2 * n);
        for i in 0..n {
            err_n[i] = input.x_hat_ned[i] - input.reference.position[i];
            err_n[n + i] = input.x_hat_ned[n + i] - input.reference.velocity[i];
        }
        self.layout.wrap_angles(&mut err_n);
        let err_b = self.layout.state_rotation(psi).transpose() * err_n;

        if self.pending_switch {
            self.pending_switch = false;
            let u_prev = self.last_tau.clone();
            match self.mode {
                ControlMode::Ilqg => {
                    let e = self
                        .ilqg
                        .integral_for_output(&u_prev, &err_b)
                        .unwrap_or_else(|| DVector::zeros(n));
                    self.e_ilqg.set_body(&self.layout, psi, &e);
                }
                ControlMode::Pid => {
                    let e = self.pid.integral_for_output(&u_prev, &err_b);
                    self.e_pid.set_body(&self.layout, psi, &e);
                }
                ControlMode::Lqg => {}
            }
        }

        let demand = match self.mode {
            ControlMode::Ilqg => self
                .ilqg
                .output(&err_b, &self.e_ilqg.body(&self.layout, psi)),
            ControlMode::Lqg => self.lqg.output(&err_b),
            ControlMode::Pid => self.pid.output(&err_b, &self.e_pid.body(&self.layout, psi)),
        };
        let mut tau = demand.clone();
        let mut clipped = vec![false; n];
        for i in 0..n {
            let lim = self.tau_max[i];
            if tau[i].abs() > lim {
                tau[i] = tau[i].clamp(-lim, lim);
                clipped[i] = true;
            }
        }

        if let Some(y) = input.y_ned {
            let mut d = &input.reference.position - y;
            self.layout.wrap_angles(&mut d);
            let inc_b = self.layout.ned_to_body(&d, psi) * input.dt_s;
            let sat: Vec<bool> = (0..n)
                .map(|i| clipped[i] || input.saturated.get(i).copied().unwrap_or(false))
                .collect();
            let integ = match self.mode {
                ControlMode::Ilqg => Some(&mut self.e_ilqg),
                ControlMode::Pid => Some(&mut self.e_pid),
                ControlMode::Lqg => None,
            };
            if let Some(integ) = integ {
                integ.advance(&self.layout, psi, &inc_b, &sat, self.anti_windup);
            }
        }

        self.last_tau = tau.clone();
        Ok(ControlOutput {
            tau_body: tau,
            tau_demand_body: demand,
            clipped,
        })
    }

    fn check(&self, input: &ControlInput<'_>) -> Result<(), ControlError> {
        let n = self.layout.n();
        let shape = |what, v: &DVector<f64>, len: usize| {
            if v.len() != len {
                Err(ControlError::Shape {
                    what,
                    expected: (len, 1),
                    got: (v.len(), 1),
                })
            } else if v.iter().any(|x| !x.is_finite()) {
                Err(ControlError::NonFinite(what))
            } else {
                Ok(())
            }
        };
        shape("x_hat_ned", input.x_hat_ned, 2 * n)?;
        shape("reference.position", &input.reference.position, n)?;
        shape("reference.velocity", &input.reference.velocity, n)?;
        if let Some(y) = input.y_ned {
            shape("y_ned", y, n)?;
        }
        if !input.heading_rad.is_finite() {
            return Err(ControlError::NonFinite("heading_rad"));
        }
        if !(input.dt_s.is_finite() && input.dt_s >= 0.0) {
            return Err(ControlError::NonFinite("dt_s"));
        }
        Ok(())
    }
}
