//! The base configuration's text with the identified added mass and damping written in, each
//! line preceded by a comment with the fitted values and their standard errors. Everything
//! else in the file (comments, order, other keys) is kept as it was.

use super::{DofFit, LINEAR, MASS, QUADRATIC};
use crate::config::Vehicle;

/// A fit that cannot become a configuration value, and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WriteError {
    #[error(
        "{dof}: the fitted {what} {value:.4} +- {std_error:.4} is below {floor:.4} by more than \
         two standard errors; {hint}"
    )]
    BelowFloor {
        dof: &'static str,
        what: &'static str,
        value: f64,
        std_error: f64,
        floor: f64,
        hint: &'static str,
    },
    #[error("the base configuration has no [vehicle] table")]
    NoVehicleTable,
}

const KEYS: [&str; 3] = ["added_mass", "damping_linear", "damping_quadratic"];

/// `value` if at least `floor`, `floor` if within two standard errors below it, else an error.
fn at_least(
    fit: &DofFit,
    what: &'static str,
    value: f64,
    std_error: f64,
    floor: f64,
    hint: &'static str,
) -> Result<f64, WriteError> {
    if value >= floor {
        Ok(value)
    } else if value + 2.0 * std_error >= floor {
        Ok(floor)
    } else {
        Err(WriteError::BelowFloor {
            dof: fit.dof.name(),
            what,
            value,
            std_error,
            floor,
            hint,
        })
    }
}

/// The three vectors with the fitted DOFs replaced, and one comment line per vector.
fn identified(vehicle: &Vehicle, fits: &[DofFit]) -> Result<[([f64; 6], String); 3], WriteError> {
    let m_rb = vehicle.m_rb();
    let mut added: [f64; 6] = vehicle.added_mass.into();
    let mut lin: [f64; 6] = vehicle.damping_linear.into();
    let mut quad: [f64; 6] = vehicle.damping_quadratic.into();
    let mut notes = [String::new(), String::new(), String::new()];
    for fit in fits {
        let i = fit.dof.index();
        let rigid = m_rb[(i, i)];
        let m = at_least(
            fit,
            "mass (rigid + added)",
            fit.m_eff.value,
            fit.m_eff.std_error,
            rigid,
            "check vehicle.mass_kg and inertia_kgm2, and the thrusters' max force",
        )?;
        added[i] = m - rigid;
        let hint = "the decoupled model does not fit this DOF: excite it alone, at more speeds";
        lin[i] = at_least(
            fit,
            "linear damping",
            fit.d_lin.value,
            fit.d_lin.std_error,
            0.0,
            hint,
        )?;
        quad[i] = at_least(
            fit,
            "quadratic damping",
            fit.d_quad.value,
            fit.d_quad.std_error,
            0.0,
            hint,
        )?;
        let name = fit.dof.name();
        notes[0] += &format!(" {name} {};", fit.show(MASS, &fit.m_eff, rigid));
        notes[1] += &format!(" {name} {};", fit.show(LINEAR, &fit.d_lin, 0.0));
        notes[2] += &format!(" {name} {};", fit.show(QUADRATIC, &fit.d_quad, 0.0));
    }
    let [n0, n1, n2] = notes;
    Ok([(added, n0), (lin, n1), (quad, n2)])
}

/// `x` to 4 significant digits, trailing zeros dropped (the standard errors are wider).
fn significant(x: f64) -> String {
    if x == 0.0 || !x.is_finite() {
        return format!("{x}");
    }
    let decimals = (3 - x.abs().log10().floor() as i32).max(0) as usize;
    let s = format!("{x:.decimals$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// `base` (the text of the configuration `vehicle` was loaded from) with `[vehicle]`'s
/// added_mass, damping_linear and damping_quadratic replaced by the fitted values of `fits`
/// (the other DOFs keep the base values). `source` names the log in the comments.
pub fn write_identified(
    base: &str,
    vehicle: &Vehicle,
    fits: &[DofFit],
    source: &str,
) -> Result<String, WriteError> {
    let values = identified(vehicle, fits)?;
    let lines: Vec<&str> = base.lines().collect();
    let header = lines
        .iter()
        .position(|l| l.split('#').next().map(str::trim) == Some("[vehicle]"))
        .ok_or(WriteError::NoVehicleTable)?;
    let end = lines[header + 1..]
        .iter()
        .position(|l| l.trim_start().starts_with('['))
        .map_or(lines.len(), |p| header + 1 + p);
    let render = |k: usize| {
        let (v, note) = &values[k];
        let list: Vec<String> = v.iter().map(|&x| significant(x)).collect();
        format!(
            "# identified from {source} (value +- standard error):{}\n{} = [{}]",
            note.trim_end_matches(';'),
            KEYS[k],
            list.join(", ")
        )
    };
    let mut out: Vec<String> = Vec::with_capacity(lines.len() + 6);
    let mut written = [false; 3];
    let mut i = 0;
    while i < lines.len() {
        let key = lines[i].split('=').next().map(str::trim);
        let k = (i > header && i < end)
            .then(|| KEYS.iter().position(|k| Some(*k) == key))
            .flatten();
        if let Some(k) = k {
            out.push(render(k));
            written[k] = true;
            // An array written over several lines ends at its closing bracket.
            while !lines[i].contains(']') && i + 1 < end {
                i += 1;
            }
        } else {
            out.push(lines[i].to_string());
        }
        i += 1;
        if i == end {
            for k in (0..3).filter(|k| !written[*k]) {
                out.push(render(k));
            }
        }
    }
    let mut text = out.join("\n");
    text.push('\n');
    Ok(text)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{Config, Dof};
    use crate::identify::Estimate;

    fn fit(dof: Dof, m_eff: f64, d_lin: f64, d_quad: f64) -> DofFit {
        let e = |value| Estimate {
            value,
            std_error: 0.01 * value.abs().max(1.0),
        };
        DofFit {
            dof,
            m_eff: e(m_eff),
            d_lin: e(d_lin),
            d_quad: e(d_quad),
            bias: e(0.0),
            held: Vec::new(),
            heldout_r2: 0.99,
            train_r2: 0.99,
            condition_number: 10.0,
            train_windows: 50,
            validation_samples: 500,
        }
    }

    const BASE: &str = include_str!("../../config/bluerov2-heavy.toml");

    fn load(text: &str) -> Config {
        Config::from_toml_str(text, "identified.toml").expect("the written configuration loads")
    }

    #[test]
    fn values_are_written_to_four_significant_digits() {
        let cases = [
            (0.19798930411435625, "0.198"),
            (49.885032557895116, "49.89"),
            (1.4, "1.4"),
            (1298.4, "1298"),
            (-0.0042, "-0.0042"),
            (0.0, "0"),
        ];
        for (x, want) in cases {
            assert_eq!(significant(x), want, "{x}");
        }
    }

    #[test]
    fn fitted_dofs_are_written_the_rest_of_the_file_kept() {
        let base = load(BASE);
        let v = &base.vehicle;
        let rigid_x = v.m_rb()[(0, 0)];
        let fits = [
            fit(Dof::X, rigid_x + 5.0, 12.0, 150.0),
            fit(Dof::Yaw, v.m_rb()[(5, 5)] + 0.3, 0.5, 1.4),
        ];
        let text = write_identified(BASE, v, &fits, "run.tlog").expect("written");
        let out = load(&text);
        let o = &out.vehicle;
        assert!((o.added_mass[0] - 5.0).abs() < 1e-9 && (o.added_mass[5] - 0.3).abs() < 1e-9);
        assert_eq!((o.damping_linear[0], o.damping_quadratic[0]), (12.0, 150.0));
        assert_eq!((o.damping_linear[5], o.damping_quadratic[5]), (0.5, 1.4));
        // Unfitted DOFs and every other key as in the base.
        for i in 1..5 {
            assert_eq!(o.added_mass[i], v.added_mass[i]);
            assert_eq!(o.damping_linear[i], v.damping_linear[i]);
            assert_eq!(o.damping_quadratic[i], v.damping_quadratic[i]);
        }
        assert_eq!(o.mass_kg, v.mass_kg);
        assert_eq!(out.controller.dofs, base.controller.dofs);
        assert_eq!(text.matches("# identified from run.tlog").count(), 3);
        assert_eq!(text.lines().count(), BASE.lines().count() + 3);
    }

    #[test]
    fn a_mass_clearly_below_the_rigid_body_is_refused() {
        let v = &load(BASE).vehicle;
        // Within two standard errors below: written as no added mass.
        let near = fit(Dof::X, v.m_rb()[(0, 0)] - 0.1, 1.0, 1.0);
        let text = write_identified(BASE, v, &[near], "a").expect("near");
        assert_eq!(load(&text).vehicle.added_mass[0], 0.0);
        let far = fit(Dof::X, 0.5 * v.m_rb()[(0, 0)], 1.0, 1.0);
        let err = write_identified(BASE, v, &[far], "a").expect_err("far below");
        assert!(
            matches!(err, WriteError::BelowFloor { dof: "x", .. }),
            "{err}"
        );
        assert!(err.to_string().contains("mass_kg"), "{err}");
    }
}
