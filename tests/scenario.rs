//! The scenario runner (`holdfast scenario`): reproducible to the byte for a seed, and the
//! physics claims of docs/results.md on small N (the full figures come from
//! `holdfast scenario evidence`).

use holdfast::config::{Config, ControlMode};
use holdfast::scenario::{self, Gains, Kind};

fn config() -> Config {
    Config::builtin_default().expect("built-in config")
}

#[test]
fn same_seed_same_bytes_and_tables() {
    let c = config();
    let mut s = Kind::Sec42.scenario(ControlMode::Ilqg, 7);
    s.duration_s = 30.0;
    s.steady_from_s = 15.0;
    let a = scenario::csv(&scenario::run(&c, &s).expect("run"));
    let b = scenario::csv(&scenario::run(&c, &s).expect("run"));
    assert_eq!(a.len(), b.len());
    assert!(a == b, "two runs of the same scenario and seed differ");
    assert!(a.lines().count() > 1500, "one row per 20 ms period");
    // Another seed is another run.
    s.seed = 8;
    let other = scenario::csv(&scenario::run(&c, &s).expect("run"));
    assert!(other != a);
    // The evidence tables (Monte Carlo over threads) are deterministic as well.
    let designs = holdfast::evidence::designs(&c).expect("designs");
    let table = |jobs| {
        let (cells, _, _) = holdfast::evidence::monte_carlo(&c, 1, jobs).expect("monte carlo");
        holdfast::evidence::accuracy_table(&cells, &designs)
            + &holdfast::evidence::effort_table(&cells)
    };
    assert_eq!(
        table(2),
        table(1),
        "tables depend on something but the seeds"
    );
}

#[test]
fn integral_lqg_holds_in_the_sec42_current_plain_lqg_does_not() {
    let c = config();
    // Calm: the steady offset itself, without the noise of a finite window.
    let mut s = Kind::Sec42.scenario(ControlMode::Ilqg, 1);
    s.calm = true;
    let m = scenario::metrics(&scenario::run(&c, &s).expect("run"));
    assert!(
        m.offset_m() < 0.005,
        "integral LQG steady offset in 0.5 m/s: {:.5} m",
        m.offset_m()
    );
    // With noise, a few seeds: the bias averages down toward 0.
    let runs: Vec<_> = (1..=4)
        .map(|seed| {
            let s = Kind::Sec42.scenario(ControlMode::Ilqg, seed);
            scenario::metrics(&scenario::run(&c, &s).expect("run"))
        })
        .collect();
    let n = runs.len() as f64;
    let bx = runs.iter().map(|m| m.mean_error_m[0]).sum::<f64>() / n;
    let by = runs.iter().map(|m| m.mean_error_m[1]).sum::<f64>() / n;
    assert!(bx.hypot(by) < 0.01, "noisy bias {:.4} m", bx.hypot(by));
    let mut p = Kind::Sec42.scenario(ControlMode::Lqg, 1);
    p.calm = true;
    let pm = scenario::metrics(&scenario::run(&c, &p).expect("run"));
    assert!(
        pm.offset_m() > 0.3,
        "plain LQG must stop visibly off target: {:.4} m",
        pm.offset_m()
    );
}

#[test]
fn noise_only_rms_matches_the_design_prediction() {
    let c = config();
    let design = holdfast::design::for_config(&c).expect("design");
    let predicted = design.predicted.rms_position_m.expect("predicted");
    let ms: Vec<f64> = (1..=6)
        .map(|seed| {
            let s = Kind::Sec41.scenario(ControlMode::Ilqg, seed);
            let m = scenario::metrics(&scenario::run(&c, &s).expect("run"));
            m.rms_radial_m.powi(2)
        })
        .collect();
    let rms = (ms.iter().sum::<f64>() / ms.len() as f64).sqrt();
    let ratio = rms / predicted;
    // The bound is 1.1x on N >= 100 (docs/results.md); 6 seeds of 60 s scatter more.
    assert!(
        (0.85..1.15).contains(&ratio),
        "measured {rms:.4} m vs predicted {predicted:.4} m: ratio {ratio:.3}"
    );
}

#[test]
fn mismatch_corners_hold() {
    let c = config();
    for (ms, ds) in [(0.7, 0.25), (1.3, 0.25), (0.7, 1.0), (1.3, 1.0)] {
        let mut s = Kind::Sec42.scenario(ControlMode::Ilqg, 3);
        s.mass_scale = ms;
        s.damping_scale = ds;
        let m = scenario::metrics(&scenario::run(&c, &s).expect("run"));
        assert!(
            m.finite && m.max_radial_m < 0.5,
            "mass x{ms} damping x{ds}: max radial {:.3} m",
            m.max_radial_m
        );
    }
}

#[test]
fn every_mismatch_case_is_stable_without_current() {
    // The noise-only corners, damping x4 included (thrust-limited in the sec. 4.2 current).
    let c = config();
    for (ms, ds) in [(0.7, 4.0), (1.3, 4.0), (0.7, 0.25), (1.3, 0.25)] {
        let mut s = Kind::Sec41.scenario(ControlMode::Ilqg, 2);
        (s.duration_s, s.steady_from_s) = holdfast::evidence::MISMATCH_NOISE_RUN_S;
        s.mass_scale = ms;
        s.damping_scale = ds;
        let m = scenario::metrics(&scenario::run(&c, &s).expect("run"));
        let sum = holdfast::evidence::summarize(&[m]);
        assert!(
            sum.stable() && m.max_heading_rad < 0.3,
            "mass x{ms} damping x{ds}: max radial {:.3} m, growth {:.3}, max heading {:.3} rad",
            m.max_radial_m,
            sum.growth,
            m.max_heading_rad
        );
        assert_eq!(sum.verdict(0.0), "yes");
    }
}

#[test]
fn hold_demand_tells_thrust_limited_from_unstable() {
    let c = config();
    let demand = |ds: f64, current: (f64, f64)| {
        let mut s = Kind::Sec42.scenario(ControlMode::Ilqg, 1);
        s.damping_scale = ds;
        s.current = current;
        holdfast::evidence::hold_demand(&c, &s).expect("demand")
    };
    // Nominal sec. 4.2 needs well under the thrust; damping x4 more than the thrusters have.
    assert!(demand(1.0, (0.5, 45.0)) < 0.8);
    assert!(demand(4.0, (0.5, 45.0)) > 1.0);
    // Still water needs nothing; a 0.5 m/s head current a fraction.
    assert_eq!(demand(1.0, (0.0, 0.0)), 0.0);
    assert!(demand(1.0, (0.5, 0.0)) < 0.5);
    // Damping x4 in the current drifts off with thrusters at their limit: thrust-limited.
    let mut s = Kind::Sec42.scenario(ControlMode::Ilqg, 1);
    s.damping_scale = 4.0;
    let m = scenario::metrics(&scenario::run(&c, &s).expect("run"));
    let sum = holdfast::evidence::summarize(&[m]);
    assert!(!sum.stable());
    assert_eq!(sum.verdict(demand(4.0, (0.5, 45.0))), "thrust-limited");
}

#[test]
fn head_current_heading_loss_is_the_munk_moment() {
    // 0.5 m/s along the body x axis: integral LQG with the still-water design loses the
    // heading with the thrusters far from their limit; without added mass in the truth (no
    // Munk moment) it holds, and so it does with a yaw gain well above the Munk stiffness
    // (Y_v' - X_u') U^2 = 323 N m/rad, and with the gain schedule (the Munk spring in the
    // model, tests/operating_point.rs).
    let heading_rms_with = |c: &Config, gains: Gains| {
        let mut s = Kind::Sec42.scenario(ControlMode::Ilqg, 1);
        s.current = (0.5, 0.0);
        s.gains = gains;
        let m = scenario::metrics(&scenario::run(c, &s).expect("run"));
        assert!(m.thruster_limited_fraction < 0.01, "not thrust-limited");
        m.rms_heading_rad
    };
    let heading_rms = |c: &Config| heading_rms_with(c, Gains::StillWater);
    let nominal = config();
    assert!(heading_rms(&nominal) > 0.3);
    assert!(heading_rms_with(&nominal, Gains::Scheduled) < 0.1);
    let mut no_munk = config();
    no_munk.sitl.truth.added_mass_scale = 0.0;
    assert!(heading_rms(&no_munk) < 0.1);
    let mut stiff = config();
    stiff.controller.q_position[2] *= 16.0;
    assert!(heading_rms(&stiff) < 0.1);
}

#[test]
fn mismatch_scales_the_truth_as_documented() {
    // mass x1.3, damping x4: rigid-body mass, inertia and added mass x1.3, both dampings x4,
    // W - B kept at the nominal trim; the controller's vehicle untouched.
    let c = config();
    let mut s = Kind::Sec42.scenario(ControlMode::Ilqg, 1);
    s.mass_scale = 1.3;
    s.damping_scale = 4.0;
    let sc = scenario::scenario_config(&c, &s);
    assert_eq!(sc.vehicle.mass_kg, c.vehicle.mass_kg);
    assert_eq!(sc.vehicle.damping_quadratic, c.vehicle.damping_quadratic);
    let nominal = holdfast_sitl::dynamics::Model::nominal(&c.vehicle).expect("nominal");
    let truth = holdfast_sitl::dynamics::Model::truth(&sc.vehicle, &sc.sitl.truth).expect("truth");
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * b.abs().max(1.0);
    assert!(close(truth.mass_kg, 1.3 * nominal.mass_kg));
    for i in 0..3 {
        assert!(close(
            truth.inertia_co[(i, i)],
            1.3 * nominal.inertia_co[(i, i)]
        ));
    }
    for i in 0..6 {
        assert!(close(truth.added_mass[i], 1.3 * nominal.added_mass[i]));
        assert!(close(
            truth.damping_linear[i],
            4.0 * nominal.damping_linear[i]
        ));
        assert!(close(
            truth.damping_quadratic[i],
            4.0 * nominal.damping_quadratic[i]
        ));
    }
    assert!(close(
        truth.weight_n - truth.buoyancy_n,
        nominal.weight_n - nominal.buoyancy_n
    ));
}

#[test]
fn a_current_starting_abeam_near_the_thrust_limit_is_not_taken_for_a_position_jump() {
    // 0.6 m/s abeam needs 80 % of a thruster. At its start the filter (no disturbance in its
    // model) falls behind the pushed vehicle until its innovations pass the gate; the fix
    // moves smoothly (no step), so the filter is re-initialized on it instead of holding on
    // its prediction into the odometry timeout and SURFACE.
    let c = config();
    let mut s = Kind::Sec42.scenario(ControlMode::Ilqg, 1);
    s.current = (0.6, 90.0);
    let demand = holdfast::evidence::hold_demand(&c, &s).expect("demand");
    assert!(demand < 0.9, "the cell must be within the thrust: {demand}");
    let m = scenario::metrics(&scenario::run(&c, &s).expect("run"));
    let sum = holdfast::evidence::summarize(&[m]);
    assert!(sum.stable(), "{sum:?}");
    assert!(m.offset_m() < 0.01, "steady offset {:.4} m", m.offset_m());
    assert!(
        m.rms_heading_rad < 0.1,
        "heading RMS {:.4}",
        m.rms_heading_rad
    );
}
