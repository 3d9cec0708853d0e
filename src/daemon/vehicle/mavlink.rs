//! The MAVLink backend: a vehicle over UDP, TCP or a serial line. Odometry comes in as
//! ODOMETRY or LOCAL_POSITION_NED + ATTITUDE; commands go out as SET_ACTUATOR_CONTROL_TARGET,
//! or, with `--backend ardusub`, as ArduSub's MANUAL_CONTROL through a [`Bridge`].

use std::collections::VecDeque;
use std::io;
use std::net::SocketAddr;
use std::sync::mpsc::{Receiver, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use mavlink::dialects::common::MavMessage;

use super::ardusub::Bridge;
use super::{Backend, VEHICLE_LINK_ID, VehicleInput, lock};
use crate::config::Config;
use crate::link::codec::{Decoder, Encoder, Frame, Signature};
use crate::link::convert::ardusub::{self as wire, FromArduSub, StickMap};
use crate::link::convert::{self, OdometryAssembler, VehicleFrame};
use crate::link::endpoint::{DEFAULT_MAX_PEERS, Deliver, FrameBuf};
use crate::link::{BlockingEndpoint, LinkStats, LinkUrl, StreamEndpoint};
use crate::types::{ThrusterCommand, VehicleStatus};

/// Frames a stream link's reader may queue ahead of the control thread before dropping.
const STREAM_QUEUE: usize = 1024;
/// Component id holdfast uses as ArduSub's pilot (MAV_COMP_ID_MISSIONPLANNER, a GCS).
const ARDUSUB_PILOT_COMPONENT: u8 = 190;
/// How often the stopping daemon repeats its last frames to ArduSub, and how far apart.
const RELEASE_REPEATS: u32 = 3;
const RELEASE_GAP: Duration = Duration::from_millis(100);

/// Opens the link; with [`Backend::ArduSub`], waits for ArduSub and checks its parameters.
pub(super) fn open(
    spec: &str,
    backend: Backend,
    config: &Config,
    tlog: Option<Arc<crate::link::tlog::Tlog>>,
    signing: Option<Arc<crate::link::signing::Signing>>,
    poll: Duration,
) -> anyhow::Result<(MavlinkRx, Arc<MavlinkLink>)> {
    let bridge = match backend {
        Backend::Holdfast => None,
        Backend::ArduSub => {
            let Some(cfg) = &config.ardusub else {
                anyhow::bail!(
                    "--backend ardusub needs an [ardusub] section in the config (see config/ardusub-sitl.toml)"
                );
            };
            let map = StickMap::new(cfg).map_err(|e| anyhow::anyhow!("config: {e}"))?;
            Some(Mutex::new(Bridge::new(map)))
        }
    };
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
    let encoder = match &config.ardusub {
        Some(a) if bridge.is_some() => Encoder::new(a.gcs_sysid, ARDUSUB_PILOT_COMPONENT),
        _ => Encoder::autopilot(),
    };
    let (decoder, encoder) = match signing {
        Some(s) => (
            Decoder::with_signing(s.clone()),
            encoder.with_signing(s, VEHICLE_LINK_ID),
        ),
        None => (Decoder::new(), encoder),
    };
    let link = Arc::new(MavlinkLink {
        endpoint,
        encoder: Mutex::new(encoder),
        source: Mutex::new(None),
        stats: Mutex::new(LinkStats::default()),
        bridge,
    });
    let mut rx = MavlinkRx {
        link: link.clone(),
        frames,
        poll,
        decoder,
        assembler: OdometryAssembler::new(50),
        pending: VecDeque::new(),
        buf: vec![0u8; 65536],
    };
    if let Some(cfg) = config.ardusub.as_ref().filter(|_| link.bridge.is_some()) {
        super::ardusub_start::handshake(
            &mut rx,
            cfg,
            &config.source,
            config.controller.rate_hz,
            spec,
        )?;
    }
    Ok((rx, link))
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
    /// `--backend ardusub`: holdfast as ArduSub's pilot.
    bridge: Option<Mutex<Bridge>>,
}

impl MavlinkLink {
    pub(super) fn describe(&self) -> String {
        let url = self.endpoint.describe();
        match &self.bridge {
            Some(_) => format!("ArduSub at {url}"),
            None => url,
        }
    }

    pub(super) fn stats(&self) -> LinkStats {
        lock(&self.stats).plus(&self.endpoint.framing_stats())
    }

    /// Frames `msg` and sends it to the vehicle (the last odometry's or heartbeat's sender).
    pub(super) fn send(&self, msg: &MavMessage) {
        let Some((addr, _, _)) = *lock(&self.source) else {
            return;
        };
        // Framed in the encoder's stack buffer (no allocation per sample), under its lock
        // (sequence order); a send failure is counted by the endpoint.
        let _ = lock(&self.encoder).encode_with(msg, |bytes| self.endpoint.send_to(bytes, addr));
    }

    pub(super) fn send_command(&self, cmd: &ThrusterCommand) {
        if let Some(bridge) = &self.bridge {
            if let Some(msg) = lock(bridge).command(cmd) {
                self.send(&msg);
            }
            return;
        }
        let Some((_, sys, comp)) = *lock(&self.source) else {
            return;
        };
        match convert::set_actuator_control_target(cmd, sys, comp) {
            Ok(msg) => self.send(&msg),
            Err(e) => tracing::error!("refusing to send a thruster command: {e}"),
        }
    }

    pub(super) fn send_heartbeat(&self, status: &VehicleStatus) {
        // ArduSub gets a GCS heartbeat from `sync` instead.
        if self.bridge.is_none() {
            let bytes = lock(&self.encoder).encode(&convert::heartbeat(status));
            self.endpoint.send_all(&bytes);
        }
    }

    pub(super) fn sync(&self, now: Instant, status: &VehicleStatus) {
        if let Some(bridge) = &self.bridge {
            let out = lock(bridge).sync(now, status);
            for msg in &out {
                self.send(msg);
            }
        }
    }

    pub(super) fn release(&self) {
        let Some(bridge) = &self.bridge else { return };
        for k in 0..RELEASE_REPEATS {
            let out = lock(bridge).release();
            if out.is_empty() {
                return;
            }
            for msg in &out {
                self.send(msg);
            }
            if k == 0 {
                tracing::info!("ArduSub left in ALT_HOLD with neutral sticks");
            }
            std::thread::sleep(RELEASE_GAP);
        }
    }
}

/// Odometry in over the vehicle endpoint, decoded on the control thread.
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
    pub(super) fn recv(&mut self) -> Option<VehicleInput> {
        let deadline = Instant::now() + self.poll;
        loop {
            if let Some(bridge) = &self.link.bridge {
                let events = lock(bridge).take_events();
                self.pending
                    .extend(events.into_iter().map(VehicleInput::Event));
            }
            if let Some(x) = self.pending.pop_front() {
                return Some(x);
            }
            if Instant::now() >= deadline {
                return None;
            }
            let (n, from) = match self.next_bytes(deadline) {
                Ok(Some(x)) => x,
                Ok(None) => continue,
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

    /// Frames until `f` returns a value or `deadline` passes; sends nothing, fuses nothing
    /// (the start-up handshake with ArduSub).
    pub(super) fn wait_for<T>(
        &mut self,
        deadline: Instant,
        mut f: impl FnMut(&Frame) -> Option<T>,
    ) -> Option<T> {
        while Instant::now() < deadline {
            let Ok(Some((n, from))) = self.next_bytes(deadline) else {
                continue;
            };
            let mut found = None;
            let link = &self.link;
            self.decoder.decode_each(&self.buf[..n], |frame| {
                let Ok(frame) = frame else { return };
                if let FromArduSub::Heartbeat { .. } = wire::from_ardusub(&frame) {
                    *lock(&link.source) = Some((from, frame.system_id, frame.component_id));
                }
                if found.is_none() {
                    found = f(&frame);
                }
            });
            if found.is_some() {
                return found;
            }
        }
        None
    }

    pub(super) fn link(&self) -> &MavlinkLink {
        &self.link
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
            if let Some(bridge) = &link.bridge {
                let from_ardusub = wire::from_ardusub(&frame);
                if let FromArduSub::Heartbeat { .. } = from_ardusub {
                    *lock(&link.source) = Some((from, frame.system_id, frame.component_id));
                }
                lock(bridge).on_frame(&from_ardusub, frame.system_id, frame.component_id);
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

#[cfg(test)]
mod tests {
    use super::super::{Idle, VehicleTx};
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
        let (mut rx, tx) = super::super::open(
            "udpin:127.0.0.1:0",
            Backend::Holdfast,
            &config,
            None,
            None,
            poll,
        )
        .expect("open");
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
