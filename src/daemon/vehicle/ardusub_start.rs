//! Start-up of `--backend ardusub`: waits for ArduSub's HEARTBEAT, checks that its parameters
//! are the ones the `[ardusub]` section was written for, and asks for the odometry halves at
//! the control rate. Each failure names what to change.

use std::time::{Duration, Instant};

use mavlink::dialects::common::MavMessage;

use super::ardusub::TRIES;
use super::mavlink::MavlinkRx;
use crate::config::ArduSub;
use crate::link::convert::ardusub::{self as wire, FromArduSub};

/// How long one parameter read or rate request waits for ArduSub's answer before asking again.
const ANSWER_WAIT: Duration = Duration::from_millis(1000);
/// MAVLink message ids of the odometry halves ArduSub streams.
const ATTITUDE_ID: u32 = 30;
const LOCAL_POSITION_NED_ID: u32 = 32;
/// MAV_CMD_SET_MESSAGE_INTERVAL.
const SET_MESSAGE_INTERVAL: u16 = 511;

/// Start-up: waits for ArduSub's HEARTBEAT, checks that its parameters are the ones the
/// `[ardusub]` section was written for, and asks for the odometry halves at `rate_hz`.
/// Each failure names what to change.
pub(super) fn handshake(
    rx: &mut MavlinkRx,
    cfg: &ArduSub,
    source: &str,
    rate_hz: f64,
    spec: &str,
) -> anyhow::Result<()> {
    let timeout = Duration::from_secs_f64(cfg.connect_timeout_s);
    let target = rx
        .wait_for(Instant::now() + timeout, |frame| {
            matches!(wire::from_ardusub(frame), FromArduSub::Heartbeat { .. })
                .then_some((frame.system_id, frame.component_id))
        })
        .ok_or_else(|| {
            anyhow::anyhow!(
                "--vehicle {spec}: no ArduSub HEARTBEAT (a submarine running ArduPilot) within {} s ({source}: ardusub.connect_timeout_s)",
                cfg.connect_timeout_s
            )
        })?;
    tracing::info!("ArduSub found: system {}, component {}", target.0, target.1);
    // ArduSub 4.7 names its pilot's id MAV_GCS_SYSID; earlier releases SYSID_MYGCS.
    let checks: [(&[&str], &str, Option<f64>); 4] = [
        (
            &["MAV_GCS_SYSID", "SYSID_MYGCS"],
            "gcs_sysid",
            Some(f64::from(cfg.gcs_sysid)),
        ),
        (&["JS_GAIN_DEFAULT"], "js_gain", Some(cfg.js_gain)),
        (&["JS_THR_GAIN"], "throttle_gain", Some(cfg.throttle_gain)),
        (
            &["FRAME_CONFIG"],
            "frame_config",
            cfg.frame_config.map(f64::from),
        ),
    ];
    for (names, key, want) in checks {
        let Some(want) = want else { continue };
        let (name, value) = read_param(rx, target, names).ok_or_else(|| {
            anyhow::anyhow!(
                "ArduSub did not report its parameter {} (checked against {source}: ardusub.{key})",
                names.join(" or ")
            )
        })?;
        if (f64::from(value) - want).abs() > 1e-3 {
            anyhow::bail!(
                "{source}: ardusub.{key} is {want} but ArduSub's {name} is {value}: make them equal (ArduSub reads {name} at boot)"
            );
        }
    }
    let interval_us = 1e6 / rate_hz;
    for id in [ATTITUDE_ID, LOCAL_POSITION_NED_ID] {
        let msg = wire::message_interval(target, id, interval_us as f32);
        let answer = ask(rx, &msg, |f| match f {
            FromArduSub::CommandAck {
                command: SET_MESSAGE_INTERVAL,
                accepted,
                result,
            } => Some((*accepted, result.clone())),
            _ => None,
        });
        match answer {
            Some((true, _)) => {}
            Some((false, result)) => anyhow::bail!(
                "ArduSub refused to stream message {id} at {rate_hz} Hz ({result}): lower controller.rate_hz in {source}"
            ),
            None => anyhow::bail!("ArduSub did not answer the request to stream message {id}"),
        }
    }
    tracing::info!("ArduSub checked: parameters match {source}, odometry at {rate_hz} Hz");
    Ok(())
}

/// The first of `names` ArduSub reports: its name and value.
fn read_param(rx: &mut MavlinkRx, target: (u8, u8), names: &[&str]) -> Option<(String, f32)> {
    for name in names {
        let got = ask(rx, &wire::param_request(target, name), |f| match f {
            FromArduSub::Param { name: n, value } if n == name => Some((n.clone(), *value)),
            _ => None,
        });
        if got.is_some() {
            return got;
        }
    }
    None
}

/// Sends `msg` up to `TRIES` times, each waiting [`ANSWER_WAIT`] for the answer `f` picks.
fn ask<T>(
    rx: &mut MavlinkRx,
    msg: &MavMessage,
    mut f: impl FnMut(&FromArduSub) -> Option<T>,
) -> Option<T> {
    for _ in 0..TRIES {
        rx.link().send(msg);
        let got = rx.wait_for(Instant::now() + ANSWER_WAIT, |frame| {
            f(&wire::from_ardusub(frame))
        });
        if got.is_some() {
            return got;
        }
    }
    None
}
