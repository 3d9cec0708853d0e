//! `holdfast identify --tlog FILE`: the vehicle model fitted from a recorded run, written into
//! a copy of the base configuration. Reads and writes files; the fit itself is [`crate::identify`].

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::Args;

use crate::config::{Config, Dof};
use crate::identify::{self, DofFit, FitOptions, IdentifyError};
use crate::link::{convert, tlog};

#[derive(Args, Debug)]
pub struct IdentifyArgs {
    /// The recorded run: a telemetry log holding the vehicle link (ODOMETRY in,
    /// SET_ACTUATOR_CONTROL_TARGET out), e.g. one `holdfast run --tlog FILE` wrote.
    #[arg(long, value_name = "FILE")]
    pub tlog: PathBuf,
    /// The configuration the run was flown with: its thrusters turn the commands into forces,
    /// its mass and inertia are the rigid body the added mass is measured against.
    #[arg(long, value_name = "FILE")]
    pub config: PathBuf,
    /// Write the base configuration with the identified added mass and damping here (checked
    /// by loading it). Without it the fit is only printed.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// Replace --out if it exists.
    #[arg(long)]
    pub force: bool,
    /// The DOFs to fit, comma-separated (x, y, z, roll, pitch, yaw). Default: the config's
    /// controlled DOFs.
    #[arg(long, value_name = "LIST", value_delimiter = ',')]
    pub dofs: Vec<String>,
}

/// Runs the command; messages go to stdout (the fit) and stderr (errors, exit 2).
pub fn main(args: IdentifyArgs) -> ExitCode {
    match identify_log(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("holdfast identify: {e}");
            ExitCode::from(2)
        }
    }
}

fn parse_dofs(names: &[String], config: &Config) -> Result<Vec<Dof>, String> {
    if names.is_empty() {
        return Ok(config.controller.dofs.clone());
    }
    names
        .iter()
        .map(|n| {
            Dof::ALL
                .into_iter()
                .find(|d| d.name() == n.trim())
                .ok_or_else(|| {
                    format!("--dofs: unknown DOF {n:?} (expected x, y, z, roll, pitch or yaw)")
                })
        })
        .collect()
}

fn identify_log(args: &IdentifyArgs) -> Result<(), String> {
    let config = Config::load(Some(&args.config)).map_err(|e| e.to_string())?;
    let base = std::fs::read_to_string(&args.config)
        .map_err(|e| format!("{}: {e}", args.config.display()))?;
    let dofs = parse_dofs(&args.dofs, &config)?;
    if let Some(out) = args.out.as_ref().filter(|o| o.exists() && !args.force) {
        return Err(format!(
            "{}: exists; give another --out or --force to replace it",
            out.display()
        ));
    }
    let log = args.tlog.display().to_string();
    let bytes = std::fs::read(&args.tlog).map_err(|e| format!("{log}: {e}"))?;
    let read = tlog::read(&bytes).map_err(|e| format!("{log}: {e}"))?;
    let record = convert::record_from_frames(read.entries.iter().map(|(_, f)| *f));
    println!(
        "{log}: {} frames{}, {} odometry samples, {} thruster commands ({} odometry refused, {} undecodable)",
        read.entries.len(),
        if read.cut_short {
            " (last entry cut short)"
        } else {
            ""
        },
        record.odometry_count(),
        record.command_count(),
        record.refused_odometry,
        record.undecodable,
    );
    if record.odometry_count() == 0 {
        return Err(format!(
            "{log}: no ODOMETRY from the vehicle; record the vehicle link (holdfast run --tlog FILE)"
        ));
    }
    if record.command_count() == 0 {
        return Err(if record.manual_control > 0 {
            format!(
                "{log}: the thrust went out as MANUAL_CONTROL (the ArduSub backend); \
                 identifying through ArduSub's stick map is not supported yet"
            )
        } else {
            format!("{log}: no SET_ACTUATOR_CONTROL_TARGET: the log holds no thrust to fit against")
        });
    }
    let options = FitOptions::default();
    let results: Vec<(Dof, Result<DofFit, IdentifyError>)> = dofs
        .iter()
        .map(|&d| {
            let samples = identify::samples(&record, &config.vehicle, d);
            (d, identify::fit_dof(d, &samples, &options))
        })
        .collect();
    print!("{}", table(&config, &results));
    let failed: Vec<String> = results
        .iter()
        .filter_map(|(_, r)| r.as_ref().err().map(|e| format!("  {e}")))
        .collect();
    if !failed.is_empty() {
        return Err(format!(
            "not identified, nothing written:\n{}",
            failed.join("\n")
        ));
    }
    let fits: Vec<DofFit> = results.into_iter().filter_map(|(_, r)| r.ok()).collect();
    let Some(out) = &args.out else {
        return Ok(());
    };
    let text = identify::write_identified(&base, &config.vehicle, &fits, &log)
        .map_err(|e| format!("nothing written: {e}"))?;
    let identified = write_checked(out, &text)?;
    println!("wrote {}", out.display());
    match crate::design::for_config(&identified) {
        Ok(design) => print!("{}", crate::report::text(&identified, &design)),
        Err(e) => {
            return Err(format!(
                "{}: written, but the identified model gives no design: {e}",
                out.display()
            ));
        }
    }
    Ok(())
}

/// Checks that `text` loads as a configuration, then writes it to `out` atomically: a file
/// that would not load is never written.
fn write_checked(out: &Path, text: &str) -> Result<Config, String> {
    let source = out.display().to_string();
    let config = Config::from_toml_str(text, &source)
        .map_err(|e| format!("the identified configuration does not load, nothing written: {e}"))?;
    crate::state::write_atomic(out, text.as_bytes()).map_err(|e| e.to_string())?;
    Ok(config)
}

/// The fit per DOF against the base configuration's values.
fn table(config: &Config, results: &[(Dof, Result<DofFit, IdentifyError>)]) -> String {
    let v = &config.vehicle;
    let m_rb = v.m_rb();
    let mut s = String::from(
        "dof   | added mass: fitted +- s.e. (base) | linear damping | quadratic damping | bias | R^2 held-out | cond\n",
    );
    for (dof, r) in results {
        let i = dof.index();
        match r {
            Ok(f) => {
                s += &format!(
                    "{:<5} | {:.4} +- {:.4} ({:.4}) | {:.4} +- {:.4} ({:.4}) | {:.4} +- {:.4} ({:.4}) | {:.3} +- {:.3} | {:.3} | {:.0}\n",
                    dof.name(),
                    f.m_eff.value - m_rb[(i, i)],
                    f.m_eff.std_error,
                    v.added_mass[i],
                    f.d_lin.value,
                    f.d_lin.std_error,
                    v.damping_linear[i],
                    f.d_quad.value,
                    f.d_quad.std_error,
                    v.damping_quadratic[i],
                    f.bias.value,
                    f.bias.std_error,
                    f.heldout_r2,
                    f.condition_number,
                )
            }
            Err(_) => s += &format!("{:<5} | not identified (below)\n", dof.name()),
        }
    }
    s
}
