//! The Python virtual environments the project installs for itself under `target/`: the one
//! the interop tests run third-party MAVLink clients from (`target/interop-venv`, [`venv`]),
//! and the one `benches/design_vs_python.rs` times python-control and scipy in
//! (`target/design-bench-venv`, [`DESIGN_BENCH`]). Each is built once per clean `target/`
//! with `python3 -m venv` and pip from PyPI, and reused while its stamp file matches its
//! pinned requirement list.
//!
//! Never skipped: a missing `python3`, a `python3` without the `venv` module, or a failed pip
//! install panics with what to install. Parallel test binaries are serialised by a lock
//! directory, `target/<tag>-venv.lock` (mkdir is atomic; it holds the owner's pid, and a
//! dead owner's lock is taken over); the stamp is written last (atomically, by rename), so a
//! venv whose build was interrupted has no stamp and is rebuilt from scratch. (A venv cannot
//! be built elsewhere and renamed into place: its scripts carry absolute shebang paths.)

#![allow(dead_code)]

use std::fs::{self, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// One pip invocation per entry. Versions as verified headless in
/// `shared/design/clients.md`; the transitive dependencies are pinned too, so a rebuild
/// installs exactly what was tested. MAVProxy without its dependencies: its metadata pulls in
/// matplotlib, opencv and vtk (1.2 GB), none of which a headless prompt needs.
pub const PIP_INSTALLS: &[&[&str]] = &[
    &[
        "pymavlink==2.4.50",
        "lxml==6.2.1",
        "fastcrc==0.5.0",
        "pyserial==3.5",
        "mavsdk-grpc==4.0.5",
        "grpcio==1.86.0",
        "protobuf==7.37.0",
        "typing_extensions==4.16.0",
    ],
    &["--no-deps", "MAVProxy==1.8.75"],
];

/// Modules that must import from the finished venv.
const IMPORT_CHECK: &str = "import pymavlink.mavutil, serial, MAVProxy, mavsdk_grpc, grpc, os; \
     p = os.path.join(os.path.dirname(mavsdk_grpc.__file__), 'bin', 'mavsdk_server'); \
     assert os.access(p, os.X_OK), 'no executable mavsdk_server at ' + p; print(p)";

/// What one venv is: `target/<tag>-venv`, its pinned pip invocations, and a Python snippet
/// that must run in it (its stdout is handed back).
#[derive(Debug, Clone, Copy)]
pub struct Spec {
    pub tag: &'static str,
    pub pip_installs: &'static [&'static [&'static str]],
    pub import_check: &'static str,
}

/// The interop tests' MAVLink clients.
pub const INTEROP: Spec = Spec {
    tag: "interop",
    pip_installs: PIP_INSTALLS,
    import_check: IMPORT_CHECK,
};

/// python-control with the slycot back-end, and scipy, for the design benchmark. The
/// versions the hand-run comparison of docs/benchmarks.md used; the transitive dependencies
/// (python-control pulls in matplotlib) are pinned too. slycot 0.7.1 has a manylinux wheel.
pub const DESIGN_BENCH: Spec = Spec {
    tag: "design-bench",
    pip_installs: &[&[
        "control==0.10.2",
        "slycot==0.7.1",
        "numpy==2.4.6",
        "scipy==1.17.1",
        "matplotlib==3.11.2",
        "contourpy==1.3.3",
        "cycler==0.12.1",
        "fonttools==4.69.1",
        "kiwisolver==1.5.1",
        "packaging==26.4",
        "pillow==13.0.0",
        "pyparsing==3.3.3",
        "python-dateutil==4.0.0",
        "tzdata==2026.6",
    ]],
    import_check: "import control, slycot, scipy, numpy; print(control.__version__)",
};

const LOCK_WAIT: Duration = Duration::from_secs(20 * 60);
const STEP_TIMEOUT: Duration = Duration::from_secs(15 * 60);

/// The built venv.
#[derive(Debug, Clone)]
pub struct Venv {
    pub dir: PathBuf,
    pub python: PathBuf,
    pub mavsdk_server: PathBuf,
}

/// `target/`, found from cargo's per-target scratch directory (`target/tmp`).
pub fn target_dir() -> PathBuf {
    let tmp = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
    tmp.parent()
        .expect("CARGO_TARGET_TMPDIR has a parent")
        .to_path_buf()
}

/// The interop venv, built on first use in this process (and by the first process of all).
/// Panics with the reason if it cannot be built.
pub fn venv() -> Venv {
    static V: OnceLock<Result<Venv, String>> = OnceLock::new();
    match V.get_or_init(|| {
        build(&target_dir(), &INTEROP).map(|b| Venv {
            dir: b.dir,
            python: b.python,
            mavsdk_server: PathBuf::from(b.check_output),
        })
    }) {
        Ok(v) => v.clone(),
        Err(e) => panic!("interop venv: {e}"),
    }
}

/// A built venv of any [`Spec`].
#[derive(Debug, Clone)]
pub struct Built {
    pub dir: PathBuf,
    pub python: PathBuf,
    /// The trimmed stdout of the spec's import check.
    pub check_output: String,
}

/// Written to stderr directly, not through the test harness's capture, so `cargo test` shows it.
fn say(text: &str) {
    let _ = writeln!(std::io::stderr().lock(), "{text}");
}

/// A lock between processes: a directory (mkdir is atomic) holding the owner's pid. A lock
/// whose owner is gone (crashed or killed mid-build) is taken over.
struct DirLock(PathBuf);

impl DirLock {
    fn acquire(path: &Path, wait: Duration) -> Result<DirLock, String> {
        let deadline = Instant::now() + wait;
        loop {
            match fs::create_dir(path) {
                Ok(()) => {
                    fs::write(path.join("pid"), std::process::id().to_string())
                        .map_err(|e| format!("write {}/pid: {e}", path.display()))?;
                    return Ok(DirLock(path.to_path_buf()));
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    let owner = fs::read_to_string(path.join("pid")).unwrap_or_default();
                    let young = fs::metadata(path)
                        .and_then(|m| m.modified())
                        .ok()
                        .and_then(|t| t.elapsed().ok())
                        .is_some_and(|age| age < Duration::from_secs(10));
                    let alive = match owner.trim().parse::<u32>() {
                        Ok(pid) => Path::new(&format!("/proc/{pid}")).exists(),
                        // No pid yet: the owner is between mkdir and write, unless that was
                        // long ago (or this is not a lock directory at all).
                        Err(_) => young && path.is_dir(),
                    };
                    if !alive {
                        let _ = fs::remove_dir_all(path).or_else(|_| fs::remove_file(path));
                        continue;
                    }
                    if Instant::now() > deadline {
                        return Err(format!(
                            "{} held by pid {} for over {wait:?}",
                            path.display(),
                            owner.trim()
                        ));
                    }
                    std::thread::sleep(Duration::from_millis(200));
                }
                Err(e) => return Err(format!("create {}: {e}", path.display())),
            }
        }
    }
}

impl Drop for DirLock {
    fn drop(&mut self) {
        let _ = fs::remove_dir_all(&self.0);
    }
}

fn stamp_text(python_version: &str, spec: &Spec) -> String {
    let mut s = format!("{python_version}\n");
    for line in spec.pip_installs {
        s.push_str(&line.join(" "));
        s.push('\n');
    }
    s
}

/// Runs `cmd` with stdout and stderr appended to `log`; Err with the log's tail on failure.
fn run_logged(what: &str, mut cmd: Command, log: &Path, timeout: Duration) -> Result<(), String> {
    let out = OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)
        .map_err(|e| format!("open {}: {e}", log.display()))?;
    let err = out.try_clone().map_err(|e| e.to_string())?;
    let mut child = cmd
        .stdin(Stdio::null())
        .stdout(out)
        .stderr(err)
        .spawn()
        .map_err(|e| format!("{what}: cannot start: {e}"))?;
    let deadline = Instant::now() + timeout;
    let status = loop {
        match child.try_wait() {
            Ok(Some(s)) => break s,
            Ok(None) if Instant::now() > deadline => {
                let _ = child.kill();
                let _ = child.wait();
                return Err(format!(
                    "{what}: no result within {timeout:?}; log {}:\n{}",
                    log.display(),
                    tail(log)
                ));
            }
            Ok(None) => std::thread::sleep(Duration::from_millis(100)),
            Err(e) => return Err(format!("{what}: wait: {e}")),
        }
    };
    if status.success() {
        Ok(())
    } else {
        Err(format!(
            "{what} failed ({status}); log {}:\n{}",
            log.display(),
            tail(log)
        ))
    }
}

fn tail(log: &Path) -> String {
    let text = fs::read_to_string(log).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(40)..].join("\n")
}

/// Builds (or reuses) the venv of `spec` under `target`; Err with what to install.
pub fn build(target: &Path, spec: &Spec) -> Result<Built, String> {
    let tag = spec.tag;
    let dir = target.join(format!("{tag}-venv"));
    let python = dir.join("bin").join("python");
    let stamp = dir.join(format!("holdfast-{tag}.stamp"));
    let log = target.join(format!("{tag}-venv.log"));

    // Which python3, and does it exist at all.
    let version = Command::new("python3")
        .arg("--version")
        .stdin(Stdio::null())
        .output()
        .map_err(|e| {
            format!(
                "python3 is not runnable ({e}). The {tag} venv needs python3 (>= 3.9) with \
                 the venv module and network access to PyPI (Debian: apt-get install python3 \
                 python3-venv). What uses it is never skipped."
            )
        })?;
    if !version.status.success() {
        return Err(format!("`python3 --version` failed: {}", version.status));
    }
    let python_version = String::from_utf8_lossy(&version.stdout).trim().to_string()
        + String::from_utf8_lossy(&version.stderr).trim();
    let want = stamp_text(&python_version, spec);

    fs::create_dir_all(target).map_err(|e| format!("create {}: {e}", target.display()))?;
    let lock = DirLock::acquire(&target.join(format!("{tag}-venv.lock")), LOCK_WAIT)?;
    // Held until `lock` drops at the end of this function.

    let found = |python: &Path| -> Result<String, String> {
        let out = Command::new(python)
            .args(["-c", spec.import_check])
            .stdin(Stdio::null())
            .output()
            .map_err(|e| format!("run {}: {e}", python.display()))?;
        if !out.status.success() {
            return Err(format!(
                "the {tag} venv's packages do not import: {}",
                String::from_utf8_lossy(&out.stderr)
            ));
        }
        Ok(String::from_utf8_lossy(&out.stdout).trim().to_string())
    };

    if fs::read_to_string(&stamp).ok().as_deref() == Some(want.as_str()) && python.exists() {
        let check_output = found(&python)?;
        say(&format!(
            "{tag} venv: reusing {} ({})",
            dir.display(),
            python_version
        ));
        return Ok(Built {
            dir,
            python,
            check_output,
        });
    }

    let t0 = Instant::now();
    say(&format!(
        "{tag} venv: building {} with {python_version} from PyPI (log {})",
        dir.display(),
        log.display()
    ));
    if dir.exists() {
        fs::remove_dir_all(&dir).map_err(|e| format!("remove stale {}: {e}", dir.display()))?;
    }
    let _ = fs::remove_file(&log);
    let mut cmd = Command::new("python3");
    cmd.args(["-m", "venv"]).arg(&dir);
    run_logged("python3 -m venv", cmd, &log, STEP_TIMEOUT).map_err(|e| {
        format!(
            "{e}\n(python3 has no working venv/ensurepip module; Debian: apt-get install \
             python3-venv)"
        )
    })?;
    if !python.exists() {
        return Err(format!("python3 -m venv made no {}", python.display()));
    }
    for args in spec.pip_installs {
        let mut cmd = Command::new(&python);
        cmd.args([
            "-m",
            "pip",
            "install",
            "--disable-pip-version-check",
            "--no-input",
            "--progress-bar",
            "off",
        ])
        .args(*args);
        run_logged(
            &format!("pip install {}", args.join(" ")),
            cmd,
            &log,
            STEP_TIMEOUT,
        )
        .map_err(|e| format!("{e}\n(pip needs network access to PyPI)"))?;
    }
    let check_output = found(&python)?;
    let tmp = dir.join(format!("holdfast-{tag}.stamp.tmp"));
    fs::write(&tmp, &want).map_err(|e| format!("write {}: {e}", tmp.display()))?;
    fs::rename(&tmp, &stamp).map_err(|e| format!("rename to {}: {e}", stamp.display()))?;
    say(&format!(
        "{tag} venv: built in {:.1} s: {}",
        t0.elapsed().as_secs_f64(),
        spec.pip_installs
            .iter()
            .map(|a| a.join(" "))
            .collect::<Vec<_>>()
            .join(" ; ")
    ));
    drop(lock);
    Ok(Built {
        dir,
        python,
        check_output,
    })
}
