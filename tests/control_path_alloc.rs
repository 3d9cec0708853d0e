//! The armed control path allocates nothing per sample: an ODOMETRY datagram decoded
//! (`Decoder::decode_each`, `convert::vehicle_frame`), `Core::on_odometry_with` (filter,
//! reference, integral LQG, allocation, and the work after the send), the command encoded
//! (`Encoder::encode_with`), as the daemon's vehicle link runs them. A counting global
//! allocator (this file is its own test binary, one test) counts over 2000 samples after
//! warm-up, with and without per-sample covariance in the messages.

use std::alloc::{GlobalAlloc, Layout, System};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Instant;

use holdfast::config::Config;
use holdfast::daemon::core::{Core, Sender};
use holdfast::link::codec::{Decoder, Encoder};
use holdfast::link::convert::{self, VehicleFrame};
use holdfast::types::{GcsRequest, Mode};
use mavlink::dialects::common::{MavFrame, MavMessage, ODOMETRY_DATA};
use mavlink::{MavHeader, MavlinkVersion};

struct Counting;

static COUNTING: AtomicBool = AtomicBool::new(false);
static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

fn count() {
    if COUNTING.load(Ordering::Relaxed) {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
    }
}

// SAFETY: every call is forwarded unchanged to the system allocator; only a counter is added.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// ODOMETRY sample k: a slow wander, covariance on every third sample.
fn datagram(k: u64) -> Vec<u8> {
    let t = k as f32 * 0.02;
    let yaw = 0.3 * (0.1 * t).sin();
    let (s, c) = ((yaw / 2.0).sin(), (yaw / 2.0).cos());
    let mut pose_covariance = [f32::NAN; 21];
    if k.is_multiple_of(3) {
        // upper triangle, row-major: x at 0, y at 6, yaw at 20
        pose_covariance = [0.0; 21];
        pose_covariance[0] = 0.01;
        pose_covariance[6] = 0.01;
        pose_covariance[20] = 0.001;
    }
    let msg = MavMessage::ODOMETRY(ODOMETRY_DATA {
        time_usec: 1_000_000 + k * 20_000,
        x: 0.05 * (0.3 * t).sin(),
        y: 0.04 * (0.2 * t).cos(),
        z: 0.0,
        q: [c, 0.0, 0.0, s],
        vx: 0.015 * (0.3 * t).cos(),
        vy: -0.008 * (0.2 * t).sin(),
        yawspeed: 0.003 * (0.1 * t).cos(),
        frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
        child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
        pose_covariance,
        velocity_covariance: [f32::NAN; 21],
        ..Default::default()
    });
    let header = MavHeader {
        system_id: 1,
        component_id: 197,
        sequence: k as u8,
    };
    let mut buf = Vec::new();
    mavlink::write_versioned_msg(&mut buf, MavlinkVersion::V2, header, &msg).expect("encode");
    buf
}

#[test]
fn the_armed_control_path_does_not_allocate() {
    const WARMUP: u64 = 300;
    const COUNTED: u64 = 2000;
    let config = Config::builtin_default().expect("built-in config");
    let mut core = Core::new(config, &BTreeMap::new()).expect("core start-up");
    let mut decoder = Decoder::new();
    let mut encoder = Encoder::autopilot();
    let datagrams: Vec<Vec<u8>> = (0..WARMUP + COUNTED).map(datagram).collect();
    let gcs = Sender {
        system: 255,
        component: 190,
    };
    let (mut sent, mut thrusting, mut bytes) = (0u64, 0u64, 0usize);
    for (k, d) in datagrams.iter().enumerate() {
        let k = k as u64;
        if k == 50 {
            let now = Instant::now();
            core.on_gcs(now, gcs, GcsRequest::SetMode(Mode::PosHold), None);
            core.on_gcs(now, gcs, GcsRequest::Arm { force: false }, None);
        }
        if k == WARMUP {
            COUNTING.store(true, Ordering::SeqCst);
        }
        decoder.decode_each(d, |frame| {
            let Ok(frame) = frame else { return };
            let VehicleFrame::Odometry(Ok(o)) = convert::vehicle_frame(&frame) else {
                return;
            };
            let step = core.on_odometry_with(Instant::now(), &o, |cmd| {
                let msg = convert::set_actuator_control_target(cmd, 1, 197).expect("finite");
                bytes += encoder.encode_with(&msg, |b| b.len());
                sent += 1;
                thrusting += u64::from(cmd.controls.iter().any(|c| *c != 0.0));
            });
            assert!(
                step.out.is_empty() || k < WARMUP,
                "sample {k}: {:?}",
                step.out
            );
        });
    }
    COUNTING.store(false, Ordering::SeqCst);
    let allocations = ALLOCATIONS.load(Ordering::SeqCst);
    assert_eq!(sent, WARMUP + COUNTED, "one command per sample");
    assert!(
        thrusting > COUNTED,
        "armed POSHOLD must drive the thrusters: {thrusting} thrusting commands"
    );
    assert!(bytes > 0);
    assert_eq!(
        allocations, 0,
        "{allocations} heap allocations in {COUNTED} samples of the armed control path"
    );
}
