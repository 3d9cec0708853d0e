//! Modulating-function least squares for one DOF, and its free-run validation.

use nalgebra::{DMatrix, DVector, Matrix4, SVD};

use super::{
    Dof, DofFit, Estimate, FitOptions, IdentifyError, N_PARAMS, Sample, check_options,
    check_samples, mass_unit, too_few, velocity_unit,
};

/// Validation RK4 substeps keep h (|d_lin| + 2 |d_quad| |nu|) / m_eff below this.
const SIM_RATE_STEP: f64 = 0.25;
/// Cap on SVD sweeps (nalgebra's default, 0, is unbounded).
const SVD_MAX_ITERATIONS: usize = 1000;
/// Cap on validation RK4 substeps per sample interval.
const SIM_MAX_SUBSTEPS: usize = 1000;

/// One window [t_a, t_b] with weight w: regressor row [∫w tau, -∫w nu, -∫w |nu| nu, ∫w] and
/// regressand -∫w' nu.
struct Window {
    row: [f64; N_PARAMS],
    y: f64,
}

impl Window {
    /// Weighted mean velocity over the window.
    fn mean_velocity(&self) -> f64 {
        -self.row[1] / self.row[3]
    }
}

/// The physical parameters of one DOF.
struct Params {
    m_eff: f64,
    d_lin: f64,
    d_quad: f64,
    bias: f64,
}

impl Params {
    /// nu_dot = (tau - d_lin nu - d_quad |nu| nu + bias) / m_eff.
    fn nu_dot(&self, nu: f64, tau: f64) -> f64 {
        (tau - self.d_lin * nu - self.d_quad * nu.abs() * nu + self.bias) / self.m_eff
    }
}

/// Least squares on the model multiplied by w(t) = sin^2(pi (t - t_a) / T) and integrated over
/// windows [t_a, t_a + T] (modulating functions, Shinbrot 1954): w and w' vanish at both ends,
/// so m ∫w nu_dot = -m ∫w' nu and the derivative falls on the known window, not on the noisy
/// velocity (the same FIR low-pass on both sides of the equation). Trapezoid integrals:
/// -∫w' nu = (1/m) ∫w tau - (d_lin/m) ∫w nu - (d_quad/m) ∫w |nu| nu + (bias/m) ∫w.
///
/// The regressand carries the sensor noise, averaged over the whole window; the force integral
/// is exact and the velocity integrals get only a small, averaged part. Neighbouring windows
/// meet at one sample of weight zero, so under white sensor noise their residuals are
/// independent and s^2 (X^T X)^-1 is the covariance; m_eff, d_lin, d_quad, bias and their
/// standard errors follow by the delta method. Fit on the first `train_fraction` of the record
/// (by time); R^2 on the rest is of a free-run RK4 simulation of the fitted ODE, driven by the
/// measured force (linear between samples) from the first held-out velocity.
pub fn fit_dof(
    dof: Dof,
    samples: &[Sample],
    options: &FitOptions,
) -> Result<DofFit, IdentifyError> {
    check_options(options)?;
    let name = dof.name();
    check_samples(name, samples, options)?;
    let (Some(first), Some(last)) = (samples.first(), samples.last()) else {
        return Err(too_few(name, "samples", 0, 2));
    };
    let t_split_s = first.t_s + options.train_fraction * (last.t_s - first.t_s);
    let (train, validation) = samples.split_at(samples.partition_point(|s| s.t_s <= t_split_s));
    if validation.len() < options.min_validation_samples {
        let (got, need) = (validation.len(), options.min_validation_samples);
        return Err(too_few(name, "held-out samples", got, need));
    }
    let windows = windows(train, options);
    if windows.len() < options.min_train_windows {
        let (got, need) = (windows.len(), options.min_train_windows);
        return Err(too_few(name, "training windows", got, need));
    }
    check_peak(dof, "", &windows, options)?;

    let n = windows.len();
    let x = DMatrix::from_fn(n, N_PARAMS, |i, j| windows[i].row[j]);
    let y = DVector::from_fn(n, |i, _| windows[i].y);
    // Physical bounds, as an active set: a term the fit puts beyond its bound is held there
    // and the rest refitted, until none is (each term is held at most once, and stays held).
    let mut fixed: [Option<f64>; N_PARAMS] = [None; N_PARAMS];
    let mut held = Vec::new();
    let mut solved = solve(name, &x, &y, &fixed, options)?;
    // The free fit: its mass uncertainty judges the excitation (a held mass has none), and
    // its estimates are what the held terms report.
    let mut current = physical(name, dof, &solved)?;
    let unconstrained = current.1;
    poorly_determined(name, dof, &unconstrained[0], options)?;
    loop {
        let now = &current.1;
        let t = &solved.theta;
        let mut changed = false;
        if let Some(rigid) = options.rigid_mass
            && fixed[0].is_none()
            && now[0].value < rigid
        {
            let percent = 100.0 * (rigid - now[0].value) / rigid;
            if percent > 100.0 * options.max_below_rigid {
                return Err(IdentifyError::BelowRigid {
                    dof: name,
                    m_eff: now[0].value,
                    std_error: now[0].std_error,
                    rigid,
                    percent,
                    unit: mass_unit(dof),
                });
            }
            fixed[0] = Some(1.0 / rigid);
            held.push((super::MASS, unconstrained[0]));
            changed = true;
        }
        for (k, what) in [(1, super::LINEAR), (2, super::QUADRATIC)] {
            if fixed[k].is_none() && t[0] > 0.0 && t[k] < 0.0 {
                fixed[k] = Some(0.0);
                held.push((what, unconstrained[k]));
                changed = true;
            }
        }
        if !changed {
            break;
        }
        solved = solve(name, &x, &y, &fixed, options)?;
        current = physical(name, dof, &solved)?;
    }
    let (mut params, [mut m_eff, d_lin, d_quad, bias]) = current;
    if let (Some(rigid), Some(_)) = (options.rigid_mass, fixed[0]) {
        // Exactly the bound: 1 / (1 / m) is not always m in floating point.
        (params.m_eff, m_eff.value) = (rigid, rigid);
    }
    let Solved { rss, condition, .. } = solved;
    let y_mean = y.mean();
    let tss = y.iter().map(|v| (v - y_mean).powi(2)).sum::<f64>();

    poorly_determined(name, dof, &m_eff, options)?;
    check_peak(
        dof,
        "held-out ",
        &self::windows(validation, options),
        options,
    )?;
    let heldout_r2 = simulate_r2(dof, validation, &params, options)?;
    if heldout_r2.is_nan() || heldout_r2 < options.min_heldout_r2 {
        return Err(IdentifyError::PoorPrediction {
            dof: name,
            r2: heldout_r2,
            need: options.min_heldout_r2,
        });
    }
    Ok(DofFit {
        dof,
        m_eff,
        d_lin,
        d_quad,
        bias,
        held,
        heldout_r2,
        train_r2: if tss > 0.0 { 1.0 - rss / tss } else { 0.0 },
        condition_number: condition,
        train_windows: n,
        validation_samples: validation.len(),
    })
}

/// A mass more than `max_mass_relative_std_error` uncertain: the excitation was too slow.
fn poorly_determined(
    name: &'static str,
    dof: Dof,
    m_eff: &Estimate,
    options: &FitOptions,
) -> Result<(), IdentifyError> {
    if m_eff.std_error > options.max_mass_relative_std_error * m_eff.value {
        return Err(IdentifyError::PoorlyDetermined {
            dof: name,
            m_eff: m_eff.value,
            std_error: m_eff.std_error,
            max_percent: 100.0 * options.max_mass_relative_std_error,
            unit: mass_unit(dof),
        });
    }
    Ok(())
}

/// Least squares of `y` on the columns of `x` whose parameter is not `fixed` (those are
/// taken as given, with no variance).
struct Solved {
    /// [1/m, d_lin/m, d_quad/m, bias/m].
    theta: DVector<f64>,
    cov: Matrix4<f64>,
    rss: f64,
    condition: f64,
}

fn solve(
    name: &'static str,
    x: &DMatrix<f64>,
    y: &DVector<f64>,
    fixed: &[Option<f64>; N_PARAMS],
    options: &FitOptions,
) -> Result<Solved, IdentifyError> {
    let cols: Vec<usize> = (0..N_PARAMS).filter(|&j| fixed[j].is_none()).collect();
    let (n, p) = (x.nrows(), cols.len());
    let xf = DMatrix::from_fn(n, p, |i, j| x[(i, cols[j])]);
    let mut y = y.clone();
    for (j, v) in fixed.iter().enumerate() {
        if let Some(v) = v {
            y -= x.column(j) * *v;
        }
    }
    let y = &y;
    // Unit-norm columns: the condition number then measures collinearity, not units.
    let scale = DVector::from_fn(p, |j, _| xf.column(j).norm());
    let xs = DMatrix::from_fn(n, p, |i, j| xf[(i, j)] / scale[j]);
    let ill = |condition| IdentifyError::IllConditioned {
        dof: name,
        condition,
        max: options.max_condition,
    };
    // A zero or non-finite column (no force at all, say) is singular: no SVD of NaNs.
    if !scale.iter().all(|s| *s > 0.0 && s.is_finite()) {
        return Err(ill(f64::INFINITY));
    }
    let svd = SVD::try_new(xs, true, true, f64::EPSILON, SVD_MAX_ITERATIONS)
        .ok_or_else(|| ill(f64::INFINITY))?;
    let (s_max, s_min) = (svd.singular_values.max(), svd.singular_values.min());
    let condition = if s_min > 0.0 {
        s_max / s_min
    } else {
        f64::INFINITY
    };
    if condition.is_nan() || condition > options.max_condition {
        return Err(ill(condition));
    }
    let (Some(u), Some(v_t)) = (svd.u.as_ref(), svd.v_t.as_ref()) else {
        return Err(ill(condition));
    };
    let inv_s = svd.singular_values.map(|s| 1.0 / s);
    let theta_f =
        (v_t.transpose() * (u.transpose() * y).component_mul(&inv_s)).component_div(&scale);
    let residual = y - &xf * &theta_f;
    let rss = residual.norm_squared();
    let sigma2 = rss / (n - p) as f64;
    // Cov(theta_scaled) = s^2 V S^-2 V^T; theta_j = theta_scaled_j / scale_j.
    let v_is = v_t.transpose() * DMatrix::from_diagonal(&inv_s);
    let cov_scaled = &v_is * v_is.transpose() * sigma2;
    let mut theta = DVector::from_fn(N_PARAMS, |j, _| fixed[j].unwrap_or(0.0));
    let mut cov = Matrix4::zeros();
    for (a, &i) in cols.iter().enumerate() {
        theta[i] = theta_f[a];
        for (b, &j) in cols.iter().enumerate() {
            cov[(i, j)] = cov_scaled[(a, b)] / (scale[a] * scale[b]);
        }
    }
    Ok(Solved {
        theta,
        cov,
        rss,
        condition,
    })
}

/// m_eff, d_lin, d_quad, bias from a solution, with their standard errors (delta method).
fn physical(
    name: &'static str,
    dof: Dof,
    solved: &Solved,
) -> Result<(Params, [Estimate; 4]), IdentifyError> {
    let t = &solved.theta;
    let (a, b1, b2, c) = (t[0], t[1], t[2], t[3]);
    if a.is_nan() || a <= 0.0 {
        return Err(IdentifyError::NegativeMass {
            dof: name,
            m_eff: 1.0 / a,
            unit: mass_unit(dof),
        });
    }
    let params = Params {
        m_eff: 1.0 / a,
        d_lin: b1 / a,
        d_quad: b2 / a,
        bias: c / a,
    };
    // Rows d(m, d_lin, d_quad, bias) / d(a, b1, b2, c).
    let inv_a2 = 1.0 / (a * a);
    #[rustfmt::skip]
    let jac = Matrix4::new(
        -inv_a2,      0.0,     0.0,     0.0,
        -b1 * inv_a2, 1.0 / a, 0.0,     0.0,
        -b2 * inv_a2, 0.0,     1.0 / a, 0.0,
        -c * inv_a2,  0.0,     0.0,     1.0 / a,
    );
    let cov = jac * solved.cov * jac.transpose();
    let est = |k: usize, value: f64| Estimate {
        value,
        std_error: cov[(k, k)].max(0.0).sqrt(),
    };
    let e = [
        est(0, params.m_eff),
        est(1, params.d_lin),
        est(2, params.d_quad),
        est(3, params.bias),
    ];
    Ok((params, e))
}

/// The largest |window-mean velocity| (noise averaged out) must reach `min_peak_velocity`.
fn check_peak(
    dof: Dof,
    segment: &'static str,
    windows: &[Window],
    options: &FitOptions,
) -> Result<(), IdentifyError> {
    let peak = windows
        .iter()
        .map(|w| w.mean_velocity().abs())
        .fold(0.0, f64::max);
    if peak < options.min_peak_velocity || peak == 0.0 {
        return Err(IdentifyError::LowVelocity {
            dof: dof.name(),
            segment,
            peak,
            need: options.min_peak_velocity,
            unit: velocity_unit(dof),
        });
    }
    Ok(())
}

/// Windows of at least `window_s` spanning no interval longer than `max_step_s`. Neighbours
/// share only an end sample, where w and w' vanish, so no sample counts in two windows.
fn windows(samples: &[Sample], options: &FitOptions) -> Vec<Window> {
    let mut out = Vec::new();
    let mut start = 0;
    while start + 1 < samples.len() {
        let t_a_s = samples[start].t_s;
        let mut end = start;
        while end + 1 < samples.len()
            && samples[end + 1].t_s - samples[end].t_s <= options.max_step_s
            && samples[end].t_s - t_a_s < options.window_s
        {
            end += 1;
        }
        if samples[end].t_s - t_a_s < options.window_s {
            start = end + 1; // a dropout or the end of the record: restart after it
            continue;
        }
        out.extend(weighted_window(&samples[start..=end]));
        start = end;
    }
    out
}

/// Trapezoid integrals of one window with w(s) = sin^2(pi s), s = (t - t_a) / T.
fn weighted_window(window: &[Sample]) -> Option<Window> {
    let (t_a_s, t_b_s) = (window.first()?.t_s, window.last()?.t_s);
    let period_s = t_b_s - t_a_s;
    let omega = std::f64::consts::PI / period_s;
    // Integrands per sample: w tau, w nu, w |nu| nu, w, w' nu.
    let terms = |s: &Sample| {
        let phase = omega * (s.t_s - t_a_s);
        let (w, w_dot) = (phase.sin().powi(2), omega * (2.0 * phase).sin());
        let nu = s.velocity;
        [w * s.force, w * nu, w * nu.abs() * nu, w, w_dot * nu]
    };
    let mut int = [0.0; 5];
    for pair in window.windows(2) {
        let h_s = pair[1].t_s - pair[0].t_s;
        let (f0, f1) = (terms(&pair[0]), terms(&pair[1]));
        for (acc, (a, b)) in int.iter_mut().zip(f0.iter().zip(f1.iter())) {
            *acc += 0.5 * h_s * (a + b);
        }
    }
    (period_s > 0.0).then_some(Window {
        row: [int[0], -int[1], -int[2], int[3]],
        y: -int[4],
    })
}

/// R^2 of the fitted model simulated (RK4, force linear between samples) over `validation`
/// from its first measured velocity, against the measured velocity.
fn simulate_r2(
    dof: Dof,
    validation: &[Sample],
    p: &Params,
    options: &FitOptions,
) -> Result<f64, IdentifyError> {
    let Some(first) = validation.first() else {
        return Err(too_few(dof.name(), "held-out samples", 0, 2));
    };
    let mut nu = first.velocity;
    let mut sse = 0.0;
    for pair in validation.windows(2) {
        let (s0, s1) = (pair[0], pair[1]);
        let h_s = s1.t_s - s0.t_s;
        let rate = (p.d_lin.abs() + 2.0 * p.d_quad.abs() * nu.abs()) / p.m_eff;
        let steps = ((h_s * rate / SIM_RATE_STEP).ceil() as usize).clamp(1, SIM_MAX_SUBSTEPS);
        let dt_s = h_s / steps as f64;
        let tau = |t_s: f64| s0.force + (s1.force - s0.force) * (t_s / h_s);
        for k in 0..steps {
            let t_s = k as f64 * dt_s;
            let k1 = p.nu_dot(nu, tau(t_s));
            let k2 = p.nu_dot(nu + 0.5 * dt_s * k1, tau(t_s + 0.5 * dt_s));
            let k3 = p.nu_dot(nu + 0.5 * dt_s * k2, tau(t_s + 0.5 * dt_s));
            let k4 = p.nu_dot(nu + dt_s * k3, tau(t_s + dt_s));
            nu += dt_s / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
        }
        if !nu.is_finite() {
            return Err(IdentifyError::ValidationDiverged {
                dof: dof.name(),
                t_s: s1.t_s,
                d_lin: p.d_lin,
                d_quad: p.d_quad,
            });
        }
        sse += (s1.velocity - nu).powi(2);
    }
    let mean = validation.iter().map(|s| s.velocity).sum::<f64>() / validation.len() as f64;
    let tss = validation
        .iter()
        .map(|s| (s.velocity - mean).powi(2))
        .sum::<f64>();
    if tss <= 0.0 {
        return Err(IdentifyError::LowVelocity {
            dof: dof.name(),
            segment: "held-out ",
            peak: 0.0,
            need: options.min_peak_velocity,
            unit: velocity_unit(dof),
        });
    }
    Ok(1.0 - sse / tss)
}
