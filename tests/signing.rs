//! MAVLink 2 signing (`--signing-key`): the MAC and replay rules of `link::signing` checked
//! directly, then the real daemon on loopback with a signed pymavlink client (accepted), an
//! unsigned one, a wrong-key one and a replayed captured frame (all refused, counted in
//! SYS_STATUS and reported by STATUSTEXT), SETUP_SIGNING key rotation, the key-file errors, and
//! the persisted timestamp across restarts. Every wait is bounded.

mod common;
#[path = "common/venv.rs"]
mod venv;

use std::net::UdpSocket;
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

use holdfast::link::codec::{Decoder, Encoder, FrameError, Signature};
use holdfast::link::signing::{self, MAX_STREAMS, NEW_STREAM_MAX_AGE, SignatureFault, Signing};
use mavlink::MAVLinkV2MessageRaw;
use mavlink::dialects::common::*;

use common::{ChildGuard, free_udp_port, holdfast_bin, temp_dir};

const KEY_HEX: &str = "4f1c0a5e9d2b7c3a18e6f0d4b2a97c51e3d8f6a0b4c2e9d7a5f3c1b0e8d6a4f2";
const NEW_KEY_HEX: &str = "a1b2c3d4e5f60718293a4b5c6d7e8f90112233445566778899aabbccddeeff00";

fn key(hex: &str) -> signing::Key {
    signing::parse_key(hex).expect("test key")
}

fn heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        mavtype: MavType::MAV_TYPE_GCS,
        ..Default::default()
    })
}

fn signer(hex: &str) -> Arc<Signing> {
    Arc::new(Signing::new(key(hex), 0))
}

fn verdict(d: &mut Decoder, bytes: &[u8]) -> Result<Signature, FrameError> {
    let mut out = d.decode(bytes);
    assert_eq!(out.len(), 1, "one frame per datagram: {out:?}");
    out.remove(0).map(|f| f.signature)
}

fn fault(r: Result<Signature, FrameError>) -> Option<SignatureFault> {
    match r {
        Err(FrameError::BadSignature { fault, .. }) => Some(fault),
        _ => None,
    }
}

/// The 48-bit timestamp of a signed frame.
fn timestamp_of(frame: &[u8]) -> Option<u64> {
    if frame.len() < 12 || frame[0] != 0xFD || frame[2] & 1 == 0 {
        return None;
    }
    let at = 10 + usize::from(frame[1]) + 2 + 1;
    let b = frame.get(at..at + 6)?;
    Some(u64::from_le_bytes([
        b[0], b[1], b[2], b[3], b[4], b[5], 0, 0,
    ]))
}

/// Re-signs `frame` with `ts` and `key` (a well-formed frame with an arbitrary timestamp).
fn resign(frame: &[u8], ts: u64, key: &signing::Key) -> Vec<u8> {
    let mut buf = [0u8; mavlink::consts::MAX_FRAME_SIZE];
    buf[..frame.len()].copy_from_slice(frame);
    let mut raw = MAVLinkV2MessageRaw::from_bytes_unparsed(buf);
    raw.signature_timestamp_bytes_mut()
        .copy_from_slice(&ts.to_le_bytes()[..6]);
    let mut sig = [0u8; 6];
    raw.calculate_signature(key, &mut sig);
    raw.signature_value_mut().copy_from_slice(&sig);
    raw.raw_bytes().to_vec()
}

// ---------------------------------------------------------------------------------------------
// The MAC and the replay windows

#[test]
fn good_frame_accepted_tampered_wrong_key_and_replay_refused() {
    let tx = signer(KEY_HEX);
    let mut enc = Encoder::new(255, 190).with_signing(tx.clone(), 7);
    let frame = enc.encode(&heartbeat());
    assert_eq!(frame[2] & 1, 1, "signed flag");

    let mut rx = Decoder::with_signing(signer(KEY_HEX));
    assert_eq!(
        verdict(&mut rx, &frame),
        Ok(Signature::Verified { link_id: 7 })
    );
    // The same bytes again: replayed.
    assert_eq!(
        fault(verdict(&mut rx, &frame)),
        Some(SignatureFault::Replayed)
    );
    assert_eq!(rx.stats().replayed, 1);

    // Tampered timestamp or link id (outside the CRC, inside the MAC): bad MAC.
    let mut t = enc.encode(&heartbeat());
    let ts_at = t.len() - 12;
    t[ts_at] ^= 0x01;
    assert_eq!(fault(verdict(&mut rx, &t)), Some(SignatureFault::BadMac));
    let mut l = enc.encode(&heartbeat());
    let link_at = l.len() - 13;
    l[link_at] = 9;
    assert_eq!(fault(verdict(&mut rx, &l)), Some(SignatureFault::BadMac));
    // Tampered signature bytes.
    let mut s = enc.encode(&heartbeat());
    let last = s.len() - 1;
    s[last] ^= 0x80;
    assert_eq!(fault(verdict(&mut rx, &s)), Some(SignatureFault::BadMac));
    // A bad MAC does not advance the window: the genuine next frame still passes.
    let next = enc.encode(&heartbeat());
    assert_eq!(
        verdict(&mut rx, &next),
        Ok(Signature::Verified { link_id: 7 })
    );

    // Wrong key.
    let mut other = Decoder::with_signing(signer(NEW_KEY_HEX));
    assert_eq!(
        fault(verdict(&mut other, &enc.encode(&heartbeat()))),
        Some(SignatureFault::BadMac)
    );
    assert_eq!(other.stats().bad_signature, 1);

    // Unsigned frames are reported as such (the policy is the daemon's).
    let unsigned = Encoder::new(255, 190).encode(&heartbeat());
    assert_eq!(verdict(&mut rx, &unsigned), Ok(Signature::Unsigned));
}

#[test]
fn old_timestamps_on_a_known_or_new_stream_are_refused() {
    let k = key(KEY_HEX);
    let tx = Arc::new(Signing::new(k, 0));
    let mut enc = Encoder::new(255, 190).with_signing(tx, 1);
    let mut rx = Decoder::with_signing(signer(KEY_HEX));
    let fresh = enc.encode(&heartbeat());
    let now = timestamp_of(&fresh).expect("signed");
    // A new stream more than a minute behind the clock is stale.
    let old = resign(&fresh, now - NEW_STREAM_MAX_AGE - 100_000, &k);
    assert_eq!(fault(verdict(&mut rx, &old)), Some(SignatureFault::Stale));
    // A new stream within the minute is fine ...
    let recent = resign(&fresh, now - 10 * signing::UNITS_PER_S, &k);
    assert_eq!(
        verdict(&mut rx, &recent),
        Ok(Signature::Verified { link_id: 1 })
    );
    // ... and from then on only newer timestamps pass on that stream.
    let older = resign(&fresh, now - 20 * signing::UNITS_PER_S, &k);
    assert_eq!(
        fault(verdict(&mut rx, &older)),
        Some(SignatureFault::Replayed)
    );
    assert_eq!(
        verdict(&mut rx, &fresh),
        Ok(Signature::Verified { link_id: 1 })
    );
}

#[test]
fn streams_are_independent_and_the_table_is_bounded() {
    let tx = signer(KEY_HEX);
    let mut a = Encoder::new(255, 190).with_signing(tx.clone(), 1);
    let mut b = Encoder::new(255, 191).with_signing(tx.clone(), 1);
    let mut a_link2 = Encoder::new(255, 190).with_signing(tx.clone(), 2);
    let first = a.encode(&heartbeat()); // oldest timestamp
    let second = a_link2.encode(&heartbeat());
    let third = b.encode(&heartbeat()); // newest
    let verifier = signer(KEY_HEX);
    let mut rx = Decoder::with_signing(verifier.clone());
    // Newest first: the older frames are on other streams, so they still pass.
    assert!(matches!(
        verdict(&mut rx, &third),
        Ok(Signature::Verified { .. })
    ));
    assert!(matches!(
        verdict(&mut rx, &second),
        Ok(Signature::Verified { .. })
    ));
    assert!(matches!(
        verdict(&mut rx, &first),
        Ok(Signature::Verified { .. })
    ));
    assert_eq!(verifier.streams(), 3);

    // Many streams: the table stays bounded, and evicted streams cannot be replayed.
    let mut captured = Vec::new();
    for sys in 0..=255u8 {
        let mut e = Encoder::new(sys, 1).with_signing(tx.clone(), 9);
        let f = e.encode(&heartbeat());
        assert!(matches!(
            verdict(&mut rx, &f),
            Ok(Signature::Verified { .. })
        ));
        captured.push(f);
        assert!(verifier.streams() <= MAX_STREAMS);
    }
    assert_eq!(verifier.streams(), MAX_STREAMS);
    for f in &captured {
        assert!(
            fault(verdict(&mut rx, f)).is_some(),
            "a captured frame was accepted twice"
        );
    }
}

#[test]
fn clock_starts_past_the_persisted_timestamp_and_reservations_lead_it() {
    let future = signing::now_timestamp() + 3600 * signing::UNITS_PER_S;
    let s = Arc::new(Signing::new(key(KEY_HEX), future));
    let mut enc = Encoder::autopilot().with_signing(s.clone(), 1);
    let t1 = timestamp_of(&enc.encode(&heartbeat())).expect("signed");
    let t2 = timestamp_of(&enc.encode(&heartbeat())).expect("signed");
    assert!(t1 >= future && t2 > t1, "{future} {t1} {t2}");
    let r = s.reservation().expect("nothing reserved yet");
    assert!(r >= t2 + signing::PERSIST_MARGIN);
    s.reserved(r);
    assert_eq!(s.reservation(), None, "fresh reservation needs no rewrite");
}

#[test]
fn key_rotation_refuses_the_old_key() {
    let tx = signer(KEY_HEX);
    let rx = signer(KEY_HEX);
    let mut enc = Encoder::new(255, 190).with_signing(tx.clone(), 1);
    let mut dec = Decoder::with_signing(rx.clone());
    assert!(matches!(
        verdict(&mut dec, &enc.encode(&heartbeat())),
        Ok(Signature::Verified { .. })
    ));
    rx.rotate(key(NEW_KEY_HEX), 0);
    assert_eq!(rx.key(), key(NEW_KEY_HEX));
    assert_eq!(
        fault(verdict(&mut dec, &enc.encode(&heartbeat()))),
        Some(SignatureFault::BadMac)
    );
    tx.rotate(key(NEW_KEY_HEX), 0);
    assert!(matches!(
        verdict(&mut dec, &enc.encode(&heartbeat())),
        Ok(Signature::Verified { .. })
    ));
}

// ---------------------------------------------------------------------------------------------
// The daemon

fn write_key(dir: &Path, name: &str, text: &str) -> std::path::PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).expect("write key file");
    p
}

fn daemon(gcs: &str, state: &Path, key_file: &Path) -> ChildGuard {
    let mut cmd = Command::new(holdfast_bin());
    cmd.arg("run")
        .arg("--vehicle")
        .arg("sim")
        .arg("--gcs")
        .arg(gcs)
        .arg("--state-dir")
        .arg(state)
        .arg("--signing-key")
        .arg(key_file)
        .env("RUST_LOG", "warn");
    ChildGuard::spawn("holdfast", cmd)
}

#[test]
fn bad_key_files_are_refused_naming_the_file() {
    let dir = temp_dir("sign-badkey");
    for (name, text) in [
        ("short.key", "abcd\n"),
        ("nothex.key", &"zz".repeat(32)),
        ("long.key", &format!("{KEY_HEX}00")),
    ] {
        let p = write_key(&dir, name, text);
        let out = Command::new(holdfast_bin())
            .args(["run", "--vehicle", "sim", "--gcs", "udpout:127.0.0.1:9"])
            .arg("--state-dir")
            .arg(dir.join("state"))
            .arg("--signing-key")
            .arg(&p)
            .stdin(Stdio::null())
            .output()
            .expect("run holdfast");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{name}: {err}");
        assert!(
            err.contains(name),
            "{name}: error does not name the file: {err}"
        );
    }
    let out = Command::new(holdfast_bin())
        .args(["run", "--vehicle", "sim", "--gcs", "udpout:127.0.0.1:9"])
        .arg("--state-dir")
        .arg(dir.join("state"))
        .arg("--signing-key")
        .arg(dir.join("missing.key"))
        .stdin(Stdio::null())
        .output()
        .expect("run holdfast");
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("missing.key"));
}

/// Signed timestamps of the daemon's frames for `d`, verified with `key`.
fn daemon_timestamps(sock: &UdpSocket, key_hex: &str, d: Duration) -> Vec<u64> {
    let mut rx = Decoder::with_signing(signer(key_hex));
    let mut out = Vec::new();
    let deadline = Instant::now() + d;
    let mut buf = [0u8; 65536];
    while Instant::now() < deadline {
        if let Ok((n, _)) = sock.recv_from(&mut buf) {
            let mut at = 0;
            // One datagram may hold several frames: walk them for their timestamps.
            while at + 12 <= n && buf[at] == 0xFD {
                let len =
                    10 + usize::from(buf[at + 1]) + 2 + if buf[at + 2] & 1 == 1 { 13 } else { 0 };
                let frame = &buf[at..(at + len).min(n)];
                match timestamp_of(frame) {
                    Some(ts) => out.push(ts),
                    None => panic!("the daemon sent an unsigned frame: {frame:02x?}"),
                }
                at += len;
            }
            for r in rx.decode(&buf[..n]) {
                let sig = r.map(|f| f.signature);
                assert!(
                    matches!(sig, Ok(Signature::Verified { .. })),
                    "a daemon frame did not verify: {sig:?}"
                );
            }
        }
    }
    out
}

/// Discards what is queued on `sock` (frames of a daemon that has exited).
fn drain(sock: &UdpSocket) {
    let mut buf = [0u8; 65536];
    while sock.recv_from(&mut buf).is_ok() {}
}

#[test]
fn timestamps_survive_restarts() {
    let dir = temp_dir("sign-restart");
    let state = dir.join("state");
    let key_file = write_key(&dir, "gcs.key", &format!("{KEY_HEX}\n"));
    let sock = UdpSocket::bind("127.0.0.1:0").expect("bind");
    sock.set_read_timeout(Some(Duration::from_millis(50)))
        .expect("timeout");
    let url = format!("udpout:{}", sock.local_addr().expect("addr"));

    let mut d = daemon(&url, &state, &key_file);
    let mut before = daemon_timestamps(&sock, KEY_HEX, Duration::from_secs(3));
    assert!(before.len() > 5, "too few frames: {}", before.len());
    assert!(before.windows(2).all(|w| w[1] > w[0]), "not increasing");
    d.terminate();
    assert!(d.wait(Duration::from_secs(10)).success());
    // What was still queued from the stopped daemon counts too.
    before.extend(daemon_timestamps(
        &sock,
        KEY_HEX,
        Duration::from_millis(300),
    ));
    let last = *before.last().expect("frames");
    let saved = std::fs::read_to_string(state.join("signing.toml")).expect("signing.toml");
    assert!(saved.contains("timestamp"), "{saved}");

    let mut d = daemon(&url, &state, &key_file);
    let after = daemon_timestamps(&sock, KEY_HEX, Duration::from_secs(2));
    assert!(!after.is_empty());
    assert!(
        after[0] > last,
        "first after restart {} <= last before {last}",
        after[0]
    );
    d.terminate();
    assert!(d.wait(Duration::from_secs(10)).success());
    drain(&sock);

    // A high-water mark ahead of the clock (e.g. a vehicle without RTC, or one that accepted a
    // GCS clock in the future): the restarted daemon signs above it, never below.
    let future = signing::now_timestamp() + 3600 * signing::UNITS_PER_S;
    std::fs::write(
        state.join("signing.toml"),
        format!("timestamp = {future}\n"),
    )
    .expect("write");
    let mut d = daemon(&url, &state, &key_file);
    let after = daemon_timestamps(&sock, KEY_HEX, Duration::from_secs(2));
    assert!(!after.is_empty());
    assert!(after[0] > future, "{} <= persisted {future}", after[0]);
    d.terminate();
    assert!(d.wait(Duration::from_secs(10)).success());
    let saved: u64 = std::fs::read_to_string(state.join("signing.toml"))
        .expect("signing.toml")
        .lines()
        .find_map(|l| {
            l.strip_prefix("timestamp = ")
                .and_then(|v| v.trim().parse().ok())
        })
        .expect("timestamp line");
    assert!(saved >= *after.last().expect("frames"));

    // A corrupt signing.toml is refused at start, naming the file.
    std::fs::write(state.join("signing.toml"), "timestamp = \"soon\"\n").expect("write");
    let mut d = daemon(&url, &state, &key_file);
    let status = d.wait(Duration::from_secs(10));
    assert_eq!(status.code(), Some(2));
}

#[test]
fn pymavlink_signed_accepted_unsigned_wrong_key_and_replay_refused() {
    let venv = venv::venv();
    let dir = temp_dir("sign-pymavlink");
    let state = dir.join("state");
    let key_file = write_key(&dir, "gcs.key", &format!("{KEY_HEX}\n"));
    let port = free_udp_port();
    let mut d = daemon(&format!("udpin:127.0.0.1:{port}"), &state, &key_file);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/interop/pymavlink_signing.py");
    let out = Command::new(&venv.python)
        .arg(&script)
        .arg(port.to_string())
        .arg(KEY_HEX)
        .arg(NEW_KEY_HEX)
        .current_dir(script.parent().expect("dir"))
        .env("MAVLINK20", "1")
        .stdin(Stdio::null())
        .output()
        .expect("run python");
    let text = String::from_utf8_lossy(&out.stdout);
    let fails: Vec<&str> = text
        .lines()
        .filter(|l| l.starts_with("CHECK FAIL"))
        .collect();
    let oks = text.lines().filter(|l| l.starts_with("CHECK OK")).count();
    assert!(
        out.status.success() && fails.is_empty() && oks >= 25,
        "pymavlink signing script: status {:?}, {oks} ok, failed: {fails:#?}\n--- stdout\n{text}\n--- stderr\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    // The rotated key is kept for the next start (owner-only).
    let rotated = state.join("signing.key");
    let saved = std::fs::read_to_string(&rotated).expect("signing.key");
    assert_eq!(saved.trim(), NEW_KEY_HEX);
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt as _;
        let mode = std::fs::metadata(&rotated)
            .expect("meta")
            .permissions()
            .mode();
        assert_eq!(mode & 0o077, 0, "signing.key readable by others: {mode:o}");
    }
    d.terminate();
    assert!(d.wait(Duration::from_secs(10)).success());

    // Restarted with the same --signing-key file (older than signing.key): the rotated key
    // is the one in force.
    let sock = UdpSocket::bind("127.0.0.1:0").expect("bind");
    sock.set_read_timeout(Some(Duration::from_millis(50)))
        .expect("timeout");
    let url = format!("udpout:{}", sock.local_addr().expect("addr"));
    let mut d = daemon(&url, &state, &key_file);
    let ts = daemon_timestamps(&sock, NEW_KEY_HEX, Duration::from_secs(2));
    assert!(!ts.is_empty(), "nothing signed with the rotated key");
    d.terminate();
    assert!(d.wait(Duration::from_secs(10)).success());
}

fn odometry(time_usec: u64) -> MavMessage {
    MavMessage::ODOMETRY(ODOMETRY_DATA {
        time_usec,
        q: [1.0, 0.0, 0.0, 0.0],
        frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
        child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
        pose_covariance: [f32::NAN; 21],
        velocity_covariance: [f32::NAN; 21],
        ..Default::default()
    })
}

/// Signatures of the SET_ACTUATOR_CONTROL_TARGET frames received for `d`.
fn thruster_answers(sock: &UdpSocket, rx: &mut Decoder, d: Duration) -> Vec<Signature> {
    let mut out = Vec::new();
    let deadline = Instant::now() + d;
    let mut buf = [0u8; 65536];
    while Instant::now() < deadline {
        if let Ok((n, _)) = sock.recv_from(&mut buf) {
            for f in rx.decode(&buf[..n]).into_iter().flatten() {
                if let MavMessage::SET_ACTUATOR_CONTROL_TARGET(_) = f.msg {
                    out.push(f.signature);
                }
            }
        }
    }
    out
}

#[test]
fn signed_vehicle_link_acts_only_on_verified_odometry() {
    let dir = temp_dir("sign-vehicle");
    let key_file = write_key(&dir, "gcs.key", KEY_HEX);
    let config =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("config/default.toml"))
            .expect("default config")
            .replace("vehicle_link = false", "vehicle_link = true");
    assert!(config.contains("vehicle_link = true"));
    let config_file = dir.join("signed-vehicle.toml");
    std::fs::write(&config_file, config).expect("write config");
    let vehicle_port = free_udp_port();
    let gcs = UdpSocket::bind("127.0.0.1:0").expect("bind gcs");
    let mut cmd = Command::new(holdfast_bin());
    cmd.arg("run")
        .arg("--config")
        .arg(&config_file)
        .arg("--vehicle")
        .arg(format!("udpin:127.0.0.1:{vehicle_port}"))
        .arg("--gcs")
        .arg(format!("udpout:{}", gcs.local_addr().expect("addr")))
        .arg("--state-dir")
        .arg(dir.join("state"))
        .arg("--signing-key")
        .arg(&key_file)
        .env("RUST_LOG", "warn");
    let mut d = ChildGuard::spawn("holdfast", cmd);
    // Up once it is heard on the GCS side.
    gcs.set_read_timeout(Some(Duration::from_secs(20)))
        .expect("timeout");
    let mut buf = [0u8; 2048];
    gcs.recv_from(&mut buf).expect("the daemon is up");

    let vehicle = UdpSocket::bind("127.0.0.1:0").expect("bind vehicle");
    vehicle
        .set_read_timeout(Some(Duration::from_millis(50)))
        .expect("timeout");
    let to = ("127.0.0.1", vehicle_port);
    let mut rx = Decoder::with_signing(signer(KEY_HEX));

    // Unsigned odometry: not acted on, so no thruster command comes back.
    let mut plain = Encoder::new(1, 197);
    for i in 0..20u64 {
        vehicle
            .send_to(&plain.encode(&odometry(1_000_000 + i * 20_000)), to)
            .expect("send");
        std::thread::sleep(Duration::from_millis(20));
    }
    let answers = thruster_answers(&vehicle, &mut rx, Duration::from_millis(500));
    assert!(
        answers.is_empty(),
        "answered unsigned odometry: {answers:?}"
    );

    // Signed odometry: answered, and the answer is signed.
    let mut signed = Encoder::new(1, 197).with_signing(signer(KEY_HEX), 5);
    for i in 0..20u64 {
        vehicle
            .send_to(&signed.encode(&odometry(2_000_000 + i * 20_000)), to)
            .expect("send");
        std::thread::sleep(Duration::from_millis(20));
    }
    let answers = thruster_answers(&vehicle, &mut rx, Duration::from_millis(500));
    assert!(!answers.is_empty(), "no answer to signed odometry");
    assert!(
        answers
            .iter()
            .all(|s| matches!(s, Signature::Verified { link_id: 0 })),
        "{answers:?}"
    );
    d.terminate();
    assert!(d.wait(Duration::from_secs(10)).success());
}
