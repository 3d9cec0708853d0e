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
