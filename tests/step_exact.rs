//! Bit-exact regression of the control step: a fixed closed-loop run through the pieces
//! (filter -> reference -> integral LQG -> allocation) and through `Core::on_odometry`,
//! hashed over the bits of every output. A changed hash means changed numbers: fine only
//! on purpose (then regenerate docs/results.md and update the constants).

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use holdfast::allocation::Allocator;
use holdfast::config::{Config, ControlMode};
use holdfast::control::{ControlGains, ControlInput, Controller, ReferenceModel};
use holdfast::daemon::core::{Core, Sender};
use holdfast::estimator::{KalmanFilter, KalmanMatrices, Measurement};
use holdfast::types::{GcsRequest, Mode, Odometry};
use nalgebra::{DVector, Vector3};

/// FNV-1a over 64-bit words.
struct Hash(u64);

impl Hash {
    fn new() -> Hash {
        Hash(0xcbf2_9ce4_8422_2325)
    }
    fn word(&mut self, w: u64) {
        for b in w.to_le_bytes() {
            self.0 ^= u64::from(b);
            self.0 = self.0.wrapping_mul(0x0100_0000_01b3);
        }
    }
    fn all<'a>(&mut self, v: impl IntoIterator<Item = &'a f64>) {
        for x in v {
            self.word(x.to_bits());
        }
    }
}

/// Sample k: a wander with the heading turning through several revolutions (m, rad).
fn odometry(k: u64, dt_s: f64) -> Odometry {
    let t = k as f64 * dt_s;
    let noisy = k % 7 == 3;
    Odometry {
        time_usec: 1_000_000 + (t * 1e6).round() as u64,
        position_ned_m: Vector3::new(0.5 * (0.3 * t).sin(), 0.4 * (0.2 * t).cos(), 0.1),
        roll_rad: 0.0,
        pitch_rad: 0.0,
        yaw_rad: holdfast::control::wrap_pi(0.15 * t + 0.1 * (0.5 * t).sin()),
        velocity_body_mps: Vector3::new(0.15 * (0.3 * t).cos(), -0.08 * (0.2 * t).sin(), 0.0),
        rates_body_radps: Vector3::new(0.0, 0.0, 0.15),
        position_variance_m2: noisy.then(|| Vector3::new(0.01, 0.02, 0.01)),
        yaw_variance_rad2: noisy.then_some(0.001),
        velocity_variance: None,
    }
}

const STEPS: u64 = 3000;

/// The controller of `config` with `design`'s discrete gains.
fn controller(config: &Config, design: &holdfast::design::Design) -> Controller {
    let (kx, ke) = design.discrete_gains();
    let gains = ControlGains {
        kx,
        ke,
        k0: design.extra.k_plain_discrete.clone(),
    };
    Controller::new(&config.controller, gains).expect("controller")
}

#[test]
fn pieces_are_bit_exact() {
    let config = Config::builtin_default().expect("built-in config");
    let design = holdfast::plan::design(&config).expect("built-in design");
    let dt_s = design.dt_s;
    let dofs = config.controller.dofs.clone();
    let (ad, bd) = design.discrete_plant();
    let mut filter = KalmanFilter::new(
        KalmanMatrices {
            ad,
            bd,
            c: design.plant.c.clone(),
            wd: design.discrete.wd.clone(),
            vd: design.discrete.vd.clone(),
            p0: design.extra.s_pred.clone(),
            dt_s,
        },
        &dofs,
        config.estimator.innovation_gate_sigma,
    )
    .expect("filter");
    let mut controller = controller(&config, &design);
    let mut reference = ReferenceModel::new(&config.controller.reference, &dofs).expect("ref");
    let allocator = Allocator::new(&config.vehicle, &dofs).expect("allocator");
    assert_eq!(dofs.len(), 3, "(x, y, yaw) measurements");
    let mut tau = DVector::zeros(3);
    let mut saturated = vec![false; 3];
    let mut h = Hash::new();
    for k in 0..STEPS {
        let o = odometry(k, dt_s);
        let noisy = o.position_variance_m2.is_some();
        let m = Measurement {
            time_usec: o.time_usec,
            y: DVector::from_row_slice(&[o.position_ned_m.x, o.position_ned_m.y, o.yaw_rad]),
            variance: noisy.then(|| DVector::from_row_slice(&[0.01, 0.02, 0.001])),
        };
        match filter.step(&m, &tau) {
            Ok(r) => {
                h.word(r.predicted_steps);
                h.all(r.innovation.iter());
                h.all(r.normalized_innovation.iter());
            }
            Err(_) => h.word(u64::MAX),
        }
        h.all(filter.state_ned().iter());
        h.all(filter.covariance_ned().iter());
        if k == 5 {
            let pose = filter.pose_ned();
            reference
                .reset(&pose, &filter.velocity_ned())
                .expect("ref reset");
        }
        if k % 500 == 10 {
            let mut target = filter.pose_ned();
            target[0] += 1.0;
            target[2] = holdfast::control::wrap_pi(target[2] + 2.0);
            reference.set_target(&target).expect("ref target");
        }
        let r = reference.step(dt_s);
        h.all(r.position.iter());
        let x_hat = filter.state_ned();
        let y = filter.pose_ned();
        let input = ControlInput {
            x_hat_ned: &x_hat,
            y_ned: Some(&y),
            reference: &r,
            heading_rad: filter.heading_rad(),
            saturated: &saturated,
            dt_s,
        };
        let out = controller.step(&input).expect("control step");
        h.all(out.tau_body.iter());
        h.all(out.tau_demand_body.iter());
        h.all(controller.integral_ned().iter());
        let a = allocator.allocate(&out.tau_body);
        h.all(a.commands.iter());
        h.all(a.achieved_tau.iter());
        saturated = a.saturated_dofs.clone();
        tau = a.achieved_tau;
    }
    assert_eq!(h.0, PIECES_HASH, "pieces hash {:#018x}", h.0);
}

/// The laws alone, every mode and every switch between them (bumpless entries), clipping,
/// samples not fused (no measurement), on the paper AUV (3 DOFs) and BlueROV2 (4 DOFs).
fn modes_hash(config: &Config) -> u64 {
    let design = holdfast::plan::design(config).expect("design");
    let dt_s = design.dt_s;
    let n = config.controller.dofs.len();
    let mut controller = controller(config, &design);
    let modes = [ControlMode::Pid, ControlMode::Lqg, ControlMode::Ilqg];
    let mut h = Hash::new();
    for k in 0..STEPS {
        let t = k as f64 * dt_s;
        if k % 250 == 100 {
            controller.set_mode(modes[(k / 250) as usize % 3]);
        }
        // errors of a few metres (clipping in the large phases), heading through +-pi
        let big = if k % 400 < 60 { 8.0 } else { 0.4 };
        let x_hat = DVector::from_fn(2 * n, |i, _| {
            big * (0.37 * t + i as f64).sin() + if i == n - 1 { 0.2 * t } else { 0.0 }
        });
        let reference = holdfast::control::RefState {
            position: DVector::from_fn(n, |i, _| 0.3 * (0.11 * t * (i + 1) as f64).cos()),
            velocity: DVector::from_fn(n, |i, _| 0.05 * (0.13 * t + i as f64).sin()),
            acceleration: DVector::zeros(n),
        };
        let y = DVector::from_fn(n, |i, _| x_hat[i] + 0.01 * (1.7 * t + i as f64).cos());
        let saturated: Vec<bool> = (0..n)
            .map(|i| (k / 7 + i as u64).is_multiple_of(5))
            .collect();
        let input = ControlInput {
            x_hat_ned: &x_hat,
            y_ned: (k % 9 != 4).then_some(&y),
            reference: &reference,
            heading_rad: x_hat[n - 1],
            saturated: &saturated,
            dt_s,
        };
        let out = controller.step(&input).expect("control step");
        h.all(out.tau_body.iter());
        h.all(out.tau_demand_body.iter());
        h.word(out.clipped.iter().fold(0, |w, &c| (w << 1) | u64::from(c)));
        h.all(controller.integral_ned().iter());
    }
    h.0
}

#[test]
fn modes_are_bit_exact() {
    let paper = Config::builtin_default().expect("built-in config");
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/bluerov2-heavy.toml");
    let bluerov = Config::from_file(&path).expect("bluerov2 config");
    assert_eq!(bluerov.controller.dofs.len(), 4, "(x, y, z, yaw)");
    let got = (modes_hash(&paper), modes_hash(&bluerov));
    assert_eq!(
        got, MODES_HASH,
        "modes hashes {:#018x}, {:#018x}",
        got.0, got.1
    );
}

#[test]
fn core_is_bit_exact() {
    let config = Config::builtin_default().expect("built-in config");
    let dt_s = holdfast::plan::design(&config).expect("design").dt_s;
    let mut core = Core::new(config, &BTreeMap::new()).expect("core start-up");
    let t0 = Instant::now();
    let at = |k: u64| t0 + Duration::from_secs_f64(k as f64 * dt_s);
    let gcs = Sender {
        system: 255,
        component: 190,
    };
    let mut h = Hash::new();
    let mut thrusting = 0;
    for k in 0..STEPS {
        if k == 50 {
            core.on_gcs(at(k), gcs, GcsRequest::SetMode(Mode::PosHold), None);
            core.on_gcs(at(k), gcs, GcsRequest::Arm { force: false }, None);
        }
        let step = core.on_odometry(at(k), &odometry(k, dt_s));
        match step.command {
            Some(c) => {
                h.word(c.time_usec);
                thrusting += usize::from(c.controls.iter().any(|v| *v != 0.0));
                for v in c.controls {
                    h.word(u64::from(v.to_bits()));
                }
            }
            None => h.word(u64::MAX),
        }
        h.word(step.out.len() as u64);
    }
    assert!(
        thrusting > 2000,
        "armed control path: {thrusting} thrusting samples"
    );
    assert_eq!(h.0, CORE_HASH, "core hash {:#018x}", h.0);
}

/// Hashes of the runs above. The step's speed work (425f50a, afd0eee) was bit-identical on
/// a909894's design; the per-block doubling of d26e3b7 moved the design's last bits (largest
/// relative change of any `holdfast design --json` entry 4e-10, on a 4e-10 entry), which the
/// pieces' f64 hash sees and the core's f32 commands do not. The per-DOF design of 2026-12-17
/// (src/design/per_dof.rs) moved them again: at most 1.5e-14 of any `--json` matrix's largest
/// entry for the paper AUV (1.0e-14 for BlueROV2) against d88220f's general path.
const PIECES_HASH: u64 = 0x5c78_7463_df9d_c089;
const CORE_HASH: u64 = 0x4888_f0f0_d66a_ad71;
const MODES_HASH: (u64, u64) = (0x49d8_92d9_1456_47ce, 0x9a94_dcd7_2daa_459b);
