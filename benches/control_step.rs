//! Per-sample cost of the daemon's control path, built from the built-in config exactly as
//! `daemon::core::Core::new` wires it: the whole `Core::on_odometry` (filter -> reference ->
//! integral LQG law -> thrust allocation, supervisor bookkeeping) on a synthetic odometry
//! stream at the design rate, armed in POSHOLD; and each piece alone on the same matrices.

use std::collections::BTreeMap;
use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use holdfast::allocation::Allocator;
use holdfast::config::Config;
use holdfast::control::{ControlGains, ControlInput, Controller, ReferenceModel};
use holdfast::daemon::core::{Core, Sender};
use holdfast::estimator::{KalmanFilter, KalmanMatrices, Measurement};
use holdfast::types::{GcsRequest, Mode, Odometry};
use nalgebra::{DVector, Vector3};

/// Sample k of a slow, deterministic wander around the origin (m, rad).
fn odometry(k: u64, dt_s: f64) -> Odometry {
    let t = k as f64 * dt_s;
    Odometry {
        time_usec: 1_000_000 + (t * 1e6).round() as u64,
        position_ned_m: Vector3::new(0.05 * (0.3 * t).sin(), 0.04 * (0.2 * t).cos(), 0.0),
        roll_rad: 0.0,
        pitch_rad: 0.0,
        yaw_rad: 0.02 * (0.1 * t).sin(),
        velocity_body_mps: Vector3::new(0.015 * (0.3 * t).cos(), -0.008 * (0.2 * t).sin(), 0.0),
        rates_body_radps: Vector3::new(0.0, 0.0, 0.002 * (0.1 * t).cos()),
        position_variance_m2: None,
        yaw_variance_rad2: None,
        velocity_variance: None,
    }
}

fn benches(c: &mut Criterion) {
    let config = Config::builtin_default().expect("built-in config");
    let design = holdfast::design::for_config(&config).expect("built-in design");
    let dt_s = design.dt_s;
    let dofs = config.controller.dofs.clone();

    // --- the whole per-sample path -------------------------------------------------------
    let mut core = Core::new(config.clone(), &BTreeMap::new()).expect("core start-up");
    let t0 = Instant::now();
    let at = |k: u64| t0 + Duration::from_secs_f64(k as f64 * dt_s);
    let gcs = Sender {
        system: 255,
        component: 190,
    };
    let mut k = 0u64;
    for _ in 0..50 {
        core.on_odometry(at(k), &odometry(k, dt_s));
        k += 1;
    }
    core.on_gcs(at(k), gcs, GcsRequest::SetMode(Mode::PosHold), None);
    core.on_gcs(at(k), gcs, GcsRequest::Arm { force: false }, None);
    for _ in 0..50 {
        core.on_odometry(at(k), &odometry(k, dt_s));
        k += 1;
    }
    let probe = core.on_odometry(at(k), &odometry(k, dt_s));
    k += 1;
    assert!(
        probe
            .command
            .is_some_and(|cmd| cmd.controls.iter().any(|v| *v != 0.0)),
        "the bench must run the armed control path (non-zero thrust)"
    );
    // A precomputed waveform (the MAVLink decode is not part of the step); time stamps and
    // `now` keep increasing, so every iteration is a fresh, in-order sample.
    const PERIOD: u64 = 4096;
    let wave: Vec<Odometry> = (0..PERIOD).map(|i| odometry(i, dt_s)).collect();
    let dt_us = (dt_s * 1e6).round() as u64;
    c.bench_function("control step: Core::on_odometry (armed POSHOLD)", |b| {
        b.iter(|| {
            let mut o = wave[(k % PERIOD) as usize].clone();
            o.time_usec = 1_000_000 + k * dt_us;
            let now = at(k);
            k += 1;
            black_box(core.on_odometry(now, black_box(&o)))
        })
    });

    // --- the pieces, wired as Core::new does ----------------------------------------------
    let mut filter = KalmanFilter::new(
        KalmanMatrices::from_design(&design),
        &dofs,
        config.estimator.innovation_gate_sigma,
    )
    .expect("filter");
    let mut controller = Controller::new(&config.controller, ControlGains::from_design(&design))
        .expect("controller");
    let mut reference = ReferenceModel::new(&config.controller.reference, &dofs).expect("ref");
    let allocator = Allocator::new(&config.vehicle, &dofs).expect("allocator");
    let n = dofs.len();
    let meas = |k: u64| {
        let o = odometry(k, dt_s);
        Measurement {
            time_usec: o.time_usec,
            y: DVector::from_row_slice(&[o.position_ned_m.x, o.position_ned_m.y, o.yaw_rad]),
            variance: None,
        }
    };
    assert_eq!(n, 3, "the pieces bench feeds (x, y, yaw) measurements");
    let tau0 = DVector::from_row_slice(&[10.0, -5.0, 2.0]);
    let wave_y: Vec<Measurement> = (0..PERIOD).map(meas).collect();
    let mut j = 0u64;
    let mut next = || {
        let mut m = wave_y[(j % PERIOD) as usize].clone();
        m.time_usec = 1_000_000 + j * dt_us;
        j += 1;
        m
    };
    filter.step(&next(), &tau0).expect("first sample");
    c.bench_function("piece: KalmanFilter::step", |b| {
        b.iter(|| {
            let m = next();
            black_box(filter.step(black_box(&m), &tau0).ok())
        })
    });
    let pose = filter.pose_ned();
    reference
        .reset(&pose, &filter.velocity_ned())
        .expect("ref reset");
    let mut target = pose.clone();
    target[0] += 1.0;
    reference.set_target(&target).expect("ref target");
    c.bench_function("piece: ReferenceModel::step", |b| {
        b.iter(|| black_box(reference.step(black_box(dt_s))))
    });
    let r = reference.state();
    let x_hat = filter.state_ned();
    let y = filter.pose_ned();
    let saturated = vec![false; n];
    c.bench_function("piece: Controller::step (integral LQG)", |b| {
        b.iter(|| {
            let input = ControlInput {
                x_hat_ned: black_box(&x_hat),
                y_ned: Some(&y),
                reference: &r,
                heading_rad: filter.heading_rad(),
                saturated: &saturated,
                dt_s,
            };
            black_box(controller.step(&input).ok())
        })
    });
    let tau = DVector::from_row_slice(&[40.0, -25.0, 8.0]);
    c.bench_function("piece: Allocator::allocate", |b| {
        b.iter(|| black_box(allocator.allocate(black_box(&tau))))
    });
}

criterion_group!(control_step, benches);
criterion_main!(control_step);
