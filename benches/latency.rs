//! Odometry -> thruster command round trip of the real `holdfast` daemon over loopback UDP,
//! against a bare UDP echo timed by the same socket in the same run.
//!
//! `cargo bench --bench latency [-- --paced N --back-to-back N --block N]`
//!
//! One run measures two pacings: at a vehicle's 50 Hz (one sample every 20 ms, so every
//! responder is asleep when a sample comes) and back to back (each sample sent when the last
//! answer is in). The bench plays the vehicle (system 1, component 197): one ODOMETRY out,
//! the round trip timed from just before `send_to` to just after the `recv_from` that
//! returns the SET_ACTUATOR_CONTROL_TARGET carrying the same `time_usec`. The baseline is a
//! second process (this binary re-executed with `HOLDFAST_ECHO_PORT` set) that echoes an
//! ODOMETRY-size datagram from a thread blocked in `recv_from`: the shape of the daemon's
//! vehicle link without its work. Daemon and echo are measured in alternating blocks so
//! machine drift hits both alike. The daemon is armed in POSHOLD through a ground station
//! socket the bench binds and drains, so the whole estimator -> integral LQG -> allocation
//! path runs, and it must still be armed in POSHOLD at the end.
//!
//! Both pacings run twice: once quiet, once while the daemon re-designs without pause (a
//! PARAM_SET of a weight, the next as soon as the last is answered; each is a whole design on
//! the daemon's blocking pool, as a re-design at a new operating point is).
//!
//! Printed: p50 and p99 of both, their ratios, and whether the targets hold
//! (p50 <= 2x the echo, p99 <= 3x). Every wait has a deadline; the children are killed when
//! the bench ends or panics.

use std::net::{SocketAddr, UdpSocket};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant};

use mavlink::dialects::common::*;
use mavlink::{MavHeader, MavlinkReader, MavlinkVersion};

/// Env var that turns this binary into the echo server, on this port.
const ECHO_PORT_ENV: &str = "HOLDFAST_ECHO_PORT";
/// A vehicle's odometry period at 50 Hz; also the sample clock the daemon sees.
const PERIOD: Duration = Duration::from_millis(20);
/// How long one sample may wait for its answer before it counts as lost.
const REPLY_DEADLINE: Duration = Duration::from_millis(500);
/// More lost samples than this aborts the run (the daemon is not answering).
const MAX_LOST: usize = 50;
/// The echo server exits by itself after this long without a datagram.
const ECHO_IDLE_EXIT: Duration = Duration::from_secs(30);
/// The targets: daemon / echo at p50 and at p99.
const P50_TARGET: f64 = 2.0;
const P99_TARGET: f64 = 3.0;
/// A weight parameter: each PARAM_SET of it runs a whole design off the control thread.
const REDESIGN_PARAM: &str = "Q_POS_X";

fn main() {
    if let Ok(port) = std::env::var(ECHO_PORT_ENV) {
        return echo_server(port.parse().expect("HOLDFAST_ECHO_PORT: a port number"));
    }
    run(&Options::parse());
}

struct Options {
    /// Samples per side at 50 Hz.
    paced: usize,
    /// Samples per side back to back.
    back_to_back: usize,
    /// Samples per block of one side before the other's.
    block: usize,
}

impl Options {
    fn parse() -> Options {
        let mut o = Options {
            paced: 1500,
            back_to_back: 20_000,
            block: 250,
        };
        let mut args = std::env::args().skip(1);
        while let Some(a) = args.next() {
            let mut num = |name: &str| -> usize {
                args.next()
                    .and_then(|v| v.parse().ok())
                    .unwrap_or_else(|| panic!("{name} needs a number"))
            };
            match a.as_str() {
                "--paced" => o.paced = num("--paced"),
                "--back-to-back" => o.back_to_back = num("--back-to-back"),
                "--block" => o.block = num("--block"),
                "--help" | "-h" => {
                    println!(
                        "latency [--paced N (1500)] [--back-to-back N (20000)] [--block N (250)]"
                    );
                    std::process::exit(0);
                }
                // cargo bench passes --bench; libtest-style filters are ignored.
                _ => {}
            }
        }
        assert!(
            o.paced > 0 && o.back_to_back > 0 && o.block > 0,
            "counts must be > 0"
        );
        o
    }
}

/// Blocking recv_from / send_to, nothing else: the floor for a loopback round trip.
fn echo_server(port: u16) {
    let sock = UdpSocket::bind(("127.0.0.1", port)).expect("echo: bind");
    sock.set_read_timeout(Some(ECHO_IDLE_EXIT))
        .expect("echo: timeout");
    let mut buf = [0u8; 2048];
    while let Ok((n, from)) = sock.recv_from(&mut buf) {
        let _ = sock.send_to(&buf[..n], from);
    }
}

/// Kills and reaps the child when dropped.
struct ChildGuard {
    child: Option<Child>,
    name: &'static str,
}

impl ChildGuard {
    fn spawn(name: &'static str, mut cmd: Command) -> ChildGuard {
        let child = cmd
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {name}: {e}"));
        ChildGuard {
            child: Some(child),
            name,
        }
    }

    fn check_alive(&mut self) {
        if let Some(c) = self.child.as_mut()
            && let Ok(Some(status)) = c.try_wait()
        {
            panic!("{} exited early: {status}", self.name);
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

struct TempDir(PathBuf);

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn free_udp_port() -> u16 {
    let s = UdpSocket::bind("127.0.0.1:0").expect("bind ephemeral");
    s.local_addr().expect("local addr").port()
}

/// The ground station: drains the daemon's telemetry on a thread, keeps its last HEARTBEAT,
/// sends a command and waits for its ACK.
struct Gcs {
    sock: UdpSocket,
    daemon: mpsc::Receiver<SocketAddr>,
    acks: mpsc::Receiver<(MavCmd, MavResult)>,
    /// The daemon's last HEARTBEAT: custom_mode << 8 | armed (u64::MAX before the first).
    heartbeat: Arc<AtomicU64>,
    /// PARAM_VALUE answers for [`REDESIGN_PARAM`]: one per accepted re-design.
    redesigns: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Gcs {
    fn bind() -> Gcs {
        let sock = UdpSocket::bind("127.0.0.1:0").expect("bind gcs");
        sock.set_read_timeout(Some(Duration::from_millis(100)))
            .expect("timeout");
        let rx = sock.try_clone().expect("clone gcs socket");
        let (dtx, daemon) = mpsc::channel();
        let (atx, acks) = mpsc::channel();
        let stop = Arc::new(AtomicBool::new(false));
        let heartbeat = Arc::new(AtomicU64::new(u64::MAX));
        let redesigns = Arc::new(AtomicU64::new(0));
        let (stopping, last, designed) = (stop.clone(), heartbeat.clone(), redesigns.clone());
        let thread = std::thread::spawn(move || {
            let mut buf = [0u8; 65536];
            let mut told = false;
            while !stopping.load(Ordering::Relaxed) {
                let Ok((n, from)) = rx.recv_from(&mut buf) else {
                    continue;
                };
                let mut reader = MavlinkReader::with_capacity(n, &buf[..n]);
                while let Ok((h, m)) = reader.read_any_message::<MavMessage>() {
                    match m {
                        MavMessage::HEARTBEAT(hb) if h.system_id == 1 && h.component_id == 1 => {
                            let armed = hb
                                .base_mode
                                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                            last.store(
                                u64::from(hb.custom_mode) << 8 | u64::from(armed),
                                Ordering::Relaxed,
                            );
                            if !told {
                                told = true;
                                let _ = dtx.send(from);
                            }
                        }
                        MavMessage::COMMAND_ACK(a) => {
                            let _ = atx.send((a.command, a.result));
                        }
                        MavMessage::PARAM_VALUE(p) if p.param_id.to_str() == Ok(REDESIGN_PARAM) => {
                            designed.fetch_add(1, Ordering::Relaxed);
                        }
                        _ => {}
                    }
                }
            }
        });
        Gcs {
            sock,
            daemon,
            acks,
            heartbeat,
            redesigns,
            stop,
            thread: Some(thread),
        }
    }

    fn url(&self) -> String {
        format!("udpout:{}", self.sock.local_addr().expect("addr"))
    }

    fn wait_daemon(&self, timeout: Duration) -> SocketAddr {
        self.daemon
            .recv_timeout(timeout)
            .unwrap_or_else(|_| panic!("no HEARTBEAT from the daemon within {timeout:?}"))
    }

    fn command(&mut self, to: SocketAddr, command: MavCmd, p1: f32, p2: f32) -> MavResult {
        let msg = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: p1,
            param2: p2,
            command,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        });
        let header = MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 0,
        };
        let mut buf = Vec::new();
        mavlink::write_versioned_msg(&mut buf, MavlinkVersion::V2, header, &msg).expect("encode");
        self.sock.send_to(&buf, to).expect("gcs send");
        let deadline = Instant::now() + Duration::from_secs(5);
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.acks.recv_timeout(left) {
                Ok((c, r)) if c == command => return r,
                Ok(_) => {}
                Err(_) => panic!("no COMMAND_ACK for {command:?} within 5 s"),
            }
        }
    }
}

/// Keeps the daemon re-designing: a PARAM_SET of [`REDESIGN_PARAM`] (alternating between two
/// weights), the next one as soon as the daemon has answered the last with its PARAM_VALUE,
/// until dropped. Every design runs on the daemon's blocking pool, beside the vehicle thread.
struct Redesigner {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<u64>>,
}

impl Redesigner {
    fn start(gcs: &Gcs, to: SocketAddr) -> Redesigner {
        let sock = gcs.sock.try_clone().expect("clone gcs socket");
        let answered = gcs.redesigns.clone();
        let stop = Arc::new(AtomicBool::new(false));
        let stopping = stop.clone();
        let thread = std::thread::spawn(move || {
            let mut sent = 0u64;
            let mut buf = Vec::new();
            while !stopping.load(Ordering::Relaxed) {
                let before = answered.load(Ordering::Relaxed);
                let msg = MavMessage::PARAM_SET(PARAM_SET_DATA {
                    param_value: if sent.is_multiple_of(2) { 1.5 } else { 1.0 },
                    target_system: 1,
                    target_component: 1,
                    param_id: REDESIGN_PARAM.into(),
                    param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
                });
                let header = MavHeader {
                    system_id: 255,
                    component_id: 190,
                    sequence: sent as u8,
                };
                buf.clear();
                mavlink::write_versioned_msg(&mut buf, MavlinkVersion::V2, header, &msg)
                    .expect("encode");
                sock.send_to(&buf, to).expect("gcs send");
                sent += 1;
                let deadline = Instant::now() + Duration::from_secs(2);
                while answered.load(Ordering::Relaxed) == before {
                    assert!(
                        Instant::now() < deadline,
                        "no PARAM_VALUE for {REDESIGN_PARAM}"
                    );
                    std::thread::sleep(Duration::from_micros(200));
                }
            }
            sent
        });
        Redesigner {
            stop,
            thread: Some(thread),
        }
    }

    /// Stops and returns how many designs were asked for (each one answered).
    fn finish(mut self) -> u64 {
        self.stop.store(true, Ordering::Relaxed);
        self.thread
            .take()
            .map_or(0, |t| t.join().expect("the re-design driver failed"))
    }
}

impl Drop for Redesigner {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

impl Drop for Gcs {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Tiny deterministic noise (xorshift64*), uniform in [-1, 1).
struct Noise(u64);

impl Noise {
    fn next(&mut self) -> f32 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        let v = self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 40; // 24 bits
        (v as f32 / (1u64 << 23) as f32) - 1.0
    }
}

#[derive(Clone, Copy, PartialEq)]
enum Target {
    Daemon,
    Echo,
}

/// The vehicle: one socket for both targets.
struct Vehicle {
    sock: UdpSocket,
    daemon: SocketAddr,
    echo: SocketAddr,
    time_usec: u64,
    seq: u8,
    noise: Noise,
    buf: Vec<u8>,
    rx: Box<[u8; 65536]>,
    lost: usize,
    /// At 50 Hz: the earliest time of the next send.
    next_send: Option<Instant>,
}

impl Vehicle {
    /// Encodes the next ODOMETRY into `self.buf`; returns its `time_usec`.
    fn next_odometry(&mut self, target: Target) -> u64 {
        // Only the daemon's samples advance its clock: it sees one period between samples.
        if target == Target::Daemon {
            self.time_usec += PERIOD.as_micros() as u64;
        }
        // Within +-1 mm of the origin and +-1 mrad of north: far inside the filter's gate
        // with the declared 5 cm / 0.02 rad standard deviations.
        let mm = 1e-3;
        let half_yaw = 0.5e-3 * self.noise.next();
        let mut pose_covariance = [0.0f32; 21];
        for (i, v) in [
            (0, 2.5e-3),
            (6, 2.5e-3),
            (11, 2.5e-3),
            (15, 1e-4),
            (18, 1e-4),
        ] {
            pose_covariance[i] = v;
        }
        pose_covariance[20] = 4e-4;
        let mut velocity_covariance = [0.0f32; 21];
        velocity_covariance[0] = f32::NAN; // unknown: the daemon uses its configured noise
        let msg = MavMessage::ODOMETRY(ODOMETRY_DATA {
            time_usec: self.time_usec,
            x: mm * self.noise.next(),
            y: mm * self.noise.next(),
            z: mm * self.noise.next(),
            q: [half_yaw.cos(), 0.0, 0.0, half_yaw.sin()],
            pose_covariance,
            velocity_covariance,
            frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
            child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
            ..Default::default()
        });
        let header = MavHeader {
            system_id: 1,
            component_id: 197,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        self.buf.clear();
        mavlink::write_versioned_msg(&mut self.buf, MavlinkVersion::V2, header, &msg)
            .expect("encode odometry");
        self.time_usec
    }

    /// One round trip; `None` if no answer came within [`REPLY_DEADLINE`].
    fn round_trip(&mut self, target: Target) -> Option<Duration> {
        if let Some(next) = &mut self.next_send {
            // Not timed: wait out the period, as a vehicle's odometry comes at its rate.
            let now = Instant::now();
            if *next > now {
                std::thread::sleep(*next - now);
            }
            *next = Instant::now() + PERIOD;
        }
        let t = self.next_odometry(target);
        let to = match target {
            Target::Daemon => self.daemon,
            Target::Echo => self.echo,
        };
        let deadline = Instant::now() + REPLY_DEADLINE;
        let t0 = Instant::now();
        self.sock.send_to(&self.buf, to).expect("vehicle send");
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                self.lost += 1;
                assert!(self.lost <= MAX_LOST, "{} samples unanswered", self.lost);
                return None;
            }
            let _ = self.sock.set_read_timeout(Some(left));
            let Ok((n, from)) = self.sock.recv_from(&mut self.rx[..]) else {
                continue;
            };
            let t1 = Instant::now();
            // Matched after the clock is read: not part of the figure.
            let got = &self.rx[..n];
            let answered = match target {
                Target::Echo => from == to && got == self.buf.as_slice(),
                // A HEARTBEAT on the vehicle link, or a late answer, is not this sample's.
                Target::Daemon => from == to && command_time(got) == Some(t),
            };
            if answered {
                return Some(t1 - t0);
            }
        }
    }

    /// `n` samples per side in alternating blocks: (daemon, echo).
    fn measure(&mut self, n: usize, block: usize, daemon: &mut ChildGuard) -> [Vec<Duration>; 2] {
        let mut out = [Vec::with_capacity(n), Vec::with_capacity(n)];
        let mut done = 0;
        while done < n {
            let k = block.min(n - done);
            out[1].extend((0..k).filter_map(|_| self.round_trip(Target::Echo)));
            out[0].extend((0..k).filter_map(|_| self.round_trip(Target::Daemon)));
            done += k;
            daemon.check_alive();
        }
        out
    }
}

/// `time_usec` of the first SET_ACTUATOR_CONTROL_TARGET in a datagram.
fn command_time(datagram: &[u8]) -> Option<u64> {
    let mut reader = MavlinkReader::with_capacity(datagram.len(), datagram);
    while let Ok((_, m)) = reader.read_any_message::<MavMessage>() {
        if let MavMessage::SET_ACTUATOR_CONTROL_TARGET(d) = m {
            return Some(d.time_usec);
        }
    }
    None
}

/// Nearest-rank percentile `p` of sorted samples, in microseconds.
fn percentile_us(sorted: &[Duration], p: f64) -> f64 {
    let n = sorted.len();
    assert!(n > 0, "no samples");
    let rank = ((p / 100.0) * n as f64).ceil() as usize;
    sorted[rank.clamp(1, n) - 1].as_secs_f64() * 1e6
}

/// Prints one pacing's figures; true if both targets hold.
fn report(name: &str, [mut daemon, mut echo]: [Vec<Duration>; 2]) -> bool {
    daemon.sort_unstable();
    echo.sort_unstable();
    let (d50, d99) = (percentile_us(&daemon, 50.0), percentile_us(&daemon, 99.0));
    let (e50, e99) = (percentile_us(&echo, 50.0), percentile_us(&echo, 99.0));
    let (r50, r99) = (d50 / e50, d99 / e99);
    let verdict = |ok: bool| if ok { "met" } else { "MISSED" };
    println!("{name} (n = {} daemon, {} echo)", daemon.len(), echo.len());
    println!(
        "  p50: daemon {d50:>7.1} us, echo {e50:>7.1} us: {r50:.2}x (target <= {P50_TARGET}x: {})",
        verdict(r50 <= P50_TARGET)
    );
    println!(
        "  p99: daemon {d99:>7.1} us, echo {e99:>7.1} us: {r99:.2}x (target <= {P99_TARGET}x: {})",
        verdict(r99 <= P99_TARGET)
    );
    r50 <= P50_TARGET && r99 <= P99_TARGET
}

fn machine() -> String {
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    let model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|c| {
            c.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|m| m.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let load = std::fs::read_to_string("/proc/loadavg")
        .map(|l| l.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "?".into());
    format!("{cores} cores, {model}, load average {load}")
}

/// config/default.toml with the odometry failsafe at its longest (60 s) and the GCS one off:
/// between its blocks the daemon gets no odometry for seconds at 50 Hz, and no GCS message
/// at all, which would otherwise put it in SURFACE for the rest of the run.
fn bench_config() -> String {
    let shipped = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/config/default.toml"));
    let mut text = shipped.to_string();
    for (from, to) in [
        (
            "\nodometry_timeout_s = 1.0\n",
            "\nodometry_timeout_s = 60.0\n",
        ),
        ("\ngcs_timeout_s = 5.0\n", "\ngcs_timeout_s = 0.0\n"),
    ] {
        assert!(
            text.contains(from),
            "config/default.toml no longer has {from:?}"
        );
        text = text.replacen(from, to, 1);
    }
    text
}

fn run(opts: &Options) {
    println!("holdfast latency: odometry -> SET_ACTUATOR_CONTROL_TARGET over loopback UDP");
    println!("machine: {}", machine());
    let echo_port = free_udp_port();
    let mut echo_cmd = Command::new(std::env::current_exe().expect("current exe"));
    echo_cmd.env(ECHO_PORT_ENV, echo_port.to_string());
    let mut echo = ChildGuard::spawn("echo server", echo_cmd);

    let dir = TempDir(std::env::temp_dir().join(format!(
        "holdfast-latency-{}-{}",
        std::process::id(),
        free_udp_port()
    )));
    std::fs::create_dir_all(&dir.0).expect("create temp dir");
    let config_path = dir.0.join("bench.toml");
    std::fs::write(&config_path, bench_config()).expect("write bench config");
    let mut gcs = Gcs::bind();
    let vehicle_port = free_udp_port();
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_holdfast"));
    cmd.arg("run")
        .arg("--config")
        .arg(&config_path)
        .arg("--vehicle")
        .arg(format!("udpin:127.0.0.1:{vehicle_port}"))
        .arg("--gcs")
        .arg(gcs.url())
        .arg("--state-dir")
        .arg(dir.0.join("state"))
        .env("RUST_LOG", "warn");
    let mut daemon = ChildGuard::spawn("holdfast", cmd);
    let daemon_gcs = gcs.wait_daemon(Duration::from_secs(20));

    let mut v = Vehicle {
        sock: UdpSocket::bind("127.0.0.1:0").expect("bind vehicle"),
        daemon: SocketAddr::from(([127, 0, 0, 1], vehicle_port)),
        echo: SocketAddr::from(([127, 0, 0, 1], echo_port)),
        time_usec: 1_000_000,
        seq: 0,
        noise: Noise(0x9e37_79b9_7f4a_7c15),
        buf: Vec::with_capacity(300),
        rx: Box::new([0u8; 65536]),
        lost: 0,
        next_send: None,
    };
    let deadline = Instant::now() + Duration::from_secs(10);
    while v.round_trip(Target::Echo).is_none() {
        echo.check_alive();
        assert!(Instant::now() < deadline, "the echo server never answered");
    }
    // Warm-up: the filter converges; then armed in POSHOLD, so the whole control path runs.
    for _ in 0..200 {
        v.round_trip(Target::Daemon);
    }
    let arm = gcs.command(daemon_gcs, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0);
    let hold = gcs.command(daemon_gcs, MavCmd::MAV_CMD_DO_SET_MODE, 1.0, 16.0);
    assert!(
        arm == MavResult::MAV_RESULT_ACCEPTED && hold == MavResult::MAV_RESULT_ACCEPTED,
        "the daemon did not arm in POSHOLD (arm {arm:?}, POSHOLD {hold:?})"
    );
    for _ in 0..500 {
        v.round_trip(Target::Daemon);
        v.round_trip(Target::Echo);
    }
    v.lost = 0;
    println!(
        "daemon armed in POSHOLD (estimator + integral LQG + allocation); blocks of {} \
         samples, echo and daemon alternating",
        opts.block
    );

    v.next_send = Some(Instant::now());
    let paced = v.measure(opts.paced, opts.block, &mut daemon);
    v.next_send = None;
    let back_to_back = v.measure(opts.back_to_back, opts.block, &mut daemon);
    // The same samples while the daemon re-designs without pause (echo blocks included, so
    // both sides share the machine with the design).
    let redesigner = Redesigner::start(&gcs, daemon_gcs);
    v.next_send = Some(Instant::now());
    let paced_redesign = v.measure(opts.paced, opts.block, &mut daemon);
    v.next_send = None;
    let b2b_redesign = v.measure(opts.back_to_back, opts.block, &mut daemon);
    let designs = redesigner.finish();
    assert!(designs > 0, "no re-design ran during the re-design phase");

    // A mode change during the run (a failsafe) would have timed another path.
    std::thread::sleep(Duration::from_millis(1100)); // one more HEARTBEAT
    let hb = gcs.heartbeat.load(Ordering::Relaxed);
    assert_eq!(
        hb,
        16 << 8 | 1,
        "the daemon left armed POSHOLD during the run (custom_mode {}, armed {})",
        hb >> 8,
        hb & 1
    );
    println!();
    let ok_paced = report("at 50 Hz (one sample every 20 ms)", paced);
    let ok_b2b = report("back to back", back_to_back);
    println!("while re-designing ({designs} designs, one after the other):");
    let ok_paced_rd = report("at 50 Hz, re-designing", paced_redesign);
    let ok_b2b_rd = report("back to back, re-designing", b2b_redesign);
    println!(
        "unanswered within {REPLY_DEADLINE:?}: {}; machine after the run: {}",
        v.lost,
        machine()
    );
    println!(
        "targets (p50 <= {P50_TARGET}x, p99 <= {P99_TARGET}x the echo, all four cases): {}",
        if ok_paced && ok_b2b && ok_paced_rd && ok_b2b_rd {
            "met"
        } else {
            "MISSED"
        }
    );
}
