//! Shared pieces of the integration tests that start the real binaries: a child-process
//! guard, ephemeral loopback ports, a minimal ground station written with the `mavlink`
//! crate directly (not holdfast's own codec, so the daemon is checked by an independent
//! decoder), and the SITL truth-file reader. Every wait has a deadline.

#![allow(dead_code)]

use std::collections::VecDeque;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use mavlink::dialects::common::*;
use mavlink::{MavHeader, MavlinkReader, MavlinkVersion};

/// Kills and reaps the child when dropped, so a failing test leaves no process behind.
pub struct ChildGuard {
    pub child: Option<Child>,
    pub name: &'static str,
}

impl ChildGuard {
    pub fn spawn(name: &'static str, mut cmd: Command) -> ChildGuard {
        let child = cmd
            .stdin(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {name}: {e}"));
        ChildGuard {
            child: Some(child),
            name,
        }
    }

    /// Waits for the child to exit by itself; panics after `timeout`.
    pub fn wait(&mut self, timeout: Duration) -> std::process::ExitStatus {
        let deadline = Instant::now() + timeout;
        let child = self.child.as_mut().expect("child present");
        loop {
            if let Some(status) = child.try_wait().expect("try_wait") {
                return status;
            }
            if Instant::now() > deadline {
                panic!("{} did not exit within {timeout:?}", self.name);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Sends SIGTERM (the daemon must stop cleanly on it).
    pub fn terminate(&mut self) {
        if let Some(c) = &self.child {
            let _ = Command::new("kill")
                .arg("-TERM")
                .arg(c.id().to_string())
                .status();
        }
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// A UDP port on 127.0.0.1 that was free a moment ago.
pub fn free_udp_port() -> u16 {
    let s = UdpSocket::bind("127.0.0.1:0").expect("bind ephemeral");
    s.local_addr().expect("local addr").port()
}

/// A TCP port on 127.0.0.1 that was free a moment ago.
pub fn free_tcp_port() -> u16 {
    let l = TcpListener::bind("127.0.0.1:0").expect("bind ephemeral");
    l.local_addr().expect("local addr").port()
}

/// A fresh temporary directory for one test.
pub fn temp_dir(tag: &str) -> PathBuf {
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let d = std::env::temp_dir().join(format!("holdfast-it-{tag}-{}-{n}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("create temp dir");
    d
}

/// Starts `holdfast run` with its vehicle link on udpin:127.0.0.1:`vehicle_port`, sending to
/// `gcs`, its state in `dir/state`, plus `extra` arguments; waits for its first HEARTBEAT.
pub fn start_daemon(
    gcs: &mut Gcs,
    vehicle_port: u16,
    dir: &Path,
    extra: &[&std::ffi::OsStr],
) -> ChildGuard {
    let guard = ChildGuard::spawn("holdfast", daemon_command(gcs, vehicle_port, dir, extra));
    gcs.wait_daemon(Duration::from_secs(20));
    guard
}

/// The command line [`start_daemon`] runs (logging at warn).
pub fn daemon_command(
    gcs: &Gcs,
    vehicle_port: u16,
    dir: &Path,
    extra: &[&std::ffi::OsStr],
) -> Command {
    let vehicle = format!("udpin:127.0.0.1:{vehicle_port}");
    daemon_command_on(&vehicle, &gcs.url(), dir, extra)
}

/// `holdfast run` on the given `--vehicle` and `--gcs` URLs, its state in `dir/state`, plus
/// `extra` arguments (logging at warn).
pub fn daemon_command_on(
    vehicle_url: &str,
    gcs_url: &str,
    dir: &Path,
    extra: &[&std::ffi::OsStr],
) -> Command {
    let mut cmd = Command::new(holdfast_bin());
    cmd.arg("run")
        .arg("--vehicle")
        .arg(vehicle_url)
        .arg("--gcs")
        .arg(gcs_url)
        .arg("--state-dir")
        .arg(dir.join("state"))
        .args(extra)
        .env("RUST_LOG", "warn");
    cmd
}

/// config/default.toml with each `(from, to)` replaced once, written to `dir/config.toml`.
pub fn config_file(dir: &Path, edits: &[(&str, &str)]) -> PathBuf {
    config_file_named(dir, "config.toml", edits)
}

/// [`config_file`] written to `dir/name`.
pub fn config_file_named(dir: &Path, name: &str, edits: &[(&str, &str)]) -> PathBuf {
    let mut text = holdfast::config::DEFAULT_TOML.to_string();
    for (from, to) in edits {
        assert!(text.contains(from), "config edit target `{from}` not found");
        text = text.replacen(from, to, 1);
    }
    let path = dir.join(name);
    std::fs::write(&path, text).expect("write config");
    path
}

pub fn holdfast_bin() -> &'static str {
    env!("CARGO_BIN_EXE_holdfast")
}

/// The SITL binary, (re)built by cargo with the profile of this test run so the integration
/// tests never pick up a stale copy (cargo builds only this package's binaries for its tests).
pub fn sitl_bin() -> PathBuf {
    static BUILT: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    BUILT
        .get_or_init(|| {
            let me = PathBuf::from(holdfast_bin());
            let profile_dir = me.parent().expect("bin dir").to_path_buf();
            let profile = if profile_dir.ends_with("release") {
                "release"
            } else {
                "test"
            };
            let status = Command::new(env!("CARGO"))
                .args([
                    "build",
                    "--quiet",
                    "-p",
                    "holdfast-sitl",
                    "--bin",
                    "holdfast-sitl",
                    "--profile",
                    profile,
                ])
                .status()
                .expect("run cargo build for holdfast-sitl");
            assert!(status.success(), "building holdfast-sitl failed");
            let p = profile_dir.join("holdfast-sitl");
            assert!(
                p.exists(),
                "holdfast-sitl binary not found at {}",
                p.display()
            );
            p
        })
        .clone()
}

/// A minimal ground station: system 255, component 190, talking to the daemon on loopback
/// over UDP, or over TCP ([`Gcs::connect_tcp`]).
pub struct Gcs {
    sock: UdpSocket,
    /// Set when connected over TCP: the stream and the bytes of a frame not yet whole.
    tcp: Option<(TcpStream, Vec<u8>)>,
    daemon: Option<SocketAddr>,
    seq: u8,
    queue: VecDeque<(MavHeader, MavMessage)>,
    /// Latest LOCAL_POSITION_NED time (the daemon stamps telemetry with vehicle time).
    pub last_time_boot_ms: u32,
    pub last_heartbeat: Option<HEARTBEAT_DATA>,
    pub statustexts: Vec<String>,
    /// Every datagram received (the last few hundred), for frames the dialect cannot decode.
    pub raw: VecDeque<Vec<u8>>,
}

impl Gcs {
    pub fn new() -> Gcs {
        let sock = UdpSocket::bind("127.0.0.1:0").expect("bind gcs");
        sock.set_read_timeout(Some(Duration::from_millis(50)))
            .expect("timeout");
        Gcs {
            sock,
            tcp: None,
            daemon: None,
            seq: 0,
            queue: VecDeque::new(),
            last_time_boot_ms: 0,
            last_heartbeat: None,
            statustexts: Vec::new(),
            raw: VecDeque::new(),
        }
    }

    /// Bind a specific port (the no-argument daemon sends to 127.0.0.1:14550).
    pub fn bind(port: u16) -> Gcs {
        let g = Gcs::new();
        let sock = UdpSocket::bind(("127.0.0.1", port))
            .unwrap_or_else(|e| panic!("bind 127.0.0.1:{port}: {e}"));
        sock.set_read_timeout(Some(Duration::from_millis(50)))
            .expect("timeout");
        Gcs { sock, ..g }
    }

    /// Connects to a daemon listening with `--gcs tcpin:ADDR`.
    pub fn connect_tcp(addr: SocketAddr) -> Gcs {
        let stream = TcpStream::connect(addr).unwrap_or_else(|e| panic!("connect {addr}: {e}"));
        stream
            .set_read_timeout(Some(Duration::from_millis(50)))
            .expect("timeout");
        Gcs {
            tcp: Some((stream, Vec::new())),
            daemon: Some(addr),
            ..Gcs::new()
        }
    }

    /// Ends a TCP connection (after `send_raw` of half a frame, say).
    pub fn close_tcp(&mut self) {
        if let Some((s, _)) = self.tcp.take() {
            let _ = s.shutdown(std::net::Shutdown::Both);
        }
    }

    /// The `--gcs` argument that makes the daemon send to this station.
    pub fn url(&self) -> String {
        format!("udpout:{}", self.sock.local_addr().expect("addr"))
    }

    fn pump(&mut self) {
        let mut buf = [0u8; 65536];
        if let Some((stream, pending)) = &mut self.tcp {
            if let Ok(n) = stream.read(&mut buf) {
                pending.extend_from_slice(&buf[..n]);
            }
            // Whole frames only; the rest waits for the next read.
            let whole = whole_frames_len(pending);
            let frames: Vec<u8> = pending.drain(..whole).collect();
            if !frames.is_empty() {
                self.take(&frames);
            }
        } else if let Ok((n, from)) = self.sock.recv_from(&mut buf) {
            self.daemon.get_or_insert(from);
            self.take(&buf[..n]);
        }
    }

    /// Decodes one datagram (or a run of whole frames from the TCP stream).
    fn take(&mut self, bytes: &[u8]) {
        if self.raw.len() >= 512 {
            self.raw.pop_front();
        }
        self.raw.push_back(bytes.to_vec());
        let mut reader = MavlinkReader::with_capacity(bytes.len(), bytes);
        while let Ok((h, m)) = reader.read_any_message::<MavMessage>() {
            match &m {
                MavMessage::LOCAL_POSITION_NED(d) => self.last_time_boot_ms = d.time_boot_ms,
                MavMessage::HEARTBEAT(d) if h.system_id == 1 && h.component_id == 1 => {
                    self.last_heartbeat = Some(d.clone())
                }
                MavMessage::STATUSTEXT(d) => self
                    .statustexts
                    .push(d.text.to_str().unwrap_or("?").to_string()),
                _ => {}
            }
            self.queue.push_back((h, m));
        }
    }

    /// Waits for a message `f` accepts; panics with `what` after `timeout`.
    pub fn wait_for<T>(
        &mut self,
        timeout: Duration,
        what: &str,
        f: impl FnMut(&MavHeader, &MavMessage) -> Option<T>,
    ) -> T {
        match self.try_wait_for(timeout, f) {
            Some(t) => t,
            None => panic!(
                "timed out after {timeout:?} waiting for {what}; statustexts so far: {:?}",
                self.statustexts
            ),
        }
    }

    /// Like [`Gcs::wait_for`], but `None` after `timeout`.
    pub fn try_wait_for<T>(
        &mut self,
        timeout: Duration,
        mut f: impl FnMut(&MavHeader, &MavMessage) -> Option<T>,
    ) -> Option<T> {
        let deadline = Instant::now() + timeout;
        loop {
            while let Some((h, m)) = self.queue.pop_front() {
                if let Some(t) = f(&h, &m) {
                    return Some(t);
                }
            }
            if Instant::now() > deadline {
                return None;
            }
            self.pump();
        }
    }

    /// Reads and discards traffic for `d` (keeps the bookkeeping fields current).
    pub fn drain_for(&mut self, d: Duration) {
        let deadline = Instant::now() + d;
        while Instant::now() < deadline {
            self.pump();
            self.queue.clear();
        }
    }

    /// Reads (and discards) traffic until `child` exits by itself, which must be a success
    /// within `budget` (the daemon's telemetry must not pile up meanwhile).
    pub fn drain_until_exit(&mut self, child: &mut ChildGuard, budget: Duration) {
        let deadline = Instant::now() + budget;
        loop {
            self.drain_for(Duration::from_millis(100));
            if let Some(c) = child.child.as_mut()
                && let Some(status) = c.try_wait().expect("try_wait")
            {
                assert!(status.success(), "{} failed: {status}", child.name);
                return;
            }
            assert!(
                Instant::now() < deadline,
                "{} did not finish within {budget:?}",
                child.name
            );
        }
    }

    /// Sends bytes as they are (hand-made or corrupt frames).
    pub fn send_raw(&mut self, bytes: &[u8]) {
        if let Some((stream, _)) = &mut self.tcp {
            stream.write_all(bytes).expect("send");
            return;
        }
        let to = self.daemon.expect("the daemon has sent something first");
        self.sock.send_to(bytes, to).expect("send");
    }

    /// Encodes a MAVLink 2 frame as this station (255/190).
    pub fn encode(&mut self, msg: &MavMessage) -> Vec<u8> {
        let header = MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        let mut buf = Vec::new();
        mavlink::write_versioned_msg(&mut buf, MavlinkVersion::V2, header, msg).expect("encode");
        buf
    }

    pub fn send(&mut self, msg: &MavMessage) {
        let bytes = self.encode(msg);
        self.send_raw(&bytes);
    }

    /// Waits until the daemon is heard (its address is learned from its first datagram).
    pub fn wait_daemon(&mut self, timeout: Duration) -> HEARTBEAT_DATA {
        self.wait_for(timeout, "a HEARTBEAT from 1/1", |h, m| match m {
            MavMessage::HEARTBEAT(d) if h.system_id == 1 && h.component_id == 1 => Some(d.clone()),
            _ => None,
        })
    }

    /// Sends COMMAND_LONG and returns the result of its COMMAND_ACK.
    pub fn command(&mut self, command: MavCmd, p: [f32; 7]) -> MavResult {
        self.send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            param5: p[4],
            param6: p[5],
            param7: p[6],
            command,
            target_system: 1,
            target_component: 1,
            confirmation: 0,
        }));
        self.wait_for(Duration::from_secs(5), "COMMAND_ACK", |_, m| match m {
            MavMessage::COMMAND_ACK(a) if a.command == command => Some(a.result),
            _ => None,
        })
    }

    pub fn arm(&mut self) -> MavResult {
        self.command(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
    }

    /// MAV_CMD_DO_SET_MODE with CUSTOM_MODE_ENABLED and an ArduSub mode number.
    pub fn set_mode(&mut self, custom_mode: u32) -> MavResult {
        self.command(
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, custom_mode as f32, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
    }

    /// SET_POSITION_TARGET_LOCAL_NED, x/y/yaw with z ignored (type_mask 2556).
    pub fn setpoint(&mut self, x_m: f32, y_m: f32, yaw_rad: f32) {
        self.send(&MavMessage::SET_POSITION_TARGET_LOCAL_NED(
            SET_POSITION_TARGET_LOCAL_NED_DATA {
                time_boot_ms: 0,
                x: x_m,
                y: y_m,
                z: 0.0,
                yaw: yaw_rad,
                type_mask: PositionTargetTypemask::from_bits_truncate(2556),
                target_system: 1,
                target_component: 1,
                coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
                ..Default::default()
            },
        ));
    }

    pub fn param_set(&mut self, name: &str, value: f32) -> f32 {
        self.send(&MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: value,
            target_system: 1,
            target_component: 1,
            param_id: name.into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }));
        let name = name.to_string();
        self.wait_for(Duration::from_secs(5), "PARAM_VALUE", move |_, m| match m {
            MavMessage::PARAM_VALUE(p) if p.param_id.to_str().ok() == Some(name.as_str()) => {
                Some(p.param_value)
            }
            _ => None,
        })
    }

    /// Waits for an estimate (LOCAL_POSITION_NED) and returns its position and time.
    pub fn wait_estimate(&mut self, timeout: Duration) -> LOCAL_POSITION_NED_DATA {
        self.wait_for(timeout, "LOCAL_POSITION_NED", |_, m| match m {
            MavMessage::LOCAL_POSITION_NED(d) => Some(d.clone()),
            _ => None,
        })
    }
}

/// Bytes at the front of `b` that are whole MAVLink 2 frames (the daemon sends nothing else).
fn whole_frames_len(b: &[u8]) -> usize {
    let mut at = 0;
    while let (Some(&len), Some(&flags)) = (b.get(at + 1), b.get(at + 2)) {
        let total = 12 + usize::from(len) + if flags & 1 != 0 { 13 } else { 0 };
        if at + total > b.len() {
            break;
        }
        at += total;
    }
    at
}

/// One row of the SITL truth file, by column name.
#[derive(Debug, Clone)]
pub struct TruthRow {
    pub t_s: f64,
    pub x_m: f64,
    pub y_m: f64,
    pub z_m: f64,
    pub yaw_rad: f64,
}

pub fn read_truth(path: &Path) -> Vec<TruthRow> {
    let text = std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("truth file {}: {e}", path.display()));
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .unwrap_or_else(|| panic!("truth file has no column {name}: {header:?}"))
    };
    let (t, x, y, z, yaw) = (
        col("t_s"),
        col("x_m"),
        col("y_m"),
        col("z_m"),
        col("yaw_rad"),
    );
    lines
        .filter(|l| !l.is_empty())
        .map(|l| {
            let v: Vec<f64> = l
                .split(',')
                .map(|c| c.parse().unwrap_or(f64::NAN))
                .collect();
            TruthRow {
                t_s: v[t],
                x_m: v[x],
                y_m: v[y],
                z_m: v[z],
                yaw_rad: v[yaw],
            }
        })
        .collect()
}

/// Mean and RMS of the horizontal distance to (x, y) over rows with t in [from, to].
pub fn offset_stats(rows: &[TruthRow], x: f64, y: f64, from_s: f64, to_s: f64) -> (f64, f64, f64) {
    let sel: Vec<&TruthRow> = rows
        .iter()
        .filter(|r| r.t_s >= from_s && r.t_s <= to_s)
        .collect();
    assert!(
        sel.len() > 10,
        "too few truth rows in [{from_s}, {to_s}]: {}",
        sel.len()
    );
    let n = sel.len() as f64;
    let mx = sel.iter().map(|r| r.x_m).sum::<f64>() / n;
    let my = sel.iter().map(|r| r.y_m).sum::<f64>() / n;
    let mean_offset = ((mx - x).powi(2) + (my - y).powi(2)).sqrt();
    let rms = (sel
        .iter()
        .map(|r| (r.x_m - x).powi(2) + (r.y_m - y).powi(2))
        .sum::<f64>()
        / n)
        .sqrt();
    let max = sel
        .iter()
        .map(|r| ((r.x_m - x).powi(2) + (r.y_m - y).powi(2)).sqrt())
        .fold(0.0, f64::max);
    (mean_offset, rms, max)
}

/// A vehicle played by the test: sends ODOMETRY to the daemon's vehicle port, reads the
/// SET_ACTUATOR_CONTROL_TARGET answers.
pub struct FakeVehicle {
    sock: UdpSocket,
    to: SocketAddr,
    seq: u8,
}

impl FakeVehicle {
    pub fn new(daemon_vehicle_port: u16) -> FakeVehicle {
        let sock = UdpSocket::bind("127.0.0.1:0").expect("bind vehicle");
        sock.set_read_timeout(Some(Duration::from_millis(50)))
            .expect("timeout");
        FakeVehicle {
            sock,
            to: SocketAddr::from(([127, 0, 0, 1], daemon_vehicle_port)),
            seq: 0,
        }
    }

    pub fn send_raw(&self, bytes: &[u8]) {
        self.sock.send_to(bytes, self.to).expect("send");
    }

    /// ODOMETRY at (x, y, 0) NED, heading `yaw`, at rest, with `time_usec`, plus a sub-mm
    /// deterministic jitter: a real sensor never repeats itself exactly, and the daemon
    /// treats a stream of identical values as a frozen sensor.
    pub fn odometry(&mut self, time_usec: u64, x: f32, y: f32, yaw: f32) {
        let jitter = ((time_usec / 20_000) % 7) as f32 * 1e-4;
        let (x, y, yaw) = (x + jitter, y - jitter, yaw + jitter * 0.1);
        let (s, c) = ((yaw / 2.0).sin(), (yaw / 2.0).cos());
        let msg = MavMessage::ODOMETRY(ODOMETRY_DATA {
            time_usec,
            x,
            y,
            z: 0.0,
            q: [c, 0.0, 0.0, s],
            frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
            child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
            pose_covariance: [f32::NAN; 21],
            velocity_covariance: [f32::NAN; 21],
            ..Default::default()
        });
        let header = MavHeader {
            system_id: 1,
            component_id: 197,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        let mut buf = Vec::new();
        mavlink::write_versioned_msg(&mut buf, MavlinkVersion::V2, header, &msg).expect("encode");
        self.send_raw(&buf);
    }

    /// The `time_usec` of every SET_ACTUATOR_CONTROL_TARGET received up to and including the
    /// one answering `time_usec`.
    pub fn commands_through(&mut self, time_usec: u64, timeout: Duration) -> Vec<u64> {
        let mut got = Vec::new();
        self.read_through(time_usec, timeout, |d| got.push(d.time_usec));
        got
    }

    /// The next SET_ACTUATOR_CONTROL_TARGET answering `time_usec`.
    pub fn answer(
        &mut self,
        time_usec: u64,
        timeout: Duration,
    ) -> SET_ACTUATOR_CONTROL_TARGET_DATA {
        self.read_through(time_usec, timeout, |_| {})
    }

    /// Reads thruster commands, each shown to `seen`, until the one answering `time_usec`.
    fn read_through(
        &mut self,
        time_usec: u64,
        timeout: Duration,
        mut seen: impl FnMut(&SET_ACTUATOR_CONTROL_TARGET_DATA),
    ) -> SET_ACTUATOR_CONTROL_TARGET_DATA {
        let deadline = Instant::now() + timeout;
        let mut buf = [0u8; 65536];
        loop {
            assert!(
                Instant::now() < deadline,
                "no thruster command answered time_usec {time_usec}"
            );
            if let Ok((n, _)) = self.sock.recv_from(&mut buf) {
                let mut reader = MavlinkReader::with_capacity(n, &buf[..n]);
                while let Ok((_, m)) = reader.read_any_message::<MavMessage>() {
                    if let MavMessage::SET_ACTUATOR_CONTROL_TARGET(d) = m {
                        seen(&d);
                        if d.time_usec == time_usec {
                            return d;
                        }
                    }
                }
            }
        }
    }
}
