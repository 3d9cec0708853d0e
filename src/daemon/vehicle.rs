//! The vehicle side behind one small interface: odometry in, thruster commands out.
//! The MAVLink backend speaks ODOMETRY (or LOCAL_POSITION_NED + ATTITUDE) and
//! SET_ACTUATOR_CONTROL_TARGET over UDP, TCP or a serial line; the simulator backend runs the SITL library
//! in-process on its own thread, paced in real time. The loop sees only [`VehicleInput`] from
//! a [`VehicleRx`] (blocking, owned by the control thread: `daemon::control_thread`) and
//! sends through a [`VehicleTx`] (shared, usable from any thread).

use std::collections::VecDeque;
use std::io;
use std::net::SocketAddr;
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use nalgebra::Vector3;

use crate::config::Config;
use crate::link::codec::{Decoder, Encoder, Signature};
use crate::link::convert::{self, OdometryAssembler, VehicleFrame};
use crate::link::endpoint::{DEFAULT_MAX_PEERS, Deliver, FrameBuf};
use crate::link::{BlockingEndpoint, LinkStats, LinkUrl, StreamEndpoint};
use crate::types::{Odometry, ThrusterCommand, VehicleStatus};

/// Samples the simulator thread may queue ahead of the control thread.
const SIM_QUEUE: usize = 64;
/// Frames a stream link's reader may queue ahead of the control thread before dropping.
const STREAM_QUEUE: usize = 1024;
/// Link id the daemon writes into signatures on the vehicle link; GCS endpoint `i` uses `i + 1`.
pub const VEHICLE_LINK_ID: u8 = 0;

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

/// Builds both halves for `--vehicle URL|sim`; `poll` bounds how long
/// [`VehicleRx::recv`] blocks, so its thread notices a stop request.
pub fn open(
    spec: &str,
    config: &Config,
    tlog: Option<Arc<crate::link::tlog::Tlog>>,
    signing: Option<Arc<crate::link::signing::Signing>>,
    poll: Duration,
) -> anyhow::Result<(VehicleRx, VehicleTx)> {
    if spec == "sim" {
        let (rx, tx) = start_sim(config)?;
        return Ok((VehicleRx::Sim { samples: rx, poll }, tx));
    }
    let url = LinkUrl::parse(spec).map_err(|e| anyhow::anyhow!("--vehicle {spec}: {e}"))?;
    let (endpoint, frames) = match &url {
        LinkUrl::Udp(udp) => {
            let mut endpoint = BlockingEndpoint::bind(udp, poll)
                .map_err(|e| anyhow::anyhow!("--vehicle {spec}: cannot bind: {e}"))?;
            if let Some(t) = tlog {
                endpoint.set_tap(t);
            }
            (VehicleEndpoint::Udp(endpoint), None)
        }
        _ => {
            let (tx, rx) = std::sync::mpsc::sync_channel(STREAM_QUEUE);
            // Fixed-size frames through a preallocated queue: nothing allocated per sample.
            let deliver: Deliver = Arc::new(move |from, bytes: &[u8]| {
                let Some(frame) = FrameBuf::new(bytes) else {
                    return;
                };
                if let Err(TrySendError::Full(_)) = tx.try_send((from, frame)) {
                    tracing::debug!("vehicle link: frame dropped, queue full");
                }
            });
            let stream = StreamEndpoint::open(&url, DEFAULT_MAX_PEERS, tlog, deliver)
                .map_err(|e| anyhow::anyhow!("--vehicle: {e}"))?;
            (VehicleEndpoint::Stream(stream), Some(rx))
        }
    };
    let (decoder, encoder) = match signing {
        Some(s) => (
            Decoder::with_signing(s.clone()),
            Encoder::autopilot().with_signing(s, VEHICLE_LINK_ID),
        ),
        None => (Decoder::new(), Encoder::autopilot()),
    };
    let link = Arc::new(MavlinkLink {
        endpoint,
        encoder: Mutex::new(encoder),
        source: Mutex::new(None),
        stats: Mutex::new(LinkStats::default()),
    });
    let rx = MavlinkRx {
        link: link.clone(),
        frames,
        poll,
        decoder,
        assembler: OdometryAssembler::new(50),
        pending: VecDeque::new(),
        buf: vec![0u8; 65536],
    };
    Ok((VehicleRx::Mavlink(Box::new(rx)), VehicleTx::Mavlink(link)))
}

/// The receiving half, owned by the control thread.
pub enum VehicleRx {
    Mavlink(Box<MavlinkRx>),
    Sim {
        samples: Receiver<Odometry>,
        poll: Duration,
    },
}

/// Why [`VehicleRx::recv`] returned without an input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Idle {
    /// Nothing within the poll period; ask again.
    Timeout,
    /// The backend ended (the simulator thread is gone): nothing more will come.
    Closed,
}

impl VehicleRx {
    /// The next input, waiting at most the poll period.
    pub fn recv(&mut self) -> Result<VehicleInput, Idle> {
        match self {
            VehicleRx::Mavlink(v) => v.recv().ok_or(Idle::Timeout),
            VehicleRx::Sim { samples, poll } => match samples.recv_timeout(*poll) {
                Ok(o) => Ok(VehicleInput::Odometry(o)),
                Err(RecvTimeoutError::Timeout) => Err(Idle::Timeout),
                Err(RecvTimeoutError::Disconnected) => Err(Idle::Closed),
            },
        }
    }
}

/// The sending half: thruster commands and heartbeats, from the control thread and from the
/// server alike.
#[derive(Clone)]
pub enum VehicleTx {
    Mavlink(Arc<MavlinkLink>),
    Sim(Arc<Mutex<Vec<f64>>>),
}

impl VehicleTx {
    /// Human-readable description for the start-up log.
    pub fn describe(&self) -> String {
        match self {
            VehicleTx::Mavlink(v) => v.endpoint.describe(),
            VehicleTx::Sim(_) => "built-in simulator (real time)".to_string(),
        }
    }

    /// Sends one thruster command (to whoever sent the last odometry, addressed to its ids).
    pub fn send_command(&self, cmd: &ThrusterCommand) {
        match self {
            VehicleTx::Mavlink(v) => v.send_command(cmd),
            VehicleTx::Sim(latest) => {
                let mut held = lock(latest);
                let n = held.len().min(cmd.controls.len());
                for (h, c) in held.iter_mut().zip(&cmd.controls[..n]) {
                    *h = f64::from(*c);
                }
            }
        }
    }

    /// HEARTBEAT on the vehicle link (every endpoint gets one at 1 Hz).
    pub fn send_heartbeat(&self, status: &VehicleStatus) {
        if let VehicleTx::Mavlink(v) = self {
            let bytes = lock(&v.encoder).encode(&convert::heartbeat(status));
            v.endpoint.send_all(&bytes);
        }
    }

    /// Receive counters of the vehicle link (zero for the simulator).
    pub fn stats(&self) -> LinkStats {
        match self {
            VehicleTx::Mavlink(v) => lock(&v.stats).plus(&v.endpoint.framing_stats()),
            VehicleTx::Sim(_) => LinkStats::default(),
        }
    }
}

/// A lock whose data is valid whatever a panicking holder was doing (plain values, each
/// written whole).
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// The vehicle link's transport: a UDP socket, or a byte stream whose reader threads queue
/// each whole frame for [`MavlinkRx`].
enum VehicleEndpoint {
    Udp(BlockingEndpoint),
    Stream(StreamEndpoint),
}

impl VehicleEndpoint {
    fn describe(&self) -> String {
        let (url, local) = match self {
            VehicleEndpoint::Udp(e) => (e.url().to_string(), e.local_addr().ok()),
            VehicleEndpoint::Stream(s) => (s.url().to_string(), s.local_addr()),
        };
        match local {
            Some(a) => format!("{url} (bound {a})"),
            None => url,
        }
    }

    fn send_to(&self, bytes: &[u8], addr: SocketAddr) -> io::Result<usize> {
        match self {
            VehicleEndpoint::Udp(e) => e.send_to(bytes, addr),
            VehicleEndpoint::Stream(s) => s.send_to(bytes, addr),
        }
    }

    fn send_all(&self, bytes: &[u8]) -> usize {
        match self {
            VehicleEndpoint::Udp(e) => e.send_all(bytes),
            VehicleEndpoint::Stream(s) => s.send_all(bytes),
        }
    }

    /// What the stream framing counted; the decoder counts the rest (and all of UDP).
    fn framing_stats(&self) -> LinkStats {
        match self {
            VehicleEndpoint::Udp(_) => LinkStats::default(),
            VehicleEndpoint::Stream(s) => s.framing_stats(),
        }
    }
}

/// The MAVLink link both halves share: the transport, the encoder (sequence numbers and
/// signing state are per link), who the vehicle is, and the receive counters.
pub struct MavlinkLink {
    endpoint: VehicleEndpoint,
    encoder: Mutex<Encoder>,
    /// Who sent the last odometry: commands go back there, addressed to its ids.
    source: Mutex<Option<(SocketAddr, u8, u8)>>,
    /// The decoder's counters as of the last datagram.
    stats: Mutex<LinkStats>,
}

impl MavlinkLink {
    fn send_command(&self, cmd: &ThrusterCommand) {
        let Some((addr, sys, comp)) = *lock(&self.source) else {
            return;
        };
        match convert::set_actuator_control_target(cmd, sys, comp) {
            // Framed in the encoder's stack buffer (no allocation per sample), under its lock
            // (sequence order); a send failure is counted by the endpoint.
            Ok(msg) => {
                let _ = lock(&self.encoder)
                    .encode_with(&msg, |bytes| self.endpoint.send_to(bytes, addr));
            }
            Err(e) => tracing::error!("refusing to send a thruster command: {e}"),
        }
    }
}

/// ODOMETRY in over the vehicle endpoint, decoded on the control thread.
pub struct MavlinkRx {
    link: Arc<MavlinkLink>,
    /// A stream link's whole frames, with the peer each came from.
    frames: Option<Receiver<(SocketAddr, FrameBuf)>>,
    /// The longest [`MavlinkRx::recv`] waits.
    poll: Duration,
    decoder: Decoder,
    assembler: OdometryAssembler,
    pending: VecDeque<VehicleInput>,
    buf: Vec<u8>,
}

impl MavlinkRx {
    /// The next input, or `None` after the endpoint's read timeout without one.
    fn recv(&mut self) -> Option<VehicleInput> {
        let deadline = Instant::now() + self.poll;
        loop {
            if let Some(x) = self.pending.pop_front() {
                return Some(x);
            }
            if Instant::now() >= deadline {
                return None;
            }
            let (n, from) = match self.next_bytes(deadline) {
                Ok(Some(x)) => x,
                Ok(None) => return None,
                Err(e) => {
                    // ICMP port-unreachable from a vanished peer surfaces here; keep going.
                    tracing::debug!("vehicle link receive error: {e}");
                    std::thread::sleep(Duration::from_millis(1));
                    continue;
                }
            };
            self.decode(n, from);
            // The copy SYS_STATUS reads.
            *lock(&self.link.stats) = *self.decoder.stats();
        }
    }

    /// The next datagram (or stream frame) into `buf`; `Ok(None)` when none came in time.
    fn next_bytes(&mut self, deadline: Instant) -> io::Result<Option<(usize, SocketAddr)>> {
        match (&self.link.endpoint, &self.frames) {
            (_, Some(frames)) => {
                match frames.recv_timeout(deadline.saturating_duration_since(Instant::now())) {
                    Ok((from, frame)) => {
                        let bytes = frame.as_slice();
                        let n = bytes.len().min(self.buf.len());
                        self.buf[..n].copy_from_slice(&bytes[..n]);
                        Ok(Some((n, from)))
                    }
                    Err(_) => Ok(None),
                }
            }
            (VehicleEndpoint::Udp(e), None) => e.recv(&mut self.buf),
            (VehicleEndpoint::Stream(_), None) => Ok(None),
        }
    }

    fn decode(&mut self, n: usize, from: SocketAddr) {
        let datagram = &self.buf[..n];
        let verifies = self.decoder.verifies();
        let (link, assembler, pending) = (&self.link, &mut self.assembler, &mut self.pending);
        let mut unsigned = 0;
        self.decoder.decode_each(datagram, |frame| {
            let Ok(frame) = frame else { return };
            if verifies && !matches!(frame.signature, Signature::Verified { .. }) {
                unsigned += 1;
                return;
            }
            let input = match convert::vehicle_frame(&frame) {
                VehicleFrame::Odometry(r) => {
                    *lock(&link.source) = Some((from, frame.system_id, frame.component_id));
                    match r {
                        Ok(o) => VehicleInput::Odometry(o),
                        Err((time_usec, e)) => VehicleInput::Refused {
                            time_usec: Some(time_usec),
                            reason: e.to_string(),
                        },
                    }
                }
                VehicleFrame::SplitOdometry => {
                    *lock(&link.source) = Some((from, frame.system_id, frame.component_id));
                    match assembler.push(&frame) {
                        Some(Ok(o)) => VehicleInput::Odometry(o),
                        Some(Err(e)) => VehicleInput::Refused {
                            time_usec: None,
                            reason: e.to_string(),
                        },
                        None => return,
                    }
                }
                VehicleFrame::Other => return,
            };
            pending.push_back(input);
        });
        for _ in 0..unsigned {
            self.decoder.refuse_unsigned();
        }
    }
}

/// Starts the simulator thread: it advances one sensor period per wall-clock period and
/// queues the samples; the latest command applies over the next period (a zero-order hold,
/// as on a real vehicle). The thread ends when the receiver is dropped.
fn start_sim(config: &Config) -> anyhow::Result<(Receiver<Odometry>, VehicleTx)> {
    let sim = holdfast_sitl::Simulator::new(config, holdfast_sitl::SimOptions::default())
        .map_err(|e| anyhow::anyhow!("built-in simulator: {e}"))?;
    let latest = Arc::new(Mutex::new(vec![0.0; config.vehicle.thrusters.len()]));
    let (tx, rx) = std::sync::mpsc::sync_channel(SIM_QUEUE);
    let held = latest.clone();
    std::thread::Builder::new()
        .name("holdfast-sim".into())
        .spawn(move || sim_thread(sim, tx, &held))
        .map_err(|e| anyhow::anyhow!("built-in simulator: cannot start its thread: {e}"))?;
    Ok((rx, VehicleTx::Sim(latest)))
}

fn sim_thread(
    mut sim: holdfast_sitl::Simulator,
    samples: SyncSender<Odometry>,
    held: &Mutex<Vec<f64>>,
) {
    let period = Duration::from_secs_f64(sim.period_s());
    let mut next = Instant::now();
    loop {
        next += period;
        let now = Instant::now();
        match next.checked_duration_since(now) {
            Some(wait) => std::thread::sleep(wait),
            // Late (a suspended process, a loaded machine): no burst to catch up.
            None => next = now,
        }
        let controls = lock(held).clone();
        sim.advance(&controls);
        if let Some(s) = sim.sample() {
            match samples.try_send(from_sim(&s)) {
                Ok(()) => {}
                // The control thread is behind: this sample is dropped, as a real sensor
                // link would, and the estimator predicts through the gap.
                Err(TrySendError::Full(_)) => {
                    tracing::debug!("built-in simulator: sample dropped, queue full")
                }
                Err(TrySendError::Disconnected(_)) => return,
            }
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

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{MavFrame, MavMessage, ODOMETRY_DATA};

    fn odometry(time_usec: u64, x: f32) -> Vec<u8> {
        Encoder::new(1, 197).encode(&MavMessage::ODOMETRY(ODOMETRY_DATA {
            time_usec,
            x,
            q: [1.0, 0.0, 0.0, 0.0],
            frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
            child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
            pose_covariance: [f32::NAN; 21],
            velocity_covariance: [f32::NAN; 21],
            ..Default::default()
        }))
    }

    #[test]
    fn a_sample_is_decoded_counted_and_answered_to_its_sender() {
        let config = Config::load(None).expect("built-in config");
        let poll = Duration::from_millis(500);
        let (mut rx, tx) = open("udpin:127.0.0.1:0", &config, None, None, poll).expect("open");
        let VehicleTx::Mavlink(link) = &tx else {
            unreachable!("a udpin URL gives the MAVLink backend")
        };
        let VehicleEndpoint::Udp(endpoint) = &link.endpoint else {
            unreachable!("a udpin URL gives a UDP endpoint")
        };
        let daemon = endpoint.local_addr().expect("bound");
        let vehicle = std::net::UdpSocket::bind("127.0.0.1:0").expect("bind");
        vehicle.set_read_timeout(Some(poll)).expect("timeout");
        for (k, time_usec) in [20_000u64, 40_000].into_iter().enumerate() {
            vehicle
                .send_to(&odometry(time_usec, 1.5), daemon)
                .expect("send");
            let o = match rx.recv() {
                Ok(VehicleInput::Odometry(o)) => o,
                other => panic!("sample {time_usec} decodes: {other:?}"),
            };
            assert_eq!(o.time_usec, time_usec);
            let stats = tx.stats();
            assert_eq!((stats.frames_ok, stats.errors()), (k as u64 + 1, 0));
            let cmd = ThrusterCommand {
                time_usec,
                controls: [0.25; 8],
                count: 4,
            };
            tx.send_command(&cmd);
            let mut buf = [0u8; 512];
            let (n, from) = vehicle.recv_from(&mut buf).expect("the command comes back");
            assert_eq!(from, daemon);
            let frames = Decoder::new().decode(&buf[..n]);
            let Some(Ok(frame)) = frames.first() else {
                panic!("one frame: {frames:?}")
            };
            let MavMessage::SET_ACTUATOR_CONTROL_TARGET(d) = &frame.msg else {
                panic!("a thruster command: {:?}", frame.msg)
            };
            assert_eq!(
                (d.time_usec, d.target_system, d.target_component),
                (time_usec, 1, 197)
            );
        }
        assert!(matches!(rx.recv(), Err(Idle::Timeout)), "nothing more came");
    }
}
