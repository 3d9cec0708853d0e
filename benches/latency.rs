//! Odometry -> thruster command latency of the real `holdfast` daemon over loopback UDP,
//! beside a bare UDP echo measured by the same sender socket in the same run.
//!
//! `cargo bench --bench latency [-- --samples N --warmup N --block N --disarmed --no-stages
//! --pin-apart --period-us N]` (or `HOLDFAST_LATENCY_SAMPLES=N`, `HOLDFAST_LATENCY_PIN_APART=1`).
//! By default each sample goes out as soon as the last answer is in (a ping-pong: the work a
//! responder does after its answer is charged to the next sample when both share a CPU, and
//! the kernel may place them apart). `--period-us N` paces the samples, at most one every
//! N us, as a vehicle's odometry comes at its rate (50 Hz: 20000): every responder is then
//! asleep when a sample arrives and has finished what it does after its answer.
//! `HOLDFAST_LATENCY_DAEMON=PATH` times another build of `holdfast` (an A/B against the echo
//! of the same run). `--pin-apart` puts the bench on CPU 0 and the three responders on CPU 1 (`taskset`): on a
//! 2-vCPU VM the unpinned placement is the hypervisor's (docs/benchmarks.md, "Latency"). The bench plays the vehicle (system 1, component 197):
//! one ODOMETRY out, wait for the SET_ACTUATOR_CONTROL_TARGET carrying the same `time_usec`,
//! round trip timed with `Instant` from just before `send_to` to just after the matching
//! `recv_from` returns. The echo baseline is a second process (this binary re-executed with
//! `HOLDFAST_ECHO=1`): a blocking UDP echo server, sent an ODOMETRY-size datagram, the shape
//! of the daemon's vehicle link (a thread blocked in `recvfrom`). A third process
//! (`HOLDFAST_ECHO=tokio`) is a tokio echo (current-thread runtime, one task `select!`ing over
//! the socket and a 10 Hz interval): what an async runtime in the path would cost. All three are measured in
//! alternating blocks (default 1000 samples each) so machine drift hits them alike. By default
//! the daemon is armed in POSHOLD through a GCS socket the bench binds and drains, so the full
//! estimator -> integral LQG -> allocation path runs. At the end the same path is timed
//! in-process (decode, `Core::on_odometry` to its command and whole, encode) without sockets
//! or runtime: warm, with the caches emptied before each sample, and after a 20 ms sleep
//! before each (the vCPU idle between samples, as at a vehicle's 50 Hz).
//! Every wait has a deadline; all children are killed when the bench ends or panics.

use std::net::{SocketAddr, UdpSocket};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant};

use mavlink::dialects::common::*;
use mavlink::{MavHeader, MavlinkReader, MavlinkVersion};

/// Env var that turns this binary into the echo server.
const ECHO_ENV: &str = "HOLDFAST_ECHO";
const ECHO_PORT_ENV: &str = "HOLDFAST_ECHO_PORT";
/// Sample period in the daemon's (sample) time base.
const SAMPLE_PERIOD_US: u64 = 20_000;
/// How long one sample may wait for its answer before it counts as lost.
const REPLY_DEADLINE: Duration = Duration::from_millis(500);
/// More lost samples than this aborts the run (the daemon is not answering).
const MAX_LOST: usize = 50;
/// The echo server exits by itself after this long without a datagram.
const ECHO_IDLE_EXIT: Duration = Duration::from_secs(30);

fn main() {
    match std::env::var(ECHO_ENV).as_deref() {
        Ok("tokio") => return tokio_echo_server(),
        Ok(_) => return echo_server(),
        Err(_) => {}
    }
    let opts = Options::parse();
    run(&opts);
}

// ---------------------------------------------------------------------------------------------
// Options

struct Options {
    samples: usize,
    warmup: usize,
    block: usize,
    armed: bool,
    stages: bool,
    pin_apart: bool,
    /// Pace the samples: at most one every this many us (0: back to back).
    period_us: usize,
    /// The daemon with `link.rehearsal_lead_ms = 0`.
    no_rehearsal: bool,
}

impl Options {
    fn parse() -> Options {
        let mut o = Options {
            samples: env_usize("HOLDFAST_LATENCY_SAMPLES").unwrap_or(20_000),
            warmup: env_usize("HOLDFAST_LATENCY_WARMUP").unwrap_or(500),
            block: env_usize("HOLDFAST_LATENCY_BLOCK").unwrap_or(1000),
            armed: std::env::var_os("HOLDFAST_LATENCY_DISARMED").is_none(),
            stages: std::env::var_os("HOLDFAST_LATENCY_NO_STAGES").is_none(),
            pin_apart: std::env::var_os("HOLDFAST_LATENCY_PIN_APART").is_some(),
            period_us: env_usize("HOLDFAST_LATENCY_PERIOD_US").unwrap_or(0),
            no_rehearsal: std::env::var_os("HOLDFAST_LATENCY_NO_REHEARSAL").is_some(),
        };
        let mut args = std::env::args().skip(1);
        while let Some(a) = args.next() {
            let mut num = |name: &str| -> usize {
                args.next()
                    .and_then(|v| v.parse().ok())
                    .unwrap_or_else(|| panic!("{name} needs a number"))
            };
            match a.as_str() {
                "--samples" | "-n" => o.samples = num("--samples"),
                "--warmup" => o.warmup = num("--warmup"),
                "--block" => o.block = num("--block"),
                "--disarmed" => o.armed = false,
                "--no-stages" => o.stages = false,
                "--pin-apart" => o.pin_apart = true,
                "--period-us" => o.period_us = num("--period-us"),
                "--no-rehearsal" => o.no_rehearsal = true,
                // cargo bench passes --bench; libtest-style filters are ignored.
                "--bench" => {}
                "--help" | "-h" => {
                    println!(
                        "latency [--samples N] [--warmup N] [--block N] [--disarmed] [--no-stages] [--pin-apart] [--period-us N] [--no-rehearsal]\n\
                         env: HOLDFAST_LATENCY_SAMPLES, _WARMUP, _BLOCK, _DISARMED, _NO_STAGES, _PIN_APART, _PERIOD_US, _NO_REHEARSAL"
                    );
                    std::process::exit(0);
                }
                _ => {}
            }
        }
        assert!(
            o.samples > 0 && o.block > 0,
            "samples and block must be > 0"
        );
        o
    }
}

fn env_usize(name: &str) -> Option<usize> {
    std::env::var(name).ok().and_then(|v| v.parse().ok())
}

// ---------------------------------------------------------------------------------------------
// Echo server (child process)

fn echo_server() {
    let port: u16 = std::env::var(ECHO_PORT_ENV)
        .ok()
        .and_then(|p| p.parse().ok())
        .expect("HOLDFAST_ECHO_PORT");
    let sock = UdpSocket::bind(("127.0.0.1", port)).expect("echo: bind");
    sock.set_read_timeout(Some(ECHO_IDLE_EXIT))
        .expect("echo: timeout");
    let mut buf = [0u8; 2048];
    // Blocking recv_from / send_to, nothing else: the floor for a loopback round trip.
    while let Ok((n, from)) = sock.recv_from(&mut buf) {
        let _ = sock.send_to(&buf[..n], from);
    }
}

/// The daemon's I/O shape without its work: a current-thread runtime, one task `select!`ing
/// (biased) over a tokio UdpSocket and a 10 Hz interval, echoing each datagram. The gap between
/// this and the plain echo is what the runtime and epoll cost; the gap between the daemon and
/// this is the daemon's own work.
fn tokio_echo_server() {
    let port: u16 = std::env::var(ECHO_PORT_ENV)
        .ok()
        .and_then(|p| p.parse().ok())
        .expect("HOLDFAST_ECHO_PORT");
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("runtime");
    rt.block_on(async move {
        let sock = tokio::net::UdpSocket::bind(("127.0.0.1", port))
            .await
            .expect("tokio echo: bind");
        let mut tick = tokio::time::interval(Duration::from_millis(100));
        let mut last = Instant::now();
        let mut buf = vec![0u8; 2048];
        loop {
            tokio::select! {
                biased;
                r = sock.recv_from(&mut buf) => {
                    if let Ok((n, from)) = r {
                        let _ = sock.send_to(&buf[..n], from).await;
                        last = Instant::now();
                    }
                }
                _ = tick.tick() => {
                    if last.elapsed() > ECHO_IDLE_EXIT {
                        return;
                    }
                }
            }
        }
    });
}

// ---------------------------------------------------------------------------------------------
// Child processes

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

    fn pid(&self) -> Option<u32> {
        self.child.as_ref().map(Child::id)
    }

    fn check_alive(&mut self) {
        if let Some(c) = self.child.as_mut()
            && let Ok(Some(status)) = c.try_wait()
        {
            panic!("{} exited early: {status}", self.name);
        }
    }

    /// SIGTERM and up to `timeout` for a clean exit; `None` if it had to be killed.
    fn terminate(&mut self, timeout: Duration) -> Option<std::process::ExitStatus> {
        let c = self.child.as_mut()?;
        let _ = Command::new("kill")
            .arg("-TERM")
            .arg(c.id().to_string())
            .status();
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if let Ok(Some(s)) = c.try_wait() {
                self.child = None;
                return Some(s);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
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

// ---------------------------------------------------------------------------------------------
// GCS side: drains the daemon's telemetry, can send a command and wait for its ACK.

struct Gcs {
    sock: UdpSocket,
    daemon: mpsc::Receiver<SocketAddr>,
    acks: mpsc::Receiver<(MavCmd, MavResult)>,
    received: Arc<AtomicU64>,
    /// The daemon's last HEARTBEAT: custom_mode << 8 | armed (u64::MAX before the first).
    heartbeat: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
    seq: u8,
}

impl Gcs {
    fn bind() -> Gcs {
        let sock = UdpSocket::bind("127.0.0.1:0").expect("bind gcs");
        sock.set_read_timeout(Some(Duration::from_millis(100)))
            .expect("timeout");
        let rx = sock.try_clone().expect("clone gcs socket");
        let (dtx, daemon) = mpsc::channel();
        let (atx, acks) = mpsc::channel();
        let received = Arc::new(AtomicU64::new(0));
        let stop = Arc::new(AtomicBool::new(false));
        let heartbeat = Arc::new(AtomicU64::new(u64::MAX));
        let (r2, s2, h2) = (received.clone(), stop.clone(), heartbeat.clone());
        let thread = std::thread::spawn(move || {
            let mut buf = [0u8; 65536];
            let mut told = false;
            while !s2.load(Ordering::Relaxed) {
                let Ok((n, from)) = rx.recv_from(&mut buf) else {
                    continue;
                };
                r2.fetch_add(1, Ordering::Relaxed);
                let mut reader = MavlinkReader::with_capacity(n, &buf[..n]);
                while let Ok((h, m)) = reader.read_any_message::<MavMessage>() {
                    match m {
                        MavMessage::HEARTBEAT(hb) if h.system_id == 1 && h.component_id == 1 => {
                            let armed = hb
                                .base_mode
                                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                            h2.store(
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
                        _ => {}
                    }
                }
            }
        });
        Gcs {
            sock,
            daemon,
            acks,
            received,
            heartbeat,
            stop,
            thread: Some(thread),
            seq: 0,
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
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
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

impl Drop for Gcs {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Vehicle side

/// Tiny deterministic noise (xorshift64*), so no extra dependency is needed.
struct Noise(u64);

impl Noise {
    /// Uniform in [-1, 1).
    fn next(&mut self) -> f32 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        let v = self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 40; // 24 bits
        (v as f32 / (1u64 << 23) as f32) - 1.0
    }
}

struct Vehicle {
    sock: UdpSocket,
    daemon: SocketAddr,
    echo: SocketAddr,
    tokio_echo: SocketAddr,
    time_usec: u64,
    seq: u8,
    noise: Noise,
    buf: Vec<u8>,
    rx: Box<[u8; 65536]>,
    /// Replies that arrived for an earlier sample (late after a timeout, or a duplicate).
    stale: u64,
    lost: usize,
    /// `--period-us`: the earliest time of the next send.
    pace: Option<(Duration, Instant)>,
}

#[derive(Clone, Copy, PartialEq)]
enum Target {
    Daemon,
    Echo,
    TokioEcho,
}

impl Vehicle {
    /// Encodes the next ODOMETRY into `self.buf`; returns its `time_usec`.
    fn next_odometry(&mut self, advance: bool) -> u64 {
        // Only the daemon's samples advance its clock, so it sees one period between
        // samples even across the other responders' blocks.
        if advance {
            self.time_usec += SAMPLE_PERIOD_US;
        }
        // Position within +-1 mm of the origin, heading within +-1 mrad: far inside the
        // filter's innovation gate with the declared 5 cm / 0.02 rad standard deviations.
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
        if let Some((period, next)) = &mut self.pace {
            // Wait out the period (not timed): every responder is asleep when a sample comes,
            // as with a vehicle's odometry at its rate.
            let now = Instant::now();
            if *next > now {
                std::thread::sleep(*next - now);
            }
            *next = Instant::now() + *period;
        }
        let t = self.next_odometry(target == Target::Daemon);
        let to = match target {
            Target::Daemon => self.daemon,
            Target::Echo => self.echo,
            Target::TokioEcho => self.tokio_echo,
        };
        let deadline = Instant::now() + REPLY_DEADLINE;
        let t0 = Instant::now();
        self.sock.send_to(&self.buf, to).expect("vehicle send");
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                self.lost += 1;
                assert!(
                    self.lost <= MAX_LOST,
                    "{} samples got no answer within {REPLY_DEADLINE:?}",
                    self.lost
                );
                return None;
            }
            let _ = self.sock.set_read_timeout(Some(left));
            let Ok((n, from)) = self.sock.recv_from(&mut self.rx[..]) else {
                continue;
            };
            let t1 = Instant::now();
            // Matching happens after the clock is read, so it is not part of the figure.
            let got = &self.rx[..n];
            match target {
                Target::Echo | Target::TokioEcho if from == to && got == self.buf.as_slice() => {
                    return Some(t1 - t0);
                }
                Target::Daemon if from == self.daemon => match command_time(got) {
                    Some(ts) if ts == t => return Some(t1 - t0),
                    Some(_) => self.stale += 1,
                    None => {} // HEARTBEAT on the vehicle link etc.
                },
                _ => self.stale += 1,
            }
        }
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

// ---------------------------------------------------------------------------------------------
// Statistics

struct Summary {
    n: usize,
    p50: f64,
    p90: f64,
    p99: f64,
    p999: f64,
    max: f64,
    mean: f64,
}

/// Nearest-rank percentiles, in microseconds.
fn summarize(samples: &mut [Duration]) -> Summary {
    assert!(!samples.is_empty(), "no samples to summarize");
    samples.sort_unstable();
    let us = |d: Duration| d.as_secs_f64() * 1e6;
    let n = samples.len();
    let at = |p: f64| {
        let rank = ((p / 100.0) * n as f64).ceil() as usize;
        us(samples[rank.clamp(1, n) - 1])
    };
    Summary {
        n,
        p50: at(50.0),
        p90: at(90.0),
        p99: at(99.0),
        p999: at(99.9),
        max: us(samples[n - 1]),
        mean: samples.iter().map(|d| us(*d)).sum::<f64>() / n as f64,
    }
}

fn row(name: &str, s: &Summary, rate: f64) {
    println!(
        "{name:<8} {:>7} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>9.1} {:>10.0}",
        s.n, s.p50, s.p90, s.p99, s.p999, s.max, s.mean, rate
    );
}

/// CPU time (ns, all threads, from schedstat) and involuntary context switches of a process.
#[derive(Clone, Copy, Default)]
struct ProcCpu {
    run_ns: u64,
    preempted: u64,
}

impl ProcCpu {
    fn read(pid: Option<u32>) -> ProcCpu {
        let Some(pid) = pid else {
            return ProcCpu::default();
        };
        let mut c = ProcCpu::default();
        let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) else {
            return c;
        };
        for t in tasks.flatten() {
            let p = t.path();
            if let Ok(s) = std::fs::read_to_string(p.join("schedstat")) {
                c.run_ns += s
                    .split_whitespace()
                    .next()
                    .and_then(|v| v.parse::<u64>().ok())
                    .unwrap_or(0);
            }
            if let Ok(s) = std::fs::read_to_string(p.join("status")) {
                c.preempted += s
                    .lines()
                    .find_map(|l| l.strip_prefix("nonvoluntary_ctxt_switches:"))
                    .and_then(|v| v.trim().parse::<u64>().ok())
                    .unwrap_or(0);
            }
        }
        c
    }

    fn since(self, earlier: ProcCpu) -> ProcCpu {
        ProcCpu {
            run_ns: self.run_ns.saturating_sub(earlier.run_ns),
            preempted: self.preempted.saturating_sub(earlier.preempted),
        }
    }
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
    format!("{cores} cores (nproc), {model}, load average {load}")
}

// ---------------------------------------------------------------------------------------------
// The run

/// config/default.toml with `odometry_timeout_s = 60` (its maximum) and `gcs_timeout_s = 0`
/// (off), everything else as shipped.
fn bench_config(no_rehearsal: bool) -> String {
    let shipped = include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/config/default.toml"));
    let mut text = shipped.to_string();
    let rehearsal = if no_rehearsal { "0.0" } else { "1.0" };
    for (from, to) in [
        (
            "\nodometry_timeout_s = 1.0\n",
            "\nodometry_timeout_s = 60.0\n".to_string(),
        ),
        (
            "\ngcs_timeout_s = 5.0\n",
            "\ngcs_timeout_s = 0.0\n".to_string(),
        ),
        (
            "\nrehearsal_lead_ms = 1.0\n",
            format!("\nrehearsal_lead_ms = {rehearsal}\n"),
        ),
    ] {
        assert!(
            text.contains(from),
            "config/default.toml no longer has {from:?}"
        );
        text = text.replacen(from, &to, 1);
    }
    text
}

fn run(opts: &Options) {
    println!("holdfast latency bench: odometry -> SET_ACTUATOR_CONTROL_TARGET over loopback UDP");
    println!("machine: {}", machine());
    if opts.pin_apart {
        // The main thread (this process's id) measures; the children start under taskset.
        let ok = Command::new("taskset")
            .args(["-p", "-c", "0", &std::process::id().to_string()])
            .stdout(Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        assert!(ok, "--pin-apart: taskset could not pin the bench to CPU 0");
        println!("placement: bench on CPU 0, echo, tokio echo and daemon on CPU 1 (--pin-apart)");
    } else {
        println!("placement: unpinned (the kernel's and hypervisor's choice)");
    }
    let responder = |exe: &std::path::Path| {
        if opts.pin_apart {
            let mut c = Command::new("taskset");
            c.args(["-c", "1"]).arg(exe);
            c
        } else {
            Command::new(exe)
        }
    };
    let this_exe = std::env::current_exe().expect("current exe");

    // Echo server: this binary again, as its own process.
    let echo_port = free_udp_port();
    let mut echo_cmd = responder(&this_exe);
    echo_cmd
        .env(ECHO_ENV, "1")
        .env(ECHO_PORT_ENV, echo_port.to_string());
    let mut echo_child = ChildGuard::spawn("echo server", echo_cmd);
    let tokio_echo_port = free_udp_port();
    let mut tokio_cmd = responder(&this_exe);
    tokio_cmd
        .env(ECHO_ENV, "tokio")
        .env(ECHO_PORT_ENV, tokio_echo_port.to_string());
    let mut tokio_child = ChildGuard::spawn("tokio echo server", tokio_cmd);

    // Daemon.
    let dir = TempDir(std::env::temp_dir().join(format!(
        "holdfast-latency-{}-{}",
        std::process::id(),
        free_udp_port()
    )));
    std::fs::create_dir_all(&dir.0).expect("create temp dir");
    let mut gcs = Gcs::bind();
    let vehicle_port = free_udp_port();
    // HOLDFAST_LATENCY_DAEMON=PATH times another build of the daemon (an A/B in one run).
    let daemon_exe = std::env::var_os("HOLDFAST_LATENCY_DAEMON").map_or_else(
        || PathBuf::from(env!("CARGO_BIN_EXE_holdfast")),
        PathBuf::from,
    );
    println!("daemon binary: {}", daemon_exe.display());
    // The built-in config with the odometry and GCS failsafes out of the way: between its
    // blocks the daemon gets no odometry for seconds when paced (and no GCS message at all),
    // which would otherwise put it in SURFACE for the rest of the run.
    let config_path = dir.0.join("bench.toml");
    std::fs::write(&config_path, bench_config(opts.no_rehearsal)).expect("write bench config");
    println!(
        "daemon rehearsal (link.rehearsal_lead_ms): {}",
        if opts.no_rehearsal {
            "off (--no-rehearsal)"
        } else {
            "1 ms, the default (active on a steady stream of >= 4 ms period)"
        }
    );
    let mut cmd = responder(&daemon_exe);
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
    let mut daemon_child = ChildGuard::spawn("holdfast", cmd);
    let daemon_gcs = gcs.wait_daemon(Duration::from_secs(20));

    let sock = UdpSocket::bind("127.0.0.1:0").expect("bind vehicle");
    let mut v = Vehicle {
        sock,
        daemon: SocketAddr::from(([127, 0, 0, 1], vehicle_port)),
        echo: SocketAddr::from(([127, 0, 0, 1], echo_port)),
        tokio_echo: SocketAddr::from(([127, 0, 0, 1], tokio_echo_port)),
        time_usec: 1_000_000,
        seq: 0,
        noise: Noise(0x9e37_79b9_7f4a_7c15),
        buf: Vec::with_capacity(300),
        rx: Box::new([0u8; 65536]),
        stale: 0,
        lost: 0,
        pace: None,
    };

    // The echo servers are up once they answer (deadline 10 s).
    let deadline = Instant::now() + Duration::from_secs(10);
    while v.round_trip(Target::Echo).is_none() {
        echo_child.check_alive();
        assert!(Instant::now() < deadline, "echo server never answered");
    }
    while v.round_trip(Target::TokioEcho).is_none() {
        tokio_child.check_alive();
        assert!(
            Instant::now() < deadline,
            "tokio echo server never answered"
        );
    }
    v.lost = 0;

    // Warm-up: fill the filter, arm and hold (POSHOLD) so the whole control path runs.
    let half = opts.warmup / 2;
    for _ in 0..half.max(50) {
        v.round_trip(Target::Daemon);
        v.round_trip(Target::Echo);
        v.round_trip(Target::TokioEcho);
    }
    let mode = if opts.armed {
        let arm = gcs.command(daemon_gcs, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0);
        let hold = gcs.command(daemon_gcs, MavCmd::MAV_CMD_DO_SET_MODE, 1.0, 16.0);
        if arm == MavResult::MAV_RESULT_ACCEPTED && hold == MavResult::MAV_RESULT_ACCEPTED {
            "armed, POSHOLD (estimator + integral LQG + allocation)".to_string()
        } else {
            format!("NOT armed (arm {arm:?}, POSHOLD {hold:?}): disarmed path only")
        }
    } else {
        "disarmed (estimator only, zero thrust)".to_string()
    };
    for _ in 0..opts.warmup.saturating_sub(half) {
        v.round_trip(Target::Daemon);
        v.round_trip(Target::Echo);
        v.round_trip(Target::TokioEcho);
    }
    daemon_child.check_alive();
    let warm_lost = v.lost;
    v.lost = 0;
    v.stale = 0;
    let pacing = if opts.period_us > 0 {
        v.pace = Some((Duration::from_micros(opts.period_us as u64), Instant::now()));
        format!("one sample every {} us at most", opts.period_us)
    } else {
        "back to back (each sample sent when the last answer is in)".to_string()
    };

    println!(
        "daemon: {mode}; samples {} per side after {} warm-up, alternating blocks of {} \
         (echo, tokio echo, daemon); {pacing}",
        opts.samples, opts.warmup, opts.block
    );

    let mut daemon = Vec::with_capacity(opts.samples);
    let mut echo = Vec::with_capacity(opts.samples);
    let mut techo = Vec::with_capacity(opts.samples);
    let (mut daemon_wall, mut echo_wall, mut techo_wall) =
        (Duration::ZERO, Duration::ZERO, Duration::ZERO);
    let mut done = 0;
    let cpu0 = (
        ProcCpu::read(daemon_child.pid()),
        ProcCpu::read(echo_child.pid()),
        ProcCpu::read(tokio_child.pid()),
    );
    while done < opts.samples {
        let n = opts.block.min(opts.samples - done);
        let t = Instant::now();
        echo.extend((0..n).filter_map(|_| v.round_trip(Target::Echo)));
        echo_wall += t.elapsed();
        let t = Instant::now();
        techo.extend((0..n).filter_map(|_| v.round_trip(Target::TokioEcho)));
        techo_wall += t.elapsed();
        let t = Instant::now();
        daemon.extend((0..n).filter_map(|_| v.round_trip(Target::Daemon)));
        daemon_wall += t.elapsed();
        done += n;
        daemon_child.check_alive();
    }
    // A mode change during the run (a failsafe) would have timed another path.
    std::thread::sleep(Duration::from_millis(1100)); // one more HEARTBEAT
    let hb = gcs.heartbeat.load(Ordering::Relaxed);
    if opts.armed {
        assert_eq!(
            hb,
            16 << 8 | 1,
            "the daemon left armed POSHOLD during the run (HEARTBEAT custom_mode {}, armed {})",
            hb >> 8,
            hb & 1
        );
    }
    let (lost, stale) = (v.lost, v.stale);
    let daemon_cpu = ProcCpu::read(daemon_child.pid()).since(cpu0.0);
    let echo_cpu = ProcCpu::read(echo_child.pid()).since(cpu0.1);
    let techo_cpu = ProcCpu::read(tokio_child.pid()).since(cpu0.2);

    let d = summarize(&mut daemon);
    let e = summarize(&mut echo);
    let te = summarize(&mut techo);
    println!();
    println!(
        "{:<8} {:>7} {:>8} {:>8} {:>8} {:>8} {:>8} {:>9} {:>10}",
        "rtt [us]", "n", "p50", "p90", "p99", "p99.9", "max", "mean", "samples/s"
    );
    row("echo", &e, e.n as f64 / echo_wall.as_secs_f64());
    row("tokio", &te, te.n as f64 / techo_wall.as_secs_f64());
    row("daemon", &d, d.n as f64 / daemon_wall.as_secs_f64());
    let r50 = d.p50 / e.p50;
    let r99 = d.p99 / e.p99;
    let verdict = |ok: bool| if ok { "met" } else { "MISSED" };
    println!();
    println!(
        "p50 daemon/echo = {r50:.2}x (target <= 1.5x: {})",
        verdict(r50 <= 1.5)
    );
    println!(
        "p99 daemon/echo = {r99:.2}x (target <= 2x:   {})",
        verdict(r99 <= 2.0)
    );
    if te.p50 > 1.5 * e.p50 {
        // The tokio echo does no more work than the bare one; so large a gap is the wake path
        // (which vCPU each responder was woken on), and it moves every ratio above with it.
        println!(
            "WARNING: the bare echo was answered {:.2}x faster than the tokio echo: the \
             placement of the responders differs in this run, so it decides the ratios above \
             (--pin-apart fixes it)",
            te.p50 / e.p50
        );
    }
    if e.p90 > 2.0 * e.p50 || te.p90 > 2.0 * te.p50 {
        println!(
            "WARNING: a baseline is noisy (p90 > 2x p50: the machine is loaded); \
             the ratios above are not reliable in this run"
        );
    }
    println!(
        "daemon overhead over echo: p50 +{:.1} us, p99 +{:.1} us",
        d.p50 - e.p50,
        d.p99 - e.p99
    );
    println!(
        "an epoll runtime in the path (tokio echo - echo) would add p50 +{:.1} us, p99 +{:.1} us; \
         the daemon's vehicle link is a blocking thread, so its overhead is its work \
         (decode + core + encode, in-process figures below) and locking",
        te.p50 - e.p50,
        te.p99 - e.p99,
    );
    let per = |c: ProcCpu, n: usize| c.run_ns as f64 / 1e3 / n.max(1) as f64;
    println!(
        "process CPU per sample (schedstat, incl. kernel): daemon {:.2} us, tokio echo {:.2} us, \
         echo {:.2} us; involuntary context switches: daemon {}, tokio echo {}, echo {}",
        per(daemon_cpu, d.n),
        per(techo_cpu, te.n),
        per(echo_cpu, e.n),
        daemon_cpu.preempted,
        techo_cpu.preempted,
        echo_cpu.preempted
    );
    println!(
        "lost (no answer in {REPLY_DEADLINE:?}): {lost} measured, {warm_lost} in warm-up; \
         stale/duplicate replies: {stale}; GCS datagrams drained: {}",
        gcs.received.load(Ordering::Relaxed)
    );
    println!("machine after run: {}", machine());
    if opts.stages {
        stage_costs(opts.armed);
    }

    match daemon_child.terminate(Duration::from_secs(5)) {
        Some(s) if s.success() => {}
        Some(s) => println!("note: the daemon exited with {s} on SIGTERM"),
        None => println!("note: the daemon did not exit within 5 s of SIGTERM; killed"),
    }
}

// ---------------------------------------------------------------------------------------------
// In-process stage costs: the daemon's odometry path without the sockets and the runtime, so
// the figure above can be split into compute and I/O + wake-up.

fn stage_costs(armed: bool) {
    use holdfast::daemon::core::{Core, Sender};
    use holdfast::link::codec::{Decoder, Encoder};
    use holdfast::link::convert;
    use holdfast::types::{GcsRequest, Mode};

    const N: usize = 20_000;
    const COLD: usize = 1000;
    const SLEPT: usize = 250;
    let config = holdfast::config::Config::load(None).expect("built-in config");
    let mut core = Core::new(config, &Default::default()).expect("core");
    let mut decoder = Decoder::new();
    let mut encoder = Encoder::autopilot();
    let sock = UdpSocket::bind("127.0.0.1:0").expect("bind");
    let mut v = Vehicle {
        daemon: sock.local_addr().expect("addr"),
        echo: sock.local_addr().expect("addr"),
        tokio_echo: sock.local_addr().expect("addr"),
        sock,
        time_usec: 1_000_000,
        seq: 0,
        noise: Noise(0x9e37_79b9_7f4a_7c15),
        buf: Vec::with_capacity(300),
        rx: Box::new([0u8; 65536]),
        stale: 0,
        lost: 0,
        pace: None,
    };
    let gcs = Sender {
        system: 255,
        component: 190,
    };
    let mut sink = 0usize;
    // One sample through decode -> core -> encode: (decode, to the command, whole core, encode).
    // `rehearse`: instead, the last sample rehearsed as the control thread does (decoded by a
    // scratch decoder, stepped on a copy of the core one period later, encoded, not sent).
    let mut sample = |i: usize, rehearse: bool| {
        if rehearse {
            let o = decode_odometry(&mut Decoder::new(), &v.buf).expect("odometry decodes");
            holdfast::daemon::control_thread::rehearse(
                core.clone(),
                o,
                Duration::from_micros(SAMPLE_PERIOD_US),
            );
            return [Duration::ZERO; 4];
        }
        if i == 200 && armed {
            let now = Instant::now();
            let _ = core.on_gcs(now, gcs, GcsRequest::Arm { force: false }, Some(400));
            let _ = core.on_gcs(now, gcs, GcsRequest::SetMode(Mode::PosHold), Some(176));
        }
        v.next_odometry(true);
        let t0 = Instant::now();
        let odo = decode_odometry(&mut decoder, &v.buf);
        let t1 = Instant::now();
        let o = odo.expect("odometry decodes");
        // The daemon's control thread sends from inside the step (`on_odometry_with`).
        let mut sent = None;
        let s = core.on_odometry_with(t1, &o, |_| sent = Some(Instant::now()));
        let t2 = Instant::now();
        let cmd = s.command.expect("one command per sample");
        let msg = convert::set_actuator_control_target(&cmd, 1, 197).expect("finite");
        // As the daemon's vehicle link sends: from the encoder's stack buffer.
        let len = encoder.encode_with(&msg, |bytes| std::hint::black_box(bytes).len());
        let t3 = Instant::now();
        sink += len + s.out.len();
        let sent = sent.expect("the command is handed over");
        [t1 - t0, sent - t1, t2 - t1, t3 - t2]
    };
    let mut warm: [Vec<Duration>; 4] = Default::default();
    for i in 0..(N + 500) {
        let t = sample(i, false);
        if i >= 500 {
            for (w, t) in warm.iter_mut().zip(t) {
                w.push(t);
            }
        }
    }
    // The same path with the caches emptied before each sample (a 64 MiB buffer written
    // through): what a sample costs when the vCPU comes back from a 20 ms sleep to caches
    // other work has filled, as at a vehicle's 50 Hz.
    let mut evict = vec![0u8; 64 << 20];
    let mut cold: [Vec<Duration>; 4] = Default::default();
    for i in 0..COLD {
        for (j, b) in evict.iter_mut().step_by(64).enumerate() {
            *b = b.wrapping_add(j as u8);
        }
        std::hint::black_box(&evict);
        for (c, t) in cold.iter_mut().zip(sample(N + 500 + i, false)) {
            c.push(t);
        }
    }
    // And after a 20 ms sleep, caches as the rest of the machine left them: the vCPU idles
    // (halts) between samples, as the daemon's does at a vehicle's 50 Hz.
    let mut slept: [Vec<Duration>; 4] = Default::default();
    for i in 0..SLEPT {
        std::thread::sleep(Duration::from_millis(20));
        for (c, t) in slept.iter_mut().zip(sample(N + 500 + COLD + i, false)) {
            c.push(t);
        }
    }
    // The same with the daemon's rehearsal 1 ms before each sample (link.rehearsal_lead_ms).
    let mut rehearsed: [Vec<Duration>; 4] = Default::default();
    let mut rehearsal = Vec::with_capacity(SLEPT);
    for i in 0..SLEPT {
        std::thread::sleep(Duration::from_millis(19));
        let r0 = Instant::now();
        sample(0, true);
        rehearsal.push(r0.elapsed());
        std::thread::sleep(Duration::from_millis(1));
        for (c, t) in rehearsed
            .iter_mut()
            .zip(sample(N + 500 + COLD + SLEPT + i, false))
        {
            c.push(t);
        }
    }
    std::hint::black_box(sink);
    let stats = |v: &mut [Vec<Duration>; 4]| {
        let [d, k, c, e] = v;
        [summarize(d), summarize(k), summarize(c), summarize(e)]
    };
    for (label, n, v) in [
        ("warm", N, &mut warm),
        ("cold caches", COLD, &mut cold),
        ("after a 20 ms sleep", SLEPT, &mut slept),
        (
            "after a 20 ms sleep, rehearsed 1 ms before",
            SLEPT,
            &mut rehearsed,
        ),
    ] {
        let [d, k, c, e] = stats(v);
        println!();
        println!(
            "in-process stage costs, {label}, {n} calls each ({}), us: p50 / p99 / mean",
            if armed { "armed POSHOLD" } else { "disarmed" }
        );
        stage_lines(&d, &k, &c, &e);
    }
    let r = summarize(&mut rehearsal);
    println!(
        "  the rehearsal itself (copy of the core + step + encode, after 19 ms idle)  {:.2} / {:.2} / {:.2}",
        r.p50, r.p99, r.mean
    );
}

/// The odometry in one datagram, as the daemon's vehicle link decodes it.
fn decode_odometry(
    decoder: &mut holdfast::link::codec::Decoder,
    datagram: &[u8],
) -> Option<holdfast::types::Odometry> {
    use holdfast::link::convert::{self, VehicleFrame};
    let mut odo = None;
    decoder.decode_each(datagram, |frame| {
        if let Ok(frame) = frame
            && let VehicleFrame::Odometry(Ok(o)) = convert::vehicle_frame(&frame)
        {
            odo = Some(o);
        }
    });
    odo
}

fn stage_lines(d: &Summary, k: &Summary, c: &Summary, e: &Summary) {
    let line = |name: &str, s: &Summary| {
        println!(
            "  {name:<58} {:>6.2} / {:>6.2} / {:>6.2}",
            s.p50, s.p99, s.mean
        );
    };
    line(
        "decode (link::codec::Decoder::decode_each + convert::vehicle_frame)",
        d,
    );
    line(
        "Core::on_odometry_with, to the command (the send's path)",
        k,
    );
    line(
        "Core::on_odometry_with, whole (+ covariance, next predict)",
        c,
    );
    line(
        "encode (convert::set_actuator_control_target + Encoder::encode_with)",
        e,
    );
}
