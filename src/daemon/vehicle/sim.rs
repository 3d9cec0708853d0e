//! The built-in simulator backend: the SITL library in-process on its own thread, paced in
//! real time.

use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use nalgebra::Vector3;

use super::{VehicleTx, lock};
use crate::config::Config;
use crate::types::Odometry;

/// Samples the simulator thread may queue ahead of the control thread.
const SIM_QUEUE: usize = 64;

/// Starts the simulator thread: it advances one sensor period per wall-clock period and
/// queues the samples; the latest command applies over the next period (a zero-order hold,
/// as on a real vehicle). The thread ends when the receiver is dropped.
pub(super) fn start_sim(config: &Config) -> anyhow::Result<(Receiver<Odometry>, VehicleTx)> {
    let sim = holdfast_sitl::Simulator::new(config, holdfast_sitl::SimOptions::default())
        .map_err(|e| anyhow::anyhow!("built-in simulator: {e}"))?;
    let latest = Arc::new(Mutex::new(vec![0.0; config.vehicle.thrusters.len()]));
    let (tx, rx) = std::sync::mpsc::sync_channel(SIM_QUEUE);
    let held = latest.clone();
    std::thread::Builder::new()
        .name("holdfast-sim".into())
        .spawn(move || sim_thread(sim, tx, &held))
        .map_err(|e| anyhow::anyhow!("built-in simulator: cannot start its thread: {e}"))?;
    Ok((rx, VehicleTx::Sim(latest)))
}

fn sim_thread(
    mut sim: holdfast_sitl::Simulator,
    samples: SyncSender<Odometry>,
    held: &Mutex<Vec<f64>>,
) {
    let period = Duration::from_secs_f64(sim.period_s());
    let mut next = Instant::now();
    loop {
        next += period;
        let now = Instant::now();
        match next.checked_duration_since(now) {
            Some(wait) => std::thread::sleep(wait),
            // Late (a suspended process, a loaded machine): no burst to catch up.
            None => next = now,
        }
        let controls = lock(held).clone();
        sim.advance(&controls);
        if let Some(s) = sim.sample() {
            match samples.try_send(from_sim(&s)) {
                Ok(()) => {}
                // The control thread is behind: this sample is dropped, as a real sensor
                // link would, and the estimator predicts through the gap.
                Err(TrySendError::Full(_)) => {
                    tracing::debug!("built-in simulator: sample dropped, queue full")
                }
                Err(TrySendError::Disconnected(_)) => return,
            }
        }
    }
}

/// The simulator's sample as the domain's odometry (the in-process twin of
/// `link::convert::odometry_from`); also used by the headless scenario runner.
pub(crate) fn from_sim(s: &holdfast_sitl::SensorSample) -> Odometry {
    // A variance of 0 (a --calm run) means "no noise added", not "infinitely precise".
    let positive = |v: f64| (v > 0.0).then_some(v);
    Odometry {
        time_usec: s.time_usec,
        position_ned_m: Vector3::from(s.position_ned_m),
        roll_rad: s.roll_rad,
        pitch_rad: s.pitch_rad,
        yaw_rad: s.yaw_rad,
        velocity_body_mps: Vector3::from(s.velocity_body_mps),
        rates_body_radps: Vector3::from(s.rates_body_radps),
        position_variance_m2: positive(s.position_var_m2).map(Vector3::repeat),
        yaw_variance_rad2: positive(s.yaw_var_rad2),
        velocity_variance: positive(s.velocity_var_m2ps2).map(Vector3::repeat),
    }
}
