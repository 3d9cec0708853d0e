//! Real-time factor of holdfast-sitl: the physics alone in-process, and the whole lockstep
//! loop over loopback UDP against a trivial responder in this process. Prints figures.
//! `cargo bench -p holdfast-sitl --bench rtf`

use std::net::UdpSocket;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use holdfast_config::Config;
use holdfast_sitl::link::{Endpoint, Link};
use holdfast_sitl::runner::{self, RunOptions};
use holdfast_sitl::{SimOptions, Simulator, TruthLog};
use mavlink::dialects::common::{MavMessage, SET_ACTUATOR_CONTROL_TARGET_DATA};
use mavlink::{MAVLinkV2MessageRaw, MavHeader, MavlinkReader};

fn config(step_s: f64) -> Config {
    let mut c = Config::builtin_default().expect("built-in config");
    c.sitl.physics_step_s = step_s;
    c
}

/// In-process: `sim_s` simulated seconds with a P-D surge/sway/yaw command from the truth.
fn in_process(step_s: f64, sim_s: f64) -> f64 {
    let mut sim = Simulator::new(&config(step_s), SimOptions::default()).expect("simulator");
    let periods = (sim_s / sim.period_s()).round() as usize;
    let t0 = Instant::now();
    for _ in 0..periods {
        let c = match sim.sample() {
            Some(s) => {
                let x = -0.5 * s.position_ned_m[0] - 1.0 * s.velocity_body_mps[0];
                [x, x, -x, -x]
            }
            None => [0.0; 4],
        };
        sim.advance(&c);
    }
    sim_s / t0.elapsed().as_secs_f64()
}

/// Answers every ODOMETRY with a zero SET_ACTUATOR_CONTROL_TARGET of the same time_usec.
fn responder(sock: UdpSocket, stop: Arc<AtomicBool>) {
    let mut buf = vec![0u8; 65536];
    let _ = sock.set_read_timeout(Some(Duration::from_millis(50)));
    while !stop.load(Ordering::Relaxed) {
        let Ok((n, from)) = sock.recv_from(&mut buf) else {
            continue;
        };
        let mut r = MavlinkReader::with_capacity(n, &buf[..n]);
        while let Ok((_, msg)) = r.read_any_message::<MavMessage>() {
            if let MavMessage::ODOMETRY(o) = msg {
                let reply =
                    MavMessage::SET_ACTUATOR_CONTROL_TARGET(SET_ACTUATOR_CONTROL_TARGET_DATA {
                        time_usec: o.time_usec,
                        controls: [0.0; 8],
                        group_mlx: 0,
                        target_system: 1,
                        target_component: 0,
                    });
                let mut raw = MAVLinkV2MessageRaw::new();
                raw.serialize_message(
                    MavHeader {
                        system_id: 1,
                        component_id: 1,
                        sequence: 0,
                    },
                    &reply,
                );
                let _ = sock.send_to(raw.raw_bytes(), from);
            }
        }
    }
}

fn over_udp(step_s: f64, sim_s: f64) -> runner::Summary {
    let sock = UdpSocket::bind("127.0.0.1:0").expect("bind responder");
    let addr = sock.local_addr().expect("addr");
    let stop = Arc::new(AtomicBool::new(false));
    let th = {
        let stop = stop.clone();
        std::thread::spawn(move || responder(sock, stop))
    };
    let cfg = config(step_s);
    let mut sim = Simulator::new(&cfg, SimOptions::default()).expect("simulator");
    let mut link = Link::open(Endpoint::UdpOut(addr)).expect("link");
    let mut truth = TruthLog::new(std::io::sink(), sim.thruster_count()).expect("truth");
    let opts = RunOptions {
        lockstep: true,
        speed: 0.0,
        duration_s: Some(sim_s),
        lockstep_timeout: Duration::from_secs(1),
    };
    let never = AtomicBool::new(false);
    let s = runner::run(&mut sim, &mut link, &opts, Some(&mut truth), &never).expect("run");
    stop.store(true, Ordering::Relaxed);
    let _ = th.join();
    s
}

fn main() {
    // `cargo test --benches` runs this too; keep that short.
    let quick = std::env::args().any(|a| a == "--test");
    let sim_s = if quick { 20.0 } else { 600.0 };
    println!("holdfast-sitl real-time factor, paper AUV, 50 Hz odometry, {sim_s} s simulated");
    for step in [0.001, 0.002, 0.005, 0.01] {
        let rtf = in_process(step, sim_s);
        println!("  in-process   physics_step_s={step:<6} RTF {rtf:>10.0}x");
    }
    for step in [0.001, 0.005, 0.01] {
        let s = over_udp(step, sim_s / 2.0);
        println!(
            "  UDP lockstep physics_step_s={step:<6} RTF {:>10.0}x  (misses {}, samples {}, round trip + physics {:.1} us/sample)",
            s.real_time_factor(),
            s.lockstep_misses,
            s.samples_sent,
            1e6 * s.wall_time_s / s.samples_sent.max(1) as f64
        );
    }
}
