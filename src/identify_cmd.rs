//! `holdfast identify --tlog FILE | --vehicle URL`: the vehicle model fitted from a recorded
//! run, or from a run it flies itself (the daemon with an excitation, [`crate::identify::excite`]),
//! written into a copy of the base configuration. The fit itself is [`crate::identify`].

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::Args;

use crate::config::{Config, Dof};
use crate::daemon::core::ExcitationOutcome;
use crate::daemon::vehicle::Backend;
use crate::identify::excite::{Excitation, ExcitePlan, Window};
use crate::identify::{self, DofFit, FitOptions, IdentifyError};
use crate::link::{convert, tlog};

#[derive(Args, Debug)]
#[command(group(clap::ArgGroup::new("source").required(true).args(["tlog", "vehicle"])))]
pub struct IdentifyArgs {
    /// Fit from a recorded run: a telemetry log holding the vehicle link (ODOMETRY in,
    /// SET_ACTUATOR_CONTROL_TARGET out), e.g. one `holdfast run --tlog FILE` wrote, or an
    /// ArduSub vehicle's (LOCAL_POSITION_NED + ATTITUDE in, MANUAL_CONTROL out: the sticks
    /// become thrust through the config's [ardusub] mixer and gains).
    #[arg(long, value_name = "FILE")]
    pub tlog: Option<PathBuf>,
    /// Fly the vehicle at URL (with --backend, as `holdfast run`: e.g. udpin:127.0.0.1:14560
    /// for holdfast-sitl, tcp:127.0.0.1:5760 for ArduSub SITL) and excite it: the command is the operator's consent, so it arms the
    /// vehicle itself, holds the start with the base design, excites one DOF at a time (a
    /// relay on the DOF's offset, inside --box, at most --max-thrust), stops (zero thrust)
    /// and fits each DOF on its own part of the run.
    /// A disarm or mode change from a --gcs, leaving the box, saturated thrusters or lost
    /// odometry stops the excitation at once; the vehicle holds for the settle time, then
    /// the command exits 2 and writes nothing.
    #[arg(long, value_name = "URL")]
    pub vehicle: Option<String>,
    /// With --vehicle: what flies it, as `holdfast run --backend` (`ardusub` needs the
    /// config's [ardusub] section).
    #[arg(long, value_enum, default_value_t = Backend::Holdfast)]
    pub backend: Backend,
    /// The configuration to fly and fit against: its design holds the DOFs not excited, its
    /// thrusters turn the commands into forces, its mass and inertia are the rigid body the
    /// added mass is measured against.
    #[arg(long, value_name = "FILE")]
    pub config: PathBuf,
    /// Write the base configuration with the identified added mass and damping here (checked
    /// by loading it). Without it the fit is only printed.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// Replace --out (and --record) if they exist.
    #[arg(long)]
    pub force: bool,
    /// The DOFs to fit (and, with --vehicle, to excite in this order), comma-separated
    /// (x, y, z, roll, pitch, yaw). Default: the config's controlled DOFs.
    #[arg(long, value_name = "LIST", value_delimiter = ',')]
    pub dofs: Vec<String>,
    /// With --vehicle: half-width of the safety box around the start, m, in each NED axis
    /// (the relay turns at half of it). At least 0.5.
    #[arg(long = "box", value_name = "M", default_value_t = 2.0)]
    pub box_m: f64,
    /// With --vehicle: the excitation force cap, as a fraction of the DOF's
    /// `controller.tau_max`, in (0, 1].
    #[arg(long, value_name = "FRACTION", default_value_t = 0.5)]
    pub max_thrust: f64,
    /// With --vehicle: the depth to excite at, m (NED z of the vehicle's position, down
    /// positive; ArduSub's is its depth). The base design takes the vehicle there after
    /// arming, then holds and excites there: heave cannot be excited against the surface.
    /// Needs z among the controlled DOFs. Default: where it armed.
    #[arg(long, value_name = "M")]
    pub depth: Option<f64>,
    /// With --vehicle: how long each DOF is excited, s (at least 20).
    #[arg(long, value_name = "S", default_value_t = 120.0)]
    pub excite_s: f64,
    /// With --vehicle: ground station links watching the run (as `holdfast run --gcs`); a
    /// disarm or mode change from one stops it.
    #[arg(long, value_name = "URL")]
    pub gcs: Vec<String>,
    /// With --vehicle: the run's telemetry log (every frame). Default: --out with the
    /// extension .tlog, else holdfast-identify.tlog.
    #[arg(long, value_name = "FILE")]
    pub record: Option<PathBuf>,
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
    let dofs = parse_dofs(&args.dofs, &config)?;
    refuse_existing(args.out.as_ref(), args.force)?;
    let (log, windows) = match (&args.tlog, &args.vehicle) {
        (Some(tlog), _) => (tlog.clone(), None),
        (None, Some(url)) => {
            let (record, windows) = excite_vehicle(args, &config, &dofs, url)?;
            (record, Some(windows))
        }
        (None, None) => return Err("give --tlog FILE or --vehicle URL".to_string()),
    };
    fit_and_write(args, &config, &dofs, &log, windows.as_deref())
}

fn refuse_existing(path: Option<&PathBuf>, force: bool) -> Result<(), String> {
    match path {
        Some(p) if p.exists() && !force => Err(format!(
            "{}: exists; give another name or --force to replace it",
            p.display()
        )),
        _ => Ok(()),
    }
}

/// Flies the excitation; the log it wrote and the windows of the DOFs excited.
fn excite_vehicle(
    args: &IdentifyArgs,
    config: &Config,
    dofs: &[Dof],
    url: &str,
) -> Result<(PathBuf, Vec<Window>), String> {
    if !(args.box_m >= 0.5 && args.box_m.is_finite()) {
        return Err(format!(
            "--box {} m is too small: the relay turns at half of it; give at least 0.5 m",
            args.box_m
        ));
    }
    if !(args.max_thrust > 0.0 && args.max_thrust <= 1.0) {
        return Err(format!("--max-thrust {} is not in (0, 1]", args.max_thrust));
    }
    if !(args.excite_s >= 20.0 && args.excite_s.is_finite()) {
        return Err(format!(
            "--excite-s {} is too short: give at least 20 s per DOF",
            args.excite_s
        ));
    }
    let controlled = &config.controller.dofs;
    let mut tau_max = Vec::with_capacity(dofs.len());
    let mut m_eff = Vec::with_capacity(dofs.len());
    for d in dofs {
        let Some(i) = controlled.iter().position(|c| c == d) else {
            return Err(format!(
                "--dofs: {} is not controlled by {} (controller.dofs): the base design cannot hold it, so it is not excited",
                d.name(),
                args.config.display()
            ));
        };
        tau_max.push(config.controller.tau_max[i]);
        m_eff.push(
            config.vehicle.m_rb()[(d.index(), d.index())] + config.vehicle.added_mass[d.index()],
        );
    }
    let record = args.record.clone().unwrap_or_else(|| match &args.out {
        Some(out) => out.with_extension("tlog"),
        None => PathBuf::from("holdfast-identify.tlog"),
    });
    refuse_existing(Some(&record), args.force)?;
    let mut plan = ExcitePlan::new(dofs.to_vec(), args.box_m, args.max_thrust);
    plan.excite_s = args.excite_s;
    plan.held = config.controller.dofs.clone();
    if let Some(depth_m) = args.depth {
        if !depth_m.is_finite() {
            return Err(format!("--depth {depth_m} is not a depth"));
        }
        if !controlled.contains(&Dof::Z) {
            return Err(format!(
                "--depth: {} does not control z (controller.dofs), so it cannot go to a depth",
                args.config.display()
            ));
        }
        plan.start_depth_m = Some(depth_m);
    }
    let state_dir = std::env::temp_dir().join(format!("holdfast-identify-{}", std::process::id()));
    let options = crate::daemon::Options {
        gcs: args.gcs.clone(),
        vehicle: url.to_string(),
        backend: args.backend,
        state_dir: Some(state_dir.clone()),
        signing_key: None,
        tlog: Some(record.clone()),
        excitation: Some(Excitation::new(plan, tau_max, m_eff)),
        tlog_vehicle_only: true,
    };
    println!(
        "identify: flying {} at {url}: {} DOF(s), {:.0} s each, box {:.1} m, thrust cap {:.0} %; log {}",
        args.config.display(),
        dofs.len(),
        args.excite_s,
        args.box_m,
        100.0 * args.max_thrust,
        record.display()
    );
    let ran = crate::daemon::run_until_end(config.clone(), options);
    let _ = std::fs::remove_dir_all(&state_dir);
    let outcome = ran.map_err(|e| format!("{e:#}"))?;
    let log = record.display();
    match outcome {
        None => Err(format!(
            "interrupted, nothing written; the run's log is {log}"
        )),
        Some(ExcitationOutcome {
            aborted: Some(why), ..
        }) => Err(format!(
            "excitation stopped: {why}; nothing written. The run's log is {log} \
             (holdfast identify --tlog {log} fits what it holds)"
        )),
        Some(o) => Ok((record, o.windows)),
    }
}

/// Fits each DOF from the log (only inside its excitation window and the settle after it,
/// when `windows` are given), prints the table and writes --out.
fn fit_and_write(
    args: &IdentifyArgs,
    config: &Config,
    dofs: &[Dof],
    path: &Path,
    windows: Option<&[Window]>,
) -> Result<(), String> {
    let base = std::fs::read_to_string(&args.config)
        .map_err(|e| format!("{}: {e}", args.config.display()))?;
    let log = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| format!("{log}: {e}"))?;
    let read = tlog::read(&bytes).map_err(|e| format!("{log}: {e}"))?;
    let sticks = match &config.ardusub {
        Some(a) => Some(
            convert::ardusub::StickMap::new(a)
                .map_err(|e| format!("{}: {e}", args.config.display()))?,
        ),
        None => None,
    };
    let record = convert::record_from_frames(read.entries.iter().map(|(_, f)| *f), sticks.as_ref());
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
            "{log}: no odometry from the vehicle (ODOMETRY, or ArduSub's LOCAL_POSITION_NED + ATTITUDE); record the vehicle link (holdfast run --tlog FILE)"
        ));
    }
    if record.split_odometry > 0 && record.holdfast_telemetry {
        return Err(format!(
            "{log}: holds holdfast's own telemetry next to ArduSub's, both as system 1, so its \
             LOCAL_POSITION_NED and ATTITUDE cannot be told apart; record ArduSub's link alone \
             (holdfast identify --vehicle --backend ardusub does, as does a MAVProxy log of ArduSub)"
        ));
    }
    if record.command_count() == 0 {
        return Err(if record.manual_control > 0 {
            format!(
                "{log}: the thrust went out as MANUAL_CONTROL (an ArduSub vehicle); give a \
                 --config with the [ardusub] section it was flown with (ArduSub's mixer and \
                 stick gains turn the sticks into thrust)"
            )
        } else {
            format!("{log}: no SET_ACTUATOR_CONTROL_TARGET: the log holds no thrust to fit against")
        });
    }
    let m_rb = config.vehicle.m_rb();
    let results: Vec<(Dof, Result<DofFit, IdentifyError>)> = dofs
        .iter()
        .map(|&d| {
            let mut samples = identify::samples(&record, &config.vehicle, d);
            if let Some(w) = windows.and_then(|ws| ws.iter().find(|w| w.dof == d)) {
                samples.retain(|s| s.t_s >= w.start_s && s.t_s <= w.end_s);
            }
            let options = FitOptions {
                rigid_mass: Some(m_rb[(d.index(), d.index())]),
                ..FitOptions::default()
            };
            (d, identify::fit_dof(d, &samples, &options))
        })
        .collect();
    print!("{}", table(config, &results));
    let failed: Vec<String> = results
        .iter()
        .filter_map(|(_, r)| {
            r.as_ref().err().map(|e| match (e, windows) {
                // The run was flown here: its length is --excite-s.
                (IdentifyError::TooFewSamples { .. }, Some(_)) => {
                    format!("  {e} (give a longer --excite-s)")
                }
                _ => format!("  {e}"),
            })
        })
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
                    "{:<5} | {} ({:.4}) | {} ({:.4}) | {} ({:.4}) | {:.3} +- {:.3} | {:.3} | {:.0}\n",
                    dof.name(),
                    f.show(identify::MASS, &f.m_eff, m_rb[(i, i)]),
                    v.added_mass[i],
                    f.show(identify::LINEAR, &f.d_lin, 0.0),
                    v.damping_linear[i],
                    f.show(identify::QUADRATIC, &f.d_quad, 0.0),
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
