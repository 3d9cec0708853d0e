//! holdfast flying ArduSub's own simulator (`--backend ardusub`), judged by ArduSub's ground
//! truth: a pymavlink ground station (tests/interop/ardusub_hold.py) arms holdfast, sends a
//! setpoint 3 m away at 5 m depth with a heading, checks from SIMSTATE that the vehicle gets
//! there and holds within 10 cm in a 0.25 m/s current, then stops holdfast with SIGTERM and
//! checks that ArduSub is left in ALT_HOLD with neutral sticks.
//!
//! Needs ArduSub SITL, which `cargo test` does not build: the directory of its `run.sh` comes
//! from `HOLDFAST_ARDUSUB_DIR` (`.ci/run` sets it to `../shared/ardusub`; how to make one:
//! docs/interface.md, "ArduSub backend").
//! Ignored by default, and a panic when run without it.

#[path = "common/clients.rs"]
mod clients;
mod common;
#[path = "common/venv.rs"]
mod venv;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use clients::{Group, Logs};
use common::{free_udp_port, holdfast_bin, temp_dir};

/// ArduSub's simulated seconds per wall second (exact up to about 30 on 2 cores).
const SPEEDUP: &str = "5";
/// ArduSub SITL instance: its MAVLink ports are 5760 + 10 x this (and + 2, + 3).
const INSTANCE: u16 = 7;

struct Stack {
    started: Instant,
    procs: Vec<Group>,
}

impl Logs for Stack {
    fn started(&self) -> Instant {
        self.started
    }

    fn logs(&self) -> String {
        let mut s = String::new();
        for g in &self.procs {
            let text = g.output();
            let lines: Vec<&str> = text.lines().collect();
            s.push_str(&format!(
                "--- {} (last 40 lines) ---\n{}\n",
                g.name,
                lines[lines.len().saturating_sub(40)..].join("\n")
            ));
        }
        s
    }
}

fn ardusub_dir() -> PathBuf {
    let dir = std::env::var_os("HOLDFAST_ARDUSUB_DIR").unwrap_or_else(|| {
        panic!(
            "HOLDFAST_ARDUSUB_DIR is not set: point it at the directory holding ArduSub SITL's run.sh \
             (.ci/run uses ../shared/ardusub; README, \"ArduSub\")"
        )
    });
    let dir = PathBuf::from(dir);
    let dir = dir
        .canonicalize()
        .unwrap_or_else(|e| panic!("HOLDFAST_ARDUSUB_DIR {}: {e}", dir.display()));
    assert!(
        dir.join("run.sh").is_file(),
        "no run.sh in HOLDFAST_ARDUSUB_DIR {}",
        dir.display()
    );
    dir
}

/// Whether something on this machine listens on TCP `port` (from /proc/net/tcp, without
/// connecting: a connection to ArduSub's first port starts its clock and makes it the pilot's).
fn listening(port: u16) -> bool {
    let table = std::fs::read_to_string("/proc/net/tcp").unwrap_or_default();
    let local = format!(":{port:04X}");
    table.lines().skip(1).any(|l| {
        let cols: Vec<&str> = l.split_whitespace().collect();
        cols.len() > 3 && cols[1].ends_with(&local) && cols[3] == "0A"
    })
}

/// Waits until ArduSub listens on `port`; panics with its log if it exits or never does.
fn wait_listening(port: u16, sitl: &mut Group) {
    let deadline = Instant::now() + Duration::from_secs(30);
    while Instant::now() < deadline {
        if let Some(status) = sitl
            .child
            .as_mut()
            .and_then(|c| c.try_wait().ok().flatten())
        {
            panic!("ArduSub SITL exited at start: {status}\n{}", sitl.output());
        }
        if listening(port) {
            return;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    panic!("ArduSub SITL does not listen on {port}\n{}", sitl.output());
}

#[test]
#[ignore = "needs ArduSub SITL (HOLDFAST_ARDUSUB_DIR); .ci/run runs it with --ignored"]
fn holdfast_holds_ardusubs_vehicle_in_a_current_and_hands_it_back_on_stop() {
    let ardusub = ardusub_dir();
    let venv = venv::venv();
    let dir = temp_dir("ardusub");
    let mut stack = Stack {
        started: Instant::now(),
        procs: Vec::new(),
    };
    let mut cmd = Command::new("bash");
    cmd.arg(ardusub.join("run.sh"))
        .arg(SPEEDUP)
        .arg(INSTANCE.to_string())
        .arg(dir.join("ardusub-run"));
    let mut sitl = Group::spawn("ardusub", cmd, dir.join("ardusub.log"));
    let pilot_port = 5760 + 10 * INSTANCE;
    // ArduSub opens its other ports once its first has a client (holdfast).
    wait_listening(pilot_port, &mut sitl);

    let gcs_port = free_udp_port();
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/ardusub-sitl.toml");
    let mut cmd = Command::new(holdfast_bin());
    cmd.arg("run")
        .arg("--backend")
        .arg("ardusub")
        .arg("--vehicle")
        .arg(format!("tcp:127.0.0.1:{pilot_port}"))
        .arg("--config")
        .arg(&config)
        .arg("--gcs")
        .arg(format!("udpout:127.0.0.1:{gcs_port}"))
        .arg("--state-dir")
        .arg(dir.join("state"))
        .env("RUST_LOG", "info");
    let holdfast = Group::spawn("holdfast", cmd, dir.join("holdfast.log"));
    let pid = holdfast
        .child
        .as_ref()
        .map(|c| c.id())
        .expect("holdfast started");
    wait_listening(pilot_port + 2, &mut sitl);
    stack.procs.push(sitl);
    stack.procs.push(holdfast);

    let report = clients::run_script(
        &venv,
        &dir,
        "ardusub_hold.py",
        &[
            "--gcs".into(),
            format!("udpin:127.0.0.1:{gcs_port}"),
            "--ardusub".into(),
            format!("tcp:127.0.0.1:{}", pilot_port + 2),
            "--holdfast-pid".into(),
            pid.to_string(),
        ],
        Duration::from_secs(300),
    );
    let exit = stack.procs[1].wait(Duration::from_secs(10));
    report.assert_all_passed(
        &stack,
        &[
            "ArduSub armed in MANUAL",
            "setpoint reached",
            "held 60 s in 0.25 m/s",
            "holdfast's sticks reach ArduSub",
            "ArduSub in ALT_HOLD after holdfast stops",
            "neutral sticks",
        ],
    );
    assert!(
        exit.is_some_and(|s| s.success()),
        "holdfast exits 0 on SIGTERM: {exit:?}\n{}",
        stack.logs()
    );
    for key in [
        "truth_rms_radial_m",
        "truth_max_radial_m",
        "estimate_rms_radial_m",
        "heading_rms_deg",
        "depth_rms_m",
    ] {
        eprintln!(
            "ardusub hold: {key} = {}",
            report.info(key).unwrap_or_default()
        );
    }
}
