//! The in-process simulator: truth model + thrusters + environment + sensor, owning simulated
//! time. Synchronous and deterministic for a given seed; no sockets, no clock.

use holdfast_config::Config;
use nalgebra::{Vector3, Vector6};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::dynamics::kinematics::wrap_pi;
use crate::dynamics::{DynamicsError, Forcing, Model, State};
use crate::environment::{Current, Disturbance};
use crate::faults::{FaultInjector, FaultStats};
use crate::sensors::{NoiseStd, SensorSample, Sensors};
use crate::thrusters::Thrusters;

/// Random stream of the disturbance forces.
const STREAM_DISTURBANCE: u64 = 1;
/// Random stream of the sensor noise.
const STREAM_NOISE: u64 = 2;
/// Random stream of the dropouts.
const STREAM_DROPOUT: u64 = 3;
/// Random stream of the injected faults (`[sitl.faults]`).
const STREAM_FAULTS: u64 = 4;

/// Why a simulator cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    #[error(transparent)]
    Dynamics(#[from] DynamicsError),
    /// An option given on top of the configuration is out of range.
    #[error("{name}: {reason}")]
    InvalidOption { name: &'static str, reason: String },
}

/// Run options on top of `[sitl]` (the CLI's flags).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SimOptions {
    /// Overrides `sitl.seed`.
    pub seed: Option<u64>,
    /// No disturbance and no sensor noise.
    pub calm: bool,
    /// Overrides `sitl.current.speed_mps`, m/s.
    pub current_speed_mps: Option<f64>,
    /// Overrides `sitl.current.direction_deg` (toward, clockwise from north), deg.
    pub current_dir_deg: Option<f64>,
}

/// Ground truth at one instant. Position NED, attitude ZYX Euler, velocities body FRD.
#[derive(Debug, Clone, PartialEq)]
pub struct TruthState {
    pub t_s: f64,
    pub position_ned_m: [f64; 3],
    pub roll_rad: f64,
    pub pitch_rad: f64,
    /// Wrapped to (-π, π].
    pub yaw_rad: f64,
    pub velocity_body_mps: [f64; 3],
    pub rates_body_radps: [f64; 3],
    /// Actual thrust per thruster, N.
    pub thrust_n: Vec<f64>,
    /// Applied normalized command per thruster.
    pub command: Vec<f64>,
    /// Current, NED, m/s.
    pub current_ned_mps: [f64; 3],
    /// Held disturbance for the period starting now, body FRD [X Y Z K M N], N and N m.
    pub disturbance_body: [f64; 6],
}

/// Counters of one run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SimStats {
    /// Sensor periods simulated.
    pub periods: u64,
    /// Samples lost to the dropout probability.
    pub dropped: u64,
    /// Non-finite thruster commands replaced by 0.
    pub non_finite_commands: u64,
    /// What the fault injector did.
    pub faults: FaultStats,
}

/// The simulated vehicle.
#[derive(Debug, Clone)]
pub struct Simulator {
    model: Model,
    thrusters: Thrusters,
    current: Current,
    disturbance: Disturbance,
    sensors: Sensors,
    faults: FaultInjector,
    state: State,
    h_s: f64,
    steps_per_period: u64,
    period_s: f64,
    /// Index of the current sensor period: time = k · period.
    k: u64,
    /// Whether period k has been measured.
    measured: bool,
}

impl Simulator {
    /// Builds the truth model (nominal vehicle with `[sitl.truth]` applied) and the environment.
    pub fn new(config: &Config, opts: SimOptions) -> Result<Simulator, SimError> {
        let s = &config.sitl;
        let model = Model::truth(&config.vehicle, &s.truth)?;
        let mut current = Current::from_config(&s.current);
        if let Some(v) = opts.current_speed_mps {
            if !v.is_finite() || !(0.0..=10.0).contains(&v) {
                return Err(SimError::InvalidOption {
                    name: "--current-speed",
                    reason: format!("must be in [0, 10] m/s, got {v}"),
                });
            }
            current.speed_mps = v;
        }
        if let Some(d) = opts.current_dir_deg {
            if !d.is_finite() {
                return Err(SimError::InvalidOption {
                    name: "--current-dir",
                    reason: format!("must be a finite angle in degrees, got {d}"),
                });
            }
            current.direction_deg = d;
        }
        let seed = opts.seed.unwrap_or(s.seed);
        let stream = |n: u64| {
            let mut r = ChaCha8Rng::seed_from_u64(seed);
            r.set_stream(n);
            r
        };
        let (dist_std, noise) = if opts.calm {
            (Vector6::zeros(), NoiseStd::none())
        } else {
            (
                s.disturbance_std,
                NoiseStd {
                    position_m: s.position_noise_m,
                    heading_rad: s.heading_noise_rad,
                    attitude_rad: s.attitude_noise_rad,
                    velocity_mps: s.velocity_noise_mps,
                    rate_radps: s.rate_noise_radps,
                },
            )
        };
        let period_s = 1.0 / s.odometry_rate_hz;
        // The config guarantees a whole number of steps per period (to 1e-6).
        let steps_per_period = ((period_s / s.physics_step_s).round() as u64).max(1);
        let h_s = period_s / steps_per_period as f64;
        let latency_periods = (s.latency_s / period_s - 1e-9).ceil().max(0.0) as u64;
        let mut disturbance = Disturbance::new(dist_std, stream(STREAM_DISTURBANCE));
        disturbance.draw();
        let p = s.initial_position_ned_m;
        Ok(Simulator {
            model,
            thrusters: Thrusters::new(&config.vehicle),
            current,
            disturbance,
            sensors: Sensors::new(
                noise,
                stream(STREAM_NOISE),
                stream(STREAM_DROPOUT),
                s.dropout_probability,
                latency_periods,
            ),
            faults: FaultInjector::new(s.faults.clone(), stream(STREAM_FAULTS)),
            state: State::at_rest(Vector6::new(p.x, p.y, p.z, 0.0, 0.0, s.initial_yaw_rad)),
            h_s,
            steps_per_period,
            period_s,
            k: 0,
            measured: false,
        })
    }

    /// Sensor period, s.
    pub fn period_s(&self) -> f64 {
        self.period_s
    }

    /// Internal RK4 step, s.
    pub fn physics_step_s(&self) -> f64 {
        self.h_s
    }

    /// Simulated time since the start, s.
    pub fn time_s(&self) -> f64 {
        self.k as f64 * self.period_s
    }

    /// Simulated time since the start, µs (the ODOMETRY `time_usec`).
    pub fn time_usec(&self) -> u64 {
        (self.k as f64 * self.period_s * 1e6).round() as u64
    }

    /// Number of thrusters (= controls expected).
    pub fn thruster_count(&self) -> usize {
        self.thrusters.len()
    }

    /// The truth model in use.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// The truth state (η, ν).
    pub fn state(&self) -> &State {
        &self.state
    }

    /// Replaces the truth state (tests, scenario set-up).
    pub fn set_state(&mut self, s: State) {
        self.state = s;
    }

    fn measure_once(&mut self) {
        if !self.measured {
            self.measured = true;
            let t = self.time_usec();
            self.sensors.measure(self.k, t, &self.state);
        }
    }

    /// The odometry sample due now (noise, dropout and latency applied), or None if this
    /// period's is dropped, still in flight, or already taken. Stamped with its measurement time.
    pub fn sample(&mut self) -> Option<SensorSample> {
        if self.measured {
            return None;
        }
        self.measure_once();
        self.sensors.take(self.k)
    }

    /// The sample due now as the faulty link delivers it (`[sitl.faults]`): empty when
    /// [`Simulator::sample`] gives none, else the sample (possibly frozen, jumped or NaN)
    /// first, then any duplicate or stale re-delivery.
    pub fn deliveries(&mut self) -> Vec<SensorSample> {
        match self.sample() {
            Some(s) => self.faults.deliver(s),
            None => Vec::new(),
        }
    }

    /// Sets the thruster commands (normalized, `controls[i]` for thruster i) held from now on.
    /// A thruster killed by `sitl.faults.dead_thruster` gets 0 from `dead_at_s` on.
    pub fn set_command(&mut self, controls: &[f64]) {
        match self.faults.dead_thruster(self.time_s()) {
            Some(dead) if dead < controls.len() => {
                let mut c = controls.to_vec();
                c[dead] = 0.0;
                self.thrusters.set_command(&c);
            }
            _ => self.thrusters.set_command(controls),
        }
    }

    /// Integrates one sensor period with the held command, then draws the next disturbance.
    pub fn step_period(&mut self) {
        self.measure_once();
        let h = self.h_s;
        let t0 = self.time_s();
        let dist = self.disturbance.force();
        for j in 0..self.steps_per_period {
            let t = t0 + j as f64 * h;
            let forcing = |dt: f64| Forcing {
                tau: self.thrusters.tau_after(dt) + dist,
                current_ned_mps: self.current.velocity_ned_mps(t + dt),
                current_rate_ned_mps2: self.current.rate_ned_mps2(t + dt),
            };
            let f = [forcing(0.0), forcing(0.5 * h), forcing(h)];
            self.state = self.model.rk4_step(&self.state, h, &f);
            self.thrusters.advance(h);
        }
        self.k += 1;
        self.measured = false;
        self.disturbance.draw();
    }

    /// `set_command(controls)` then `step_period()`.
    pub fn advance(&mut self, controls: &[f64]) {
        self.set_command(controls);
        self.step_period();
    }

    /// Ground truth now.
    pub fn truth(&self) -> TruthState {
        let e = &self.state.eta;
        let n = &self.state.nu;
        let c: Vector3<f64> = self.current.velocity_ned_mps(self.time_s());
        let d = self.disturbance.force();
        TruthState {
            t_s: self.time_s(),
            position_ned_m: [e[0], e[1], e[2]],
            roll_rad: e[3],
            pitch_rad: e[4],
            yaw_rad: wrap_pi(e[5]),
            velocity_body_mps: [n[0], n[1], n[2]],
            rates_body_radps: [n[3], n[4], n[5]],
            thrust_n: self.thrusters.thrust_n().to_vec(),
            command: self.thrusters.command().to_vec(),
            current_ned_mps: [c.x, c.y, c.z],
            disturbance_body: [d[0], d[1], d[2], d[3], d[4], d[5]],
        }
    }

    /// Counters so far.
    pub fn stats(&self) -> SimStats {
        SimStats {
            periods: self.k,
            dropped: self.sensors.dropped(),
            non_finite_commands: self.thrusters.non_finite_commands(),
            faults: self.faults.stats(),
        }
    }
}
