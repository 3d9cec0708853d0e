//! The control path on its own OS thread: vehicle input -> [`Core`] -> thruster command,
//! with no async runtime in between. A thread parked in a blocking receive is woken by the
//! datagram itself; the runtime's `epoll_wait` on an idle vCPU cost tens of microseconds per
//! sample (docs/benchmarks.md, "Latency"). The async shell keeps the ground stations, the
//! tick and the shutdown; both sides reach the core through [`Shared`], a mutex held only for
//! one synchronous core call plus the vehicle send it produced, so commands from the two
//! sides reach the vehicle in the order the core made them.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Instant;

use tokio::sync::mpsc;

use super::core::Core;
use super::vehicle::{Idle, VehicleInput, VehicleRx, VehicleTx};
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
    mut rx: VehicleRx,
    tx: VehicleTx,
    out: mpsc::Sender<Vec<GcsOut>>,
    dropped: Arc<AtomicU64>,
) -> std::io::Result<JoinHandle<()>> {
    std::thread::Builder::new()
        .name("holdfast-control".into())
        .spawn(move || {
            loop {
                let input = match rx.recv() {
                    Ok(input) => input,
                    Err(Idle::Timeout) if shared.lock().stopped || out.is_closed() => return,
                    Err(Idle::Timeout) => continue,
                    Err(Idle::Closed) => {
                        tracing::error!("vehicle backend ended: no more odometry");
                        return;
                    }
                };
                let now = Instant::now();
                let texts = {
                    let mut s = shared.lock();
                    if s.stopped {
                        return;
                    }
                    match input {
                        // Sent from inside the step, before its after-command work.
                        VehicleInput::Odometry(o) => {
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
        })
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

    #[test]
    fn a_backend_that_ends_closes_the_shells_channel() {
        let (samples, rx, tx) = sim_halves(Duration::from_millis(10));
        let (out, mut texts) = mpsc::channel(4);
        let thread = spawn(shared(), rx, tx, out, Arc::new(AtomicU64::new(0))).expect("spawn");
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
