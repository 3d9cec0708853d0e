//! The daemon's receive path without sockets: datagram bytes -> `codec` decoder ->
//! `link::convert` -> [`Core`], through the daemon's own `daemon::dispatch` on the GCS link
//! and as `src/daemon/vehicle.rs` decodes the vehicle link, with the invariants every
//! handler must keep checked on each output. Shared by `tests/proptest_core.rs` and the cargo-fuzz target
//! (`fuzz/fuzz_targets/decode_handle.rs`, which includes this file by path).
//!
//! A violated invariant panics with the reason, which is what both the property test and the
//! fuzzer report.

#![allow(dead_code)]

use std::time::{Duration, Instant};

use holdfast::daemon::core::{Core, Outputs, Redesign, Sender, Step, TickOut};
use holdfast::daemon::dispatch::{self, Admission, Handled};
use holdfast::link::LinkStats;
use holdfast::link::codec::Decoder;
use holdfast::link::convert::{self, OdometryAssembler, VehicleFrame};
use holdfast::mission::MissionOutput;
use holdfast::types::{GcsOut, GcsRequest, ThrusterCommand};

/// The ground station the harness speaks as.
pub const SENDER: Sender = Sender {
    system: 255,
    component: 190,
};

/// A sample at rest at the origin.
pub fn still(time_usec: u64) -> holdfast::types::Odometry {
    holdfast::types::Odometry {
        time_usec,
        position_ned_m: nalgebra::Vector3::zeros(),
        roll_rad: 0.0,
        pitch_rad: 0.0,
        yaw_rad: 0.0,
        velocity_body_mps: nalgebra::Vector3::zeros(),
        rates_body_radps: nalgebra::Vector3::zeros(),
        position_variance_m2: None,
        yaw_variance_rad2: None,
        velocity_variance: None,
    }
}

/// Most GCS messages one request may produce: a PARAM_REQUEST_LIST answers the whole table,
/// anything else a handful.
pub fn max_outputs(core: &Core) -> usize {
    core.params().count() as usize + 16
}

/// A thruster command is finite, in [-1, 1], at most 8 channels, unused channels zero.
pub fn check_command(cmd: &ThrusterCommand) {
    assert!(cmd.count <= 8, "thruster count {} > 8", cmd.count);
    for (i, c) in cmd.controls.iter().enumerate() {
        assert!(
            c.is_finite() && (-1.0..=1.0).contains(c),
            "thruster {i} command {c} not finite in [-1, 1]: {cmd:?}"
        );
        if i >= cmd.count {
            assert_eq!(*c, 0.0, "unused channel {i} non-zero: {cmd:?}");
        }
    }
}

fn check_gcs_out(o: &GcsOut) {
    if let GcsOut::StatusText { text, .. } = o {
        // STATUSTEXT carries 50 bytes per chunk; the encoder splits, but a runaway text is
        // a bug (it would be a flood amplifier).
        assert!(text.len() <= 500, "STATUSTEXT of {} bytes", text.len());
    }
    // Every message must encode without panicking.
    let _ = convert::to_gcs(o);
}

/// The number of COMMAND_ACKs a request owes: one for anything with a command number.
pub fn acks_owed(req: &GcsRequest, ack: Option<u16>) -> Option<u16> {
    match req {
        GcsRequest::Arm { .. } | GcsRequest::Disarm { .. } => Some(ack.unwrap_or(400)),
        GcsRequest::SetMode(_) | GcsRequest::SetModeUnknown { .. } => Some(ack.unwrap_or(176)),
        GcsRequest::Command { id, .. } => Some(ack.unwrap_or(*id)),
        _ => ack,
    }
}

/// Checks the outputs of one GCS request.
pub fn check_gcs_outputs(core: &Core, req: &GcsRequest, ack: Option<u16>, o: &Outputs) {
    let acks: Vec<u16> = o
        .out
        .iter()
        .filter_map(|(_, m)| match m {
            GcsOut::CommandAck { command, .. } => Some(*command),
            _ => None,
        })
        .collect();
    match acks_owed(req, ack) {
        Some(c) => assert_eq!(acks, vec![c], "{req:?} (ack {ack:?}): want exactly one ACK"),
        None => assert!(acks.is_empty(), "{req:?}: unexpected ACKs {acks:?}"),
    }
    assert!(
        o.out.len() <= max_outputs(core),
        "{req:?}: {} outputs",
        o.out.len()
    );
    assert!(
        o.intervals.len() <= 8,
        "{} interval requests",
        o.intervals.len()
    );
    assert!(o.mission.len() <= 4, "{} mission replies", o.mission.len());
    if let Some(c) = &o.command {
        check_command(c);
    }
    for (_, m) in &o.out {
        check_gcs_out(m);
    }
    check_mission_outputs(&o.mission);
}

fn check_mission_outputs(m: &[MissionOutput]) {
    for x in m {
        let _ = convert::mission_to_gcs(x);
    }
}

pub fn check_step(s: &Step, must_answer: bool) {
    if must_answer {
        assert!(
            s.command.is_some(),
            "a sample with a time stamp went unanswered"
        );
    }
    if let Some(c) = &s.command {
        check_command(c);
    }
    assert!(s.out.len() <= 32, "{} outputs from one sample", s.out.len());
    for m in &s.out {
        check_gcs_out(m);
    }
}

pub fn check_tick(t: &TickOut) {
    if let Some(c) = &t.command {
        check_command(c);
    }
    assert!(t.out.len() <= 64, "{} outputs from one tick", t.out.len());
    assert!(t.mission.len() <= 64, "{} mission retries", t.mission.len());
    for m in &t.out {
        check_gcs_out(m);
    }
    check_mission_outputs(&t.mission);
}

/// The core with both links' decoders, as the daemon holds them.
pub struct Harness {
    pub core: Core,
    pub gcs_decoder: Decoder,
    pub vehicle_decoder: Decoder,
    pub assembler: OdometryAssembler,
    /// Designs asked for (weight changes, the gain schedule), waiting to be run by
    /// [`Harness::finish_redesigns`].
    pub redesigns: Vec<Redesign>,
    pub base: Instant,
    pub now_ms: u64,
    /// Counters for the caller: requests handled, commands produced.
    pub handled: u64,
    pub commands: u64,
    /// The last thruster command a vehicle datagram produced.
    pub last_command: Option<ThrusterCommand>,
}

impl Harness {
    pub fn new(core: Core) -> Harness {
        Harness {
            core,
            gcs_decoder: Decoder::new(),
            vehicle_decoder: Decoder::new(),
            assembler: OdometryAssembler::new(50),
            redesigns: Vec::new(),
            base: Instant::now(),
            now_ms: 0,
            handled: 0,
            commands: 0,
            last_command: None,
        }
    }

    /// A core that has fused a few samples, is armed and holds position, so the control law
    /// (not only the disarmed zero-thrust path) is exercised.
    pub fn armed(core: Core) -> Harness {
        let mut h = Harness::new(core);
        for k in 1..=5u64 {
            let s = h.core.on_odometry(h.now(), &still(k * 20_000));
            check_step(&s, true);
            h.advance(20);
        }
        h.gcs(SENDER, GcsRequest::Arm { force: false }, None);
        h.gcs(
            SENDER,
            GcsRequest::SetMode(holdfast::types::Mode::PosHold),
            None,
        );
        h
    }

    pub fn now(&self) -> Instant {
        self.base + Duration::from_millis(self.now_ms)
    }

    pub fn advance(&mut self, ms: u64) {
        self.now_ms = self.now_ms.saturating_add(ms).min(1 << 40);
    }

    /// One GCS request straight into the core (as `daemon::dispatch` does after conversion).
    pub fn gcs(&mut self, sender: Sender, req: GcsRequest, ack: Option<u16>) {
        let now = self.now();
        let o = self.core.on_gcs(now, sender, req.clone(), ack);
        check_gcs_outputs(&self.core, &req, ack, &o);
        self.absorb(o);
    }

    fn absorb(&mut self, o: Outputs) {
        self.handled += 1;
        self.asked(o.redesign);
    }

    fn asked(&mut self, r: Option<Redesign>) {
        if let Some(r) = r {
            assert!(
                self.redesigns.is_empty(),
                "a second re-design while one is in flight"
            );
            self.redesigns.push(r);
        }
    }

    /// Runs the pending re-design (the server does it on a blocking thread) and any it
    /// starts; what the swaps said.
    pub fn finish_redesigns(&mut self) -> Vec<GcsOut> {
        let mut said = Vec::new();
        while let Some(r) = self.redesigns.pop() {
            let result = r.run();
            let o = self.core.finish_redesign(r, result);
            assert!(o.out.len() <= max_outputs(&self.core));
            for (_, m) in &o.out {
                check_gcs_out(m);
            }
            said.extend(o.out.iter().map(|(_, m)| m.clone()));
            self.absorb(o);
        }
        said
    }

    /// The 10 Hz tick; a design the gain schedule asks for waits in
    /// [`Harness::redesigns`].
    pub fn tick(&mut self) -> TickOut {
        let now = self.now();
        let mut t = self.core.tick(now, 0, &LinkStats::default(), 0);
        check_tick(&t);
        self.asked(t.redesign.take());
        t
    }

    /// A datagram on the GCS link, through the daemon's own dispatch (no signing).
    pub fn gcs_datagram(&mut self, bytes: &[u8]) {
        let now = self.now();
        let handled = dispatch::gcs_datagram(
            &mut self.core,
            &mut self.gcs_decoder,
            Admission::Open,
            now,
            bytes,
            || 0,
        );
        for h in handled {
            match h {
                Handled::Request {
                    request,
                    ack,
                    outputs,
                } => {
                    check_gcs_outputs(&self.core, &request, ack, &outputs);
                    self.absorb(outputs);
                }
                Handled::Mission(o) => {
                    // A mission message owes no COMMAND_ACK, as a parameter list does not.
                    check_gcs_outputs(&self.core, &GcsRequest::ParamRequestList, None, &o);
                    self.absorb(o);
                }
                // Needs a key (`--signing-key`); without one it is answered by the server.
                Handled::SetupSigning(_) => {}
            }
        }
    }

    /// A datagram on the vehicle link, as `vehicle.rs` and the control thread handle it.
    pub fn vehicle_datagram(&mut self, bytes: &[u8]) {
        let now = self.now();
        for frame in self.vehicle_decoder.decode(bytes).into_iter().flatten() {
            let (step, must_answer) = match convert::vehicle_frame(&frame) {
                VehicleFrame::Odometry(Ok(o)) => (self.core.on_odometry(now, &o), true),
                VehicleFrame::Odometry(Err((t, e))) => {
                    (self.core.on_refused(now, Some(t), &e.to_string()), true)
                }
                VehicleFrame::SplitOdometry => match self.assembler.push(&frame) {
                    Some(Ok(o)) => (self.core.on_odometry(now, &o), true),
                    Some(Err(e)) => (self.core.on_refused(now, None, &e.to_string()), false),
                    None => continue,
                },
                VehicleFrame::Other => continue,
            };
            check_step(&step, must_answer);
            self.commands += u64::from(step.command.is_some());
            if step.command.is_some() {
                self.last_command = step.command;
            }
        }
    }
}

/// Encodes a MAVLink 2 frame by hand: any message id, any payload bytes (so out-of-range
/// enums, NaN and unterminated strings reach the decoder), correct CRC for known ids.
pub fn frame_v2(sys: u8, comp: u8, seq: u8, msg_id: u32, payload: &[u8]) -> Vec<u8> {
    let payload = &payload[..payload.len().min(255)];
    let mut f = vec![
        0xFD,
        payload.len() as u8,
        0,
        0,
        seq,
        sys,
        comp,
        (msg_id & 0xFF) as u8,
        ((msg_id >> 8) & 0xFF) as u8,
        ((msg_id >> 16) & 0xFF) as u8,
    ];
    f.extend_from_slice(payload);
    let extra = <mavlink::dialects::common::MavMessage as mavlink::Message>::extra_crc(msg_id);
    let crc = crc_x25(&f[1..], extra);
    f.extend_from_slice(&crc.to_le_bytes());
    f
}

/// MAVLink's CRC-16/MCRF4XX over `bytes` then the CRC_EXTRA byte.
pub fn crc_x25(bytes: &[u8], extra: u8) -> u16 {
    let mut crc: u16 = 0xFFFF;
    for &b in bytes.iter().chain(std::iter::once(&extra)) {
        let mut tmp = b ^ (crc & 0xFF) as u8;
        tmp ^= tmp << 4;
        crc = (crc >> 8) ^ (u16::from(tmp) << 8) ^ (u16::from(tmp) << 3) ^ (u16::from(tmp) >> 4);
    }
    crc
}

/// Message ids the daemon acts on (GCS and vehicle side), for generators.
pub const INTERESTING_IDS: &[u32] = &[
    0,   // HEARTBEAT
    11,  // SET_MODE
    20,  // PARAM_REQUEST_READ
    21,  // PARAM_REQUEST_LIST
    23,  // PARAM_SET
    30,  // ATTITUDE
    32,  // LOCAL_POSITION_NED
    38,  // MISSION_WRITE_PARTIAL_LIST
    39,  // MISSION_ITEM
    40,  // MISSION_REQUEST
    41,  // MISSION_SET_CURRENT
    43,  // MISSION_REQUEST_LIST
    44,  // MISSION_COUNT
    45,  // MISSION_CLEAR_ALL
    47,  // MISSION_ACK
    48,  // SET_GPS_GLOBAL_ORIGIN
    51,  // MISSION_REQUEST_INT
    66,  // REQUEST_DATA_STREAM
    69,  // MANUAL_CONTROL
    73,  // MISSION_ITEM_INT
    75,  // COMMAND_INT
    76,  // COMMAND_LONG
    84,  // SET_POSITION_TARGET_LOCAL_NED
    111, // TIMESYNC
    331, // ODOMETRY
    512, // (unknown to common: exercises unknown ids)
    12_345,
];
