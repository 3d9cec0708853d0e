//! The whole link: the real `holdfast` daemon and the real `holdfast-sitl` vehicle on
//! ephemeral loopback ports, with this test playing the ground station over MAVLink.
//! Assertions are on the SITL's ground-truth file, in simulated time.
//!
//! Paper sec. 4.1 (a step with white noise, no current) and sec. 4.2 (0.5 m/s current, 45 deg
//! off broadside: plain LQG stops off target, integral LQG does not), heading across +-180
//! deg, odometry loss -> SURFACE, model mismatch, and a current near the bow or stern (the
//! gain schedule designs at the estimated operating point).

mod common;

use std::process::Command;
use std::time::Duration;

use common::*;
use mavlink::dialects::common::*;

/// Simulated seconds per wall second; high enough to be quick, low enough that the
/// ground station's commands land within a fraction of a simulated second.
const SPEED: &str = "25";

struct Scenario<'a> {
    tag: &'a str,
    /// Replacements applied to config/default.toml (written to a temp file).
    config_edits: &'a [(&'a str, &'a str)],
    ctrl_mode: Option<f32>,
    current: Option<(f64, f64)>,
    setpoint: (f32, f32, f32),
    duration_s: f64,
    seed: u64,
}

struct Outcome {
    rows: Vec<TruthRow>,
    /// Simulated time at which the setpoint was sent.
    t_setpoint_s: f64,
}

fn run(s: &Scenario) -> Outcome {
    let dir = temp_dir(s.tag);
    let config = config_file(&dir, s.config_edits);
    let truth = dir.join("truth.csv");
    let vport = free_udp_port();
    let mut gcs = Gcs::new();

    let _daemon = start_daemon(
        &mut gcs,
        vport,
        &dir,
        &["--config".as_ref(), config.as_os_str()],
    );

    let mut sitl_cmd = Command::new(sitl_bin());
    sitl_cmd
        .arg("--autopilot")
        .arg(format!("udpout:127.0.0.1:{vport}"))
        .arg("--config")
        .arg(&config)
        .arg("--speed")
        .arg(SPEED)
        .arg("--seed")
        .arg(s.seed.to_string())
        .arg("--duration")
        .arg(s.duration_s.to_string())
        .arg("--truth")
        .arg(&truth)
        .env("RUST_LOG", "warn");
    if let Some((speed, dir_deg)) = s.current {
        sitl_cmd
            .arg("--current-speed")
            .arg(speed.to_string())
            .arg("--current-dir")
            .arg(dir_deg.to_string());
    }
    let mut sitl = ChildGuard::spawn("holdfast-sitl", sitl_cmd);

    gcs.wait_estimate(Duration::from_secs(20));
    if let Some(mode) = s.ctrl_mode {
        let got = gcs.param_set("CTRL_MODE", mode);
        assert_eq!(got, mode, "CTRL_MODE not taken");
    }
    assert_eq!(gcs.arm(), MavResult::MAV_RESULT_ACCEPTED, "arm");
    assert_eq!(gcs.set_mode(4), MavResult::MAV_RESULT_ACCEPTED, "GUIDED");
    gcs.drain_for(Duration::from_millis(150));
    let t_setpoint_s = f64::from(gcs.last_time_boot_ms) / 1000.0;
    let (x, y, yaw) = s.setpoint;
    gcs.setpoint(x, y, yaw);

    // Keep reading so the daemon's telemetry does not pile up, until the SITL finishes.
    let wall_budget = Duration::from_secs_f64(s.duration_s / 25.0 * 4.0 + 60.0);
    gcs.drain_until_exit(&mut sitl, wall_budget);
    Outcome {
        rows: read_truth(&truth),
        t_setpoint_s,
    }
}

#[test]
fn paper_sec41_step_with_noise_settles_without_overshoot() {
    let o = run(&Scenario {
        tag: "sec41",
        config_edits: &[],
        ctrl_mode: None,
        current: None,
        setpoint: (1.0, 1.0, 0.5),
        duration_s: 150.0,
        seed: 41,
    });
    let t0 = o.t_setpoint_s;
    let (mean, rms, _) = offset_stats(&o.rows, 1.0, 1.0, t0 + 90.0, t0 + 140.0);
    assert!(
        mean < 0.03,
        "mean offset after settling: want < 0.03 m, got {mean:.4} m"
    );
    assert!(
        rms < 0.12,
        "RMS radial error after settling: want < 0.12 m, got {rms:.4} m"
    );
    // The reference model shapes the step: no overshoot beyond the noise.
    let peak_x = o
        .rows
        .iter()
        .filter(|r| r.t_s > t0)
        .map(|r| r.x_m)
        .fold(f64::MIN, f64::max);
    assert!(
        peak_x < 1.15,
        "x overshoot: want peak < 1.15 m, got {peak_x:.3} m"
    );
    let last = o
        .rows
        .iter()
        .filter(|r| r.t_s > t0 + 90.0)
        .collect::<Vec<_>>();
    let yaw_mean = last.iter().map(|r| r.yaw_rad).sum::<f64>() / last.len() as f64;
    assert!(
        (yaw_mean - 0.5).abs() < 0.03,
        "heading after settling: want 0.5, got {yaw_mean:.4}"
    );
}

#[test]
fn paper_sec42_current_plain_lqg_off_target_integral_lqg_holds() {
    // 0.5 m/s toward 45 deg with the vehicle heading north: 45 deg off broadside.
    let ilqg = run(&Scenario {
        tag: "sec42-ilqg",
        config_edits: &[],
        ctrl_mode: Some(2.0),
        current: Some((0.5, 45.0)),
        setpoint: (0.0, 0.0, 0.0),
        duration_s: 300.0,
        seed: 42,
    });
    let lqg = run(&Scenario {
        tag: "sec42-lqg",
        config_edits: &[],
        ctrl_mode: Some(1.0),
        current: Some((0.5, 45.0)),
        setpoint: (0.0, 0.0, 0.0),
        duration_s: 300.0,
        seed: 42,
    });
    let end = 300.0;
    let (mean_i, rms_i, _) = offset_stats(&ilqg.rows, 0.0, 0.0, end - 100.0, end);
    let (mean_l, _, _) = offset_stats(&lqg.rows, 0.0, 0.0, end - 100.0, end);
    assert!(
        mean_i < 0.03,
        "integral LQG steady offset: want < 3 cm, got {mean_i:.4} m"
    );
    assert!(
        rms_i < 0.12,
        "integral LQG RMS: want < 0.12 m, got {rms_i:.4} m"
    );
    assert!(
        mean_l > 0.3,
        "plain LQG must stop visibly off target: want > 0.3 m, got {mean_l:.4} m"
    );
    assert!(
        mean_l > 10.0 * mean_i,
        "plain {mean_l:.4} m vs integral {mean_i:.4} m"
    );
}

/// RMS of the wrapped heading error against `target_rad` over `[from_s, to_s]`, rad.
fn heading_rms(rows: &[TruthRow], target_rad: f64, from_s: f64, to_s: f64) -> f64 {
    use std::f64::consts::PI;
    let errs: Vec<f64> = rows
        .iter()
        .filter(|r| r.t_s >= from_s && r.t_s <= to_s)
        .map(|r| (r.yaw_rad - target_rad + PI).rem_euclid(2.0 * PI) - PI)
        .collect();
    assert!(errs.len() > 10, "too few truth rows in [{from_s}, {to_s}]");
    (errs.iter().map(|e| e * e).sum::<f64>() / errs.len() as f64).sqrt()
}

/// A 0.5 m/s current along the hull (from 0, 16 and 180 deg relative to the held heading):
/// the still-water design loses the heading there (the Munk moment is a negative yaw
/// spring); the daemon's gain schedule estimates the current, designs at that operating
/// point and holds station and heading. Setpoint and heading as a GCS user would send them.
#[test]
fn a_current_along_the_hull_holds_station_and_heading() {
    let (x, y, yaw) = (4.0f32, -3.0f32, 0.5f32);
    let heading_deg = f64::from(yaw).to_degrees();
    let duration_s = 300.0;
    for (rel_deg, seed) in [(0.0, 60), (16.0, 61), (180.0, 62)] {
        let o = run(&Scenario {
            tag: "along-hull",
            config_edits: &[],
            ctrl_mode: None,
            current: Some((0.5, heading_deg + rel_deg)),
            setpoint: (x, y, yaw),
            duration_s,
            seed,
        });
        let (from, to) = (duration_s - 100.0, duration_s);
        let (mean, rms, _) = offset_stats(&o.rows, f64::from(x), f64::from(y), from, to);
        let heading = heading_rms(&o.rows, f64::from(yaw), from, to);
        println!(
            "current {rel_deg} deg off the heading: offset {mean:.4} m, RMS radial {rms:.4} m, \
             heading RMS {heading:.4} rad"
        );
        assert!(
            mean < 0.05,
            "current {rel_deg} deg off the heading: steady offset {mean:.4} m, want < 5 cm"
        );
        assert!(
            heading < 0.1,
            "current {rel_deg} deg off the heading: heading RMS {heading:.4} rad, want < 0.1"
        );
        assert!(
            rms < 0.12,
            "current {rel_deg} deg off the heading: RMS radial {rms:.4} m, want < 0.12"
        );
    }
}

#[test]
fn heading_across_pi_takes_the_short_way() {
    let o = run(&Scenario {
        tag: "wrap",
        config_edits: &[("initial_yaw_rad = 0.0", "initial_yaw_rad = 3.0")],
        ctrl_mode: None,
        current: None,
        setpoint: (0.0, 0.0, -3.0),
        duration_s: 80.0,
        seed: 7,
    });
    let t0 = o.t_setpoint_s;
    // The short way from 3.0 to -3.0 is +0.28 rad through pi: |yaw| never comes near 0.
    let min_abs = o
        .rows
        .iter()
        .filter(|r| r.t_s > t0)
        .map(|r| r.yaw_rad.abs())
        .fold(f64::MAX, f64::min);
    assert!(
        min_abs > 2.5,
        "heading went the long way: min |yaw| = {min_abs:.3} rad"
    );
    let last: Vec<_> = o.rows.iter().filter(|r| r.t_s > t0 + 50.0).collect();
    let err = last
        .iter()
        .map(|r| {
            let e = r.yaw_rad + 3.0;
            (e + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI
        })
        .sum::<f64>()
        / last.len() as f64;
    assert!(
        err.abs() < 0.05,
        "heading error after the turn: {err:.4} rad"
    );
}

#[test]
fn model_mismatch_still_holds_station() {
    let o = run(&Scenario {
        tag: "mismatch",
        config_edits: &[
            ("mass_scale = 1.0", "mass_scale = 1.3"),
            ("damping_scale = 1.0", "damping_scale = 0.5"),
        ],
        ctrl_mode: None,
        current: Some((0.3, 45.0)),
        setpoint: (2.0, -1.0, 0.3),
        duration_s: 250.0,
        seed: 13,
    });
    let (mean, rms, _) = offset_stats(&o.rows, 2.0, -1.0, 150.0, 250.0);
    assert!(
        mean < 0.05,
        "mismatch steady offset: want < 5 cm, got {mean:.4} m"
    );
    assert!(rms < 0.15, "mismatch RMS: want < 0.15 m, got {rms:.4} m");
}

#[test]
fn odometry_loss_enters_surface() {
    let dir = temp_dir("odomloss");
    let vport = free_udp_port();
    let mut gcs = Gcs::new();
    let _daemon = start_daemon(&mut gcs, vport, &dir, &[]);
    let mut sitl_cmd = Command::new(sitl_bin());
    sitl_cmd
        .arg("--autopilot")
        .arg(format!("udpout:127.0.0.1:{vport}"))
        .args(["--speed", "1", "--duration", "600"]);
    let sitl = ChildGuard::spawn("holdfast-sitl", sitl_cmd);
    gcs.wait_estimate(Duration::from_secs(20));
    assert_eq!(gcs.arm(), MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(gcs.set_mode(16), MavResult::MAV_RESULT_ACCEPTED, "POSHOLD");
    drop(sitl); // the vehicle goes silent
    let hb = gcs.wait_for(
        Duration::from_secs(10),
        "HEARTBEAT in SURFACE",
        |h, m| match m {
            MavMessage::HEARTBEAT(d) if h.system_id == 1 && d.custom_mode == 9 => Some(d.clone()),
            _ => None,
        },
    );
    assert_eq!(hb.system_status, MavState::MAV_STATE_CRITICAL);
    assert!(
        gcs.statustexts
            .iter()
            .any(|t| t.to_lowercase().contains("odometry")),
        "a STATUSTEXT must say why: {:?}",
        gcs.statustexts
    );
    // Recovery needs a new mode command; without odometry it is refused.
    let r = gcs.set_mode(16);
    assert_eq!(r, MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
}
