//! Injected sensor and link faults (`[sitl.faults]`) on top of the odometry sensor: duplicated
//! and out-of-order deliveries, a frozen stream, NaN fields and a position jump. The dead
//! thruster is applied by [`crate::Simulator::set_command`].
//!
//! Random faults draw from their own stream (two uniform draws per delivered sample, whatever
//! the outcome), so enabling them never changes the noise, dropout or disturbance streams, and
//! a run without faults is bit-identical to one before this module existed.
//!
//! A **frozen** sensor is modelled as a stuck driver that keeps publishing its last fix: the
//! values (pose, velocities, rates, variances) repeat exactly while `time_usec` advances. A
//! stream frozen with its time stamps too is just an out-of-order stream to the autopilot.

use holdfast_config::Faults;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::sensors::SensorSample;

/// What the injector did so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FaultStats {
    pub duplicated: u64,
    pub reordered: u64,
    pub frozen: u64,
    pub nan: u64,
    pub jumped: u64,
}

/// The fault injector of one run.
#[derive(Debug, Clone)]
pub struct FaultInjector {
    cfg: Faults,
    rng: ChaCha8Rng,
    /// The last sample delivered (as delivered), for reordering.
    previous: Option<SensorSample>,
    /// The values the sensor is stuck at while frozen.
    frozen: Option<SensorSample>,
    stats: FaultStats,
}

fn within(t_s: f64, at_s: f64, for_s: f64) -> bool {
    at_s >= 0.0 && t_s + 1e-9 >= at_s && t_s < at_s + for_s - 1e-9
}

impl FaultInjector {
    pub fn new(cfg: Faults, rng: ChaCha8Rng) -> FaultInjector {
        FaultInjector {
            cfg,
            rng,
            previous: None,
            frozen: None,
            stats: FaultStats::default(),
        }
    }

    /// The sample as it goes on the wire, followed by any extra deliveries (a duplicate with
    /// the same time stamp, then the previous sample again). The first entry is the one whose
    /// answer a lockstep runner waits for.
    pub fn deliver(&mut self, sample: SensorSample) -> Vec<SensorSample> {
        let t_s = sample.time_usec as f64 * 1e-6;
        let mut s = sample;
        let c = &self.cfg;
        if within(t_s, c.freeze_at_s, c.freeze_for_s) {
            let stuck = *self.frozen.get_or_insert(self.previous.unwrap_or(s));
            s = SensorSample {
                time_usec: s.time_usec,
                ..stuck
            };
            self.stats.frozen += 1;
        } else {
            self.frozen = None;
        }
        if within(t_s, c.jump_at_s, c.jump_for_s) {
            for (p, j) in s.position_ned_m.iter_mut().zip(c.jump_m.iter()) {
                *p += j;
            }
            self.stats.jumped += 1;
        }
        if within(t_s, c.nan_at_s, c.nan_for_s) {
            s.position_ned_m = [f64::NAN; 3];
            self.stats.nan += 1;
        }
        let dup: f64 = self.rng.random();
        let reorder: f64 = self.rng.random();
        let mut out = vec![s];
        if dup < c.duplicate_probability {
            out.push(s);
            self.stats.duplicated += 1;
        }
        if reorder < c.reorder_probability
            && let Some(p) = self.previous
        {
            out.push(p);
            self.stats.reordered += 1;
        }
        self.previous = Some(s);
        out
    }

    pub fn stats(&self) -> FaultStats {
        self.stats
    }

    /// The dead thruster (0-based) if it is dead at `t_s`.
    pub fn dead_thruster(&self, t_s: f64) -> Option<usize> {
        (self.cfg.dead_thruster > 0 && t_s + 1e-9 >= self.cfg.dead_at_s)
            .then(|| self.cfg.dead_thruster - 1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;
    use rand::SeedableRng;

    fn none() -> Faults {
        Faults {
            duplicate_probability: 0.0,
            reorder_probability: 0.0,
            freeze_at_s: -1.0,
            freeze_for_s: 0.0,
            nan_at_s: -1.0,
            nan_for_s: 0.0,
            jump_at_s: -1.0,
            jump_for_s: 0.0,
            jump_m: Vector3::zeros(),
            dead_thruster: 0,
            dead_at_s: 0.0,
        }
    }

    fn sample(k: u64) -> SensorSample {
        SensorSample {
            time_usec: k * 20_000,
            position_ned_m: [k as f64, 0.0, 0.0],
            roll_rad: 0.0,
            pitch_rad: 0.0,
            yaw_rad: 0.0,
            velocity_body_mps: [0.0; 3],
            rates_body_radps: [0.0; 3],
            position_var_m2: 0.0025,
            roll_pitch_var_rad2: 0.0,
            yaw_var_rad2: 0.0,
            velocity_var_m2ps2: 0.0,
            rate_var_rad2ps2: 0.0,
        }
    }

    fn injector(f: Faults) -> FaultInjector {
        FaultInjector::new(f, ChaCha8Rng::seed_from_u64(1))
    }

    #[test]
    fn no_faults_pass_samples_through_unchanged() {
        let mut f = injector(none());
        for k in 0..100 {
            assert_eq!(f.deliver(sample(k)), vec![sample(k)]);
        }
        assert_eq!(f.stats(), FaultStats::default());
        assert_eq!(f.dead_thruster(1e6), None);
    }

    #[test]
    fn duplicates_repeat_the_stamp_and_reorders_resend_the_previous() {
        let mut f = injector(Faults {
            duplicate_probability: 0.99,
            reorder_probability: 0.99,
            ..none()
        });
        f.deliver(sample(0));
        let out = f.deliver(sample(1));
        assert_eq!(out[0], sample(1));
        assert!(out[1..].contains(&sample(1)), "duplicate: {out:?}");
        assert!(out[1..].contains(&sample(0)), "stale re-send: {out:?}");
    }

    #[test]
    fn frozen_repeats_values_with_new_stamps_nan_and_jump_apply_in_window() {
        let mut f = injector(Faults {
            freeze_at_s: 0.1,
            freeze_for_s: 0.1,
            jump_at_s: 0.3,
            jump_for_s: 0.04,
            jump_m: Vector3::new(5.0, 0.0, 0.0),
            nan_at_s: 0.5,
            nan_for_s: 0.02,
            dead_thruster: 2,
            dead_at_s: 1.0,
            ..none()
        });
        let out: Vec<SensorSample> = (0..30).map(|k| f.deliver(sample(k))[0]).collect();
        // 0.1 s = sample 5: stuck at sample 4's values until 0.2 s.
        for s in &out[5..10] {
            assert_eq!(s.position_ned_m, sample(4).position_ned_m);
        }
        assert_eq!(out[7].time_usec, sample(7).time_usec);
        assert_eq!(out[10], sample(10));
        assert_eq!(out[15].position_ned_m[0], 20.0);
        assert_eq!(out[16].position_ned_m[0], 21.0);
        assert_eq!(out[17], sample(17));
        assert!(out[25].position_ned_m[0].is_nan());
        assert_eq!(out[26], sample(26));
        let st = f.stats();
        assert_eq!((st.frozen, st.jumped, st.nan), (5, 2, 1));
        assert_eq!(f.dead_thruster(0.99), None);
        assert_eq!(f.dead_thruster(1.0), Some(1));
    }
}
