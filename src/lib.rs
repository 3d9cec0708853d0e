//! holdfast: an integral LQG station-keeping autopilot for underwater vehicles, over MAVLink 2.
//!
//! The method is the paper "Motion Control of Intelligent Underwater Robot Using Integral LQG
//! Control" (eq. 3-4 model, eq. 9-11 Kalman filter, eq. 12 integral augmentation, eq. 13-15
//! cost, Riccati equation and gains).
//!
//! # Layout
//! Data flows one way: `link -> daemon -> {estimator, control, allocation, supervisor} -> design -> model`.
//!
//! | module | responsibility |
//! |---|---|
//! | [`config`] | the TOML schema (re-exported from `holdfast-config`), validated once |
//! | [`model`] | nominal linear model (eq. 3-4) of the controlled DOFs from M and D |
//! | [`design`] | CARE/DARE, LQR/LQE, ZOH, Van Loan, Lyapunov, predicted RMS; `for_config`: the design of a config |
//! | [`params`] | the one table of runtime parameters (name, unit, range, effect, config path) behind the TOML defaults and MAVLink PARAM_* |
//! | [`report`] | the human-readable and JSON renderings of a design |
//! | [`estimator`] | the running discrete Kalman filter: predict, update, innovation gate |
//! | [`control`] | integral LQG law, plain LQG and PID baselines, anti-windup, reference model |
//! | [`allocation`] | generalized force -> normalized thruster commands, saturation flags |
//! | [`supervisor`] | arming, modes and failsafes: a pure state machine |
//! | [`schedule`] | gain scheduling on the estimated current: the filtered operating point and when to re-design (pure) |
//! | [`identify`] | least-squares fit of mass, damping and bias per DOF from a recorded run; the live run's excitation; the identified config's text (pure) |
//! | [`identify_cmd`] | `holdfast identify --tlog` or `--vehicle`: read a log or fly the excitation, fit, write the identified configuration |
//! | [`mission`] | mission store, mission protocol (upload/download/clear/set current) and AUTO executor: a pure state machine |
//! | [`state`] | atomic persistence in `--state-dir` |
//! | [`types`] | domain types shared by the link and the core (SI units, NED/body frames; no MAVLink) |
//! | [`link`] | UDP endpoints, peer table, MAVLink codec; `link::convert` is the only place MAVLink types meet domain types |
//! | [`daemon`] | composition root: the synchronous core step and the async tasks around it |
//! | [`scenario`] | headless lockstep runs of `daemon::core::Core` against the SITL in one process (paper sec. 4.1/4.2) |
//! | [`evidence`] | Monte Carlo, sweeps, figures and tables behind `holdfast scenario evidence` |
//!
//! The math core (`model`, `design`, `estimator`, `control`, `allocation`, `supervisor`, `mission`, `schedule`, `identify`) has no
//! tokio, no sockets and no clock: time is an input.

pub use holdfast_config as config;

pub mod allocation;
pub mod control;
pub mod daemon;
pub mod design;
pub mod estimator;
pub mod evidence;
pub mod identify;
pub mod identify_cmd;
pub mod link;
pub mod mission;
pub mod model;
pub mod params;
pub mod report;
pub mod scenario;
pub mod schedule;
pub mod state;
pub mod supervisor;
pub mod types;
