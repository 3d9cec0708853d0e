//! The control step against what it is meant to compute: the Kalman filter and the laws
//! agree with plain textbook implementations written here on nalgebra (to a tolerance), and
//! the closed loop keeps its invariants: the covariance stays symmetric positive definite,
//! integral LQG leaves no steady error under a constant current, mode switches keep the
//! command continuous, the clip and the thruster limits hold, and T f = tau when the
//! allocation is not saturated.

use std::collections::BTreeMap;
use std::f64::consts::{PI, TAU};
use std::time::{Duration, Instant};

use holdfast::allocation::Allocator;
use holdfast::config::{Config, ControlMode, Dof};
use holdfast::control::{ControlGains, ControlInput, Controller, RefState};
use holdfast::daemon::core::{Core, Sender};
use holdfast::design::Design;
use holdfast::estimator::{KalmanFilter, KalmanMatrices, Measurement, RejectReason};
use holdfast::types::{GcsRequest, Mode, Odometry};
use nalgebra::{DMatrix, DVector, Vector3};

fn paper() -> Config {
    Config::builtin_default().expect("built-in config")
}

fn bluerov() -> Config {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/bluerov2-heavy.toml");
    Config::from_file(&path).expect("bluerov2 config")
}

fn wrap(a: f64) -> f64 {
    let w = a.rem_euclid(TAU);
    if w > PI { w - TAU } else { w }
}

/// T(psi) (n x n) of `dofs`: R2(psi) on (x, y) when both are controlled, else identity.
fn t_n(dofs: &[Dof], psi: f64) -> DMatrix<f64> {
    let n = dofs.len();
    let mut t = DMatrix::identity(n, n);
    let ix = dofs.iter().position(|d| *d == Dof::X);
    let iy = dofs.iter().position(|d| *d == Dof::Y);
    if let (Some(ix), Some(iy)) = (ix, iy) {
        let (s, c) = psi.sin_cos();
        t[(ix, ix)] = c;
        t[(ix, iy)] = -s;
        t[(iy, ix)] = s;
        t[(iy, iy)] = c;
    }
    t
}

/// blockdiag(T, T) for x = [eta; nu].
fn t_s(dofs: &[Dof], psi: f64) -> DMatrix<f64> {
    let n = dofs.len();
    let mut t = DMatrix::zeros(2 * n, 2 * n);
    t.view_mut((0, 0), (n, n)).copy_from(&t_n(dofs, psi));
    t.view_mut((n, n), (n, n)).copy_from(&t_n(dofs, psi));
    t
}

fn wrap_angles(dofs: &[Dof], v: &mut DVector<f64>) {
    for (x, d) in v.iter_mut().zip(dofs) {
        if d.is_angular() {
            *x = wrap(*x);
        }
    }
}

fn yaw(dofs: &[Dof], x: &DVector<f64>) -> f64 {
    dofs.iter()
        .position(|d| *d == Dof::Yaw)
        .map_or(0.0, |i| x[i])
}

/// Relative difference max|got - want| / max(1, max|want|).
fn rel(got: &DMatrix<f64>, want: &DMatrix<f64>) -> f64 {
    (got - want).amax() / want.amax().max(1.0)
}

/// The textbook discrete Kalman filter in body-aligned coordinates, every product written
/// out (allocating), the inverse of S taken directly.
struct TextbookKf {
    m: KalmanMatrices,
    dofs: Vec<Dof>,
    gate_sigma: f64,
    x: DVector<f64>,
    p: DMatrix<f64>,
}

impl TextbookKf {
    fn initialize(&mut self, y: &DVector<f64>) {
        let n = self.dofs.len();
        self.x = DVector::zeros(2 * n);
        self.x.rows_mut(0, n).copy_from(y);
        let t = t_s(&self.dofs, yaw(&self.dofs, &self.x));
        self.p = &t * &self.m.p0 * t.transpose();
    }

    /// x- = T (Ad T^T x + Bd tau), P- = T (Ad T^T P T Ad^T + Wd) T^T.
    fn predict(&mut self, tau: &DVector<f64>, steps: u64) {
        let (ad, bd, wd) = (&self.m.ad, &self.m.bd, &self.m.wd);
        for _ in 0..steps {
            let t = t_s(&self.dofs, yaw(&self.dofs, &self.x));
            self.x = &t * (ad * t.transpose() * &self.x + bd * tau);
            self.p = &t * (ad * t.transpose() * &self.p * &t * ad.transpose() + wd) * t.transpose();
        }
    }

    /// Gated update, Joseph form. Err(axis) when the innovation is outside the gate.
    fn update(&mut self, y: &DVector<f64>, variance: Option<&DVector<f64>>) -> Result<(), usize> {
        let c = &self.m.c;
        let mut nu = y - c * &self.x;
        wrap_angles(&self.dofs, &mut nu);
        let v = match variance {
            Some(var) => DMatrix::from_diagonal(var),
            None => {
                let t = t_n(&self.dofs, yaw(&self.dofs, &self.x));
                &t * &self.m.vd * t.transpose()
            }
        };
        let s = c * &self.p * c.transpose() + &v;
        if let Some(axis) =
            (0..nu.len()).find(|&i| nu[i].abs() / s[(i, i)].sqrt() > self.gate_sigma)
        {
            return Err(axis);
        }
        let k = &self.p * c.transpose() * s.try_inverse().expect("S invertible");
        self.x += &k * nu;
        let i_kc = DMatrix::identity(self.x.len(), self.x.len()) - &k * c;
        self.p = &i_kc * &self.p * i_kc.transpose() + &k * v * k.transpose();
        Ok(())
    }
}

/// Measured pose k of a wander with the heading turning through several revolutions, an
/// outlier every 97 samples, and the message's own variances on every seventh.
fn pose_sample(k: u64, t: f64) -> (DVector<f64>, Option<DVector<f64>>) {
    let mut y = DVector::from_vec(vec![
        0.5 * (0.3 * t).sin() + 0.01 * (7.1 * t).sin(),
        0.4 * (0.2 * t).cos() + 0.01 * (5.3 * t).cos(),
        wrap(0.15 * t + 0.1 * (0.5 * t).sin()),
    ]);
    if k % 97 == 50 {
        y[0] += 5.0;
    }
    let variance = (k % 7 == 3).then(|| DVector::from_vec(vec![0.01, 0.02, 0.001]));
    (y, variance)
}

#[test]
fn filter_agrees_with_a_textbook_kalman_filter_and_keeps_p_spd() {
    let config = paper();
    let design = holdfast::design::for_config(&config).expect("design");
    let dofs = config.controller.dofs.clone();
    let gate_sigma = config.estimator.innovation_gate_sigma;
    let mut filter =
        KalmanFilter::new(KalmanMatrices::from_design(&design), &dofs, gate_sigma).expect("filter");
    let mut textbook = TextbookKf {
        m: KalmanMatrices::from_design(&design),
        dofs: dofs.clone(),
        gate_sigma,
        x: DVector::zeros(6),
        p: DMatrix::zeros(6, 6),
    };
    let dt_us = (design.dt_s * 1e6).round() as u64;
    let (mut time_usec, mut gated, mut gaps) = (1_000_000u64, 0, 0);
    for k in 0..3000u64 {
        // every 41st sample comes three periods after the last (two lost)
        let steps = if k % 41 == 20 { 3 } else { 1 };
        gaps += usize::from(steps > 1);
        time_usec += steps * dt_us;
        let t = k as f64 * design.dt_s;
        let (y, variance) = pose_sample(k, t);
        let tau = DVector::from_vec(vec![40.0 * (0.1 * t).sin(), -25.0 * (0.07 * t).cos(), 3.0]);
        let meas = Measurement {
            time_usec,
            y: y.clone(),
            variance: variance.clone(),
        };
        let got = filter.step(&meas, &tau);
        if k == 0 {
            textbook.initialize(&y);
            assert!(
                got.as_ref().is_ok_and(|r| r.initialized),
                "want the first sample to start the filter, got {got:?}"
            );
        } else {
            textbook.predict(&tau, steps);
            let want = textbook.update(&y, variance.as_ref());
            match (&want, &got) {
                (Ok(()), Ok(r)) => {
                    assert_eq!(r.predicted_steps, steps, "sample {k}: predicted steps")
                }
                (Err(axis), Err(RejectReason::Gate { axis: a, .. })) => {
                    assert_eq!(a, axis, "sample {k}: gated axis");
                    gated += 1;
                }
                _ => panic!("sample {k}: want {want:?} (Err = gated axis), got {got:?}"),
            }
        }
        let mut want_x = textbook.x.clone();
        wrap_angles(&dofs, &mut want_x);
        let got_x = filter.state_ned();
        let dx = rel(
            &DMatrix::from_column_slice(6, 1, got_x.as_slice()),
            &DMatrix::from_column_slice(6, 1, want_x.as_slice()),
        );
        assert!(
            dx < 1e-9,
            "sample {k}: x_hat want {want_x}, got {got_x} (rel. diff {dx:e})"
        );
        let p = filter.covariance_ned();
        let scale = p.amax();
        let dp = (p - &textbook.p).amax() / textbook.p.amax();
        assert!(
            dp < 1e-9,
            "sample {k}: P want {}, got {p} (rel. diff {dp:e})",
            textbook.p
        );
        let asym = (p - p.transpose()).amax();
        assert!(
            asym <= 1e-15 * scale,
            "sample {k}: want P symmetric, got |P - P^T| = {asym:e}"
        );
        let min_eig = p.clone().symmetric_eigen().eigenvalues.min();
        assert!(
            min_eig > 0.0,
            "sample {k}: want P positive definite, got smallest eigenvalue {min_eig:e}"
        );
    }
    assert!(
        gated >= 20 && gaps >= 50,
        "the run must gate and bridge gaps: {gated} gated, {gaps} gaps"
    );
}

/// The design of `config`, its number of DOFs and the index of the heading.
fn setup(config: &Config) -> (Design, usize, usize) {
    let design = holdfast::design::for_config(config).expect("design");
    let dofs = &config.controller.dofs;
    let heading = dofs.iter().position(|d| *d == Dof::Yaw).expect("yaw");
    (design, dofs.len(), heading)
}

/// A controller of `config` with `design`'s discrete gains.
fn controller(config: &Config, design: &Design) -> Controller {
    Controller::new(&config.controller, ControlGains::from_design(design)).expect("controller")
}

/// The laws as written in the module docs: err_b = T_s^T (x_hat - x_ref) (heading wrapped),
/// e_b = T^T e_n, u = -Kx err_b - Ke e_b | -K0 err_b | -Kp err_eta - Kd err_nu + Ki e,
/// clipped; e_b += dt T^T (ref - y) unless saturated and growing; e_n = T e_b.
struct TextbookLaw {
    dofs: Vec<Dof>,
    mode: ControlMode,
    kx: DMatrix<f64>,
    ke: DMatrix<f64>,
    k0: DMatrix<f64>,
    pid: [DVector<f64>; 3],
    tau_max: DVector<f64>,
    e_ned: DVector<f64>,
}

impl TextbookLaw {
    fn new(config: &Config, design: &Design, mode: ControlMode) -> TextbookLaw {
        let (kx, ke) = design.discrete_gains();
        let c = &config.controller;
        TextbookLaw {
            dofs: c.dofs.clone(),
            mode,
            kx,
            ke,
            k0: design.extra.k_plain_discrete.clone(),
            pid: [&c.pid.kp, &c.pid.ki, &c.pid.kd].map(|g| DVector::from_column_slice(g)),
            tau_max: DVector::from_column_slice(&c.tau_max),
            e_ned: DVector::zeros(c.dofs.len()),
        }
    }

    /// (demand, clipped tau, clip flags).
    fn step(&mut self, input: &ControlInput<'_>) -> (DVector<f64>, DVector<f64>, Vec<bool>) {
        let n = self.dofs.len();
        let r = input.reference;
        let mut err = input.x_hat_ned.clone();
        err.rows_mut(0, n)
            .copy_from(&(input.x_hat_ned.rows(0, n) - &r.position));
        err.rows_mut(n, n)
            .copy_from(&(input.x_hat_ned.rows(n, n) - &r.velocity));
        wrap_angles(&self.dofs, &mut err);
        let t = t_n(&self.dofs, input.heading_rad);
        let err_b = t_s(&self.dofs, input.heading_rad).transpose() * err;
        let mut e_b = t.transpose() * &self.e_ned;
        let demand = match self.mode {
            ControlMode::Ilqg => -(&self.kx * &err_b) - &self.ke * &e_b,
            ControlMode::Lqg => -(&self.k0 * &err_b),
            ControlMode::Pid => {
                let [kp, ki, kd] = &self.pid;
                DVector::from_fn(n, |i, _| {
                    -kp[i] * err_b[i] - kd[i] * err_b[n + i] + ki[i] * e_b[i]
                })
            }
        };
        let tau = DVector::from_fn(n, |i, _| demand[i].clamp(-self.tau_max[i], self.tau_max[i]));
        let clipped: Vec<bool> = (0..n).map(|i| demand[i].abs() > self.tau_max[i]).collect();
        if let (Some(y), false) = (input.y_ned, self.mode == ControlMode::Lqg) {
            let mut inc = &r.position - y;
            wrap_angles(&self.dofs, &mut inc);
            let inc_b = t.transpose() * inc * input.dt_s;
            for i in 0..n {
                let saturated = clipped[i] || input.saturated.get(i) == Some(&true);
                let next = e_b[i] + inc_b[i];
                if !(saturated && next.abs() > e_b[i].abs()) {
                    e_b[i] = next;
                }
            }
            self.e_ned = &t * e_b;
        }
        (demand, tau, clipped)
    }
}

/// Input k of a stream with errors of a few metres (clipping in the large phases), the
/// heading through +-pi, samples not fused (no measurement), and allocator saturation flags.
fn law_input(k: u64, n: usize, dt_s: f64) -> (DVector<f64>, RefState, DVector<f64>, Vec<bool>) {
    let t = k as f64 * dt_s;
    let big = if k % 400 < 60 { 8.0 } else { 0.4 };
    let x_hat = DVector::from_fn(2 * n, |i, _| {
        big * (0.37 * t + i as f64).sin() + if i == n - 1 { 0.2 * t } else { 0.0 }
    });
    let reference = RefState {
        position: DVector::from_fn(n, |i, _| 0.3 * (0.11 * t * (i + 1) as f64).cos()),
        velocity: DVector::from_fn(n, |i, _| 0.05 * (0.13 * t + i as f64).sin()),
        acceleration: DVector::zeros(n),
    };
    let y = DVector::from_fn(n, |i, _| x_hat[i] + 0.01 * (1.7 * t + i as f64).cos());
    let saturated = (0..n)
        .map(|i| (k / 7 + i as u64).is_multiple_of(5))
        .collect();
    (x_hat, reference, y, saturated)
}

#[test]
fn laws_agree_with_the_textbook_laws_with_clip_and_anti_windup() {
    for config in [paper(), bluerov()] {
        let (design, n, heading) = setup(&config);
        for mode in [ControlMode::Ilqg, ControlMode::Lqg, ControlMode::Pid] {
            let mut c = controller(&config, &design);
            c.set_mode(mode);
            c.reset(); // no switch pending: a law from rest
            let mut textbook = TextbookLaw::new(&config, &design, mode);
            let mut clips = 0;
            for k in 0..3000u64 {
                let (x_hat, reference, y, saturated) = law_input(k, n, design.dt_s);
                let input = ControlInput {
                    x_hat_ned: &x_hat,
                    y_ned: (k % 9 != 4).then_some(&y),
                    reference: &reference,
                    heading_rad: wrap(x_hat[heading]),
                    saturated: &saturated,
                    dt_s: design.dt_s,
                };
                let got = c.step(&input).expect("control step");
                let (demand, tau, clipped) = textbook.step(&input);
                let what = format!("{:?} on {n} DOFs, step {k}", mode);
                let d = (&got.tau_demand_body - &demand).amax() / demand.amax().max(1.0);
                assert!(
                    d < 1e-9,
                    "{what}: demand want {demand}, got {}",
                    got.tau_demand_body
                );
                let d = (&got.tau_body - &tau).amax() / tau.amax().max(1.0);
                assert!(d < 1e-9, "{what}: tau want {tau}, got {}", got.tau_body);
                assert_eq!(got.clipped, clipped, "{what}: clip flags (want left)");
                for i in 0..n {
                    let lim = config.controller.tau_max[i];
                    assert!(
                        got.tau_body[i].abs() <= lim,
                        "{what}: want |tau_{i}| <= {lim}, got {}",
                        got.tau_body[i]
                    );
                }
                let want_e = if mode == ControlMode::Lqg {
                    DVector::zeros(n)
                } else {
                    textbook.e_ned.clone()
                };
                let d = (c.integral_ned() - &want_e).amax() / want_e.amax().max(1.0);
                assert!(
                    d < 1e-9,
                    "{what}: integral want {want_e}, got {}",
                    c.integral_ned()
                );
                clips += usize::from(clipped.iter().any(|c| *c));
            }
            assert!(
                clips > 100,
                "{mode:?}: the stream must clip ({clips} steps did)"
            );
        }
    }
}

/// One step with the measurement fused and no saturation reported.
fn measured_step(
    c: &mut Controller,
    x_hat: &DVector<f64>,
    y: &DVector<f64>,
    reference: &RefState,
    heading: usize,
    dt_s: f64,
) -> holdfast::control::ControlOutput {
    c.step(&ControlInput {
        x_hat_ned: x_hat,
        y_ned: Some(y),
        reference,
        heading_rad: wrap(x_hat[heading]),
        saturated: &[],
        dt_s,
    })
    .expect("control step")
}

#[test]
fn mode_switches_keep_the_command_continuous() {
    use ControlMode::*;
    for config in [paper(), bluerov()] {
        let (design, n, heading) = setup(&config);
        let mut c = controller(&config, &design);
        let switches = [
            (300, Pid),
            (600, Ilqg),
            (900, Lqg),
            (1200, Pid),
            (1500, Lqg),
            (1800, Ilqg),
        ];
        let mut last = DVector::zeros(n);
        let mut checked = 0;
        for k in 0..2100u64 {
            let t = k as f64 * design.dt_s;
            // small smooth errors: every output stays inside the box
            let x_hat = DVector::from_fn(2 * n, |i, _| 0.05 * (0.2 * t + i as f64).sin());
            let reference = RefState::hold(DVector::zeros(n));
            let y = x_hat.rows(0, n).into_owned();
            let switched = switches.iter().find(|(at, _)| *at == k);
            if let Some((_, mode)) = switched {
                c.set_mode(*mode);
            }
            let out = measured_step(&mut c, &x_hat, &y, &reference, heading, design.dt_s);
            assert!(
                out.clipped.iter().all(|c| !c),
                "step {k}: want no clip, got {:?}",
                out.tau_demand_body
            );
            if let Some((_, mode)) = switched {
                let jump = (&out.tau_body - &last).amax();
                if *mode == Lqg {
                    // no state to absorb the difference: bounded by the box only
                    let bound = 2.0
                        * config
                            .controller
                            .tau_max
                            .iter()
                            .cloned()
                            .fold(0.0, f64::max);
                    assert!(
                        jump <= bound,
                        "switch to {mode:?} at {k}: want a jump <= {bound}, got {jump}"
                    );
                } else {
                    assert!(
                        jump < 1e-9 * last.amax().max(1.0),
                        "switch to {mode:?} at {k}: want tau {last}, got {} (jump {jump:e})",
                        out.tau_body
                    );
                    checked += 1;
                }
            }
            last = out.tau_body;
        }
        assert_eq!(checked, 4, "bumpless entries into PID and integral LQG");
    }
}

/// The paper AUV as the filter models it (the design's ZOH in body-aligned coordinates,
/// exact), pushed by a current force fixed in NED.
struct LinearAuv {
    ad: DMatrix<f64>,
    bd: DMatrix<f64>,
    dofs: Vec<Dof>,
    /// [eta; R nu] in NED.
    x: DVector<f64>,
}

impl LinearAuv {
    fn step(&mut self, tau_body: &DVector<f64>, current_ned: &DVector<f64>) {
        let psi = yaw(&self.dofs, &self.x);
        let t = t_s(&self.dofs, psi);
        let force = tau_body + t_n(&self.dofs, psi).transpose() * current_ned;
        self.x = &t * (&self.ad * t.transpose() * &self.x + &self.bd * force);
    }

    fn odometry(&self, time_usec: u64) -> Odometry {
        let x = &self.x;
        let (s, c) = x[2].sin_cos();
        Odometry {
            time_usec,
            position_ned_m: Vector3::new(x[0], x[1], 0.0),
            roll_rad: 0.0,
            pitch_rad: 0.0,
            yaw_rad: wrap(x[2]),
            velocity_body_mps: Vector3::new(c * x[3] + s * x[4], -s * x[3] + c * x[4], 0.0),
            rates_body_radps: Vector3::new(0.0, 0.0, x[5]),
            position_variance_m2: None,
            yaw_variance_rad2: None,
            velocity_variance: None,
        }
    }
}

/// Through `Core::on_odometry` (the daemon's step): armed in POSHOLD at rest at the origin,
/// then a constant current from t = 20 s. Integral LQG brings the vehicle back to the held
/// pose with the thrusters cancelling the current; every command stays within [-1, 1].
#[test]
fn core_holds_station_against_a_constant_current_with_zero_steady_error() {
    let config = paper();
    let design = holdfast::design::for_config(&config).expect("design");
    let dt_s = design.dt_s;
    let dofs = config.controller.dofs.clone();
    let (ad, bd) = design.discrete_plant();
    let mut auv = LinearAuv {
        ad,
        bd,
        dofs: dofs.clone(),
        x: DVector::zeros(6),
    };
    let allocator = Allocator::new(&config.vehicle, &dofs).expect("allocator");
    let limits: Vec<(f64, f64)> = config
        .vehicle
        .thrusters
        .iter()
        .map(|t| (t.max_forward_n, t.max_reverse_n))
        .collect();
    let mut core = Core::new(config.clone(), &BTreeMap::new()).expect("core start-up");
    let t0 = Instant::now();
    let gcs = Sender {
        system: 255,
        component: 190,
    };
    // the paper's current (N, N m in NED), within the thrusters' reach
    let current = DVector::from_vec(vec![52.63, 160.12, -161.29]);
    let mut tau = DVector::zeros(3);
    for k in 0..(320.0 / dt_s) as u64 {
        let now = t0 + Duration::from_secs_f64(k as f64 * dt_s);
        if k == 50 {
            core.on_gcs(now, gcs, GcsRequest::SetMode(Mode::PosHold), None);
            core.on_gcs(now, gcs, GcsRequest::Arm { force: false }, None);
        }
        let step = core.on_odometry(now, &auv.odometry(1_000_000 + k * 20_000));
        let cmd = step.command.expect("one command per sample");
        let forces = DVector::from_iterator(
            limits.len(),
            cmd.controls.iter().zip(&limits).map(|(&u, &(fwd, rev))| {
                assert!(
                    (-1.0..=1.0).contains(&u),
                    "sample {k}: want |command| <= 1, got {u}"
                );
                let u = f64::from(u);
                u * if u >= 0.0 { fwd } else { rev }
            }),
        );
        tau = allocator.configuration_matrix() * forces;
        let on = k as f64 * dt_s >= 20.0;
        auv.step(
            &tau,
            &if on {
                current.clone()
            } else {
                DVector::zeros(3)
            },
        );
    }
    let pose = auv.x.rows(0, 3);
    assert!(
        pose.rows(0, 2).norm() < 1e-3,
        "want the vehicle back at the held origin, got {pose}"
    );
    assert!(
        wrap(pose[2]).abs() < 1e-3,
        "want heading 0, got {} rad",
        pose[2]
    );
    let want = -t_n(&dofs, auv.x[2]).transpose() * &current;
    assert!(
        (&tau - &want).amax() < 0.5,
        "want the thrust to cancel the current, {want}, got {tau}"
    );
}

/// The allocation of the laws' outputs: T f = tau when not saturated; when saturated the
/// achieved tau has the demand's direction; commands always within [-1, 1].
#[test]
fn allocation_meets_the_demand_or_keeps_its_direction() {
    for config in [paper(), bluerov()] {
        let (design, n, heading) = setup(&config);
        let allocator =
            Allocator::new(&config.vehicle, &config.controller.dofs).expect("allocator");
        let t = allocator.configuration_matrix().clone();
        let mut c = controller(&config, &design);
        let (mut met, mut scaled) = (0, 0);
        for k in 0..2000u64 {
            let (x_hat, reference, y, _) = law_input(k, n, design.dt_s);
            let out = measured_step(&mut c, &x_hat, &y, &reference, heading, design.dt_s);
            let a = allocator.allocate(&out.tau_body);
            assert!(
                a.commands.iter().all(|u| u.abs() <= 1.0),
                "step {k}: want commands in [-1, 1], got {:?}",
                a.commands
            );
            let f = DVector::from_column_slice(&a.forces_n);
            let tf = &t * f;
            assert!(
                (&tf - &a.achieved_tau).amax() < 1e-9,
                "step {k}: achieved tau want T f = {tf}, got {}",
                a.achieved_tau
            );
            let demand = &out.tau_body;
            if a.scale == 1.0 {
                met += 1;
                let d = (&tf - demand).amax();
                assert!(
                    d < 1e-9 * demand.amax().max(1.0),
                    "step {k}: want T f = tau = {demand}, got {tf}"
                );
            } else {
                scaled += 1;
                assert!(
                    a.saturated_dofs.iter().any(|s| *s),
                    "step {k}: scale {} without a saturated DOF",
                    a.scale
                );
                for i in 0..n {
                    if a.saturated_dofs[i] {
                        assert!(
                            tf[i] * demand[i] > 0.0 && tf[i].abs() < demand[i].abs(),
                            "step {k}, DOF {i}: want a shorter force in the demand's direction, got {} for {}",
                            tf[i],
                            demand[i]
                        );
                    } else {
                        assert!(
                            (tf[i] - demand[i]).abs() < 1e-9 * demand.amax().max(1.0),
                            "step {k}, DOF {i}: want {} met, got {}",
                            demand[i],
                            tf[i]
                        );
                    }
                }
            }
        }
        assert!(
            met > 100 && scaled > 100,
            "{n} DOFs: both regimes, {met} met, {scaled} scaled"
        );
    }
}
