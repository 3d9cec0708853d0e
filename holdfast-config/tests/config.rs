//! The shipped files parse, the derived matrices are the reference ones, and every kind of
//! bad input is refused with file, key and reason.

use holdfast_config::{Config, ConfigError, DEFAULT_TOML, Dof};

fn bluerov2_text() -> String {
    std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../config/bluerov2-heavy.toml"
    ))
    .expect("config/bluerov2-heavy.toml is readable")
}

fn with(replace: &str, by: &str) -> Result<Config, ConfigError> {
    assert!(DEFAULT_TOML.contains(replace), "test edits `{replace}`");
    Config::from_toml_str(&DEFAULT_TOML.replacen(replace, by, 1), "edited.toml")
}

#[test]
fn builtin_default_is_the_paper_auv_and_gives_the_reference_3dof_m_and_d() {
    let c = Config::builtin_default().expect("default parses");
    assert_eq!(c.controller.dofs, vec![Dof::X, Dof::Y, Dof::Yaw]);
    let m = c.vehicle.mass_matrix_of(&c.controller.dofs);
    let d = c.vehicle.damping_of(&c.controller.dofs);
    // docs/theory.md sec. 2: M = diag(1297.707, 2588.058, 628.098), D = diag(64.885, 129.403, 125.620)
    let want_m = [1297.7065280261193, 2588.057634326864, 628.098272355417];
    let want_d = [64.88532640130596, 129.4028817163432, 125.6196544710834];
    for i in 0..3 {
        assert!(
            (m[(i, i)] - want_m[i]).abs() < 1e-9 * want_m[i],
            "M[{i}]: got {}",
            m[(i, i)]
        );
        assert!(
            (d[(i, i)] - want_d[i]).abs() < 1e-9 * want_d[i],
            "D[{i}]: got {}",
            d[(i, i)]
        );
    }
    assert_eq!(m[(0, 1)], 0.0);
    // 6-DOF M off-diagonal m z_g terms (docs/theory.md sec. 3): M[0,4] = +40, M[1,3] = -40.
    let m6 = c.vehicle.mass_matrix();
    assert!((m6[(0, 4)] - 40.0).abs() < 1e-9 && (m6[(1, 3)] + 40.0).abs() < 1e-9);
    assert!((m6[(3, 3)] - 174.93714285714287).abs() < 1e-9);
}

#[test]
fn thrust_configuration_matches_the_reference_tcm() {
    let c = Config::builtin_default().unwrap();
    let t = c.vehicle.thrust_configuration();
    // docs/theory.md sec. 3 rows [X; Y; N]
    let want = [
        [
            0.7071067811865475,
            0.7071067811865475,
            -0.7071067811865475,
            -0.7071067811865475,
        ],
        [
            -0.7071067811865475,
            0.7071067811865475,
            -0.7071067811865475,
            0.7071067811865475,
        ],
        [
            -0.954594154601839,
            0.954594154601839,
            0.954594154601839,
            -0.954594154601839,
        ],
    ];
    for (r, row) in [0usize, 1, 5].iter().zip(want.iter()) {
        for j in 0..4 {
            assert!(
                (t[(*r, j)] - row[j]).abs() < 1e-12,
                "T[{r},{j}] = {}",
                t[(*r, j)]
            );
        }
    }
}

#[test]
fn bluerov2_heavy_controls_depth_with_four_dofs() {
    let c = Config::from_toml_str(&bluerov2_text(), "bluerov2-heavy.toml").expect("parses");
    assert_eq!(c.controller.dofs, vec![Dof::X, Dof::Y, Dof::Z, Dof::Yaw]);
    let m = c.vehicle.mass_matrix_of(&c.controller.dofs);
    let want = [19.86, 20.62, 32.18, 0.592];
    for i in 0..4 {
        assert!((m[(i, i)] - want[i]).abs() < 1e-9, "M[{i}] = {}", m[(i, i)]);
    }
    assert_eq!(c.vehicle.thrusters.len(), 8);
}

#[test]
fn unknown_key_names_file_key_and_reason() {
    let e = with("mass_kg = 800.0", "mass_kg = 800.0\nmas_kg = 1.0").unwrap_err();
    assert_eq!(e.file, "edited.toml");
    assert!(e.reason.contains("unknown field `mas_kg`"), "{e}");
    assert!(e.to_string().starts_with("edited.toml: "), "{e}");
}

#[test]
fn unknown_key_in_a_nested_table_names_the_path() {
    let e = with("zeta = 1.0", "zeta = 1.0\nzetta = 2.0").unwrap_err();
    assert!(e.key.starts_with("controller.reference"), "key {:?}", e.key);
    assert!(e.reason.contains("zetta"), "{e}");
}

#[test]
fn syntax_error_gives_a_line() {
    let e = with("mass_kg = 800.0", "mass_kg = = 800.0").unwrap_err();
    let line = DEFAULT_TOML
        .lines()
        .position(|l| l.starts_with("mass_kg"))
        .unwrap()
        + 1;
    assert!(
        e.reason.contains("TOML syntax error") && e.reason.contains(&format!("line {line},")),
        "{e}"
    );
}

#[test]
fn wrong_type_names_the_key() {
    let e = with("mass_kg = 800.0", "mass_kg = \"heavy\"").unwrap_err();
    assert_eq!(e.key, "vehicle.mass_kg", "{e}");
}

#[test]
fn non_finite_and_out_of_range_values_are_refused() {
    let e = with("mass_kg = 800.0", "mass_kg = nan").unwrap_err();
    assert_eq!(e.key, "vehicle.mass_kg");
    let e = with(
        "r = [1.0e-5, 1.0e-5, 2.777777777777778e-5]",
        "r = [1.0e-5, 0.0, 2.7e-5]",
    )
    .unwrap_err();
    assert_eq!(e.key, "controller.r[1]", "{e}");
    let e = with(
        "q_integral = [0.01, 0.01, 0.01]",
        "q_integral = [0.01, -1.0, 0.01]",
    )
    .unwrap_err();
    assert_eq!(e.key, "controller.q_integral[1]", "{e}");
}

#[test]
fn per_dof_lengths_must_match_dofs() {
    let e = with("q_position = [1.0, 1.0, 1.0]", "q_position = [1.0, 1.0]").unwrap_err();
    assert_eq!(e.key, "controller.q_position");
    assert!(
        e.reason.contains("has 2 entries") && e.reason.contains("has 3"),
        "{e}"
    );
}

#[test]
fn a_dof_no_thruster_can_produce_is_refused() {
    // The paper AUV has only horizontal thrusters: controlling depth is impossible.
    let text = DEFAULT_TOML
        .replace(
            "dofs = [\"x\", \"y\", \"yaw\"]",
            "dofs = [\"x\", \"y\", \"z\", \"yaw\"]",
        )
        .replace(
            "q_position = [1.0, 1.0, 1.0]",
            "q_position = [1.0, 1.0, 1.0, 1.0]",
        )
        .replace(
            "q_velocity = [1.0, 1.0, 1.0]",
            "q_velocity = [1.0, 1.0, 1.0, 1.0]",
        )
        .replace(
            "q_integral = [0.01, 0.01, 0.01]",
            "q_integral = [0.01, 0.01, 0.01, 0.01]",
        )
        .replace(
            "r = [1.0e-5, 1.0e-5, 2.777777777777778e-5]",
            "r = [1.0e-5, 1.0e-5, 1.0e-5, 2.7e-5]",
        )
        .replace(
            "tau_max = [500.0, 500.0, 300.0]",
            "tau_max = [500.0, 500.0, 500.0, 300.0]",
        )
        .replace("kp = [300.0, 300.0, 200.0]", "kp = [1.0, 1.0, 1.0, 1.0]")
        .replace("ki = [20.0, 20.0, 10.0]", "ki = [1.0, 1.0, 1.0, 1.0]")
        .replace("kd = [900.0, 1300.0, 400.0]", "kd = [1.0, 1.0, 1.0, 1.0]")
        .replace(
            "process_noise_std = [100.0, 100.0, 100.0]",
            "process_noise_std = [1.0, 1.0, 1.0, 1.0]",
        )
        .replace(
            "measurement_noise_std = [0.05, 0.05, 0.02]",
            "measurement_noise_std = [0.05, 0.05, 0.05, 0.02]",
        );
    let e = Config::from_toml_str(&text, "z.toml").unwrap_err();
    assert_eq!(e.key, "vehicle.thrusters");
    assert!(e.reason.contains("`z`"), "{e}");
}

#[test]
fn zero_thruster_axis_and_duplicate_dof_are_refused() {
    let e = with(
        "axis = [0.7071067811865475, -0.7071067811865475, 0.0]",
        "axis = [0.0, 0.0, 0.0]",
    )
    .unwrap_err();
    assert_eq!(e.key, "vehicle.thrusters[0].axis", "{e}");
    let e = with(
        "dofs = [\"x\", \"y\", \"yaw\"]",
        "dofs = [\"x\", \"x\", \"yaw\"]",
    )
    .unwrap_err();
    assert_eq!(e.key, "controller.dofs[1]", "{e}");
}

#[test]
fn missing_file_names_the_file() {
    let e = Config::from_file(std::path::Path::new("/nonexistent/holdfast.toml")).unwrap_err();
    assert_eq!(e.file, "/nonexistent/holdfast.toml");
    assert!(e.reason.contains("cannot read"), "{e}");
}

#[test]
fn sensor_period_must_be_whole_physics_steps() {
    let e = with("physics_step_s = 0.005", "physics_step_s = 0.0015").unwrap_err();
    assert_eq!(e.key, "sitl.physics_step_s", "{e}");
}

#[test]
fn an_optional_origin_anchors_global_mission_items() {
    let c = Config::builtin_default().unwrap();
    assert!(c.origin.is_none(), "no origin by default");
    let text =
        format!("{DEFAULT_TOML}\n[origin]\nlat_deg = 47.3977\nlon_deg = 8.5456\nalt_m = 400.0\n");
    let c = Config::from_toml_str(&text, "o.toml").expect("parses");
    let o = c.origin.expect("origin");
    assert_eq!((o.lat_deg, o.lon_deg, o.alt_m), (47.3977, 8.5456, 400.0));
    let bad = format!("{DEFAULT_TOML}\n[origin]\nlat_deg = 91.0\nlon_deg = 0.0\n");
    let e = Config::from_toml_str(&bad, "o.toml").unwrap_err();
    assert_eq!(e.key, "origin.lat_deg", "{e}");
}

#[test]
fn the_schedule_section_has_its_defaults_and_refuses_bad_values() {
    let c = Config::builtin_default().unwrap();
    let s = &c.schedule;
    assert!(s.enabled, "scheduling is on by default");
    assert_eq!(s.flow_threshold_mps, 0.1);
    assert!((s.heading_threshold_rad - 20f64.to_radians()).abs() < 1e-12);
    assert_eq!(
        (s.filter_time_constant_s, s.max_speed_mps, s.min_interval_s),
        (20.0, 2.0, 10.0)
    );
    assert_eq!(
        s,
        &holdfast_config::Schedule::default(),
        "file and code agree"
    );
    // A file without the section gets the same defaults.
    let start = DEFAULT_TOML.find("[schedule]").expect("section");
    let end = DEFAULT_TOML.find("[signing]").expect("next section");
    let without = format!("{}{}", &DEFAULT_TOML[..start], &DEFAULT_TOML[end..]);
    let c2 = Config::from_toml_str(&without, "no-schedule.toml").expect("parses");
    assert_eq!(c2.schedule, c.schedule);
    let e = with("max_speed_mps = 2.0", "max_speed_mps = 0.0").unwrap_err();
    assert_eq!(
        (e.file.as_str(), e.key.as_str()),
        ("edited.toml", "schedule.max_speed_mps"),
        "{e}"
    );
    assert!(e.reason.contains("must be in"), "{e}");
    let e = with(
        "still_water_below_mps = 0.05",
        "still_water_below_mps = 3.0",
    )
    .unwrap_err();
    assert_eq!(e.key, "schedule.still_water_below_mps", "{e}");
    let e = with("min_interval_s = 10.0", "min_interval_s = nan").unwrap_err();
    assert_eq!(e.key, "schedule.min_interval_s", "{e}");
    let e = with("flow_threshold_mps = 0.1", "flow_threshold_mps = -1.0").unwrap_err();
    assert_eq!(e.key, "schedule.flow_threshold_mps", "{e}");
    let e = with("enabled = true\n# Re-design", "enabled = 1\n# Re-design").unwrap_err();
    assert_eq!(e.key, "schedule.enabled", "{e}");
}
