//! The daemon's MAVLink behaviour, played by the test on both links (a fake vehicle that
//! sends hand-made ODOMETRY, and a ground station): one COMMAND_ACK per command with the
//! right result, refusals that say why, bad input counted and answered safely, parameters
//! that survive a restart, several ground stations at once.

mod common;

use std::time::Duration;

use common::*;
use mavlink::dialects::common::*;
use mavlink::{MavHeader, MavlinkVersion, MessageData};

const T: Duration = Duration::from_secs(5);

/// Counts the COMMAND_ACKs for `command` arriving within `d`.
fn acks_within(gcs: &mut Gcs, command: MavCmd, d: Duration) -> Vec<MavResult> {
    let deadline = std::time::Instant::now() + d;
    let mut got = Vec::new();
    while let Some(left) = deadline.checked_duration_since(std::time::Instant::now()) {
        if let Some(r) = gcs.try_wait_for(left, |_, m| match m {
            MavMessage::COMMAND_ACK(a) if a.command == command => Some(a.result),
            _ => None,
        }) {
            got.push(r);
        }
    }
    got
}

/// A daemon with this test as its ground station and as its vehicle, after `samples`
/// answered odometry samples: (daemon, station, vehicle, last time_usec).
fn rig(tag: &str, samples: u64) -> (ChildGuard, Gcs, FakeVehicle, u64) {
    let dir = temp_dir(tag);
    let vport = free_udp_port();
    let mut gcs = Gcs::new();
    let daemon = start_daemon(&mut gcs, vport, &dir, &[]);
    let mut v = FakeVehicle::new(vport);
    let t = feed(&mut v, 0, samples);
    (daemon, gcs, v, t)
}

/// Feeds `n` odometry samples at the origin, each answered.
fn feed(v: &mut FakeVehicle, from_usec: u64, n: u64) -> u64 {
    let mut t = from_usec;
    for _ in 0..n {
        t += 20_000;
        v.odometry(t, 0.0, 0.0, 0.0);
        v.answer(t, T);
    }
    t
}

#[test]
fn a_steady_50_hz_stream_gets_exactly_one_command_per_sample() {
    let dir = temp_dir("paced");
    let vport = free_udp_port();
    let mut gcs = Gcs::new();
    let mut cmd = daemon_command(&gcs, vport, &dir, &[]);
    cmd.env("RUST_LOG", "info")
        .stderr(std::process::Stdio::piped());
    let mut daemon = ChildGuard::spawn("holdfast", cmd);
    gcs.wait_daemon(T);
    let mut v = FakeVehicle::new(vport);
    let mut t = feed(&mut v, 0, 20);
    assert_eq!(gcs.arm(), MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(gcs.set_mode(16), MavResult::MAV_RESULT_ACCEPTED);
    // 150 samples paced at 50 Hz, as a vehicle sends them: the control thread is idle when
    // each one comes, and answers it with its own command and nothing else.
    let n = 150;
    let start = std::time::Instant::now();
    for k in 1..=n {
        if let Some(wait) = (start + Duration::from_millis(20 * k))
            .checked_duration_since(std::time::Instant::now())
        {
            std::thread::sleep(wait);
        }
        t += 20_000;
        v.odometry(t, 0.0, 0.0, 0.0);
        assert_eq!(
            v.commands_through(t, T),
            vec![t],
            "sample {k}: exactly one command, its own, and no other"
        );
    }
    daemon.terminate();
    assert!(daemon.wait(T).success());
    let mut log = String::new();
    std::io::Read::read_to_string(
        daemon
            .child
            .as_mut()
            .and_then(|c| c.stderr.as_mut())
            .expect("piped stderr"),
        &mut log,
    )
    .expect("read the daemon's log");
    let line = log
        .lines()
        .find(|l| l.contains("control thread stopped"))
        .unwrap_or_else(|| panic!("no exit line in the log:\n{log}"));
    let answered: Vec<u64> = line
        .split(|c: char| !c.is_ascii_digit())
        .filter_map(|w| w.parse().ok())
        .collect();
    assert_eq!(answered.last(), Some(&(20 + n)), "{line}");
}

#[test]
fn arming_without_an_estimate_is_refused_with_a_reason_then_accepted() {
    let dir = temp_dir("arm");
    let vport = free_udp_port();
    let mut gcs = Gcs::new();
    let _d = start_daemon(&mut gcs, vport, &dir, &[]);
    assert_eq!(gcs.arm(), MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
    gcs.drain_for(Duration::from_millis(200));
    assert!(
        gcs.statustexts.iter().any(|t| t.to_lowercase().contains("estimate") || t.to_lowercase().contains("odometry")),
        "a STATUSTEXT must say why: {:?}",
        gcs.statustexts
    );
    let mut v = FakeVehicle::new(vport);
    feed(&mut v, 0, 20);
    assert_eq!(gcs.arm(), MavResult::MAV_RESULT_ACCEPTED);
    let hb = gcs.wait_daemon(T);
    assert!(
        hb.base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
    );
}

#[test]
fn every_command_gets_exactly_one_ack_with_the_right_result() {
    let dir = temp_dir("acks");
    let vport = free_udp_port();
    let mut gcs = Gcs::new();
    let _d = start_daemon(&mut gcs, vport, &dir, &[]);
    // An unimplemented command: UNSUPPORTED, once.
    gcs.send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        command: MavCmd::MAV_CMD_DO_SET_SERVO,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    }));
    let acks = acks_within(
        &mut gcs,
        MavCmd::MAV_CMD_DO_SET_SERVO,
        Duration::from_millis(800),
    );
    assert_eq!(acks, vec![MavResult::MAV_RESULT_UNSUPPORTED]);
    // An unknown mode number: DENIED, once.
    assert_eq!(gcs.set_mode(77), MavResult::MAV_RESULT_DENIED);
    // A known mode: ACCEPTED, and the heartbeat shows it.
    assert_eq!(gcs.set_mode(4), MavResult::MAV_RESULT_ACCEPTED);
    let hb = gcs.wait_for(T, "HEARTBEAT in GUIDED", |h, m| match m {
        MavMessage::HEARTBEAT(d) if h.system_id == 1 && d.custom_mode == 4 => Some(d.clone()),
        _ => None,
    });
    assert_eq!(hb.mavtype, MavType::MAV_TYPE_SUBMARINE);
    // AUTOPILOT_VERSION on request, with MAVLink 2 in the capabilities.
    let r = gcs.command(
        MavCmd::MAV_CMD_REQUEST_MESSAGE,
        [148.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(r, MavResult::MAV_RESULT_ACCEPTED);
    let caps = gcs.wait_for(T, "AUTOPILOT_VERSION", |_, m| match m {
        MavMessage::AUTOPILOT_VERSION(d) => Some(d.capabilities),
        _ => None,
    });
    assert!(caps.contains(MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2));
    // A command number outside the common dialect (42001): the daemon still answers
    // UNSUPPORTED, with a COMMAND_ACK the dialect cannot name (checked on the raw bytes).
    let mut raw = gcs.encode(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        command: MavCmd::MAV_CMD_USER_1,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    }));
    set_command_field(&mut raw, 42001);
    gcs.raw.clear();
    gcs.send_raw(&raw);
    gcs.drain_for(Duration::from_millis(500));
    let acks: Vec<u8> = gcs
        .raw
        .iter()
        .filter_map(|d| raw_command_ack(d, 42001))
        .collect();
    assert_eq!(
        acks,
        vec![MavResult::MAV_RESULT_UNSUPPORTED as u8],
        "one raw ACK for 42001"
    );
}

/// Rewrites COMMAND_LONG's command (payload bytes 28-29) and fixes the CRC.
fn set_command_field(frame: &mut [u8], command: u16) {
    let len = frame[1] as usize;
    let c = command.to_le_bytes();
    frame[10 + 28] = c[0];
    frame[10 + 29] = c[1];
    let crc = mavlink::calculate_crc(&frame[1..10 + len], COMMAND_LONG_DATA::EXTRA_CRC);
    frame[10 + len] = (crc & 0xff) as u8;
    frame[10 + len + 1] = (crc >> 8) as u8;
}

/// The result byte of a MAVLink 2 COMMAND_ACK (id 77) for `command` in a datagram.
fn raw_command_ack(d: &[u8], command: u16) -> Option<u8> {
    let mut i = 0;
    while i + 12 <= d.len() {
        if d[i] != 0xFD {
            i += 1;
            continue;
        }
        let len = d[i + 1] as usize;
        let id = u32::from_le_bytes([d[i + 7], d[i + 8], d[i + 9], 0]);
        let end = i + 10 + len + 2 + if d[i + 2] & 1 != 0 { 13 } else { 0 };
        if id == 77 && len >= 2 {
            let p = &d[i + 10..i + 10 + len];
            if u16::from_le_bytes([p[0], p[1]]) == command {
                return Some(p.get(2).copied().unwrap_or(0));
            }
        }
        i = end.max(i + 1);
    }
    None
}

#[test]
fn set_mode_message_is_acknowledged_like_do_set_mode() {
    let dir = temp_dir("setmode");
    let vport = free_udp_port();
    let mut gcs = Gcs::new();
    let _d = start_daemon(&mut gcs, vport, &dir, &[]);
    #[allow(deprecated)]
    gcs.send(&MavMessage::SET_MODE(SET_MODE_DATA {
        custom_mode: 4,
        target_system: 1,
        base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    }));
    let acks = acks_within(
        &mut gcs,
        MavCmd::MAV_CMD_DO_SET_MODE,
        Duration::from_millis(800),
    );
    assert_eq!(acks, vec![MavResult::MAV_RESULT_ACCEPTED]);
}

#[test]
fn non_finite_odometry_is_refused_and_still_answered_with_a_safe_command() {
    let (_d, mut gcs, mut v, t) = rig("nan", 50);
    assert_eq!(gcs.arm(), MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(gcs.set_mode(16), MavResult::MAV_RESULT_ACCEPTED);
    let t = feed(&mut v, t, 20);
    // NaN position, then an absurd jump beyond the innovation gate.
    for (i, (x, y)) in [
        (f32::NAN, 0.0),
        (f32::INFINITY, 0.0),
        (1.0e6, -1.0e6),
        (0.0, f32::NAN),
    ]
    .into_iter()
    .enumerate()
    {
        let ts = t + 20_000 * (i as u64 + 1);
        v.odometry(ts, x, y, 0.0);
        let a = v.answer(ts, T);
        for c in a.controls {
            assert!(
                c.is_finite() && (-1.0..=1.0).contains(&c),
                "command {c} for a bad sample"
            );
        }
    }
    gcs.drain_for(Duration::from_millis(300));
    assert!(
        gcs.statustexts
            .iter()
            .any(|s| s.contains("Odometry refused")),
        "refusals are reported: {:?}",
        gcs.statustexts
    );
    // Garbage on the vehicle link is counted and never stops the loop.
    v.send_raw(&[0xFD, 9, 0, 0, 0, 1, 1, 0, 0]);
    v.send_raw(&[0u8; 300]);
    let t2 = t + 200_000;
    let t2 = feed(&mut v, t2, 5);
    assert!(t2 > t);
    let errors = gcs.wait_for(T, "SYS_STATUS with errors_comm > 0", |_, m| match m {
        MavMessage::SYS_STATUS(s) if s.errors_comm > 0 => Some(s.errors_comm),
        _ => None,
    });
    assert!(errors > 0);
}

#[test]
fn ctrl_mode_parameter_is_validated_and_survives_a_restart() {
    let dir = temp_dir("param");
    let vport = free_udp_port();
    {
        let mut gcs = Gcs::new();
        let mut d = start_daemon(&mut gcs, vport, &dir, &[]);
        assert_eq!(gcs.param_set("CTRL_MODE", 1.0), 1.0);
        // Refused: the old value comes back, and a STATUSTEXT says why.
        assert_eq!(gcs.param_set("CTRL_MODE", 7.0), 1.0);
        assert_eq!(gcs.param_set("CTRL_MODE", f32::NAN), 1.0);
        gcs.drain_for(Duration::from_millis(200));
        assert!(
            gcs.statustexts.iter().any(|s| s.contains("CTRL_MODE")),
            "{:?}",
            gcs.statustexts
        );
        d.terminate();
        assert!(d.wait(Duration::from_secs(10)).success(), "SIGTERM exits 0");
    }
    let mut gcs = Gcs::new();
    let _d = start_daemon(&mut gcs, vport, &dir, &[]);
    gcs.send(&MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        param_index: -1,
        target_system: 1,
        target_component: 1,
        param_id: "CTRL_MODE".into(),
    }));
    let v = gcs.wait_for(T, "PARAM_VALUE CTRL_MODE", |_, m| match m {
        MavMessage::PARAM_VALUE(p) if p.param_id.to_str().ok() == Some("CTRL_MODE") => {
            Some(p.clone())
        }
        _ => None,
    });
    assert_eq!(v.param_value, 1.0, "CTRL_MODE persisted in --state-dir");
    assert_eq!(v.param_type, MavParamType::MAV_PARAM_TYPE_REAL32);
}

#[test]
fn two_ground_stations_are_served_at_once_and_a_mavlink1_heartbeat_is_understood() {
    let dir = temp_dir("twogcs");
    let vport = free_udp_port();
    let gport = free_udp_port();
    let mut a = Gcs::new();
    let mut d_cmd = std::process::Command::new(holdfast_bin());
    d_cmd
        .args(["run", "--vehicle"])
        .arg(format!("udpin:127.0.0.1:{vport}"))
        .arg("--gcs")
        .arg(format!("udpin:127.0.0.1:{gport}"))
        .arg("--gcs")
        .arg(a.url())
        .arg("--state-dir")
        .arg(dir.join("state"))
        .env("RUST_LOG", "warn");
    let _d = ChildGuard::spawn("holdfast", d_cmd);
    a.wait_daemon(T);
    // Two stations on the udpin endpoint: one speaks MAVLink 1, one never sends a HEARTBEAT.
    let b = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let c = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut hb1 = Vec::new();
    mavlink::write_versioned_msg(
        &mut hb1,
        MavlinkVersion::V1,
        MavHeader {
            system_id: 254,
            component_id: 190,
            sequence: 0,
        },
        &MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_GCS,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            ..Default::default()
        }),
    )
    .unwrap();
    b.send_to(&hb1, ("127.0.0.1", gport)).unwrap();
    let mut req = Vec::new();
    mavlink::write_versioned_msg(
        &mut req,
        MavlinkVersion::V2,
        MavHeader {
            system_id: 253,
            component_id: 190,
            sequence: 0,
        },
        &MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
        }),
    )
    .unwrap();
    c.send_to(&req, ("127.0.0.1", gport)).unwrap();
    for (name, s) in [("MAVLink 1 station", &b), ("silent station", &c)] {
        s.set_read_timeout(Some(Duration::from_millis(100)))
            .unwrap();
        let deadline = std::time::Instant::now() + T;
        let mut got_v2_heartbeat = false;
        let mut buf = [0u8; 65536];
        while !got_v2_heartbeat {
            assert!(
                std::time::Instant::now() < deadline,
                "{name} got no MAVLink 2 HEARTBEAT"
            );
            if let Ok((_, _)) = s.recv_from(&mut buf) {
                got_v2_heartbeat = buf[0] == 0xFD && buf[7] == 0 && buf[8] == 0 && buf[9] == 0;
            }
        }
    }
}

#[test]
#[allow(deprecated)] // MAV_CMD_GET_HOME_POSITION: superseded, but MAVProxy still polls it
fn ground_station_services_timesync_home_intervals_modes_and_performance() {
    let (_d, mut gcs, mut v, mut t) = rig("services", 60);
    // TIMESYNC: a request (tc1 = 0) is answered with our time and the same ts1.
    gcs.send(&MavMessage::TIMESYNC(TIMESYNC_DATA {
        tc1: 0,
        ts1: 123_456_789,
        target_system: 1,
        target_component: 1,
    }));
    let ts = gcs.wait_for(T, "TIMESYNC reply", |_, m| match m {
        MavMessage::TIMESYNC(d) if d.ts1 == 123_456_789 && d.tc1 > 0 => Some(d.tc1),
        _ => None,
    });
    assert!(ts > 0);
    // HOME_POSITION on MAV_CMD_GET_HOME_POSITION (MAVProxy polls it until answered).
    assert_eq!(
        gcs.command(MavCmd::MAV_CMD_GET_HOME_POSITION, [0.0; 7]),
        MavResult::MAV_RESULT_ACCEPTED
    );
    gcs.wait_for(T, "HOME_POSITION", |_, m| {
        matches!(m, MavMessage::HOME_POSITION(_)).then_some(())
    });
    // The standard modes service: AVAILABLE_MODES lists our five modes.
    assert_eq!(
        gcs.command(
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            [435.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        ),
        MavResult::MAV_RESULT_ACCEPTED
    );
    let mut names = Vec::new();
    while names.len() < 5 {
        let (n, name) = gcs.wait_for(T, "AVAILABLE_MODES", |_, m| match m {
            MavMessage::AVAILABLE_MODES(d) => Some((
                d.number_modes,
                d.mode_name.to_str().unwrap_or("").to_string(),
            )),
            _ => None,
        });
        assert_eq!(n, 5);
        names.push(name);
    }
    assert!(
        names.contains(&"POSHOLD".to_string()) && names.contains(&"GUIDED".to_string()),
        "{names:?}"
    );
    // Performance telemetry: the design's predicted RMS next to the measured one.
    let pred = gcs.wait_for(T, "NAMED_VALUE_FLOAT RMS_PRED", |_, m| match m {
        MavMessage::NAMED_VALUE_FLOAT(d) if d.name.to_str().ok() == Some("RMS_PRED") => {
            Some(d.value)
        }
        _ => None,
    });
    assert!((pred - 0.0419).abs() < 0.001, "RMS_PRED {pred}");
    // SET_MESSAGE_INTERVAL(LOCAL_POSITION_NED, -1) stops that stream for this station only.
    assert_eq!(
        gcs.command(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [32.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        ),
        MavResult::MAV_RESULT_ACCEPTED
    );
    t = feed(&mut v, t, 5);
    gcs.drain_for(Duration::from_millis(300));
    let got = gcs.try_wait_for(Duration::from_millis(800), |_, m| {
        matches!(m, MavMessage::LOCAL_POSITION_NED(_)).then_some(())
    });
    assert!(
        got.is_none(),
        "LOCAL_POSITION_NED still streamed after interval -1"
    );
    assert_eq!(
        gcs.command(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [32.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        ),
        MavResult::MAV_RESULT_ACCEPTED
    );
    let _ = feed(&mut v, t, 5);
    gcs.wait_estimate(T);
}

#[test]
fn a_weight_change_is_redesigned_live_and_a_bad_one_refused_with_the_old_value() {
    let (_d, mut gcs, mut v, t) = rig("redesign", 50);
    assert_eq!(gcs.arm(), MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(gcs.set_mode(16), MavResult::MAV_RESULT_ACCEPTED);
    let t = feed(&mut v, t, 50);
    // Ten times the thrust penalty: a new design, a larger predicted RMS, reported.
    let got = gcs.param_set("R_X", 1.0e-4);
    assert!((got - 1.0e-4).abs() < 1e-9, "R_X echoed: {got}");
    gcs.drain_for(Duration::from_millis(300));
    let text = gcs
        .statustexts
        .iter()
        .find(|s| s.starts_with("R_X set: RMS pos"))
        .cloned()
        .unwrap_or_else(|| panic!("no re-design report: {:?}", gcs.statustexts));
    let nums: Vec<f64> = text
        .split(|c: char| !(c.is_ascii_digit() || c == '.'))
        .filter_map(|w| w.parse().ok())
        .collect();
    assert!(
        nums.len() >= 2 && nums[1] > nums[0],
        "RMS must grow with R: {text}"
    );
    // The loop runs on without a jump: commands stay finite and inside the box.
    let _ = feed(&mut v, t, 20);
    // Out of range: refused, the value in force comes back with the reason.
    assert!((gcs.param_set("R_X", -1.0) - 1.0e-4).abs() < 1e-9);
    gcs.drain_for(Duration::from_millis(200));
    assert!(
        gcs.statustexts
            .iter()
            .any(|s| s.contains("R_X") && s.contains("singular")),
        "{:?}",
        gcs.statustexts
    );
    // Every parameter is listed with a stable count and REAL32.
    gcs.send(&MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
        target_system: 1,
        target_component: 1,
    }));
    let first = gcs.wait_for(T, "PARAM_VALUE", |_, m| match m {
        MavMessage::PARAM_VALUE(p) => Some(p.clone()),
        _ => None,
    });
    assert!(first.param_count >= 40, "count {}", first.param_count);
    assert_eq!(first.param_type, MavParamType::MAV_PARAM_TYPE_REAL32);
}

#[test]
fn manual_sticks_drive_the_thrusters_and_their_loss_stops_them() {
    let (_d, mut gcs, mut v, mut t) = rig("manual", 20);
    assert_eq!(gcs.arm(), MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(gcs.set_mode(19), MavResult::MAV_RESULT_ACCEPTED, "MANUAL");
    let sticks = MavMessage::MANUAL_CONTROL(MANUAL_CONTROL_DATA {
        target: 1,
        x: 500, // half forward
        y: 0,
        z: 500, // neutral heave
        r: 0,
        ..Default::default()
    });
    let mut last = None;
    for _ in 0..20 {
        gcs.send(&sticks);
        // Let the GCS datagram be read before the sample (the vehicle link has priority).
        std::thread::sleep(Duration::from_millis(10));
        t += 20_000;
        v.odometry(t, 0.0, 0.0, 0.0);
        last = Some(v.answer(t, T));
    }
    let c = last.expect("answers").controls;
    // Surge on the vectored X: the front pair pushes forward, the aft pair backward
    // (docs/theory.md sec. 3 TCM row X = [+, +, -, -]); half stick = half of tau_max.
    assert!(
        c[0] > 0.1 && c[1] > 0.1 && c[2] < -0.1 && c[3] < -0.1,
        "surge pattern: {c:?}"
    );
    // Sticks stop: after FS_MAN_TMO (0.5 s) the thrust is zero and a STATUSTEXT says why.
    std::thread::sleep(Duration::from_millis(700));
    t += 20_000;
    v.odometry(t, 0.0, 0.0, 0.0);
    let c = v.answer(t, T).controls;
    assert!(
        c.iter().all(|x| *x == 0.0),
        "zero thrust after stick loss: {c:?}"
    );
    gcs.drain_for(Duration::from_millis(200));
    assert!(
        gcs.statustexts.iter().any(|s| s.contains("sticks lost")),
        "{:?}",
        gcs.statustexts
    );
    // POSHOLD holds where it is.
    assert_eq!(gcs.set_mode(16), MavResult::MAV_RESULT_ACCEPTED);
    let _ = feed(&mut v, t, 10);
}
