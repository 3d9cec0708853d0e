//! Reference model between the setpoint and the law: Fossen's third-order filter per DOF
//! (Fossen 2021 sec. 12.1.1, eq. 12.12 with Delta = diag(zeta), Omega = diag(omega)):
//!
//!   x_d''' + (2 zeta + 1) omega x_d'' + (2 zeta + 1) omega^2 x_d' + omega^3 x_d = omega^3 r
//!
//! with saturation of velocity and acceleration (Fossen 2021 sec. 12.1.1, "saturating
//! elements"). Limits are **per axis**: each linear DOF (x, y, z) has |v| <= `max_speed_mps`
//! and |a| <= `max_accel_mps2` (so the horizontal speed norm can reach sqrt(2) times the
//! limit on a diagonal), yaw has `max_yaw_rate_radps` / `max_yaw_accel_radps2`.
//!
//! Deviations from the book, each to keep the saturated filter from overshooting:
//! * the acceleration state is the one the velocity actually followed (after the clamps),
//!   so a clamped velocity does not leave a wound-up acceleration behind;
//! * toward the target the speed is also held under the braking envelope sqrt(2 a_max |r - x_d|),
//!   the fastest speed from which the acceleration limit can still stop at the target.
//!
//! Integration: semi-implicit Euler in substeps h with omega h <= 0.01 (stable for omega dt << 1).
//! The heading target is taken the short way: it is unwrapped relative to the current
//! reference heading when set. All states and outputs are NED; output headings are wrapped.

use nalgebra::DVector;

use crate::config::{self, Dof};

use super::ControlError;
use super::frame::{DofLayout, wrap_pi};

/// Largest omega h of one integration substep.
const MAX_OMEGA_SUBSTEP: f64 = 0.01;

/// Reference pose, velocity and acceleration (NED, in the order of `dofs`; heading wrapped).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RefState {
    pub position: DVector<f64>,
    pub velocity: DVector<f64>,
    pub acceleration: DVector<f64>,
}

impl RefState {
    /// At rest at `position`.
    pub fn hold(position: DVector<f64>) -> RefState {
        let n = position.len();
        RefState {
            position,
            velocity: DVector::zeros(n),
            acceleration: DVector::zeros(n),
        }
    }
}

/// Third-order reference model with limits (see the module docs).
#[derive(Debug, Clone)]
pub struct ReferenceModel {
    layout: DofLayout,
    enabled: bool,
    omega: f64,
    zeta: f64,
    v_max: DVector<f64>,
    a_max: DVector<f64>,
    x: DVector<f64>,
    v: DVector<f64>,
    a: DVector<f64>,
    /// Target; the heading is unwrapped relative to `x`.
    r: DVector<f64>,
}

impl ReferenceModel {
    /// At rest at the origin until [`reset`](Self::reset).
    pub fn new(cfg: &config::ReferenceModel, dofs: &[Dof]) -> Result<ReferenceModel, ControlError> {
        let layout = DofLayout::new(dofs)?;
        let n = layout.n();
        let lim = |d: &Dof, lin: f64, ang: f64| if d.is_angular() { ang } else { lin };
        let v_max = DVector::from_iterator(
            n,
            dofs.iter()
                .map(|d| lim(d, cfg.max_speed_mps, cfg.max_yaw_rate_radps)),
        );
        let a_max = DVector::from_iterator(
            n,
            dofs.iter()
                .map(|d| lim(d, cfg.max_accel_mps2, cfg.max_yaw_accel_radps2)),
        );
        let ok = |x: f64| x.is_finite() && x > 0.0;
        if !(ok(cfg.omega_rad_s)
            && ok(cfg.zeta)
            && v_max.iter().all(|&x| ok(x))
            && a_max.iter().all(|&x| ok(x)))
        {
            return Err(ControlError::NonFinite("controller.reference"));
        }
        Ok(ReferenceModel {
            layout,
            enabled: cfg.enabled,
            omega: cfg.omega_rad_s,
            zeta: cfg.zeta,
            v_max,
            a_max,
            x: DVector::zeros(n),
            v: DVector::zeros(n),
            a: DVector::zeros(n),
            r: DVector::zeros(n),
        })
    }

    pub fn enabled(&self) -> bool {
        self.enabled
    }

    /// Start from the current estimate (bumpless mode entry): pose and velocity (NED; the
    /// velocity is clamped to the limits), zero acceleration, and the target set to the pose
    /// (hold). Non-finite entries are taken as zero.
    pub fn reset(
        &mut self,
        pose_ned: &DVector<f64>,
        velocity_ned: &DVector<f64>,
    ) -> Result<(), ControlError> {
        self.check_len(pose_ned)?;
        self.check_len(velocity_ned)?;
        let fin = |x: f64| if x.is_finite() { x } else { 0.0 };
        for i in 0..self.layout.n() {
            self.x[i] = fin(pose_ned[i]);
            self.v[i] = if self.enabled {
                fin(velocity_ned[i]).clamp(-self.v_max[i], self.v_max[i])
            } else {
                0.0
            };
            self.a[i] = 0.0;
        }
        self.layout.wrap_angles(&mut self.x);
        self.r = self.x.clone();
        Ok(())
    }

    /// New target pose (NED). The heading is taken the short way from the current reference.
    pub fn set_target(&mut self, target_ned: &DVector<f64>) -> Result<(), ControlError> {
        self.check_len(target_ned)?;
        if target_ned.iter().any(|x| !x.is_finite()) {
            return Err(ControlError::NonFinite("reference target"));
        }
        let mut r = target_ned.clone();
        if let Some(k) = self.layout.yaw_index() {
            r[k] = self.x[k] + wrap_pi(target_ned[k] - self.x[k]);
        }
        self.r = r;
        if !self.enabled {
            self.jump_to_target();
        }
        Ok(())
    }

    /// The current target (heading wrapped).
    pub fn target(&self) -> DVector<f64> {
        let mut r = self.r.clone();
        self.layout.wrap_angles(&mut r);
        r
    }

    /// The current reference state without advancing.
    pub fn state(&self) -> RefState {
        let mut position = self.x.clone();
        self.layout.wrap_angles(&mut position);
        RefState {
            position,
            velocity: self.v.clone(),
            acceleration: self.a.clone(),
        }
    }

    /// [`state`](Self::state) into `out` (its vectors resized to n if they differ).
    pub fn state_into(&self, out: &mut RefState) {
        let fill = |dst: &mut DVector<f64>, src: &DVector<f64>| {
            super::ensure_len(dst, src.len());
            dst.copy_from(src);
        };
        fill(&mut out.position, &self.x);
        self.layout.wrap_angles(&mut out.position);
        fill(&mut out.velocity, &self.v);
        fill(&mut out.acceleration, &self.a);
    }

    /// Advance by `dt_s` and return the new state. With `enabled = false` the reference is the
    /// target itself at rest (the raw law, which overshoots 21-26 %). A
    /// non-finite or non-positive `dt_s` does not advance.
    pub fn step(&mut self, dt_s: f64) -> RefState {
        self.advance(dt_s);
        self.state()
    }

    /// [`step`](Self::step) into `out` (no allocation once `out` has n entries).
    pub fn step_into(&mut self, dt_s: f64, out: &mut RefState) {
        self.advance(dt_s);
        self.state_into(out);
    }

    fn advance(&mut self, dt_s: f64) {
        if !self.enabled {
            self.jump_to_target();
            return;
        }
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return;
        }
        let substeps = (self.omega * dt_s / MAX_OMEGA_SUBSTEP).ceil().max(1.0) as usize;
        let h = dt_s / substeps as f64;
        for _ in 0..substeps {
            self.substep(h);
        }
        // Keep the internal heading near the wrapped range without moving the target relative to it.
        if let Some(k) = self.layout.yaw_index() {
            let w = wrap_pi(self.x[k]);
            self.r[k] += w - self.x[k];
            self.x[k] = w;
        }
    }

    fn substep(&mut self, h: f64) {
        let (w, z) = (self.omega, self.zeta);
        let c = 2.0 * z + 1.0;
        for i in 0..self.layout.n() {
            let err = self.r[i] - self.x[i];
            // Fossen 2021 eq. 12.12, one DOF: jerk.
            let jerk = w * w * w * err - c * w * w * self.v[i] - c * w * self.a[i];
            let a_new = (self.a[i] + h * jerk).clamp(-self.a_max[i], self.a_max[i]);
            let mut v_new = (self.v[i] + h * a_new).clamp(-self.v_max[i], self.v_max[i]);
            // Braking envelope toward the target (a deviation, see module docs), never asking
            // for more than a_max of deceleration in one substep.
            let dir = err.signum();
            let envelope = (2.0 * self.a_max[i] * err.abs()).sqrt();
            if err != 0.0 && dir * v_new > envelope {
                let braked = (dir * self.v[i] - h * self.a_max[i]).max(envelope);
                v_new = dir * braked.min(self.v_max[i]);
            }
            self.a[i] = (v_new - self.v[i]) / h;
            self.x[i] += h * v_new;
            self.v[i] = v_new;
        }
    }

    fn jump_to_target(&mut self) {
        self.x = self.r.clone();
        self.v.fill(0.0);
        self.a.fill(0.0);
    }

    fn check_len(&self, v: &DVector<f64>) -> Result<(), ControlError> {
        if v.len() != self.layout.n() {
            return Err(ControlError::Shape {
                what: "reference vector",
                expected: (self.layout.n(), 1),
                got: (v.len(), 1),
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(enabled: bool) -> config::ReferenceModel {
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

    const DOFS: [Dof; 3] = [Dof::X, Dof::Y, Dof::Yaw];

    fn v3(a: f64, b: f64, c: f64) -> DVector<f64> {
        DVector::from_vec(vec![a, b, c])
    }

    /// Run a step, return (max |v| per axis, max |a| per axis, max overshoot past target per
    /// axis as a fraction of the step, final state).
    fn run(
        m: &mut ReferenceModel,
        from: DVector<f64>,
        to: DVector<f64>,
        t_s: f64,
    ) -> (Vec<f64>, Vec<f64>, Vec<f64>, RefState) {
        let dt = 0.02;
        m.reset(&from, &DVector::zeros(3)).unwrap();
        m.set_target(&to).unwrap();
        let step = &to - &from;
        let (mut vmax, mut amax, mut over) = (vec![0.0; 3], vec![0.0; 3], vec![0.0f64; 3]);
        let mut s = m.state();
        for _ in 0..(t_s / dt) as usize {
            s = m.step(dt);
            for i in 0..3 {
                vmax[i] = f64::max(vmax[i], s.velocity[i].abs());
                amax[i] = f64::max(amax[i], s.acceleration[i].abs());
                if step[i].abs() > 0.0 {
                    let past = (s.position[i] - to[i]) * step[i].signum();
                    over[i] = over[i].max(past / step[i].abs());
                }
            }
        }
        (vmax, amax, over, s)
    }

    #[test]
    fn one_metre_step_settles_without_overshoot_within_limits() {
        let mut m = ReferenceModel::new(&cfg(true), &DOFS).unwrap();
        let (vmax, amax, over, s) = run(&mut m, v3(0.0, 0.0, 0.0), v3(1.0, 0.0, 0.0), 60.0);
        assert!((s.position[0] - 1.0).abs() < 0.01, "x = {}", s.position[0]);
        assert!(
            vmax[0] <= 0.25 + 1e-9 && amax[0] <= 0.05 + 1e-9,
            "v {vmax:?} a {amax:?}"
        );
        assert!(over[0] < 0.01, "overshoot {over:?}");
    }

    #[test]
    fn large_steps_saturate_and_still_do_not_overshoot() {
        let mut m = ReferenceModel::new(&cfg(true), &DOFS).unwrap();
        let (vmax, amax, over, s) = run(&mut m, v3(0.0, 0.0, 0.0), v3(20.0, -8.0, 2.5), 200.0);
        assert!(
            (&s.position - v3(20.0, -8.0, 2.5)).norm() < 0.01,
            "{:?}",
            s.position
        );
        assert!(
            vmax[0] <= 0.25 + 1e-9 && vmax[1] <= 0.25 + 1e-9 && vmax[2] <= 0.15 + 1e-9,
            "{vmax:?}"
        );
        assert!(
            amax[0] <= 0.05 + 1e-9 && amax[1] <= 0.05 + 1e-9 && amax[2] <= 0.05 + 1e-9,
            "{amax:?}"
        );
        assert!(
            (vmax[0] - 0.25).abs() < 1e-6,
            "x should reach the speed limit: {vmax:?}"
        );
        assert!(over.iter().all(|&o| o < 0.01), "overshoot {over:?}");
    }

    #[test]
    fn heading_goes_the_short_way() {
        let mut m = ReferenceModel::new(&cfg(true), &DOFS).unwrap();
        m.reset(&v3(0.0, 0.0, 3.0), &DVector::zeros(3)).unwrap();
        m.set_target(&v3(0.0, 0.0, -3.0)).unwrap();
        let mut total_turn = 0.0;
        let mut prev = 3.0;
        for _ in 0..3000 {
            let s = m.step(0.02);
            let d = wrap_pi(s.position[2] - prev);
            assert!(d >= -1e-12, "turned the long way: {d}");
            total_turn += d;
            prev = s.position[2];
        }
        assert!(
            (total_turn - (std::f64::consts::TAU - 6.0)).abs() < 0.01,
            "{total_turn}"
        );
        assert!(wrap_pi(prev - -3.0).abs() < 0.01);
        assert!(prev.abs() <= std::f64::consts::PI);
    }

    #[test]
    fn disabled_jumps_to_the_target() {
        let mut m = ReferenceModel::new(&cfg(false), &DOFS).unwrap();
        m.reset(&v3(0.0, 0.0, 0.0), &v3(0.3, 0.0, 0.0)).unwrap();
        m.set_target(&v3(1.0, 2.0, 0.5)).unwrap();
        let s = m.step(0.02);
        assert_eq!(s.position, v3(1.0, 2.0, 0.5));
        assert_eq!(s.velocity, DVector::zeros(3));
    }
}
