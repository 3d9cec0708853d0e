//! `holdfast scenario`: the command line of the scenario runner and the evidence set.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Subcommand};

use crate::scenario::{self, Gains, Kind};

#[derive(Args, Debug)]
pub struct ScenarioArgs {
    #[command(subcommand)]
    pub command: ScenarioCommand,
}

#[derive(Subcommand, Debug)]
pub enum ScenarioCommand {
    /// One run: prints its figures; --csv writes truth, measurement, estimate, setpoint and
    /// thrust per sensor period.
    Run(RunArgs),
    /// Everything docs/results.md shows: Monte Carlo per scenario and law, the model-mismatch
    /// sweeps (noise only and in the sec. 4.2 current), the current sweep, the head-current
    /// (Munk moment) sweep against the yaw gain, the figures (PNG and SVG), the benchmark
    /// figures, and the tables (written to OUT/tables.md and spliced into --results between
    /// its markers).
    Evidence(super::EvidenceArgs),
}

#[derive(Args, Debug)]
pub struct RunArgs {
    /// sec41 (step with noise, no current) or sec42 (hold in a 0.5 m/s current at 45 deg).
    pub name: String,
    /// pid | lqg | ilqg.
    #[arg(long, default_value = "ilqg")]
    pub controller: String,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Overrides the scenario's duration, s.
    #[arg(long)]
    pub duration: Option<f64>,
    /// Current speed m/s (overrides the scenario's).
    #[arg(long)]
    pub current_speed: Option<f64>,
    /// Current direction, deg toward, clockwise from north.
    #[arg(long)]
    pub current_dir: Option<f64>,
    /// `[sitl.truth]` mass (and added mass) scale.
    #[arg(long, default_value_t = 1.0)]
    pub mass_scale: f64,
    /// `[sitl.truth]` damping scale.
    #[arg(long, default_value_t = 1.0)]
    pub damping_scale: f64,
    /// No disturbance, no sensor noise.
    #[arg(long)]
    pub calm: bool,
    /// The gains: `scheduled` (as the daemon: still water, then re-designed on the estimated
    /// current by `[schedule]`), `still-water` (the schedule off), or `at-current` (designed
    /// once at the scenario's true current and the setpoint heading, the schedule off).
    #[arg(long, default_value = "scheduled", value_parser = ["scheduled", "still-water", "at-current"])]
    pub gains: String,
    /// Write the trace here as CSV.
    #[arg(long, value_name = "FILE")]
    pub csv: Option<PathBuf>,
    /// Vehicle and controller configuration. Default: the built-in paper AUV.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// The simulated vehicle's configuration (its [vehicle] and [sitl]; the thrusters must
    /// match --config's), when it is not --config's: e.g. an identified --config flown
    /// against the vehicle it was identified from.
    #[arg(long, value_name = "FILE")]
    pub vehicle_config: Option<PathBuf>,
}

pub fn main(args: ScenarioArgs) -> ExitCode {
    let r = match args.command {
        ScenarioCommand::Run(a) => run(a),
        ScenarioCommand::Evidence(a) => super::evidence(a),
    };
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("holdfast scenario: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn run(a: RunArgs) -> anyhow::Result<()> {
    let config = crate::config::Config::load(a.config.as_deref())?;
    let kind = Kind::parse(&a.name)
        .ok_or_else(|| anyhow::anyhow!("unknown scenario `{}` (sec41, sec42)", a.name))?;
    let mode = scenario::parse_mode(&a.controller)
        .ok_or_else(|| anyhow::anyhow!("unknown controller `{}` (pid, lqg, ilqg)", a.controller))?;
    let mut s = kind.scenario(mode, a.seed);
    if let Some(d) = a.duration {
        s.steady_from_s = s.steady_from_s.min(d * 0.5);
        s.duration_s = d;
    }
    if let Some(v) = a.current_speed {
        s.current.0 = v;
    }
    if let Some(v) = a.current_dir {
        s.current.1 = v;
    }
    s.mass_scale = a.mass_scale;
    s.damping_scale = a.damping_scale;
    s.calm = a.calm;
    s.gains = match a.gains.as_str() {
        "still-water" => Gains::StillWater,
        "at-current" => Gains::At(s.true_operating_point()),
        _ => Gains::Scheduled,
    };
    let vehicle = match &a.vehicle_config {
        Some(p) => Some(crate::config::Config::load(Some(p))?),
        None => None,
    };
    if let Some(v) = &vehicle
        && v.vehicle.thrusters.len() != config.vehicle.thrusters.len()
    {
        anyhow::bail!(
            "--vehicle-config {}: {} thrusters, --config has {}",
            v.source,
            v.vehicle.thrusters.len(),
            config.vehicle.thrusters.len()
        );
    }
    let trace = scenario::run_against(&config, vehicle.as_ref(), &s)?;
    if let Some(p) = &a.csv {
        std::fs::write(p, scenario::csv(&trace))
            .map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
    }
    let m = scenario::metrics(&trace);
    println!(
        "{} seed {}: offset {:.4} m, RMS radial {:.4} m, RMS heading {:.4} rad, settling {}, \
         overshoot {}, peak {:.0} N / {:.0} N m, RMS {:.1} N / {:.1} N m, impulse {:.0} N s / {:.0} N m s, \
         est RMS {:.4} m / {:.4} rad, saturated {:.1} %, wall {:.3} s",
        s.tag(),
        s.seed,
        m.offset_m(),
        m.rms_radial_m,
        m.rms_heading_rad,
        m.settling_s.map_or("never".into(), |t| format!("{t:.1} s")),
        m.overshoot_pct.map_or("-".into(), |p| format!("{p:.1} %")),
        m.peak_force_n,
        m.peak_moment_nm,
        m.rms_force_n,
        m.rms_moment_nm,
        m.impulse_force_ns,
        m.impulse_moment_nms,
        m.rms_estimate_m,
        m.rms_estimate_heading_rad,
        100.0 * m.saturated_fraction,
        trace.wall_s
    );
    Ok(())
}
