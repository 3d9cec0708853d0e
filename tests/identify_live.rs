//! `holdfast identify --vehicle`: the real binary arms and excites the real `holdfast-sitl`
//! over UDP on loopback. A vehicle with 1.3 times the configured mass and added mass is
//! identified back to its m_eff, and the design made from the identified configuration holds
//! station against that vehicle as well as the design made from the truth. A GCS disarm stops
//! the excitation; a box too small and a thrust too weak to move the vehicle are refused.
//! Each refusal or stop: exit 2, no configuration written.

mod common;

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use common::{ChildGuard, Gcs, config_file_named, free_udp_port, holdfast_bin, sitl_bin, temp_dir};
use holdfast::config::Config;
use mavlink::dialects::common::{MavCmd, MavMessage, MavResult};

const BASE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/config/default.toml");

/// One flight at a time: the simulator is paced (not lockstep), so a second one on the same
/// two cores delays the daemon's answers and the fit sees a different thrust timing.
static ONE_FLIGHT: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn one_flight() -> std::sync::MutexGuard<'static, ()> {
    ONE_FLIGHT.lock().unwrap_or_else(|e| e.into_inner())
}
const MASS_SCALE: f64 = 1.3;

/// [`config_file_named`] with computed replacements.
fn edited(dir: &Path, name: &str, edits: &[(&str, String)]) -> PathBuf {
    let edits: Vec<(&str, &str)> = edits.iter().map(|(f, t)| (*f, t.as_str())).collect();
    config_file_named(dir, name, &edits)
}

fn sitl(config: &Path, port: u16, speed: &str, extra: &[&str]) -> ChildGuard {
    let mut cmd = Command::new(sitl_bin());
    cmd.args(extra)
        .arg("--autopilot")
        .arg(format!("udpout:127.0.0.1:{port}"))
        .arg("--config")
        .arg(config)
        .arg("--speed")
        .arg(speed)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .env("RUST_LOG", "warn");
    ChildGuard::spawn("holdfast-sitl", cmd)
}

/// `holdfast identify --vehicle udpin:127.0.0.1:port --config BASE` plus `args`, its output
/// in `dir/identify.log`.
fn identify(dir: &Path, port: u16, args: &[&str]) -> ChildGuard {
    let log = File::create(dir.join("identify.log")).expect("log file");
    let mut cmd = Command::new(holdfast_bin());
    cmd.arg("identify")
        .arg("--vehicle")
        .arg(format!("udpin:127.0.0.1:{port}"))
        .arg("--config")
        .arg(BASE)
        .args(args)
        .stdout(log.try_clone().expect("log file"))
        .stderr(log)
        .env("RUST_LOG", "warn");
    ChildGuard::spawn("holdfast identify", cmd)
}

fn log(dir: &Path) -> String {
    std::fs::read_to_string(dir.join("identify.log")).unwrap_or_default()
}

/// `values` times [`MASS_SCALE`] as a TOML array.
fn scaled(values: &[f64]) -> String {
    let v: Vec<String> = values
        .iter()
        .map(|x| (MASS_SCALE * x).to_string())
        .collect();
    format!("[{}]", v.join(", "))
}

fn rms_radial_m(config: &Path, vehicle: Option<&Path>) -> f64 {
    let mut cmd = Command::new(holdfast_bin());
    cmd.args(["scenario", "run", "sec41", "--seed", "1", "--config"])
        .arg(config);
    if let Some(v) = vehicle {
        cmd.arg("--vehicle-config").arg(v);
    }
    let out = cmd.output().expect("scenario run");
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(out.status.success(), "scenario run: {text}");
    let rms = text
        .split("RMS radial ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .and_then(|v| v.parse().ok());
    rms.unwrap_or_else(|| panic!("no RMS radial in {text}"))
}

#[test]
fn a_heavier_vehicle_is_identified_and_its_design_holds_as_the_truths() {
    let _flight = one_flight();
    let dir = temp_dir("identify-live");
    let base = Config::load(Some(Path::new(BASE))).expect("base config");
    let v = &base.vehicle;
    // The simulated vehicle: mass, inertia, weight and added mass x1.3, buoyancy following
    // the weight (neutral, as trimmed in the water).
    let offset_n = (MASS_SCALE - 1.0) * v.weight_n;
    let truth = edited(
        &dir,
        "truth-sitl.toml",
        &[
            ("mass_scale = 1.0", format!("mass_scale = {MASS_SCALE}")),
            (
                "added_mass_scale = 1.0",
                format!("added_mass_scale = {MASS_SCALE}"),
            ),
            (
                "buoyancy_offset_n = 0.0",
                format!("buoyancy_offset_n = {offset_n}"),
            ),
        ],
    );
    let port = free_udp_port();
    let out = dir.join("identified.toml");
    let out_s = out.to_str().expect("utf-8 path");
    let mut ident = identify(
        &dir,
        port,
        &[
            "--dofs",
            "x",
            "--box",
            "5",
            "--max-thrust",
            "0.4",
            "--excite-s",
            "180",
            "--out",
            out_s,
        ],
    );
    // Paced, so the arming (on the daemon's 10 Hz tick) comes within a fraction of a simulated
    // second of the first estimate: the same start every run.
    let _sitl = sitl(&truth, port, "20", &[]);
    let status = ident.wait(Duration::from_secs(240));
    let text = log(&dir);
    assert!(status.success(), "identify failed: {text}");
    assert!(dir.join("identified.tlog").exists(), "no run log: {text}");

    let identified = Config::load(Some(&out)).expect("the identified configuration loads");
    let m_eff_true = MASS_SCALE * (v.mass_kg + v.added_mass[0]);
    let m_eff = identified.vehicle.mass_kg + identified.vehicle.added_mass[0];
    assert!(
        (m_eff / m_eff_true - 1.0).abs() < 0.1,
        "surge m_eff {m_eff:.1} kg, truth {m_eff_true:.1} kg: {text}"
    );

    // The truth configuration: the base with the scaled values, flown against the same
    // simulated vehicle as the identified one.
    let design = edited(
        &dir,
        "truth-design.toml",
        &[
            (
                "mass_kg = 800.0",
                format!("mass_kg = {}", MASS_SCALE * v.mass_kg),
            ),
            (
                "weight_n = 7848.0",
                format!("weight_n = {}", MASS_SCALE * v.weight_n),
            ),
            (
                "buoyancy_n = 7848.0",
                format!("buoyancy_n = {}", v.buoyancy_n + offset_n),
            ),
            (
                "added_mass = [",
                format!("added_mass = {} # was [", scaled(v.added_mass.as_slice())),
            ),
            (
                "inertia_kgm2 = [",
                format!(
                    "inertia_kgm2 = {} # was [",
                    scaled(v.inertia_kgm2.as_slice())
                ),
            ),
        ],
    );
    let rms_truth = rms_radial_m(&design, None);
    let rms_identified = rms_radial_m(&out, Some(&truth));
    assert!(
        (rms_identified / rms_truth - 1.0).abs() < 0.1,
        "RMS radial with the identified design {rms_identified:.4} m, with the truth's {rms_truth:.4} m"
    );
}

#[test]
fn a_gcs_disarm_stops_the_excitation_and_nothing_is_written() {
    let _flight = one_flight();
    let dir = temp_dir("identify-disarm");
    let port = free_udp_port();
    let mut gcs = Gcs::new();
    let out = dir.join("identified.toml");
    let gcs_url = gcs.url();
    let mut ident = identify(
        &dir,
        port,
        &[
            "--dofs",
            "x",
            "--gcs",
            &gcs_url,
            "--out",
            out.to_str().expect("utf-8 path"),
        ],
    );
    let _sitl = sitl(Path::new(BASE), port, "10", &[]);
    gcs.wait_for(Duration::from_secs(30), "the excitation", |_, m| match m {
        MavMessage::STATUSTEXT(t) => {
            let s = t.text.to_str().unwrap_or("");
            s.contains("identify: exciting x").then_some(())
        }
        _ => None,
    });
    assert_eq!(
        gcs.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [0.0; 7]),
        MavResult::MAV_RESULT_ACCEPTED
    );
    gcs.wait_for(Duration::from_secs(10), "the stop", |_, m| match m {
        MavMessage::STATUSTEXT(t) => {
            let s = t.text.to_str().unwrap_or("");
            s.contains("identify: stopped").then_some(())
        }
        _ => None,
    });
    let status = ident.wait(Duration::from_secs(30));
    let text = log(&dir);
    assert_eq!(status.code(), Some(2), "{text}");
    assert!(text.contains("excitation stopped: disarmed"), "{text}");
    assert!(
        !out.exists(),
        "a configuration was written from an aborted run"
    );
    assert!(
        dir.join("identified.tlog").exists(),
        "the run's log is kept"
    );
}

#[test]
fn a_box_too_small_or_a_vehicle_that_does_not_move_is_refused() {
    let _flight = one_flight();
    let dir = temp_dir("identify-refused");
    let out = dir.join("identified.toml");
    let out_s = out.to_str().expect("utf-8 path");
    let mut small = identify(&dir, free_udp_port(), &["--box", "0.2", "--out", out_s]);
    assert_eq!(small.wait(Duration::from_secs(10)).code(), Some(2));
    let text = log(&dir);
    assert!(text.contains("--box 0.2 m is too small"), "{text}");
    assert!(!out.exists());
    // The paper AUV does not control z: it cannot be taken to a start depth.
    let mut deep = identify(&dir, free_udp_port(), &["--depth", "5", "--out", out_s]);
    assert_eq!(deep.wait(Duration::from_secs(10)).code(), Some(2));
    let text = log(&dir);
    assert!(
        text.contains("--depth") && text.contains("does not control z"),
        "{text}"
    );
    assert!(!out.exists());

    let port = free_udp_port();
    let mut weak = identify(
        &dir,
        port,
        &[
            "--dofs",
            "x",
            "--max-thrust",
            "0.001",
            "--excite-s",
            "90",
            "--out",
            out_s,
        ],
    );
    // Calm water: nothing but the (too weak) excitation moves it.
    let _sitl = sitl(Path::new(BASE), port, "0", &["--calm"]);
    let status = weak.wait(Duration::from_secs(120));
    let text = log(&dir);
    assert_eq!(status.code(), Some(2), "{text}");
    assert!(
        text.contains("x: velocity never exceeded") && text.contains("nothing written"),
        "{text}"
    );
    assert!(!out.exists());

    // A run too short to fit: the advice names the option that sets its length.
    let port = free_udp_port();
    let mut short = identify(
        &dir,
        port,
        &["--dofs", "x", "--excite-s", "20", "--out", out_s, "--force"],
    );
    let _sitl = sitl(Path::new(BASE), port, "0", &["--calm"]);
    let status = short.wait(Duration::from_secs(120));
    let text = log(&dir);
    assert_eq!(status.code(), Some(2), "{text}");
    assert!(
        text.contains("training windows") && text.contains("a longer --excite-s"),
        "{text}"
    );
    assert!(!out.exists());
}
