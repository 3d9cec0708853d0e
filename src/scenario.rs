//! Headless scenarios: the daemon's [`Core`] and the SITL's [`Simulator`] in one process, in
//! lockstep, with no sockets and no clock. Each sensor period the simulator's sample goes to
//! `Core::on_odometry` (converted as `daemon::vehicle` does for `--vehicle sim`), the answer's
//! thruster controls go to `Simulator::advance`, and `Core::tick` runs on a synthesized
//! monotonic instant `start + sim_time`, so failsafes and the gain schedule (`[schedule]`)
//! behave in simulated time; a design the schedule asks for runs synchronously at the step it
//! is asked (the daemon runs it off the control path). The ground
//! station's part (CTRL_MODE, arm, GUIDED, the setpoint) goes through `Core::on_gcs` exactly as
//! the link would deliver it. Deterministic for a seed: the same scenario gives the same bytes.
//!
//! [`Trace`] holds truth, measurement, estimate, setpoint and thrust per period; [`metrics`]
//! reduces one trace to the station-keeping figures of `docs/results.md`.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::time::{Duration, Instant};

use nalgebra::DVector;

use crate::config::{Config, ControlMode};
use crate::daemon::core::{Core, Redesign, Route, Sender};
use crate::design::OperatingPoint;
use crate::link::LinkStats;
use crate::types::{CommandResult, GcsOut, GcsRequest, Mode, Setpoint};

/// The paper's experiments, by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// Paper sec. 4.1: a step to (1 m, 1 m, 0.5 rad) with white-noise disturbance and sensor
    /// noise, no current.
    Sec41,
    /// Paper sec. 4.2: hold (0, 0, 0) in a 0.5 m/s current toward 45 deg (45 deg off
    /// broadside for the vehicle heading north), with noise.
    Sec42,
}

impl Kind {
    pub const ALL: [Kind; 2] = [Kind::Sec41, Kind::Sec42];

    pub fn name(self) -> &'static str {
        match self {
            Kind::Sec41 => "sec41",
            Kind::Sec42 => "sec42",
        }
    }

    pub fn parse(s: &str) -> Option<Kind> {
        Kind::ALL.into_iter().find(|k| k.name() == s)
    }

    /// The scenario with its defaults (duration, setpoint, current, steady window).
    pub fn scenario(self, mode: ControlMode, seed: u64) -> Scenario {
        match self {
            Kind::Sec41 => Scenario {
                kind: self,
                mode,
                seed,
                setpoint: [1.0, 1.0, 0.5],
                current: (0.0, 0.0),
                duration_s: 150.0,
                steady_from_s: 90.0,
                mass_scale: 1.0,
                damping_scale: 1.0,
                calm: false,
                gains: Gains::Scheduled,
            },
            Kind::Sec42 => Scenario {
                kind: self,
                mode,
                seed,
                setpoint: [0.0, 0.0, 0.0],
                current: (0.5, 45.0),
                duration_s: 300.0,
                steady_from_s: 150.0,
                mass_scale: 1.0,
                damping_scale: 1.0,
                calm: false,
                gains: Gains::Scheduled,
            },
        }
    }
}

/// Short name of a control law (file names, tables).
pub fn mode_name(m: ControlMode) -> &'static str {
    match m {
        ControlMode::Pid => "pid",
        ControlMode::Lqg => "lqg",
        ControlMode::Ilqg => "ilqg",
    }
}

/// Long name of a control law (figure titles, tables).
pub fn mode_title(m: ControlMode) -> &'static str {
    match m {
        ControlMode::Pid => "PID",
        ControlMode::Lqg => "plain LQG",
        ControlMode::Ilqg => "integral LQG",
    }
}

pub fn parse_mode(s: &str) -> Option<ControlMode> {
    match s {
        "pid" => Some(ControlMode::Pid),
        "lqg" => Some(ControlMode::Lqg),
        "ilqg" => Some(ControlMode::Ilqg),
        _ => None,
    }
}

pub const MODES: [ControlMode; 3] = [ControlMode::Pid, ControlMode::Lqg, ControlMode::Ilqg];

/// One run: which experiment, which law, which seed, and the knobs the sweeps turn.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    pub kind: Kind,
    pub mode: ControlMode,
    pub seed: u64,
    /// North m, east m, heading rad, sent at t = 0 (after the first sample).
    pub setpoint: [f64; 3],
    /// Current speed m/s and direction (toward, deg clockwise from north).
    pub current: (f64, f64),
    pub duration_s: f64,
    /// Start of the window the steady-state figures are taken over, s.
    pub steady_from_s: f64,
    /// `[sitl.truth]` mass_scale and added_mass_scale (rigid-body and added mass together).
    pub mass_scale: f64,
    /// `[sitl.truth]` damping_scale (linear and quadratic).
    pub damping_scale: f64,
    /// No disturbance and no sensor noise.
    pub calm: bool,
    /// Which gains fly: the daemon's gain schedule, or one fixed design.
    pub gains: Gains,
}

/// The gains a scenario flies with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Gains {
    /// As the daemon does: the still-water design, re-designed by the gain schedule on the
    /// estimated current as the configuration's `[schedule]` says.
    Scheduled,
    /// The still-water design throughout (the schedule off).
    StillWater,
    /// One design at this operating point ([`crate::design::for_operating_point`]), the
    /// schedule off: what the schedule converges to when its estimate is exact.
    At(OperatingPoint),
}

impl Gains {
    /// Short name (CLI, tables).
    pub fn name(self) -> &'static str {
        match self {
            Gains::Scheduled => "scheduled",
            Gains::StillWater => "still-water",
            Gains::At(_) => "at-current",
        }
    }
}

impl Scenario {
    /// `sec42-ilqg` style tag.
    pub fn tag(&self) -> String {
        format!("{}-{}", self.kind.name(), mode_name(self.mode))
    }

    /// The scenario's own operating point: its current and the setpoint heading.
    pub fn true_operating_point(&self) -> OperatingPoint {
        OperatingPoint {
            current_speed_mps: self.current.0,
            current_toward_rad: self.current.1.to_radians(),
            heading_rad: self.setpoint[2],
        }
    }
}

/// One sensor period: everything a figure or a metric needs. Pose triples are
/// [north m, east m, heading rad]; `tau` is the thrust the thrusters actually produce,
/// [X N, Y N, N N m] in the body frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    pub t_s: f64,
    pub truth: [f64; 3],
    pub measured: Option<[f64; 3]>,
    pub estimate: Option<[f64; 3]>,
    pub setpoint: Option<[f64; 3]>,
    pub tau: [f64; 3],
    /// Sum over thrusters of |thrust|, N.
    pub thrust_abs_sum_n: f64,
    /// Some thruster is commanded at its limit (|command| >= 0.99).
    pub thruster_at_limit: bool,
}

/// A finished run.
#[derive(Debug, Clone)]
pub struct Trace {
    pub scenario: Scenario,
    pub rows: Vec<Row>,
    /// Generalized-force box of the controller [X, Y, N] (the saturation limits drawn).
    pub tau_max: [f64; 3],
    /// Wall time of the loop, s (not part of any deterministic output).
    pub wall_s: f64,
}

const GCS: Sender = Sender {
    system: 255,
    component: 190,
};

/// The configuration a scenario runs: the base one with `[sitl.truth]` scaled.
pub fn scenario_config(base: &Config, s: &Scenario) -> Config {
    let mut c = base.clone();
    c.sitl.truth.mass_scale *= s.mass_scale;
    c.sitl.truth.added_mass_scale *= s.mass_scale;
    c.sitl.truth.damping_scale *= s.damping_scale;
    // `[sitl.truth] mass_scale` scales the weight too; keep the trim (weight - buoyancy) of the
    // nominal vehicle so the sweep is an inertia mismatch, not a large buoyancy fault.
    c.sitl.truth.buoyancy_offset_n += base.vehicle.weight_n * (s.mass_scale - 1.0);
    if s.gains != Gains::Scheduled {
        c.schedule.enabled = false;
    }
    c
}

use crate::daemon::vehicle::from_sim as odometry;

/// Runs a requested re-design (a weight change, or a new operating point of the gain
/// schedule) on the spot, and any queued one it starts: off the control path in the daemon,
/// here synchronously at the step it is asked (simulated time stands still meanwhile).
/// Returns what the swaps said.
fn run_redesigns(core: &mut Core, mut next: Option<Redesign>) -> Vec<(Route, GcsOut)> {
    let mut out = Vec::new();
    while let Some(r) = next.take() {
        let result = r.run();
        let mut o = core.finish_redesign(r, result);
        out.append(&mut o.out);
        next = o.redesign;
    }
    out
}

/// Sends one GCS request and insists it is accepted (a scenario that cannot arm is an error,
/// not a figure). A weight change is designed on the spot ([`run_redesigns`]).
fn gcs(core: &mut Core, now: Instant, req: GcsRequest, ack: Option<u16>) -> anyhow::Result<()> {
    let what = format!("{req:?}");
    let mut o = core.on_gcs(now, GCS, req, ack);
    let more = run_redesigns(core, o.redesign.take());
    o.out.extend(more);
    for (_, out) in &o.out {
        if let GcsOut::CommandAck { result, .. } = out
            && *result != CommandResult::Accepted
        {
            anyhow::bail!("scenario: {what} answered {result:?}");
        }
        if let GcsOut::StatusText { text, .. } = out
            && text.to_lowercase().contains("reject")
        {
            anyhow::bail!("scenario: {what}: {text}");
        }
    }
    Ok(())
}

/// Runs one scenario to its end.
pub fn run(base: &Config, s: &Scenario) -> anyhow::Result<Trace> {
    run_against(base, None, s)
}

/// [`run`] with the simulated vehicle taken from `vehicle` (its `[vehicle]` and `[sitl]`,
/// the scenario's scales on top) instead of `base`: a design flown against a vehicle it was
/// not made for (an identified model against the truth it was identified from).
pub fn run_against(base: &Config, vehicle: Option<&Config>, s: &Scenario) -> anyhow::Result<Trace> {
    let wall = Instant::now();
    let config = scenario_config(base, s);
    let simulated = vehicle.map(|v| scenario_config(v, s));
    let op = match s.gains {
        Gains::At(op) => Some(op),
        Gains::Scheduled | Gains::StillWater => None,
    };
    let mut core = Core::with_operating_point(config.clone(), &BTreeMap::new(), op.as_ref())?;
    let mut sim = holdfast_sitl::Simulator::new(
        simulated.as_ref().unwrap_or(&config),
        holdfast_sitl::SimOptions {
            seed: Some(s.seed),
            calm: s.calm,
            current_speed_mps: Some(s.current.0),
            current_dir_deg: Some(s.current.1),
        },
    )?;
    let tcm = config.vehicle.thrust_configuration();
    let n_thr = sim.thruster_count();
    let tau_max = {
        let dofs = &config.controller.dofs;
        let of = |d: crate::config::Dof| {
            dofs.iter()
                .position(|x| *x == d)
                .and_then(|i| config.controller.tau_max.get(i).copied())
                .unwrap_or(f64::NAN)
        };
        use crate::config::Dof;
        [of(Dof::X), of(Dof::Y), of(Dof::Yaw)]
    };
    let start = Instant::now();
    let periods = (s.duration_s / sim.period_s()).round() as u64;
    let mut controls = vec![0.0f64; n_thr];
    let mut rows = Vec::with_capacity(periods as usize + 1);
    let stats = LinkStats::default();
    let mut setpoint: Option<[f64; 3]> = None;
    for k in 0..=periods {
        let now = start + Duration::from_secs_f64(sim.time_s());
        let truth = sim.truth();
        let sample = sim.sample();
        let mut measured = None;
        if let Some(sample) = &sample {
            measured = Some([
                sample.position_ned_m[0],
                sample.position_ned_m[1],
                sample.yaw_rad,
            ]);
            let step = core.on_odometry(now, &odometry(sample));
            if let Some(c) = step.command {
                for (dst, src) in controls.iter_mut().zip(c.controls.iter().take(c.count)) {
                    *dst = f64::from(*src);
                }
            }
        }
        if k == 0 {
            // The ground station: law, arm, GUIDED, the setpoint (as tests/closed_loop.rs).
            gcs(
                &mut core,
                now,
                GcsRequest::ParamSet {
                    name: "CTRL_MODE".to_string(),
                    value: f32::from(s.mode.param_value()),
                },
                None,
            )?;
            gcs(&mut core, now, GcsRequest::Arm { force: false }, Some(400))?;
            gcs(&mut core, now, GcsRequest::SetMode(Mode::Guided), None)?;
            gcs(
                &mut core,
                now,
                GcsRequest::SetPositionTarget(Setpoint {
                    position_ned_m: [Some(s.setpoint[0]), Some(s.setpoint[1]), None],
                    yaw_rad: Some(s.setpoint[2]),
                }),
                None,
            )?;
            if core.control_mode() != s.mode {
                anyhow::bail!("scenario: CTRL_MODE {:?} not taken", s.mode);
            }
        }
        // Housekeeping every period (the daemon ticks at 10 Hz; ticking faster only makes the
        // estimate and target telemetry available at every row).
        let mut tick = core.tick(now, 0, &stats, 0);
        // The gain schedule's design, run at this step (the daemon runs it off the control
        // path and swaps it in a few samples later).
        for (_, o) in run_redesigns(&mut core, tick.redesign.take()) {
            if let GcsOut::StatusText { text, .. } = o {
                tracing::debug!("scenario t = {:.1} s: {text}", sim.time_s());
            }
        }
        if let Some(c) = tick.command {
            for (dst, src) in controls.iter_mut().zip(c.controls.iter().take(c.count)) {
                *dst = f64::from(*src);
            }
        }
        let mut estimate = None;
        for out in &tick.out {
            match out {
                GcsOut::Estimate(e) => {
                    estimate = Some([e.position_ned_m.x, e.position_ned_m.y, e.yaw_rad]);
                }
                GcsOut::Target(t) => {
                    if let ([Some(x), Some(y), _], Some(psi)) = (t.position_ned_m, t.yaw_rad) {
                        setpoint = Some([x, y, psi]);
                    }
                }
                _ => {}
            }
        }
        let f = DVector::from_column_slice(&truth.thrust_n);
        let tau = &tcm * &f;
        rows.push(Row {
            t_s: truth.t_s,
            truth: [
                truth.position_ned_m[0],
                truth.position_ned_m[1],
                truth.yaw_rad,
            ],
            measured,
            estimate,
            setpoint,
            tau: [tau[0], tau[1], tau[5]],
            thrust_abs_sum_n: truth.thrust_n.iter().map(|x| x.abs()).sum(),
            thruster_at_limit: truth.command.iter().any(|c| c.abs() >= 0.99),
        });
        if k < periods {
            sim.advance(&controls);
        }
    }
    Ok(Trace {
        scenario: s.clone(),
        rows,
        tau_max,
        wall_s: wall.elapsed().as_secs_f64(),
    })
}

/// Wraps an angle to (-pi, pi].
pub fn wrap(a: f64) -> f64 {
    let w =
        (a + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI;
    if w <= -std::f64::consts::PI {
        w + 2.0 * std::f64::consts::PI
    } else {
        w
    }
}

/// The trace as CSV (fixed 6 decimals: byte-for-byte reproducible). Empty fields where a
/// value does not exist yet (no estimate before the first sample).
pub fn csv(trace: &Trace) -> String {
    let mut s = String::with_capacity(trace.rows.len() * 200);
    s.push_str(
        "t_s,truth_x_m,truth_y_m,truth_psi_rad,meas_x_m,meas_y_m,meas_psi_rad,\
         est_x_m,est_y_m,est_psi_rad,sp_x_m,sp_y_m,sp_psi_rad,tau_x_n,tau_y_n,tau_n_nm,thrust_abs_sum_n,thruster_at_limit\n",
    );
    let opt = |s: &mut String, v: Option<[f64; 3]>| match v {
        Some([a, b, c]) => {
            let _ = write!(s, ",{a:.6},{b:.6},{c:.6}");
        }
        None => s.push_str(",,,"),
    };
    for r in &trace.rows {
        let _ = write!(
            s,
            "{:.3},{:.6},{:.6},{:.6}",
            r.t_s, r.truth[0], r.truth[1], r.truth[2]
        );
        opt(&mut s, r.measured);
        opt(&mut s, r.estimate);
        opt(&mut s, r.setpoint);
        let _ = writeln!(
            s,
            ",{:.6},{:.6},{:.6},{:.6},{}",
            r.tau[0],
            r.tau[1],
            r.tau[2],
            r.thrust_abs_sum_n,
            u8::from(r.thruster_at_limit)
        );
    }
    s
}

/// Station-keeping figures of one run. Errors are truth minus the commanded setpoint
/// (the target, not the reference model's trajectory).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Metrics {
    /// Mean error vector over the steady window, north and east, m (its norm is the offset).
    pub mean_error_m: [f64; 2],
    /// Mean heading error over the steady window, rad.
    pub mean_heading_error_rad: f64,
    /// sqrt(mean(dx^2 + dy^2)) over the steady window, m.
    pub rms_radial_m: f64,
    pub rms_heading_rad: f64,
    /// Largest radial error over the steady window, m (stability check).
    pub max_radial_m: f64,
    /// Largest |heading error| over the steady window, rad.
    pub max_heading_rad: f64,
    /// RMS radial error over the first and the second half of the steady window, m: a loop
    /// that is stable shows the same figure twice, a growing oscillation a larger second one.
    pub rms_radial_halves_m: [f64; 2],
    /// RMS of estimate minus truth (position, radial) over the steady window, m.
    pub rms_estimate_m: f64,
    pub rms_estimate_heading_rad: f64,
    /// First time after which the 1 s moving mean of the radial error stays below
    /// [`SETTLE_BAND_M`]; None if it never does.
    pub settling_s: Option<f64>,
    /// Largest excursion past the setpoint along the step direction, % of the step (None for
    /// a hold at the start pose).
    pub overshoot_pct: Option<f64>,
    /// Peak |X|, |Y| (the larger), N, and |N|, N m, over the whole run.
    pub peak_force_n: f64,
    pub peak_moment_nm: f64,
    /// RMS of sqrt(X^2 + Y^2), N, and of N, N m, over the steady window.
    pub rms_force_n: f64,
    pub rms_moment_nm: f64,
    /// Integral of sqrt(X^2 + Y^2) dt, N s, and of |N| dt, N m s, over the whole run.
    pub impulse_force_ns: f64,
    pub impulse_moment_nms: f64,
    /// Fraction of the run any generalized force sits at its limit (within 1 %).
    pub saturated_fraction: f64,
    /// Fraction of the steady window some thruster is commanded at its limit.
    pub thruster_limited_fraction: f64,
    /// Everything finite.
    pub finite: bool,
}

/// Settling band on the 1 s moving mean of the radial error, m.
pub const SETTLE_BAND_M: f64 = 0.1;

impl Metrics {
    pub fn offset_m(&self) -> f64 {
        self.mean_error_m[0].hypot(self.mean_error_m[1])
    }
}

/// Reduces a trace to its [`Metrics`].
pub fn metrics(trace: &Trace) -> Metrics {
    let s = &trace.scenario;
    let sp = s.setpoint;
    let rows = &trace.rows;
    let dt = rows
        .get(1)
        .zip(rows.first())
        .map(|(b, a)| b.t_s - a.t_s)
        .unwrap_or(0.02);
    let err = |r: &Row| {
        [
            r.truth[0] - sp[0],
            r.truth[1] - sp[1],
            wrap(r.truth[2] - sp[2]),
        ]
    };
    let mut m = Metrics {
        finite: true,
        ..Default::default()
    };
    let (mut n, mut se, mut sh, mut sx, mut sy, mut spsi) = (0usize, 0.0, 0.0, 0.0, 0.0, 0.0);
    let (mut ne, mut see, mut seh) = (0usize, 0.0, 0.0);
    let (mut sf, mut sm) = (0.0, 0.0);
    let mut sat = 0usize;
    let mut thr = 0usize;
    let mid_s = 0.5 * (s.steady_from_s + s.duration_s);
    let (mut nh, mut sh2) = ([0usize; 2], [0.0f64; 2]);
    for r in rows {
        let e = err(r);
        let fxy = r.tau[0].hypot(r.tau[1]);
        m.finite &= e.iter().chain(r.tau.iter()).all(|v| v.is_finite());
        m.peak_force_n = m.peak_force_n.max(r.tau[0].abs()).max(r.tau[1].abs());
        m.peak_moment_nm = m.peak_moment_nm.max(r.tau[2].abs());
        m.impulse_force_ns += fxy * dt;
        m.impulse_moment_nms += r.tau[2].abs() * dt;
        if r.tau
            .iter()
            .zip(trace.tau_max.iter())
            .any(|(t, l)| t.abs() >= 0.99 * l)
        {
            sat += 1;
        }
        if r.t_s >= s.steady_from_s {
            n += 1;
            let rad2 = e[0] * e[0] + e[1] * e[1];
            se += rad2;
            sh += e[2] * e[2];
            sx += e[0];
            sy += e[1];
            spsi += e[2];
            m.max_radial_m = m.max_radial_m.max(rad2.sqrt());
            m.max_heading_rad = m.max_heading_rad.max(e[2].abs());
            let half = usize::from(r.t_s >= mid_s);
            nh[half] += 1;
            sh2[half] += rad2;
            thr += usize::from(r.thruster_at_limit);
            sf += fxy * fxy;
            sm += r.tau[2] * r.tau[2];
            if let Some(est) = r.estimate {
                ne += 1;
                see += (est[0] - r.truth[0]).powi(2) + (est[1] - r.truth[1]).powi(2);
                seh += wrap(est[2] - r.truth[2]).powi(2);
            }
        }
    }
    let nf = n.max(1) as f64;
    m.mean_error_m = [sx / nf, sy / nf];
    m.mean_heading_error_rad = spsi / nf;
    m.rms_radial_m = (se / nf).sqrt();
    m.rms_heading_rad = (sh / nf).sqrt();
    m.rms_radial_halves_m = [0, 1].map(|i| (sh2[i] / nh[i].max(1) as f64).sqrt());
    m.rms_force_n = (sf / nf).sqrt();
    m.rms_moment_nm = (sm / nf).sqrt();
    let nef = ne.max(1) as f64;
    m.rms_estimate_m = (see / nef).sqrt();
    m.rms_estimate_heading_rad = (seh / nef).sqrt();
    m.saturated_fraction = sat as f64 / rows.len().max(1) as f64;
    m.thruster_limited_fraction = thr as f64 / nf;
    // Settling: 1 s moving mean of the radial error.
    let w = ((1.0 / dt).round() as usize).max(1);
    let radial: Vec<f64> = rows
        .iter()
        .map(|r| {
            let e = err(r);
            e[0].hypot(e[1])
        })
        .collect();
    let mut last_out: Option<usize> = None;
    let mut acc = 0.0;
    for i in 0..radial.len() {
        acc += radial[i];
        if i >= w {
            acc -= radial[i - w];
        }
        let mean = acc / (i + 1).min(w) as f64;
        if mean > SETTLE_BAND_M || i + 1 < w {
            last_out = Some(i);
        }
    }
    m.settling_s = match last_out {
        Some(i) if i + 1 >= radial.len() => None,
        Some(i) => Some(rows[i + 1].t_s),
        None => Some(0.0),
    };
    // Overshoot along the step from the start pose.
    if let Some(first) = rows.first() {
        let d = [sp[0] - first.truth[0], sp[1] - first.truth[1]];
        let len = d[0].hypot(d[1]);
        if len > 1e-6 {
            let u = [d[0] / len, d[1] / len];
            let past = rows
                .iter()
                .map(|r| (r.truth[0] - sp[0]) * u[0] + (r.truth[1] - sp[1]) * u[1])
                .fold(0.0f64, f64::max);
            m.overshoot_pct = Some(100.0 * past / len);
        }
    }
    m
}
