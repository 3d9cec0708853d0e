//! Sensor, link and actuator faults injected in the SITL (`[sitl.faults]`, dropouts) with the
//! real daemon over loopback, and the expected reaction asserted: on the ground truth, on the
//! daemon's STATUSTEXT / HEARTBEAT, on its refusal counts (NAMED_VALUE_FLOAT ODOM_*) and on the
//! SITL's own exit summary. Each run is a few simulated tens of seconds at `SPEED` x.
//!
//! Time: the failsafe timers (odometry 1 s, GCS link) run on the daemon's wall clock, the
//! faults on simulated time; at `SPEED` = 20 one wall second is 20 simulated seconds.

mod common;

use std::collections::HashMap;
use std::io::Read;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::*;
use mavlink::dialects::common::*;

const SPEED: f64 = 20.0;
const GUIDED: u32 = 4;
const POSHOLD: u32 = 16;
const MANUAL: u32 = 19;
const SURFACE: u32 = 9;

struct Stack {
    gcs: Gcs,
    _daemon: ChildGuard,
    sitl: ChildGuard,
    truth: std::path::PathBuf,
    /// Latest NAMED_VALUE_FLOAT per name.
    named: HashMap<String, f32>,
    /// custom_mode of every daemon HEARTBEAT seen while pumping.
    modes: Vec<u32>,
}

fn start(tag: &str, edits: &[(&str, &str)], duration_s: f64, current: Option<(f64, f64)>) -> Stack {
    let dir = temp_dir(tag);
    let config = config_file(&dir, edits);
    let truth = dir.join("truth.csv");
    let vport = free_udp_port();
    let mut gcs = Gcs::new();
    let daemon = start_daemon(
        &mut gcs,
        vport,
        &dir,
        &["--config".as_ref(), config.as_os_str()],
    );
    let mut cmd = Command::new(sitl_bin());
    cmd.arg("--autopilot")
        .arg(format!("udpout:127.0.0.1:{vport}"))
        .arg("--config")
        .arg(&config)
        .args(["--speed", &SPEED.to_string(), "--seed", "7"])
        .arg("--duration")
        .arg(duration_s.to_string())
        .arg("--truth")
        .arg(&truth)
        .stdout(Stdio::piped())
        .env("RUST_LOG", "warn");
    if let Some((speed, dir_deg)) = current {
        cmd.arg("--current-speed")
            .arg(speed.to_string())
            .arg("--current-dir")
            .arg(dir_deg.to_string());
    }
    let sitl = ChildGuard::spawn("holdfast-sitl", cmd);
    gcs.wait_estimate(Duration::from_secs(20));
    Stack {
        gcs,
        _daemon: daemon,
        sitl,
        truth,
        named: HashMap::new(),
        modes: Vec::new(),
    }
}

impl Stack {
    /// Arms, GUIDED, setpoint (0, 0, 0): the station to keep.
    fn hold_origin(&mut self) {
        assert_eq!(self.gcs.arm(), MavResult::MAV_RESULT_ACCEPTED, "arm");
        assert_eq!(self.gcs.set_mode(GUIDED), MavResult::MAV_RESULT_ACCEPTED);
        self.gcs.setpoint(0.0, 0.0, 0.0);
    }

    /// Reads the daemon's traffic for `d`, keeping NAMED_VALUE_FLOATs and modes.
    fn pump(&mut self, d: Duration) {
        let named = &mut self.named;
        let modes = &mut self.modes;
        let _: Option<()> = self.gcs.try_wait_for(d, |h, m| {
            match m {
                MavMessage::NAMED_VALUE_FLOAT(v) => {
                    let name = v.name.to_str().unwrap_or("?").to_string();
                    named.insert(name, v.value);
                }
                MavMessage::HEARTBEAT(hb) if h.system_id == 1 && h.component_id == 1 => {
                    modes.push(hb.custom_mode)
                }
                _ => {}
            }
            None
        });
    }

    /// Pumps until the SITL exits; its exit summary (`key=value` lines).
    fn finish(&mut self, duration_s: f64) -> HashMap<String, f64> {
        let budget = Duration::from_secs_f64(duration_s / SPEED * 4.0 + 30.0);
        let deadline = Instant::now() + budget;
        loop {
            self.pump(Duration::from_millis(100));
            let c = self.sitl.child.as_mut().expect("sitl");
            if let Some(status) = c.try_wait().expect("try_wait") {
                assert!(status.success(), "holdfast-sitl failed: {status}");
                break;
            }
            assert!(
                Instant::now() < deadline,
                "SITL did not finish in {budget:?}"
            );
        }
        let mut out = String::new();
        if let Some(mut so) = self.sitl.child.as_mut().and_then(|c| c.stdout.take()) {
            so.read_to_string(&mut out).expect("read summary");
        }
        out.lines()
            .filter_map(|l| l.split_once('='))
            .filter_map(|(k, v)| Some((k.to_string(), v.parse().ok()?)))
            .collect()
    }

    /// The daemon's refusal count `name` after the run: waits for the next 1 Hz report.
    fn final_count(&mut self, name: &str) -> f32 {
        self.named.remove(name);
        self.pump(Duration::from_millis(1300));
        *self
            .named
            .get(name)
            .unwrap_or_else(|| panic!("no NAMED_VALUE_FLOAT {name}: {:?}", self.named))
    }

    fn rows(&self) -> Vec<TruthRow> {
        read_truth(&self.truth)
    }

    fn text(&self, needle: &str) -> bool {
        self.gcs.statustexts.iter().any(|t| t.contains(needle))
    }

    fn wait_mode(&mut self, mode: u32, timeout: Duration) -> HEARTBEAT_DATA {
        self.gcs
            .wait_for(timeout, &format!("HEARTBEAT mode {mode}"), |h, m| match m {
                MavMessage::HEARTBEAT(d)
                    if h.system_id == 1 && h.component_id == 1 && d.custom_mode == mode =>
                {
                    Some(d.clone())
                }
                _ => None,
            })
    }

    fn wait_text(&mut self, needle: &str, timeout: Duration) {
        if self.text(needle) {
            return;
        }
        let n = needle.to_string();
        self.gcs.wait_for(timeout, needle, |_, m| match m {
            MavMessage::STATUSTEXT(d) if d.text.to_str().unwrap_or("").contains(&n) => Some(()),
            _ => None,
        });
    }
}

/// 30 % of the samples lost at random: station kept within 10 cm RMS (design: 4.2 cm
/// with every sample; the filter bridges the gaps on its prediction).
#[test]
fn dropouts_of_30_percent_still_hold_station() {
    let d = 50.0;
    let mut s = start(
        "drop30",
        &[("dropout_probability = 0.0", "dropout_probability = 0.3")],
        d,
        None,
    );
    s.hold_origin();
    let summary = s.finish(d);
    let sent = summary["samples_sent"];
    let dropped = summary["samples_dropped"];
    let rate = dropped / (sent + dropped);
    assert!((0.25..0.35).contains(&rate), "dropout rate {rate}");
    let (_, rms, max) = offset_stats(&s.rows(), 0.0, 0.0, 15.0, d);
    eprintln!("30 % dropouts: rms {rms:.4} m, max {max:.4} m");
    assert!(rms < 0.10, "rms {rms}");
    assert!(s.modes.iter().all(|&m| m != SURFACE), "no failsafe");
}

/// Duplicated (same time_usec) and re-sent older samples are refused as out of order,
/// counted one for one, and the station is kept.
#[test]
fn duplicated_and_out_of_order_samples_are_dropped_and_counted() {
    let d = 40.0;
    let mut s = start(
        "dupreorder",
        &[
            ("duplicate_probability = 0.0", "duplicate_probability = 0.2"),
            ("reorder_probability = 0.0", "reorder_probability = 0.2"),
        ],
        d,
        None,
    );
    s.hold_origin();
    let summary = s.finish(d);
    let injected = summary["samples_duplicated"] + summary["samples_reordered"];
    assert!(injected > 500.0, "{summary:?}");
    let counted = f64::from(s.final_count("ODOM_OOO"));
    eprintln!("injected {injected}, refused out of order {counted}");
    assert_eq!(
        counted, injected,
        "every duplicate and stale sample refused"
    );
    let (_, rms, _) = offset_stats(&s.rows(), 0.0, 0.0, 15.0, d);
    eprintln!("dup/reorder: rms {rms:.4} m");
    assert!(rms < 0.10, "rms {rms}");
}

/// A stuck sensor (same values, new time stamps) is detected: STATUSTEXT once, samples
/// refused, and after FS_ODOM_TMO the failsafe SURFACE naming the cause.
#[test]
fn frozen_odometry_is_detected_and_surfaces_after_the_timeout() {
    let d = 120.0;
    let mut s = start(
        "frozen",
        &[
            ("freeze_at_s = -1.0", "freeze_at_s = 20.0"),
            ("freeze_for_s = 0.0", "freeze_for_s = 1000.0"),
        ],
        d,
        None,
    );
    s.hold_origin();
    s.wait_text("Odometry frozen", Duration::from_secs(10));
    let hb = s.wait_mode(SURFACE, Duration::from_secs(10));
    assert_eq!(hb.system_status, MavState::MAV_STATE_CRITICAL);
    assert!(s.text("odometry frozen"), "{:?}", s.gcs.statustexts);
    let frozen_texts = s
        .gcs
        .statustexts
        .iter()
        .filter(|t| t.starts_with("Odometry frozen"))
        .count();
    assert_eq!(frozen_texts, 1, "announced once: {:?}", s.gcs.statustexts);
}

/// NaN position fields: refused and counted, the commands stay finite, no failsafe for a
/// short burst.
#[test]
fn nan_fields_are_refused_and_commands_stay_finite() {
    let d = 40.0;
    let mut s = start(
        "nan",
        &[
            ("nan_at_s = -1.0", "nan_at_s = 20.0"),
            ("nan_for_s = 0.0", "nan_for_s = 0.5"),
        ],
        d,
        None,
    );
    s.hold_origin();
    let summary = s.finish(d);
    assert!(s.modes.iter().all(|&m| m != SURFACE), "no failsafe");
    assert_eq!(summary["samples_nan"], 25.0, "{summary:?}");
    assert_eq!(summary["non_finite_commands"], 0.0, "{summary:?}");
    assert_eq!(f64::from(s.final_count("ODOM_NAN")), summary["samples_nan"]);
    let (_, rms, _) = offset_stats(&s.rows(), 0.0, 0.0, 15.0, d);
    assert!(rms < 0.10, "rms {rms}");
}

/// A short position jump beyond the innovation gate: refused, counted, station kept, no
/// failsafe.
#[test]
fn a_short_position_jump_is_gated_and_counted() {
    let d = 40.0;
    let mut s = start(
        "jumpshort",
        &[
            ("jump_at_s = -1.0", "jump_at_s = 20.0"),
            ("jump_for_s = 0.0", "jump_for_s = 0.1"),
            ("jump_m = [0.0, 0.0, 0.0]", "jump_m = [3.0, 0.0, 0.0]"),
        ],
        d,
        None,
    );
    s.hold_origin();
    let summary = s.finish(d);
    assert!(s.modes.iter().all(|&m| m != SURFACE), "no failsafe");
    assert!(!s.text("Position jump"), "below the stage-1 count");
    assert_eq!(summary["samples_jumped"], 5.0, "{summary:?}");
    assert_eq!(f64::from(s.final_count("ODOM_GATE")), 5.0);
    let (_, rms, max) = offset_stats(&s.rows(), 0.0, 0.0, 15.0, d);
    eprintln!("short jump: rms {rms:.4} m, max {max:.4} m");
    assert!(rms < 0.10 && max < 0.3, "rms {rms} max {max}");
}

/// A persistent jump: stage 1 (STATUSTEXT, hold on the prediction) after FS_GATE_CNT
/// refusals, stage 2 (SURFACE, CRITICAL, quoting "gated") after FS_ODOM_TMO.
#[test]
fn a_persistent_position_jump_triggers_the_staged_failsafe() {
    let d = 120.0;
    let mut s = start(
        "jumplong",
        &[
            ("jump_at_s = -1.0", "jump_at_s = 20.0"),
            ("jump_for_s = 0.0", "jump_for_s = 1000.0"),
            ("jump_m = [0.0, 0.0, 0.0]", "jump_m = [3.0, 0.0, 0.0]"),
        ],
        d,
        None,
    );
    s.hold_origin();
    s.wait_text("Position jump", Duration::from_secs(10));
    let t1 = Instant::now();
    let hb = s.wait_mode(SURFACE, Duration::from_secs(10));
    assert!(
        t1.elapsed() > Duration::from_millis(500),
        "stage 2 waits for the timeout"
    );
    assert_eq!(hb.system_status, MavState::MAV_STATE_CRITICAL);
    s.wait_text("odometry gated", Duration::from_secs(2));
    assert!(
        !s.text("accepted again"),
        "the jumped fix must not be let in as the filter's covariance grows: {:?}",
        s.gcs.statustexts
    );
}

/// GCS silent for FS_GCS_TMO with the surface action: STATUSTEXT and the failsafe SURFACE;
/// a GCS message again says the link is back.
#[test]
fn gcs_link_loss_runs_the_configured_surface_action() {
    let d = 200.0;
    let mut s = start(
        "gcssurface",
        &[
            ("gcs_timeout_s = 5.0", "gcs_timeout_s = 1.0"),
            ("gcs_action = \"poshold\"", "gcs_action = \"surface\""),
        ],
        d,
        None,
    );
    s.hold_origin();
    // The station goes silent (it only listens from now on).
    let t0 = Instant::now();
    let hb = s.wait_mode(SURFACE, Duration::from_secs(5));
    assert!(
        t0.elapsed() >= Duration::from_millis(800),
        "{:?}",
        t0.elapsed()
    );
    assert_eq!(hb.system_status, MavState::MAV_STATE_CRITICAL);
    assert!(s.text("GCS lost"), "{:?}", s.gcs.statustexts);
    s.gcs
        .send(&holdfast::link::convert::ardusub::gcs_heartbeat());
    s.wait_text("GCS link regained", Duration::from_secs(3));
}

/// The default action (poshold): a pilot in MANUAL who loses the link gets POSHOLD.
#[test]
fn gcs_link_loss_in_manual_keeps_station_by_default() {
    let d = 200.0;
    let mut s = start(
        "gcsposhold",
        &[("gcs_timeout_s = 5.0", "gcs_timeout_s = 1.0")],
        d,
        None,
    );
    assert_eq!(s.gcs.arm(), MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(s.gcs.set_mode(MANUAL), MavResult::MAV_RESULT_ACCEPTED);
    let hb = s.wait_mode(POSHOLD, Duration::from_secs(5));
    assert_eq!(hb.system_status, MavState::MAV_STATE_ACTIVE);
    assert!(s.text("GCS lost"), "{:?}", s.gcs.statustexts);
}

/// Station-keeping figures of one run with thruster 2 dying at 10 s in `current` (m/s,
/// deg toward), told (PARAM_SET THR2_HEALTHY 0) at simulated time `tell_at_s` (0: right
/// after arming) or never, over [`from_s`, `d`]: (RMS radial m, max radial m, RMS heading rad).
fn fly_dead_thruster(
    tag: &str,
    tell_at_s: Option<f64>,
    current: (f64, f64),
    from_s: f64,
    d: f64,
) -> (f64, f64, f64) {
    // The station only listens after the setpoint: no GCS link-loss action in a long run.
    let edits = [
        ("dead_thruster = 0", "dead_thruster = 2"),
        ("dead_at_s = 0.0", "dead_at_s = 10.0"),
        ("gcs_timeout_s = 5.0", "gcs_timeout_s = 0.0"),
    ];
    let tag = format!(
        "{tag}{}",
        if tell_at_s.is_some() {
            "told"
        } else {
            "untold"
        }
    );
    let mut s = start(&tag, &edits, d, Some(current));
    s.hold_origin();
    if let Some(at_s) = tell_at_s {
        let deadline = Instant::now() + Duration::from_secs_f64(at_s / SPEED + 10.0);
        while f64::from(s.gcs.last_time_boot_ms) < at_s * 1000.0 {
            assert!(
                Instant::now() < deadline,
                "vehicle time did not reach {at_s} s"
            );
            s.pump(Duration::from_millis(10));
        }
        assert_eq!(s.gcs.param_set("THR2_HEALTHY", 0.0), 0.0);
        s.wait_text("allocating over 3", Duration::from_secs(3));
    }
    s.finish(d);
    assert!(s.modes.iter().all(|&m| m != SURFACE), "no failsafe");
    let rows = s.rows();
    let (_, rms, max) = offset_stats(&rows, 0.0, 0.0, from_s, d);
    let steady: Vec<f64> = rows
        .iter()
        .filter(|r| r.t_s >= from_s && r.t_s <= d)
        .map(|r| r.yaw_rad.sin().atan2(r.yaw_rad.cos()))
        .collect();
    let heading = (steady.iter().map(|y| y * y).sum::<f64>() / steady.len() as f64).sqrt();
    (rms, max, heading)
}

/// Thruster 2 dies at 10 s in a 0.2 m/s current. Told (PARAM_SET THR2_HEALTHY 0), the
/// allocator redistributes over the other three and the station is kept; untold, the
/// daemon keeps commanding the dead one and holds worse.
#[test]
fn a_dead_thruster_told_to_the_daemon_is_allocated_around() {
    let d = 60.0;
    let (told, told_max, _) = fly_dead_thruster("dead02", Some(0.0), (0.2, 45.0), 15.0, d);
    let (untold, untold_max, _) = fly_dead_thruster("dead02", None, (0.2, 45.0), 15.0, d);
    eprintln!(
        "dead thruster: told rms {told:.4} m (max {told_max:.3}), untold rms {untold:.4} m (max {untold_max:.3})"
    );
    assert!(told < 0.10, "told rms {told}");
    assert!(told < untold, "told {told} vs untold {untold}");
}

/// Thruster 2 dies at 10 s in the paper's sec. 4.2 current (0.5 m/s toward 45 deg, 45 deg
/// off the bow) and is reported dead as it dies. The three left hold this current at 84 % of
/// their limit and the transient takes them past it: the allocation meets the yaw moment
/// first, so the heading is kept and the station regained. Over the window of the sec. 4.2
/// evidence (150-300 s) told is not worse than untold (within 1 cm, the noise of a hold to
/// about 5 cm).
#[test]
fn a_dead_thruster_told_in_a_half_metre_current_holds_no_worse_than_untold() {
    let (d, from_s) = (300.0, 150.0);
    let told = fly_dead_thruster("dead05", Some(10.0), (0.5, 45.0), from_s, d);
    let untold = fly_dead_thruster("dead05", None, (0.5, 45.0), from_s, d);
    eprintln!(
        "dead thruster, 0.5 m/s: told rms {:.4} m (max {:.3}, heading rms {:.3} rad), \
         untold rms {:.4} m (max {:.3}, heading rms {:.3} rad)",
        told.0, told.1, told.2, untold.0, untold.1, untold.2
    );
    assert!(
        told.0 < 0.15 && told.1 < 0.5,
        "told rms {} max {}",
        told.0,
        told.1
    );
    assert!(told.2 < 0.1, "told heading rms {}", told.2);
    assert!(
        told.0 <= untold.0 + 0.01,
        "told {} vs untold {}",
        told.0,
        untold.0
    );
}

/// In process: two of the paper AUV's four thrusters marked dead leave x, y, yaw
/// uncontrollable, so the armed core enters the failsafe SURFACE (CRITICAL) with a STATUSTEXT,
/// and the dead thrusters' commands are 0.
#[test]
fn thrusters_that_cannot_hold_the_dofs_surface() {
    use holdfast::daemon::core::{Core, Sender};
    use holdfast::types::{GcsOut, GcsRequest, Mode, Odometry, SystemStatus};
    use nalgebra::Vector3;
    let mut config = holdfast::config::Config::builtin_default().expect("default");
    config.vehicle.thrusters[0].healthy = false;
    config.vehicle.thrusters[1].healthy = false;
    let mut core = Core::new(config, &Default::default()).expect("core");
    let t0 = Instant::now();
    let odo = |k: u64| Odometry {
        time_usec: 20_000 * k,
        position_ned_m: Vector3::new(0.01 * (k % 3) as f64, 0.0, 0.0),
        roll_rad: 0.0,
        pitch_rad: 0.0,
        yaw_rad: 0.0,
        velocity_body_mps: Vector3::zeros(),
        rates_body_radps: Vector3::zeros(),
        position_variance_m2: Some(Vector3::repeat(0.0025)),
        yaw_variance_rad2: Some(0.0004),
        velocity_variance: None,
    };
    for k in 1..5 {
        core.on_odometry(t0 + Duration::from_millis(20 * k), &odo(k));
    }
    let sender = Sender {
        system: 255,
        component: 190,
    };
    let now = t0 + Duration::from_millis(100);
    core.on_gcs(now, sender, GcsRequest::Arm { force: false }, Some(400));
    let tick = core.tick(now, 0, &Default::default(), 0);
    let texts: Vec<String> = tick
        .out
        .iter()
        .filter_map(|o| match o {
            GcsOut::StatusText { text, .. } => Some(text.clone()),
            _ => None,
        })
        .collect();
    assert!(
        texts.iter().any(|t| t.contains("thrusters insufficient")),
        "{texts:?}"
    );
    let step = core.on_odometry(now + Duration::from_millis(20), &odo(6));
    let cmd = step.command.expect("answered");
    assert_eq!(cmd.controls[0], 0.0);
    assert_eq!(cmd.controls[1], 0.0);
    let tick = core.tick(now + Duration::from_secs(1), 0, &Default::default(), 0);
    let hb = tick.heartbeat.expect("heartbeat");
    assert_eq!(hb.mode, Mode::Surface);
    assert_eq!(hb.system_status, SystemStatus::Critical);
}
