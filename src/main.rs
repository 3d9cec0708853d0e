//! `holdfast`: the autopilot daemon and its design report. Thin: parse the command line,
//! start logging, load the configuration, hand off to the library.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};
use holdfast::daemon::vehicle::Backend;

/// Integral LQG station-keeping autopilot for underwater vehicles, over MAVLink 2.
///
/// With no arguments it runs the daemon with the built-in configuration (the paper's AUV)
/// against the built-in simulated vehicle, and sends to a ground station at
/// udpout:127.0.0.1:14550, so QGroundControl or
/// `mavutil.mavlink_connection('udpin:0.0.0.0:14550')` connect with no settings.
/// Logs go to stderr; set RUST_LOG (e.g. RUST_LOG=holdfast=debug) for more.
#[derive(Parser, Debug)]
#[command(name = "holdfast", version, args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    run: RunArgs,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run the autopilot daemon (the default when no subcommand is given).
    Run(RunArgs),
    /// Print the controller design for a configuration: gains, poles, predicted RMS,
    /// the Kalman filter floor and a step check against the thrust limits.
    Design(DesignArgs),
    /// Run the paper's experiments headless (daemon core and simulator in one process, in
    /// lockstep): one run to CSV, or the whole evidence set (Monte Carlo, sweeps, figures,
    /// tables) that docs/results.md shows.
    Scenario(holdfast::evidence::cli::ScenarioArgs),
    /// Fit the vehicle's added mass and linear and quadratic damping per DOF, either by
    /// flying it (--vehicle URL: holdfast arms it, holds it with the base design and excites
    /// one DOF at a time inside a safety box) or from a recorded run (--tlog FILE, each DOF
    /// moved by force steps of several sizes, one at a time); print the fit with standard
    /// errors and held-out R^2, and write the base configuration with the identified values
    /// (--out), then its design. A station-keeping hold is refused: it does not excite.
    Identify(holdfast::identify_cmd::IdentifyArgs),
}

#[derive(Args, Debug, Clone, Default)]
struct RunArgs {
    /// Vehicle and controller configuration (TOML). Default: the built-in paper AUV
    /// (the same as config/default.toml).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// A ground-station link. Repeatable. Default: udpout:127.0.0.1:14550. One of:
    /// udpin:HOST:PORT (bind; answer every peer that sends),
    /// udpout:HOST:PORT (send there; accept replies),
    /// tcp:HOST:PORT (connect; reconnect when the peer goes away),
    /// tcpin:HOST:PORT (listen; accept up to 16 peers, send to all),
    /// serial:DEVICE:BAUD (e.g. serial:/dev/ttyUSB0:57600; reopened when it comes back).
    #[arg(long = "gcs", value_name = "URL")]
    gcs: Vec<String>,
    /// The vehicle: `sim` (built-in simulator, paced in real time) or a link URL where
    /// ODOMETRY arrives and SET_ACTUATOR_CONTROL_TARGET is sent, in any form --gcs takes
    /// (e.g. udpin:127.0.0.1:14560 for holdfast-sitl --autopilot udpout:127.0.0.1:14560, or
    /// tcpin:127.0.0.1:5760 for holdfast-sitl --autopilot tcp:127.0.0.1:5760). A tcp: peer
    /// that refuses at start-up, an absent serial device or a bad URL stops the start with
    /// exit code 2; a link lost later is silence until it comes back.
    #[arg(long, value_name = "URL|sim", default_value = "sim")]
    vehicle: String,
    /// What flies the vehicle at --vehicle URL. `holdfast`: holdfast's own contract
    /// (ODOMETRY in, per-thruster SET_ACTUATOR_CONTROL_TARGET out). `ardusub`: an ArduSub
    /// vehicle (e.g. --vehicle tcp:127.0.0.1:5760), flown as its pilot with MANUAL_CONTROL in
    /// ArduSub's MANUAL mode; needs the config's [ardusub] section (config/ardusub-sitl.toml),
    /// whose parameters are checked against ArduSub's at start. On stop ArduSub is left in
    /// ALT_HOLD with neutral sticks.
    #[arg(long, value_enum, default_value_t = Backend::Holdfast)]
    backend: Backend,
    /// Where parameter changes and the mission persist (atomic writes); one daemon per
    /// directory. Default: $XDG_STATE_HOME/holdfast, or ~/.local/state/holdfast.
    #[arg(long, value_name = "DIR")]
    state_dir: Option<PathBuf>,
    /// Write every MAVLink frame in and out (all links) to FILE as a telemetry log
    /// (.tlog, readable by pymavlink's mavlogdump.py and MAVExplorer).
    #[arg(long, value_name = "FILE")]
    tlog: Option<PathBuf>,
    /// MAVLink 2 signing: FILE holds the 32-byte secret as 64 hex characters. Everything sent
    /// is signed; GCS frames that are unsigned (except `[signing] allow_unsigned`, default
    /// RADIO_STATUS), wrongly signed or replayed are counted and not acted on. The signing
    /// timestamp persists in --state-dir (signing.toml); a key rotated by SETUP_SIGNING is
    /// kept in --state-dir/signing.key and used on the next start while newer than FILE.
    #[arg(long, value_name = "FILE")]
    signing_key: Option<PathBuf>,
}

#[derive(Args, Debug)]
struct DesignArgs {
    /// Vehicle and controller configuration (TOML). Default: the built-in paper AUV.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Print the design as one JSON object (its keys: docs/interface.md).
    #[arg(long)]
    json: bool,
    /// Design at an operating point in a current of this speed, m/s (>= 0), instead of in
    /// still water (docs/theory.md, "Design at the operating point").
    #[arg(long, value_name = "SPEED", allow_negative_numbers = true)]
    current: Option<f64>,
    /// The direction that current flows toward, deg clockwise from north.
    #[arg(
        long,
        value_name = "DEG",
        requires = "current",
        allow_negative_numbers = true
    )]
    current_dir: Option<f64>,
    /// The heading held at the operating point, deg clockwise from north.
    #[arg(
        long,
        value_name = "DEG",
        requires = "current",
        allow_negative_numbers = true
    )]
    heading: Option<f64>,
}

/// The operating point of `holdfast design --current ..`, or None for the still-water
/// design; a bad value is a message for the user.
fn operating_point(args: &DesignArgs) -> Result<Option<holdfast::design::OperatingPoint>, String> {
    let Some(speed) = args.current else {
        return Ok(None);
    };
    if !(speed.is_finite() && speed >= 0.0) {
        return Err(format!(
            "--current must be a finite speed >= 0 m/s, got {speed}"
        ));
    }
    let deg = |name: &str, v: Option<f64>| match v.unwrap_or(0.0) {
        d if d.is_finite() => Ok(d.to_radians()),
        d => Err(format!("{name} must be a finite angle in degrees, got {d}")),
    };
    Ok(Some(holdfast::design::OperatingPoint {
        current_speed_mps: speed,
        current_toward_rad: deg("--current-dir", args.current_dir)?,
        heading_rad: deg("--heading", args.heading)?,
    }))
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Some(Command::Design(args)) => design(args),
        Some(Command::Run(args)) => run(args),
        Some(Command::Scenario(args)) => {
            // Quiet by default (the tables are the output); RUST_LOG shows the core's log.
            if std::env::var_os("RUST_LOG").is_some() {
                init_tracing();
            }
            holdfast::evidence::cli::main(args)
        }
        Some(Command::Identify(args)) => {
            init_tracing();
            holdfast::identify_cmd::main(args)
        }
        None => run(cli.run),
    }
}

fn load_config(path: Option<&std::path::Path>) -> Result<holdfast::config::Config, ExitCode> {
    holdfast::config::Config::load(path).map_err(|e| {
        eprintln!("holdfast: {e}");
        ExitCode::from(2)
    })
}

fn design(args: DesignArgs) -> ExitCode {
    let config = match load_config(args.config.as_deref()) {
        Ok(c) => c,
        Err(code) => return code,
    };
    let op = match operating_point(&args) {
        Ok(op) => op,
        Err(e) => {
            eprintln!("holdfast design: {e}");
            return ExitCode::from(2);
        }
    };
    let designed = match &op {
        Some(op) => holdfast::design::for_operating_point(&config, op),
        None => holdfast::design::for_config(&config),
    };
    let design = match designed {
        Ok(d) => d,
        Err(e) => {
            eprintln!(
                "holdfast: {}: the controller design failed: {e}",
                config.source
            );
            return ExitCode::from(2);
        }
    };
    if args.json {
        match serde_json::to_string_pretty(&design) {
            Ok(text) => println!("{text}"),
            Err(e) => {
                eprintln!("holdfast: cannot encode the design as JSON: {e}");
                return ExitCode::from(1);
            }
        }
    } else {
        print!("{}", holdfast::report::text(&config, &design));
    }
    ExitCode::SUCCESS
}

fn run(args: RunArgs) -> ExitCode {
    init_tracing();
    let config = match load_config(args.config.as_deref()) {
        Ok(c) => c,
        Err(code) => return code,
    };
    let options = holdfast::daemon::Options {
        gcs: if args.gcs.is_empty() {
            vec!["udpout:127.0.0.1:14550".to_string()]
        } else {
            args.gcs
        },
        vehicle: args.vehicle,
        backend: args.backend,
        state_dir: args.state_dir,
        signing_key: args.signing_key,
        tlog: args.tlog,
        excitation: None,
        tlog_vehicle_only: false,
    };
    match holdfast::daemon::run(config, options) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("holdfast: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    use std::io::IsTerminal as _;
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .init();
}
