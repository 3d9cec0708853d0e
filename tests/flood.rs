//! A junk flood on both links while holding station: the real daemon and the real
//! `holdfast-sitl` in lockstep; two flooder threads send tens of thousands of datagrams per
//! second (random bytes, bit-flipped and truncated valid frames, valid frames with absurd
//! fields: NaN/Inf/1e30, out-of-range enums, MISSION_COUNT 65535, param ids without NUL) to
//! the daemon's GCS port and to its vehicle port. Asserted: no lockstep answer missed, the
//! RMS position error unchanged against a run of the same seed without the flood, the flood
//! counted in SYS_STATUS errors_comm, and the daemon still answering commands afterwards.
//!
//! What the flood does not contain, by construction (each candidate datagram is run through
//! holdfast's own decoder and converter and dropped if it would be acted on): frames a
//! legitimate peer sends to steer the vehicle (arm, mode, accepted setpoints, in-range
//! PARAM_SETs, mission uploads) and, on the vehicle link, decodable odometry. Those are
//! authentication questions (MAVLink signing), not robustness ones.

mod common;
#[path = "support/pipeline.rs"]
mod pipeline;

use std::net::UdpSocket;
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use common::*;
use holdfast::link::codec::{Decoder, FrameError};
use holdfast::link::convert::{self, VehicleFrame};
use holdfast::mission::MissionInput;
use holdfast::types::GcsRequest;
use mavlink::dialects::common::*;

/// A small deterministic generator (xorshift64*), so the test needs no extra crate.
struct Rng(u64);

impl Rng {
    fn new(seed: u64) -> Rng {
        Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
    fn range(&mut self, lo: usize, hi: usize) -> usize {
        lo + self.below(hi - lo)
    }
    fn byte(&mut self) -> u8 {
        self.next() as u8
    }
}

/// Real-time factor of the flooded run (the baseline runs as fast as the link allows: in
/// lockstep the trajectory for a seed does not depend on the pace).
const SPEED: f64 = 20.0;
/// Simulated seconds per run; the flood covers the window after settling, up to the tail.
const DURATION_S: f64 = 200.0;
const TAIL_S: f64 = 30.0;
const SETTLE_S: f64 = 20.0;
/// Target rate per link (datagrams per second) and the hard caps of the flood.
const RATE_PER_LINK: u64 = 20_000;
const MAX_FLOOD: Duration = Duration::from_secs(20);
const SEED: u64 = 7;

/// Whether the daemon would act on this GCS datagram (then it is not junk).
fn gcs_acts_on(bytes: &[u8]) -> bool {
    let mut d = Decoder::new();
    for r in d.decode(bytes) {
        match r {
            Ok(frame) => {
                if let Some(m) = convert::mission_from_gcs(&frame, 0) {
                    match m {
                        MissionInput::Count { count, .. } if count > 512 => continue,
                        MissionInput::RequestList { .. } | MissionInput::Request { .. } => continue,
                        _ => return true,
                    }
                }
                match convert::from_gcs(&frame) {
                    None
                    | Some(GcsRequest::Heartbeat { .. })
                    | Some(GcsRequest::Rejected(_))
                    | Some(GcsRequest::Timesync { .. })
                    | Some(GcsRequest::ParamRequestRead(_)) => {}
                    Some(GcsRequest::ParamSet { name, value }) => {
                        let known = holdfast::params::ParamTable::new(&CONFIG)
                            .index_of(&name)
                            .is_some();
                        if known && value.is_finite() {
                            return true;
                        }
                    }
                    Some(GcsRequest::Command { id, .. })
                        if ![224, 511, 512, 410, 520].contains(&id) => {}
                    Some(_) => return true,
                }
            }
            Err(FrameError::InvalidEnum {
                command: Some(raw), ..
            }) => {
                if let Some(r) = convert::from_raw_command(&raw)
                    && !matches!(r, GcsRequest::Command { .. } | GcsRequest::Rejected(_))
                {
                    return true;
                }
            }
            Err(FrameError::InvalidEnum { header, .. })
                if header.message_id == holdfast::link::codec::MISSION_ITEM_INT_ID =>
            {
                return true;
            }
            Err(_) => {}
        }
    }
    false
}

/// Whether the daemon would take this vehicle datagram as (half of) an odometry sample.
fn vehicle_acts_on(bytes: &[u8]) -> bool {
    let mut d = Decoder::new();
    d.decode(bytes)
        .into_iter()
        .flatten()
        .any(|f| !matches!(convert::vehicle_frame(&f), VehicleFrame::Other))
}

static CONFIG: std::sync::LazyLock<holdfast::config::Config> =
    std::sync::LazyLock::new(|| holdfast::config::Config::load(None).expect("config"));

fn encode(sys: u8, comp: u8, seq: u8, msg: &MavMessage) -> Vec<u8> {
    let mut buf = Vec::new();
    let h = mavlink::MavHeader {
        system_id: sys.into(),
        component_id: comp,
        sequence: seq,
    };
    mavlink::write_versioned_msg(&mut buf, mavlink::MavlinkVersion::V2, h, msg).expect("encode");
    buf
}

fn absurd(rng: &mut Rng) -> f32 {
    match rng.below(6) {
        0 => f32::NAN,
        1 => f32::INFINITY,
        2 => f32::NEG_INFINITY,
        3 => 1e30,
        4 => -1e30,
        _ => f32::from_bits(rng.next() as u32),
    }
}

/// Valid frames a sane GCS never sends: absurd numbers, unknown enums, oversize counts.
fn absurd_frames(rng: &mut Rng, seq: u8) -> Vec<u8> {
    let m = match rng.below(6) {
        0 => MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            x: absurd(rng),
            y: absurd(rng),
            yaw: absurd(rng),
            type_mask: PositionTargetTypemask::from_bits_truncate(2556),
            target_system: 1,
            target_component: 1,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
            ..Default::default()
        }),
        1 => MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: 65535,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        }),
        2 => MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: absurd(rng),
            target_system: 1,
            target_component: 1,
            param_id: "CTRL_MODE".into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }),
        3 => MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: absurd(rng),
            param2: absurd(rng),
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        }),
        4 => MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
            param_index: -1,
            target_system: 1,
            target_component: 1,
            param_id: "XXXXXXXXXXXXXXXX".into(),
        }),
        _ => MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: rng.next() as u32,
            ..Default::default()
        }),
    };
    encode(255, rng.range(100, 250) as u8, seq, &m)
}

/// A realistic ODOMETRY frame (the vehicle link's bread and butter) to corrupt.
fn odometry_frame(rng: &mut Rng, seq: u8) -> Vec<u8> {
    encode(
        1,
        197,
        seq,
        &MavMessage::ODOMETRY(ODOMETRY_DATA {
            time_usec: rng.next(),
            x: (rng.below(2000) as f32 - 1000.0) / 1000.0,
            q: [1.0, 0.0, 0.0, 0.0],
            frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
            child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
            ..Default::default()
        }),
    )
}

fn corrupt(rng: &mut Rng, mut f: Vec<u8>) -> Vec<u8> {
    match rng.below(3) {
        0 => {
            let k = rng.below(f.len());
            f[k] ^= 1 << rng.below(8);
        }
        1 => f.truncate(rng.below(f.len())),
        _ => {
            let k = rng.range(10, f.len());
            f[k] = rng.byte();
        }
    }
    f
}

/// A corpus of junk datagrams for one link, none of which the daemon would act on.
fn corpus(vehicle: bool, n: usize, seed: u64) -> Vec<Vec<u8>> {
    let mut rng = Rng::new(seed);
    let mut out = Vec::with_capacity(n);
    let mut seq = 0u8;
    while out.len() < n {
        seq = seq.wrapping_add(1);
        let d = match rng.below(5) {
            0 => {
                let n = rng.range(1, 280);
                (0..n).map(|_| rng.byte()).collect()
            }
            1 => {
                let id = pipeline::INTERESTING_IDS[rng.below(pipeline::INTERESTING_IDS.len())];
                let len = rng.below(60);
                let p: Vec<u8> = (0..len).map(|_| rng.byte()).collect();
                pipeline::frame_v2(255, 190, seq, id, &p)
            }
            2 => absurd_frames(&mut rng, seq),
            3 => {
                let f = odometry_frame(&mut rng, seq);
                corrupt(&mut rng, f)
            }
            _ => {
                let f = absurd_frames(&mut rng, seq);
                corrupt(&mut rng, f)
            }
        };
        let acts = if vehicle {
            vehicle_acts_on(&d)
        } else {
            gcs_acts_on(&d)
        };
        if !acts && !d.is_empty() {
            out.push(d);
        }
    }
    out
}

/// Sends the corpus round-robin at `rate` per second until `stop`; returns (sent, seconds).
fn flood(to: u16, junk: Vec<Vec<u8>>, rate: u64, stop: Arc<AtomicBool>) -> (u64, f64) {
    let sock = UdpSocket::bind("127.0.0.1:0").expect("bind flooder");
    sock.set_nonblocking(true).expect("nonblocking");
    let to = std::net::SocketAddr::from(([127, 0, 0, 1], to));
    let start = Instant::now();
    let mut sent = 0u64;
    let mut i = 0usize;
    let mut drain = [0u8; 2048];
    while !stop.load(Ordering::Relaxed) && start.elapsed() < MAX_FLOOD {
        // Batches of 100, paced to the target rate.
        for _ in 0..100 {
            if sock.send_to(&junk[i % junk.len()], to).is_ok() {
                sent += 1;
            }
            i += 1;
        }
        while sock.recv_from(&mut drain).is_ok() {}
        let due = Duration::from_secs_f64(sent as f64 / rate as f64);
        if let Some(wait) = due.checked_sub(start.elapsed()) {
            std::thread::sleep(wait);
        }
    }
    (sent, start.elapsed().as_secs_f64())
}

struct RunResult {
    rms_m: f64,
    mean_m: f64,
    lockstep_misses: u64,
    flood: Option<((u64, f64), (u64, f64))>,
    errors_comm: (u16, u16),
}

fn sys_status_errors(gcs: &mut Gcs) -> u16 {
    gcs.wait_for(Duration::from_secs(5), "SYS_STATUS", |_, m| match m {
        MavMessage::SYS_STATUS(s) => Some(s.errors_comm),
        _ => None,
    })
}

fn run(tag: &str, with_flood: bool) -> RunResult {
    let dir = temp_dir(tag);
    let truth = dir.join("truth.csv");
    let vport = free_udp_port();
    let gport = free_udp_port();
    let mut gcs = Gcs::new();
    let gcs_in = format!("udpin:127.0.0.1:{gport}");
    let _daemon = start_daemon(&mut gcs, vport, &dir, &["--gcs".as_ref(), gcs_in.as_ref()]);

    let mut sitl_cmd = Command::new(sitl_bin());
    sitl_cmd
        .arg("--autopilot")
        .arg(format!("udpout:127.0.0.1:{vport}"))
        // Both runs paced: at full speed the baseline could finish before the ground
        // station's setpoint lands.
        .arg("--speed")
        .arg(SPEED.to_string())
        .arg("--seed")
        .arg(SEED.to_string())
        .arg("--duration")
        .arg(DURATION_S.to_string())
        .arg("--truth")
        .arg(&truth)
        .stdout(Stdio::piped())
        .env("RUST_LOG", "warn");
    let mut sitl = ChildGuard::spawn("holdfast-sitl", sitl_cmd);

    gcs.wait_estimate(Duration::from_secs(20));
    assert_eq!(gcs.arm(), MavResult::MAV_RESULT_ACCEPTED, "arm");
    assert_eq!(gcs.set_mode(4), MavResult::MAV_RESULT_ACCEPTED, "GUIDED");
    gcs.setpoint(0.0, 0.0, 0.0);
    gcs.drain_for(Duration::from_millis(100));
    let t_set = f64::from(gcs.last_time_boot_ms) / 1000.0;
    // Settle, then flood (or not) for the rest of the run.
    while f64::from(gcs.last_time_boot_ms) / 1000.0 < t_set + SETTLE_S {
        gcs.drain_for(Duration::from_millis(50));
    }
    let errors_before = sys_status_errors(&mut gcs);
    let stop = Arc::new(AtomicBool::new(false));
    let flooders = with_flood.then(|| {
        let (g, v) = (corpus(false, 4096, 1), corpus(true, 4096, 2));
        let (s1, s2) = (stop.clone(), stop.clone());
        (
            std::thread::spawn(move || flood(gport, g, RATE_PER_LINK, s1)),
            std::thread::spawn(move || flood(vport, v, RATE_PER_LINK, s2)),
        )
    });
    let t_window = f64::from(gcs.last_time_boot_ms) / 1000.0;
    let wall_budget = Duration::from_secs_f64(DURATION_S / SPEED * 3.0 + 30.0);
    let deadline = Instant::now() + wall_budget;
    let mut errors_during = errors_before;
    let mut asked = false;
    let status = loop {
        gcs.drain_for(Duration::from_millis(100));
        if let Some(e) = gcs.try_wait_for(Duration::from_millis(1), |_, m| match m {
            MavMessage::SYS_STATUS(s) => Some(s.errors_comm),
            _ => None,
        }) {
            errors_during = errors_during.max(e);
        }
        // Mid-flood, the daemon answers a mode command (GUIDED again: no change of target).
        if with_flood && !asked && f64::from(gcs.last_time_boot_ms) / 1000.0 > t_window + 40.0 {
            asked = true;
            assert_eq!(
                gcs.set_mode(4),
                MavResult::MAV_RESULT_ACCEPTED,
                "GUIDED under the flood"
            );
        }
        // Stop the flood a little before the run ends.
        if f64::from(gcs.last_time_boot_ms) / 1000.0 > DURATION_S - TAIL_S {
            stop.store(true, Ordering::Relaxed);
        }
        if let Some(s) = sitl
            .child
            .as_mut()
            .and_then(|c| c.try_wait().expect("try_wait"))
        {
            break s;
        }
        assert!(
            Instant::now() < deadline,
            "holdfast-sitl did not finish within {wall_budget:?}"
        );
    };
    stop.store(true, Ordering::Relaxed);
    let flood = flooders.map(|(a, b)| (a.join().expect("flooder"), b.join().expect("flooder")));
    assert!(status.success(), "holdfast-sitl failed: {status}");
    let mut out = String::new();
    use std::io::Read;
    sitl.child
        .as_mut()
        .and_then(|c| c.stdout.take())
        .expect("sitl stdout")
        .read_to_string(&mut out)
        .expect("read sitl summary");
    let misses: u64 = out
        .lines()
        .find_map(|l| l.strip_prefix("lockstep_misses="))
        .unwrap_or_else(|| panic!("no lockstep_misses in the SITL summary: {out}"))
        .trim()
        .parse()
        .expect("lockstep_misses");

    // The daemon still answers the ground station after the flood (the SITL has stopped, so
    // the odometry failsafe may refuse the mode: any COMMAND_ACK is an answer).
    let errors_after = sys_status_errors(&mut gcs).max(errors_during);
    let _ = gcs.set_mode(16);
    let _ = gcs.arm();

    let rows = read_truth(&truth);
    let (mean_m, rms_m, _) = offset_stats(&rows, 0.0, 0.0, t_window, DURATION_S - TAIL_S);
    RunResult {
        rms_m,
        mean_m,
        lockstep_misses: misses,
        flood,
        errors_comm: (errors_before, errors_after),
    }
}

#[test]
fn junk_flood_on_both_links_while_holding_station() {
    let base = run("flood-base", false);
    let hit = run("flood-hit", true);
    let ((gs, gt), (vs, vt)) = hit.flood.expect("flood ran");
    eprintln!(
        "flood: GCS link {gs} datagrams in {gt:.1} s = {:.0}/s, vehicle link {vs} in {vt:.1} s = {:.0}/s; \
         RMS {:.4} m (no flood {:.4} m), mean offset {:.4} m (no flood {:.4} m); \
         errors_comm {} -> {}; lockstep misses {} (no flood {})",
        gs as f64 / gt,
        vs as f64 / vt,
        hit.rms_m,
        base.rms_m,
        hit.mean_m,
        base.mean_m,
        hit.errors_comm.0,
        hit.errors_comm.1,
        hit.lockstep_misses,
        base.lockstep_misses,
    );
    assert_eq!(base.lockstep_misses, 0, "lockstep misses without a flood");
    assert_eq!(
        hit.lockstep_misses, 0,
        "lockstep answers missed under the flood"
    );
    assert!(
        gs as f64 / gt > 0.8 * RATE_PER_LINK as f64 && vs as f64 / vt > 0.8 * RATE_PER_LINK as f64,
        "the flood was too thin to mean anything"
    );
    assert!(
        hit.rms_m <= 1.2 * base.rms_m.max(0.042),
        "position error changed under the flood: RMS {:.4} m vs {:.4} m without",
        hit.rms_m,
        base.rms_m
    );
    assert!(
        hit.errors_comm.1 > hit.errors_comm.0,
        "SYS_STATUS errors_comm did not count the flood: {:?}",
        hit.errors_comm
    );
}
