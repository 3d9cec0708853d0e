//! The byte-stream links with the real binaries: `holdfast` and `holdfast-sitl` in a closed
//! loop over loopback TCP (one listens with `tcpin:`, the other connects with `tcp:`) and over
//! a serial line (two pseudo-terminals joined by this test), each reaching an estimate, arming,
//! taking a setpoint and holding it; then bad input on the new links: junk and a peer closing
//! mid-frame on a TCP ground-station link, a serial device that goes away, and a refused
//! `tcp:` connection at start-up. Loopback only; every wait has a deadline.

mod common;

use std::io::{BufRead, BufReader, Read, Write};
use std::net::SocketAddr;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::*;
use mavlink::dialects::common::*;
use serialport::{SerialPort, TTYPort};

const T: Duration = Duration::from_secs(20);
/// Simulated seconds per wall second.
const SPEED: f64 = 20.0;
/// Simulated seconds the SITL runs.
const DURATION_S: f64 = 100.0;
const SETPOINT: (f32, f32, f32) = (1.0, -0.5, 0.3);

/// Held while a child is started or while a pseudo-terminal's descriptors are not yet
/// close-on-exec: a child that inherited a terminal's master would keep it open, and the
/// device would never go away.
static SPAWN: Mutex<()> = Mutex::new(());

fn spawn(name: &'static str, cmd: Command) -> ChildGuard {
    let _held = SPAWN.lock().unwrap_or_else(|e| e.into_inner());
    ChildGuard::spawn(name, cmd)
}

/// The daemon's stderr lines, collected on a thread (the warnings the links log).
fn collect_stderr(child: &mut ChildGuard) -> Arc<Mutex<Vec<String>>> {
    let lines = Arc::new(Mutex::new(Vec::new()));
    let stderr = child
        .child
        .as_mut()
        .and_then(|c| c.stderr.take())
        .expect("stderr piped");
    let sink = lines.clone();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            sink.lock().unwrap_or_else(|e| e.into_inner()).push(line);
        }
    });
    lines
}

fn logged(lines: &Mutex<Vec<String>>, what: &str) -> bool {
    lines
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .iter()
        .any(|l| l.contains(what))
}

/// Starts the daemon on `vehicle_url` with `gcs` as its ground station, then the SITL on
/// `autopilot_url`; arms, takes GUIDED and a setpoint, and checks that the vehicle holds it
/// (from the SITL's ground truth). Returns the daemon (still running) and its stderr.
fn hold_over(
    tag: &str,
    vehicle_url: &str,
    autopilot_url: &str,
) -> (ChildGuard, Gcs, Arc<Mutex<Vec<String>>>) {
    let dir = temp_dir(tag);
    let truth = dir.join("truth.csv");
    let mut gcs = Gcs::new();
    let mut cmd = daemon_command_on(vehicle_url, &gcs.url(), &dir, &[]);
    cmd.stderr(Stdio::piped());
    let mut daemon = spawn("holdfast", cmd);
    let log = collect_stderr(&mut daemon);
    gcs.wait_daemon(T);

    let sitl = {
        let _held = SPAWN.lock().unwrap_or_else(|e| e.into_inner());
        sitl_bin()
    };
    let mut sitl_cmd = Command::new(sitl);
    sitl_cmd
        .arg("--autopilot")
        .arg(autopilot_url)
        .arg("--speed")
        .arg(SPEED.to_string())
        .arg("--seed")
        .arg("7")
        .arg("--duration")
        .arg(DURATION_S.to_string())
        .arg("--truth")
        .arg(&truth)
        .env("RUST_LOG", "warn");
    let mut sitl = spawn("holdfast-sitl", sitl_cmd);

    gcs.wait_estimate(T);
    assert_eq!(gcs.arm(), MavResult::MAV_RESULT_ACCEPTED, "arm");
    assert_eq!(gcs.set_mode(4), MavResult::MAV_RESULT_ACCEPTED, "GUIDED");
    gcs.drain_for(Duration::from_millis(100));
    let t0 = f64::from(gcs.last_time_boot_ms) / 1000.0;
    let (x, y, yaw) = SETPOINT;
    gcs.setpoint(x, y, yaw);
    gcs.drain_until_exit(
        &mut sitl,
        Duration::from_secs_f64(DURATION_S / SPEED * 4.0 + 60.0),
    );

    let rows = read_truth(&truth);
    let end_s = rows.last().map_or(0.0, |r| r.t_s);
    assert!(
        end_s > t0 + 60.0,
        "the run outlasts the settling: setpoint at {t0:.1} s, end {end_s:.1} s"
    );
    let (mean, rms, _) = offset_stats(&rows, f64::from(x), f64::from(y), t0 + 50.0, end_s);
    assert!(
        mean < 0.1 && rms < 0.2,
        "held over {vehicle_url}: mean offset {mean:.3} m, RMS {rms:.3} m (want < 0.1, < 0.2)"
    );
    (daemon, gcs, log)
}

#[test]
fn tcp_closed_loop_reaches_an_estimate_arms_and_holds_a_setpoint() {
    let port = free_tcp_port();
    let (_daemon, _gcs, log) = hold_over(
        "tcp",
        &format!("tcpin:127.0.0.1:{port}"),
        &format!("tcp:127.0.0.1:{port}"),
    );
    assert!(!logged(&log, "panicked"), "no panic");
}

/// Two pseudo-terminals whose master sides this test joins, byte for byte, until stopped:
/// a serial cable between the daemon (on one slave) and the SITL (on the other).
struct NullModem {
    devices: [String; 2],
    stop: Arc<AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
    /// The slave ends held open, so a master never reads a hang-up before its program opens.
    _slaves: Vec<TTYPort>,
}

impl NullModem {
    fn new() -> NullModem {
        let _held = SPAWN.lock().unwrap_or_else(|e| e.into_inner());
        // `pair` opens without close-on-exec; its clones are close-on-exec, the originals are
        // closed before any child starts.
        let cloexec = |p: &TTYPort| p.try_clone_native().expect("clone pty");
        let (a, a_slave) = TTYPort::pair().expect("pty pair a");
        let (b, b_slave) = TTYPort::pair().expect("pty pair b");
        let devices = [
            a_slave.name().expect("pty a name"),
            b_slave.name().expect("pty b name"),
        ];
        let slaves = vec![cloexec(&a_slave), cloexec(&b_slave)];
        let ends = [(cloexec(&a), cloexec(&b)), (cloexec(&b), cloexec(&a))];
        drop((a, b, a_slave, b_slave));
        let stop = Arc::new(AtomicBool::new(false));
        let mut threads = Vec::new();
        for (mut from, mut to) in ends {
            let stop = stop.clone();
            threads.push(std::thread::spawn(move || {
                let _ = from.set_timeout(Duration::from_millis(50));
                let mut buf = [0u8; 4096];
                while !stop.load(Ordering::Relaxed) {
                    match from.read(&mut buf) {
                        Ok(n) if n > 0 => {
                            if to.write_all(&buf[..n]).is_err() {
                                return;
                            }
                        }
                        Ok(_) => {}
                        // Nobody on the slave side yet (a hang-up): wait, do not spin.
                        Err(_) => std::thread::sleep(Duration::from_millis(10)),
                    }
                }
            }));
        }
        NullModem {
            devices,
            stop,
            threads,
            _slaves: slaves,
        }
    }

    /// Pulls the cable and closes both terminals: their devices go away.
    fn cut(mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

#[test]
fn serial_closed_loop_holds_a_setpoint_and_survives_the_device_going_away() {
    let modem = NullModem::new();
    let daemon_tty = modem.devices[0].clone();
    let (mut daemon, mut gcs, log) = hold_over(
        "serial",
        &format!("serial:{daemon_tty}:115200"),
        &format!("serial:{}:115200", modem.devices[1]),
    );
    modem.cut();

    // The daemon reports the loss, keeps running and keeps its state (still armed, still
    // answering its ground station).
    let deadline = Instant::now() + T;
    while !logged(&log, "lost") {
        assert!(
            Instant::now() < deadline,
            "no warning that the line was lost: {:?}",
            log.lock().unwrap_or_else(|e| e.into_inner())
        );
        gcs.drain_for(Duration::from_millis(100));
    }
    assert!(
        logged(&log, &format!("serial:{daemon_tty}:115200")),
        "the warning names the link"
    );
    gcs.drain_for(Duration::from_millis(1500));
    still_serving(&mut daemon, &mut gcs, "after the line went away");
    assert!(!logged(&log, "panicked"), "no panic");
}

/// The daemon runs, keeps its state (still armed) and answers `gcs` (a PARAM_SET).
fn still_serving(daemon: &mut ChildGuard, gcs: &mut Gcs, when: &str) {
    let hb = gcs.wait_daemon(T);
    assert!(
        hb.base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
        "still armed {when}: {hb:?}"
    );
    assert_eq!(gcs.param_set("CTRL_MODE", 2.0), 2.0, "answering {when}");
    if let Some(c) = daemon.child.as_mut() {
        assert!(
            c.try_wait().expect("try_wait").is_none(),
            "the daemon runs {when}"
        );
    }
}

/// SYS_STATUS `errors_comm` as the daemon reports it now.
fn errors_comm(gcs: &mut Gcs) -> u16 {
    gcs.wait_for(T, "SYS_STATUS", |_, m| match m {
        MavMessage::SYS_STATUS(s) => Some(s.errors_comm),
        _ => None,
    })
}

#[test]
fn a_tcp_ground_station_sending_junk_then_frames_and_closing_mid_frame() {
    let dir = temp_dir("tcp-gcs");
    let port = free_tcp_port();
    let url = format!("tcpin:127.0.0.1:{port}");
    let mut daemon = spawn("holdfast", daemon_command_on("sim", &url, &dir, &[]));
    let addr: SocketAddr = ([127, 0, 0, 1], port).into();
    let deadline = Instant::now() + T;
    let mut gcs = loop {
        if std::net::TcpStream::connect(addr).is_ok() {
            break Gcs::connect_tcp(addr);
        }
        assert!(Instant::now() < deadline, "daemon not listening on {url}");
        std::thread::sleep(Duration::from_millis(50));
    };
    gcs.wait_daemon(T);
    gcs.wait_estimate(T);
    let before = errors_comm(&mut gcs);

    // Junk with stray start-of-frame markers, then valid frames: the junk is counted, the
    // frames are acted on.
    let junk = [
        0x00, 0x42, 0xFE, 200, 1, 2, 3, 0, 0x13, 0xFD, 250, 0, 0, 0, 1, 1, 9, 9, 9,
    ];
    gcs.send_raw(&junk);
    assert_eq!(gcs.arm(), MavResult::MAV_RESULT_ACCEPTED, "arm after junk");
    let deadline = Instant::now() + T;
    while errors_comm(&mut gcs) <= before {
        assert!(Instant::now() < deadline, "junk not counted in errors_comm");
    }
    let after_junk = errors_comm(&mut gcs);

    // Half a frame, then the peer goes away: counted; the daemon keeps its state and a new
    // connection is served.
    let half = gcs.encode(&MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()));
    gcs.send_raw(&half[..half.len() / 2]);
    gcs.close_tcp();
    let mut again = Gcs::connect_tcp(addr);
    still_serving(
        &mut daemon,
        &mut again,
        "to a new peer after one closed mid-frame",
    );
    let deadline = Instant::now() + T;
    while errors_comm(&mut again) <= after_junk {
        assert!(
            Instant::now() < deadline,
            "the cut-off frame is not counted"
        );
    }
}

#[test]
fn a_refused_tcp_connection_or_a_bad_url_at_start_up_exits_2_naming_it() {
    let dir = temp_dir("tcp-refused");
    let port = free_tcp_port();
    let cases = [
        (
            format!("tcp:127.0.0.1:{port}"),
            format!("udpout:127.0.0.1:{}", free_udp_port()),
            "cannot connect",
        ),
        (
            "sim".to_string(),
            "serial:/dev/holdfast-no-such-tty:57600".to_string(),
            "cannot open",
        ),
        (
            "tcpin:127.0.0.1:99999".to_string(),
            format!("udpout:127.0.0.1:{}", free_udp_port()),
            "bad port",
        ),
    ];
    for (vehicle, gcs, reason) in cases {
        let mut cmd = daemon_command_on(&vehicle, &gcs, &dir, &[]);
        cmd.stdin(Stdio::null());
        let out = {
            let _held = SPAWN.lock().unwrap_or_else(|e| e.into_inner());
            cmd.output().expect("run holdfast")
        };
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{vehicle} / {gcs}: {stderr}");
        let url = if vehicle == "sim" { &gcs } else { &vehicle };
        assert!(
            stderr.contains(url.as_str()) && stderr.contains(reason),
            "the error names {url} and why ({reason}): {stderr}"
        );
    }
}

#[test]
fn a_tcp_ground_station_link_is_signed_like_a_udp_one() {
    use holdfast::link::codec::{Decoder, Encoder, Signature};
    use holdfast::link::signing::{Signing, parse_key};
    const KEY_HEX: &str = "4f1c0a5e9d2b7c3a18e6f0d4b2a97c51e3d8f6a0b4c2e9d7a5f3c1b0e8d6a4f2";
    let dir = temp_dir("tcp-signed");
    let key_file = dir.join("gcs.key");
    std::fs::write(&key_file, format!("{KEY_HEX}\n")).expect("write key");
    let signing = || Arc::new(Signing::new(parse_key(KEY_HEX).expect("key"), 0));
    let port = free_tcp_port();
    let url = format!("tcpin:127.0.0.1:{port}");
    let extra = ["--signing-key".as_ref(), key_file.as_os_str()];
    let _daemon = spawn("holdfast", daemon_command_on("sim", &url, &dir, &extra));
    let addr: SocketAddr = ([127, 0, 0, 1], port).into();
    let deadline = Instant::now() + T;
    while std::net::TcpStream::connect(addr).is_err() {
        assert!(Instant::now() < deadline, "daemon not listening on {url}");
        std::thread::sleep(Duration::from_millis(50));
    }
    let mut gcs = Gcs::connect_tcp(addr);
    gcs.wait_daemon(T);

    // What it sends is signed with the key.
    let mut verify = Decoder::with_signing(signing());
    let received: Vec<u8> = gcs.raw.iter().flatten().copied().collect();
    let verified = verify
        .decode(&received)
        .into_iter()
        .filter(|f| matches!(f, Ok(f) if matches!(f.signature, Signature::Verified { .. })))
        .count();
    assert!(
        verified > 0,
        "no verified frame in {} bytes",
        received.len()
    );
    assert_eq!(verify.stats().bad_signature, 0);

    // An unsigned command is not acted on; a signed one is.
    gcs.wait_estimate(T);
    let arm = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: 1.0,
        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    });
    gcs.send(&arm);
    let ack = |_: &_, m: &MavMessage| match m {
        MavMessage::COMMAND_ACK(a) if a.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
            Some(a.result)
        }
        _ => None,
    };
    assert_eq!(
        gcs.try_wait_for(Duration::from_secs(2), ack),
        None,
        "unsigned arm acted on"
    );
    let signed = Encoder::new(255, 190)
        .with_signing(signing(), 0)
        .encode(&arm);
    gcs.send_raw(&signed);
    assert_eq!(
        gcs.try_wait_for(Duration::from_secs(5), ack),
        Some(MavResult::MAV_RESULT_ACCEPTED),
        "signed arm"
    );
}
