//! `holdfast design` output: the readable report a control engineer wants (gains per DOF,
//! poles with damping ratio and time constant, predicted RMS against the filter floor, and
//! a 1 m / 1 rad step against the thrust limits). `--json` is serde on [`Design`] itself.

use std::fmt::Write as _;

use nalgebra::DVector;

use crate::allocation::Allocator;
use crate::config::{Config, Dof};
use crate::design::{Design, step_response};

/// Duration of the simulated step used for the peak-thrust and settling figures, s.
const STEP_DURATION_S: f64 = 120.0;

fn unit_force(d: Dof) -> &'static str {
    if d.is_angular() { "N m" } else { "N" }
}

/// Damping ratio and time constant of a continuous pole s = re + j im.
fn zeta_tau(re: f64, im: f64) -> (f64, f64) {
    let w = (re * re + im * im).sqrt();
    let zeta = if w > 0.0 { -re / w } else { f64::NAN };
    let tau = if re < 0.0 { -1.0 / re } else { f64::INFINITY };
    (zeta, tau)
}

fn poles_block(out: &mut String, title: &str, poles: &[[f64; 2]], discrete_dt: Option<f64>) {
    let _ = writeln!(out, "  {title}:");
    for p in poles {
        // A discrete pole z maps to the continuous equivalent s = ln(z) / dt.
        let (re, im) = match discrete_dt {
            Some(dt) => {
                let r = (p[0] * p[0] + p[1] * p[1]).sqrt();
                (r.ln() / dt, p[1].atan2(p[0]) / dt)
            }
            None => (p[0], p[1]),
        };
        let (zeta, tau) = zeta_tau(re, im);
        let pole = match discrete_dt {
            Some(_) => format!(
                "z = {:+.6} {:+.6}j  (|z| {:.6})",
                p[0],
                p[1],
                p[0].hypot(p[1])
            ),
            None => format!("s = {:+.4} {:+.4}j", p[0], p[1]),
        };
        let _ = writeln!(out, "    {pole:<44} zeta {zeta:5.3}  tau {tau:7.2} s");
    }
}

/// The human-readable design report.
/// The plant section of a design at an operating point: where, D and K in full (coupled),
/// and the steady force.
fn operating_point_plant(
    out: &mut String,
    dofs: &[crate::config::Dof],
    design: &Design,
    op: &crate::design::OperatingPoint,
) {
    let _ = writeln!(
        out,
        "Operating point: current {:.3} m/s toward {:.1} deg (NED), heading {:.1} deg",
        op.current_speed_mps,
        op.current_toward_rad.to_degrees(),
        op.heading_rad.to_degrees()
    );
    let _ = writeln!(
        out,
        "Plant linearized there (docs/theory.md, Design at the operating point): \
         M nu_dot = (tau - tau_op) - D nu - K (eta - eta_op)"
    );
    for (i, d) in dofs.iter().enumerate() {
        let row = |m: &nalgebra::DMatrix<f64>| {
            m.row(i)
                .iter()
                .map(|v| format!("{v:>10.3}"))
                .collect::<Vec<_>>()
                .join(" ")
        };
        let _ = writeln!(
            out,
            "  {:<4} M {:>10.3}   D [{}]   K [{}]   tau_op {:>9.3}",
            d.name(),
            design.plant.m[(i, i)],
            row(&design.plant.d),
            row(&design.plant.k),
            design.plant.tau_op[i]
        );
    }
}

pub fn text(config: &Config, design: &Design) -> String {
    let dofs = &config.controller.dofs;
    let n = dofs.len();
    let mut out = String::new();
    let names: Vec<&str> = dofs.iter().map(|d| d.name()).collect();
    let _ = writeln!(
        out,
        "holdfast design: {} ({})",
        config.vehicle.name, config.source
    );
    let _ = writeln!(
        out,
        "  controlled DOFs {:?}, dt {} s ({} Hz), law u = {}-K [x - x_ref; e], e = int(setpoint - y)",
        names,
        design.dt_s,
        config.controller.rate_hz,
        if design.operating_point.is_some() {
            "tau_op "
        } else {
            ""
        }
    );
    let _ = writeln!(out);
    match &design.operating_point {
        None => {
            let _ = writeln!(
                out,
                "Plant (paper eq. 3-4): M = rigid body + added mass, D = linear damping"
            );
            for (i, d) in dofs.iter().enumerate() {
                let _ = writeln!(
                    out,
                    "  {:<4} M {:>12.4}   D {:>10.4}",
                    d.name(),
                    design.plant.m[(i, i)],
                    design.plant.d[(i, i)]
                );
            }
        }
        Some(op) => operating_point_plant(&mut out, dofs, design, op),
    }
    let _ = writeln!(out);
    let _ = writeln!(
        out,
        "Gains per DOF (diagonal terms; K columns: position, velocity, integral):"
    );
    let _ = writeln!(
        out,
        "  {:<4} {:>12} {:>12} {:>12} | {:>12} {:>12} {:>12} | {:>10} {:>10}",
        "dof", "Kp cont", "Kd cont", "Ki cont", "Kp disc", "Kd disc", "Ki disc", "Kp LQG", "Kd LQG"
    );
    let kc = &design.continuous.k;
    let kd = &design.discrete.k;
    let k0 = &design.extra.k_plain_discrete;
    for (i, d) in dofs.iter().enumerate() {
        let _ = writeln!(
            out,
            "  {:<4} {:>12.4} {:>12.4} {:>12.4} | {:>12.4} {:>12.4} {:>12.4} | {:>10.4} {:>10.4}",
            d.name(),
            kc[(i, i)],
            kc[(i, n + i)],
            kc[(i, 2 * n + i)],
            kd[(i, i)],
            kd[(i, n + i)],
            kd[(i, 2 * n + i)],
            k0[(i, i)],
            k0[(i, n + i)],
        );
    }
    let mut off = 0.0f64;
    for i in 0..n {
        for j in 0..3 * n {
            if j % n != i {
                off = off.max(kd[(i, j)].abs());
            }
        }
    }
    let _ = writeln!(out, "  largest off-diagonal |K| (discrete): {off:.3e}");
    let _ = writeln!(
        out,
        "  units: Kp N/m or N m/rad, Kd N s/m or N m s/rad, Ki N/(m s) or N m/(rad s); Ki < 0 because e = int(setpoint - y)"
    );
    let _ = writeln!(out);
    let _ = writeln!(
        out,
        "Kalman filter (paper eq. 9-11; discrete measurement-update gain x+ = x- + L (y - C x-)):"
    );
    for (i, d) in dofs.iter().enumerate() {
        let _ = writeln!(
            out,
            "  {:<4} L cont pos {:>9.5} vel {:>9.5} | L disc pos {:>9.6} vel {:>9.6}",
            d.name(),
            design.continuous.l[(i, i)],
            design.continuous.l[(n + i, i)],
            design.discrete.l[(i, i)],
            design.discrete.l[(n + i, i)],
        );
    }
    let _ = writeln!(out);
    let _ = writeln!(out, "Poles:");
    poles_block(
        &mut out,
        "regulator, continuous",
        &design.continuous.poles_regulator,
        None,
    );
    poles_block(
        &mut out,
        "estimator, continuous",
        &design.continuous.poles_estimator,
        None,
    );
    poles_block(
        &mut out,
        "regulator, discrete (zeta, tau of ln(z)/dt)",
        &design.discrete.poles_regulator,
        Some(design.dt_s),
    );
    poles_block(
        &mut out,
        "estimator, discrete",
        &design.discrete.poles_estimator,
        Some(design.dt_s),
    );
    let _ = writeln!(out);
    let _ = writeln!(
        out,
        "Predicted stationary RMS error (discrete loop: plant + filter + integrator, Lyapunov):"
    );
    let fmt = |v: Option<f64>, unit: &str| v.map_or("-".to_string(), |x| format!("{x:.5} {unit}"));
    let rows = [
        ("integral LQG", &design.extra.predicted_detail),
        ("plain LQG", &design.extra.predicted_plain_lqg),
        ("filter floor", &design.extra.floor_apriori),
    ];
    let _ = writeln!(
        out,
        "  {:<14} {:>16} {:>16} {:>16}",
        "", "position", "heading", "depth"
    );
    for (label, r) in rows {
        let _ = writeln!(
            out,
            "  {:<14} {:>16} {:>16} {:>16}",
            label,
            fmt(r.rms_position_m, "m"),
            fmt(r.rms_heading_rad, "rad"),
            fmt(r.rms_depth_m, "m")
        );
    }
    let _ = writeln!(
        out,
        "  the floor is the a-priori filter error: no causal controller using these measurements does better"
    );
    let _ = writeln!(out);
    step_section(&mut out, config, design);
    out
}

fn step_section(out: &mut String, config: &Config, design: &Design) {
    let dofs = &config.controller.dofs;
    let n = dofs.len();
    let _ = writeln!(
        out,
        "Step of 1 m / 1 rad, raw law without the reference model (discrete, exact state):"
    );
    let allocator = Allocator::new(&config.vehicle, dofs);
    for (i, d) in dofs.iter().enumerate() {
        let m = match step_response(design, i, 1.0, STEP_DURATION_S) {
            Ok(m) => m,
            Err(e) => {
                let _ = writeln!(out, "  {:<4} step failed: {e}", d.name());
                continue;
            }
        };
        let peak = m.peak_abs_tau[i];
        let limit = config.controller.tau_max[i];
        let mut line = format!(
            "  {:<4} peak {:>9.2} {:<3} = {:>5.1} % of tau_max {:>7.1} | overshoot {:>5.1} % | settles (2 %) {:>6.1} s",
            d.name(),
            peak,
            unit_force(*d),
            100.0 * peak / limit,
            limit,
            100.0 * m.overshoot_frac,
            m.settling_2pct_s
        );
        if let Ok(a) = &allocator {
            let mut tau = DVector::zeros(n);
            tau[i] = peak;
            let alloc = a.allocate(&tau);
            let worst = alloc.commands.iter().fold(0.0f64, |w, c| w.max(c.abs()));
            let _ = write!(
                line,
                " | worst thruster {:>5.1} %{}",
                100.0 * worst,
                if alloc.scale < 1.0 { " SATURATED" } else { "" }
            );
        }
        let _ = writeln!(out, "{line}");
    }
    if let Err(e) = allocator {
        let _ = writeln!(out, "  (thruster check unavailable: {e})");
    }
    let _ = writeln!(
        out,
        "  the daemon runs a rate- and acceleration-limited reference model in front of this law, so a step neither saturates nor overshoots"
    );
}
