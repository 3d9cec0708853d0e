//! The gain schedule through the daemon's own receive path: the SITL vehicle in a current,
//! its ODOMETRY as datagrams on the vehicle link, arming and POSHOLD as datagrams on the GCS
//! link (`daemon::dispatch`), the 10 Hz tick, and the designs it asks for run as the server
//! runs them (here synchronously, as soon as asked).

#[path = "support/pipeline.rs"]
mod pipeline;

use std::collections::BTreeMap;

use holdfast::config::Config;
use holdfast::daemon::core::{Core, Redesign};
use holdfast::types::{GcsOut, Mode, Severity};
use mavlink::dialects::common::{COMMAND_LONG_DATA, MavCmd, MavMessage};
use mavlink::{MavHeader, MavlinkVersion};
use pipeline::Harness;

fn frame(msg: &MavMessage, system_id: u8, component_id: u8, sequence: u8) -> Vec<u8> {
    let header = MavHeader {
        system_id: system_id.into(),
        component_id,
        sequence,
    };
    let mut buf = Vec::new();
    mavlink::write_versioned_msg(&mut buf, MavlinkVersion::V2, header, msg).expect("encode");
    buf
}

/// COMMAND_LONG from the ground station to the autopilot.
fn command(command: MavCmd, param1: f32, param2: f32) -> Vec<u8> {
    let msg = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        target_system: 1,
        target_component: 1,
        command,
        param1,
        param2,
        ..Default::default()
    });
    frame(&msg, 255, 190, 0)
}

fn named_floats(t: &holdfast::daemon::core::TickOut, name: &str) -> Option<f32> {
    t.out.iter().find_map(|o| match o {
        GcsOut::NamedFloat { name: n, value, .. } if *n == name => Some(*value),
        _ => None,
    })
}

#[test]
fn a_current_makes_the_daemon_design_at_the_operating_point_and_swap_it_in() {
    let mut config = Config::builtin_default().expect("built-in config");
    // Quicker than the defaults so the test is short in simulated time.
    config.schedule.filter_time_constant_s = 5.0;
    config.schedule.min_interval_s = 5.0;
    let core = Core::new(config.clone(), &BTreeMap::new()).expect("core");
    let mut sim = holdfast_sitl::Simulator::new(
        &config,
        holdfast_sitl::SimOptions {
            seed: Some(3),
            calm: false,
            current_speed_mps: Some(0.5),
            current_dir_deg: Some(45.0),
        },
    )
    .expect("simulator");
    let mut h = Harness::new(core);
    let period_ms = (sim.period_s() * 1000.0).round() as u64;
    let mut controls = vec![0.0f64; sim.thruster_count()];
    let mut asked = Vec::new();
    let mut swapped = Vec::new();
    let mut op_telemetry = Vec::new();
    let mut seq = 0u8;
    let total_s = 150.0;
    let periods = (total_s / sim.period_s()).round() as u64;
    for k in 0..=periods {
        if let Some(s) = sim.sample() {
            seq = seq.wrapping_add(1);
            let msg = MavMessage::ODOMETRY(holdfast_sitl::link::odometry(&s));
            h.vehicle_datagram(&frame(&msg, 1, 197, seq));
            if let Some(c) = h.last_command.take() {
                for (dst, src) in controls.iter_mut().zip(c.controls.iter().take(c.count)) {
                    *dst = f64::from(*src);
                }
            }
        }
        if k == 10 {
            h.gcs_datagram(&command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0));
            // CUSTOM_MODE_ENABLED and the ArduSub mode number.
            let poshold = Mode::PosHold.custom_mode() as f32;
            h.gcs_datagram(&command(MavCmd::MAV_CMD_DO_SET_MODE, 1.0, poshold));
        }
        if k % 5 == 0 {
            // The 10 Hz tick; a design it asks for runs now (the server: on a blocking
            // thread, swapped in when done).
            let t = h.tick();
            if let Some(op) = named_floats(&t, "OP_SPD") {
                op_telemetry.push(op);
            }
            if let Some(r) = h.redesigns.first() {
                if let Redesign::OperatingPoint { op, .. } = r {
                    asked.push(*op);
                }
                let said = h.finish_redesigns();
                swapped.extend(said.into_iter().filter_map(|m| match m {
                    GcsOut::StatusText { severity, text } => Some((severity, text)),
                    _ => None,
                }));
            }
        }
        h.advance(period_ms);
        sim.advance(&controls);
    }
    assert!(h.core.control_mode() == holdfast::config::ControlMode::Ilqg);
    assert!(
        !asked.is_empty(),
        "the current never led to a design request"
    );
    let first = asked[0];
    assert!(
        first.current_speed_mps > config.schedule.flow_threshold_mps,
        "asked below the threshold: {first:?}"
    );
    // The estimate of a 0.5 m/s current toward 45 deg: the last design is near it.
    let last = *asked.last().expect("asked");
    let dir_deg = last.current_toward_rad.to_degrees();
    assert!(
        (last.current_speed_mps - 0.5).abs() < 0.1 && (dir_deg - 45.0).abs() < 15.0,
        "last operating point {last:?} ({dir_deg:.0} deg)"
    );
    // Each swap said so, and no more designs than the minimum interval allows.
    let infos: Vec<_> = swapped
        .iter()
        .filter(|(s, t)| *s == Severity::Info && t.starts_with("design at current"))
        .collect();
    assert_eq!(infos.len(), asked.len(), "{swapped:?}");
    assert!(
        asked.len() as f64 <= total_s / config.schedule.min_interval_s,
        "{} designs in {total_s} s",
        asked.len()
    );
    // The running design's operating point is in the telemetry.
    let op_now = *op_telemetry.last().expect("OP_SPD sent");
    assert!(
        (f64::from(op_now) - last.current_speed_mps).abs() < 1e-3,
        "OP_SPD {op_now} vs {last:?}"
    );
    // And the vehicle kept station through the swaps.
    let truth = sim.truth();
    let off = truth.position_ned_m[0].hypot(truth.position_ned_m[1]);
    assert!(off < 0.3, "{off} m off station after the swaps");
}
