//! holdfast-sitl: a nonlinear 6-DOF underwater vehicle (Fossen 2021; paper eq. 1-2) with
//! thrusters, ocean current, disturbances and an odometry sensor, usable in-process
//! ([`Simulator`]) or over MAVLink 2 / UDP (the `holdfast-sitl` binary). It is the test oracle
//! of holdfast and never depends on the daemon.
//!
//! # Layout
//! - [`dynamics`]: pure 6-DOF truth model: kinematics J(η), M_RB, C_RB, M_A, C_A, damping,
//!   restoring, RK4.
//! - [`thrusters`]: command -> thrust (deadband, saturation, lag) -> τ = T f.
//! - [`environment`]: current (NED) and held white-noise disturbance (body).
//! - [`sensors`]: odometry sampling with noise, dropout, latency.
//! - [`faults`]: injected duplicates, reordering, frozen stream, NaN, position jump (`[sitl.faults]`).
//! - [`sim`]: [`Simulator`], the synchronous API that owns simulated time.
//! - [`truth_log`]: ground-truth CSV.
//! - [`link`]: MAVLink 2 over a UDP socket or a byte stream ([`stream`]: TCP, a serial line).
//! - [`runner`]: lockstep and real-time loops, pacing, summary.

pub mod dynamics;
pub mod environment;
pub mod faults;
pub mod link;
pub mod runner;
pub mod sensors;
pub mod sim;
pub mod stream;
pub mod thrusters;
pub mod truth_log;

pub use sensors::SensorSample;
pub use sim::{SimError, SimOptions, SimStats, Simulator, TruthState};
pub use truth_log::TruthLog;
