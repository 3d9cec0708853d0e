//! Composition root: [`core::Core`] is the synchronous, deterministic autopilot step
//! (estimator -> control -> allocation, supervisor, parameters); [`control_thread`] runs the
//! vehicle side of it (odometry in -> core -> command out) on its own OS thread with a
//! blocking socket; [`server`] is the async side for the ground stations, the tick and the
//! shutdown, each GCS datagram going through [`dispatch`] (and its signing through
//! [`signing`]); [`vehicle`] is the one small interface to the vehicle side (MAVLink ODOMETRY
//! in / SET_ACTUATOR_CONTROL_TARGET out, or the in-process simulator), so other backends can
//! be added without touching the loop.
//!
//! Dependencies point one way: `server` -> `control_thread`, `dispatch`, `signing` ->
//! `vehicle`, `core`; neither `vehicle` nor `core` knows the others.

pub mod control_thread;
pub mod core;
pub mod dispatch;
pub mod gcs_link;
pub mod server;
pub mod signing;
pub mod vehicle;

use std::path::PathBuf;

use crate::config::Config;

/// What `holdfast run` was asked to do.
#[derive(Debug, Clone)]
pub struct Options {
    /// GCS link URLs (`udpin:`, `udpout:`, `tcp:`, `tcpin:`, `serial:`).
    pub gcs: Vec<String>,
    /// Vehicle link URL (any form the GCS links take) or `sim`.
    pub vehicle: String,
    /// What flies the vehicle at `vehicle`: holdfast's own contract or ArduSub.
    pub backend: vehicle::Backend,
    /// `--state-dir`; `None` = the per-user default.
    pub state_dir: Option<PathBuf>,
    /// `--signing-key`.
    pub signing_key: Option<PathBuf>,
    /// `--tlog`: telemetry log of every frame in and out.
    pub tlog: Option<PathBuf>,
    /// Record only the vehicle link in `tlog` (identification's record: holdfast's own
    /// telemetry to the ground stations would share ArduSub's system id there).
    pub tlog_vehicle_only: bool,
    /// `holdfast identify --vehicle`: arm, run this excitation, stop when it has ended.
    pub excitation: Option<crate::identify::excite::Excitation>,
}

/// Runs the daemon until SIGINT/SIGTERM. Errors are start-up errors (bad URL, port in use,
/// design failure, unreadable state), reported by `main` with exit code 2.
pub fn run(config: Config, options: Options) -> anyhow::Result<()> {
    run_until_end(config, options).map(|_| ())
}

/// [`run`], returning when `options.excitation` has ended too (with its outcome).
pub fn run_until_end(
    config: Config,
    options: Options,
) -> anyhow::Result<Option<core::ExcitationOutcome>> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    runtime.block_on(server::run(config, options))
}
