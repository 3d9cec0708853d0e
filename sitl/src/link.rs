//! MAVLink 2 over one blocking `std::net::UdpSocket`: the only module that names MAVLink
//! types. SI/NED [`SensorSample`]s become ODOMETRY here; SET_ACTUATOR_CONTROL_TARGET becomes
//! a [`Command`].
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
    #[error("bad URL `{url}`: {reason} (expected udpout:HOST:PORT or udpin:HOST:PORT)")]
    BadUrl { url: String, reason: String },
    #[error("{what}: {source}")]
    Io {
        what: String,
        #[source]
        source: io::Error,
    },
}

/// Where the autopilot is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Endpoint {
    /// Send to this address from an ephemeral port; accept replies from anyone.
    UdpOut(SocketAddr),
    /// Bind this address; answer whoever sent last.
    UdpIn(SocketAddr),
}

impl Endpoint {
    /// Parses `udpout:HOST:PORT` or `udpin:HOST:PORT` (HOST may be a name).
    pub fn parse(url: &str) -> Result<Endpoint, LinkError> {
        let bad = |reason: &str| LinkError::BadUrl {
            url: url.to_string(),
            reason: reason.to_string(),
        };
        let (scheme, rest) = url.split_once(':').ok_or_else(|| bad("no scheme"))?;
        if rest.rsplit_once(':').is_none() {
            return Err(bad("no port"));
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

/// The UDP link to the autopilot.
#[derive(Debug)]
pub struct Link {
    socket: UdpSocket,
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
        let (socket, peer, fixed_peer) = match ep {
            Endpoint::UdpOut(a) => {
                let local: SocketAddr = if a.is_ipv4() {
                    SocketAddr::from(([0, 0, 0, 0], 0))
                } else {
                    SocketAddr::from(([0u16; 8], 0))
                };
                let s =
                    UdpSocket::bind(local).map_err(io_err("cannot bind an ephemeral UDP port"))?;
                (s, Some(a), true)
            }
            Endpoint::UdpIn(a) => {
                let s = UdpSocket::bind(a).map_err(io_err(format!("cannot bind {a}")))?;
                (s, None, false)
            }
        };
        Ok(Link {
            socket,
            peer,
            fixed_peer,
            sequence: 0,
            buf: vec![0; 65536],
            timeout: None,
            stats: LinkStats::default(),
        })
    }

    /// Local address of the socket.
    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    /// Whom we send to (None before an udpin peer has spoken).
    pub fn peer(&self) -> Option<SocketAddr> {
        self.peer
    }

    fn send(&mut self, msg: &MavMessage) -> io::Result<bool> {
        let Some(peer) = self.peer else {
            return Ok(false);
        };
        let header = MavHeader {
            system_id: u32::from(SYSTEM_ID),
            component_id: COMPONENT_ID,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message(header, msg);
        match self.socket.send_to(raw.raw_bytes(), peer) {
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

    fn set_timeout(&mut self, t: Option<Duration>) -> io::Result<()> {
        if self.timeout == Some(t) {
            return Ok(());
        }
        match t {
            None => self.socket.set_nonblocking(true)?,
            Some(d) => {
                self.socket.set_nonblocking(false)?;
                self.socket
                    .set_read_timeout(Some(d.max(Duration::from_micros(1))))?;
            }
        }
        self.timeout = Some(t);
        Ok(())
    }

    /// Receives one datagram (waiting at most `timeout`; None = do not wait) and appends its
    /// group-0 actuator commands to `out`. Ok(false) when nothing arrived.
    pub fn recv(&mut self, timeout: Option<Duration>, out: &mut Vec<Command>) -> io::Result<bool> {
        self.set_timeout(timeout)?;
        let (n, from) = match self.socket.recv_from(&mut self.buf) {
            Ok(x) => x,
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock
                        | io::ErrorKind::TimedOut
                        | io::ErrorKind::Interrupted
                        | io::ErrorKind::ConnectionRefused
                        | io::ErrorKind::ConnectionReset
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
