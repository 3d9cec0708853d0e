//! Mission store, mission protocol and mission executor: one pure, synchronous state machine.
//!
//! Time is an input (`now`, a [`Duration`] since an arbitrary epoch); nothing here names a
//! MAVLink type: `link::convert` turns MISSION_* messages into [`MissionInput`] and
//! [`MissionOutput`] back into messages.
//!
//! # Protocol (mavlink.io "Mission Protocol", MISSION_INT variant only)
//! - **Upload**: MISSION_COUNT(n) → we send MISSION_REQUEST_INT(0) … (n-1), each answered by a
//!   MISSION_ITEM_INT → MISSION_ACK(ACCEPTED) and [`MissionOutput::Stored`]. We never request with
//!   the deprecated MISSION_REQUEST (MAVSDK refuses to answer it). The stored mission is replaced
//!   only when every item arrived and validated; a failed upload leaves the old one.
//!   - If the expected item does not arrive within [`ProtocolConfig::item_timeout`] (1.5 s, the
//!     spec default) the request is resent, up to [`ProtocolConfig::max_retries`] times (5, as
//!     QGC); then MISSION_ACK(OPERATION_CANCELLED) and the upload is abandoned.
//!   - An item with a lower seq than expected (a duplicate) is ignored; one with a higher seq
//!     makes us re-request the expected one (not counted as a retry).
//!   - A new MISSION_COUNT from the uploading peer restarts the upload; count 0 clears the
//!     mission (ACK ACCEPTED); count above [`ProtocolConfig::max_items`] → ACK NO_SPACE.
//!   - An item that cannot be stored ends the upload with its error: unsupported command →
//!     UNSUPPORTED, unsupported frame → UNSUPPORTED_FRAME, NaN/out-of-range param →
//!     INVALID_PARAMx, global frame without a [`LocalOrigin`] → DENIED (with a
//!     [`MissionOutput::Notice`] saying why).
//! - **Download**: MISSION_REQUEST_LIST → MISSION_COUNT; each MISSION_REQUEST_INT (or legacy
//!   MISSION_REQUEST) is answered with MISSION_ITEM_INT; the peer's MISSION_ACK ends it. The
//!   vehicle side of a download is passive (the GCS retries); it is forgotten after
//!   `item_timeout × (max_retries + 1)` without a message from that peer. A request outside a
//!   download for an existing seq is still answered (a GCS whose final ACK was lost may re-ask);
//!   a seq past the end is answered MISSION_ACK(INVALID_SEQUENCE).
//! - **Clear**: MISSION_CLEAR_ALL (type MISSION or ALL) → ACK ACCEPTED.
//! - **Set current**: MISSION_SET_CURRENT / MAV_CMD_DO_SET_MISSION_CURRENT → MISSION_CURRENT
//!   (the old seq and a notice if the seq does not exist).
//! - **Mission types**: only MISSION is stored. FENCE and RALLY requests (count, request list,
//!   clear) are answered MISSION_ACK(UNSUPPORTED) with the same mission_type, never mistaken for
//!   missions; ALL is accepted only by CLEAR_ALL (which clears the mission, the only thing we
//!   have). Items and requests whose mission_type is not MISSION are ignored.
//! - **One upload at a time.** While an upload from one peer is in progress, a MISSION_COUNT,
//!   MISSION_REQUEST_LIST or MISSION_CLEAR_ALL from a *different* peer is refused with
//!   MISSION_ACK(DENIED) (that GCS retries later; a stalled upload expires after its
//!   timeouts). A download locks nobody out: it is read-only and its vehicle side is passive,
//!   so a new transaction replaces it. The same peer may restart or cancel (a MISSION_ACK with an error
//!   from the uploading peer cancels its upload).
//!
//! # Executor (AUTO)
//! [`Mission::step`] takes the estimated pose and returns the target pose of the current item
//! and events: [`ExecEvent::Reached`] when the vehicle first comes within the acceptance
//! radius (param2; 0 means [`DEFAULT_ACCEPTANCE_RADIUS_M`] = 0.5 m), then it holds there
//! for `hold_s` (NAV_WAYPOINT param1) or `time_s` (NAV_LOITER_TIME param1) *while inside the
//! radius* (leaving the radius restarts the hold clock, no second Reached), or forever
//! (NAV_LOITER_UNLIM). Yaw comes from param4 (degrees on the wire); NaN keeps the heading the
//! vehicle had when the item became current. After the last item: [`ExecEvent::Finished`]
//! (the daemon switches to POSHOLD) and the target stays on the last item. An item with
//! autocontinue = 0 pauses the mission there when it completes (target held, state PAUSED).
//! Distances are horizontal unless [`MissionConfig::depth_controlled`].

use std::time::Duration;

/// MAV_CMD_NAV_WAYPOINT: param1 hold time s, param2 acceptance radius m, param3 pass radius
/// (ignored), param4 yaw deg (NaN = keep heading).
pub const CMD_NAV_WAYPOINT: u16 = 16;
/// MAV_CMD_NAV_LOITER_UNLIM: param4 yaw deg (NaN = keep heading); params 1-3 unused.
pub const CMD_NAV_LOITER_UNLIM: u16 = 17;
/// MAV_CMD_NAV_LOITER_TIME: param1 time s (counted once the point is reached); param2-4
/// (heading required, radius, xtrack) are fixed-wing only and ignored.
pub const CMD_NAV_LOITER_TIME: u16 = 19;

/// Acceptance radius used when an item gives 0 (QGC's default for a waypoint).
pub const DEFAULT_ACCEPTANCE_RADIUS_M: f64 = 0.5;
/// Largest accepted acceptance radius; larger values are refused as INVALID_PARAM2.
pub const MAX_ACCEPTANCE_RADIUS_M: f64 = 1000.0;
/// Largest accepted hold / loiter time (one day); larger values are INVALID_PARAM1.
pub const MAX_HOLD_S: f64 = 86_400.0;
/// Global items farther than this from the [`LocalOrigin`] are refused (the flat-earth
/// conversion is meant for operating areas of a few km; see [`LocalOrigin`]).
pub const MAX_ORIGIN_DISTANCE_M: f64 = 10_000.0;

/// Which plan a mission message is about (mirrors MAV_MISSION_TYPE).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MissionType {
    Mission,
    Fence,
    Rally,
    /// Only meaningful in MISSION_CLEAR_ALL.
    All,
}

/// Outcome of a mission transaction; mirrors MAV_MISSION_RESULT value for value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MissionResult {
    Accepted,
    Error,
    UnsupportedFrame,
    Unsupported,
    NoSpace,
    Invalid,
    InvalidParam1,
    InvalidParam2,
    InvalidParam3,
    InvalidParam4,
    InvalidParam5X,
    InvalidParam6Y,
    InvalidParam7,
    InvalidSequence,
    Denied,
    OperationCancelled,
}

/// A mission peer: the MAVLink system/component that sent a message, plus an opaque link id
/// the daemon chooses (e.g. its peer-table index) so replies go back where the request came
/// from even when two scripts share 255/0.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Peer {
    pub system: u8,
    pub component: u8,
    pub link: u32,
}

/// What an item does.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum MissionCommand {
    /// NAV_WAYPOINT. `acceptance_radius_m` 0 = [`DEFAULT_ACCEPTANCE_RADIUS_M`] (kept as sent, so
    /// a download returns what was uploaded). `yaw_rad` `None` = keep the heading.
    Waypoint {
        hold_s: f64,
        acceptance_radius_m: f64,
        yaw_rad: Option<f64>,
    },
    /// NAV_LOITER_TIME: hold `time_s` within the default radius, heading kept (its param4 is
    /// the fixed-wing xtrack flag, not a yaw).
    LoiterTime { time_s: f64 },
    /// NAV_LOITER_UNLIM: hold forever within the default radius.
    LoiterUnlimited { yaw_rad: Option<f64> },
}

/// Altitude reference of a global item.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum AltitudeRef {
    /// MAV_FRAME_GLOBAL(_INT): metres above mean sea level (up positive).
    Amsl,
    /// MAV_FRAME_GLOBAL_RELATIVE_ALT(_INT): metres above home, which is the [`LocalOrigin`].
    RelativeToHome,
}

/// Where an item is; global items are kept as sent and converted to NED when executed.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum ItemFrame {
    /// MAV_FRAME_LOCAL_NED: [north, east, down] in metres from the local origin.
    LocalNed { position_ned_m: [f64; 3] },
    Global {
        lat_deg: f64,
        lon_deg: f64,
        alt_m: f64,
        alt_ref: AltitudeRef,
    },
}

/// One stored mission item.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MissionItem {
    pub seq: u16,
    pub command: MissionCommand,
    pub frame: ItemFrame,
    pub autocontinue: bool,
}

/// Why the link layer could not turn a MISSION_ITEM_INT into a [`MissionItem`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ItemRejection {
    /// A MAV_CMD other than 16, 17, 19 (also ones the dialect does not know).
    UnsupportedCommand { command: u16 },
    /// A frame other than LOCAL_NED, GLOBAL(_INT), GLOBAL_RELATIVE_ALT(_INT) (raw number).
    UnsupportedFrame { frame: u8 },
}

/// Geodetic origin of the local NED frame.
///
/// Flat-earth conversion with the WGS-84 radii of curvature at the origin latitude φ0:
/// `north = (φ - φ0) · R_M`, `east = (λ - λ0) · R_N · cos φ0`, `down = -(alt - alt0)` (AMSL) or
/// `-alt` (relative to home = origin), with `R_M = a(1-e²)/(1-e² sin²φ0)^1.5` and
/// `R_N = a/√(1-e² sin²φ0)`. The inverse is exact (round trips to floating-point precision).
/// Against a true local tangent plane it errs by about `d² · tan φ0 / (2R)` horizontally
/// (≈ 8 cm at d = 1 km, ≈ 8 m at 10 km, at 45° latitude) and ignores the `d²/(2R)` drop of
/// the surface: meant for areas of a few km, items beyond [`MAX_ORIGIN_DISTANCE_M`] are refused;
/// not for |lat| > 85°.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LocalOrigin {
    pub lat_deg: f64,
    pub lon_deg: f64,
    /// Altitude of the origin above mean sea level, m.
    pub alt_m: f64,
}

const WGS84_A_M: f64 = 6_378_137.0;
const WGS84_E2: f64 = 6.694_379_990_14e-3;

impl LocalOrigin {
    fn radii_m(&self) -> (f64, f64) {
        let s = self.lat_deg.to_radians().sin();
        let w = 1.0 - WGS84_E2 * s * s;
        let r_m = WGS84_A_M * (1.0 - WGS84_E2) / (w * w.sqrt());
        let r_n = WGS84_A_M / w.sqrt();
        (r_m, r_n)
    }

    /// Global position → local NED metres.
    pub fn to_ned(&self, lat_deg: f64, lon_deg: f64, alt_m: f64, alt_ref: AltitudeRef) -> [f64; 3] {
        let (r_m, r_n) = self.radii_m();
        let north = (lat_deg - self.lat_deg).to_radians() * r_m;
        let east = (lon_deg - self.lon_deg).to_radians() * r_n * self.lat_deg.to_radians().cos();
        let down = match alt_ref {
            AltitudeRef::Amsl => -(alt_m - self.alt_m),
            AltitudeRef::RelativeToHome => -alt_m,
        };
        [north, east, down]
    }

    /// Local NED metres → (lat_deg, lon_deg, alt_m) in the given altitude reference.
    pub fn to_global(&self, ned_m: [f64; 3], alt_ref: AltitudeRef) -> (f64, f64, f64) {
        let (r_m, r_n) = self.radii_m();
        let lat = self.lat_deg + (ned_m[0] / r_m).to_degrees();
        let lon = self.lon_deg + (ned_m[1] / (r_n * self.lat_deg.to_radians().cos())).to_degrees();
        let alt = match alt_ref {
            AltitudeRef::Amsl => self.alt_m - ned_m[2],
            AltitudeRef::RelativeToHome => -ned_m[2],
        };
        (lat, lon, alt)
    }
}

impl ItemFrame {
    /// The item's position in local NED, `None` for a global item without an origin.
    pub fn to_ned(&self, origin: Option<&LocalOrigin>) -> Option<[f64; 3]> {
        match *self {
            ItemFrame::LocalNed { position_ned_m } => Some(position_ned_m),
            ItemFrame::Global {
                lat_deg,
                lon_deg,
                alt_m,
                alt_ref,
            } => origin.map(|o| o.to_ned(lat_deg, lon_deg, alt_m, alt_ref)),
        }
    }
}

/// Timeouts and bounds of the protocol.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProtocolConfig {
    /// Wait for an item before re-requesting it (mavlink.io default 1500 ms).
    pub item_timeout: Duration,
    /// Re-requests before an upload is abandoned (QGC uses 5).
    pub max_retries: u8,
    /// Largest mission accepted; larger counts are answered NO_SPACE.
    pub max_items: u16,
}

impl Default for ProtocolConfig {
    fn default() -> Self {
        Self {
            item_timeout: Duration::from_millis(1500),
            max_retries: 5,
            max_items: 512,
        }
    }
}

/// Configuration of the whole mission module.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MissionConfig {
    pub protocol: ProtocolConfig,
    /// Measure acceptance distances in 3-D (true) or horizontally (false: the vehicle does not
    /// control depth, as in the default 3-DOF set-up).
    pub depth_controlled: bool,
}

/// One mission message from a GCS, already decoded by `link::convert`.
#[derive(Debug, Clone, PartialEq)]
pub enum MissionInput {
    /// MISSION_COUNT: start an upload.
    Count {
        from: Peer,
        count: u16,
        mission_type: MissionType,
    },
    /// MISSION_ITEM_INT (or an undecodable one, with its raw seq, as `Err`).
    Item {
        from: Peer,
        seq: u16,
        mission_type: MissionType,
        item: Result<MissionItem, ItemRejection>,
    },
    /// MISSION_REQUEST_LIST: start a download.
    RequestList {
        from: Peer,
        mission_type: MissionType,
    },
    /// MISSION_REQUEST_INT, or (`legacy`) the deprecated MISSION_REQUEST; both answered with
    /// MISSION_ITEM_INT.
    Request {
        from: Peer,
        seq: u16,
        mission_type: MissionType,
        legacy: bool,
    },
    /// MISSION_ACK from a GCS (ends a download, or cancels an upload if not ACCEPTED).
    Ack {
        from: Peer,
        result: MissionResult,
        mission_type: MissionType,
    },
    /// MISSION_CLEAR_ALL.
    ClearAll {
        from: Peer,
        mission_type: MissionType,
    },
    /// MISSION_SET_CURRENT or MAV_CMD_DO_SET_MISSION_CURRENT (for the command's COMMAND_ACK
    /// use [`Mission::set_current`]).
    SetCurrent { seq: u16 },
    /// Time passes (call at least every ~100 ms for timely retries).
    Tick,
}

/// MISSION_CURRENT mission_state (mirrors MISSION_STATE).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MissionRunState {
    NoMission,
    NotStarted,
    Active,
    Paused,
    Complete,
}

/// What the protocol wants sent or done.
#[derive(Debug, Clone, PartialEq)]
pub enum MissionOutput {
    /// MISSION_COUNT to `to`.
    SendCount {
        to: Peer,
        count: u16,
        mission_type: MissionType,
    },
    /// MISSION_REQUEST_INT (never the deprecated MISSION_REQUEST).
    SendRequest {
        to: Peer,
        seq: u16,
        mission_type: MissionType,
    },
    /// MISSION_ITEM_INT; `current` is the MISSION_ITEM_INT current flag.
    SendItem {
        to: Peer,
        item: MissionItem,
        current: bool,
    },
    SendAck {
        to: Peer,
        result: MissionResult,
        mission_type: MissionType,
    },
    /// MISSION_CURRENT (broadcast) after a change; the daemon also streams
    /// [`Mission::current_status`] at 1 Hz.
    SendCurrent {
        seq: u16,
        total: u16,
        state: MissionRunState,
    },
    /// The stored mission changed (upload, clear): persist it atomically. The executor has
    /// restarted at item 0.
    Stored(Vec<MissionItem>),
    /// Why a request was refused, for a STATUSTEXT.
    Notice(String),
}

/// The current estimated pose the executor needs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub position_ned_m: [f64; 3],
    pub yaw_rad: f64,
}

/// Target pose of the current item.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetPose {
    pub seq: u16,
    pub position_ned_m: [f64; 3],
    pub yaw_rad: f64,
}

/// Executor events of one step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExecEvent {
    /// First arrival within the acceptance radius (MISSION_ITEM_REACHED).
    Reached { seq: u16 },
    /// The current item changed (MISSION_CURRENT on change).
    Current { seq: u16 },
    /// The last item completed: switch to POSHOLD.
    Finished,
    /// The current item is global and no origin is set: cannot execute (switch to POSHOLD).
    NoOrigin { seq: u16 },
}

/// Result of one executor step.
#[derive(Debug, Clone, PartialEq)]
pub struct ExecStep {
    /// `None` with no mission or no origin for a global item.
    pub target: Option<TargetPose>,
    pub events: Vec<ExecEvent>,
}

#[derive(Debug, Clone, PartialEq)]
enum Transaction {
    Idle,
    Upload {
        peer: Peer,
        count: u16,
        items: Vec<MissionItem>,
        deadline: Duration,
        retries: u8,
    },
    Download {
        peer: Peer,
        expires: Duration,
    },
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    /// Going to the current item (not yet reached).
    Transit,
    /// Reached once; `inside_since` is when it last entered the radius (`None` = outside).
    Holding {
        inside_since: Option<Duration>,
    },
    Paused,
    Finished,
}

/// Mission store + protocol + executor.
#[derive(Debug, Clone, PartialEq)]
pub struct Mission {
    cfg: MissionConfig,
    items: Vec<MissionItem>,
    current: u16,
    origin: Option<LocalOrigin>,
    txn: Transaction,
    phase: Phase,
    /// Heading captured when the current item became current (for yaw = NaN).
    kept_yaw_rad: Option<f64>,
    started: bool,
}

impl Mission {
    pub fn new(cfg: MissionConfig) -> Self {
        Self {
            cfg,
            items: Vec::new(),
            current: 0,
            origin: None,
            txn: Transaction::Idle,
            phase: Phase::Transit,
            kept_yaw_rad: None,
            started: false,
        }
    }

    /// Restores a persisted mission (renumbers seq 0..n-1; truncated to `max_items`).
    pub fn with_items(cfg: MissionConfig, mut items: Vec<MissionItem>) -> Self {
        items.truncate(usize::from(cfg.protocol.max_items));
        for (i, it) in items.iter_mut().enumerate() {
            it.seq = i as u16; // < max_items <= u16::MAX
        }
        let mut m = Self::new(cfg);
        m.items = items;
        m
    }

    pub fn items(&self) -> &[MissionItem] {
        &self.items
    }

    pub fn origin(&self) -> Option<&LocalOrigin> {
        self.origin.as_ref()
    }

    /// Sets (or clears) the local origin (SET_GPS_GLOBAL_ORIGIN or config).
    pub fn set_origin(&mut self, origin: Option<LocalOrigin>) {
        self.origin = origin;
    }

    /// True while an upload or download is in progress.
    pub fn busy(&self) -> bool {
        self.txn != Transaction::Idle
    }

    pub fn current(&self) -> u16 {
        self.current
    }

    fn total(&self) -> u16 {
        self.items.len() as u16 // bounded by max_items
    }

    pub fn run_state(&self) -> MissionRunState {
        if self.items.is_empty() {
            MissionRunState::NoMission
        } else if !self.started {
            MissionRunState::NotStarted
        } else {
            match self.phase {
                Phase::Finished => MissionRunState::Complete,
                Phase::Paused => MissionRunState::Paused,
                _ => MissionRunState::Active,
            }
        }
    }

    /// The MISSION_CURRENT to stream at 1 Hz.
    pub fn current_status(&self) -> MissionOutput {
        MissionOutput::SendCurrent {
            seq: self.current,
            total: self.total(),
            state: self.run_state(),
        }
    }

    /// Jumps to `seq` (MAV_CMD_DO_SET_MISSION_CURRENT / MISSION_SET_CURRENT). `Err(Invalid
    /// Sequence)` if there is no such item (the current item is unchanged).
    pub fn set_current(&mut self, seq: u16) -> Result<(), MissionResult> {
        if seq >= self.total() {
            return Err(MissionResult::InvalidSequence);
        }
        self.activate(seq);
        Ok(())
    }

    fn activate(&mut self, seq: u16) {
        self.current = seq;
        self.phase = Phase::Transit;
        self.kept_yaw_rad = None;
    }

    fn replace_items(&mut self, items: Vec<MissionItem>) -> Vec<MissionOutput> {
        self.items = items;
        self.activate(0);
        self.started = false;
        vec![
            MissionOutput::Stored(self.items.clone()),
            self.current_status(),
        ]
    }

    fn download_expiry(&self, now: Duration) -> Duration {
        now + self.cfg.protocol.item_timeout * (u32::from(self.cfg.protocol.max_retries) + 1)
    }

    /// The peer of the transaction in progress, if any.
    fn txn_peer(&self) -> Option<Peer> {
        match &self.txn {
            Transaction::Idle => None,
            Transaction::Upload { peer, .. } | Transaction::Download { peer, .. } => Some(*peer),
        }
    }

    /// True (and a DENIED ack is pushed) if `from` may not start a transaction now: only
    /// another peer's upload blocks. A download is read-only and the vehicle side of it is
    /// passive (a client that never sends the final MISSION_ACK, as MAVProxy's `wp list`
    /// may not, must not lock others out), so a new transaction simply replaces it.
    fn refuse_other_peer(
        &self,
        from: Peer,
        mission_type: MissionType,
        out: &mut Vec<MissionOutput>,
    ) -> bool {
        let uploader = match &self.txn {
            Transaction::Upload { peer, .. } => Some(*peer),
            _ => None,
        };
        match uploader {
            Some(p) if p != from => {
                out.push(MissionOutput::SendAck {
                    to: from,
                    result: MissionResult::Denied,
                    mission_type,
                });
                out.push(MissionOutput::Notice(
                    "Mission: another GCS has a mission transfer in progress".into(),
                ));
                true
            }
            _ => false,
        }
    }

    /// One protocol input → what to send. Never panics on any input.
    pub fn handle(&mut self, now: Duration, input: MissionInput) -> Vec<MissionOutput> {
        let mut out = Vec::new();
        match input {
            MissionInput::Tick => self.tick(now, &mut out),
            MissionInput::Count {
                from,
                count,
                mission_type,
            } => self.on_count(now, from, count, mission_type, &mut out),
            MissionInput::Item {
                from,
                seq,
                mission_type,
                item,
            } => self.on_item(now, from, seq, mission_type, item, &mut out),
            MissionInput::RequestList { from, mission_type } => {
                if mission_type != MissionType::Mission {
                    out.push(unsupported(from, mission_type));
                } else if !self.refuse_other_peer(from, mission_type, &mut out) {
                    // From the uploading peer this abandons its upload (the old mission stays).
                    self.txn = Transaction::Download {
                        peer: from,
                        expires: self.download_expiry(now),
                    };
                    out.push(MissionOutput::SendCount {
                        to: from,
                        count: self.total(),
                        mission_type,
                    });
                }
            }
            MissionInput::Request {
                from,
                seq,
                mission_type,
                legacy: _,
            } => self.on_request(now, from, seq, mission_type, &mut out),
            MissionInput::Ack {
                from,
                result,
                mission_type,
            } => {
                if mission_type == MissionType::Mission && self.txn_peer() == Some(from) {
                    match self.txn {
                        Transaction::Download { .. } => self.txn = Transaction::Idle,
                        Transaction::Upload { .. } if result != MissionResult::Accepted => {
                            self.txn = Transaction::Idle
                        }
                        _ => {}
                    }
                }
            }
            MissionInput::ClearAll { from, mission_type } => match mission_type {
                MissionType::Fence | MissionType::Rally => {
                    out.push(unsupported(from, mission_type))
                }
                MissionType::Mission | MissionType::All => {
                    if !self.refuse_other_peer(from, mission_type, &mut out) {
                        self.txn = Transaction::Idle;
                        out.extend(self.replace_items(Vec::new()));
                        out.push(MissionOutput::SendAck {
                            to: from,
                            result: MissionResult::Accepted,
                            mission_type,
                        });
                    }
                }
            },
            MissionInput::SetCurrent { seq } => {
                if self.set_current(seq).is_err() {
                    out.push(MissionOutput::Notice(format!(
                        "Mission: no item {seq} (mission has {})",
                        self.total()
                    )));
                }
                out.push(self.current_status());
            }
        }
        out
    }

    fn tick(&mut self, now: Duration, out: &mut Vec<MissionOutput>) {
        let max_retries = self.cfg.protocol.max_retries;
        let timeout = self.cfg.protocol.item_timeout;
        match &mut self.txn {
            Transaction::Idle => {}
            Transaction::Download { expires, .. } => {
                if now >= *expires {
                    self.txn = Transaction::Idle;
                }
            }
            Transaction::Upload {
                peer,
                items,
                deadline,
                retries,
                ..
            } => {
                if now < *deadline {
                    return;
                }
                let peer = *peer;
                if *retries < max_retries {
                    *retries += 1;
                    *deadline = now + timeout;
                    out.push(MissionOutput::SendRequest {
                        to: peer,
                        seq: items.len() as u16, // < count <= u16::MAX
                        mission_type: MissionType::Mission,
                    });
                } else {
                    let seq = items.len();
                    self.txn = Transaction::Idle;
                    out.push(MissionOutput::SendAck {
                        to: peer,
                        result: MissionResult::OperationCancelled,
                        mission_type: MissionType::Mission,
                    });
                    out.push(MissionOutput::Notice(format!(
                        "Mission upload timed out waiting for item {seq}"
                    )));
                }
            }
        }
    }

    fn on_count(
        &mut self,
        now: Duration,
        from: Peer,
        count: u16,
        mission_type: MissionType,
        out: &mut Vec<MissionOutput>,
    ) {
        if mission_type != MissionType::Mission {
            out.push(unsupported(from, mission_type));
            return;
        }
        if self.refuse_other_peer(from, mission_type, out) {
            return;
        }
        self.txn = Transaction::Idle;
        if count > self.cfg.protocol.max_items {
            out.push(MissionOutput::SendAck {
                to: from,
                result: MissionResult::NoSpace,
                mission_type,
            });
            out.push(MissionOutput::Notice(format!(
                "Mission: {count} items, at most {} fit",
                self.cfg.protocol.max_items
            )));
        } else if count == 0 {
            out.extend(self.replace_items(Vec::new()));
            out.push(MissionOutput::SendAck {
                to: from,
                result: MissionResult::Accepted,
                mission_type,
            });
        } else {
            self.txn = Transaction::Upload {
                peer: from,
                count,
                items: Vec::with_capacity(usize::from(count)),
                deadline: now + self.cfg.protocol.item_timeout,
                retries: 0,
            };
            out.push(MissionOutput::SendRequest {
                to: from,
                seq: 0,
                mission_type,
            });
        }
    }

    fn on_item(
        &mut self,
        now: Duration,
        from: Peer,
        seq: u16,
        mission_type: MissionType,
        item: Result<MissionItem, ItemRejection>,
        out: &mut Vec<MissionOutput>,
    ) {
        if mission_type != MissionType::Mission {
            return;
        }
        let timeout = self.cfg.protocol.item_timeout;
        let origin = self.origin;
        let Transaction::Upload {
            peer,
            count,
            items,
            deadline,
            retries,
        } = &mut self.txn
        else {
            return; // not uploading: a stray item
        };
        if *peer != from {
            return;
        }
        let expected = items.len() as u16; // < count
        if seq < expected {
            return; // duplicate of an item we have
        }
        if seq > expected {
            out.push(MissionOutput::SendRequest {
                to: from,
                seq: expected,
                mission_type,
            });
            return;
        }
        let checked = match item {
            Err(ItemRejection::UnsupportedCommand { command }) => Err((
                MissionResult::Unsupported,
                format!("Mission item {seq}: command {command} not supported (16, 17, 19 are)"),
            )),
            Err(ItemRejection::UnsupportedFrame { frame }) => Err((
                MissionResult::UnsupportedFrame,
                format!("Mission item {seq}: frame {frame} not supported"),
            )),
            Ok(it) => validate(&it, origin.as_ref()).map(|()| it),
        };
        match checked {
            Err((result, text)) => {
                self.txn = Transaction::Idle;
                out.push(MissionOutput::SendAck {
                    to: from,
                    result,
                    mission_type,
                });
                out.push(MissionOutput::Notice(text));
            }
            Ok(mut it) => {
                it.seq = seq;
                items.push(it);
                if items.len() == usize::from(*count) {
                    let items = std::mem::take(items);
                    self.txn = Transaction::Idle;
                    out.extend(self.replace_items(items));
                    out.push(MissionOutput::SendAck {
                        to: from,
                        result: MissionResult::Accepted,
                        mission_type,
                    });
                } else {
                    *deadline = now + timeout;
                    *retries = 0;
                    out.push(MissionOutput::SendRequest {
                        to: from,
                        seq: seq + 1,
                        mission_type,
                    });
                }
            }
        }
    }

    fn on_request(
        &mut self,
        now: Duration,
        from: Peer,
        seq: u16,
        mission_type: MissionType,
        out: &mut Vec<MissionOutput>,
    ) {
        if mission_type != MissionType::Mission {
            out.push(unsupported(from, mission_type));
            return;
        }
        match self.txn_peer() {
            Some(p) if p != from => {
                out.push(MissionOutput::SendAck {
                    to: from,
                    result: MissionResult::Denied,
                    mission_type,
                });
                return;
            }
            _ => {}
        }
        if matches!(self.txn, Transaction::Upload { .. }) {
            return; // the uploading peer asking for items makes no sense; ignore
        }
        let expires = self.download_expiry(now);
        if let Transaction::Download { expires: e, .. } = &mut self.txn {
            *e = expires;
        }
        match self.items.get(usize::from(seq)) {
            Some(item) => out.push(MissionOutput::SendItem {
                to: from,
                item: *item,
                current: seq == self.current,
            }),
            None => out.push(MissionOutput::SendAck {
                to: from,
                result: MissionResult::InvalidSequence,
                mission_type,
            }),
        }
    }

    // --------------------------------------------------------------------------------------
    // Executor

    /// Entering AUTO: run from the current item, or from item 0 if the mission was complete.
    pub fn start(&mut self) -> Vec<ExecEvent> {
        if self.phase == Phase::Finished || self.phase == Phase::Paused {
            self.activate(if self.phase == Phase::Finished {
                0
            } else {
                self.current
                    .saturating_add(1)
                    .min(self.total().saturating_sub(1))
            });
        }
        self.started = !self.items.is_empty();
        vec![ExecEvent::Current { seq: self.current }]
    }

    /// One executor step in AUTO: the target of the current item and what happened.
    pub fn step(&mut self, now: Duration, pose: Pose) -> ExecStep {
        let mut events = Vec::new();
        let Some(item) = self.items.get(usize::from(self.current)).copied() else {
            if self.phase != Phase::Finished {
                self.phase = Phase::Finished;
                events.push(ExecEvent::Finished);
            }
            return ExecStep {
                target: None,
                events,
            };
        };
        self.started = true;
        let Some(position) = item.frame.to_ned(self.origin.as_ref()) else {
            events.push(ExecEvent::NoOrigin { seq: item.seq });
            return ExecStep {
                target: None,
                events,
            };
        };
        let kept = *self.kept_yaw_rad.get_or_insert(pose.yaw_rad);
        let (yaw, radius, hold) = match item.command {
            MissionCommand::Waypoint {
                hold_s,
                acceptance_radius_m,
                yaw_rad,
            } => (
                yaw_rad.unwrap_or(kept),
                effective_radius(acceptance_radius_m),
                Some(hold_s),
            ),
            MissionCommand::LoiterTime { time_s } => {
                (kept, DEFAULT_ACCEPTANCE_RADIUS_M, Some(time_s))
            }
            MissionCommand::LoiterUnlimited { yaw_rad } => {
                (yaw_rad.unwrap_or(kept), DEFAULT_ACCEPTANCE_RADIUS_M, None)
            }
        };
        let target = TargetPose {
            seq: item.seq,
            position_ned_m: position,
            yaw_rad: yaw,
        };
        let d = distance(pose.position_ned_m, position, self.cfg.depth_controlled);
        let inside = d <= radius;
        match self.phase {
            Phase::Transit => {
                if inside {
                    events.push(ExecEvent::Reached { seq: item.seq });
                    self.phase = Phase::Holding {
                        inside_since: Some(now),
                    };
                }
            }
            Phase::Holding { inside_since } => {
                self.phase = Phase::Holding {
                    inside_since: match (inside, inside_since) {
                        (false, _) => None,
                        (true, None) => Some(now),
                        (true, s) => s,
                    },
                };
            }
            Phase::Paused | Phase::Finished => {}
        }
        if let (
            Phase::Holding {
                inside_since: Some(t0),
            },
            Some(hold_s),
        ) = (self.phase, hold)
            && now.saturating_sub(t0).as_secs_f64() >= hold_s
        {
            self.complete_item(item, &mut events);
        }
        ExecStep {
            target: Some(target),
            events,
        }
    }

    fn complete_item(&mut self, item: MissionItem, events: &mut Vec<ExecEvent>) {
        if usize::from(item.seq) + 1 >= self.items.len() {
            self.phase = Phase::Finished;
            events.push(ExecEvent::Finished);
        } else if !item.autocontinue {
            self.phase = Phase::Paused;
        } else {
            self.activate(item.seq + 1);
            events.push(ExecEvent::Current { seq: self.current });
        }
    }
}

fn unsupported(to: Peer, mission_type: MissionType) -> MissionOutput {
    MissionOutput::SendAck {
        to,
        result: MissionResult::Unsupported,
        mission_type,
    }
}

fn effective_radius(r: f64) -> f64 {
    if r > 0.0 {
        r
    } else {
        DEFAULT_ACCEPTANCE_RADIUS_M
    }
}

fn distance(a: [f64; 3], b: [f64; 3], with_depth: bool) -> f64 {
    let dn = a[0] - b[0];
    let de = a[1] - b[1];
    let dd = if with_depth { a[2] - b[2] } else { 0.0 };
    (dn * dn + de * de + dd * dd).sqrt()
}

fn yaw_ok(yaw: Option<f64>) -> bool {
    yaw.is_none_or(|y| y.is_finite() && y.abs() <= 2.0 * std::f64::consts::PI)
}

/// Checks an item's params; the error names the first offending param.
fn validate(
    item: &MissionItem,
    origin: Option<&LocalOrigin>,
) -> Result<(), (MissionResult, String)> {
    let seq = item.seq;
    let bad = |r: MissionResult, what: &str| Err((r, format!("Mission item {seq}: {what}")));
    let hold_ok = |s: f64| s.is_finite() && (0.0..=MAX_HOLD_S).contains(&s);
    match item.command {
        MissionCommand::Waypoint {
            hold_s,
            acceptance_radius_m,
            yaw_rad,
        } => {
            if !hold_ok(hold_s) {
                return bad(MissionResult::InvalidParam1, "hold time (param1) invalid");
            }
            if !(acceptance_radius_m.is_finite()
                && (0.0..=MAX_ACCEPTANCE_RADIUS_M).contains(&acceptance_radius_m))
            {
                return bad(
                    MissionResult::InvalidParam2,
                    "acceptance radius (param2) invalid",
                );
            }
            if !yaw_ok(yaw_rad) {
                return bad(MissionResult::InvalidParam4, "yaw (param4) invalid");
            }
        }
        MissionCommand::LoiterTime { time_s } => {
            if !hold_ok(time_s) {
                return bad(MissionResult::InvalidParam1, "loiter time (param1) invalid");
            }
        }
        MissionCommand::LoiterUnlimited { yaw_rad } => {
            if !yaw_ok(yaw_rad) {
                return bad(MissionResult::InvalidParam4, "yaw (param4) invalid");
            }
        }
    }
    match item.frame {
        ItemFrame::LocalNed { position_ned_m: p } => {
            if !p[0].is_finite() {
                return bad(MissionResult::InvalidParam5X, "x not finite");
            }
            if !p[1].is_finite() {
                return bad(MissionResult::InvalidParam6Y, "y not finite");
            }
            if !p[2].is_finite() {
                return bad(MissionResult::InvalidParam7, "z not finite");
            }
            if p[0].hypot(p[1]) > MAX_ORIGIN_DISTANCE_M {
                return bad(
                    MissionResult::InvalidParam5X,
                    "farther than 10 km from origin",
                );
            }
        }
        ItemFrame::Global {
            lat_deg,
            lon_deg,
            alt_m,
            alt_ref,
        } => {
            if !(lat_deg.is_finite() && lat_deg.abs() <= 90.0) {
                return bad(MissionResult::InvalidParam5X, "latitude invalid");
            }
            if !(lon_deg.is_finite() && lon_deg.abs() <= 180.0) {
                return bad(MissionResult::InvalidParam6Y, "longitude invalid");
            }
            if !alt_m.is_finite() {
                return bad(MissionResult::InvalidParam7, "altitude not finite");
            }
            let Some(o) = origin else {
                return bad(
                    MissionResult::Denied,
                    "global frame but no origin set (SET_GPS_GLOBAL_ORIGIN)",
                );
            };
            let p = o.to_ned(lat_deg, lon_deg, alt_m, alt_ref);
            if p[0].hypot(p[1]) > MAX_ORIGIN_DISTANCE_M {
                return bad(
                    MissionResult::InvalidParam5X,
                    "farther than 10 km from origin",
                );
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const GCS: Peer = Peer {
        system: 255,
        component: 190,
        link: 0,
    };
    const OTHER: Peer = Peer {
        system: 254,
        component: 0,
        link: 1,
    };
    const M: MissionType = MissionType::Mission;

    fn s(secs: f64) -> Duration {
        Duration::from_secs_f64(secs)
    }

    fn wp(seq: u16, n: f64, e: f64) -> MissionItem {
        MissionItem {
            seq,
            command: MissionCommand::Waypoint {
                hold_s: 0.0,
                acceptance_radius_m: 0.0,
                yaw_rad: None,
            },
            frame: ItemFrame::LocalNed {
                position_ned_m: [n, e, 0.0],
            },
            autocontinue: true,
        }
    }

    fn item_in(from: Peer, it: MissionItem) -> MissionInput {
        MissionInput::Item {
            from,
            seq: it.seq,
            mission_type: M,
            item: Ok(it),
        }
    }

    fn count(from: Peer, n: u16) -> MissionInput {
        MissionInput::Count {
            from,
            count: n,
            mission_type: M,
        }
    }

    fn req(to: Peer, seq: u16) -> MissionOutput {
        MissionOutput::SendRequest {
            to,
            seq,
            mission_type: M,
        }
    }

    fn ack(to: Peer, result: MissionResult, mission_type: MissionType) -> MissionOutput {
        MissionOutput::SendAck {
            to,
            result,
            mission_type,
        }
    }

    fn acks(out: &[MissionOutput]) -> Vec<MissionResult> {
        out.iter()
            .filter_map(|o| match o {
                MissionOutput::SendAck { result, .. } => Some(*result),
                _ => None,
            })
            .collect()
    }

    fn mission() -> Mission {
        Mission::new(MissionConfig::default())
    }

    /// Uploads `items` from GCS, asserting the request sequence, returns the final outputs.
    fn upload(m: &mut Mission, items: &[MissionItem]) -> Vec<MissionOutput> {
        let mut out = m.handle(s(0.0), count(GCS, items.len() as u16));
        for (i, it) in items.iter().enumerate() {
            assert!(
                out.contains(&req(GCS, i as u16)),
                "want request {i}, got {out:?}"
            );
            out = m.handle(s(0.1), item_in(GCS, *it));
        }
        out
    }

    #[test]
    fn upload_happy_path_stores_and_acks() {
        let mut m = mission();
        let items = [wp(0, 1.0, 2.0), wp(1, 3.0, 4.0), wp(2, 5.0, 6.0)];
        let out = upload(&mut m, &items);
        assert!(out.contains(&MissionOutput::Stored(items.to_vec())));
        assert_eq!(acks(&out), vec![MissionResult::Accepted]);
        assert_eq!(m.items(), &items);
        assert!(!m.busy());
        assert_eq!(m.run_state(), MissionRunState::NotStarted);
    }

    #[test]
    fn upload_retries_on_timeout_then_gives_up_keeping_the_old_mission() {
        let mut m = mission();
        upload(&mut m, &[wp(0, 9.0, 9.0)]);
        let out = m.handle(s(10.0), count(GCS, 2));
        assert_eq!(out, vec![req(GCS, 0)]);
        let out = m.handle(s(10.2), item_in(GCS, wp(0, 1.0, 1.0)));
        assert_eq!(out, vec![req(GCS, 1)]);
        // Not yet timed out.
        assert!(m.handle(s(11.6), MissionInput::Tick).is_empty());
        let mut t = 11.7;
        for _ in 0..5 {
            assert_eq!(m.handle(s(t), MissionInput::Tick), vec![req(GCS, 1)]);
            assert!(m.handle(s(t + 1.0), MissionInput::Tick).is_empty());
            t += 1.5;
        }
        let out = m.handle(s(t), MissionInput::Tick);
        assert_eq!(acks(&out), vec![MissionResult::OperationCancelled]);
        assert!(!m.busy());
        assert_eq!(m.items(), &[wp(0, 9.0, 9.0)]);
    }

    #[test]
    fn a_new_count_restarts_and_out_of_sequence_items_are_handled() {
        let mut m = mission();
        m.handle(s(0.0), count(GCS, 3));
        m.handle(s(0.1), item_in(GCS, wp(0, 0.0, 0.0)));
        // Restart with 2 items.
        assert_eq!(m.handle(s(0.2), count(GCS, 2)), vec![req(GCS, 0)]);
        // Ahead of sequence: re-request the expected one.
        assert_eq!(
            m.handle(s(0.3), item_in(GCS, wp(1, 1.0, 1.0))),
            vec![req(GCS, 0)]
        );
        assert_eq!(
            m.handle(s(0.4), item_in(GCS, wp(0, 0.0, 0.0))),
            vec![req(GCS, 1)]
        );
        // Duplicate: ignored.
        assert!(m.handle(s(0.5), item_in(GCS, wp(0, 0.0, 0.0))).is_empty());
        let out = m.handle(s(0.6), item_in(GCS, wp(1, 1.0, 1.0)));
        assert_eq!(acks(&out), vec![MissionResult::Accepted]);
        assert_eq!(m.items().len(), 2);
    }

    #[test]
    fn count_zero_clears_and_too_many_is_no_space() {
        let mut m = mission();
        upload(&mut m, &[wp(0, 1.0, 1.0)]);
        let out = m.handle(s(1.0), count(GCS, 0));
        assert!(out.contains(&MissionOutput::Stored(vec![])));
        assert_eq!(acks(&out), vec![MissionResult::Accepted]);
        assert!(m.items().is_empty());
        let out = m.handle(s(2.0), count(GCS, 513));
        assert_eq!(acks(&out), vec![MissionResult::NoSpace]);
        assert!(!m.busy());
        assert_eq!(acks(&m.handle(s(3.0), count(GCS, 512))), vec![]);
        assert!(m.busy());
    }

    fn rejected_upload(item: Result<MissionItem, ItemRejection>, origin: bool) -> MissionResult {
        let mut m = mission();
        if origin {
            m.set_origin(Some(LocalOrigin {
                lat_deg: 47.0,
                lon_deg: 8.0,
                alt_m: 400.0,
            }));
        }
        upload(&mut m, &[wp(0, 7.0, 7.0)]);
        m.handle(s(1.0), count(GCS, 2));
        let out = m.handle(
            s(1.1),
            MissionInput::Item {
                from: GCS,
                seq: 0,
                mission_type: M,
                item,
            },
        );
        assert!(!m.busy(), "an item error ends the upload");
        assert_eq!(m.items(), &[wp(0, 7.0, 7.0)], "old mission kept");
        assert!(out.iter().any(|o| matches!(o, MissionOutput::Notice(_))));
        let a = acks(&out);
        assert_eq!(a.len(), 1);
        a[0]
    }

    #[test]
    fn unsupported_command_frame_and_bad_params_are_refused() {
        use MissionResult::*;
        let cmd = Err(ItemRejection::UnsupportedCommand { command: 178 });
        assert_eq!(rejected_upload(cmd, false), Unsupported);
        let frame = Err(ItemRejection::UnsupportedFrame { frame: 8 });
        assert_eq!(rejected_upload(frame, false), UnsupportedFrame);
        let with = |c: MissionCommand| {
            let mut it = wp(0, 0.0, 0.0);
            it.command = c;
            Ok(it)
        };
        let nan_hold = MissionCommand::Waypoint {
            hold_s: f64::NAN,
            acceptance_radius_m: 0.0,
            yaw_rad: None,
        };
        assert_eq!(rejected_upload(with(nan_hold), false), InvalidParam1);
        let neg_radius = MissionCommand::Waypoint {
            hold_s: 1.0,
            acceptance_radius_m: -1.0,
            yaw_rad: None,
        };
        assert_eq!(rejected_upload(with(neg_radius), false), InvalidParam2);
        let inf_yaw = MissionCommand::LoiterUnlimited {
            yaw_rad: Some(f64::INFINITY),
        };
        assert_eq!(rejected_upload(with(inf_yaw), false), InvalidParam4);
        let long_loiter = MissionCommand::LoiterTime { time_s: 1e9 };
        assert_eq!(rejected_upload(with(long_loiter), false), InvalidParam1);
        let mut nan_z = wp(0, 0.0, 0.0);
        nan_z.frame = ItemFrame::LocalNed {
            position_ned_m: [0.0, 0.0, f64::NAN],
        };
        assert_eq!(rejected_upload(Ok(nan_z), false), InvalidParam7);
        let global = |lat: f64| {
            let mut it = wp(0, 0.0, 0.0);
            it.frame = ItemFrame::Global {
                lat_deg: lat,
                lon_deg: 8.0,
                alt_m: 0.0,
                alt_ref: AltitudeRef::RelativeToHome,
            };
            Ok(it)
        };
        assert_eq!(rejected_upload(global(47.0), false), Denied, "no origin");
        assert_eq!(rejected_upload(global(95.0), true), InvalidParam5X);
        assert_eq!(
            rejected_upload(global(47.5), true),
            InvalidParam5X,
            "55 km away"
        );
    }

    #[test]
    fn fence_and_rally_are_unsupported_not_missions() {
        let mut m = mission();
        upload(&mut m, &[wp(0, 1.0, 1.0)]);
        for t in [MissionType::Fence, MissionType::Rally] {
            let out = m.handle(
                s(1.0),
                MissionInput::Count {
                    from: GCS,
                    count: 3,
                    mission_type: t,
                },
            );
            assert_eq!(out, vec![ack(GCS, MissionResult::Unsupported, t)]);
            let out = m.handle(
                s(1.0),
                MissionInput::RequestList {
                    from: GCS,
                    mission_type: t,
                },
            );
            assert_eq!(out, vec![ack(GCS, MissionResult::Unsupported, t)]);
            let out = m.handle(
                s(1.0),
                MissionInput::ClearAll {
                    from: GCS,
                    mission_type: t,
                },
            );
            assert_eq!(out, vec![ack(GCS, MissionResult::Unsupported, t)]);
            let out = m.handle(
                s(1.0),
                MissionInput::Request {
                    from: GCS,
                    seq: 0,
                    mission_type: t,
                    legacy: false,
                },
            );
            assert_eq!(out, vec![ack(GCS, MissionResult::Unsupported, t)]);
        }
        assert!(!m.busy());
        assert_eq!(m.items().len(), 1, "mission untouched");
    }

    #[test]
    fn download_answers_int_and_legacy_requests_and_ends_on_ack() {
        let mut m = mission();
        let items = [wp(0, 1.0, 1.0), wp(1, 2.0, 2.0)];
        upload(&mut m, &items);
        let out = m.handle(
            s(1.0),
            MissionInput::RequestList {
                from: GCS,
                mission_type: M,
            },
        );
        assert_eq!(
            out,
            vec![MissionOutput::SendCount {
                to: GCS,
                count: 2,
                mission_type: M
            }]
        );
        assert!(m.busy());
        for (seq, legacy) in [(0u16, false), (1, true)] {
            let out = m.handle(
                s(1.1),
                MissionInput::Request {
                    from: GCS,
                    seq,
                    mission_type: M,
                    legacy,
                },
            );
            assert_eq!(
                out,
                vec![MissionOutput::SendItem {
                    to: GCS,
                    item: items[usize::from(seq)],
                    current: seq == 0
                }]
            );
        }
        let out = m.handle(
            s(1.2),
            MissionInput::Request {
                from: GCS,
                seq: 2,
                mission_type: M,
                legacy: false,
            },
        );
        assert_eq!(acks(&out), vec![MissionResult::InvalidSequence]);
        m.handle(
            s(1.3),
            MissionInput::Ack {
                from: GCS,
                result: MissionResult::Accepted,
                mission_type: M,
            },
        );
        assert!(!m.busy());
        // An abandoned download expires.
        m.handle(
            s(2.0),
            MissionInput::RequestList {
                from: GCS,
                mission_type: M,
            },
        );
        assert!(m.busy());
        m.handle(s(2.0 + 9.1), MissionInput::Tick);
        assert!(!m.busy());
    }

    #[test]
    fn clear_all_and_set_current() {
        let mut m = mission();
        upload(&mut m, &[wp(0, 1.0, 1.0), wp(1, 2.0, 2.0), wp(2, 3.0, 3.0)]);
        let out = m.handle(s(1.0), MissionInput::SetCurrent { seq: 2 });
        assert_eq!(
            out,
            vec![MissionOutput::SendCurrent {
                seq: 2,
                total: 3,
                state: MissionRunState::NotStarted
            }]
        );
        let out = m.handle(s(1.0), MissionInput::SetCurrent { seq: 7 });
        assert!(matches!(out[0], MissionOutput::Notice(_)));
        assert_eq!(m.current(), 2, "unchanged");
        assert_eq!(m.set_current(3), Err(MissionResult::InvalidSequence));
        for t in [MissionType::All, MissionType::Mission] {
            let out = m.handle(
                s(2.0),
                MissionInput::ClearAll {
                    from: GCS,
                    mission_type: t,
                },
            );
            assert!(out.contains(&MissionOutput::Stored(vec![])));
            assert_eq!(out.last(), Some(&ack(GCS, MissionResult::Accepted, t)));
        }
        assert!(m.items().is_empty());
        assert_eq!(m.run_state(), MissionRunState::NoMission);
    }

    #[test]
    fn an_unfinished_download_does_not_lock_out_another_peer() {
        let mut m = mission();
        m.handle(s(0.0), count(GCS, 1));
        m.handle(s(0.1), item_in(GCS, wp(0, 1.0, 1.0)));
        // GCS downloads and never sends the final MISSION_ACK.
        let out = m.handle(
            s(1.0),
            MissionInput::RequestList {
                from: GCS,
                mission_type: M,
            },
        );
        assert!(matches!(out[0], MissionOutput::SendCount { count: 1, .. }));
        let out = m.handle(
            s(1.1),
            MissionInput::RequestList {
                from: OTHER,
                mission_type: M,
            },
        );
        assert!(
            matches!(out[0], MissionOutput::SendCount { to, count: 1, .. } if to == OTHER),
            "{out:?}"
        );
    }

    #[test]
    fn a_second_peer_is_denied_during_an_upload() {
        let mut m = mission();
        m.handle(s(0.0), count(GCS, 2));
        let denied = |out: Vec<MissionOutput>, t: MissionType| {
            assert_eq!(out[0], ack(OTHER, MissionResult::Denied, t));
        };
        denied(m.handle(s(0.1), count(OTHER, 1)), M);
        denied(
            m.handle(
                s(0.1),
                MissionInput::RequestList {
                    from: OTHER,
                    mission_type: M,
                },
            ),
            M,
        );
        denied(
            m.handle(
                s(0.1),
                MissionInput::ClearAll {
                    from: OTHER,
                    mission_type: MissionType::All,
                },
            ),
            MissionType::All,
        );
        // The other peer's items are ignored; ours continue.
        assert!(m.handle(s(0.2), item_in(OTHER, wp(0, 5.0, 5.0))).is_empty());
        assert_eq!(
            m.handle(s(0.3), item_in(GCS, wp(0, 1.0, 1.0))),
            vec![req(GCS, 1)]
        );
        let out = m.handle(s(0.4), item_in(GCS, wp(1, 1.0, 1.0)));
        assert_eq!(acks(&out), vec![MissionResult::Accepted]);
        // Idle again: the other peer may now upload.
        assert_eq!(m.handle(s(0.5), count(OTHER, 1)), vec![req(OTHER, 0)]);
        // A cancel ACK from the uploader ends its upload.
        m.handle(
            s(0.6),
            MissionInput::Ack {
                from: OTHER,
                result: MissionResult::OperationCancelled,
                mission_type: M,
            },
        );
        assert!(!m.busy());
    }

    // ------------------------------------------------------------------------------------
    // Executor

    fn at(n: f64, e: f64, yaw: f64) -> Pose {
        Pose {
            position_ned_m: [n, e, 3.0],
            yaw_rad: yaw,
        }
    }

    fn with(items: Vec<MissionItem>) -> Mission {
        let mut m = Mission::with_items(MissionConfig::default(), items);
        m.start();
        m
    }

    #[test]
    fn reach_within_radius_hold_then_advance_and_finish() {
        let mut a = wp(0, 10.0, 0.0);
        a.command = MissionCommand::Waypoint {
            hold_s: 5.0,
            acceptance_radius_m: 1.0,
            yaw_rad: Some(0.5),
        };
        let mut m = with(vec![a, wp(1, 20.0, 0.0)]);
        let st = m.step(s(0.0), at(0.0, 0.0, 0.0));
        let t = st.target.unwrap();
        assert_eq!(
            (t.seq, t.position_ned_m, t.yaw_rad),
            (0, [10.0, 0.0, 0.0], 0.5)
        );
        assert!(st.events.is_empty());
        // 1.1 m away: outside. 0.9 m away (depth ignored): reached.
        assert!(m.step(s(1.0), at(8.9, 0.0, 0.0)).events.is_empty());
        assert_eq!(
            m.step(s(2.0), at(9.1, 0.0, 0.0)).events,
            vec![ExecEvent::Reached { seq: 0 }]
        );
        assert!(m.step(s(6.9), at(9.5, 0.0, 0.0)).events.is_empty());
        // Leaving the radius restarts the hold clock, without a second Reached.
        assert!(m.step(s(6.95), at(5.0, 0.0, 0.0)).events.is_empty());
        assert!(m.step(s(7.0), at(10.0, 0.0, 0.0)).events.is_empty());
        assert!(m.step(s(11.9), at(10.0, 0.0, 0.0)).events.is_empty());
        assert_eq!(
            m.step(s(12.0), at(10.0, 0.0, 0.0)).events,
            vec![ExecEvent::Current { seq: 1 }]
        );
        assert_eq!(m.current(), 1);
        // Default radius 0.5 m, hold 0: reached and finished in one step.
        assert!(m.step(s(13.0), at(19.4, 0.0, 0.0)).events.is_empty());
        let st = m.step(s(14.0), at(19.6, 0.0, 0.0));
        assert_eq!(
            st.events,
            vec![ExecEvent::Reached { seq: 1 }, ExecEvent::Finished]
        );
        assert_eq!(
            st.target.unwrap().position_ned_m,
            [20.0, 0.0, 0.0],
            "holds the last item"
        );
        assert_eq!(m.run_state(), MissionRunState::Complete);
        assert!(
            m.step(s(15.0), at(20.0, 0.0, 0.0)).events.is_empty(),
            "Finished once"
        );
        // Re-entering AUTO after completion restarts at item 0.
        assert_eq!(m.start(), vec![ExecEvent::Current { seq: 0 }]);
    }

    #[test]
    fn loiter_time_and_loiter_unlimited() {
        let mut lt = wp(0, 0.0, 0.0);
        lt.command = MissionCommand::LoiterTime { time_s: 3.0 };
        let mut lu = wp(1, 0.0, 0.0);
        lu.command = MissionCommand::LoiterUnlimited { yaw_rad: None };
        let mut m = with(vec![lt, lu, wp(2, 5.0, 5.0)]);
        assert_eq!(
            m.step(s(0.0), at(0.0, 0.0, 1.0)).events,
            vec![ExecEvent::Reached { seq: 0 }]
        );
        assert!(m.step(s(2.9), at(0.0, 0.0, 1.0)).events.is_empty());
        assert_eq!(
            m.step(s(3.0), at(0.0, 0.0, 1.0)).events,
            vec![ExecEvent::Current { seq: 1 }]
        );
        assert_eq!(
            m.step(s(3.1), at(0.0, 0.0, 1.0)).events,
            vec![ExecEvent::Reached { seq: 1 }]
        );
        for k in 1..100 {
            let st = m.step(s(3.1 + 1000.0 * f64::from(k)), at(0.0, 0.0, 1.0));
            assert!(st.events.is_empty());
            assert_eq!(st.target.unwrap().seq, 1);
        }
        // A jump (set current) leaves the loiter.
        m.set_current(2).unwrap();
        assert_eq!(m.step(s(1e6), at(0.0, 0.0, 1.0)).target.unwrap().seq, 2);
    }

    #[test]
    fn yaw_nan_keeps_the_heading_held_when_the_item_became_current() {
        let mut m = with(vec![wp(0, 10.0, 0.0), wp(1, 20.0, 0.0)]);
        assert_eq!(
            m.step(s(0.0), at(0.0, 0.0, 0.7)).target.unwrap().yaw_rad,
            0.7
        );
        // The measured heading wanders; the target does not chase it.
        assert_eq!(
            m.step(s(1.0), at(1.0, 0.0, 1.2)).target.unwrap().yaw_rad,
            0.7
        );
        m.step(s(2.0), at(10.0, 0.0, 1.5)); // reached and advanced
        assert_eq!(
            m.step(s(3.0), at(10.0, 0.0, 1.6)).target.unwrap().yaw_rad,
            1.6
        );
    }

    #[test]
    fn set_current_jumps_and_empty_or_originless_missions_say_so() {
        let mut m = with(vec![wp(0, 1.0, 0.0), wp(1, 2.0, 0.0), wp(2, 3.0, 0.0)]);
        m.set_current(2).unwrap();
        assert_eq!(
            m.step(s(0.0), at(0.0, 0.0, 0.0))
                .target
                .unwrap()
                .position_ned_m[0],
            3.0
        );
        let mut empty = with(vec![]);
        assert_eq!(
            empty.step(s(0.0), at(0.0, 0.0, 0.0)).events,
            vec![ExecEvent::Finished]
        );
        let mut g = wp(0, 0.0, 0.0);
        g.frame = ItemFrame::Global {
            lat_deg: 47.0,
            lon_deg: 8.0,
            alt_m: -5.0,
            alt_ref: AltitudeRef::RelativeToHome,
        };
        let mut m = with(vec![g]);
        let st = m.step(s(0.0), at(0.0, 0.0, 0.0));
        assert_eq!(
            (st.target, st.events),
            (None, vec![ExecEvent::NoOrigin { seq: 0 }])
        );
        m.set_origin(Some(LocalOrigin {
            lat_deg: 47.0,
            lon_deg: 8.0,
            alt_m: 0.0,
        }));
        let t = m.step(s(1.0), at(0.0, 0.0, 0.0)).target.unwrap();
        assert_eq!(t.position_ned_m, [0.0, 0.0, 5.0], "5 m below home");
    }

    #[test]
    fn global_conversion_round_trips_within_a_millimetre_at_a_kilometre() {
        let o = LocalOrigin {
            lat_deg: 59.9,
            lon_deg: 10.7,
            alt_m: 12.0,
        };
        for ned in [
            [1000.0, 0.0, 0.0],
            [0.0, 1000.0, 3.0],
            [-707.1, 707.1, 20.0],
        ] {
            for r in [AltitudeRef::Amsl, AltitudeRef::RelativeToHome] {
                let (lat, lon, alt) = o.to_global(ned, r);
                // Through the wire resolution (degE7, about 1.1 cm) the error is that of degE7.
                let back = o.to_ned(lat, lon, alt, r);
                for k in 0..3 {
                    assert!((back[k] - ned[k]).abs() < 1e-3, "{ned:?} -> {back:?}");
                }
            }
        }
        // The scale is right: 1 km north is about 0.009 degrees of latitude.
        let (lat, _, _) = o.to_global([1000.0, 0.0, 0.0], AltitudeRef::Amsl);
        assert!(
            ((lat - o.lat_deg) - 1000.0 / 111_412.0).abs() < 1e-5,
            "{lat}"
        );
    }

    // ------------------------------------------------------------------------------------
    // Property: never panics, never requests past the announced count, never sends an item
    // that does not exist.

    #[derive(Debug, Clone)]
    enum Op {
        Count(u8, u16, u8),
        Item(u8, u16, u8),
        List(u8),
        Request(u8, u16),
        Ack(u8, bool),
        Clear(u8),
        Current(u16),
        Tick,
        Step,
    }

    fn mission_type(k: u8) -> MissionType {
        match k % 5 {
            0 | 4 => M,
            1 => MissionType::Fence,
            2 => MissionType::Rally,
            _ => MissionType::All,
        }
    }

    fn op() -> impl Strategy<Value = Op> {
        prop_oneof![
            (0u8..2, prop_oneof![0u16..6, any::<u16>()], any::<u8>())
                .prop_map(|(p, n, t)| Op::Count(p, n, t)),
            (0u8..2, 0u16..8, any::<u8>()).prop_map(|(p, s, k)| Op::Item(p, s, k)),
            (0u8..2).prop_map(Op::List),
            (0u8..2, 0u16..8).prop_map(|(p, s)| Op::Request(p, s)),
            (0u8..2, any::<bool>()).prop_map(|(p, ok)| Op::Ack(p, ok)),
            (0u8..2).prop_map(Op::Clear),
            (0u16..8).prop_map(Op::Current),
            Just(Op::Tick),
            Just(Op::Step),
        ]
    }

    proptest! {
        #[test]
        fn prop_random_inputs_never_panic_or_request_past_count(
            ops in proptest::collection::vec((op(), 0u64..3_000_000), 0..80)
        ) {
            let mut m = mission();
            let peers = [GCS, OTHER];
            let mut last_count = [0u16; 2];
            let mut now = Duration::ZERO;
            for (op, dt_us) in ops {
                now += Duration::from_micros(dt_us);
                let input = match op {
                    Op::Count(p, n, t) => {
                        if mission_type(t) == M { last_count[usize::from(p)] = n; }
                        MissionInput::Count { from: peers[usize::from(p)], count: n, mission_type: mission_type(t) }
                    }
                    Op::Item(p, seq, k) => MissionInput::Item {
                        from: peers[usize::from(p)],
                        seq,
                        mission_type: mission_type(k / 4),
                        item: match k % 4 {
                            0 => Err(ItemRejection::UnsupportedCommand { command: u16::from(k) }),
                            1 => { let mut it = wp(seq, f64::from(k), 0.0); it.command = MissionCommand::LoiterTime { time_s: f64::NAN }; Ok(it) }
                            _ => Ok(wp(seq, f64::from(k), 1.0)),
                        },
                    },
                    Op::List(p) => MissionInput::RequestList { from: peers[usize::from(p)], mission_type: M },
                    Op::Request(p, seq) => MissionInput::Request { from: peers[usize::from(p)], seq, mission_type: M, legacy: seq % 2 == 0 },
                    Op::Ack(p, ok) => MissionInput::Ack {
                        from: peers[usize::from(p)],
                        result: if ok { MissionResult::Accepted } else { MissionResult::Error },
                        mission_type: M,
                    },
                    Op::Clear(p) => MissionInput::ClearAll { from: peers[usize::from(p)], mission_type: MissionType::All },
                    Op::Current(seq) => MissionInput::SetCurrent { seq },
                    Op::Tick => MissionInput::Tick,
                    Op::Step => {
                        let st = m.step(now, at(0.0, 0.0, 0.0));
                        if let Some(t) = st.target { prop_assert!(usize::from(t.seq) < m.items().len()); }
                        continue;
                    }
                };
                for o in m.handle(now, input) {
                    match o {
                        MissionOutput::SendRequest { to, seq, .. } => {
                            let p = peers.iter().position(|p| *p == to).unwrap();
                            prop_assert!(seq < last_count[p], "request {} >= count {}", seq, last_count[p]);
                        }
                        MissionOutput::SendItem { item, .. } => {
                            prop_assert!(usize::from(item.seq) < m.items().len());
                        }
                        MissionOutput::SendCurrent { seq, total, .. } => {
                            prop_assert!(seq < total.max(1));
                        }
                        _ => {}
                    }
                }
                prop_assert!(m.items().len() <= 512);
                for (i, it) in m.items().iter().enumerate() { prop_assert_eq!(usize::from(it.seq), i); }
            }
        }
    }
}
