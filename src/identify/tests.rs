//! Recovery from records of the true nonlinear ODE, calibration of the standard errors, and each
//! refusal.

use super::*;

/// Sample rate of the records, Hz.
const RATE_HZ: f64 = 25.0;
/// RK4 step of the truth, s.
const TRUTH_STEP_S: f64 = 5.0e-3;

/// Seeded normal deviates (SplitMix64 + Box-Muller): `rand` is not a dependency of this crate.
struct Gauss(u64);

impl Gauss {
    fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        ((z >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    fn normal(&mut self) -> f64 {
        let (u1, u2) = (self.uniform(), self.uniform());
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
}

#[derive(Debug, Clone, Copy)]
struct Truth {
    m_eff: f64,
    d_lin: f64,
    d_quad: f64,
    bias: f64,
}

/// Paper-AUV-like surge.
const AUV: Truth = Truth {
    m_eff: 185.0,
    d_lin: 70.0,
    d_quad: 100.0,
    bias: 4.0,
};
/// BlueROV2-like surge.
const BLUEROV: Truth = Truth {
    m_eff: 16.0,
    d_lin: 4.0,
    d_quad: 18.0,
    bias: -1.5,
};

/// Schroeder-phased multisine of unit RMS times `rms`: harmonics 1..=50 of 0.01 Hz.
fn multisine(rms: f64) -> impl Fn(f64) -> f64 {
    const F0_HZ: f64 = 0.01;
    const K: usize = 50;
    move |t_s| {
        let sum: f64 = (1..=K)
            .map(|k| {
                let phase = -std::f64::consts::PI * (k * (k - 1)) as f64 / K as f64;
                (2.0 * std::f64::consts::PI * F0_HZ * k as f64 * t_s + phase).sin()
            })
            .sum();
        rms * sum / (K as f64 / 2.0).sqrt()
    }
}

/// 25 Hz samples (+-4 ms jitter) of m nu_dot = tau - d1 nu - d2 |nu| nu + b, RK4 at 5 ms from
/// nu0, with Gaussian velocity noise of `noise_std`.
fn record(
    truth: Truth,
    force: &dyn Fn(f64) -> f64,
    nu0: f64,
    duration_s: f64,
    noise_std: f64,
    seed: u64,
) -> Vec<Sample> {
    let mut rng = Gauss(seed);
    let nu_dot = |nu: f64, t_s: f64| {
        (force(t_s) - truth.d_lin * nu - truth.d_quad * nu.abs() * nu + truth.bias) / truth.m_eff
    };
    let (mut t_s, mut nu) = (0.0, nu0);
    let mut out = Vec::new();
    for k in 0..(duration_s * RATE_HZ) as usize {
        let jitter_s = if k == 0 {
            0.0
        } else {
            0.2 * (rng.uniform() - 0.5) / RATE_HZ
        };
        let t_next_s = k as f64 / RATE_HZ + jitter_s;
        let steps = ((t_next_s - t_s) / TRUTH_STEP_S).ceil() as usize;
        let h = (t_next_s - t_s) / steps.max(1) as f64;
        for _ in 0..steps {
            let k1 = nu_dot(nu, t_s);
            let k2 = nu_dot(nu + 0.5 * h * k1, t_s + 0.5 * h);
            let k3 = nu_dot(nu + 0.5 * h * k2, t_s + 0.5 * h);
            let k4 = nu_dot(nu + h * k3, t_s + h);
            nu += h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
            t_s += h;
        }
        t_s = t_next_s;
        out.push(Sample {
            t_s,
            velocity: nu + noise_std * rng.normal(),
            force: force(t_s),
        });
    }
    out
}

/// Fit a 300 s multisine record and check each parameter against the truth.
fn check_recovery(label: &str, truth: Truth, force_rms: f64, noise_std: f64, seed: u64) {
    let samples = record(truth, &multisine(force_rms), 0.0, 300.0, noise_std, seed);
    let fit = fit_dof(Dof::X, &samples, &FitOptions::default()).expect("fit");
    eprintln!(
        "{label}: R^2 held-out {:.4}, train {:.4}, condition {:.1}, {} windows",
        fit.heldout_r2, fit.train_r2, fit.condition_number, fit.train_windows
    );
    let rows = [
        ("m_eff", fit.m_eff, truth.m_eff, true),
        ("d_lin", fit.d_lin, truth.d_lin, true),
        ("d_quad", fit.d_quad, truth.d_quad, true),
        ("bias", fit.bias, truth.bias, false),
    ];
    for (name, est, want, relative) in rows {
        let err = est.value - want;
        let sigmas = err / est.std_error;
        eprintln!(
            "{label} {name}: want {want}, got {:.3} +- {:.3} ({:+.2} %, {sigmas:+.2} sigma)",
            est.value,
            est.std_error,
            100.0 * err / want
        );
        if relative {
            assert!(
                (err / want).abs() < 0.10,
                "{label} {name}: want {want}, got {est:?}"
            );
            // An error bar as wide as the 10 % band would make the 4-sigma check empty.
            assert!(est.std_error < 0.1 * want, "{label} {name}: loose {est:?}");
        }
        assert!(
            est.std_error > 0.0 && sigmas.abs() < 4.0,
            "{label} {name}: want {want}, got {est:?} ({sigmas:.1} sigma)"
        );
    }
    assert!(
        fit.heldout_r2 > 0.9,
        "{label}: held-out R^2 {}",
        fit.heldout_r2
    );
    assert!(fit.condition_number < FitOptions::default().max_condition);
}

#[test]
fn recovers_auv_surge() {
    check_recovery("auv", AUV, 40.0, 0.02, 1);
}

#[test]
fn recovers_bluerov_surge() {
    check_recovery("bluerov", BLUEROV, 4.0, 0.02, 2);
}

/// ArduSub-simulator-like surge: no linear drag, no added mass.
const QUADRATIC_ONLY: Truth = Truth {
    m_eff: 10.5,
    d_lin: 0.0,
    d_quad: 48.3,
    bias: -0.7,
};

#[test]
fn terms_beyond_their_physical_bound_are_held_there_and_the_rest_refitted() {
    // Seeds whose free fit of a zero linear damping came out below zero: it is held at 0.
    let force = multisine(8.0);
    let mut held = 0;
    for seed in 200..210 {
        let samples = record(QUADRATIC_ONLY, &force, 0.0, 300.0, 0.02, seed);
        let fit = fit_dof(Dof::X, &samples, &FitOptions::default()).expect("fit");
        assert!(fit.d_lin.value >= 0.0 && fit.d_quad.value > 0.0, "{fit:?}");
        if let Some((_, free)) = fit.held.iter().find(|(w, _)| *w == LINEAR) {
            held += 1;
            assert!(free.value < 0.0, "{free:?}");
            assert_eq!((fit.d_lin.value, fit.d_lin.std_error), (0.0, 0.0));
            assert!(
                fit.show(LINEAR, &fit.d_lin, 0.0)
                    .contains("held at its bound")
            );
        }
        assert!((fit.d_quad.value / 48.3 - 1.0).abs() < 0.1, "{fit:?}");
    }
    assert!(
        held > 0,
        "no seed's free fit went below zero: the bound was not exercised"
    );
    // A rigid mass 5 % above the truth: held at it; 20 % above: refused, naming the causes.
    let samples = record(QUADRATIC_ONLY, &force, 0.0, 300.0, 0.02, 1);
    let near = FitOptions {
        rigid_mass: Some(1.05 * 10.5),
        ..FitOptions::default()
    };
    let fit = fit_dof(Dof::X, &samples, &near).expect("held at the rigid mass");
    assert_eq!(fit.m_eff.value, 1.05 * 10.5);
    assert!(
        fit.held
            .iter()
            .any(|(w, e)| *w == MASS && e.value < 1.05 * 10.5),
        "{fit:?}"
    );
    let far = FitOptions {
        rigid_mass: Some(1.2 * 10.5),
        ..FitOptions::default()
    };
    let err = fit_dof(Dof::X, &samples, &far).expect_err("20 % below the rigid mass");
    let text = err.to_string();
    assert!(
        matches!(err, IdentifyError::BelowRigid { .. })
            && text.contains("thrust")
            && text.contains("x:"),
        "{text}"
    );
}

/// One parameter of a fit.
type Getter = fn(&DofFit) -> Estimate;

#[test]
fn standard_errors_match_the_scatter_over_seeds() {
    let force = multisine(4.0);
    let fits: Vec<DofFit> = (100..130)
        .map(|seed| {
            let samples = record(BLUEROV, &force, 0.0, 300.0, 0.02, seed);
            fit_dof(Dof::X, &samples, &FitOptions::default()).expect("fit")
        })
        .collect();
    let n = fits.len() as f64;
    let params: [(&str, Getter); 3] = [
        ("m_eff", |f| f.m_eff),
        ("d_lin", |f| f.d_lin),
        ("d_quad", |f| f.d_quad),
    ];
    for (name, get) in params {
        let values: Vec<f64> = fits.iter().map(|f| get(f).value).collect();
        let mean = values.iter().sum::<f64>() / n;
        let scatter = (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
        let reported = fits.iter().map(|f| get(f).std_error).sum::<f64>() / n;
        let ratio = scatter / reported;
        eprintln!(
            "{name}: scatter over seeds {scatter:.4}, mean reported SE {reported:.4} ({ratio:.2})"
        );
        assert!(
            (0.6..1.6).contains(&ratio),
            "{name}: scatter / reported SE = {ratio}"
        );
    }
}

#[test]
fn too_few_samples_and_windows() {
    let force = multisine(40.0);
    let short = record(AUV, &force, 0.0, 2.0, 0.02, 3);
    let err = fit_dof(Dof::X, &short, &FitOptions::default()).expect_err("2 s record");
    eprintln!("refused: {err}");
    assert!(
        matches!(
            err,
            IdentifyError::TooFewSamples {
                what: "samples",
                ..
            }
        ),
        "{err}"
    );
    let twenty = record(AUV, &force, 0.0, 20.0, 0.02, 3);
    let err = fit_dof(Dof::X, &twenty, &FitOptions::default()).expect_err("20 s record");
    eprintln!("refused: {err}");
    assert!(
        matches!(
            err,
            IdentifyError::TooFewSamples {
                what: "training windows",
                got: 4,
                ..
            }
        ),
        "{err}"
    );
}

#[test]
fn non_finite_and_time_not_increasing() {
    let good = record(AUV, &multisine(40.0), 0.0, 60.0, 0.02, 4);
    let opts = FitOptions::default();
    let mut nan = good.clone();
    nan[100].velocity = f64::NAN;
    let err = fit_dof(Dof::X, &nan, &opts).expect_err("NaN");
    eprintln!("refused: {err}");
    assert!(matches!(
        err,
        IdentifyError::NonFinite {
            index: 100,
            field: "velocity",
            ..
        }
    ));
    let mut inf = good.clone();
    inf[7].force = f64::INFINITY;
    let err = fit_dof(Dof::X, &inf, &opts).expect_err("inf");
    eprintln!("refused: {err}");
    assert!(matches!(
        err,
        IdentifyError::NonFinite {
            index: 7,
            field: "force",
            ..
        }
    ));
    let mut stuck = good.clone();
    stuck[300].t_s = stuck[299].t_s;
    let err = fit_dof(Dof::X, &stuck, &opts).expect_err("repeated time");
    eprintln!("refused: {err}");
    assert!(
        matches!(err, IdentifyError::TimeNotIncreasing { index: 300, .. }),
        "{err}"
    );
    let bad = FitOptions {
        train_fraction: 1.0,
        ..FitOptions::default()
    };
    let err = fit_dof(Dof::X, &good, &bad).expect_err("train_fraction 1");
    eprintln!("refused: {err}");
    assert!(matches!(
        err,
        IdentifyError::BadOption {
            name: "train_fraction",
            ..
        }
    ));
}

#[test]
fn a_vehicle_that_hardly_moves_is_refused() {
    // Yaw inertia 0.5 kg m^2, moments far too small for the 0.05 rad/s floor.
    let yaw = Truth {
        m_eff: 0.5,
        d_lin: 0.3,
        d_quad: 0.5,
        bias: 0.0,
    };
    let samples = record(yaw, &multisine(0.003), 0.0, 120.0, 0.02, 5);
    let err = fit_dof(Dof::Yaw, &samples, &FitOptions::default()).expect_err("still");
    eprintln!("refused: {err}");
    assert!(matches!(
        err,
        IdentifyError::LowVelocity {
            dof: "yaw",
            segment: "",
            ..
        }
    ));
    let text = err.to_string();
    assert!(text.starts_with("yaw: velocity never exceeded"), "{text}");
    assert!(text.contains("rad/s") && text.contains("raise the excitation amplitude"));
}

#[test]
fn coast_down_without_force_is_ill_conditioned() {
    // Free decay identifies d/m only: no force, no mass.
    let drift = Truth { bias: 0.0, ..AUV };
    let samples = record(drift, &|_: f64| 0.0, 0.8, 120.0, 0.02, 6);
    let err = fit_dof(Dof::X, &samples, &FitOptions::default()).expect_err("coast-down");
    eprintln!("refused: {err}");
    assert!(
        matches!(err, IdentifyError::IllConditioned { dof: "x", .. }),
        "{err}"
    );
}

#[test]
fn slow_excitation_leaves_the_mass_undetermined() {
    // A 0.002 Hz sine: quasi-static, inertia invisible next to damping.
    let force = |t_s: f64| 60.0 * (2.0 * std::f64::consts::PI * 0.002 * t_s).sin();
    let samples = record(AUV, &force, 0.0, 300.0, 0.02, 7);
    let err = fit_dof(Dof::X, &samples, &FitOptions::default()).expect_err("quasi-static");
    eprintln!("refused: {err}");
    assert!(
        matches!(err, IdentifyError::PoorlyDetermined { dof: "x", .. }),
        "{err}"
    );
}

#[test]
fn reversed_force_sign_gives_negative_mass() {
    let mut samples = record(BLUEROV, &multisine(4.0), 0.0, 300.0, 0.02, 8);
    for s in &mut samples {
        s.force = -s.force;
    }
    let err = fit_dof(Dof::X, &samples, &FitOptions::default()).expect_err("sign");
    eprintln!("refused: {err}");
    assert!(
        matches!(err, IdentifyError::NegativeMass { m_eff, .. } if m_eff < 0.0),
        "{err}"
    );
}

#[test]
fn a_model_that_does_not_predict_the_held_out_data_is_refused() {
    // An unrecorded 6 N force (another DOF's coupling, say) acts in the held-out last quarter
    // only: the fit on the first 75 % is sound, its free run is not.
    let ms = multisine(4.0);
    let hidden = |t_s: f64| if t_s > 230.0 { 6.0 } else { 0.0 };
    let mut samples = record(BLUEROV, &|t_s| ms(t_s) + hidden(t_s), 0.0, 300.0, 0.02, 9);
    for s in &mut samples {
        s.force -= hidden(s.t_s);
    }
    let err = fit_dof(Dof::X, &samples, &FitOptions::default()).expect_err("coupled");
    eprintln!("refused: {err}");
    assert!(
        matches!(err, IdentifyError::PoorPrediction { r2, need, .. } if r2 < need),
        "{err}"
    );
    // The same record without the hidden force is accepted.
    let clean = record(BLUEROV, &ms, 0.0, 300.0, 0.02, 9);
    let fit = fit_dof(Dof::X, &clean, &FitOptions::default()).expect("clean record");
    assert!(fit.heldout_r2 > 0.9, "{fit:?}");
}
