//! The vehicle side behind one small interface: odometry in, thruster commands out.
//! [`Vehicle::Mavlink`] speaks ODOMETRY (or LOCAL_POSITION_NED + ATTITUDE) and
//! SET_ACTUATOR_CONTROL_TARGET over UDP; [`Vehicle::Sim`] runs the SITL library in-process,
//! paced in real time. The loop in `shell` sees only [`VehicleInput`] and [`ThrusterCommand`].

use std::collections::VecDeque;
use std::net::SocketAddr;
use std::time::Duration;

use nalgebra::Vector3;
use tokio::sync::{mpsc, watch};

use crate::config::Config;
use crate::link::codec::{Decoder, Encoder, Signature};
use crate::link::convert::{self, OdometryAssembler, VehicleFrame};
use crate::link::{Endpoint, EndpointUrl, LinkStats};
use crate::types::{Odometry, ThrusterCommand, VehicleStatus};

/// What the vehicle side delivers.
#[derive(Debug, Clone)]
pub enum VehicleInput {
    /// A sample to fuse and answer.
    Odometry(Odometry),
    /// A sample that cannot be fused (non-finite field, bad frame id...). It still gets its
    /// answer when its `time_usec` is known.
    Refused {
        time_usec: Option<u64>,
        reason: String,
    },
}

/// The vehicle backend.
pub enum Vehicle {
    Mavlink(Box<MavlinkVehicle>),
    Sim(SimVehicle),
}

impl Vehicle {
    /// Builds the backend for `--vehicle URL|sim`.
    pub async fn open(
        spec: &str,
        config: &Config,
        tlog: Option<std::sync::Arc<crate::link::tlog::Tlog>>,
        signing: Option<std::sync::Arc<crate::link::signing::Signing>>,
    ) -> anyhow::Result<Vehicle> {
        if spec == "sim" {
            Ok(Vehicle::Sim(SimVehicle::start(config)?))
        } else {
            let url =
                EndpointUrl::parse(spec).map_err(|e| anyhow::anyhow!("--vehicle {spec}: {e}"))?;
            let mut endpoint = Endpoint::bind(&url)
                .await
                .map_err(|e| anyhow::anyhow!("--vehicle {spec}: cannot bind: {e}"))?;
            if let Some(t) = tlog {
                endpoint.set_tap(t);
            }
            Ok(Vehicle::Mavlink(Box::new(MavlinkVehicle::new(
                endpoint, signing,
            ))))
        }
    }

    /// Human-readable description for the start-up log.
    pub fn describe(&self) -> String {
        match self {
            Vehicle::Mavlink(v) => match v.endpoint.local_addr() {
                Ok(a) => format!("{} (bound {a})", v.endpoint.url()),
                Err(_) => v.endpoint.url().to_string(),
            },
            Vehicle::Sim(_) => "built-in simulator (real time)".to_string(),
        }
    }

    /// The next input. Cancel-safe: nothing is lost when another `select!` branch wins.
    pub async fn recv(&mut self) -> VehicleInput {
        match self {
            Vehicle::Mavlink(v) => v.recv().await,
            Vehicle::Sim(v) => v.recv().await,
        }
    }

    /// Sends one thruster command.
    pub async fn send_command(&mut self, cmd: &ThrusterCommand) {
        match self {
            Vehicle::Mavlink(v) => v.send_command(cmd).await,
            Vehicle::Sim(v) => v.send_command(cmd),
        }
    }

    /// HEARTBEAT on the vehicle link (every endpoint gets one at 1 Hz).
    pub async fn send_heartbeat(&mut self, status: &VehicleStatus) {
        if let Vehicle::Mavlink(v) = self {
            let bytes = v.encoder.encode(&convert::heartbeat(status));
            v.endpoint.send_all(&bytes).await;
        }
    }

    /// Receive counters of the vehicle link (zero for the simulator).
    pub fn stats(&self) -> LinkStats {
        match self {
            Vehicle::Mavlink(v) => *v.decoder.stats(),
            Vehicle::Sim(_) => LinkStats::default(),
        }
    }
}

/// ODOMETRY in / SET_ACTUATOR_CONTROL_TARGET out over one UDP endpoint.
pub struct MavlinkVehicle {
    endpoint: Endpoint,
    decoder: Decoder,
    encoder: Encoder,
    assembler: OdometryAssembler,
    pending: VecDeque<VehicleInput>,
    /// Who sent the last odometry: commands go back there, addressed to its ids.
    source: Option<(SocketAddr, u8, u8)>,
    buf: Vec<u8>,
}

impl MavlinkVehicle {
    /// With `signing` (`[signing] vehicle_link = true`), every frame sent is signed and only
    /// verified frames are acted on; unsigned ones are counted and dropped.
    fn new(
        endpoint: Endpoint,
        signing: Option<std::sync::Arc<crate::link::signing::Signing>>,
    ) -> Self {
        let (decoder, encoder) = match signing {
            Some(s) => (
                Decoder::with_signing(s.clone()),
                Encoder::autopilot().with_signing(s, super::shell::VEHICLE_LINK_ID),
            ),
            None => (Decoder::new(), Encoder::autopilot()),
        };
        MavlinkVehicle {
            endpoint,
            decoder,
            encoder,
            assembler: OdometryAssembler::new(50),
            pending: VecDeque::new(),
            source: None,
            buf: vec![0u8; 65536],
        }
    }

    async fn recv(&mut self) -> VehicleInput {
        loop {
            if let Some(x) = self.pending.pop_front() {
                return x;
            }
            let (n, from) = match self.endpoint.recv(&mut self.buf).await {
                Ok(x) => x,
                Err(e) => {
                    // ICMP port-unreachable from a vanished peer surfaces here; keep going.
                    tracing::debug!("vehicle link receive error: {e}");
                    tokio::time::sleep(Duration::from_millis(1)).await;
                    continue;
                }
            };
            let datagram = &self.buf[..n];
            let verifies = self.decoder.verifies();
            for frame in self.decoder.decode(datagram).into_iter().flatten() {
                if verifies && !matches!(frame.signature, Signature::Verified { .. }) {
                    self.decoder.refuse_unsigned();
                    continue;
                }
                let input = match convert::vehicle_frame(&frame) {
                    VehicleFrame::Odometry(r) => {
                        self.source = Some((from, frame.system_id, frame.component_id));
                        match r {
                            Ok(o) => VehicleInput::Odometry(o),
                            Err((time_usec, e)) => VehicleInput::Refused {
                                time_usec: Some(time_usec),
                                reason: e.to_string(),
                            },
                        }
                    }
                    VehicleFrame::SplitOdometry => {
                        self.source = Some((from, frame.system_id, frame.component_id));
                        match self.assembler.push(&frame) {
                            Some(Ok(o)) => VehicleInput::Odometry(o),
                            Some(Err(e)) => VehicleInput::Refused {
                                time_usec: None,
                                reason: e.to_string(),
                            },
                            None => continue,
                        }
                    }
                    VehicleFrame::Other => continue,
                };
                self.pending.push_back(input);
            }
        }
    }

    async fn send_command(&mut self, cmd: &ThrusterCommand) {
        let Some((addr, sys, comp)) = self.source else {
            return;
        };
        match convert::set_actuator_control_target(cmd, sys, comp) {
            Ok(msg) => {
                let bytes = self.encoder.encode(&msg);
                let _ = self.endpoint.send_to(&bytes, addr).await;
            }
            Err(e) => tracing::error!("refusing to send a thruster command: {e}"),
        }
    }
}

/// The SITL library run in-process by a task paced in real time.
pub struct SimVehicle {
    samples: mpsc::Receiver<Odometry>,
    commands: watch::Sender<Vec<f64>>,
    count: usize,
}

impl SimVehicle {
    fn start(config: &Config) -> anyhow::Result<SimVehicle> {
        let sim = holdfast_sitl::Simulator::new(config, holdfast_sitl::SimOptions::default())
            .map_err(|e| anyhow::anyhow!("built-in simulator: {e}"))?;
        let count = config.vehicle.thrusters.len();
        let (tx, rx) = mpsc::channel(64);
        let (ctx, crx) = watch::channel(vec![0.0; count]);
        tokio::spawn(sim_task(sim, tx, crx));
        Ok(SimVehicle {
            samples: rx,
            commands: ctx,
            count,
        })
    }

    async fn recv(&mut self) -> VehicleInput {
        match self.samples.recv().await {
            Some(o) => VehicleInput::Odometry(o),
            // The task ended: nothing more will come; park this branch.
            None => std::future::pending().await,
        }
    }

    fn send_command(&mut self, cmd: &ThrusterCommand) {
        let n = self.count.min(cmd.controls.len());
        let v: Vec<f64> = cmd.controls[..n].iter().map(|c| f64::from(*c)).collect();
        let _ = self.commands.send(v);
    }
}

/// Advances the simulator one sensor period per wall-clock period and hands over the
/// samples; the latest command applies over the next period (a zero-order hold, as on a real
/// vehicle).
async fn sim_task(
    mut sim: holdfast_sitl::Simulator,
    samples: mpsc::Sender<Odometry>,
    mut commands: watch::Receiver<Vec<f64>>,
) {
    let period = Duration::from_secs_f64(sim.period_s());
    let mut tick = tokio::time::interval(period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut controls = commands.borrow().clone();
    loop {
        tick.tick().await;
        if commands.has_changed().unwrap_or(false) {
            controls = commands.borrow_and_update().clone();
        }
        sim.advance(&controls);
        if let Some(s) = sim.sample()
            && samples.send(from_sim(&s)).await.is_err()
        {
            return;
        }
    }
}

/// The simulator's sample as the domain's odometry (the in-process twin of
/// `link::convert::odometry_from`); also used by the headless scenario runner.
pub(crate) fn from_sim(s: &holdfast_sitl::SensorSample) -> Odometry {
    // A variance of 0 (a --calm run) means "no noise added", not "infinitely precise".
    let positive = |v: f64| (v > 0.0).then_some(v);
    Odometry {
        time_usec: s.time_usec,
        position_ned_m: Vector3::from(s.position_ned_m),
        roll_rad: s.roll_rad,
        pitch_rad: s.pitch_rad,
        yaw_rad: s.yaw_rad,
        velocity_body_mps: Vector3::from(s.velocity_body_mps),
        rates_body_radps: Vector3::from(s.rates_body_radps),
        position_variance_m2: positive(s.position_var_m2).map(Vector3::repeat),
        yaw_variance_rad2: positive(s.yaw_var_rad2),
        velocity_variance: positive(s.velocity_var_m2ps2).map(Vector3::repeat),
    }
}
