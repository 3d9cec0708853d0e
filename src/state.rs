//! Persistent state in `--state-dir`: parameter values, the mission and the signing state,
//! written atomically (write a temp file, fsync it, rename over the old one, fsync the
//! directory) so a crash at any moment leaves the old or the new file, never a broken one.
//! While the daemon runs, [`StateWriter`] does the writing on its own thread.

use std::collections::BTreeMap;
use std::fs;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Condvar, Mutex};

/// A state-file problem; names the file.
#[derive(Debug, thiserror::Error)]
pub enum StateError {
    #[error("{path}: {reason}")]
    Io { path: PathBuf, reason: String },
    #[error(
        "{path}: corrupt state file ({reason}); move it aside or delete it to start from the defaults"
    )]
    Corrupt { path: PathBuf, reason: String },
}

/// The state directory and what is in it.
#[derive(Debug, Clone)]
pub struct StateDir {
    dir: PathBuf,
}

/// Lock file: held (flock) by the daemon that owns the directory; holds its pid.
pub const LOCK_FILE: &str = "lock";

/// The claim on a state directory ([`StateDir::claim`]); released on drop.
#[derive(Debug)]
pub struct StateLock {
    _file: fs::File,
}

/// File holding the parameter values that differ from the configuration.
pub const PARAMS_FILE: &str = "params.toml";
/// File holding the uploaded mission and the local origin.
pub const MISSION_FILE: &str = "mission.json";

/// File holding the signing timestamp high-water mark (10 µs units since 2015), written ahead
/// of use so a restart never reuses a timestamp.
pub const SIGNING_FILE: &str = "signing.toml";
/// File holding a key rotated by SETUP_SIGNING (64 hex characters, mode 0600).
pub const SIGNING_KEY_FILE: &str = "signing.key";

#[derive(Debug, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct SavedSigning {
    timestamp: u64,
}

/// What persists of the mission service: the items as uploaded and the global origin.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SavedMission {
    pub origin: Option<crate::mission::LocalOrigin>,
    pub items: Vec<crate::mission::MissionItem>,
}

impl StateDir {
    /// Opens (creating if needed) the directory.
    pub fn open(dir: &Path) -> Result<StateDir, StateError> {
        fs::create_dir_all(dir).map_err(|e| StateError::Io {
            path: dir.to_path_buf(),
            reason: format!("cannot create the state directory: {e}"),
        })?;
        Ok(StateDir {
            dir: dir.to_path_buf(),
        })
    }

    /// Claims the directory for this process until the returned guard is dropped (or the
    /// process ends, however it ends: the kernel releases the lock), so two daemons never
    /// overwrite each other's parameters, mission or signing clock. With the claim held,
    /// temp files a killed writer left behind (`.NAME.tmp-PID`) are removed.
    pub fn claim(&self) -> Result<StateLock, StateError> {
        let path = self.dir.join(LOCK_FILE);
        let io = |reason: String| StateError::Io {
            path: path.clone(),
            reason,
        };
        let mut file = fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(|e| io(format!("cannot open the lock file: {e}")))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(fs::TryLockError::WouldBlock) => {
                let mut holder = String::new();
                let _ = std::io::Read::read_to_string(&mut file, &mut holder);
                let holder = holder.trim();
                return Err(io(format!(
                    "the state directory is in use by another holdfast ({}); give this one its own --state-dir",
                    if holder.is_empty() {
                        "pid unknown".to_string()
                    } else {
                        format!("pid {holder}")
                    }
                )));
            }
            Err(fs::TryLockError::Error(e)) => return Err(io(format!("cannot lock: {e}"))),
        }
        let pid = std::process::id().to_string();
        // Best effort: the pid is only for the message a second daemon prints.
        let _ = file
            .set_len(0)
            .and_then(|()| std::io::Write::write_all(&mut file, pid.as_bytes()));
        if let Ok(entries) = fs::read_dir(&self.dir) {
            for entry in entries.flatten() {
                let name = entry.file_name().to_string_lossy().into_owned();
                if name.starts_with('.') && name.contains(".tmp-") {
                    match fs::remove_file(entry.path()) {
                        Ok(()) => tracing::info!(
                            "removed {}: left by a writer that was killed mid-write",
                            entry.path().display()
                        ),
                        Err(e) => tracing::warn!("cannot remove {}: {e}", entry.path().display()),
                    }
                }
            }
        }
        Ok(StateLock { _file: file })
    }

    /// The default: `$XDG_STATE_HOME/holdfast`, else `$HOME/.local/state/holdfast`, else
    /// `./holdfast-state`.
    pub fn default_path() -> PathBuf {
        if let Some(x) = std::env::var_os("XDG_STATE_HOME").filter(|v| !v.is_empty()) {
            return PathBuf::from(x).join("holdfast");
        }
        if let Some(h) = std::env::var_os("HOME").filter(|v| !v.is_empty()) {
            return PathBuf::from(h).join(".local/state/holdfast");
        }
        PathBuf::from("holdfast-state")
    }

    pub fn path(&self) -> &Path {
        &self.dir
    }

    /// Parameter values saved earlier (empty when there is no file yet).
    pub fn load_params(&self) -> Result<BTreeMap<String, f64>, StateError> {
        let path = self.dir.join(PARAMS_FILE);
        let text = match fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(BTreeMap::new()),
            Err(e) => {
                return Err(StateError::Io {
                    path,
                    reason: format!("cannot read: {e}"),
                });
            }
        };
        let table: toml::Table = toml::from_str(&text).map_err(|e| StateError::Corrupt {
            path: path.clone(),
            reason: e.message().to_string(),
        })?;
        let mut out = BTreeMap::new();
        for (k, v) in table {
            let x = match v {
                toml::Value::Float(f) => f,
                toml::Value::Integer(i) => i as f64,
                other => {
                    return Err(StateError::Corrupt {
                        path,
                        reason: format!("`{k}` is {} , expected a number", other.type_str()),
                    });
                }
            };
            if !x.is_finite() {
                return Err(StateError::Corrupt {
                    path,
                    reason: format!("`{k}` is not finite"),
                });
            }
            out.insert(k, x);
        }
        Ok(out)
    }

    /// Replaces the saved parameter values atomically.
    pub fn save_params(&self, params: &BTreeMap<String, f64>) -> Result<(), StateError> {
        let mut text = String::from(
            "# holdfast parameters set over MAVLink (PARAM_SET); written atomically\n",
        );
        for (k, v) in params {
            text.push_str(&format!("{k} = {v:?}\n"));
        }
        write_atomic(&self.dir.join(PARAMS_FILE), text.as_bytes())
    }
}

impl StateDir {
    /// The mission saved earlier (`None` when there is no file yet).
    pub fn load_mission(&self) -> Result<Option<SavedMission>, StateError> {
        let path = self.dir.join(MISSION_FILE);
        let text = match fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => {
                return Err(StateError::Io {
                    path,
                    reason: format!("cannot read: {e}"),
                });
            }
        };
        serde_json::from_str(&text)
            .map(Some)
            .map_err(|e| StateError::Corrupt {
                path,
                reason: e.to_string(),
            })
    }

    /// The persisted signing timestamp; `None` if there is none yet.
    pub fn load_signing_timestamp(&self) -> Result<Option<u64>, StateError> {
        let path = self.dir.join(SIGNING_FILE);
        let text = match fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => {
                return Err(StateError::Io {
                    path,
                    reason: format!("cannot read: {e}"),
                });
            }
        };
        let saved: SavedSigning = toml::from_str(&text).map_err(|e| StateError::Corrupt {
            path: path.clone(),
            reason: e.message().to_string(),
        })?;
        Ok(Some(saved.timestamp))
    }

    /// Replaces the persisted signing timestamp atomically.
    pub fn save_signing_timestamp(&self, timestamp: u64) -> Result<(), StateError> {
        let text = format!(
            "# MAVLink 2 signing timestamp high-water mark, 10 us units since 2015-01-01 UTC.\n\
             # The daemon never signs with a timestamp at or below it after a restart.\n\
             timestamp = {timestamp}\n"
        );
        write_atomic(&self.dir.join(SIGNING_FILE), text.as_bytes())
    }

    /// Path of the key a SETUP_SIGNING rotated to.
    pub fn signing_key_path(&self) -> PathBuf {
        self.dir.join(SIGNING_KEY_FILE)
    }

    /// Writes a rotated key (owner-only permissions, atomically).
    pub fn save_signing_key(&self, hex: &str) -> Result<(), StateError> {
        write_atomic_private(&self.signing_key_path(), format!("{hex}\n").as_bytes())
    }

    /// Replaces the saved mission atomically.
    pub fn save_mission(&self, mission: &SavedMission) -> Result<(), StateError> {
        let path = self.dir.join(MISSION_FILE);
        let text = serde_json::to_string_pretty(mission).map_err(|e| StateError::Io {
            path: path.clone(),
            reason: format!("cannot encode: {e}"),
        })?;
        write_atomic(&path, text.as_bytes())
    }
}

/// Writes `bytes` to `path` so that a crash leaves either the old or the new content.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), StateError> {
    write_atomic_mode(path, bytes, false)
}

/// [`write_atomic`] for secrets: the file is readable by its owner only (mode 0600 on Unix)
/// from the moment it is created.
pub fn write_atomic_private(path: &Path, bytes: &[u8]) -> Result<(), StateError> {
    write_atomic_mode(path, bytes, true)
}

fn write_atomic_mode(path: &Path, bytes: &[u8], private: bool) -> Result<(), StateError> {
    let io = |reason: String| StateError::Io {
        path: path.to_path_buf(),
        reason,
    };
    // A bare file name has the parent "": the current directory.
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let file_name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "state".to_string());
    let tmp = dir.join(format!(".{file_name}.tmp-{}", std::process::id()));
    let result = (|| -> std::io::Result<()> {
        let mut options = fs::OpenOptions::new();
        options.write(true).create(true).truncate(true);
        #[cfg(unix)]
        if private {
            use std::os::unix::fs::OpenOptionsExt as _;
            // A leftover temp file would keep its old mode: start from none.
            let _ = fs::remove_file(&tmp);
            options.mode(0o600);
        }
        #[cfg(not(unix))]
        let _ = private;
        let mut f = options.open(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        drop(f);
        fs::rename(&tmp, path)?;
        // The rename is durable only once the directory entry is on disk.
        fs::File::open(dir)?.sync_all()?;
        Ok(())
    })();
    result.map_err(|e| {
        let _ = fs::remove_file(&tmp);
        io(format!("cannot write atomically: {e}"))
    })
}

/// Writes the state files on a thread of its own, so the async side never waits on a disk
/// (each write ends in two fsyncs). Each file keeps only its latest value to write: a burst of
/// changes (a PARAM_SET storm) costs one write per file the thread gets to, in order, and the
/// newest value always lands. [`StateWriter::finish`] writes what is pending and stops.
pub struct StateWriter {
    shared: Arc<(Mutex<Pending>, Condvar)>,
    thread: Option<std::thread::JoinHandle<()>>,
}

#[derive(Default)]
struct Pending {
    params: Option<BTreeMap<String, f64>>,
    mission: Option<SavedMission>,
    signing_timestamp: Option<u64>,
    /// The last write of each file, if it failed (cleared by a later success).
    failed: BTreeMap<&'static str, StateError>,
    closed: bool,
}

impl Pending {
    fn is_empty(&self) -> bool {
        self.params.is_none() && self.mission.is_none() && self.signing_timestamp.is_none()
    }
}

impl StateWriter {
    /// Starts the writer for `dir`. `timestamp_saved` is called with each signing timestamp
    /// once it is on disk.
    pub fn spawn(
        dir: StateDir,
        timestamp_saved: impl Fn(u64) + Send + 'static,
    ) -> std::io::Result<StateWriter> {
        let shared = Arc::new((Mutex::new(Pending::default()), Condvar::new()));
        let theirs = shared.clone();
        let thread = std::thread::Builder::new()
            .name("holdfast-state".into())
            .spawn(move || write_loop(&dir, &theirs, &timestamp_saved))?;
        Ok(StateWriter {
            shared,
            thread: Some(thread),
        })
    }

    /// Saves the parameter values (replacing any not yet written).
    pub fn save_params(&self, params: BTreeMap<String, f64>) {
        self.submit(|p| p.params = Some(params));
    }

    /// Saves the mission (replacing any not yet written).
    pub fn save_mission(&self, mission: SavedMission) {
        self.submit(|p| p.mission = Some(mission));
    }

    /// Saves the signing timestamp high-water mark (the larger of those not yet written).
    pub fn save_signing_timestamp(&self, timestamp: u64) {
        self.submit(|p| p.signing_timestamp = p.signing_timestamp.max(Some(timestamp)));
    }

    fn submit(&self, f: impl FnOnce(&mut Pending)) {
        let (pending, wake) = &*self.shared;
        f(&mut lock(pending));
        wake.notify_one();
    }

    /// Writes what is pending, stops the thread and returns the failure of any file whose
    /// last write failed.
    pub fn finish(mut self) -> Result<(), StateError> {
        self.stop();
        let mut pending = lock(&self.shared.0);
        match std::mem::take(&mut pending.failed).into_values().next() {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    fn stop(&mut self) {
        self.submit(|p| p.closed = true);
        if let Some(t) = self.thread.take()
            && t.join().is_err()
        {
            tracing::error!("the state writer panicked");
        }
    }
}

impl Drop for StateWriter {
    fn drop(&mut self) {
        self.stop();
    }
}

fn lock(m: &Mutex<Pending>) -> std::sync::MutexGuard<'_, Pending> {
    // Plain values, each written whole: valid whatever a panicking holder was doing.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

fn write_loop(dir: &StateDir, shared: &(Mutex<Pending>, Condvar), timestamp_saved: &dyn Fn(u64)) {
    let (pending, wake) = shared;
    loop {
        let (params, mission, timestamp) = {
            let mut p = lock(pending);
            while p.is_empty() && !p.closed {
                p = wake.wait(p).unwrap_or_else(|e| e.into_inner());
            }
            if p.is_empty() {
                return;
            }
            (
                p.params.take(),
                p.mission.take(),
                p.signing_timestamp.take(),
            )
        };
        let mut results = Vec::new();
        if let Some(params) = params {
            results.push((PARAMS_FILE, dir.save_params(&params)));
        }
        if let Some(mission) = mission {
            results.push((MISSION_FILE, dir.save_mission(&mission)));
        }
        if let Some(ts) = timestamp {
            let r = dir.save_signing_timestamp(ts);
            if r.is_ok() {
                timestamp_saved(ts);
            }
            results.push((SIGNING_FILE, r));
        }
        let mut p = lock(pending);
        for (file, r) in results {
            match r {
                Ok(()) => {
                    p.failed.remove(file);
                }
                Err(e) => {
                    tracing::error!("{e}");
                    p.failed.insert(file, e);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmpdir(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("holdfast-state-{tag}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn params_round_trip_and_missing_file_is_empty() {
        let d = tmpdir("rt");
        let s = StateDir::open(&d).unwrap();
        assert!(s.load_params().unwrap().is_empty());
        let mut p = BTreeMap::new();
        p.insert("CTRL_MODE".to_string(), 1.0);
        s.save_params(&p).unwrap();
        assert_eq!(s.load_params().unwrap(), p);
        // No temp file left behind.
        let names: Vec<_> = fs::read_dir(&d)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from(PARAMS_FILE)]);
        let _ = fs::remove_dir_all(&d);
    }

    #[test]
    fn mission_round_trip_and_corrupt_file_refused() {
        use crate::mission::{ItemFrame, LocalOrigin, MissionCommand, MissionItem};
        let d = tmpdir("mission");
        let s = StateDir::open(&d).unwrap();
        assert_eq!(s.load_mission().unwrap(), None);
        let m = SavedMission {
            origin: Some(LocalOrigin {
                lat_deg: 47.3977,
                lon_deg: 8.5456,
                alt_m: 400.0,
            }),
            items: vec![MissionItem {
                seq: 0,
                command: MissionCommand::Waypoint {
                    hold_s: 5.0,
                    acceptance_radius_m: 0.5,
                    yaw_rad: None,
                },
                frame: ItemFrame::LocalNed {
                    position_ned_m: [1.0, -2.0, 0.0],
                },
                autocontinue: true,
            }],
        };
        s.save_mission(&m).unwrap();
        assert_eq!(s.load_mission().unwrap(), Some(m));
        fs::write(d.join(MISSION_FILE), "{\"items\": [").unwrap();
        let e = s.load_mission().unwrap_err().to_string();
        assert!(e.contains(MISSION_FILE) && e.contains("corrupt"), "{e}");
        let _ = fs::remove_dir_all(&d);
    }

    #[test]
    fn corrupt_file_is_refused_naming_it() {
        let d = tmpdir("corrupt");
        let s = StateDir::open(&d).unwrap();
        fs::write(d.join(PARAMS_FILE), "CTRL_MODE = [").unwrap();
        let e = s.load_params().unwrap_err().to_string();
        assert!(e.contains(PARAMS_FILE) && e.contains("corrupt"), "{e}");
        fs::write(d.join(PARAMS_FILE), "CTRL_MODE = \"x\"").unwrap();
        assert!(s.load_params().is_err());
        let _ = fs::remove_dir_all(&d);
    }

    #[test]
    fn a_claimed_directory_refuses_a_second_claim_until_released() {
        let d = tmpdir("claim");
        let s = StateDir::open(&d).unwrap();
        std::fs::write(d.join(".mission.json.tmp-4242"), "half").unwrap();
        let held = s.claim().expect("first claim");
        assert!(
            !d.join(".mission.json.tmp-4242").exists(),
            "a killed writer's temp file is removed by the claimant"
        );
        let e = StateDir::open(&d).unwrap().claim().unwrap_err().to_string();
        assert!(
            e.contains("in use by another holdfast")
                && e.contains(&format!("pid {}", std::process::id())),
            "{e}"
        );
        drop(held);
        assert!(s.claim().is_ok(), "released on drop");
    }

    #[test]
    fn the_writer_lands_the_latest_value_of_each_file_by_finish() {
        let d = tmpdir("writer");
        let saved = Arc::new(Mutex::new(Vec::new()));
        let seen = saved.clone();
        let w = StateWriter::spawn(StateDir::open(&d).unwrap(), move |ts| {
            seen.lock().unwrap().push(ts)
        })
        .unwrap();
        let mut p = BTreeMap::new();
        for v in 0..50 {
            p.insert("CTRL_MODE".to_string(), f64::from(v));
            w.save_params(p.clone());
        }
        let mission = SavedMission::default();
        w.save_mission(mission.clone());
        w.save_signing_timestamp(7);
        w.save_signing_timestamp(5);
        w.finish().expect("every write succeeded");
        let s = StateDir::open(&d).unwrap();
        assert_eq!(s.load_params().unwrap()["CTRL_MODE"], 49.0);
        assert_eq!(s.load_mission().unwrap(), Some(mission));
        assert_eq!(s.load_signing_timestamp().unwrap(), Some(7));
        assert_eq!(
            saved.lock().unwrap().last(),
            Some(&7),
            "reported once on disk"
        );
        let _ = fs::remove_dir_all(&d);
    }

    #[test]
    fn the_writer_reports_a_write_that_failed() {
        let d = tmpdir("writer-fails");
        let w = StateWriter::spawn(StateDir::open(&d).unwrap(), |_| {}).unwrap();
        fs::remove_dir_all(&d).unwrap();
        w.save_params(BTreeMap::new());
        let e = w.finish().expect_err("the directory is gone");
        assert!(e.to_string().contains(PARAMS_FILE), "{e}");
    }
}
