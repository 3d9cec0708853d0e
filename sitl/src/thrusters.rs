//! Thrusters: normalized command in [-1, 1] -> thrust (N) with deadband, asymmetric maximum,
//! saturation and a first-order lag; τ = T f (Fossen 2021 eq. 11.4).

use holdfast_config::Vehicle;
use nalgebra::{DMatrix, Vector6};

/// One thruster's static map and lag.
#[derive(Debug, Clone)]
struct Unit {
    max_forward_n: f64,
    max_reverse_n: f64,
    time_constant_s: f64,
    deadband: f64,
}

/// The thruster set of one vehicle, in config order (= SET_ACTUATOR_CONTROL_TARGET controls[i]).
#[derive(Debug, Clone)]
pub struct Thrusters {
    units: Vec<Unit>,
    /// Thrust configuration matrix T, 6 x n (Fossen 2021 eq. 11.4).
    tcm: DMatrix<f64>,
    /// Commands as applied (clamped, NaN -> 0).
    command: Vec<f64>,
    /// Steady-state thrust of the command, N.
    target_n: Vec<f64>,
    /// Actual thrust, N.
    thrust_n: Vec<f64>,
    /// Non-finite commands replaced by 0 so far.
    non_finite: u64,
}

impl Thrusters {
    /// From the configuration; all thrust zero.
    pub fn new(v: &Vehicle) -> Thrusters {
        let n = v.thrusters.len();
        Thrusters {
            units: v
                .thrusters
                .iter()
                .map(|t| Unit {
                    max_forward_n: t.max_forward_n,
                    max_reverse_n: t.max_reverse_n,
                    time_constant_s: t.time_constant_s,
                    deadband: t.deadband,
                })
                .collect(),
            tcm: v.thrust_configuration(),
            command: vec![0.0; n],
            target_n: vec![0.0; n],
            thrust_n: vec![0.0; n],
            non_finite: 0,
        }
    }

    /// Number of thrusters.
    pub fn len(&self) -> usize {
        self.units.len()
    }

    /// True if there are none.
    pub fn is_empty(&self) -> bool {
        self.units.is_empty()
    }

    /// Sets the commands: `controls[i]` for thruster i (missing entries 0, extra ignored),
    /// clamped to [-1, 1], NaN/inf -> 0 (counted).
    pub fn set_command(&mut self, controls: &[f64]) {
        for (i, u) in self.units.iter().enumerate() {
            let raw = controls.get(i).copied().unwrap_or(0.0);
            let c = if raw.is_finite() {
                raw.clamp(-1.0, 1.0)
            } else {
                self.non_finite += 1;
                0.0
            };
            self.command[i] = c;
            self.target_n[i] = if c.abs() < u.deadband {
                0.0
            } else if c >= 0.0 {
                c * u.max_forward_n
            } else {
                c * u.max_reverse_n
            };
        }
    }

    /// Thrust after `dt_s` from now with the command held, exact solution of the lag
    /// T ḟ = f_cmd - f: f(dt) = f_cmd + (f - f_cmd) exp(-dt/T).
    fn thrust_after(&self, i: usize, dt_s: f64) -> f64 {
        let t = self.units[i].time_constant_s;
        let (f, c) = (self.thrust_n[i], self.target_n[i]);
        if t <= 0.0 {
            c
        } else {
            c + (f - c) * (-dt_s / t).exp()
        }
    }

    /// τ = T f(now + dt_s), body FRD, without changing the state.
    pub fn tau_after(&self, dt_s: f64) -> Vector6<f64> {
        let mut tau = Vector6::zeros();
        for i in 0..self.units.len() {
            let f = self.thrust_after(i, dt_s);
            for k in 0..6 {
                tau[k] += self.tcm[(k, i)] * f;
            }
        }
        tau
    }

    /// Advances the lag by `dt_s` (exactly).
    pub fn advance(&mut self, dt_s: f64) {
        for i in 0..self.units.len() {
            self.thrust_n[i] = self.thrust_after(i, dt_s);
        }
    }

    /// Actual thrust per thruster, N.
    pub fn thrust_n(&self) -> &[f64] {
        &self.thrust_n
    }

    /// Applied normalized commands.
    pub fn command(&self) -> &[f64] {
        &self.command
    }

    /// Non-finite commands seen (each replaced by 0).
    pub fn non_finite_commands(&self) -> u64 {
        self.non_finite
    }
}
