//! Runs the real `holdfast-sitl` binary in lockstep against a tiny MAVLink autopilot written
//! here (loopback UDP, ephemeral ports, a deadline on every wait) and checks reproducibility.

use std::io::Read;
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use mavlink::dialects::common::{MavFrame, MavMessage, SET_ACTUATOR_CONTROL_TARGET_DATA};
use mavlink::{MAVLinkV2MessageRaw, MavHeader, MavlinkReader};

const BIN: &str = env!("CARGO_BIN_EXE_holdfast-sitl");
const DEADLINE: Duration = Duration::from_secs(60);

/// Kills the child on drop, so a failing test leaves no process behind.
struct ChildGuard(Child);

impl Drop for ChildGuard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn temp_path(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("holdfast-sitl-{}-{name}", std::process::id()))
}

/// Body-frame P-D on (x, y, yaw) toward the origin, mapped onto the vectored-X thrusters
/// through the transpose of their (orthogonal-row) configuration pattern.
fn pd(o: &mavlink::dialects::common::ODOMETRY_DATA) -> [f32; 8] {
    let q = o.q;
    let yaw = (2.0 * (q[0] * q[3] + q[1] * q[2])).atan2(1.0 - 2.0 * (q[2] * q[2] + q[3] * q[3]));
    let (s, c) = yaw.sin_cos();
    let ex = c * o.x + s * o.y;
    let ey = -s * o.x + c * o.y;
    let fx = -(0.3 * ex + 1.0 * o.vx);
    let fy = -(0.3 * ey + 1.0 * o.vy);
    let fn_ = -(0.5 * yaw + 1.0 * o.yawspeed);
    let mut out = [0.0f32; 8];
    let pattern = [
        [1.0, -1.0, -1.0],
        [1.0, 1.0, 1.0],
        [-1.0, -1.0, 1.0],
        [-1.0, 1.0, -1.0],
    ];
    for (i, p) in pattern.iter().enumerate() {
        out[i] = (p[0] * fx + p[1] * fy + p[2] * fn_).clamp(-1.0, 1.0);
    }
    out
}

struct Run {
    stdout: String,
    answered: u64,
}

/// Starts the binary against an autopilot on an ephemeral port and answers every ODOMETRY.
fn run_sitl(args: &[&str], truth: &Path) -> Run {
    let sock = UdpSocket::bind("127.0.0.1:0").expect("bind autopilot");
    sock.set_read_timeout(Some(Duration::from_millis(100)))
        .expect("timeout");
    let url = format!("udpout:{}", sock.local_addr().expect("addr"));
    let child = Command::new(BIN)
        .args(["--autopilot", &url, "--truth"])
        .arg(truth)
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("start holdfast-sitl");
    let mut guard = ChildGuard(child);
    let start = Instant::now();
    let mut buf = vec![0u8; 65536];
    let mut answered = 0;
    loop {
        assert!(
            start.elapsed() < DEADLINE,
            "holdfast-sitl did not finish within {DEADLINE:?}"
        );
        if let Some(status) = guard.0.try_wait().expect("try_wait") {
            assert!(status.success(), "holdfast-sitl exited with {status}");
            break;
        }
        let Ok((n, from)) = sock.recv_from(&mut buf) else {
            continue;
        };
        let mut r = MavlinkReader::with_capacity(n, &buf[..n]);
        while let Ok((h, msg)) = r.read_any_message::<MavMessage>() {
            assert_eq!((h.system_id, h.component_id), (1, 197), "SITL identity");
            if let MavMessage::ODOMETRY(o) = msg {
                assert_eq!(o.frame_id, MavFrame::MAV_FRAME_LOCAL_NED);
                assert_eq!(o.child_frame_id, MavFrame::MAV_FRAME_BODY_FRD);
                let reply =
                    MavMessage::SET_ACTUATOR_CONTROL_TARGET(SET_ACTUATOR_CONTROL_TARGET_DATA {
                        time_usec: o.time_usec,
                        controls: pd(&o),
                        group_mlx: 0,
                        target_system: 1,
                        target_component: 197,
                    });
                let mut raw = MAVLinkV2MessageRaw::new();
                raw.serialize_message(
                    MavHeader {
                        system_id: 1,
                        component_id: 1,
                        sequence: 0,
                    },
                    &reply,
                );
                // Garbage first: the SITL must count and survive it.
                if answered == 3 {
                    sock.send_to(b"\xfd\x09garbage!", from)
                        .expect("send garbage");
                }
                sock.send_to(raw.raw_bytes(), from).expect("send reply");
                answered += 1;
            }
        }
    }
    let mut stdout = String::new();
    guard
        .0
        .stdout
        .take()
        .expect("stdout")
        .read_to_string(&mut stdout)
        .expect("read stdout");
    Run { stdout, answered }
}

fn field(stdout: &str, key: &str) -> String {
    stdout
        .lines()
        .find_map(|l| l.strip_prefix(&format!("{key}=")))
        .unwrap_or_else(|| panic!("no `{key}=` in the summary:\n{stdout}"))
        .to_string()
}

#[test]
fn lockstep_is_reproducible_per_seed() {
    let (a, b, c) = (temp_path("a.csv"), temp_path("b.csv"), temp_path("c.csv"));
    let args = |seed: &'static str| ["--duration", "20", "--seed", seed, "--current-speed", "0.3"];
    let ra = run_sitl(&args("7"), &a);
    let rb = run_sitl(&args("7"), &b);
    let rc = run_sitl(&args("8"), &c);
    let (ta, tb, tc) = (
        std::fs::read(&a).expect("truth a"),
        std::fs::read(&b).expect("truth b"),
        std::fs::read(&c).expect("truth c"),
    );
    for p in [&a, &b, &c] {
        let _ = std::fs::remove_file(p);
    }
    for r in [&ra, &rb, &rc] {
        assert_eq!(field(&r.stdout, "lockstep_misses"), "0", "{}", r.stdout);
        assert_eq!(field(&r.stdout, "samples_sent"), "1000", "{}", r.stdout);
        assert_eq!(field(&r.stdout, "garbage_frames"), "1", "{}", r.stdout);
        assert_eq!(r.answered, 1000);
        let t: f64 = field(&r.stdout, "sim_time_s").parse().expect("sim_time_s");
        assert!((t - 20.0).abs() < 1e-9, "simulated {t} s, want 20");
        assert!(field(&r.stdout, "real_time_factor").parse::<f64>().is_ok());
    }
    assert!(ta == tb, "same seed, different truth files");
    assert!(ta != tc, "different seeds, identical truth files");
    let text = String::from_utf8(ta).expect("utf8");
    let header = text.lines().next().expect("header");
    assert!(
        header.starts_with("t_s,x_m,y_m,z_m,yaw_rad,u_mps,v_mps,r_radps"),
        "{header}"
    );
    for col in [
        "roll_rad",
        "pitch_rad",
        "w_mps",
        "p_radps",
        "q_radps",
        "thrust0_n",
        "cmd3",
        "current_n_mps",
        "dist_n_nm",
    ] {
        assert!(
            header.split(',').any(|h| h == col),
            "no column {col} in {header}"
        );
    }
    assert_eq!(
        text.lines().count(),
        1 + 1001,
        "header + one row per period + final state"
    );
}

#[test]
fn bad_url_and_bad_config_exit_2_with_a_clear_message() {
    let out = Command::new(BIN)
        .args(["--autopilot", "tcpx:1.2.3.4:5", "--duration", "1"])
        .output()
        .expect("run");
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("bad URL") && err.contains("tcpin:HOST:PORT"),
        "{err}"
    );

    // A tcp: autopilot that refuses: the error names it.
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("free port")
        .port();
    let url = format!("tcp:127.0.0.1:{port}");
    let out = Command::new(BIN)
        .args(["--autopilot", url.as_str(), "--duration", "1"])
        .output()
        .expect("run");
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&format!("cannot connect to {url}")), "{err}");

    let cfg = temp_path("bad.toml");
    std::fs::write(&cfg, "[vehicle]\nmass_kg = -1\n").expect("write");
    let out = Command::new(BIN)
        .args(["--autopilot", "udpout:127.0.0.1:9", "--config"])
        .arg(&cfg)
        .output()
        .expect("run");
    let _ = std::fs::remove_file(&cfg);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("bad.toml"),
        "the ConfigError names the file: {err}"
    );
}
