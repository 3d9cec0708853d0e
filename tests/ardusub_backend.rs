//! `--backend ardusub` start-up against a stand-in for ArduSub on loopback UDP: the checks that
//! refuse to fly with a wrong `[ardusub]` section, each a clear error with exit code 2. The
//! flight itself is tests/ardusub.rs, against ArduSub's own simulator.

mod common;

use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use common::{free_udp_port, holdfast_bin, temp_dir};
use holdfast::link::codec::{Decoder, Encoder};
use mavlink::dialects::common::*;

fn ardusub_config(dir: &Path, edits: &[(&str, &str)]) -> PathBuf {
    let mut text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("config/ardusub-sitl.toml"),
    )
    .expect("config/ardusub-sitl.toml");
    for (from, to) in edits {
        assert!(text.contains(from), "config edit target `{from}` not found");
        text = text.replacen(from, to, 1);
    }
    let path = dir.join("ardusub.toml");
    std::fs::write(&path, text).expect("write config");
    path
}

fn run(dir: &Path, args: &[&str]) -> Command {
    let mut cmd = Command::new(holdfast_bin());
    cmd.arg("run")
        .args(args)
        .arg("--gcs")
        .arg(format!("udpout:127.0.0.1:{}", free_udp_port()))
        .arg("--state-dir")
        .arg(dir.join("state"))
        .env("RUST_LOG", "warn");
    cmd
}

/// `holdfast run --backend ardusub --vehicle VEHICLE --config CONFIG`.
fn ardusub_run(dir: &Path, vehicle: &str, config: &Path) -> Command {
    let mut cmd = run(dir, &["--backend", "ardusub", "--vehicle", vehicle]);
    cmd.arg("--config").arg(config);
    cmd
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn the_ardusub_backend_needs_its_config_section_and_a_link() {
    let dir = temp_dir("ardusub-cli");
    let out = run(
        &dir,
        &["--backend", "ardusub", "--vehicle", "udpin:127.0.0.1:0"],
    )
    .output()
    .expect("run");
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("[ardusub]"), "{}", stderr(&out));
    let config = ardusub_config(&dir, &[]);
    let config = config.to_str().expect("utf-8 path");
    let out = run(&dir, &["--backend", "ardusub", "--config", config])
        .output()
        .expect("run");
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("not sim"), "{}", stderr(&out));
}

#[test]
fn no_ardusub_heartbeat_within_the_timeout_is_an_error_naming_the_key() {
    let dir = temp_dir("ardusub-silent");
    let config = ardusub_config(
        &dir,
        &[("connect_timeout_s = 30.0", "connect_timeout_s = 1.0")],
    );
    let vehicle = format!("udpin:127.0.0.1:{}", free_udp_port());
    let t0 = Instant::now();
    let out = ardusub_run(&dir, &vehicle, &config).output().expect("run");
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    let err = stderr(&out);
    assert!(
        err.contains("no ArduSub HEARTBEAT") && err.contains("ardusub.connect_timeout_s"),
        "{err}"
    );
    assert!(
        t0.elapsed() < Duration::from_secs(10),
        "gave up after its timeout"
    );
}

/// A stand-in ArduSub: HEARTBEATs as a submarine running ArduPilot, and PARAM_VALUE answers
/// from `params`, until `holdfast` exits.
fn fake_ardusub(
    port: u16,
    params: &[(&str, f32)],
    holdfast: &mut std::process::Child,
) -> Vec<String> {
    let sock = UdpSocket::bind("127.0.0.1:0").expect("bind");
    sock.set_read_timeout(Some(Duration::from_millis(50)))
        .expect("timeout");
    let daemon = ("127.0.0.1", port);
    let mut enc = Encoder::new(1, 1);
    let mut dec = Decoder::new();
    let mut asked = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut buf = [0u8; 2048];
    while Instant::now() < deadline {
        if holdfast.try_wait().expect("try_wait").is_some() {
            return asked;
        }
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 19,
            mavtype: MavType::MAV_TYPE_SUBMARINE,
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            system_status: MavState::MAV_STATE_STANDBY,
            mavlink_version: 3,
        });
        let _ = sock.send_to(&enc.encode(&hb), daemon);
        let Ok((n, from)) = sock.recv_from(&mut buf) else {
            continue;
        };
        for frame in dec.decode(&buf[..n]).into_iter().flatten() {
            let MavMessage::PARAM_REQUEST_READ(r) = &frame.msg else {
                continue;
            };
            let id: Vec<u8> = r.param_id.iter().copied().take_while(|&b| b != 0).collect();
            let name = String::from_utf8_lossy(&id).into_owned();
            asked.push(name.clone());
            let Some((_, value)) = params.iter().find(|(p, _)| *p == name) else {
                continue;
            };
            let reply = MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
                param_value: *value,
                param_count: 1,
                param_index: 0,
                param_id: r.param_id,
                param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
            });
            let _ = sock.send_to(&enc.encode(&reply), from);
        }
    }
    panic!("holdfast did not exit; it asked for {asked:?}");
}

#[test]
fn a_joystick_gain_that_differs_from_ardusubs_is_refused_naming_both() {
    let dir = temp_dir("ardusub-gain");
    let config = ardusub_config(
        &dir,
        &[("connect_timeout_s = 30.0", "connect_timeout_s = 5.0")],
    );
    let port = free_udp_port();
    let vehicle = format!("udpin:127.0.0.1:{port}");
    let mut child = ardusub_run(&dir, &vehicle, &config)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("spawn");
    let asked = fake_ardusub(
        port,
        &[("MAV_GCS_SYSID", 255.0), ("JS_GAIN_DEFAULT", 0.8)],
        &mut child,
    );
    let out = child.wait_with_output().expect("wait");
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    let err = stderr(&out);
    assert!(
        err.contains("ardusub.js_gain is 0.5") && err.contains("JS_GAIN_DEFAULT is 0.8"),
        "{err}"
    );
    assert_eq!(
        asked.first().map(String::as_str),
        Some("MAV_GCS_SYSID"),
        "{asked:?}"
    );
}
