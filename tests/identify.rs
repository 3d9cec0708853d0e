//! `holdfast identify --tlog`: the fit from a log, end to end through the real binary. A log
//! written here from a known surge model (ODOMETRY in, the allocation's commands out, in the
//! telemetry-log format) is identified back to that model and the configuration written; a log
//! the daemon itself recorded of a vehicle at rest, and logs without odometry or thrust, junk
//! and a missing file are refused with exit 2 and nothing written.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::Duration;

use common::{ChildGuard, free_udp_port, holdfast_bin, sitl_bin, temp_dir};
use holdfast::allocation::Allocator;
use holdfast::config::Config;
use holdfast::link::Encoder;
use holdfast::link::convert::set_actuator_control_target;
use holdfast::types::ThrusterCommand;
use mavlink::dialects::common::{
    ATTITUDE_DATA, HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA, MANUAL_CONTROL_DATA, MavEstimatorType,
    MavFrame, MavMessage, ODOMETRY_DATA,
};

const BLUEROV: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/config/bluerov2-heavy.toml");

fn identify(args: &[&std::ffi::OsStr]) -> Output {
    Command::new(holdfast_bin())
        .arg("identify")
        .args(args)
        .output()
        .expect("holdfast identify runs")
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn entry(log: &mut Vec<u8>, t_us: u64, frame: &[u8]) {
    log.extend_from_slice(&t_us.to_be_bytes());
    log.extend_from_slice(frame);
}

fn odometry(time_usec: u64, u_mps: f64) -> MavMessage {
    MavMessage::ODOMETRY(ODOMETRY_DATA {
        time_usec,
        q: [1.0, 0.0, 0.0, 0.0],
        vx: u_mps as f32,
        pose_covariance: [f32::NAN; 21],
        velocity_covariance: [f32::NAN; 21],
        frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
        child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
        estimator_type: MavEstimatorType::MAV_ESTIMATOR_TYPE_NAIVE,
        ..Default::default()
    })
}

/// 300 s at 50 Hz of surge alone, m u_dot = X - d1 u - d2 |u| u with the configuration's own
/// values, X a series of steps of several sizes through the configuration's allocation and
/// its thrusters' lag;
/// velocity noise 0.01 m/s (a fixed pseudo-random sequence).
fn surge_log(config: &Config) -> Vec<u8> {
    let v = &config.vehicle;
    let m = v.m_rb()[(0, 0)] + v.added_mass[0];
    let (d1, d2) = (v.damping_linear[0], v.damping_quadratic[0]);
    let alloc = Allocator::new(v, &config.controller.dofs).expect("allocator");
    let (mut vehicle, mut daemon) = (Encoder::new(1, 197), Encoder::autopilot());
    let steps_n = [10.0, -10.0, 25.0, -25.0, 5.0, -40.0, 40.0, 0.0, 15.0, -5.0];
    let (dt_s, mut u, mut noise) = (0.02, 0.0f64, 0x2545_f491_4f6c_dd1du64);
    let mut log = Vec::new();
    let mut x_n = 0.0;
    let tcm = v.thrust_configuration();
    let mut thrust_n = vec![0.0; v.thrusters.len()];
    for k in 0..15_000u64 {
        let t_us = 1_000_000 + k * 20_000;
        noise ^= noise << 13;
        noise ^= noise >> 7;
        noise ^= noise << 17;
        let n = ((noise >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 0.02 * 12f64.sqrt();
        entry(&mut log, t_us, &vehicle.encode(&odometry(t_us, u + n)));
        if k % 100 == 0 {
            x_n = steps_n[(k / 100) as usize % steps_n.len()];
        }
        let mut tau = nalgebra::DVector::zeros(config.controller.dofs.len());
        tau[0] = x_n;
        let a = alloc.allocate(&tau);
        let mut controls = [0.0f32; 8];
        for (c, v) in controls.iter_mut().zip(&a.commands) {
            *c = *v as f32;
        }
        let cmd = ThrusterCommand {
            time_usec: t_us,
            controls,
            count: a.commands.len(),
        };
        let msg = set_actuator_control_target(&cmd, 1, 197).expect("finite");
        entry(&mut log, t_us + 500, &daemon.encode(&msg));
        // The command holds until the next sample; each thruster's force follows it with its
        // first-order lag, as holdfast-sitl's do (RK4, 10 substeps).
        let target_n: Vec<f64> = a
            .commands
            .iter()
            .zip(&v.thrusters)
            .map(|(c, th)| {
                c * if *c >= 0.0 {
                    th.max_forward_n
                } else {
                    th.max_reverse_n
                }
            })
            .collect();
        let h = dt_s / 10.0;
        for _ in 0..10 {
            for ((f, c), th) in thrust_n.iter_mut().zip(&target_n).zip(&v.thrusters) {
                *f = c + (*f - c) * (-h / th.time_constant_s).exp();
            }
            let x: f64 = (0..thrust_n.len()).map(|j| tcm[(0, j)] * thrust_n[j]).sum();
            let f = |u: f64| (x - d1 * u - d2 * u.abs() * u) / m;
            let k1 = f(u);
            let k2 = f(u + 0.5 * h * k1);
            let k3 = f(u + 0.5 * h * k2);
            let k4 = f(u + h * k3);
            u += h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
        }
    }
    log
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).expect("write");
    p
}

#[test]
fn a_logged_surge_is_identified_and_written_as_a_configuration() {
    let dir = temp_dir("identify-surge");
    let config = Config::load(Some(Path::new(BLUEROV))).expect("config");
    let log = write(&dir, "surge.tlog", &surge_log(&config));
    let out = dir.join("identified.toml");
    let surge_x = || {
        identify(&[
            "--tlog".as_ref(),
            log.as_os_str(),
            "--config".as_ref(),
            BLUEROV.as_ref(),
            "--dofs".as_ref(),
            "x".as_ref(),
            "--out".as_ref(),
            out.as_os_str(),
        ])
    };
    let o = surge_x();
    let t = text(&o);
    eprintln!("{t}");
    assert!(o.status.success(), "{t}");
    assert!(
        t.contains("Gains per DOF"),
        "the identified design is printed: {t}"
    );
    let got = Config::load(Some(&out)).expect("the written configuration loads");
    let (v, w) = (&config.vehicle, &got.vehicle);
    let rel = |a: f64, b: f64| (a - b).abs() / b.abs();
    let m = |veh: &holdfast::config::Vehicle| veh.m_rb()[(0, 0)] + veh.added_mass[0];
    assert!(rel(m(w), m(v)) < 0.02, "mass {} against {}", m(w), m(v));
    assert!(
        rel(w.damping_quadratic[0], v.damping_quadratic[0]) < 0.03,
        "d_quad {} against {}",
        w.damping_quadratic[0],
        v.damping_quadratic[0]
    );
    assert!(
        rel(w.damping_linear[0], v.damping_linear[0]) < 0.10,
        "d_lin {} against {}",
        w.damping_linear[0],
        v.damping_linear[0]
    );
    // The DOFs not fitted keep the base values.
    assert_eq!(w.damping_quadratic[1], v.damping_quadratic[1]);
    assert_eq!(w.added_mass[5], v.added_mass[5]);
    // An existing --out is not replaced without --force.
    let again = surge_x();
    assert_eq!(again.status.code(), Some(2), "{}", text(&again));
    assert!(text(&again).contains("--force"), "{}", text(&again));
}

/// Runs `holdfast identify` on `log` expecting exit 2 with `needle` in the message and no
/// file at --out.
fn refused(dir: &Path, log: &Path, config: &str, needle: &str) {
    let out = dir.join("never.toml");
    let o = identify(&[
        "--tlog".as_ref(),
        log.as_os_str(),
        "--config".as_ref(),
        config.as_ref(),
        "--out".as_ref(),
        out.as_os_str(),
    ]);
    let t = text(&o);
    assert_eq!(o.status.code(), Some(2), "{t}");
    assert!(t.contains(needle), "expected {needle:?} in: {t}");
    assert!(!out.exists(), "nothing is written: {t}");
}

#[test]
fn logs_without_odometry_or_thrust_junk_and_missing_files_are_refused() {
    let dir = temp_dir("identify-refusals");
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/config/default.toml");
    let mut e = Encoder::autopilot();
    let hb = e.encode(&MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()));
    let mut log = Vec::new();
    entry(&mut log, 1, &hb);
    let heartbeats = write(&dir, "heartbeats.tlog", &log);
    refused(&dir, &heartbeats, config, "no odometry from the vehicle");
    let mut log = Vec::new();
    entry(&mut log, 1, &Encoder::new(1, 197).encode(&odometry(1, 0.0)));
    let no_thrust = write(&dir, "odometry-only.tlog", &log);
    refused(&dir, &no_thrust, config, "no SET_ACTUATOR_CONTROL_TARGET");
    let junk = write(&dir, "junk.tlog", &[0x55; 64]);
    refused(&dir, &junk, config, "not a telemetry-log entry");
    refused(&dir, &dir.join("absent.tlog"), config, "absent.tlog");
    refused(&dir, &heartbeats, "/nonexistent/base.toml", "base.toml");
    // An ArduSub log: its sticks need the [ardusub] map; holdfast's own telemetry beside
    // ArduSub's odometry (both system 1) cannot be told apart.
    let mut ardusub = Encoder::new(1, 1);
    let mut log = Vec::new();
    for k in 0..3u32 {
        let t_ms = 1000 + 40 * k;
        let lpn = MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms: t_ms,
            ..Default::default()
        });
        let att = MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: t_ms,
            ..Default::default()
        });
        entry(&mut log, u64::from(t_ms), &ardusub.encode(&lpn));
        entry(&mut log, u64::from(t_ms), &ardusub.encode(&att));
        let sticks = MavMessage::MANUAL_CONTROL(MANUAL_CONTROL_DATA {
            target: 1,
            z: 500,
            ..Default::default()
        });
        entry(
            &mut log,
            u64::from(t_ms),
            &Encoder::new(255, 190).encode(&sticks),
        );
    }
    let sticks_only = write(&dir, "ardusub.tlog", &log);
    refused(&dir, &sticks_only, config, "[ardusub] section");
    entry(&mut log, 2000, &hb);
    let mixed = write(&dir, "ardusub-and-holdfast.tlog", &log);
    let ardusub_config = concat!(env!("CARGO_MANIFEST_DIR"), "/config/ardusub-sitl.toml");
    refused(&dir, &mixed, ardusub_config, "cannot be told apart");
    let o = identify(&[
        "--tlog".as_ref(),
        heartbeats.as_os_str(),
        "--config".as_ref(),
        config.as_ref(),
        "--dofs".as_ref(),
        "x,sideways".as_ref(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(
        text(&o).contains("unknown DOF \"sideways\""),
        "{}",
        text(&o)
    );
}

#[test]
fn a_daemon_log_of_a_vehicle_at_rest_is_refused_for_too_little_excitation() {
    let dir = temp_dir("identify-rest");
    let port = free_udp_port();
    let log = dir.join("rest.tlog");
    let gcs_port = free_udp_port();
    let mut daemon = ChildGuard::spawn(
        "holdfast",
        common::daemon_command_on(
            &format!("udpin:127.0.0.1:{port}"),
            &format!("udpout:127.0.0.1:{gcs_port}"),
            &dir,
            &["--tlog".as_ref(), log.as_os_str()],
        ),
    );
    let mut sitl = Command::new(sitl_bin());
    sitl.arg("--autopilot")
        .arg(format!("udpout:127.0.0.1:{port}"))
        .arg("--duration")
        .arg("120");
    let mut sitl = ChildGuard::spawn("holdfast-sitl", sitl);
    let status = sitl.wait(Duration::from_secs(60));
    assert!(status.success(), "the simulator ran its 120 s");
    daemon.terminate();
    daemon.wait(Duration::from_secs(10));
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/config/default.toml");
    refused(&dir, &log, config, "velocity never exceeded");
}
