//! The daemon soak: the real `holdfast run` against the real `holdfast-sitl` over loopback
//! UDP in lockstep, as fast as the link allows, for a long stretch of simulated time, with
//! the daemon's resident set sampled from `/proc/PID/status` (Linux). The binaries are this
//! executable and its sibling `holdfast-sitl` (`cargo build --release` builds both).

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// What the soak measured.
#[derive(Debug, Clone)]
pub struct SoakReport {
    pub sim_s: f64,
    pub wall_s: f64,
    pub rtf: f64,
    pub lockstep_misses: u64,
    /// RSS, KiB: first sample, after 10 % of the run, at the end, and the peak.
    pub rss_first_kib: u64,
    pub rss_warm_kib: u64,
    pub rss_last_kib: u64,
    pub rss_peak_kib: u64,
    pub samples: usize,
}

impl SoakReport {
    /// Rows of the benchmark table.
    pub fn rows(&self) -> String {
        let mib = |k: u64| k as f64 / 1024.0;
        format!(
            "| SITL over UDP lockstep with the daemon (two processes), real-time factor | {:.0}× | {:.0} s simulated in {:.1} s wall, {} lockstep misses |\n\
             | daemon RSS over that soak: first / after 10 % / end / peak | {:.1} / {:.1} / {:.1} / {:.1} MiB | `/proc/PID/status` VmRSS, {} samples; growth after warm-up {:+.0} KiB |\n",
            self.rtf,
            self.sim_s,
            self.wall_s,
            self.lockstep_misses,
            mib(self.rss_first_kib),
            mib(self.rss_warm_kib),
            mib(self.rss_last_kib),
            mib(self.rss_peak_kib),
            self.samples,
            self.rss_last_kib as f64 - self.rss_warm_kib as f64,
        )
    }
}

struct Guard(Child);

impl Drop for Guard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn free_port() -> anyhow::Result<u16> {
    Ok(std::net::UdpSocket::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

fn rss_kib(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    s.lines()
        .find(|l| l.starts_with("VmRSS:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

/// Runs the soak for `sim_s` simulated seconds.
pub fn run(sim_s: f64) -> anyhow::Result<SoakReport> {
    let me = std::env::current_exe()?;
    let dir = me
        .parent()
        .ok_or_else(|| anyhow::anyhow!("no directory for {}", me.display()))?;
    let sitl: PathBuf = dir.join("holdfast-sitl");
    if !sitl.exists() {
        anyhow::bail!("{} not built (cargo build --release)", sitl.display());
    }
    let state = std::env::temp_dir().join(format!("holdfast-soak-{}", std::process::id()));
    std::fs::create_dir_all(&state)?;
    let vport = free_port()?;
    let gport = free_port()?;
    let daemon = Guard(
        Command::new(&me)
            .args(["run", "--vehicle"])
            .arg(format!("udpin:127.0.0.1:{vport}"))
            .arg("--gcs")
            .arg(format!("udpout:127.0.0.1:{gport}"))
            .arg("--state-dir")
            .arg(&state)
            .env("RUST_LOG", "error")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()?,
    );
    std::thread::sleep(Duration::from_millis(300));
    let pid = daemon.0.id();
    let first = rss_kib(pid).ok_or_else(|| anyhow::anyhow!("cannot read the daemon's RSS"))?;
    let start = Instant::now();
    let mut vehicle = Guard(
        Command::new(&sitl)
            .arg("--autopilot")
            .arg(format!("udpout:127.0.0.1:{vport}"))
            .args(["--speed", "0", "--duration"])
            .arg(sim_s.to_string())
            .env("RUST_LOG", "error")
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()?,
    );
    let mut samples = vec![(0.0, first)];
    loop {
        if vehicle.0.try_wait()?.is_some() {
            break;
        }
        if let Some(r) = rss_kib(pid) {
            samples.push((start.elapsed().as_secs_f64(), r));
        }
        std::thread::sleep(Duration::from_millis(250));
    }
    let wall_s = start.elapsed().as_secs_f64();
    let mut out = String::new();
    if let Some(mut so) = vehicle.0.stdout.take() {
        use std::io::Read as _;
        let _ = so.read_to_string(&mut out);
    }
    if let Some(r) = rss_kib(pid) {
        samples.push((wall_s, r));
    }
    drop(daemon);
    let _ = std::fs::remove_dir_all(&state);
    let key = |k: &str| {
        out.lines()
            .find_map(|l| l.strip_prefix(k).and_then(|v| v.strip_prefix('=')))
            .and_then(|v| v.trim().parse::<f64>().ok())
    };
    let sim_done = key("sim_time_s").unwrap_or(0.0);
    let warm = samples
        .iter()
        .find(|(t, _)| *t >= 0.1 * wall_s)
        .map_or(first, |s| s.1);
    Ok(SoakReport {
        sim_s: sim_done,
        wall_s: key("wall_time_s").unwrap_or(wall_s),
        rtf: key("real_time_factor").unwrap_or(sim_done / wall_s.max(1e-9)),
        lockstep_misses: key("lockstep_misses").unwrap_or(0.0) as u64,
        rss_first_kib: first,
        rss_warm_kib: warm,
        rss_last_kib: samples.last().map_or(first, |s| s.1),
        rss_peak_kib: samples.iter().map(|s| s.1).max().unwrap_or(first),
        samples: samples.len(),
    })
}
