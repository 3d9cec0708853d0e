//! `holdfast-sitl`: the simulated vehicle over MAVLink 2 / UDP, TCP or serial (see interface.md).

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, bail};
use clap::Parser;
use holdfast_config::Config;
use holdfast_sitl::link::{Endpoint, Link};
use holdfast_sitl::runner::{self, RunOptions};
use holdfast_sitl::{SimOptions, Simulator, TruthLog};

/// Nonlinear 6-DOF underwater vehicle speaking MAVLink 2 over UDP, TCP or a serial line:
/// holdfast's test oracle.
#[derive(Debug, Parser)]
#[command(name = "holdfast-sitl", version)]
struct Cli {
    /// The autopilot: udpout:HOST:PORT (send to it), udpin:HOST:PORT (bind, answer the
    /// sender), tcp:HOST:PORT (connect to it), tcpin:HOST:PORT (listen, serve the latest
    /// autopilot that connected) or serial:DEVICE:BAUD (e.g. serial:/dev/ttyUSB0:115200).
    #[arg(long, value_name = "URL")]
    autopilot: String,
    /// Configuration file (default: the built-in paper AUV).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Free-running like hardware: no waiting for answers, paced at --speed (default 1).
    #[arg(long)]
    realtime: bool,
    /// Simulated time per wall time; 0 = as fast as possible (lockstep default 0, realtime 1).
    #[arg(long, value_name = "X")]
    speed: Option<f64>,
    /// Seed of every random stream (overrides sitl.seed).
    #[arg(long, value_name = "N")]
    seed: Option<u64>,
    /// No disturbance forces and no sensor noise.
    #[arg(long)]
    calm: bool,
    /// Simulated seconds to run, then exit 0 (default: until SIGINT/SIGTERM).
    #[arg(long, value_name = "S")]
    duration: Option<f64>,
    /// Current speed, m/s (overrides sitl.current.speed_mps).
    #[arg(long, value_name = "M_PER_S", allow_negative_numbers = true)]
    current_speed: Option<f64>,
    /// Direction the current flows toward, degrees clockwise from north.
    #[arg(long, value_name = "DEG", allow_negative_numbers = true)]
    current_dir: Option<f64>,
    /// Write the ground truth as CSV, one row per sensor period.
    #[arg(long, value_name = "FILE.csv")]
    truth: Option<PathBuf>,
}

fn main() -> ExitCode {
    use std::io::IsTerminal as _;
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .init();
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("holdfast-sitl: error: {e:#}");
            ExitCode::from(2)
        }
    }
}

/// Sets `flag` on SIGINT or SIGTERM (a small tokio runtime on its own thread).
fn watch_signals(flag: Arc<AtomicBool>) -> anyhow::Result<()> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_io()
        .build()
        .context("cannot start the signal watcher")?;
    std::thread::Builder::new()
        .name("signals".into())
        .spawn(move || {
            rt.block_on(async move {
                #[cfg(unix)]
                {
                    use tokio::signal::unix::{SignalKind, signal};
                    let Ok(mut term) = signal(SignalKind::terminate()) else {
                        let _ = tokio::signal::ctrl_c().await;
                        flag.store(true, Ordering::Relaxed);
                        return;
                    };
                    tokio::select! {
                        _ = tokio::signal::ctrl_c() => {}
                        _ = term.recv() => {}
                    }
                }
                #[cfg(not(unix))]
                let _ = tokio::signal::ctrl_c().await;
                flag.store(true, Ordering::Relaxed);
            });
        })
        .context("cannot start the signal watcher")?;
    Ok(())
}

fn run(cli: Cli) -> anyhow::Result<()> {
    let config = Config::load(cli.config.as_deref()).map_err(anyhow::Error::msg)?;
    let speed = cli.speed.unwrap_or(if cli.realtime { 1.0 } else { 0.0 });
    if !speed.is_finite() || speed < 0.0 {
        bail!("--speed must be a finite number >= 0, got {speed}");
    }
    if let Some(d) = cli.duration
        && (!d.is_finite() || d <= 0.0)
    {
        bail!("--duration must be a finite number of seconds > 0, got {d}");
    }
    let endpoint = Endpoint::parse(&cli.autopilot)?;
    let mut sim = Simulator::new(
        &config,
        SimOptions {
            seed: cli.seed,
            calm: cli.calm,
            current_speed_mps: cli.current_speed,
            current_dir_deg: cli.current_dir,
        },
    )?;
    let mut link = Link::open(endpoint)?;
    let mut truth = match &cli.truth {
        Some(p) => {
            let f = std::fs::File::create(p)
                .with_context(|| format!("cannot create the truth file {}", p.display()))?;
            Some(
                TruthLog::new(std::io::BufWriter::new(f), sim.thruster_count())
                    .with_context(|| format!("cannot write the truth file {}", p.display()))?,
            )
        }
        None => None,
    };
    let shutdown = Arc::new(AtomicBool::new(false));
    watch_signals(shutdown.clone())?;
    tracing::info!(
        config = %config.source,
        autopilot = %cli.autopilot,
        local = ?link.local_addr().ok(),
        lockstep = !cli.realtime,
        speed,
        period_s = sim.period_s(),
        physics_step_s = sim.physics_step_s(),
        "holdfast-sitl running"
    );
    let opts = RunOptions {
        lockstep: !cli.realtime,
        speed,
        duration_s: cli.duration,
        lockstep_timeout: Duration::from_secs_f64(config.sitl.lockstep_timeout_s),
    };
    let summary = runner::run(&mut sim, &mut link, &opts, truth.as_mut(), &shutdown)?;
    println!("{summary}");
    Ok(())
}
