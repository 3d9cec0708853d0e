//! The scenario runner (`holdfast scenario`): reproducible to the byte for a seed, and the
//! physics claims of docs/results.md on small N (the full figures come from
//! `holdfast scenario evidence`).

use holdfast::config::{Config, ControlMode};
use holdfast::scenario::{self, Kind};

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
    let design = holdfast::plan::design(&c).expect("design");
    let table = |jobs| {
        let (cells, _, _) = holdfast::evidence::monte_carlo(&c, 1, jobs).expect("monte carlo");
        holdfast::evidence::accuracy_table(&cells, &design)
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
    let design = holdfast::plan::design(&c).expect("design");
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
