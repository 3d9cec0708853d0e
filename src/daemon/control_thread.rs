//! The control path on its own OS thread: vehicle input -> [`Core`] -> thruster command,
//! with no async runtime in between. A thread parked in a blocking receive is woken by the
//! datagram itself; the runtime's `epoll_wait` on an idle vCPU cost tens of microseconds per
//! sample (docs/benchmarks.md, "Latency"). The async shell keeps the ground stations, the
//! tick and the shutdown; both sides reach the core through [`Shared`], a mutex held only for
//! one synchronous core call plus the vehicle send it produced (or, for a rehearsal, for the
//! copy of the core), so commands from the two sides reach the vehicle in the order the core
//! made them.
//!
//! On a steady odometry stream the thread also *rehearses* each sample shortly before it is
//! due ([`Cadence`], `link.rehearsal_lead_ms`): the last sample again, one period later, is
//! decoded, stepped through a copy of the core and encoded, with nothing sent, logged or kept.
//! After 20 ms idle a cloud vCPU's caches hold none of the path (30-40 us cold against ~2 us
//! warm, docs/benchmarks.md "Latency"); the rehearsal brings code and data back so the real
//! sample is answered sooner.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use tokio::sync::mpsc;

use super::core::Core;
use super::vehicle::{Idle, VehicleInput, VehicleRx, VehicleTx, rehearse_command};
use crate::types::GcsOut;

/// The core and whether the daemon is stopping, behind one lock.
pub struct Shared {
    state: Mutex<State>,
}

struct State {
    core: Core,
    /// Set once, under the lock, with the final zero command: nothing is sent after it.
    stopped: bool,
}

impl Shared {
    pub fn new(core: Core) -> Arc<Shared> {
        Arc::new(Shared {
            state: Mutex::new(State {
                core,
                stopped: false,
            }),
        })
    }

    /// Runs one synchronous call on the core (send what it produced for the vehicle inside
    /// `f`, so the order holds).
    pub fn with<R>(&self, f: impl FnOnce(&mut Core) -> R) -> R {
        f(&mut self.lock().core)
    }

    /// Marks the daemon stopped and sends the zero command, both under the lock: the control
    /// thread sends nothing after it. Returns what is left to persist.
    pub fn stop(
        &self,
        vehicle: &VehicleTx,
    ) -> (
        Option<std::collections::BTreeMap<String, f64>>,
        Option<crate::state::SavedMission>,
    ) {
        let mut s = self.lock();
        s.stopped = true;
        vehicle.send_command(&s.core.zero_command());
        (s.core.take_dirty_params(), s.core.take_dirty_mission())
    }

    /// A copy of the core, for a rehearsal.
    fn copy(&self) -> Core {
        self.lock().core.clone()
    }

    fn lock(&self) -> MutexGuard<'_, State> {
        // A panic inside a core call would leave the control thread gone, which the shell
        // reports and stops on; the data itself is still readable for the final zero command.
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// Starts the control thread. It ends when the daemon stops, when the shell's receiver is
/// gone, or when the vehicle backend ends; in every case it drops `out`, which the shell
/// sees as its channel closing.
pub fn spawn(
    shared: Arc<Shared>,
    rx: VehicleRx,
    tx: VehicleTx,
    out: mpsc::Sender<Vec<GcsOut>>,
    dropped: Arc<AtomicU64>,
    rehearsal_lead: Duration,
) -> std::io::Result<JoinHandle<()>> {
    std::thread::Builder::new()
        .name("holdfast-control".into())
        .spawn(move || {
            let mut counts = Counts::default();
            run(
                &shared,
                rx,
                &tx,
                &out,
                &dropped,
                rehearsal_lead,
                &mut counts,
            );
            tracing::info!(
                "control thread stopped: {} odometry samples answered, {} rehearsals run",
                counts.samples,
                counts.rehearsals
            );
        })
}

/// What the control thread did, for its exit line.
#[derive(Debug, Default)]
struct Counts {
    samples: u64,
    rehearsals: u64,
}

fn run(
    shared: &Shared,
    mut rx: VehicleRx,
    tx: &VehicleTx,
    out: &mpsc::Sender<Vec<GcsOut>>,
    dropped: &AtomicU64,
    rehearsal_lead: Duration,
    counts: &mut Counts,
) {
    let mut cadence = Cadence::new(rehearsal_lead);
    loop {
        let due = cadence.rehearsal_due();
        let input = match rx.recv(due) {
            Ok(input) => input,
            Err(Idle::Timeout) if due.is_some_and(|d| Instant::now() >= d) => {
                cadence.rehearsed();
                if shared.lock().stopped || out.is_closed() {
                    return;
                }
                if let Some(o) = rx.rehearsal_odometry() {
                    rehearse(shared.copy(), o, cadence.period());
                    counts.rehearsals += 1;
                }
                continue;
            }
            Err(Idle::Timeout) if shared.lock().stopped || out.is_closed() => return,
            Err(Idle::Timeout) => continue,
            Err(Idle::Closed) => {
                tracing::error!("vehicle backend ended: no more odometry");
                return;
            }
        };
        let now = Instant::now();
        if matches!(input, VehicleInput::Odometry(_)) {
            cadence.arrived(now);
        }
        let texts = {
            let mut s = shared.lock();
            if s.stopped {
                return;
            }
            match input {
                // Sent from inside the step, before its after-command work.
                VehicleInput::Odometry(o) => {
                    counts.samples += 1;
                    s.core
                        .on_odometry_with(now, &o, |cmd| tx.send_command(cmd))
                        .out
                }
                VehicleInput::Refused { time_usec, reason } => {
                    let step = s.core.on_refused(now, time_usec, &reason);
                    if let Some(cmd) = &step.command {
                        tx.send_command(cmd);
                    }
                    step.out
                }
            }
        };
        if texts.is_empty() {
            continue;
        }
        match out.try_send(texts) {
            Ok(()) => {}
            Err(mpsc::error::TrySendError::Full(lost)) => {
                dropped.fetch_add(lost.len() as u64, Ordering::Relaxed);
                tracing::warn!("{} telemetry messages dropped: shell behind", lost.len());
            }
            Err(mpsc::error::TrySendError::Closed(_)) => return,
        }
    }
}

/// Runs the last odometry sample `o` again, `period` later, through `core`, a copy of the
/// real one (taken under the lock, which reads the real state into cache): step and encode
/// as the real sample will, with nothing sent, logged or kept. The decode is the caller's
/// ([`VehicleRx::rehearsal_odometry`]).
pub fn rehearse(mut core: Core, mut o: crate::types::Odometry, period: Duration) {
    o.time_usec = o
        .time_usec
        .saturating_add(u64::try_from(period.as_micros()).unwrap_or(u64::MAX));
    let now = Instant::now();
    tracing::dispatcher::with_default(&tracing::Dispatch::none(), || {
        let step = core.on_odometry_with(now, &o, |cmd| {
            std::hint::black_box(rehearse_command(cmd));
        });
        std::hint::black_box(step);
    });
}

/// When the next odometry sample is due, from the arrival times of the last ones. The first
/// interval sets the period; the stream is steady after [`Cadence::STEADY`] more in a row,
/// each within one lead of the running period (a mean weighted 1/8 to the newest); a
/// rehearsal is then due one lead before the next sample, once per sample, when the period
/// is at least four leads (a faster stream keeps the path warm by itself).
#[derive(Debug, Clone)]
pub struct Cadence {
    lead: Duration,
    last: Option<Instant>,
    period: Duration,
    steady: u32,
    rehearsed: bool,
}

impl Cadence {
    /// Intervals in a row within tolerance before rehearsals start.
    pub const STEADY: u32 = 4;

    /// `lead` zero: never due.
    pub fn new(lead: Duration) -> Cadence {
        Cadence {
            lead,
            last: None,
            period: Duration::ZERO,
            steady: 0,
            rehearsed: false,
        }
    }

    /// A sample arrived at `now`.
    pub fn arrived(&mut self, now: Instant) {
        if let Some(last) = self.last {
            let dt = now.saturating_duration_since(last);
            // Within a lead: a sample that comes early still finds the rehearsal done (it
            // takes ~0.1 ms), one that comes late finds the path at most two leads cold.
            if self.period.abs_diff(dt) <= self.lead {
                self.steady = self.steady.saturating_add(1);
                // A running mean that follows a slow drift of the sender's clock.
                self.period = (self.period * 7 + dt) / 8;
            } else {
                self.steady = 0;
                self.period = dt;
            }
        }
        self.last = Some(now);
        self.rehearsed = false;
    }

    /// When to rehearse the next sample, if the stream is steady and not yet rehearsed.
    pub fn rehearsal_due(&self) -> Option<Instant> {
        let steady = self.steady >= Self::STEADY && self.period >= self.lead * 4;
        match self.last {
            Some(last) if steady && !self.rehearsed && !self.lead.is_zero() => {
                Some(last + self.period - self.lead)
            }
            _ => None,
        }
    }

    /// The rehearsal for the coming sample is done (or given up).
    pub fn rehearsed(&mut self) {
        self.rehearsed = true;
    }

    /// The running period between samples.
    pub fn period(&self) -> Duration {
        self.period
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    fn shared() -> Arc<Shared> {
        let config = crate::config::Config::load(None).expect("built-in config");
        Shared::new(Core::new(config, &Default::default()).expect("core"))
    }

    fn sim_halves(
        poll: Duration,
    ) -> (
        std::sync::mpsc::SyncSender<crate::types::Odometry>,
        VehicleRx,
        VehicleTx,
    ) {
        let (tx, rx) = std::sync::mpsc::sync_channel(4);
        let held = Arc::new(Mutex::new(vec![0.5; 4]));
        (
            tx,
            VehicleRx::Sim { samples: rx, poll },
            VehicleTx::Sim(held),
        )
    }

    fn at(t0: Instant, ms: f64) -> Instant {
        t0 + Duration::from_secs_f64(ms / 1e3)
    }

    #[test]
    fn a_steady_stream_is_rehearsed_once_a_sample_one_lead_before_it() {
        let t0 = Instant::now();
        let mut c = Cadence::new(Duration::from_millis(1));
        // The first interval sets the period; STEADY more within tolerance make it steady.
        for k in 0..=Cadence::STEADY + 1 {
            assert_eq!(c.rehearsal_due(), None, "not steady yet after {k} samples");
            c.arrived(at(t0, 20.0 * f64::from(k)));
        }
        let last = 20.0 * f64::from(Cadence::STEADY + 1);
        assert_eq!(c.rehearsal_due(), Some(at(t0, last + 19.0)));
        c.rehearsed();
        assert_eq!(c.rehearsal_due(), None, "once per sample");
        // 0.4 ms late is within the lead: still steady, the period follows a little.
        c.arrived(at(t0, last + 20.4));
        let due = c.rehearsal_due().expect("still steady");
        assert_eq!(c.period(), Duration::from_secs_f64(0.020_05));
        assert_eq!(due, at(t0, last + 20.4 + 20.05 - 1.0));
    }

    #[test]
    fn an_irregular_fast_or_disabled_stream_is_not_rehearsed() {
        let t0 = Instant::now();
        let feed = |lead_ms: u64, times_ms: &[f64]| {
            let mut c = Cadence::new(Duration::from_millis(lead_ms));
            for &t in times_ms {
                c.arrived(at(t0, t));
            }
            c.rehearsal_due()
        };
        let steady: Vec<f64> = (0..10).map(|k| 20.0 * f64::from(k)).collect();
        assert!(feed(1, &steady).is_some());
        assert_eq!(feed(0, &steady), None, "lead 0 disables");
        // One interval 1.2 ms off (beyond the lead) starts the count again; 0.9 ms does not.
        let mut jittered = steady.clone();
        jittered.push(180.0 + 19.1);
        assert!(feed(1, &jittered).is_some());
        jittered.push(199.1 + 21.2);
        assert_eq!(feed(1, &jittered), None);
        // 250 Hz is under four leads of 1 ms: such a stream keeps the path warm itself.
        let fast: Vec<f64> = (0..20).map(|k| 3.0 * f64::from(k)).collect();
        assert_eq!(feed(1, &fast), None);
        assert!(feed(1, &(0..20).map(|k| 4.0 * f64::from(k)).collect::<Vec<_>>()).is_some());
    }

    /// Odometry of a vehicle drifting slowly, deterministic.
    fn sample(k: u64) -> crate::types::Odometry {
        let t = k as f64 * 0.02;
        crate::types::Odometry {
            time_usec: 1_000_000 + k * 20_000,
            position_ned_m: nalgebra::Vector3::new(0.3 * t.sin(), 0.1 * t, 0.02 * t.cos()),
            roll_rad: 0.0,
            pitch_rad: 0.0,
            yaw_rad: 0.5 * (0.7 * t).sin(),
            velocity_body_mps: nalgebra::Vector3::new(0.01, -0.02, 0.0),
            rates_body_radps: nalgebra::Vector3::new(0.0, 0.0, 0.01 * t.cos()),
            position_variance_m2: None,
            yaw_variance_rad2: None,
            velocity_variance: None,
        }
    }

    #[test]
    fn a_rehearsal_leaves_no_trace_on_the_core() {
        use crate::daemon::core::Sender;
        use crate::types::{GcsRequest, Mode};
        let (real, twin) = (shared(), shared());
        let gcs = Sender {
            system: 255,
            component: 190,
        };
        let t0 = Instant::now();
        let period = Duration::from_millis(20);
        let mut rehearsed = 0;
        for k in 0..400u64 {
            let now = t0 + period * (k as u32);
            if k == 50 {
                for s in [&real, &twin] {
                    s.with(|c| {
                        let _ = c.on_gcs(now, gcs, GcsRequest::Arm { force: false }, Some(400));
                        let _ = c.on_gcs(now, gcs, GcsRequest::SetMode(Mode::PosHold), Some(176));
                    });
                }
            }
            if k > 0 {
                // Before each sample: the last one again, one period later, as the thread does.
                rehearse(real.copy(), sample(k - 1), period);
                rehearsed += 1;
            }
            let o = sample(k);
            let a = real.with(|c| c.on_odometry_with(now, &o, |_| {}));
            let b = twin.with(|c| c.on_odometry_with(now, &o, |_| {}));
            assert_eq!(a.command, b.command, "sample {k}: the command");
            assert_eq!(a.out, b.out, "sample {k}: the telemetry");
            assert!(a.command.is_some());
        }
        assert_eq!(rehearsed, 399);
        // The law ran armed (a rehearsal of a disarmed core would prove little).
        let armed = sample(399);
        let cmd = twin
            .with(|c| c.on_odometry_with(t0 + period * 400, &armed, |_| {}))
            .command
            .expect("a command");
        assert!(cmd.controls.iter().any(|&u| u != 0.0), "{cmd:?}");
    }

    #[test]
    fn a_backend_that_ends_closes_the_shells_channel() {
        let (samples, rx, tx) = sim_halves(Duration::from_millis(10));
        let (out, mut texts) = mpsc::channel(4);
        let thread = spawn(
            shared(),
            rx,
            tx,
            out,
            Arc::new(AtomicU64::new(0)),
            Duration::from_millis(1),
        )
        .expect("spawn");
        drop(samples);
        assert!(
            texts.blocking_recv().is_none(),
            "the shell must see the control thread go"
        );
        thread.join().expect("no panic");
    }

    #[test]
    fn stop_sends_zero_thrust_and_ends_the_thread_within_a_poll() {
        let (_samples, rx, tx) = sim_halves(Duration::from_millis(10));
        let (out, _texts) = mpsc::channel(4);
        let core = shared();
        let thread = spawn(
            core.clone(),
            rx,
            tx.clone(),
            out,
            Arc::new(AtomicU64::new(0)),
            Duration::from_millis(1),
        )
        .expect("spawn");
        core.stop(&tx);
        let VehicleTx::Sim(held) = &tx else {
            unreachable!("built as Sim above")
        };
        assert!(
            held.lock().expect("lock").iter().all(|&c| c == 0.0),
            "the stop command is all zero"
        );
        thread.join().expect("the thread ends by itself after stop");
    }
}
