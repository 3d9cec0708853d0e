//! Environment: irrotational ocean current (NED) and held white-noise disturbance (body).

use holdfast_config::Current as CurrentConfig;
use nalgebra::{Vector3, Vector6};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// Current flowing toward `direction_deg` (clockwise from north) at
/// speed(t) = speed + variation sin(2π t / period), NED, horizontal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Current {
    pub speed_mps: f64,
    pub direction_deg: f64,
    pub variation_mps: f64,
    pub variation_period_s: f64,
}

impl Current {
    /// From the `[sitl.current]` section.
    pub fn from_config(c: &CurrentConfig) -> Current {
        Current {
            speed_mps: c.speed_mps,
            direction_deg: c.direction_deg,
            variation_mps: c.variation_mps,
            variation_period_s: c.variation_period_s,
        }
    }

    fn unit_ned(&self) -> Vector3<f64> {
        let (s, c) = self.direction_deg.to_radians().sin_cos();
        Vector3::new(c, s, 0.0)
    }

    /// v_c(t), NED, m/s.
    pub fn velocity_ned_mps(&self, t_s: f64) -> Vector3<f64> {
        let mut speed = self.speed_mps;
        if self.variation_mps > 0.0 && self.variation_period_s > 0.0 {
            let w = std::f64::consts::TAU / self.variation_period_s;
            speed += self.variation_mps * (w * t_s).sin();
        }
        self.unit_ned() * speed
    }

    /// v̇_c(t), NED, m/s².
    pub fn rate_ned_mps2(&self, t_s: f64) -> Vector3<f64> {
        if self.variation_mps > 0.0 && self.variation_period_s > 0.0 {
            let w = std::f64::consts::TAU / self.variation_period_s;
            self.unit_ned() * (self.variation_mps * w * (w * t_s).cos())
        } else {
            Vector3::zeros()
        }
    }
}

/// White-noise generalized force, body FRD [X Y Z K M N], drawn once per sensor period and
/// held (zero-order hold), from its own random stream.
#[derive(Debug, Clone)]
pub struct Disturbance {
    std: Vector6<f64>,
    rng: ChaCha8Rng,
    held: Vector6<f64>,
}

impl Disturbance {
    /// `std` per axis (N, N m); all draws come from `rng`.
    pub fn new(std: Vector6<f64>, rng: ChaCha8Rng) -> Disturbance {
        Disturbance {
            std,
            rng,
            held: Vector6::zeros(),
        }
    }

    /// Draws the force for the next period (six normal draws, always, so the stream never shifts).
    pub fn draw(&mut self) {
        for i in 0..6 {
            let z: f64 = self.rng.sample(StandardNormal);
            self.held[i] = self.std[i] * z;
        }
    }

    /// The force held now, body FRD, N and N m.
    pub fn force(&self) -> Vector6<f64> {
        self.held
    }
}
