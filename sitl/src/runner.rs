//! The run loop around [`Simulator`] and [`Link`]: lockstep (wait for each sample's answer)
//! or free-running real time, pacing, the truth log, and the exit summary. Owns wall time only;
//! simulated time belongs to the simulator.

use std::fmt;
use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::link::{Command, Link};
use crate::sim::Simulator;
use crate::truth_log::TruthLog;

/// Longest single blocking wait, so a shutdown request is seen promptly.
const POLL: Duration = Duration::from_millis(50);
/// HEARTBEAT period in simulated seconds.
const HEARTBEAT_PERIOD_S: f64 = 1.0;

/// How to run.
#[derive(Debug, Clone, PartialEq)]
pub struct RunOptions {
    /// Wait for the answer to every sample (false: `--realtime`, free-running).
    pub lockstep: bool,
    /// Simulated seconds per wall second; 0 = as fast as possible.
    pub speed: f64,
    /// Stop after this many simulated seconds (None: until shutdown).
    pub duration_s: Option<f64>,
    /// Lockstep: wall time to wait for one answer.
    pub lockstep_timeout: Duration,
}

/// What a run did.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Summary {
    pub sim_time_s: f64,
    pub wall_time_s: f64,
    pub lockstep_misses: u64,
    pub samples_sent: u64,
    pub samples_dropped: u64,
    pub garbage_frames: u64,
    pub non_finite_commands: u64,
    /// Injected faults (`[sitl.faults]`).
    pub samples_duplicated: u64,
    pub samples_reordered: u64,
    pub samples_frozen: u64,
    pub samples_nan: u64,
    pub samples_jumped: u64,
}

impl Summary {
    /// Simulated over wall time.
    pub fn real_time_factor(&self) -> f64 {
        if self.wall_time_s > 0.0 {
            self.sim_time_s / self.wall_time_s
        } else {
            f64::INFINITY
        }
    }
}

impl fmt::Display for Summary {
    /// `key=value` lines, stable names (scripts and tests read them).
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "sim_time_s={:.6}", self.sim_time_s)?;
        writeln!(f, "wall_time_s={:.6}", self.wall_time_s)?;
        writeln!(f, "real_time_factor={:.1}", self.real_time_factor())?;
        writeln!(f, "lockstep_misses={}", self.lockstep_misses)?;
        writeln!(f, "samples_sent={}", self.samples_sent)?;
        writeln!(f, "samples_dropped={}", self.samples_dropped)?;
        writeln!(f, "garbage_frames={}", self.garbage_frames)?;
        writeln!(f, "non_finite_commands={}", self.non_finite_commands)?;
        writeln!(f, "samples_duplicated={}", self.samples_duplicated)?;
        writeln!(f, "samples_reordered={}", self.samples_reordered)?;
        writeln!(f, "samples_frozen={}", self.samples_frozen)?;
        writeln!(f, "samples_nan={}", self.samples_nan)?;
        write!(f, "samples_jumped={}", self.samples_jumped)
    }
}

/// Why a run stopped early.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("UDP link: {0}")]
    Link(#[from] std::io::Error),
    #[error("truth log: {0}")]
    Truth(std::io::Error),
}

fn to_controls(c: &Command, n: usize) -> Vec<f64> {
    c.controls.iter().take(n).map(|&x| f64::from(x)).collect()
}

/// Runs until `opts.duration_s` of simulated time or until `shutdown` is set.
pub fn run<W: Write>(
    sim: &mut Simulator,
    link: &mut Link,
    opts: &RunOptions,
    mut truth: Option<&mut TruthLog<W>>,
    shutdown: &AtomicBool,
) -> Result<Summary, RunError> {
    let n = sim.thruster_count();
    let period = sim.period_s();
    let total_periods = opts
        .duration_s
        .map(|d| (d / period - 1e-9).ceil().max(0.0) as u64);
    let mut summary = Summary::default();
    let mut controls = vec![0.0; n];
    let mut inbox: Vec<Command> = Vec::new();
    let mut warned = false;
    let mut next_heartbeat_s = 0.0;

    // udpin (tcpin) in lockstep: nobody to talk to until the autopilot speaks (connects).
    if opts.lockstep {
        while !link.ready() && !shutdown.load(Ordering::Relaxed) {
            inbox.clear();
            link.recv(Some(POLL), &mut inbox)?;
        }
    }
    let start = Instant::now();
    let start_sim_s = sim.time_s();
    loop {
        if shutdown.load(Ordering::Relaxed) {
            break;
        }
        if total_periods.is_some_and(|t| sim.stats().periods >= t) {
            break;
        }
        if sim.time_s() + 1e-9 >= next_heartbeat_s {
            link.send_heartbeat()?;
            next_heartbeat_s += HEARTBEAT_PERIOD_S;
        }
        let deliveries = sim.deliveries();
        if let Some(sample) = deliveries.first().copied() {
            // Not sent (no udpin peer yet, or refused): nothing to wait for. Extra deliveries
            // (injected duplicates, stale re-sends) follow the sample; its answer is awaited.
            let mut sent = false;
            for (i, d) in deliveries.iter().enumerate() {
                let ok = link.send_odometry(d)?;
                sent |= ok && i == 0;
                summary.samples_sent += u64::from(ok);
            }
            if opts.lockstep && sent {
                match wait_answer(
                    link,
                    sample.time_usec,
                    opts.lockstep_timeout,
                    &mut inbox,
                    shutdown,
                )? {
                    Some(c) => controls = to_controls(&c, n),
                    None if shutdown.load(Ordering::Relaxed) => break,
                    None => {
                        summary.lockstep_misses += 1;
                        if !warned {
                            warned = true;
                            tracing::warn!(
                                time_usec = sample.time_usec,
                                timeout_s = opts.lockstep_timeout.as_secs_f64(),
                                "no SET_ACTUATOR_CONTROL_TARGET answered this ODOMETRY in time; keeping the last command (warned once, misses counted)"
                            );
                        }
                    }
                }
            }
        }
        if !opts.lockstep {
            inbox.clear();
            while link.recv(None, &mut inbox)? {}
            if let Some(c) = inbox.last() {
                controls = to_controls(c, n);
            }
        }
        sim.set_command(&controls);
        if let Some(t) = truth.as_deref_mut() {
            t.write(&sim.truth()).map_err(RunError::Truth)?;
        }
        sim.step_period();
        if opts.speed > 0.0 {
            let due = Duration::from_secs_f64((sim.time_s() - start_sim_s) / opts.speed);
            let now = start.elapsed();
            if due > now {
                std::thread::sleep(due - now);
            }
        }
    }
    if let Some(t) = truth {
        t.write(&sim.truth()).map_err(RunError::Truth)?;
        t.flush().map_err(RunError::Truth)?;
    }
    let stats = sim.stats();
    summary.sim_time_s = sim.time_s() - start_sim_s;
    summary.wall_time_s = start.elapsed().as_secs_f64();
    summary.samples_dropped = stats.dropped;
    summary.non_finite_commands = stats.non_finite_commands;
    summary.samples_duplicated = stats.faults.duplicated;
    summary.samples_reordered = stats.faults.reordered;
    summary.samples_frozen = stats.faults.frozen;
    summary.samples_nan = stats.faults.nan;
    summary.samples_jumped = stats.faults.jumped;
    summary.garbage_frames = link.stats.garbage;
    Ok(summary)
}

/// Waits for the command stamped `time_usec`; others are stale and ignored. None on timeout
/// or shutdown.
fn wait_answer(
    link: &mut Link,
    time_usec: u64,
    timeout: Duration,
    inbox: &mut Vec<Command>,
    shutdown: &AtomicBool,
) -> std::io::Result<Option<Command>> {
    let deadline = Instant::now() + timeout;
    loop {
        let now = Instant::now();
        if now >= deadline || shutdown.load(Ordering::Relaxed) {
            return Ok(None);
        }
        inbox.clear();
        link.recv(Some((deadline - now).min(POLL)), inbox)?;
        if let Some(c) = inbox.iter().rev().find(|c| c.time_usec == time_usec) {
            return Ok(Some(*c));
        }
    }
}
