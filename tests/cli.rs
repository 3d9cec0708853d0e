//! The command line as a user meets it: `holdfast design` (report and the JSON of
//! docs/interface.md), errors that name file, key and reason with exit code 2, `--help`, and
//! the no-argument daemon that a ground station on udp 14550 can fly with no other program.

mod common;

use std::process::{Command, Stdio};
use std::time::Duration;

use common::*;
use mavlink::dialects::common::*;

fn holdfast(args: &[&str]) -> (i32, String, String) {
    let state = temp_dir("cli-state");
    let out = Command::new(holdfast_bin())
        .args(args)
        .env("XDG_STATE_HOME", &state)
        .output()
        .expect("run holdfast");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn design_json_has_exactly_the_documented_keys_and_the_reference_gain() {
    let (code, out, err) = holdfast(&["design", "--json"]);
    assert_eq!(code, 0, "stderr: {err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("one JSON object");
    let obj = v.as_object().expect("object");
    for key in [
        "dt_s",
        "plant",
        "weights",
        "continuous",
        "discrete",
        "predicted",
        "extra",
        "operating_point",
    ] {
        assert!(obj.contains_key(key), "missing top-level key {key}");
    }
    assert_eq!(obj.len(), 8, "top-level keys: {:?}", obj.keys());
    assert!(
        v["operating_point"].is_null(),
        "still water has no operating point"
    );
    for (section, keys) in [
        ("plant", &["M", "D", "K", "tau_op", "A", "B", "C", "Bw"][..]),
        ("weights", &["Q", "Qe", "R", "W", "V"][..]),
        (
            "continuous",
            &[
                "A_aug",
                "B_aug",
                "K",
                "P",
                "L",
                "S",
                "poles_regulator",
                "poles_estimator",
            ][..],
        ),
        (
            "discrete",
            &[
                "Ad",
                "Bd",
                "Qd",
                "Rd",
                "K",
                "Wd",
                "Vd",
                "L",
                "poles_regulator",
                "poles_estimator",
            ][..],
        ),
        ("predicted", &["rms_position_m", "rms_heading_rad"][..]),
    ] {
        for k in keys {
            assert!(v[section].get(*k).is_some(), "missing {section}.{k}");
        }
    }
    assert_eq!(v["dt_s"].as_f64(), Some(0.02));
    // docs/theory.md sec. 12: continuous K[0][0] = 410.352, discrete K[0][0] = 407.464.
    let k00 = v["continuous"]["K"][0][0].as_f64().expect("K[0][0]");
    assert!((k00 - 410.352).abs() < 1e-3, "continuous K[0][0] = {k00}");
    let kd00 = v["discrete"]["K"][0][0].as_f64().expect("discrete K[0][0]");
    assert!((kd00 - 407.464).abs() < 1e-3, "discrete K[0][0] = {kd00}");
    let rms = v["predicted"]["rms_position_m"].as_f64().expect("rms");
    assert!(
        (rms - 0.04193).abs() < 0.0005,
        "predicted rms_position_m = {rms}"
    );
    // Matrices are arrays of rows: K is 3 x 9.
    assert_eq!(v["continuous"]["K"].as_array().map(|r| r.len()), Some(3));
    assert_eq!(v["continuous"]["K"][0].as_array().map(|r| r.len()), Some(9));
}

#[test]
fn design_at_an_operating_point_reports_it_and_refuses_bad_values() {
    let (code, out, err) = holdfast(&[
        "design",
        "--json",
        "--current",
        "0.5",
        "--current-dir",
        "180",
        "--heading",
        "0",
    ]);
    assert_eq!(code, 0, "stderr: {err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("json");
    let op = &v["operating_point"];
    assert_eq!(op["current_speed_mps"].as_f64(), Some(0.5));
    let toward = op["current_toward_rad"].as_f64().expect("direction");
    assert!((toward - std::f64::consts::PI).abs() < 1e-12, "{toward}");
    assert_eq!(op["heading_rad"].as_f64(), Some(0.0));
    // A head current: the Munk spring (Y_vdot - X_udot) U^2 = -322.6 N m/rad in K's yaw
    // column, and tau_op pushes forward against the drag.
    let k_yaw = v["plant"]["K"][2][2].as_f64().expect("K");
    assert!((k_yaw + 322.6).abs() < 0.1, "K yaw = {k_yaw}");
    assert!(v["plant"]["tau_op"][0].as_f64().expect("tau_op") > 50.0);
    let rms = v["predicted"]["rms_heading_rad"].as_f64().expect("rms");
    assert!(rms > 0.0 && rms < 0.1, "predicted heading RMS {rms}");
    let (code, out, _) = holdfast(&["design", "--current", "0.5", "--current-dir", "16"]);
    assert_eq!(code, 0);
    assert!(
        out.contains("Operating point: current 0.500 m/s toward 16.0 deg"),
        "{out}"
    );
    for bad in ["-0.5", "nan", "inf"] {
        let (code, _, err) = holdfast(&["design", "--current", bad]);
        assert_eq!(code, 2, "--current {bad}");
        assert!(
            err.contains("--current must be a finite speed"),
            "{bad}: {err}"
        );
    }
    let (code, _, err) = holdfast(&["design", "--current", "0.5", "--heading", "nan"]);
    assert_eq!(code, 2);
    assert!(err.contains("--heading"), "{err}");
}

#[test]
fn design_report_reads_like_a_control_engineers_summary() {
    let (code, out, err) = holdfast(&["design"]);
    assert_eq!(code, 0, "stderr: {err}");
    for needle in [
        "Gains per DOF",
        "Poles",
        "zeta",
        "Predicted stationary RMS",
        "filter floor",
        "Step of 1 m",
    ] {
        assert!(out.contains(needle), "report lacks `{needle}`:\n{out}");
    }
    assert!(
        out.contains("410.3"),
        "continuous Kp for x should show:\n{out}"
    );
}

#[test]
fn design_for_bluerov2_heavy_controls_four_dofs() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/config/bluerov2-heavy.toml");
    let (code, out, err) = holdfast(&["design", "--json", "--config", path]);
    assert_eq!(code, 0, "stderr: {err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("json");
    assert_eq!(v["continuous"]["K"].as_array().map(|r| r.len()), Some(4));
    assert_eq!(
        v["continuous"]["K"][0].as_array().map(|r| r.len()),
        Some(12)
    );
}

#[test]
fn config_errors_name_file_key_reason_and_exit_2() {
    let dir = temp_dir("cli-bad");
    let bad = dir.join("bad.toml");
    std::fs::write(
        &bad,
        holdfast::config::DEFAULT_TOML.replace(
            "q_integral = [0.01, 0.01, 0.01]",
            "q_integral = [0.01, 0.01, 0.01]\nq_integrl = 1",
        ),
    )
    .unwrap();
    let p = bad.to_str().unwrap();
    let (code, _, err) = holdfast(&["design", "--config", p]);
    assert_eq!(code, 2, "stderr: {err}");
    assert!(
        err.contains("bad.toml") && err.contains("q_integrl"),
        "stderr: {err}"
    );
    // The daemon refuses the same file the same way, before binding anything.
    let (code, _, err) = holdfast(&["run", "--config", p, "--vehicle", "udpin:127.0.0.1:0"]);
    assert_eq!(code, 2, "stderr: {err}");
    assert!(err.contains("q_integrl"), "stderr: {err}");
    let (code, _, err) = holdfast(&["design", "--config", "/nonexistent.toml"]);
    assert_eq!(code, 2);
    assert!(
        err.contains("/nonexistent.toml") && err.contains("cannot read"),
        "{err}"
    );
}

#[test]
fn weights_that_leave_no_stabilizing_design_are_a_clear_error() {
    // With Q = 0 and Qe = 0 the integrators and positions (eigenvalues at 0) carry no cost:
    // the Riccati equation has no stabilizing solution, and the design must say so.
    let dir = temp_dir("cli-q0");
    let bad = dir.join("q0.toml");
    let text = holdfast::config::DEFAULT_TOML
        .replace(
            "q_position = [1.0, 1.0, 1.0]",
            "q_position = [0.0, 0.0, 0.0]",
        )
        .replace(
            "q_velocity = [1.0, 1.0, 1.0]",
            "q_velocity = [0.0, 0.0, 0.0]",
        )
        .replace(
            "q_integral = [0.01, 0.01, 0.01]",
            "q_integral = [0.0, 0.0, 0.0]",
        );
    std::fs::write(&bad, text).unwrap();
    let (code, out, err) = holdfast(&["design", "--config", bad.to_str().unwrap()]);
    assert_eq!(code, 2, "stdout: {out}\nstderr: {err}");
    assert!(
        err.contains("q0.toml") && err.contains("design failed"),
        "{err}"
    );
    // A thruster with a negative limit is refused by the configuration, naming the key.
    let bad = dir.join("thr.toml");
    let text =
        holdfast::config::DEFAULT_TOML.replacen("max_forward_n = 180.0", "max_forward_n = -1.0", 1);
    std::fs::write(&bad, text).unwrap();
    let (code, _, err) = holdfast(&["design", "--config", bad.to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("vehicle.thrusters[0].max_forward_n"), "{err}");
}

#[test]
fn bad_urls_are_refused_with_exit_2() {
    let (code, _, err) = holdfast(&[
        "run",
        "--gcs",
        "udpx:127.0.0.1:5",
        "--vehicle",
        "udpin:127.0.0.1:0",
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("udpx"), "{err}");
    let (code, _, err) = holdfast(&["run", "--vehicle", "tcp:1.2.3.4"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--vehicle"), "{err}");
}

#[test]
fn help_explains_the_commands() {
    let (code, out, _) = holdfast(&["--help"]);
    assert_eq!(code, 0);
    for needle in [
        "design",
        "--gcs",
        "--vehicle",
        "--config",
        "--state-dir",
        "14550",
    ] {
        assert!(out.contains(needle), "--help lacks {needle}:\n{out}");
    }
}

#[test]
fn no_arguments_flies_the_built_in_vehicle_from_udp_14550() {
    // The one test on a fixed port: 14550 is what a ground station listens on by default.
    let mut gcs = Gcs::bind(14550);
    let dir = temp_dir("noargs");
    let mut cmd = Command::new(holdfast_bin());
    cmd.env("XDG_STATE_HOME", &dir)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::null());
    let mut daemon = ChildGuard::spawn("holdfast", cmd);
    let hb = gcs.wait_daemon(Duration::from_secs(20));
    assert_eq!(hb.mavtype, MavType::MAV_TYPE_SUBMARINE);
    assert_eq!(hb.autopilot, MavAutopilot::MAV_AUTOPILOT_GENERIC);
    let start = gcs.wait_estimate(Duration::from_secs(10));
    assert_eq!(gcs.arm(), MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(gcs.set_mode(4), MavResult::MAV_RESULT_ACCEPTED);
    let target_x = start.x + 0.5;
    gcs.setpoint(target_x, start.y, 0.0);
    // Real time: the reference model moves it 0.5 m in well under 20 s.
    let reached = gcs.wait_for(
        Duration::from_secs(30),
        "the vehicle moving 0.3 m north",
        |_, m| match m {
            MavMessage::LOCAL_POSITION_NED(d) if d.x > start.x + 0.3 => Some(d.x),
            _ => None,
        },
    );
    assert!(reached > start.x + 0.3);
    let hb = gcs.wait_daemon(Duration::from_secs(5));
    assert!(
        hb.base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
    );
    assert_eq!(hb.custom_mode, 4);
    daemon.terminate();
    let status = daemon.wait(Duration::from_secs(10));
    assert!(status.success(), "SIGTERM must exit 0, got {status}");
}

#[test]
fn a_second_daemon_on_the_same_state_dir_is_refused_and_names_the_first() {
    let dir = temp_dir("cli-lock");
    let mut gcs = Gcs::new();
    let first = start_daemon(&mut gcs, free_udp_port(), &dir, &[]);
    // A killed writer's leftover is removed by the daemon that claims the directory.
    let leftover = dir.join("state").join(".params.toml.tmp-999999");
    std::fs::write(&leftover, "partial").expect("plant a leftover");
    let out = Command::new(holdfast_bin())
        .args(["run", "--vehicle", "udpin:127.0.0.1:0", "--gcs"])
        .arg(format!("udpout:127.0.0.1:{}", free_udp_port()))
        .arg("--state-dir")
        .arg(dir.join("state"))
        .stdin(Stdio::null())
        .output()
        .expect("run a second holdfast");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("in use by another holdfast")
            && err.contains(&format!(
                "pid {}",
                first.child.as_ref().expect("running").id()
            )),
        "the refusal names the directory's owner: {err}"
    );
    assert!(leftover.exists(), "the refused daemon touched nothing");
    drop(first);
    let mut gcs = Gcs::new();
    let _second = start_daemon(&mut gcs, free_udp_port(), &dir, &[]);
    assert!(
        !leftover.exists(),
        "the new owner removed the leftover temp file"
    );
}
