//! The vehicle side behind one small interface: odometry in, thruster commands out. The loop
//! sees only [`VehicleInput`] from a [`VehicleRx`] (blocking, owned by the control thread:
//! `daemon::control_thread`) and sends through a [`VehicleTx`] (shared, usable from any
//! thread).
//!
//! | module | backend |
//! | --- | --- |
//! | [`mavlink`] | a vehicle over UDP, TCP or a serial line: ODOMETRY (or LOCAL_POSITION_NED + ATTITUDE) in; SET_ACTUATOR_CONTROL_TARGET out, or with `--backend ardusub` MANUAL_CONTROL |
//! | [`ardusub`] | holdfast as ArduSub's pilot: the modes it asks for and what it does when ArduSub goes its own way (its start-up checks: `ardusub_start`) |
//! | [`sim`] | the built-in simulator in-process on its own thread, paced in real time |

pub mod ardusub;
mod ardusub_start;
pub mod mavlink;
pub mod sim;

use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

pub(crate) use sim::from_sim;

use crate::config::Config;
use crate::link::LinkStats;
use crate::types::{Odometry, ThrusterCommand, VehicleEvent, VehicleStatus};

/// Link id the daemon writes into signatures on the vehicle link; GCS endpoint `i` uses `i + 1`.
pub const VEHICLE_LINK_ID: u8 = 0;

/// What flies the vehicle at the other end of `--vehicle URL`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Backend {
    /// holdfast's own contract: per-thruster SET_ACTUATOR_CONTROL_TARGET (`holdfast-sitl`,
    /// or a vehicle that drives its thrusters from it).
    #[default]
    Holdfast,
    /// ArduSub, steered as its pilot through MANUAL_CONTROL (config section `[ardusub]`).
    #[value(name = "ardusub")]
    ArduSub,
}

/// What the vehicle side delivers.
#[derive(Debug, Clone)]
pub enum VehicleInput {
    /// A sample to fuse and answer.
    Odometry(Odometry),
    /// A sample that cannot be fused (non-finite field, bad frame id...). It still gets its
    /// answer when its `time_usec` is known.
    Refused {
        time_usec: Option<u64>,
        reason: String,
    },
    /// What the vehicle's own autopilot reported or did.
    Event(VehicleEvent),
}

/// Builds both halves for `--vehicle URL|sim`; `poll` bounds how long
/// [`VehicleRx::recv`] blocks, so its thread notices a stop request.
pub fn open(
    spec: &str,
    backend: Backend,
    config: &Config,
    tlog: Option<Arc<crate::link::tlog::Tlog>>,
    signing: Option<Arc<crate::link::signing::Signing>>,
    poll: Duration,
) -> anyhow::Result<(VehicleRx, VehicleTx)> {
    if spec == "sim" {
        if backend == Backend::ArduSub {
            anyhow::bail!(
                "--backend ardusub needs --vehicle URL of an ArduSub vehicle (e.g. tcp:127.0.0.1:5760), not sim"
            );
        }
        let (rx, tx) = sim::start_sim(config)?;
        return Ok((VehicleRx::Sim { samples: rx, poll }, tx));
    }
    let (rx, link) = mavlink::open(spec, backend, config, tlog, signing, poll)?;
    Ok((VehicleRx::Mavlink(Box::new(rx)), VehicleTx::Mavlink(link)))
}

/// The receiving half, owned by the control thread.
pub enum VehicleRx {
    Mavlink(Box<mavlink::MavlinkRx>),
    Sim {
        samples: Receiver<Odometry>,
        poll: Duration,
    },
}

/// Why [`VehicleRx::recv`] returned without an input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Idle {
    /// Nothing within the poll period; ask again.
    Timeout,
    /// The backend ended (the simulator thread is gone): nothing more will come.
    Closed,
}

impl VehicleRx {
    /// The next input, waiting at most the poll period.
    pub fn recv(&mut self) -> Result<VehicleInput, Idle> {
        match self {
            VehicleRx::Mavlink(v) => v.recv().ok_or(Idle::Timeout),
            VehicleRx::Sim { samples, poll } => match samples.recv_timeout(*poll) {
                Ok(o) => Ok(VehicleInput::Odometry(o)),
                Err(RecvTimeoutError::Timeout) => Err(Idle::Timeout),
                Err(RecvTimeoutError::Disconnected) => Err(Idle::Closed),
            },
        }
    }
}

/// The sending half: thruster commands and heartbeats, from the control thread and from the
/// server alike.
#[derive(Clone)]
pub enum VehicleTx {
    Mavlink(Arc<mavlink::MavlinkLink>),
    Sim(Arc<Mutex<Vec<f64>>>),
}

impl VehicleTx {
    /// Human-readable description for the start-up log.
    pub fn describe(&self) -> String {
        match self {
            VehicleTx::Mavlink(v) => v.describe(),
            VehicleTx::Sim(_) => "built-in simulator (real time)".to_string(),
        }
    }

    /// Sends one thruster command (to whoever sent the last odometry, addressed to its ids).
    pub fn send_command(&self, cmd: &ThrusterCommand) {
        match self {
            VehicleTx::Mavlink(v) => v.send_command(cmd),
            VehicleTx::Sim(latest) => {
                let mut held = lock(latest);
                let n = held.len().min(cmd.controls.len());
                for (h, c) in held.iter_mut().zip(&cmd.controls[..n]) {
                    *h = f64::from(*c);
                }
            }
        }
    }

    /// HEARTBEAT on the vehicle link (every endpoint gets one at 1 Hz).
    pub fn send_heartbeat(&self, status: &VehicleStatus) {
        if let VehicleTx::Mavlink(v) = self {
            v.send_heartbeat(status);
        }
    }

    /// Follows holdfast's armed state and mode on a vehicle with its own autopilot (ArduSub);
    /// call at every tick.
    pub fn sync(&self, now: Instant, status: &VehicleStatus) {
        if let VehicleTx::Mavlink(v) = self {
            v.sync(now, status);
        }
    }

    /// holdfast is stopping: hands the vehicle's own autopilot a safe state (ArduSub: ALT_HOLD,
    /// neutral sticks). Blocks a fraction of a second so the frames leave.
    pub fn release(&self) {
        if let VehicleTx::Mavlink(v) = self {
            v.release();
        }
    }

    /// Receive counters of the vehicle link (zero for the simulator).
    pub fn stats(&self) -> LinkStats {
        match self {
            VehicleTx::Mavlink(v) => v.stats(),
            VehicleTx::Sim(_) => LinkStats::default(),
        }
    }
}

/// A lock whose data is valid whatever a panicking holder was doing (plain values, each
/// written whole).
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}
