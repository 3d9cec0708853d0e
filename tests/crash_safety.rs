//! Crash-safe state: a kill -9 loop while a ground station changes a parameter and uploads
//! missions as fast as the daemon answers; after every kill the state files parse and hold a
//! value that was set at some point (old or new, never broken), and the daemon starts again
//! and serves it. And a truncated or corrupted state file at start is refused with exit code
//! 2 and the file named (the documented choice), never a panic.

mod common;

use std::collections::BTreeSet;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::*;
use holdfast::state::StateDir;
use mavlink::dialects::common::*;

const ITERATIONS: u64 = 30;
const PARAM: &str = "REF_VMAX";

fn value(k: u64) -> f32 {
    0.2 + (k % 1000) as f32 * 0.001
}

fn item(seq: u16, north_m: f32) -> MavMessage {
    MavMessage::MISSION_ITEM_INT(MISSION_ITEM_INT_DATA {
        seq,
        frame: MavFrame::MAV_FRAME_LOCAL_NED,
        command: MavCmd::MAV_CMD_NAV_WAYPOINT,
        autocontinue: 1,
        x: (north_m * 1e4) as i32,
        y: 0,
        z: 0.0,
        target_system: 1,
        target_component: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        ..Default::default()
    })
}

/// Uploads `n` items; false if the daemon stopped answering (it was killed).
fn upload(gcs: &mut Gcs, n: u16) -> bool {
    gcs.send(&MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
        count: n,
        target_system: 1,
        target_component: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        ..Default::default()
    }));
    loop {
        let next = gcs.try_wait_for(Duration::from_millis(500), |_, m| match m {
            MavMessage::MISSION_REQUEST_INT(r) => Some(Some(r.seq)),
            MavMessage::MISSION_ACK(_) => Some(None),
            _ => None,
        });
        match next {
            Some(Some(seq)) => gcs.send(&item(seq, f32::from(n))),
            Some(None) => return true,
            None => return false,
        }
    }
}

#[test]
fn kill_9_during_param_set_and_mission_upload_leaves_old_or_new_state() {
    let dir = temp_dir("crash");
    let state = dir.join("state");
    let mut set_values: BTreeSet<u32> = BTreeSet::new();
    let default = holdfast::config::Config::load(None)
        .expect("config")
        .controller
        .reference
        .max_speed_mps as f32;
    set_values.insert(default.to_bits());
    let mut counts: BTreeSet<usize> = [0].into();
    let mut k = 0u64;
    let mut rng = 0x2545_F491_4F6C_DD1Du64;
    let started = Instant::now();
    for it in 0..ITERATIONS {
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "loop over its time budget"
        );
        // The files left by the last kill: they parse and hold a value set at some point.
        let sd = StateDir::open(&state).expect("state dir");
        let params = sd
            .load_params()
            .unwrap_or_else(|e| panic!("iteration {it}: params broken after kill -9: {e}"));
        let saved = params.get(PARAM).map(|v| *v as f32).unwrap_or(default);
        assert!(
            set_values.contains(&saved.to_bits()),
            "iteration {it}: {PARAM} = {saved} was never set"
        );
        let mission = sd
            .load_mission()
            .unwrap_or_else(|e| panic!("iteration {it}: mission broken after kill -9: {e}"));
        let n = mission.map_or(0, |m| m.items.len());
        assert!(
            counts.contains(&n),
            "iteration {it}: {n} items never uploaded"
        );

        let mut gcs = Gcs::new();
        let mut daemon = start_daemon(&mut gcs, free_udp_port(), &dir, &[]);
        // It starts with what the files hold.
        let served = gcs.param_set_read(PARAM);
        assert_eq!(served, saved, "iteration {it}: daemon serves another value");

        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        let kill_after = Duration::from_millis(50 + rng % 400);
        let t0 = Instant::now();
        while t0.elapsed() < kill_after {
            k += 1;
            let v = value(k);
            set_values.insert(v.to_bits());
            gcs.send(&MavMessage::PARAM_SET(PARAM_SET_DATA {
                param_value: v,
                target_system: 1,
                target_component: 1,
                param_id: PARAM.into(),
                param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
            }));
            if k.is_multiple_of(3) {
                let n = 1 + (k % 7) as u16;
                counts.insert(usize::from(n));
                upload(&mut gcs, n);
            }
        }
        // SIGKILL: no handler runs, no flush.
        let child = daemon.child.as_mut().expect("child");
        child.kill().expect("kill -9");
        child.wait().expect("reap");
        daemon.child = None;
    }
    eprintln!(
        "kill -9 loop: {ITERATIONS} kills, {k} PARAM_SETs, {} distinct mission sizes, {:.1} s",
        counts.len(),
        started.elapsed().as_secs_f64()
    );
}

trait ReadParam {
    fn param_set_read(&mut self, name: &str) -> f32;
}

impl ReadParam for Gcs {
    /// PARAM_REQUEST_READ by name; the PARAM_VALUE answer.
    fn param_set_read(&mut self, name: &str) -> f32 {
        self.send(&MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
            param_index: -1,
            target_system: 1,
            target_component: 1,
            param_id: name.into(),
        }));
        let name = name.to_string();
        self.wait_for(Duration::from_secs(5), "PARAM_VALUE", move |_, m| match m {
            MavMessage::PARAM_VALUE(p) if p.param_id.to_str().ok() == Some(name.as_str()) => {
                Some(p.param_value)
            }
            _ => None,
        })
    }
}

/// Starts the daemon on a state dir holding `file` = `bytes`; returns (exit code, stderr).
fn start_with(file: &str, bytes: &[u8]) -> (Option<i32>, String) {
    let dir = temp_dir("corrupt");
    let state = dir.join("state");
    std::fs::create_dir_all(&state).expect("state dir");
    std::fs::write(state.join(file), bytes).expect("write state file");
    let mut cmd = Command::new(holdfast_bin());
    cmd.arg("run")
        .arg("--vehicle")
        .arg(format!("udpin:127.0.0.1:{}", free_udp_port()))
        .arg("--gcs")
        .arg(format!("udpout:127.0.0.1:{}", free_udp_port()))
        .arg("--state-dir")
        .arg(&state)
        .stderr(Stdio::piped())
        .env("RUST_LOG", "warn");
    let mut g = ChildGuard::spawn("holdfast", cmd);
    let status = g.wait(Duration::from_secs(10));
    let mut err = String::new();
    use std::io::Read;
    g.child
        .as_mut()
        .and_then(|c| c.stderr.take())
        .expect("stderr")
        .read_to_string(&mut err)
        .expect("read stderr");
    (status.code(), err)
}

#[test]
fn corrupt_or_truncated_state_files_are_refused_naming_the_file() {
    let good_params = b"# holdfast parameters\nREF_VMAX = 0.25\nCTRL_MODE = 1.0\n";
    let good_mission = br#"{"origin": null, "items": []}"#;
    let mut cases: Vec<(&str, Vec<u8>)> = vec![
        ("params.toml", good_params[..good_params.len() - 6].to_vec()),
        ("params.toml", b"REF_VMAX = \"fast\"\n".to_vec()),
        ("params.toml", b"REF_VMAX = nan\n".to_vec()),
        ("params.toml", b"NO_SUCH_PARAM = 1.0\n".to_vec()),
        ("params.toml", b"REF_VMAX = -1.0\n".to_vec()),
        ("params.toml", vec![0xff, 0xfe, 0x00, 0x13]),
        ("mission.json", good_mission[..12].to_vec()),
        ("mission.json", b"{\"items\": [{\"seq\": 1e999}]}".to_vec()),
        ("mission.json", vec![0u8; 64]),
    ];
    // Bit flips in a valid file.
    for i in [2usize, 9, 17] {
        let mut m = good_mission.to_vec();
        m[i] ^= 0x40;
        cases.push(("mission.json", m));
    }
    for (file, bytes) in cases {
        let (code, err) = start_with(file, &bytes);
        assert_eq!(
            code,
            Some(2),
            "{file} {:?}: want exit 2, got {code:?}; stderr: {err}",
            String::from_utf8_lossy(&bytes)
        );
        assert!(err.contains(file), "{file}: stderr does not name it: {err}");
        assert!(!err.contains("panicked"), "{file}: panic: {err}");
    }
}
