//! MAVLink 2 over one blocking `std::net::UdpSocket`, or over a byte stream (TCP, a serial
//! line: [`crate::stream`]): the only module that decodes MAVLink. SI/NED [`SensorSample`]s
//! become ODOMETRY here; SET_ACTUATOR_CONTROL_TARGET becomes a [`Command`].
//!
//! A blocking std socket with a read timeout, not tokio: lockstep is strictly sequential
//! (send one sample, wait for its one answer, advance), so a blocking `recv_from` with a
//! timeout has the lowest round-trip latency and no runtime, and keeps the run deterministic.

use std::io;
use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};
use std::time::Duration;

use mavlink::dialects::common::{
    HEARTBEAT_DATA, MavAutopilot, MavEstimatorType, MavFrame, MavMessage, MavModeFlag, MavState,
    MavType, ODOMETRY_DATA,
};
use mavlink::{MAVLinkV2MessageRaw, MavHeader, MavlinkReader};

use crate::sensors::SensorSample;
use crate::stream::{Stream, StreamSpec};

/// The simulated vehicle's system id. The same number as the autopilot's (`holdfast`'s
/// `link::OUR_SYSTEM_ID`, checked equal by a test there): the odometry source and the autopilot
/// are two components of one vehicle. Defined here because this crate cannot depend on
/// `holdfast`, which depends on it.
pub const SYSTEM_ID: u8 = 1;
/// SITL identity: MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY.
pub const COMPONENT_ID: u8 = 197;

/// Bad `--autopilot` URL or socket trouble.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error(
        "bad URL `{url}`: {reason} (expected udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT or serial:DEVICE:BAUD)"
    )]
    BadUrl { url: String, reason: String },
    #[error("{what}: {source}")]
    Io {
        what: String,
        #[source]
        source: io::Error,
    },
}

/// Where the autopilot is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Endpoint {
    /// Send to this address from an ephemeral port; accept replies from anyone.
    UdpOut(SocketAddr),
    /// Bind this address; answer whoever sent last.
    UdpIn(SocketAddr),
    /// A byte stream: `tcp:`, `tcpin:` or `serial:`.
    Stream(StreamSpec),
}

impl Endpoint {
    /// Parses `udpout:HOST:PORT`, `udpin:HOST:PORT`, `tcp:HOST:PORT`, `tcpin:HOST:PORT`
    /// (HOST may be a name) or `serial:DEVICE:BAUD`.
    pub fn parse(url: &str) -> Result<Endpoint, LinkError> {
        let bad = |reason: &str| LinkError::BadUrl {
            url: url.to_string(),
            reason: reason.to_string(),
        };
        let (scheme, rest) = url.split_once(':').ok_or_else(|| bad("no scheme"))?;
        let Some((head, tail)) = rest.rsplit_once(':') else {
            return Err(bad("no port"));
        };
        if scheme == "serial" {
            let baud = tail.parse::<u32>().ok().filter(|b| *b > 0);
            return match (head, baud) {
                ("", _) => Err(bad("no serial device")),
                (_, None) => Err(bad(&format!("bad baud rate `{tail}`"))),
                (device, Some(baud)) => Ok(Endpoint::Stream(StreamSpec::Serial {
                    device: device.to_string(),
                    baud,
                })),
            };
        }
        let addr = rest
            .to_socket_addrs()
            .map_err(|e| bad(&format!("cannot resolve `{rest}`: {e}")))?
            .next()
            .ok_or_else(|| bad("host resolves to no address"))?;
        match scheme {
            "udpout" => {
                if addr.port() == 0 {
                    return Err(bad("udpout needs a non-zero port"));
                }
                Ok(Endpoint::UdpOut(addr))
            }
            "udpin" => Ok(Endpoint::UdpIn(addr)),
            "tcp" if addr.port() == 0 => Err(bad("tcp needs a non-zero port")),
            "tcp" => Ok(Endpoint::Stream(StreamSpec::Tcp(addr))),
            "tcpin" => Ok(Endpoint::Stream(StreamSpec::TcpIn(addr))),
            other => Err(bad(&format!("unknown scheme `{other}`"))),
        }
    }
}

/// A thruster command: SET_ACTUATOR_CONTROL_TARGET, group 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// The `time_usec` of the odometry sample it answers.
    pub time_usec: u64,
    /// Normalized thrust per thruster.
    pub controls: [f32; 8],
}

/// Link counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkStats {
    pub datagrams_in: u64,
    /// Datagrams with no valid MAVLink frame, plus frames that fail to decode.
    pub garbage: u64,
    pub commands_in: u64,
    pub odometry_out: u64,
    pub heartbeats_out: u64,
}

/// The transport under a [`Link`].
#[derive(Debug)]
enum Io {
    Udp(UdpSocket),
    Stream(Stream),
}

/// The link to the autopilot.
#[derive(Debug)]
pub struct Link {
    io: Io,
    peer: Option<SocketAddr>,
    fixed_peer: bool,
    sequence: u8,
    buf: Vec<u8>,
    /// Read timeout currently set on the socket (None = non-blocking).
    timeout: Option<Option<Duration>>,
    pub stats: LinkStats,
}

fn io_err(what: impl Into<String>) -> impl FnOnce(io::Error) -> LinkError {
    let what = what.into();
    move |source| LinkError::Io { what, source }
}

impl Link {
    /// Opens the socket for `ep`.
    pub fn open(ep: Endpoint) -> Result<Link, LinkError> {
        let (io, peer, fixed_peer) = match ep {
            Endpoint::UdpOut(a) => {
                let local: SocketAddr = if a.is_ipv4() {
                    SocketAddr::from(([0, 0, 0, 0], 0))
                } else {
                    SocketAddr::from(([0u16; 8], 0))
                };
                let s =
                    UdpSocket::bind(local).map_err(io_err("cannot bind an ephemeral UDP port"))?;
                (Io::Udp(s), Some(a), true)
            }
            Endpoint::UdpIn(a) => {
                let s = UdpSocket::bind(a).map_err(io_err(format!("cannot bind {a}")))?;
                (Io::Udp(s), None, false)
            }
            Endpoint::Stream(spec) => {
                let what = match &spec {
                    StreamSpec::Tcp(a) => format!("cannot connect to tcp:{a}"),
                    StreamSpec::TcpIn(a) => format!("cannot listen on tcpin:{a}"),
                    StreamSpec::Serial { device, baud } => {
                        format!("cannot open serial:{device}:{baud}")
                    }
                };
                (
                    Io::Stream(Stream::open(spec).map_err(io_err(what))?),
                    None,
                    true,
                )
            }
        };
        Ok(Link {
            io,
            peer,
            fixed_peer,
            sequence: 0,
            buf: vec![0; 65536],
            timeout: None,
            stats: LinkStats::default(),
        })
    }

    /// Local address of the socket (the listener of `tcpin:`).
    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        match &self.io {
            Io::Udp(s) => s.local_addr(),
            Io::Stream(s) => s
                .local_addr()
                .ok_or_else(|| io::Error::new(io::ErrorKind::NotFound, "no local address")),
        }
    }

    /// Whom we send to over UDP (None before an udpin peer has spoken, and on a stream).
    pub fn peer(&self) -> Option<SocketAddr> {
        self.peer
    }

    /// Whether there is an autopilot to talk to: a UDP target or peer, or a connected stream.
    pub fn ready(&mut self) -> bool {
        match &mut self.io {
            Io::Udp(_) => self.peer.is_some(),
            Io::Stream(s) => s.connected(),
        }
    }

    fn send(&mut self, msg: &MavMessage) -> io::Result<bool> {
        let header = MavHeader {
            system_id: u32::from(SYSTEM_ID),
            component_id: COMPONENT_ID,
            sequence: self.sequence,
        };
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message(header, msg);
        let (socket, peer) = match (&mut self.io, self.peer) {
            (Io::Stream(s), _) => {
                let sent = s.send(raw.raw_bytes());
                self.sequence = self.sequence.wrapping_add(u8::from(sent));
                return Ok(sent);
            }
            (Io::Udp(_), None) => return Ok(false),
            (Io::Udp(socket), Some(peer)) => (socket, peer),
        };
        self.sequence = self.sequence.wrapping_add(1);
        match socket.send_to(raw.raw_bytes(), peer) {
            Ok(_) => Ok(true),
            // The autopilot is not up yet (ICMP port unreachable): the datagram is lost, as on a radio.
            Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => Ok(false),
            Err(e) => Err(e),
        }
    }

    /// HEARTBEAT: MAV_TYPE_SUBMARINE, MAV_AUTOPILOT_INVALID (not an autopilot).
    pub fn send_heartbeat(&mut self) -> io::Result<bool> {
        let msg = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_SUBMARINE,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        });
        let sent = self.send(&msg)?;
        self.stats.heartbeats_out += u64::from(sent);
        Ok(sent)
    }

    /// ODOMETRY (#331) of one sample.
    pub fn send_odometry(&mut self, s: &SensorSample) -> io::Result<bool> {
        let msg = MavMessage::ODOMETRY(odometry(s));
        let sent = self.send(&msg)?;
        self.stats.odometry_out += u64::from(sent);
        Ok(sent)
    }

    fn set_timeout(
        socket: &UdpSocket,
        cached: &mut Option<Option<Duration>>,
        t: Option<Duration>,
    ) -> io::Result<()> {
        if *cached == Some(t) {
            return Ok(());
        }
        match t {
            None => socket.set_nonblocking(true)?,
            Some(d) => {
                socket.set_nonblocking(false)?;
                socket.set_read_timeout(Some(d.max(Duration::from_micros(1))))?;
            }
        }
        *cached = Some(t);
        Ok(())
    }

    /// Receives one datagram (waiting at most `timeout`; None = do not wait) and appends its
    /// group-0 actuator commands to `out`. Ok(false) when nothing arrived.
    pub fn recv(&mut self, timeout: Option<Duration>, out: &mut Vec<Command>) -> io::Result<bool> {
        let socket = match &mut self.io {
            Io::Udp(socket) => socket,
            Io::Stream(s) => {
                if !s.read(timeout, &mut self.buf)? {
                    return Ok(false);
                }
                let mut junk = 0;
                while let Some(frame) = s.next_frame(&mut junk) {
                    let (ok, _) = decode(&frame, out);
                    if ok == 0 {
                        junk += 1;
                        s.refuse(frame);
                    }
                }
                self.stats.datagrams_in += 1;
                self.stats.garbage += junk;
                return Ok(true);
            }
        };
        Self::set_timeout(socket, &mut self.timeout, timeout)?;
        let (n, from) = match socket.recv_from(&mut self.buf) {
            Ok(x) => x,
            // ICMP port unreachable from an autopilot not up yet surfaces as refused or reset.
            Err(e)
                if crate::stream::nothing_yet(&e)
                    || matches!(
                        e.kind(),
                        io::ErrorKind::ConnectionRefused | io::ErrorKind::ConnectionReset
                    ) =>
            {
                return Ok(false);
            }
            Err(e) => return Err(e),
        };
        self.stats.datagrams_in += 1;
        if !self.fixed_peer {
            self.peer = Some(from);
        }
        let (frames, bad) = decode(&self.buf[..n], out);
        self.stats.garbage += bad + u64::from(frames == 0 && bad == 0);
        Ok(true)
    }
}

/// Decodes every frame of one datagram; returns (frames decoded, frames that failed).
fn decode(bytes: &[u8], out: &mut Vec<Command>) -> (u64, u64) {
    let mut reader = MavlinkReader::with_capacity(bytes.len(), bytes);
    let (mut ok, mut bad) = (0u64, 0u64);
    loop {
        match reader.read_any_message::<MavMessage>() {
            Ok((_, msg)) => {
                ok += 1;
                if let MavMessage::SET_ACTUATOR_CONTROL_TARGET(m) = msg {
                    let for_us = m.target_system == 0 || m.target_system == SYSTEM_ID;
                    if m.group_mlx == 0 && for_us {
                        out.push(Command {
                            time_usec: m.time_usec,
                            controls: m.controls,
                        });
                    }
                }
            }
            Err(mavlink::error::MessageReadError::Io(_)) => break,
            Err(_) => bad += 1,
        }
    }
    (ok, bad)
}

/// ODOMETRY from a sample: MAV_FRAME_LOCAL_NED pose, MAV_FRAME_BODY_FRD twist; covariances
/// are the 6x6 upper-right triangles, row-major, diagonal at 0, 6, 11, 15, 18, 20.
pub fn odometry(s: &SensorSample) -> ODOMETRY_DATA {
    let q = s.quaternion_wxyz();
    let mut pose = [0.0f32; 21];
    let mut twist = [0.0f32; 21];
    for idx in [0usize, 6, 11] {
        pose[idx] = s.position_var_m2 as f32;
        twist[idx] = s.velocity_var_m2ps2 as f32;
    }
    pose[15] = s.roll_pitch_var_rad2 as f32;
    pose[18] = s.roll_pitch_var_rad2 as f32;
    pose[20] = s.yaw_var_rad2 as f32;
    for idx in [15, 18, 20] {
        twist[idx] = s.rate_var_rad2ps2 as f32;
    }
    ODOMETRY_DATA {
        time_usec: s.time_usec,
        x: s.position_ned_m[0] as f32,
        y: s.position_ned_m[1] as f32,
        z: s.position_ned_m[2] as f32,
        q: [q[0] as f32, q[1] as f32, q[2] as f32, q[3] as f32],
        vx: s.velocity_body_mps[0] as f32,
        vy: s.velocity_body_mps[1] as f32,
        vz: s.velocity_body_mps[2] as f32,
        rollspeed: s.rates_body_radps[0] as f32,
        pitchspeed: s.rates_body_radps[1] as f32,
        yawspeed: s.rates_body_radps[2] as f32,
        pose_covariance: pose,
        velocity_covariance: twist,
        frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
        child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
        reset_counter: 0,
        estimator_type: MavEstimatorType::MAV_ESTIMATOR_TYPE_NAIVE,
        quality: 100,
    }
}
