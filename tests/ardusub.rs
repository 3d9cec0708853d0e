//! holdfast flying ArduSub's own simulator (`--backend ardusub`), judged by ArduSub's ground
//! truth: a pymavlink ground station (tests/interop/ardusub_hold.py) arms holdfast, sends a
//! setpoint 3 m away at 5 m depth with a heading, checks from SIMSTATE that the vehicle gets
//! there and holds within 10 cm in a 0.25 m/s current, then stops holdfast with SIGTERM and
//! checks that ArduSub is left in ALT_HOLD with neutral sticks. And `holdfast identify
//! --backend ardusub` against it, judged by the simulator's physics constants.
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
/// The identification's instance and speed-up (as docs/results.md's run).
const IDENTIFY_INSTANCE: u16 = 8;
const IDENTIFY_SPEEDUP: &str = "10";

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

/// Starts ArduSub SITL (its `run.sh`) in `dir`; returns it and its pilot port, listening.
fn start_ardusub(dir: &Path, speedup: &str, instance: u16) -> (Group, u16) {
    let mut cmd = Command::new("bash");
    cmd.arg(ardusub_dir().join("run.sh"))
        .arg(speedup)
        .arg(instance.to_string())
        .arg(dir.join("ardusub-run"));
    let mut sitl = Group::spawn("ardusub", cmd, dir.join("ardusub.log"));
    let pilot_port = 5760 + 10 * instance;
    wait_listening(pilot_port, &mut sitl);
    (sitl, pilot_port)
}

/// `holdfast SUBCOMMAND --backend ardusub` on ArduSub's `pilot_port` with
/// config/ardusub-sitl.toml.
fn holdfast_on_ardusub(subcommand: &str, pilot_port: u16) -> Command {
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/ardusub-sitl.toml");
    let mut cmd = Command::new(holdfast_bin());
    cmd.arg(subcommand)
        .args(["--backend", "ardusub", "--vehicle"])
        .arg(format!("tcp:127.0.0.1:{pilot_port}"))
        .arg("--config")
        .arg(config);
    cmd
}

#[test]
#[ignore = "needs ArduSub SITL (HOLDFAST_ARDUSUB_DIR); .ci/run runs it with --ignored"]
fn holdfast_holds_ardusubs_vehicle_in_a_current_and_hands_it_back_on_stop() {
    let venv = venv::venv();
    let dir = temp_dir("ardusub");
    let mut stack = Stack {
        started: Instant::now(),
        procs: Vec::new(),
    };
    // ArduSub opens its other ports once its first has a client (holdfast).
    let (mut sitl, pilot_port) = start_ardusub(&dir, SPEEDUP, INSTANCE);

    let gcs_port = free_udp_port();
    let mut cmd = holdfast_on_ardusub("run", pilot_port);
    cmd.arg("--gcs")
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

/// `holdfast identify --backend ardusub` on ArduSub's simulator: m_eff and quadratic damping
/// within 10 % of the simulator's constants (the physics of
/// ../shared/ardusub/reference/SIM_Submarine.*: 10.5 kg and 0.268 kg m^2, no added mass,
/// quadratic drag 0.5 rho Cd A), heave's damping and yaw's inertia within 15 % (they come out
/// 5-13 % low and -5 to +12 %: docs/results.md, "Identification through ArduSub"), and the
/// file it writes loads and gives a design.
#[test]
#[ignore = "needs ArduSub SITL (HOLDFAST_ARDUSUB_DIR); .ci/run runs it with --ignored"]
fn identify_through_ardusub_recovers_the_simulators_constants() {
    let dir = temp_dir("ardusub-identify");
    let (sitl, pilot_port) = start_ardusub(&dir, IDENTIFY_SPEEDUP, IDENTIFY_INSTANCE);
    let out = dir.join("identified.toml");
    let mut cmd = holdfast_on_ardusub("identify", pilot_port);
    cmd.args(["--depth", "5", "--box", "2", "--max-thrust", "0.5"])
        .arg("--out")
        .arg(&out);
    let mut identify = Group::spawn("identify", cmd, dir.join("identify.log"));
    let status = identify.wait(Duration::from_secs(300));
    let log = identify.output();
    let tail = |s: &str| {
        let lines: Vec<&str> = s.lines().collect();
        lines[lines.len().saturating_sub(40)..].join("\n")
    };
    assert!(
        status.is_some_and(|s| s.success()),
        "identify exits 0: {status:?}\n{}\n--- ardusub ---\n{}",
        tail(&log),
        tail(&sitl.output())
    );
    drop(sitl);
    let text = std::fs::read_to_string(&out).expect("the identified configuration is written");
    let got = holdfast::config::Config::from_toml_str(&text, "identified.toml")
        .expect("the identified configuration loads");
    let v = &got.vehicle;
    let m_rb = v.m_rb();
    // SIM_Submarine.h: weight 10.5 kg, I = 2/5 m r^2 (16.75 kg, 0.2 m); drag 0.5 x 1023.6 x Cd x
    // pi/4 (3/4 V)^(2/3) with Cd (1.4, 1.8, 2.0) and the sphere's V; yaw as config's comment.
    // (DOF, m_eff, its tolerance, d_quad, its tolerance).
    let truth = [
        (0, 10.5, 0.10, 48.3, 0.10),
        (1, 10.5, 0.10, 62.1, 0.10),
        (2, 10.5, 0.10, 69.0, 0.15),
        (5, 0.268, 0.15, 7.08, 0.10),
    ];
    for (i, m, m_tolerance, d_quad, d_tolerance) in truth {
        let m_eff = m_rb[(i, i)] + v.added_mass[i];
        let within = |got: f64, want: f64, tolerance: f64| (got / want - 1.0).abs() <= tolerance;
        assert!(
            within(m_eff, m, m_tolerance) && within(v.damping_quadratic[i], d_quad, d_tolerance),
            "DOF {i}: m_eff {m_eff:.3} (simulator {m}), d_quad {:.2} (simulator {d_quad})\n{}",
            v.damping_quadratic[i],
            tail(&log)
        );
        eprintln!(
            "ardusub identify: DOF {i}: m_eff {m_eff:.3} / {m}, d_quad {:.2} / {d_quad}",
            v.damping_quadratic[i]
        );
    }
    assert!(
        log.contains("holdfast design: ardusub-sitl"),
        "the identified design is printed\n{}",
        tail(&log)
    );
}
