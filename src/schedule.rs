//! Gain scheduling on the estimated current: which operating point the running design should
//! be made for, and when to ask for a new design. Pure (no I/O, no clock: time comes in as
//! seconds on any monotonic scale).
//!
//! The input is a current estimate (NED, m/s, the velocity it flows with; `daemon::core`
//! reads it from the force the thrusters apply while holding station, inverted through the
//! damping as for the CUR_SPD/CUR_DIR telemetry).
//! Each estimate is bounded to `max_speed_mps` (a non-finite one is ignored), then low-pass
//! filtered (first order, time constant `filter_time_constant_s`, exact for any step length).
//! The operating point is the filtered current (still water below `still_water_below_mps`)
//! at the held heading.
//!
//! Hysteresis: a design is asked for only when the operating point is far from the one the
//! running design was made for (the threshold is against the designed point, not the last
//! estimate): the current seen in body axes at the held heading, the relative flow that sets
//! the Munk moment (Fossen 2021 sec. 6.4), differs by more than `flow_threshold_mps`, or,
//! with a current, the held heading by more than `heading_threshold_rad`. A move of less than
//! [`LARGE_MOVE`] thresholds waits until the estimate has settled (it moved less than a quarter
//! of a flow threshold over the last `min_interval_s`), and when a moving estimate settles more
//! than [`SETTLED_MOVE`] thresholds from the designed point it is designed for there once: a
//! rising estimate is designed for where it ends. Requests are at least `min_interval_s` apart, and the caller asks only while no
//! design is in flight.

use std::f64::consts::TAU;

use crate::config::Schedule;
use crate::control::wrap_pi;
use crate::design::OperatingPoint;

/// The current of `op` as seen in body axes at its heading, [u, v] m/s (FRD: forward,
/// starboard): the relative flow past a vehicle holding station.
pub fn relative_flow_body_mps(op: &OperatingPoint) -> [f64; 2] {
    let vn = op.current_speed_mps * op.current_toward_rad.cos();
    let ve = op.current_speed_mps * op.current_toward_rad.sin();
    let (s, c) = op.heading_rad.sin_cos();
    [c * vn + s * ve, -s * vn + c * ve]
}

/// How far `candidate` is from `designed`, in thresholds: the larger of the relative-flow
/// change over `flow_threshold_mps` and, with a current, the heading change over
/// `heading_threshold_rad` (in still water the design does not depend on the heading).
pub fn distance(cfg: &Schedule, designed: &OperatingPoint, candidate: &OperatingPoint) -> f64 {
    let a = relative_flow_body_mps(designed);
    let b = relative_flow_body_mps(candidate);
    let flow = (a[0] - b[0]).hypot(a[1] - b[1]) / cfg.flow_threshold_mps;
    let with_current = designed.current_speed_mps > 0.0 || candidate.current_speed_mps > 0.0;
    let heading = if with_current {
        wrap_pi(candidate.heading_rad - designed.heading_rad).abs() / cfg.heading_threshold_rad
    } else {
        0.0
    };
    flow.max(heading)
}

/// Whether `candidate` is far enough from `designed` to design again.
pub fn moved(cfg: &Schedule, designed: &OperatingPoint, candidate: &OperatingPoint) -> bool {
    distance(cfg, designed, candidate) > 1.0
}

/// A move of this many thresholds is designed for at once; a smaller one (past one threshold)
/// waits until the estimate has settled, so the last design of a rise is made at where the
/// estimate ends, not at whenever the filter's tail happens to cross the threshold.
pub const LARGE_MOVE: f64 = 2.0;

/// When the estimate settles after moving, a design is asked for if it ended more than this
/// many thresholds from the designed point (the end of a rise that stopped between two
/// thresholds is designed for once, instead of waiting on noise to cross the next).
pub const SETTLED_MOVE: f64 = 0.5;

/// The scheduler's state: the filtered current, the designed operating point, the last
/// request and whether designs are failing.
#[derive(Debug, Clone)]
pub struct Scheduler {
    cfg: Schedule,
    /// Filtered current, NED m/s.
    current_ned_mps: [f64; 2],
    /// Time of the last estimate taken; `None` after [`Scheduler::pause`].
    last_observed_s: Option<f64>,
    /// The operating point of the running design.
    designed: OperatingPoint,
    last_request_s: Option<f64>,
    /// An operating-point design failed and none has succeeded since.
    failing: bool,
    /// The filtered current and the time at the start of the settling window.
    window_start: Option<([f64; 2], f64)>,
    /// The filtered current moved less than a quarter of a flow threshold over the last whole
    /// window of `min_interval_s` (at least 1 s).
    settled: bool,
    /// A settling window closed unsettled since the last design asked for while settled.
    moving: bool,
}

impl Scheduler {
    /// Starts from still water, with the running design made for `designed`.
    pub fn new(cfg: &Schedule, designed: OperatingPoint) -> Scheduler {
        Scheduler {
            cfg: cfg.clone(),
            current_ned_mps: [0.0; 2],
            last_observed_s: None,
            designed,
            last_request_s: None,
            failing: false,
            window_start: None,
            settled: false,
            moving: false,
        }
    }

    pub fn enabled(&self) -> bool {
        self.cfg.enabled
    }

    /// Takes one current estimate (NED m/s) at `t_s`. Returns false, changing nothing, when
    /// it or the time is non-finite or the time went back. A speed above `max_speed_mps` is
    /// scaled down to it. The first estimate after [`new`](Self::new) or
    /// [`pause`](Self::pause) only starts the clock (the filter keeps its value).
    pub fn observe(&mut self, t_s: f64, current_ned_mps: [f64; 2]) -> bool {
        let [vn, ve] = current_ned_mps;
        if !(t_s.is_finite() && vn.is_finite() && ve.is_finite()) {
            return false;
        }
        let dt_s = match self.last_observed_s {
            Some(t0) if t_s < t0 => return false,
            Some(t0) => t_s - t0,
            None => 0.0,
        };
        let speed = vn.hypot(ve);
        let scale = if speed > self.cfg.max_speed_mps {
            self.cfg.max_speed_mps / speed
        } else {
            1.0
        };
        let a = 1.0 - (-dt_s / self.cfg.filter_time_constant_s).exp();
        for (x, u) in self.current_ned_mps.iter_mut().zip([vn, ve]) {
            *x += a * (u * scale - *x);
        }
        self.last_observed_s = Some(t_s);
        self.update_settled(t_s);
        true
    }

    /// Closes the settling window when it is `min_interval_s` (at least 1 s) long.
    fn update_settled(&mut self, t_s: f64) {
        let now = self.current_ned_mps;
        match self.window_start {
            None => self.window_start = Some((now, t_s)),
            Some((then, t0)) if t_s - t0 >= self.cfg.min_interval_s.max(1.0) => {
                let change = (now[0] - then[0]).hypot(now[1] - then[1]);
                self.settled = change < 0.25 * self.cfg.flow_threshold_mps;
                self.moving |= !self.settled;
                self.window_start = Some((now, t_s));
            }
            Some(_) => {}
        }
    }

    /// Whether the filtered current has settled (see [`LARGE_MOVE`]).
    pub fn settled(&self) -> bool {
        self.settled
    }

    /// No estimate for a while (the integrator is not running): the filter keeps its value
    /// and the next estimate restarts the clock instead of spanning the gap.
    pub fn pause(&mut self) {
        self.last_observed_s = None;
        self.window_start = None;
        self.settled = false;
    }

    /// The filtered current, NED m/s.
    pub fn current_ned_mps(&self) -> [f64; 2] {
        self.current_ned_mps
    }

    /// The operating point of the filtered current at `heading_rad`: still water below
    /// `still_water_below_mps`; the direction in [0, 2 pi), the heading in (-pi, pi].
    pub fn estimate(&self, heading_rad: f64) -> OperatingPoint {
        let [vn, ve] = self.current_ned_mps;
        let speed = vn.hypot(ve);
        let heading_rad = wrap_pi(heading_rad);
        if speed < self.cfg.still_water_below_mps || speed == 0.0 {
            return OperatingPoint::still_water(heading_rad);
        }
        OperatingPoint {
            current_speed_mps: speed,
            current_toward_rad: ve.atan2(vn).rem_euclid(TAU),
            heading_rad,
        }
    }

    /// The operating point a parameter re-design is made at: the estimate when scheduling,
    /// else the designed point.
    pub fn design_point(&self, heading_rad: f64) -> OperatingPoint {
        if self.cfg.enabled {
            self.estimate(heading_rad)
        } else {
            self.designed
        }
    }

    /// The operating point to design for now, if scheduling is on, the minimum interval
    /// since the last request has passed and the estimate at `heading_rad` moved past the
    /// thresholds from the designed point. Call only while no design is in flight; a
    /// returned point counts as requested at `t_s`. An estimate back near the designed point
    /// ends a failure episode.
    pub fn poll(&mut self, t_s: f64, heading_rad: f64) -> Option<OperatingPoint> {
        if !self.cfg.enabled || !t_s.is_finite() {
            return None;
        }
        if self
            .last_request_s
            .is_some_and(|t0| t_s - t0 < self.cfg.min_interval_s)
        {
            return None;
        }
        let candidate = self.estimate(heading_rad);
        let d = distance(&self.cfg, &self.designed, &candidate);
        let end_of_move = self.settled && self.moving;
        if end_of_move {
            self.moving = false;
        }
        let ask = d >= LARGE_MOVE || (d > 1.0 && self.settled) || (end_of_move && d > SETTLED_MOVE);
        if !ask {
            if d <= 1.0 {
                self.failing = false;
            }
            return None;
        }
        self.last_request_s = Some(t_s);
        Some(candidate)
    }

    /// The design made at `op` is running now.
    pub fn adopted(&mut self, op: OperatingPoint) {
        self.designed = op;
        self.failing = false;
    }

    /// An operating-point design failed (the previous design stays). True when this starts
    /// a failure episode: the first failure since a design was adopted or the estimate came
    /// back near the designed point.
    pub fn failed(&mut self) -> bool {
        !std::mem::replace(&mut self.failing, true)
    }

    /// The operating point of the running design.
    pub fn designed(&self) -> OperatingPoint {
        self.designed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const NORTH: f64 = 0.0;

    fn cfg() -> Schedule {
        Schedule::default()
    }

    fn toward(speed_mps: f64, toward_rad: f64) -> [f64; 2] {
        [speed_mps * toward_rad.cos(), speed_mps * toward_rad.sin()]
    }

    /// Holds `current` for `for_s` at 10 Hz from `t0_s`, polling after each estimate; the
    /// requests made.
    fn run(
        s: &mut Scheduler,
        t0_s: f64,
        for_s: f64,
        heading_rad: f64,
        current: impl Fn(f64) -> [f64; 2],
    ) -> Vec<(f64, OperatingPoint)> {
        let mut requests = Vec::new();
        let n = (for_s * 10.0).round() as u64;
        for k in 0..=n {
            let t = t0_s + k as f64 * 0.1;
            assert!(s.observe(t, current(t)));
            if let Some(op) = s.poll(t, heading_rad) {
                requests.push((t, op));
            }
        }
        requests
    }

    #[test]
    fn relative_flow_is_the_current_in_body_axes() {
        let bow = OperatingPoint {
            current_speed_mps: 0.5,
            current_toward_rad: NORTH,
            heading_rad: 0.0,
        };
        let [u, v] = relative_flow_body_mps(&bow);
        assert!((u - 0.5).abs() < 1e-12 && v.abs() < 1e-12, "{u} {v}");
        // Heading east, the northward current comes from port: it flows to port (-v).
        let beam = OperatingPoint {
            heading_rad: std::f64::consts::FRAC_PI_2,
            ..bow
        };
        let [u, v] = relative_flow_body_mps(&beam);
        assert!(u.abs() < 1e-12 && (v + 0.5).abs() < 1e-12, "{u} {v}");
    }

    #[test]
    fn the_filter_is_first_order_with_the_configured_time_constant() {
        let mut s = Scheduler::new(&cfg(), OperatingPoint::still_water(0.0));
        let c = cfg();
        let steps = (c.filter_time_constant_s * 10.0).round() as u64;
        for k in 0..=steps {
            s.observe(k as f64 * 0.1, [0.5, 0.0]);
        }
        let after_tau = s.current_ned_mps()[0];
        let want = 0.5 * (1.0 - (-1.0f64).exp());
        assert!((after_tau - want).abs() < 1e-9, "{after_tau} vs {want}");
        // The step length does not matter: one step of tau gives the same.
        let mut one = Scheduler::new(&c, OperatingPoint::still_water(0.0));
        one.observe(0.0, [0.5, 0.0]);
        one.observe(c.filter_time_constant_s, [0.5, 0.0]);
        assert!((one.current_ned_mps()[0] - want).abs() < 1e-12);
    }

    #[test]
    fn a_spike_is_bounded_and_non_finite_estimates_are_ignored() {
        let c = cfg();
        let mut s = Scheduler::new(&c, OperatingPoint::still_water(0.0));
        assert!(s.observe(0.0, [0.0, 0.0]));
        // A 1000 m/s spike for one 0.1 s step moves the filter by at most max_speed * a.
        assert!(s.observe(0.1, [1000.0, 0.0]));
        let a = 1.0 - (-0.1 / c.filter_time_constant_s).exp();
        let after = s.current_ned_mps();
        assert!(
            after[0] <= c.max_speed_mps * a + 1e-12,
            "{after:?} after a spike"
        );
        // Held forever, the operating point still stays at the bound.
        run(&mut s, 0.2, 2000.0, 0.0, |_| [1e6, 1e6]);
        let op = s.estimate(0.0);
        assert!(
            op.current_speed_mps <= c.max_speed_mps + 1e-9,
            "{op:?} past the bound"
        );
        let before = s.current_ned_mps();
        for bad in [
            [f64::NAN, 0.0],
            [0.0, f64::INFINITY],
            [f64::NEG_INFINITY, 1.0],
        ] {
            assert!(!s.observe(3000.0, bad), "{bad:?} taken");
        }
        assert!(!s.observe(f64::NAN, [0.1, 0.1]), "a NaN time taken");
        assert!(!s.observe(1.0, [0.1, 0.1]), "a time going back taken");
        assert_eq!(
            s.current_ned_mps(),
            before,
            "a refused estimate moved the filter"
        );
    }

    #[test]
    fn an_estimate_wandering_inside_the_threshold_asks_for_nothing() {
        let c = cfg();
        let mut s = Scheduler::new(&c, OperatingPoint::still_water(0.0));
        // Start at a designed 0.5 m/s toward north-east.
        let designed = OperatingPoint {
            current_speed_mps: 0.5,
            current_toward_rad: 45f64.to_radians(),
            heading_rad: 0.0,
        };
        s.adopted(designed);
        run(&mut s, 0.0, 400.0, 0.0, |_| {
            toward(0.5, designed.current_toward_rad)
        });
        // Wander for 20 minutes: speed +-0.03 m/s, direction +-3 deg, heading +-4 deg, at
        // most 0.03 + 0.026 + 0.035 = 0.091 m/s of relative flow from the designed point.
        let mut requests = Vec::new();
        for k in 0..12_000u64 {
            let t = 400.0 + k as f64 * 0.1;
            let w = (0.05 * t).sin();
            let cur = toward(
                0.5 + 0.03 * w,
                (45.0 + 3.0 * (0.031 * t).cos()).to_radians(),
            );
            s.observe(t, cur);
            if let Some(op) = s.poll(t, (4.0 * w).to_radians()) {
                requests.push(op);
            }
        }
        assert!(
            requests.is_empty(),
            "designs asked inside the threshold: {requests:?}"
        );
        // A little further (heading +-12 deg) crosses it.
        let far = (0..3000u64).any(|k| {
            let t = 1600.0 + k as f64 * 0.1;
            s.observe(t, toward(0.5, 45f64.to_radians()));
            s.poll(t, (12.0 * (0.05 * t).sin()).to_radians()).is_some()
        });
        assert!(far, "a wander past the threshold asked for nothing");
    }

    #[test]
    fn crossing_the_threshold_asks_once_and_requests_keep_the_minimum_interval() {
        let c = cfg();
        let mut s = Scheduler::new(&c, OperatingPoint::still_water(0.0));
        // A 0.5 m/s current appears: the rising estimate is asked for only past twice the
        // threshold (a small move waits for the estimate to settle).
        let reqs = run(&mut s, 0.0, 200.0, 0.0, |_| toward(0.5, 0.0));
        assert!(!reqs.is_empty());
        let (_, op1) = reqs[0];
        assert!(
            op1.current_speed_mps > LARGE_MOVE * c.flow_threshold_mps
                && op1.current_speed_mps < LARGE_MOVE * c.flow_threshold_mps + 0.01,
            "asked at {op1:?}"
        );
        // A current that settles between one and two thresholds away is asked for once, when
        // it has settled.
        let mut slow = Scheduler::new(&c, OperatingPoint::still_water(0.0));
        let reqs = run(&mut slow, 0.0, 300.0, 0.0, |_| toward(0.15, 0.0));
        let (t1, op) = *reqs
            .first()
            .expect("a settled 0.15 m/s current is designed for");
        assert!(
            (op.current_speed_mps - 0.15).abs() < SETTLED_MOVE * c.flow_threshold_mps,
            "asked at {op:?}"
        );
        // Not on the first crossing: only once a whole settling window moved less than a
        // quarter of a threshold.
        assert!(
            t1 >= 2.0 * c.min_interval_s,
            "asked at {t1} s, before it settled"
        );
        // Never adopted (no answer): requests repeat no faster than the minimum interval.
        for w in reqs.windows(2) {
            assert!(
                w[1].0 - w[0].0 >= c.min_interval_s - 1e-9,
                "{:?}",
                (w[0].0, w[1].0)
            );
        }
        // Adopting each answer: a ramp to 0.5 m/s asks a few times, each past two thresholds
        // from the point before while it rises and past half of one where it settles, then
        // nothing.
        let mut s = Scheduler::new(&c, OperatingPoint::still_water(0.0));
        let mut designed = Vec::new();
        for k in 0..=4000u64 {
            let t = k as f64 * 0.1;
            s.observe(t, toward(0.5, 0.0));
            if let Some(op) = s.poll(t, 0.0) {
                let before = s.designed();
                assert!(distance(&c, &before, &op) > SETTLED_MOVE);
                s.adopted(op);
                designed.push((t, op));
            }
        }
        assert!(
            (2..=4).contains(&designed.len()),
            "{} designs on one ramp: {designed:?}",
            designed.len()
        );
        let (t_last, last) = *designed.last().expect("at least one");
        assert!((last.current_speed_mps - 0.5).abs() <= SETTLED_MOVE * c.flow_threshold_mps);
        assert!(
            t_last < 5.0 * c.filter_time_constant_s,
            "the last design came late, at {t_last} s: {designed:?}"
        );
        for w in designed.windows(2) {
            assert!(w[1].0 - w[0].0 >= c.min_interval_s - 1e-9);
        }
    }

    #[test]
    fn a_heading_change_counts_only_with_a_current_and_slow_currents_are_still_water() {
        let c = cfg();
        let mut s = Scheduler::new(&c, OperatingPoint::still_water(0.0));
        // Still water: turning asks for nothing.
        assert!(run(&mut s, 0.0, 30.0, 2.0, |_| [0.0, 0.0]).is_empty());
        // Below still_water_below_mps the estimate is still water.
        run(&mut s, 30.1, 300.0, 2.0, |_| toward(0.03, 1.0));
        assert_eq!(s.estimate(0.3), OperatingPoint::still_water(0.3));
        // With a current along the heading (bow on), turning by more than the heading
        // threshold asks even before the relative flow moves past its own threshold.
        let designed = OperatingPoint {
            current_speed_mps: 0.2,
            current_toward_rad: 0.0,
            heading_rad: 0.0,
        };
        s.adopted(designed);
        let turned = OperatingPoint {
            heading_rad: c.heading_threshold_rad + 0.01,
            ..designed
        };
        let flow_change = {
            let (a, b) = (
                relative_flow_body_mps(&designed),
                relative_flow_body_mps(&turned),
            );
            (a[0] - b[0]).hypot(a[1] - b[1])
        };
        assert!(flow_change < c.flow_threshold_mps, "{flow_change}");
        assert!(moved(&c, &designed, &turned));
        let back = OperatingPoint {
            heading_rad: c.heading_threshold_rad - 0.01,
            ..designed
        };
        assert!(!moved(&c, &designed, &back));
    }

    #[test]
    fn failures_are_one_episode_until_a_design_is_adopted_or_the_estimate_returns() {
        let c = cfg();
        let mut s = Scheduler::new(&c, OperatingPoint::still_water(0.0));
        assert!(s.failed(), "the first failure starts an episode");
        assert!(!s.failed() && !s.failed(), "repeats are the same episode");
        s.adopted(OperatingPoint::still_water(0.0));
        assert!(s.failed(), "a new episode after a success");
        // The estimate at the designed point ends the episode too.
        assert_eq!(s.poll(0.0, 0.0), None);
        assert!(s.failed());
        // Disabled: never asks, and parameter designs stay at the designed point.
        let off = Schedule {
            enabled: false,
            ..c
        };
        let mut s = Scheduler::new(&off, OperatingPoint::still_water(0.0));
        assert!(run(&mut s, 0.0, 300.0, 0.0, |_| toward(1.0, 0.0)).is_empty());
        assert_eq!(s.design_point(1.0), OperatingPoint::still_water(0.0));
    }
}
