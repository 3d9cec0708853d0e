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
//! # One control step ([`Controller::step`])
//! The caller has already fused y_k into the filter (current-estimator form). Then:
//! 1. err_b = T^T (x_hat_k - x_ref_k), heading wrapped;
//! 2. u_k = law(err_b, e_b), clipped per DOF to `tau_max`;
//! 3. e_{k+1} = e_k + dt T^T (ref_k - y_k) (forward Euler of the **measurement**, so the
//!    steady state has y = ref exactly; heading wrapped), with the anti-windup rule below;
//! 4. the caller applies u_k and uses the tau actually applied in the filter's time update.
//!
//! # At an operating point
//! A design at an operating point ([`crate::design::for_operating_point`]) linearizes the
//! vehicle in a current about the held heading and the steady force tau_op that cancels the
//! current there; its gains act on deviations from that point. Integral and plain LQG then
//! output tau = tau_op - Kx err_b - Ke e_b (resp. - K0 err_b): tau_op is a feed-forward in
//! body axes, so that the loop is exactly the one the design and its predicted RMS are
//! about (the stiffness of the current acts on psi - psi0 = the heading error, and the
//! integrator only takes up what the model misses). Without the feed-forward the
//! integrator would carry tau_op; stored in NED it would turn against the body as the
//! heading moves, a stiffness the design does not have. PID has no model and no
//! feed-forward. In still water tau_op = 0.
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
//! integral LQG solves -Ke e = u_prev - tau_op + Kx err_b; PID sets Ki e = u_prev - P - D per DOF.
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

use std::ops::SubAssign;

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
    /// Feed-forward of the model-based laws, body axes (n): the steady force tau_op of a
    /// design at an operating point, zeros in still water (module docs).
    pub tau_op: DVector<f64>,
}

impl ControlGains {
    /// The discrete integral-LQG and plain-LQG gains of a design and its tau_op.
    pub fn from_design(design: &crate::design::Design) -> ControlGains {
        let (kx, ke) = design.discrete_gains();
        ControlGains {
            kx,
            ke,
            k0: design.extra.k_plain_discrete.clone(),
            tau_op: design.plant.tau_op.clone(),
        }
    }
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

/// Makes `v` an n-vector for an `_into` call to overwrite: reallocated (zeros) only when its
/// length differs, so a buffer reused sample after sample is allocated once.
pub(crate) fn ensure_len(v: &mut DVector<f64>, n: usize) {
    if v.len() != n {
        *v = DVector::zeros(n);
    }
}

/// Outputs of one control step.
#[derive(Debug, Clone, PartialEq, Default)]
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

    /// e_b += inc_b, except where saturated and the update would grow |e_b,i|; then
    /// e_n = T e_b. `e_body` is this step's T^T e_n and is left updated.
    fn advance(
        &mut self,
        t: &DMatrix<f64>,
        e_body: &mut DVector<f64>,
        inc_body: &DVector<f64>,
        saturated: impl Fn(usize) -> bool,
        anti_windup: bool,
    ) {
        for (i, (e, &inc)) in e_body.iter_mut().zip(inc_body.iter()).enumerate() {
            let next = *e + inc;
            if !(anti_windup && saturated(i) && next.abs() > e.abs()) {
                *e = next;
            }
        }
        self.e_ned.gemv(1.0, t, e_body, 0.0);
    }
}

/// Buffers of one step, sized at construction (no allocation per sample).
#[derive(Debug, Clone)]
struct Work {
    /// T_s(psi) = blockdiag(T, T) (2n x 2n) and T(psi) (n x n).
    ts: DMatrix<f64>,
    tn: DMatrix<f64>,
    /// x_hat - x_ref in NED, then body-aligned (2n).
    err: DVector<f64>,
    err_body: DVector<f64>,
    /// The integral in body axes, and ref - y in NED then dt T^T (ref - y) (n).
    e_body: DVector<f64>,
    inc: DVector<f64>,
    inc_body: DVector<f64>,
}

impl Work {
    fn new(n: usize) -> Work {
        Work {
            ts: DMatrix::zeros(2 * n, 2 * n),
            tn: DMatrix::zeros(n, n),
            err: DVector::zeros(2 * n),
            err_body: DVector::zeros(2 * n),
            e_body: DVector::zeros(n),
            inc: DVector::zeros(n),
            inc_body: DVector::zeros(n),
        }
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
    /// Feed-forward of integral and plain LQG, body axes (n).
    tau_op: DVector<f64>,
    e_ilqg: Integrator,
    e_pid: Integrator,
    last_tau: DVector<f64>,
    /// A mode switch waiting for the next step's bumpless initialisation.
    pending_switch: bool,
    anti_windup: bool,
    work: Work,
}

impl Controller {
    /// From the validated config (`dofs`, `mode`, `tau_max`, `pid`) and the design's gains.
    pub fn new(cfg: &config::Controller, gains: ControlGains) -> Result<Controller, ControlError> {
        let mut c = Controller::with_parts(
            &cfg.dofs,
            cfg.mode,
            &cfg.tau_max,
            IlqgLaw::new(gains.kx, gains.ke)?,
            LqgLaw::new(gains.k0)?,
            PidLaw::new(&cfg.pid.kp, &cfg.pid.ki, &cfg.pid.kd)?,
        )?;
        c.set_feedforward(&gains.tau_op)?;
        Ok(c)
    }

    /// Sets the feed-forward tau_op of integral and plain LQG (body axes, n finite values).
    pub fn set_feedforward(&mut self, tau_op: &DVector<f64>) -> Result<(), ControlError> {
        let n = self.layout.n();
        if tau_op.len() != n {
            return Err(ControlError::Shape {
                what: "tau_op",
                expected: (n, 1),
                got: (tau_op.len(), 1),
            });
        }
        if tau_op.iter().any(|v| !v.is_finite()) {
            return Err(ControlError::NonFinite("tau_op"));
        }
        self.tau_op.copy_from(tau_op);
        Ok(())
    }

    /// The feed-forward of integral and plain LQG, body axes.
    pub fn feedforward(&self) -> &DVector<f64> {
        &self.tau_op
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
            tau_op: DVector::zeros(n),
            e_ilqg: Integrator::zeros(n),
            e_pid: Integrator::zeros(n),
            last_tau: DVector::zeros(n),
            pending_switch: false,
            anti_windup: true,
            work: Work::new(n),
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

    /// Takes over from `previous` (the same law with other gains or limits, e.g. after a
    /// parameter change or a re-design): the first step re-initialises the integrator so the
    /// output continues from `previous`'s last output (bumpless, as for a mode switch).
    pub fn adopt(&mut self, previous: &Controller) {
        self.mode = previous.mode;
        self.last_tau.copy_from(&previous.last_tau);
        self.pending_switch = true;
    }

    /// Zero the integrators and the last output (e.g. on arming, after zero thrust).
    pub fn reset(&mut self) {
        self.e_ilqg.e_ned.fill(0.0);
        self.e_pid.e_ned.fill(0.0);
        self.last_tau.fill(0.0);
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
        let mut out = ControlOutput::default();
        self.step_into(input, &mut out)?;
        Ok(out)
    }

    /// [`step`](Self::step) into `out`, reusing its vectors (the control loop's call). On a
    /// refusal `out` is left as it was.
    pub fn step_into(
        &mut self,
        input: &ControlInput<'_>,
        out: &mut ControlOutput,
    ) -> Result<(), ControlError> {
        self.check(input)?;
        let n = self.layout.n();
        ensure_len(&mut out.tau_body, n);
        ensure_len(&mut out.tau_demand_body, n);
        out.clipped.resize(n, false);

        // 1. err_b = T_s^T (x_hat - x_ref), heading error the short way.
        let w = &mut self.work;
        self.layout
            .state_rotation_into(input.heading_rad, &mut w.ts);
        self.layout.rotation_into(input.heading_rad, &mut w.tn);
        w.err.copy_from(input.x_hat_ned);
        w.err.rows_mut(0, n).sub_assign(&input.reference.position);
        w.err.rows_mut(n, n).sub_assign(&input.reference.velocity);
        self.layout.wrap_angles(&mut w.err);
        w.err_body.gemv_tr(1.0, &w.ts, &w.err, 0.0);
        if std::mem::replace(&mut self.pending_switch, false) {
            self.bumpless_entry();
        }

        // 2. u = law(err_b, e_b), clipped to tau_max.
        let w = &mut self.work;
        let integrator = match self.mode {
            ControlMode::Ilqg => Some(&mut self.e_ilqg),
            ControlMode::Pid => Some(&mut self.e_pid),
            ControlMode::Lqg => None,
        };
        match &integrator {
            Some(integ) => w.e_body.gemv_tr(1.0, &w.tn, &integ.e_ned, 0.0),
            None => w.e_body.fill(0.0),
        }
        let demand = &mut out.tau_demand_body;
        match self.mode {
            ControlMode::Ilqg => self.ilqg.output(&w.err_body, &w.e_body, demand),
            ControlMode::Lqg => self.lqg.output(&w.err_body, demand),
            ControlMode::Pid => self.pid.output(&w.err_body, &w.e_body, demand),
        }
        if self.mode != ControlMode::Pid {
            *demand += &self.tau_op;
        }
        out.tau_body.copy_from(demand);
        for ((t, clipped), &lim) in out
            .tau_body
            .iter_mut()
            .zip(&mut out.clipped)
            .zip(self.tau_max.iter())
        {
            *clipped = t.abs() > lim;
            *t = t.clamp(-lim, lim);
        }

        // 3. e += dt T^T (ref - y), heading the short way, under the anti-windup rule.
        if let (Some(y), Some(integ)) = (input.y_ned, integrator) {
            w.inc.copy_from(&input.reference.position);
            w.inc.sub_assign(y);
            self.layout.wrap_angles(&mut w.inc);
            w.inc_body.gemv_tr(input.dt_s, &w.tn, &w.inc, 0.0);
            let saturated = |i: usize| out.clipped[i] || input.saturated.get(i) == Some(&true);
            integ.advance(
                &w.tn,
                &mut w.e_body,
                &w.inc_body,
                saturated,
                self.anti_windup,
            );
        }
        self.last_tau.copy_from(&out.tau_body);
        Ok(())
    }

    /// The bumpless entry of a switched law (module docs): its integrator set so that its
    /// first output equals the last one (from this step's err_b in `work`).
    fn bumpless_entry(&mut self) {
        let w = &self.work;
        let e_body = match self.mode {
            ControlMode::Ilqg => self
                .ilqg
                .integral_for_output(&(&self.last_tau - &self.tau_op), &w.err_body)
                .unwrap_or_else(|| DVector::zeros(self.layout.n())),
            ControlMode::Pid => self.pid.integral_for_output(&self.last_tau, &w.err_body),
            ControlMode::Lqg => return,
        };
        let integ = match self.mode {
            ControlMode::Pid => &mut self.e_pid,
            _ => &mut self.e_ilqg,
        };
        // e_n = T e_b
        integ.e_ned.gemv(1.0, &w.tn, &e_body, 0.0);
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
            } else if v.as_slice().iter().any(|x| !x.is_finite()) {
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

#[cfg(test)]
mod tests {
    use super::test_support::{paper, truth::Plant};
    use super::*;
    use crate::estimator::{KalmanFilter, KalmanMatrices, Measurement};
    use std::f64::consts::FRAC_PI_2;

    const DOFS: [Dof; 3] = [Dof::X, Dof::Y, Dof::Yaw];
    const PID: ([f64; 3], [f64; 3], [f64; 3]) = (
        [300.0, 300.0, 200.0],
        [20.0, 20.0, 10.0],
        [900.0, 1300.0, 400.0],
    );

    fn controller(mode: ControlMode) -> Controller {
        Controller::with_parts(
            &DOFS,
            mode,
            &paper::TAU_MAX,
            IlqgLaw::new(paper::kx(), paper::ke()).unwrap(),
            LqgLaw::new(paper::k0()).unwrap(),
            PidLaw::new(&PID.0, &PID.1, &PID.2).unwrap(),
        )
        .unwrap()
    }

    fn ref_cfg(enabled: bool) -> config::ReferenceModel {
        config::ReferenceModel {
            enabled,
            omega_rad_s: 0.3,
            zeta: 1.0,
            max_speed_mps: 0.25,
            max_accel_mps2: 0.05,
            max_yaw_rate_radps: 0.15,
            max_yaw_accel_radps2: 0.05,
        }
    }

    fn kf() -> KalmanFilter {
        let (ad, bd) = paper::ad_bd();
        let m = KalmanMatrices {
            ad,
            bd,
            c: paper::c(),
            wd: paper::wd(),
            vd: paper::vd(),
            p0: paper::p0(),
            dt_s: paper::DT_S,
            heading_op_rad: None,
            tau_op: DVector::zeros(3),
        };
        KalmanFilter::new(m, &DOFS, 6.0).unwrap()
    }

    fn v(a: &[f64]) -> DVector<f64> {
        DVector::from_row_slice(a)
    }

    /// `step_into` with one reused output equals `step`, for every law, across saturation,
    /// a refused input (which leaves the output as it was) and a mode switch.
    #[test]
    fn step_into_a_reused_output_equals_step() {
        for mode in [ControlMode::Ilqg, ControlMode::Lqg, ControlMode::Pid] {
            let (mut a, mut b) = (controller(mode), controller(mode));
            let mut out = ControlOutput::default();
            for k in 0..80 {
                if k == 40 {
                    let next = if mode == ControlMode::Pid {
                        ControlMode::Ilqg
                    } else {
                        ControlMode::Pid
                    };
                    a.set_mode(next);
                    b.set_mode(next);
                }
                let s = k as f64 * 0.1;
                let scale = if k % 10 < 3 { 50.0 } else { 0.3 };
                let mut x_hat = v(&[
                    scale * s.sin(),
                    -0.5 * s.cos(),
                    2.9 * (0.3 * s).sin(),
                    0.1,
                    -0.05,
                    0.02,
                ]);
                if k % 23 == 11 {
                    x_hat[1] = f64::NAN;
                }
                let r = RefState::hold(v(&[0.2, 0.1, 0.5]));
                let y = x_hat.rows(0, 3).into_owned();
                let input = ControlInput {
                    x_hat_ned: &x_hat,
                    y_ned: Some(&y),
                    reference: &r,
                    heading_rad: 2.9 * (0.3 * s).sin(),
                    saturated: &[false, k % 4 == 0, false],
                    dt_s: 0.02,
                };
                let before = out.clone();
                match (a.step(&input), b.step_into(&input, &mut out)) {
                    (Ok(want), Ok(())) => assert_eq!(out, want, "{mode:?} step {k}"),
                    (Err(_), Err(_)) => assert_eq!(out, before, "a refusal leaves the output"),
                    other => panic!("{mode:?} step {k}: {other:?}"),
                }
                assert_eq!(a.integral_ned(), b.integral_ned());
            }
        }
    }

    fn one_step(c: &mut Controller, x_hat: &DVector<f64>, r: &RefState, psi: f64) -> ControlOutput {
        c.step(&ControlInput {
            x_hat_ned: x_hat,
            y_ned: None,
            reference: r,
            heading_rad: psi,
            saturated: &[],
            dt_s: paper::DT_S,
        })
        .unwrap()
    }

    #[test]
    fn heading_error_is_wrapped_the_short_way() {
        let mut c = controller(ControlMode::Lqg);
        let x_hat = v(&[0.0, 0.0, 3.0, 0.0, 0.0, 0.0]);
        let out = one_step(&mut c, &x_hat, &RefState::hold(v(&[0.0, 0.0, -3.0])), 3.0);
        // Error 3.0 - (-3.0) wraps to -0.283 rad: a positive (short-way) yaw moment.
        let want = -paper::k0()[(2, 2)] * (6.0 - std::f64::consts::TAU);
        assert!(
            (out.tau_body[2] - want).abs() < 1e-9,
            "{} vs {want}",
            out.tau_body[2]
        );
    }

    #[test]
    fn same_ned_error_gives_tau_rotated_with_the_heading() {
        // Isotropic horizontal gains, so the NED force must not depend on the heading.
        let kx = DMatrix::from_row_slice(
            3,
            6,
            &[
                400.0, 0.0, 0.0, 1000.0, 0.0, 0.0, //
                0.0, 400.0, 0.0, 0.0, 1000.0, 0.0, //
                0.0, 0.0, 240.0, 0.0, 0.0, 470.0,
            ],
        );
        let mk = || {
            Controller::with_parts(
                &DOFS,
                ControlMode::Ilqg,
                &[1e6, 1e6, 1e6],
                IlqgLaw::new(kx.clone(), paper::ke()).unwrap(),
                LqgLaw::new(paper::k0()).unwrap(),
                PidLaw::new(&PID.0, &PID.1, &PID.2).unwrap(),
            )
            .unwrap()
        };
        let at = |psi: f64| {
            let x_hat = v(&[0.3, -0.2, psi, 0.05, 0.1, 0.0]);
            let r = RefState::hold(v(&[0.0, 0.0, psi]));
            one_step(&mut mk(), &x_hat, &r, psi).tau_body
        };
        let t0 = at(0.0);
        let t90 = at(FRAC_PI_2);
        let layout = DofLayout::new(&DOFS).unwrap();
        let t90_ned = layout.body_to_ned(&t90, FRAC_PI_2);
        assert!((&t90_ned - &t0).norm() < 1e-9, "{t0} vs {t90_ned}");
        // At 90 deg body +y points south: the north error is corrected by sway, not surge.
        assert!(t90[1].abs() > 100.0 && t0[0] < 0.0);
        // With the paper's (anisotropic) gains it is the body-aligned law at any heading.
        let mut c = controller(ControlMode::Lqg);
        let x_hat = v(&[1.0, 0.0, FRAC_PI_2, 0.0, 0.0, 0.0]);
        let out = one_step(
            &mut c,
            &x_hat,
            &RefState::hold(v(&[0.0, 0.0, FRAC_PI_2])),
            FRAC_PI_2,
        );
        assert!(
            (out.tau_body[1] - paper::k0()[(1, 1)]).abs() < 1e-9,
            "{}",
            out.tau_body
        );
        assert!(out.tau_body[0].abs() < 1e-9);
    }

    struct Run {
        /// Final truth pose.
        eta: DVector<f64>,
        /// Final tau (body).
        tau: DVector<f64>,
        /// Largest |tau_k - tau_{k-1}| (inf norm) at each mode switch.
        switch_jumps: Vec<f64>,
        /// Largest |tau_k - tau_{k-1}| away from switches.
        max_step_change: f64,
    }

    /// The full loop on the paper AUV's linear model with the current force
    /// (constant in NED): KF + controller + reference model, no noise.
    fn current_loop(mode: ControlMode, t_s: f64, switches: &[(f64, ControlMode)]) -> Run {
        let dt = paper::DT_S;
        let mut plant = Plant::new([0.8, -0.5, 0.3]);
        let mut kf = kf();
        let mut c = controller(mode);
        let mut rm = ReferenceModel::new(&ref_cfg(true), &DOFS).unwrap();
        let mut tau = DVector::zeros(3);
        let mut run = Run {
            eta: DVector::zeros(3),
            tau: DVector::zeros(3),
            switch_jumps: vec![],
            max_step_change: 0.0,
        };
        let steps = (t_s / dt) as u64;
        for k in 0..steps {
            let t = k as f64 * dt;
            let y = plant.y();
            let m = Measurement {
                time_usec: 1_000_000 + k * 20_000,
                y: y.clone(),
                variance: None,
            };
            kf.step(&m, &tau).unwrap();
            if k == 0 {
                rm.reset(&kf.pose_ned(), &kf.velocity_ned()).unwrap();
                rm.set_target(&DVector::zeros(3)).unwrap();
            }
            let switched = switches.iter().find(|(ts, _)| (t - ts).abs() < dt / 2.0);
            if let Some((_, m)) = switched {
                c.set_mode(*m);
            }
            let r = rm.step(dt);
            let out = c
                .step(&ControlInput {
                    x_hat_ned: &kf.state_ned(),
                    y_ned: Some(&y),
                    reference: &r,
                    heading_rad: kf.heading_rad(),
                    saturated: &[],
                    dt_s: dt,
                })
                .unwrap();
            let jump = (&out.tau_body - &tau).amax();
            if switched.is_some() {
                run.switch_jumps.push(jump);
            } else if k > 0 {
                run.max_step_change = run.max_step_change.max(jump);
            }
            tau = out.tau_body;
            let f = &tau + plant.ned_force_in_body(paper::TAU_C);
            plant.step(&f);
        }
        run.eta = plant.eta_ned.clone();
        run.tau = tau;
        run
    }

    #[test]
    fn integral_lqg_removes_the_current_offset_and_plain_lqg_does_not() {
        let ilqg = current_loop(ControlMode::Ilqg, 300.0, &[]);
        let off = ilqg.eta.rows(0, 2).norm();
        assert!(off < 1e-3, "integral LQG offset {off} m, {:?}", ilqg.eta);
        assert!(wrap_pi(ilqg.eta[2]).abs() < 1e-3, "heading {}", ilqg.eta[2]);
        // Sign of Ke: the steady tau cancels the current, tau = -tau_c.
        let tau_c = DVector::from_row_slice(&paper::TAU_C);
        assert!(
            (&ilqg.tau + &tau_c).amax() < 1e-3,
            "steady tau {}",
            ilqg.tau
        );

        let lqg = current_loop(ControlMode::Lqg, 300.0, &[]);
        let off = lqg.eta.rows(0, 2).norm();
        assert!(
            off > 0.5,
            "plain LQG offset {off} m (about 1 m in the paper's current)"
        );
    }

    #[test]
    fn mode_switches_are_bumpless() {
        use ControlMode::*;
        let run = current_loop(Ilqg, 240.0, &[(60.0, Pid), (120.0, Lqg), (180.0, Ilqg)]);
        let j = &run.switch_jumps;
        assert_eq!(j.len(), 3);
        assert!(j[0] < 1e-6, "Ilqg -> Pid jump {} N", j[0]);
        assert!(j[2] < 1e-6, "Lqg -> Ilqg jump {} N", j[2]);
        // Plain LQG has no state: its jump is bounded by the box only.
        assert!(j[1] <= 2.0 * 500.0, "Pid -> Lqg jump {}", j[1]);
        assert!(
            run.max_step_change < 50.0,
            "largest change between steps {}",
            run.max_step_change
        );
    }

    /// Perfect state, integral LQG, reference off: a 700 N push in x (beyond the 500 N box)
    /// for 60 s, then released. Returns (max excursion, overshoot past the setpoint after release).
    fn saturated_push(anti_windup: bool) -> (f64, f64) {
        let dt = paper::DT_S;
        let mut plant = Plant::new([0.0, 0.0, 0.0]);
        let mut c = controller(ControlMode::Ilqg);
        c.anti_windup = anti_windup;
        let r = RefState::hold(DVector::zeros(3));
        let (mut excursion, mut overshoot) = (0.0f64, 0.0f64);
        let mut sat = vec![false; 3];
        for k in 0..(300.0 / dt) as usize {
            let t = k as f64 * dt;
            let mut x_hat = DVector::zeros(6);
            x_hat.rows_mut(0, 3).copy_from(&plant.eta_ned);
            x_hat.rows_mut(3, 3).copy_from(&plant.velocity_ned());
            let y = plant.y();
            let out = c
                .step(&ControlInput {
                    x_hat_ned: &x_hat,
                    y_ned: Some(&y),
                    reference: &r,
                    heading_rad: plant.psi(),
                    saturated: &sat,
                    dt_s: dt,
                })
                .unwrap();
            sat = out.clipped.clone();
            let push = if t < 60.0 { 700.0 } else { 0.0 };
            let f = &out.tau_body + plant.ned_force_in_body([push, 0.0, 0.0]);
            plant.step(&f);
            excursion = excursion.max(plant.eta_ned[0]);
            if t >= 60.0 {
                overshoot = overshoot.max(-plant.eta_ned[0]);
            }
        }
        (excursion, overshoot)
    }

    #[test]
    fn anti_windup_bounds_the_overshoot_after_a_saturated_push() {
        let (exc_aw, over_aw) = saturated_push(true);
        let (exc_naive, over_naive) = saturated_push(false);
        assert!(
            exc_aw > 10.0 && exc_naive > 5.0,
            "the push must saturate: {exc_aw} {exc_naive}"
        );
        assert!(
            over_aw < 0.3 * exc_aw,
            "anti-windup overshoot {over_aw} m of {exc_aw} m"
        );
        assert!(
            over_naive > 3.0 * over_aw.max(0.1),
            "naive {over_naive} m vs anti-windup {over_aw} m"
        );
    }

    /// Designs at two operating points (a 0.5 m/s current toward 180 and toward 16 deg).
    fn op_gains(toward_deg: f64) -> (config::Config, ControlGains) {
        let cfg = config::Config::builtin_default().unwrap();
        let op = crate::design::OperatingPoint {
            current_speed_mps: 0.5,
            current_toward_rad: toward_deg.to_radians(),
            heading_rad: 0.0,
        };
        let d = crate::design::for_operating_point(&cfg, &op).unwrap();
        (cfg, ControlGains::from_design(&d))
    }

    #[test]
    fn feedforward_is_the_output_at_the_operating_point_and_switching_stays_bumpless() {
        let (cfg, a) = op_gains(180.0);
        let (_, b) = op_gains(16.0);
        assert!(
            (&a.tau_op - &b.tau_op).amax() > 10.0,
            "the points must differ"
        );
        let r = RefState::hold(DVector::zeros(3));
        let input = |x| ControlInput {
            x_hat_ned: x,
            y_ned: None,
            reference: &r,
            heading_rad: 0.0,
            saturated: &[],
            dt_s: 0.02,
        };
        // At the operating point with e = 0 both model-based laws output tau_op.
        let at_rest = DVector::zeros(6);
        for mode in [ControlMode::Ilqg, ControlMode::Lqg] {
            let mut c = Controller::new(&cfg.controller, a.clone()).unwrap();
            c.set_mode(mode);
            c.reset();
            let u = c.step(&input(&at_rest)).unwrap().tau_body;
            assert!(
                (&u - &a.tau_op).amax() < 1e-9,
                "{mode:?}: {u} vs {}",
                a.tau_op
            );
        }
        // Off the point, a re-design at another point continues from the last output.
        let mut c = Controller::new(&cfg.controller, a).unwrap();
        c.reset();
        let x = v(&[0.2, -0.1, 0.05, 0.01, 0.0, -0.002]);
        for _ in 0..20 {
            c.step(&input(&x)).unwrap();
        }
        let last = c.last_tau_body().clone();
        let mut next = Controller::new(&cfg.controller, b.clone()).unwrap();
        next.adopt(&c);
        let u = next.step(&input(&x)).unwrap().tau_body;
        assert!((&u - &last).amax() < 1e-6, "jump: {u} vs {last}");
        assert_eq!(next.feedforward(), &b.tau_op);
    }

    #[test]
    fn integrator_only_shrinks_on_a_saturated_dof() {
        let layout = DofLayout::new(&DOFS).unwrap();
        let t = layout.rotation(0.4);
        let mut i = Integrator::zeros(3);
        let mut e = v(&[1.0, -1.0, 0.5]);
        let saturated = [true, true, false];
        i.advance(&t, &mut e, &v(&[0.1; 3]), |k| saturated[k], true);
        assert_eq!(e, v(&[1.0, -0.9, 0.6]), "want x held, y and yaw moved");
        let stored = t.tr_mul(&i.e_ned);
        assert!(
            (&stored - &e).amax() < 1e-15,
            "want e_n = T e_b, got {stored}"
        );
    }

    #[test]
    fn bad_inputs_are_refused() {
        let mut c = controller(ControlMode::Ilqg);
        let r = RefState::hold(DVector::zeros(3));
        let bad = v(&[f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0]);
        let input = ControlInput {
            x_hat_ned: &bad,
            y_ned: None,
            reference: &r,
            heading_rad: 0.0,
            saturated: &[],
            dt_s: 0.02,
        };
        assert!(matches!(c.step(&input), Err(ControlError::NonFinite(_))));
        let short = DVector::zeros(4);
        assert!(matches!(
            c.step(&ControlInput {
                x_hat_ned: &short,
                ..input
            }),
            Err(ControlError::Shape { .. })
        ));
    }
}
