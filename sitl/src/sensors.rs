//! Odometry sensor: samples the truth once per sensor period, adds Gaussian noise (its own
//! random stream), drops samples (another stream), and delivers them `latency` late.

use std::collections::VecDeque;

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::dynamics::State;
use crate::dynamics::kinematics::{quaternion_wxyz, wrap_pi};

/// One odometry measurement, SI units, no MAVLink. Position NED, attitude ZYX Euler,
/// velocities and rates in body FRD. Variances are those of the noise added.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorSample {
    /// Simulated time of the measurement since the start, µs.
    pub time_usec: u64,
    pub position_ned_m: [f64; 3],
    pub roll_rad: f64,
    pub pitch_rad: f64,
    /// Heading, wrapped to (-π, π].
    pub yaw_rad: f64,
    /// [u v w], body FRD, m/s.
    pub velocity_body_mps: [f64; 3],
    /// [p q r], body FRD, rad/s.
    pub rates_body_radps: [f64; 3],
    /// Variance of each position axis, m².
    pub position_var_m2: f64,
    /// Variance of roll and of pitch, rad².
    pub roll_pitch_var_rad2: f64,
    /// Variance of the heading, rad².
    pub yaw_var_rad2: f64,
    /// Variance of each body velocity, (m/s)².
    pub velocity_var_m2ps2: f64,
    /// Variance of each body rate, (rad/s)².
    pub rate_var_rad2ps2: f64,
}

impl SensorSample {
    /// Attitude as a unit quaternion [w, x, y, z] (ZYX, Fossen 2021 eq. 2.64).
    pub fn quaternion_wxyz(&self) -> [f64; 4] {
        quaternion_wxyz(self.roll_rad, self.pitch_rad, self.yaw_rad)
    }
}

/// Standard deviations of the sensor noise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseStd {
    pub position_m: f64,
    pub heading_rad: f64,
    pub attitude_rad: f64,
    pub velocity_mps: f64,
    pub rate_radps: f64,
}

impl NoiseStd {
    /// No noise at all (`--calm`).
    pub fn none() -> NoiseStd {
        NoiseStd {
            position_m: 0.0,
            heading_rad: 0.0,
            attitude_rad: 0.0,
            velocity_mps: 0.0,
            rate_radps: 0.0,
        }
    }
}

/// The odometry sensor.
#[derive(Debug, Clone)]
pub struct Sensors {
    std: NoiseStd,
    noise_rng: ChaCha8Rng,
    dropout_rng: ChaCha8Rng,
    dropout_probability: f64,
    /// Latency in whole sensor periods (`latency_s` rounded up).
    latency_periods: u64,
    /// (period index due, sample).
    queue: VecDeque<(u64, SensorSample)>,
    dropped: u64,
}

impl Sensors {
    pub fn new(
        std: NoiseStd,
        noise_rng: ChaCha8Rng,
        dropout_rng: ChaCha8Rng,
        dropout_probability: f64,
        latency_periods: u64,
    ) -> Sensors {
        Sensors {
            std,
            noise_rng,
            dropout_rng,
            dropout_probability,
            latency_periods,
            queue: VecDeque::new(),
            dropped: 0,
        }
    }

    fn n(&mut self, std: f64) -> f64 {
        let z: f64 = self.noise_rng.sample(StandardNormal);
        std * z
    }

    /// Measures `s` in period `k` at `time_usec`. Always 12 noise draws and 1 dropout draw,
    /// so neither stream depends on the other or on the outcome.
    pub fn measure(&mut self, k: u64, time_usec: u64, s: &State) {
        let sd = self.std;
        let mut pos = [0.0; 3];
        for (i, p) in pos.iter_mut().enumerate() {
            *p = s.eta[i] + self.n(sd.position_m);
        }
        let roll = s.eta[3] + self.n(sd.attitude_rad);
        let pitch = s.eta[4] + self.n(sd.attitude_rad);
        let yaw = wrap_pi(s.eta[5] + self.n(sd.heading_rad));
        let mut vel = [0.0; 3];
        for (i, v) in vel.iter_mut().enumerate() {
            *v = s.nu[i] + self.n(sd.velocity_mps);
        }
        let mut rates = [0.0; 3];
        for (i, w) in rates.iter_mut().enumerate() {
            *w = s.nu[3 + i] + self.n(sd.rate_radps);
        }
        let u: f64 = self.dropout_rng.random();
        if u < self.dropout_probability {
            self.dropped += 1;
            return;
        }
        let sample = SensorSample {
            time_usec,
            position_ned_m: pos,
            roll_rad: roll,
            pitch_rad: pitch,
            yaw_rad: yaw,
            velocity_body_mps: vel,
            rates_body_radps: rates,
            position_var_m2: sd.position_m * sd.position_m,
            roll_pitch_var_rad2: sd.attitude_rad * sd.attitude_rad,
            yaw_var_rad2: sd.heading_rad * sd.heading_rad,
            velocity_var_m2ps2: sd.velocity_mps * sd.velocity_mps,
            rate_var_rad2ps2: sd.rate_radps * sd.rate_radps,
        };
        self.queue.push_back((k + self.latency_periods, sample));
    }

    /// The newest sample due by period `k` (older due ones are discarded).
    pub fn take(&mut self, k: u64) -> Option<SensorSample> {
        let mut out = None;
        while let Some((due, _)) = self.queue.front() {
            if *due > k {
                break;
            }
            out = self.queue.pop_front().map(|(_, s)| s);
        }
        out
    }

    /// Samples dropped so far.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }
}
