//! Interop: the real daemon and the real `holdfast-sitl` on loopback, driven by real
//! third-party MAVLink clients (pymavlink, MAVProxy headless, MAVSDK's gRPC client with its
//! `mavsdk_server`, and a pymavlink replay of QGroundControl's connect sequence), installed
//! by the harness into `target/interop-venv` (see `common/venv.rs`; never skipped).
//!
//! Each client is a script in `tests/interop/` that prints one `CHECK OK|FAIL name | detail`
//! line per behaviour it checks; a test fails if the script reports any FAIL, exits non-zero
//! or overruns its deadline, and the panic message lists the failed checks. Every process
//! (the daemon, the SITL, the script and whatever it starts: MAVProxy, mavsdk_server) runs
//! in a process group of its own that is killed when the test ends.

#[path = "common/clients.rs"]
mod clients;
mod common;
#[path = "common/venv.rs"]
mod venv;

use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

use clients::{Group, Logs, Report};
use common::{free_udp_port, holdfast_bin, sitl_bin, temp_dir};

/// The daemon (vehicle link on udpin, GCS link udpout to the client's port) and the SITL.
struct Stack {
    dir: PathBuf,
    vehicle_port: u16,
    client_port: u16,
    daemon: Option<Group>,
    sitl: Option<Group>,
    started: Instant,
}

impl Stack {
    /// `sitl_speed`: `holdfast-sitl --speed` (lockstep, paced), or None for no vehicle.
    fn start(tag: &str, sitl_speed: Option<&str>) -> Stack {
        // The clients first: a first run builds the venv (~25 s), which must not eat into the
        // time the daemon and the vehicle run before a client connects.
        venv::venv();
        let mut s = Stack {
            dir: temp_dir(&format!("interop-{tag}")),
            vehicle_port: free_udp_port(),
            client_port: free_udp_port(),
            daemon: None,
            sitl: None,
            started: Instant::now(),
        };
        s.start_daemon("holdfast");
        if let Some(speed) = sitl_speed {
            let mut cmd = Command::new(sitl_bin());
            cmd.arg("--autopilot")
                .arg(format!("udpout:127.0.0.1:{}", s.vehicle_port))
                .arg("--speed")
                .arg(speed)
                .arg("--seed")
                .arg("5")
                .env("RUST_LOG", "warn");
            s.sitl = Some(Group::spawn(
                "holdfast-sitl",
                cmd,
                s.dir.join("holdfast-sitl.log"),
            ));
        }
        s
    }

    fn start_daemon(&mut self, name: &str) {
        let mut cmd = Command::new(holdfast_bin());
        cmd.arg("run")
            .arg("--vehicle")
            .arg(format!("udpin:127.0.0.1:{}", self.vehicle_port))
            .arg("--gcs")
            .arg(format!("udpout:127.0.0.1:{}", self.client_port))
            .arg("--state-dir")
            .arg(self.dir.join("state"))
            .env("RUST_LOG", "info");
        let log = self.dir.join(format!("{name}.log"));
        self.daemon = Some(Group::spawn(name, cmd, log));
    }

    /// SIGTERM the daemon (must exit 0 having flushed its state) and start a new one on the
    /// same ports and state directory.
    fn restart_daemon(&mut self) {
        let mut d = self.daemon.take().expect("daemon running");
        let status = d.terminate(Duration::from_secs(10));
        assert!(
            status.success(),
            "daemon exit on SIGTERM: {status}\n{}",
            d.output()
        );
        drop(d);
        self.start_daemon("holdfast-restarted");
    }

    /// Runs `tests/interop/<script>` with the venv's python; returns its report.
    fn client(&self, script: &str, args: &[String], timeout: Duration) -> Report {
        clients::run_script(&venv::venv(), &self.dir, script, args, timeout)
    }
}

impl Logs for Stack {
    fn started(&self) -> Instant {
        self.started
    }

    fn logs(&self) -> String {
        let mut s = String::new();
        for g in [&self.daemon, &self.sitl].into_iter().flatten() {
            let text = g.output();
            let lines: Vec<&str> = text.lines().collect();
            s.push_str(&format!(
                "--- {} (last 30 lines) ---\n{}\n",
                g.name,
                lines[lines.len().saturating_sub(30)..].join("\n")
            ));
        }
        s
    }
}

fn url(stack: &Stack) -> String {
    format!("udpin:127.0.0.1:{}", stack.client_port)
}

#[test]
fn pymavlink_basic() {
    let mut stack = Stack::start("pymavlink-basic", Some("1"));
    let first = stack.client(
        "pymavlink_basic.py",
        &[
            "--url".into(),
            url(&stack),
            "--phase".into(),
            "first".into(),
        ],
        Duration::from_secs(60),
    );
    first.assert_all_passed(
        &stack,
        &[
            "heartbeat",
            "flightmode name",
            "set_mode GUIDED",
            "set_mode POSHOLD",
            "arm",
            "param list",
            "param set CTRL_MODE 1",
            "param read CTRL_MODE",
        ],
    );
    let count = first.info("param_count").expect("INFO param_count line");
    stack.restart_daemon();
    let again = stack.client(
        "pymavlink_basic.py",
        &[
            "--url".into(),
            url(&stack),
            "--phase".into(),
            "restarted".into(),
            "--expect-count".into(),
            count,
        ],
        Duration::from_secs(40),
    );
    again.assert_all_passed(
        &stack,
        &[
            "heartbeat",
            "disarmed after restart",
            "param list",
            "CTRL_MODE persisted",
        ],
    );
}

#[test]
fn pymavlink_mission() {
    let stack = Stack::start("pymavlink-mission", Some("5"));
    let r = stack.client(
        "pymavlink_mission.py",
        &["--url".into(), url(&stack)],
        Duration::from_secs(120),
    );
    r.assert_all_passed(
        &stack,
        &[
            "heartbeat",
            "mission clear",
            "mission upload",
            "mission download identical",
            "arm",
            "set_mode AUTO",
            "MISSION_CURRENT",
            "MISSION_ITEM_REACHED each item",
            "POSHOLD at end",
        ],
    );
}

#[test]
fn mavproxy_headless() {
    let stack = Stack::start("mavproxy", Some("1"));
    let r = stack.client(
        "mavproxy_headless.py",
        &["--master".into(), url(&stack)],
        Duration::from_secs(120),
    );
    r.assert_all_passed(
        &stack,
        &[
            "connected",
            "params received",
            "param show CTRL*",
            "param set CTRL_MODE 1",
            "wp load accepted",
            "wp list read back",
            "mode GUIDED",
            "arm throttle",
            "daemon holds the mission in metres*1e4",
            "daemon state after MAVProxy",
        ],
    );
}

#[test]
fn mavsdk_grpc() {
    let stack = Stack::start("mavsdk", Some("1"));
    let grpc = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("free tcp port")
        .port();
    let r = stack.client(
        "mavsdk_grpc_client.py",
        &[
            "--url".into(),
            format!("udpin://127.0.0.1:{}", stack.client_port),
            "--grpc-port".into(),
            grpc.to_string(),
        ],
        Duration::from_secs(150),
    );
    r.assert_all_passed(
        &stack,
        &[
            "connection_state",
            "param.get_param_float CTRL_MODE",
            "param.set_param_float CTRL_MODE 1",
            "param.get_all_params",
            "mission_raw.upload_mission",
            "mission_raw.download_mission identical",
        ],
    );
}

#[test]
fn qgc_like_connect() {
    let stack = Stack::start("qgc", Some("1"));
    let r = stack.client(
        "qgc_like_connect.py",
        &["--url".into(), url(&stack)],
        Duration::from_secs(90),
    );
    r.assert_all_passed(
        &stack,
        &[
            "preload mission",
            "vehicle HEARTBEAT from compid 1",
            "1 AUTOPILOT_VERSION",
            "4 PARAM_REQUEST_LIST",
            "5 download mission_type=0",
        ],
    );
}

#[test]
fn tlog_is_read_by_mavlogdump() {
    // The daemon logs every frame in and out; pymavlink's own reader must parse the file.
    let v = venv::venv();
    let dir = temp_dir("tlog");
    let tlog = dir.join("flight.tlog");
    let gcs_port = free_udp_port();
    let mut cmd = Command::new(holdfast_bin());
    cmd.arg("run")
        .arg("--gcs")
        .arg(format!("udpout:127.0.0.1:{gcs_port}"))
        .arg("--state-dir")
        .arg(dir.join("state"))
        .arg("--tlog")
        .arg(&tlog)
        .env("RUST_LOG", "warn");
    let mut daemon = Group::spawn("holdfast", cmd, dir.join("daemon.log"));
    std::thread::sleep(Duration::from_millis(2500));
    let status = daemon.terminate(Duration::from_secs(10));
    assert!(status.success(), "SIGTERM must exit 0: {status}");
    let out = Command::new(&v.python)
        .arg(v.dir.join("bin/mavlogdump.py"))
        .args(["--types", "HEARTBEAT,LOCAL_POSITION_NED"])
        .arg(&tlog)
        .output()
        .expect("run mavlogdump.py");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "mavlogdump failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let heartbeats = text.lines().filter(|l| l.contains("HEARTBEAT")).count();
    let positions = text
        .lines()
        .filter(|l| l.contains("LOCAL_POSITION_NED"))
        .count();
    assert!(
        heartbeats >= 2,
        "want >= 2 HEARTBEATs in the tlog, got {heartbeats}:\n{text}"
    );
    assert!(
        positions >= 10,
        "want >= 10 LOCAL_POSITION_NED, got {positions}"
    );
    assert!(
        text.contains("MAV_TYPE_SUBMARINE") || text.contains("type : 12"),
        "{text}"
    );
}
