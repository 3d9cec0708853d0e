//! Client processes of the interop and ArduSub tests: a child in a process group of its own
//! ([`Group`]) and what a client script reported ([`Report`]: its `CHECK` and `INFO` lines).

#![allow(dead_code)]

use std::fs::File;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// What a failed report prints besides the client's output: the other processes' logs.
pub trait Logs {
    fn logs(&self) -> String;
    /// When the processes under test were started.
    fn started(&self) -> Instant;
}

/// A child in its own process group; on drop the whole group gets SIGKILL (so grandchildren
/// such as MAVProxy or mavsdk_server go too) and the child is reaped.
pub struct Group {
    pub child: Option<std::process::Child>,
    pub name: String,
    log: PathBuf,
}

impl Group {
    pub fn spawn(name: &str, mut cmd: Command, log: PathBuf) -> Group {
        let out = File::create(&log).unwrap_or_else(|e| panic!("{}: {e}", log.display()));
        let err = out.try_clone().expect("clone log handle");
        let child = cmd
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .process_group(0)
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {name}: {e}"));
        Group {
            child: Some(child),
            name: name.to_string(),
            log,
        }
    }

    pub fn kill_group(&self, signal: &str) {
        if let Some(c) = &self.child {
            let _ = Command::new("kill")
                .arg(format!("-{signal}"))
                .arg("--")
                .arg(format!("-{}", c.id()))
                .stderr(Stdio::null())
                .status();
        }
    }

    /// Waits for the child to exit by itself; None after `timeout`.
    pub fn wait(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let deadline = Instant::now() + timeout;
        let child = self.child.as_mut().expect("child present");
        loop {
            if let Some(s) = child.try_wait().expect("try_wait") {
                return Some(s);
            }
            if Instant::now() > deadline {
                return None;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// SIGTERM to the child (the daemon must flush its state and exit 0), then wait.
    pub fn terminate(&mut self, timeout: Duration) -> ExitStatus {
        if let Some(c) = &self.child {
            let _ = Command::new("kill")
                .arg("-TERM")
                .arg(c.id().to_string())
                .status();
        }
        let name = self.name.clone();
        let status = self
            .wait(timeout)
            .unwrap_or_else(|| panic!("{name} did not exit within {timeout:?} of SIGTERM"));
        self.kill_group("KILL");
        status
    }

    pub fn output(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

impl Drop for Group {
    fn drop(&mut self) {
        self.kill_group("KILL");
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// What a client script reported.
pub struct Report {
    pub script: String,
    /// None: killed at the deadline.
    pub status: Option<ExitStatus>,
    pub elapsed: Duration,
    pub timeout: Duration,
    pub output: String,
    /// (passed, name, detail), in order.
    pub checks: Vec<(bool, String, String)>,
}

impl Report {
    pub fn parse(
        script: &str,
        status: Option<ExitStatus>,
        elapsed: Duration,
        timeout: Duration,
        output: String,
    ) -> Report {
        let checks = output
            .lines()
            .filter_map(|l| {
                let rest = l.strip_prefix("CHECK ")?;
                let (ok, rest) = if let Some(r) = rest.strip_prefix("OK ") {
                    (true, r)
                } else {
                    (false, rest.strip_prefix("FAIL ")?)
                };
                let (name, detail) = rest.split_once(" | ").unwrap_or((rest, ""));
                Some((ok, name.trim().to_string(), detail.trim().to_string()))
            })
            .collect();
        Report {
            script: script.to_string(),
            status,
            elapsed,
            timeout,
            output,
            checks,
        }
    }

    /// `INFO key=value` lines.
    pub fn info(&self, key: &str) -> Option<String> {
        let prefix = format!("INFO {key}=");
        self.output
            .lines()
            .find_map(|l| l.strip_prefix(&prefix).map(|v| v.trim().to_string()))
    }

    /// Panics unless the script finished in time, exited 0, and every check passed; `expect`
    /// lists checks that must be among those reported (so a script that dies early fails).
    pub fn assert_all_passed(&self, stack: &dyn Logs, expect: &[&str]) {
        let say = |t: String| {
            use std::io::Write;
            let _ = writeln!(std::io::stderr().lock(), "{t}");
        };
        say(format!(
            "interop {}: {} checks, {} failed, {:.1} s (stack up {:.1} s)",
            self.script,
            self.checks.len(),
            self.checks.iter().filter(|c| !c.0).count(),
            self.elapsed.as_secs_f64(),
            stack.started().elapsed().as_secs_f64()
        ));
        let mut problems: Vec<String> = self
            .checks
            .iter()
            .filter(|c| !c.0)
            .map(|(_, n, d)| format!("FAIL {n}: {d}"))
            .collect();
        for e in expect {
            if !self.checks.iter().any(|c| c.1 == *e) {
                problems.push(format!("MISSING check {e} (script ended before it)"));
            }
        }
        match self.status {
            None => problems.push(format!("script overran its {:?} deadline", self.timeout)),
            Some(s) if !s.success() => problems.push(format!("script exit {s}")),
            _ => {}
        }
        if !problems.is_empty() {
            panic!(
                "{}: {} problem(s):\n  {}\n--- client output ---\n{}\n{}",
                self.script,
                problems.len(),
                problems.join("\n  "),
                self.output,
                stack.logs()
            );
        }
    }
}

/// Runs `tests/interop/<script>` with the venv's python in `dir`, within `timeout`.
pub fn run_script(
    venv: &super::venv::Venv,
    dir: &Path,
    script: &str,
    args: &[String],
    timeout: Duration,
) -> Report {
    let scripts = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/interop");
    let home = dir.join("home");
    std::fs::create_dir_all(&home).expect("client home");
    let mut cmd = Command::new(&venv.python);
    cmd.arg(scripts.join(script))
        .args(args)
        .current_dir(dir)
        .env("MAVLINK20", "1")
        .env("PYTHONUNBUFFERED", "1")
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .env("HOME", &home)
        .env("MAVSDK_SERVER", &venv.mavsdk_server);
    let log = dir.join(format!("{script}.{}.log", args.len()));
    let t0 = Instant::now();
    let mut g = Group::spawn(script, cmd, log);
    let status = g.wait(timeout);
    let elapsed = t0.elapsed();
    g.kill_group("KILL");
    let output = g.output();
    Report::parse(script, status, elapsed, timeout, output)
}
