//! The control path on its own OS thread: vehicle input -> [`Core`] -> thruster command,
//! with no async runtime in between: the thread blocks in the vehicle link's receive and is
//! woken by the datagram itself. The server (`daemon::server`) keeps the ground stations,
//! the tick and the shutdown; both sides reach the core through [`LockedCore`], a mutex held
//! for one synchronous core call plus the vehicle send it produced, so commands from the two
//! sides reach the vehicle in the order the core made them.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Instant;

use tokio::sync::mpsc;

use super::core::Core;
use super::vehicle::{Idle, VehicleInput, VehicleRx, VehicleTx};
use crate::state::SavedMission;
use crate::types::GcsOut;

/// The core and whether the daemon is stopping, behind one mutex shared by the control
/// thread and the server.
pub struct LockedCore {
    state: Mutex<State>,
}

struct State {
    core: Core,
    /// Set once, under the lock, with the final zero command: nothing is sent after it.
    stopped: bool,
}

/// What is left to persist when the daemon stops: parameters and mission, if changed.
pub type Unsaved = (
    Option<std::collections::BTreeMap<String, f64>>,
    Option<SavedMission>,
);

impl LockedCore {
    pub fn new(core: Core) -> Arc<LockedCore> {
        Arc::new(LockedCore {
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
    /// thread sends nothing after it.
    pub fn stop(&self, vehicle: &VehicleTx) -> Unsaved {
        let mut s = self.lock();
        s.stopped = true;
        vehicle.send_command(&s.core.zero_command());
        (s.core.take_dirty_params(), s.core.take_dirty_mission())
    }

    fn lock(&self) -> MutexGuard<'_, State> {
        // A panic inside a core call would leave the control thread gone, which the server
        // reports and stops on; the data itself is still readable for the final zero command.
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// Starts the control thread. It ends when the daemon stops, when the server's receiver is
/// gone, or when the vehicle backend ends; in every case it drops `out`, which the server
/// sees as its channel closing.
pub fn spawn(
    core: Arc<LockedCore>,
    rx: VehicleRx,
    tx: VehicleTx,
    out: mpsc::Sender<Vec<GcsOut>>,
    dropped: Arc<AtomicU64>,
) -> std::io::Result<JoinHandle<()>> {
    std::thread::Builder::new()
        .name("holdfast-control".into())
        .spawn(move || {
            let samples = run(&core, rx, &tx, &out, &dropped);
            tracing::info!("control thread stopped: {samples} odometry samples answered");
        })
}

/// The loop; returns how many odometry samples it answered.
fn run(
    core: &LockedCore,
    mut rx: VehicleRx,
    tx: &VehicleTx,
    out: &mpsc::Sender<Vec<GcsOut>>,
    dropped: &AtomicU64,
) -> u64 {
    let mut samples = 0;
    loop {
        let input = match rx.recv() {
            Ok(input) => input,
            Err(Idle::Timeout) if core.lock().stopped || out.is_closed() => return samples,
            Err(Idle::Timeout) => continue,
            Err(Idle::Closed) => {
                tracing::error!("vehicle backend ended: no more odometry");
                return samples;
            }
        };
        let now = Instant::now();
        let texts = {
            let mut s = core.lock();
            if s.stopped {
                return samples;
            }
            match input {
                // Sent from inside the step, before its covariance update.
                VehicleInput::Odometry(o) => {
                    samples += 1;
                    s.core
                        .on_odometry_with(now, &o, |cmd| tx.send_command(cmd))
                        .out
                }
                VehicleInput::Event(e) => {
                    let step = s.core.on_vehicle_event(now, &e);
                    if let Some(cmd) = &step.command {
                        tx.send_command(cmd);
                    }
                    step.out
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
                tracing::warn!("{} telemetry messages dropped: server behind", lost.len());
            }
            Err(mpsc::error::TrySendError::Closed(_)) => return samples,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    fn locked() -> Arc<LockedCore> {
        let config = crate::config::Config::load(None).expect("built-in config");
        LockedCore::new(Core::new(config, &Default::default()).expect("core"))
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

    #[test]
    fn a_backend_that_ends_closes_the_servers_channel() {
        let (samples, rx, tx) = sim_halves(Duration::from_millis(10));
        let (out, mut texts) = mpsc::channel(4);
        let thread = spawn(locked(), rx, tx, out, Arc::new(AtomicU64::new(0))).expect("spawn");
        drop(samples);
        assert!(
            texts.blocking_recv().is_none(),
            "the server must see the control thread go"
        );
        thread.join().expect("no panic");
    }

    #[test]
    fn stop_sends_zero_thrust_and_ends_the_thread_within_a_poll() {
        let (_samples, rx, tx) = sim_halves(Duration::from_millis(10));
        let (out, _texts) = mpsc::channel(4);
        let core = locked();
        let thread = spawn(
            core.clone(),
            rx,
            tx.clone(),
            out,
            Arc::new(AtomicU64::new(0)),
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
