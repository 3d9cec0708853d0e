//! Agreement of `design_full` with the python-control/scipy reference numbers in
//! `tests/data/reference_results.json`, for the paper AUV and the BlueROV2 Heavy 3-DOF set.
//!
//! Matrices are compared relative to the reference matrix's Frobenius norm,
//! ||X - X_ref||_F <= 1e-6 ||X_ref||_F, and, for entries larger than 1e-3 max|X_ref|, also
//! elementwise to 1e-6 relative. Poles to 1e-6 (1 + |z|). Predicted RMS to 1 %.

use holdfast::config::Dof;
use holdfast::design::{Design, DesignSpec, design_full, step_response};
use nalgebra::{DMatrix, DVector};
use serde_json::Value;

fn reference() -> Value {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/reference_results.json"
    ))
    .unwrap();
    serde_json::from_str(&text).unwrap()
}

fn get<'a>(v: &'a Value, path: &str) -> &'a Value {
    path.split('.').fold(v, |acc, key| {
        acc.get(key)
            .unwrap_or_else(|| panic!("missing key {key} in {path}"))
    })
}

fn mat(v: &Value) -> DMatrix<f64> {
    let rows: Vec<Vec<f64>> = serde_json::from_value(v.clone()).unwrap();
    let ncols = rows[0].len();
    DMatrix::from_fn(rows.len(), ncols, |r, c| rows[r][c])
}

fn vecf(v: &Value) -> Vec<f64> {
    serde_json::from_value(v.clone()).unwrap()
}

/// The spec from the reference's own `design.plant` / `design.weights`; M and D from the
/// vehicle parameters; disturbance std recovered as Bw[n+j, j] / B[n+j, j].
fn spec_for(
    root: &Value,
    vehicle: &str,
    m_path: &str,
    d_path: &str,
    sigma_path: &str,
) -> DesignSpec {
    let des = get(root, &format!("{vehicle}.design"));
    let b = mat(get(des, "plant.B"));
    let bw = mat(get(des, "plant.Bw"));
    let n = b.ncols();
    let disturbance_std = DVector::from_fn(n, |j, _| bw[(n + j, j)] / b[(n + j, j)]);
    DesignSpec {
        dofs: vec![Dof::X, Dof::Y, Dof::Yaw],
        m: mat(get(root, m_path)),
        d: mat(get(root, d_path)),
        k: nalgebra::DMatrix::zeros(3, 3),
        q: mat(get(des, "weights.Q")),
        qe: mat(get(des, "weights.Qe")),
        r: mat(get(des, "weights.R")),
        disturbance_std,
        measurement_std: DVector::from_vec(vecf(get(root, sigma_path))),
        dt_s: get(des, "dt_s").as_f64().unwrap(),
    }
}

fn paper_spec(root: &Value) -> DesignSpec {
    spec_for(
        root,
        "paper_auv",
        "vehicles.paper_auv.M3",
        "vehicles.paper_auv.D3",
        "paper_auv.choices.sigma_y",
    )
}

fn bluerov_spec(root: &Value) -> DesignSpec {
    spec_for(
        root,
        "bluerov2_heavy",
        "bluerov2_heavy.choices.M3",
        "bluerov2_heavy.choices.D3",
        "bluerov2_heavy.choices.sigma_y",
    )
}

fn assert_mat_close(name: &str, got: &DMatrix<f64>, want: &DMatrix<f64>, tol: f64) {
    assert_eq!(got.shape(), want.shape(), "{name}: shape");
    let scale = want.norm();
    let rel = (got - want).norm() / scale;
    assert!(
        rel <= tol,
        "{name}: ||got - want||_F / ||want||_F = {rel:e} > {tol:e}"
    );
    let big = 1e-3 * want.abs().max();
    for r in 0..want.nrows() {
        for c in 0..want.ncols() {
            let w = want[(r, c)];
            if w.abs() > big {
                let e = (got[(r, c)] - w).abs() / w.abs();
                assert!(
                    e <= tol,
                    "{name}[{r},{c}]: got {} want {w} (rel {e:e})",
                    got[(r, c)]
                );
            }
        }
    }
}

fn assert_poles_close(name: &str, got: &[[f64; 2]], want: &Value) {
    let want: Vec<[f64; 2]> = serde_json::from_value(want.clone()).unwrap();
    assert_eq!(got.len(), want.len(), "{name}: count");
    for (g, w) in got.iter().zip(want.iter()) {
        let d = ((g[0] - w[0]).powi(2) + (g[1] - w[1]).powi(2)).sqrt();
        let mag = (w[0] * w[0] + w[1] * w[1]).sqrt();
        assert!(d <= 1e-6 * (1.0 + mag), "{name}: got {g:?} want {w:?}");
    }
}

fn check_against(design: &Design, root: &Value, vehicle: &str) {
    let des = get(root, &format!("{vehicle}.design"));
    let tol = 1e-6;
    let pairs: [(&str, &DMatrix<f64>); 19] = [
        ("plant.A", &design.plant.a),
        ("plant.B", &design.plant.b),
        ("plant.C", &design.plant.c),
        ("plant.Bw", &design.plant.bw),
        ("weights.W", &design.weights.w),
        ("weights.V", &design.weights.v),
        ("continuous.A_aug", &design.continuous.a_aug),
        ("continuous.B_aug", &design.continuous.b_aug),
        ("continuous.K", &design.continuous.k),
        ("continuous.P", &design.continuous.p),
        ("continuous.L", &design.continuous.l),
        ("continuous.S", &design.continuous.s),
        ("discrete.Ad", &design.discrete.ad),
        ("discrete.Bd", &design.discrete.bd),
        ("discrete.Qd", &design.discrete.qd),
        ("discrete.Rd", &design.discrete.rd),
        ("discrete.K", &design.discrete.k),
        ("discrete.Wd", &design.discrete.wd),
        ("discrete.L", &design.discrete.l),
    ];
    for (path, got) in pairs {
        assert_mat_close(&format!("{vehicle}.{path}"), got, &mat(get(des, path)), tol);
    }
    assert_mat_close(
        &format!("{vehicle}.discrete.Vd"),
        &design.discrete.vd,
        &mat(get(des, "discrete.Vd")),
        tol,
    );
    for (path, got) in [
        (
            "continuous.poles_regulator",
            &design.continuous.poles_regulator,
        ),
        (
            "continuous.poles_estimator",
            &design.continuous.poles_estimator,
        ),
        ("discrete.poles_regulator", &design.discrete.poles_regulator),
        ("discrete.poles_estimator", &design.discrete.poles_estimator),
    ] {
        assert_poles_close(&format!("{vehicle}.{path}"), got, get(des, path));
    }
    let rel = |got: f64, want: f64| ((got - want) / want).abs();
    let pos = get(des, "predicted.rms_position_m").as_f64().unwrap();
    let hdg = get(des, "predicted.rms_heading_rad").as_f64().unwrap();
    let got_pos = design.predicted.rms_position_m.unwrap();
    let got_hdg = design.predicted.rms_heading_rad.unwrap();
    assert!(
        rel(got_pos, pos) < 0.01,
        "{vehicle} rms position {got_pos} vs {pos}"
    );
    assert!(
        rel(got_hdg, hdg) < 0.01,
        "{vehicle} rms heading {got_hdg} vs {hdg}"
    );
}

#[test]
fn paper_auv_design_matches_reference() {
    let root = reference();
    let design = design_full(&paper_spec(&root)).unwrap();
    check_against(&design, &root, "paper_auv");
}

#[test]
fn bluerov2_heavy_design_matches_reference() {
    let root = reference();
    let design = design_full(&bluerov_spec(&root)).unwrap();
    check_against(&design, &root, "bluerov2_heavy");
}

#[test]
fn paper_auv_extras_match_reference() {
    let root = reference();
    let design = design_full(&paper_spec(&root)).unwrap();
    let ex = get(&root, "paper_auv.design_extra");
    let tol = 1e-6;
    assert_mat_close(
        "K_plain_cont",
        &design.extra.k_plain_continuous,
        &mat(get(ex, "K_plain_cont")),
        tol,
    );
    assert_mat_close(
        "K_plain_disc",
        &design.extra.k_plain_discrete,
        &mat(get(ex, "K_plain_disc")),
        tol,
    );
    assert_mat_close(
        "L_predictor_disc",
        &design.extra.l_predictor,
        &mat(get(ex, "L_predictor_disc")),
        tol,
    );
    assert_mat_close(
        "S_pred_disc",
        &design.extra.s_pred,
        &mat(get(ex, "S_pred_disc")),
        tol,
    );
    assert_mat_close(
        "S_post_disc",
        &design.extra.s_post,
        &mat(get(ex, "S_post_disc")),
        tol,
    );
    assert_mat_close(
        "P_disc",
        &design.extra.p_discrete,
        &mat(get(ex, "P_disc")),
        tol,
    );
    assert_poles_close(
        "poles_regulator_plain_cont",
        &design.extra.poles_regulator_plain_continuous,
        get(ex, "poles_regulator_plain_cont"),
    );
    assert_poles_close(
        "poles_regulator_plain_disc",
        &design.extra.poles_regulator_plain_discrete,
        get(ex, "poles_regulator_plain_disc"),
    );
    // predicted stationary RMS of the plain loop and the filter floor
    let cov = get(&root, "paper_auv.covariance");
    let rel = |got: f64, want: f64| ((got - want) / want).abs();
    let plain = &design.extra.predicted_plain_lqg;
    let want = get(cov, "discrete_plain_lqg.rms_position_m")
        .as_f64()
        .unwrap();
    assert!(rel(plain.rms_position_m.unwrap(), want) < 0.01);
    let want = get(cov, "discrete_plain_lqg.rms_heading_rad")
        .as_f64()
        .unwrap();
    assert!(rel(plain.rms_heading_rad.unwrap(), want) < 0.01);
    let floor = &design.extra.floor_apriori;
    let want = get(cov, "discrete_filter_error_floor_apriori.rms_position_m")
        .as_f64()
        .unwrap();
    assert!(rel(floor.rms_position_m.unwrap(), want) < 0.01);
    let want = get(cov, "discrete_filter_error_floor_apriori.rms_heading_rad")
        .as_f64()
        .unwrap();
    assert!(rel(floor.rms_heading_rad.unwrap(), want) < 0.01);
    let detail = &design.extra.predicted_detail;
    for (i, key) in ["rms_x_m", "rms_y_m"].iter().enumerate() {
        let want = get(&root, &format!("paper_auv.design.predicted.{key}"))
            .as_f64()
            .unwrap();
        assert!(rel(detail.rms_per_dof[i], want) < 0.01, "{key}");
    }
}

#[test]
fn paper_auv_discrete_steps_match_reference() {
    let root = reference();
    let design = design_full(&paper_spec(&root)).unwrap();
    for (i, name) in ["x_1m", "y_1m", "psi_1rad"].iter().enumerate() {
        let want = get(&root, &format!("paper_auv.steps.discrete_error_{name}"));
        let got = step_response(&design, i, 1.0, 120.0).unwrap();
        let over = get(want, "overshoot_frac").as_f64().unwrap();
        let ts = get(want, "settling_2pct_s").as_f64().unwrap();
        let peak = vecf(get(want, "peak_abs_u"));
        assert!(
            (got.overshoot_frac - over).abs() < 1e-6,
            "{name} overshoot {} vs {over}",
            got.overshoot_frac
        );
        assert!(
            (got.settling_2pct_s - ts).abs() <= design.dt_s + 1e-9,
            "{name} settling {} vs {ts}",
            got.settling_2pct_s
        );
        for (g, w) in got.peak_abs_tau.iter().zip(peak.iter()) {
            assert!(
                (g - w).abs() <= 1e-6 * (1.0 + w.abs()),
                "{name} peak {g} vs {w}"
            );
        }
    }
}

#[test]
fn design_serializes_to_the_interface_keys() {
    let root = reference();
    let design = design_full(&paper_spec(&root)).unwrap();
    let v = serde_json::to_value(&design).unwrap();
    let keys = |v: &Value| -> Vec<String> {
        let mut k: Vec<String> = v.as_object().unwrap().keys().cloned().collect();
        k.sort();
        k
    };
    let sorted = |xs: &[&str]| -> Vec<String> {
        let mut k: Vec<String> = xs.iter().map(|s| s.to_string()).collect();
        k.sort();
        k
    };
    assert_eq!(
        keys(&v),
        sorted(&[
            "dt_s",
            "plant",
            "weights",
            "continuous",
            "discrete",
            "predicted",
            "extra",
            "operating_point"
        ])
    );
    assert!(v["operating_point"].is_null());
    assert_eq!(
        keys(&v["plant"]),
        sorted(&["M", "D", "K", "tau_op", "A", "B", "C", "Bw"])
    );
    assert_eq!(keys(&v["weights"]), sorted(&["Q", "Qe", "R", "W", "V"]));
    assert_eq!(
        keys(&v["continuous"]),
        sorted(&[
            "A_aug",
            "B_aug",
            "K",
            "P",
            "L",
            "S",
            "poles_regulator",
            "poles_estimator"
        ])
    );
    assert_eq!(
        keys(&v["discrete"]),
        sorted(&[
            "Ad",
            "Bd",
            "Qd",
            "Rd",
            "K",
            "Wd",
            "Vd",
            "L",
            "poles_regulator",
            "poles_estimator"
        ])
    );
    assert_eq!(
        keys(&v["predicted"]),
        sorted(&["rms_position_m", "rms_heading_rad"])
    );
    // matrices are arrays of rows: K is 3 rows of 9
    let k = v["continuous"]["K"].as_array().unwrap();
    assert_eq!(k.len(), 3);
    assert_eq!(k[0].as_array().unwrap().len(), 9);
    assert_eq!(
        v["continuous"]["poles_regulator"][0]
            .as_array()
            .unwrap()
            .len(),
        2
    );
    // and agree with the reference JSON value by value
    let want = get(&root, "paper_auv.design.continuous.K");
    let got = mat(&v["continuous"]["K"]);
    assert_mat_close("json K", &got, &mat(want), 1e-6);
}
