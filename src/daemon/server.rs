//! The async side of the daemon around [`Core`]: one task `select!`s over the GCS
//! datagrams (each through [`dispatch::gcs_datagram`]), the texts the control thread raised,
//! finished re-designs (weight changes and the gain schedule's operating points), a 10 Hz tick and the shutdown signal. The vehicle side (odometry in,
//! command out) runs on its own thread (`control_thread`); both reach the core through one
//! lock held for a single synchronous call. Each GCS endpoint has a reader task that only
//! moves datagrams (or a stream's whole frames, [`super::gcs_link`]) into a bounded channel; a
//! full channel drops and counts, it never blocks.
//! State files are written by a [`StateWriter`] thread, never on this one.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use tokio::sync::mpsc;

use super::Options;
use super::control_thread::{self, LockedCore};
use super::core::{Core, CoreError, ExcitationOutcome, Outputs, Redesign, Route, STREAMED};
use super::dispatch::{self, Admission, Handled};
use super::gcs_link::{GcsLink, Incoming};
use super::signing::{self, SigningReport, SigningSetup};
use super::vehicle::{self, VehicleTx};
use crate::config::Config;
use crate::link::codec::{Decoder, Encoder};
use crate::link::convert;
use crate::state::{StateDir, StateWriter};
use crate::types::GcsOut;

/// Period of the housekeeping tick (heartbeat, telemetry, failsafe checks).
const TICK: Duration = Duration::from_millis(100);
/// Longest the control thread blocks in a receive before it checks for a stop.
const VEHICLE_POLL: Duration = Duration::from_millis(100);
/// Batches of texts the control thread may queue for the ground stations.
const TEXT_QUEUE: usize = 256;
/// Datagrams queued between the GCS readers and the core before new ones are dropped.
const GCS_QUEUE: usize = 1024;
/// Most peers with their own message intervals per GCS endpoint (the schedule is per-peer
/// state: without a bound, SET_MESSAGE_INTERVAL from spoofed source ports grows it forever).
const MAX_SCHEDULED_PEERS: usize = 64;

struct Gcs {
    endpoint: GcsLink,
    decoder: Decoder,
    encoder: Encoder,
    /// Per-peer message intervals set by SET_MESSAGE_INTERVAL / REQUEST_DATA_STREAM.
    schedule: HashMap<SocketAddr, HashMap<u32, Interval>>,
    last_sent: HashMap<(SocketAddr, u32), Instant>,
}

/// A peer's choice for one streamed message.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Interval {
    Off,
    Every(Duration),
}

impl Gcs {
    fn set_interval(&mut self, peer: SocketAddr, message_id: u32, interval_us: i64) {
        if !self.schedule.contains_key(&peer) && self.schedule.len() >= MAX_SCHEDULED_PEERS {
            // Many spoofed source ports: forget the peers the endpoint no longer tracks (its
            // peer table is bounded), and if it is still full ignore the newcomer.
            let live = self.endpoint.destinations(Instant::now());
            self.schedule.retain(|p, _| live.contains(p));
            self.last_sent.retain(|(p, _), _| live.contains(p));
            if self.schedule.len() >= MAX_SCHEDULED_PEERS {
                tracing::debug!("message interval for {peer} ignored: schedule table full");
                return;
            }
        }
        let entry = self.schedule.entry(peer).or_default();
        match interval_us {
            -1 => {
                entry.insert(message_id, Interval::Off);
            }
            0 => {
                entry.remove(&message_id);
            }
            us if us > 0 => {
                entry.insert(
                    message_id,
                    Interval::Every(Duration::from_micros(us as u64)),
                );
            }
            _ => {}
        }
    }

    /// Whether a streamed message is due for `peer` now (and books it as sent).
    fn due(&mut self, peer: SocketAddr, message_id: u32, now: Instant) -> bool {
        if !STREAMED.contains(&message_id) {
            return true;
        }
        match self.schedule.get(&peer).and_then(|m| m.get(&message_id)) {
            None => true,
            Some(Interval::Off) => false,
            Some(Interval::Every(d)) => {
                let last = self.last_sent.get(&(peer, message_id));
                if last.is_none_or(|t| now.saturating_duration_since(*t) + TICK / 2 >= *d) {
                    self.last_sent.insert((peer, message_id), now);
                    true
                } else {
                    false
                }
            }
        }
    }
}

/// Runs until SIGINT/SIGTERM, or with `options.excitation` until it has ended (its outcome).
pub async fn run(config: Config, options: Options) -> anyhow::Result<Option<ExcitationOutcome>> {
    let state_path = options
        .state_dir
        .clone()
        .unwrap_or_else(StateDir::default_path);
    let state = StateDir::open(&state_path)?;
    let _claim = state.claim()?;
    let signing_setup = match &options.signing_key {
        Some(key_file) => Some(SigningSetup::open(key_file, &config, &state)?),
        None => None,
    };
    let signer = signing_setup.as_ref().map(|s| s.signing.clone());
    let saved = state.load_params()?;
    let mut core = Core::new(config.clone(), &saved).map_err(|e| match e {
        CoreError::SavedParam { .. } => anyhow::anyhow!(
            "{}: {e} (fix or delete the file to start from the configuration)",
            state.path().join(crate::state::PARAMS_FILE).display()
        ),
        e => anyhow::anyhow!("{}: {e}", config.source),
    })?;

    if let Some(e) = options.excitation.clone() {
        core.set_excitation(e);
    }
    if let Some(saved_mission) = state.load_mission()? {
        tracing::info!("mission restored: {} items", saved_mission.items.len());
        core.restore_mission(saved_mission);
    }
    let mut links = Links::default();
    let tlog = match &options.tlog {
        Some(path) => Some(Arc::new(crate::link::tlog::Tlog::create(path).map_err(
            |e| anyhow::anyhow!("--tlog {}: cannot create: {e}", path.display()),
        )?)),
        None => None,
    };

    let dropped = Arc::new(AtomicU64::new(0));
    let (tx, mut rx) = mpsc::channel::<Incoming>(GCS_QUEUE);
    let mut gcs = Vec::new();
    for url in &options.gcs {
        let gcs_tlog = tlog.clone().filter(|_| !options.tlog_vehicle_only);
        let endpoint = GcsLink::open(url, gcs.len(), gcs_tlog, tx.clone(), dropped.clone()).await?;
        tracing::info!("GCS endpoint {url} (local {})", endpoint.local());
        let link_id = u8::try_from(gcs.len() + 1).unwrap_or(u8::MAX);
        let (decoder, encoder) = match &signer {
            Some(s) => (
                Decoder::with_signing(s.clone()),
                Encoder::autopilot().with_signing(s.clone(), link_id),
            ),
            None => (Decoder::new(), Encoder::autopilot()),
        };
        gcs.push(Gcs {
            endpoint,
            decoder,
            encoder,
            schedule: HashMap::new(),
            last_sent: HashMap::new(),
        });
    }
    let vehicle_signing = signing_setup
        .as_ref()
        .filter(|s| s.vehicle_link)
        .map(|s| s.signing.clone());
    let (vehicle_rx, vehicle) = vehicle::open(
        &options.vehicle,
        options.backend,
        &config,
        tlog.clone(),
        vehicle_signing,
        VEHICLE_POLL,
    )?;
    if let Some(s) = &signing_setup {
        tracing::info!(
            "MAVLink 2 signing on: GCS frames act only if verified (unsigned allowed: {:?}), vehicle link {}",
            config.signing.allow_unsigned,
            if s.vehicle_link { "signed" } else { "unsigned" }
        );
    }
    let mut signing_report = SigningReport::default();
    tracing::info!(
        "holdfast {} up: vehicle {}, controller {} at {} Hz over {:?}, state in {}",
        env!("CARGO_PKG_VERSION"),
        vehicle.describe(),
        config.controller.mode.name(),
        config.controller.rate_hz,
        config
            .controller
            .dofs
            .iter()
            .map(|d| d.name())
            .collect::<Vec<_>>(),
        state.path().display()
    );

    let admission = signing_setup
        .as_ref()
        .map_or(Admission::Open, SigningSetup::admission);
    let clock = signer.clone();
    let writer = StateWriter::spawn(state.clone(), move |ts| {
        if let Some(s) = &clock {
            s.reserved(ts);
        }
    })
    .map_err(|e| anyhow::anyhow!("cannot start the state writer: {e}"))?;
    drop(tx);
    let core = LockedCore::new(core);
    let (text_tx, mut text_rx) = mpsc::channel::<Vec<GcsOut>>(TEXT_QUEUE);
    let control = control_thread::spawn(
        core.clone(),
        vehicle_rx,
        vehicle.clone(),
        text_tx,
        dropped.clone(),
    )
    .map_err(|e| anyhow::anyhow!("cannot start the control thread: {e}"))?;
    let mut failure = None;
    let mut outcome = None;

    // Re-designs (a weight change, a new operating point of the gain schedule) run on a
    // blocking thread, off the control path; the result comes back here and is swapped in by
    // the core.
    let (redesign_tx, mut redesign_rx) = mpsc::channel::<Designed>(8);

    let mut tick = tokio::time::interval(TICK);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let shutdown = shutdown_signal();
    tokio::pin!(shutdown);

    loop {
        // Not `biased`: branches are polled from a random start, so a flood on one link
        // (junk on the vehicle port, say) cannot starve the GCS, the tick or the shutdown.
        tokio::select! {
            _ = &mut shutdown => break,
            texts = text_rx.recv() => match texts {
                Some(texts) => broadcast(&mut gcs, &texts).await,
                None => {
                    failure = Some(anyhow::anyhow!("the control thread ended: no vehicle input is being answered"));
                    break;
                }
            },
            Some((i, from, bytes)) = rx.recv() => {
                let now = Instant::now();
                let decoder = &mut gcs[i].decoder;
                let handled = core.with(|c| {
                    let mut handled = dispatch::gcs_datagram(c, decoder, admission, now, &bytes, || links.id(i, from));
                    // Sent under the lock, in the order the core made them.
                    for cmd in handled.iter_mut().filter_map(|h| h.outputs_mut()?.command.take()) {
                        vehicle.send_command(&cmd);
                    }
                    handled
                });
                for h in handled {
                    match h {
                        Handled::Request { outputs, .. } | Handled::Mission(outputs) => {
                            for (message_id, interval_us) in &outputs.intervals {
                                gcs[i].set_interval(from, *message_id, *interval_us);
                            }
                            deliver(outputs, &mut gcs, Some((i, from)), &links, &redesign_tx).await;
                        }
                        Handled::SetupSigning(frame) => {
                            let out = signing::setup_signing(signing_setup.as_ref(), &state, &frame).await;
                            broadcast(&mut gcs, &out).await;
                        }
                    }
                }
                persist(&core, &writer);
            }
            Some((redesign, result)) = redesign_rx.recv() => {
                let outputs = on_core(&core, &vehicle, |c| c.finish_redesign(redesign, result));
                deliver(outputs, &mut gcs, None, &links, &redesign_tx).await;
                persist(&core, &writer);
            }
            _ = tick.tick() => {
                let now = Instant::now();
                let mut stats = vehicle.stats();
                for g in &gcs {
                    stats = stats.plus(g.decoder.stats()).plus(&g.endpoint.framing_stats());
                }
                let unix_usec = std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0, |d| d.as_micros() as u64);
                let mut tick_out = core.with(|c| {
                    let mut t = c.tick(now, unix_usec, &stats, dropped.load(Ordering::Relaxed));
                    if let Some(cmd) = t.command.take() {
                        vehicle.send_command(&cmd);
                    }
                    t
                });
                if let Some(s) = &signing_setup {
                    tick_out.out.extend(signing_report.due(now, &stats));
                    signing::persist_clock(&s.signing, &writer);
                }
                if let Some(status) = tick_out.heartbeat {
                    vehicle.send_heartbeat(&status);
                }
                if let Some(status) = tick_out.status {
                    vehicle.sync(now, &status);
                }
                if let Some(r) = tick_out.redesign.take() {
                    spawn_redesign(r, &redesign_tx);
                }
                broadcast(&mut gcs, &tick_out.out).await;
                for m in &tick_out.mission {
                    send_mission(&mut gcs, &links, m).await;
                }
                if let Some(t) = &tlog {
                    t.flush();
                }
                outcome = core.with(|c| c.excitation_outcome(now));
                if outcome.is_some() {
                    break;
                }
            }
        }
    }

    let (params, mission) = core.stop(&vehicle);
    vehicle.release();
    // The thread sees the stop within one poll period (or has already ended).
    if control.join().is_err() {
        tracing::error!("the control thread panicked");
    }
    if let Some(params) = params {
        writer.save_params(params);
    }
    if let Some(mission) = mission {
        writer.save_mission(mission);
    }
    if let Some(s) = &signing_setup {
        // Every timestamp used is at or below the clock: the next start begins above it.
        writer.save_signing_timestamp(s.signing.clock());
    }
    // Everything pending is on disk before the process exits.
    writer.finish()?;
    if let Some(t) = &tlog {
        t.flush();
        tracing::info!("telemetry log {}", t.path());
    }
    match failure {
        Some(e) => Err(e),
        None => {
            tracing::info!("stopped: zero thrust sent, state flushed");
            Ok(outcome)
        }
    }
}

/// One core call from the server; the vehicle command it produced is sent under the same lock.
fn on_core(
    core: &LockedCore,
    vehicle: &VehicleTx,
    f: impl FnOnce(&mut Core) -> Outputs,
) -> Outputs {
    core.with(|c| {
        let mut outputs = f(c);
        if let Some(cmd) = outputs.command.take() {
            vehicle.send_command(&cmd);
        }
        outputs
    })
}

/// Sends what the core produced for the ground stations (the thruster command went out in
/// [`on_core`]): replies to the asking peer (or to all when there is none), broadcasts, and
/// starts a re-design on a blocking thread.
async fn deliver(
    outputs: Outputs,
    gcs: &mut [Gcs],
    asker: Option<(usize, SocketAddr)>,
    links: &Links,
    redesign_tx: &mpsc::Sender<Designed>,
) {
    for (route, out) in outputs.out {
        match (route, asker) {
            (Route::Sender, Some((i, from))) => send_to(&mut gcs[i], from, &out).await,
            _ => broadcast(gcs, std::slice::from_ref(&out)).await,
        }
    }
    for m in &outputs.mission {
        send_mission(gcs, links, m).await;
    }
    if let Some(r) = outputs.redesign {
        spawn_redesign(r, redesign_tx);
    }
}

/// A finished re-design on its way back to the core.
type Designed = (
    Redesign,
    Result<crate::design::Design, crate::design::DesignError>,
);

/// Runs a design on a blocking thread; the result goes to `tx`. The core holds one in flight
/// at a time, so the channel never fills.
fn spawn_redesign(r: Redesign, tx: &mpsc::Sender<Designed>) {
    let tx = tx.clone();
    tokio::task::spawn_blocking(move || {
        let result = r.run();
        let _ = tx.blocking_send((r, result));
    });
}

/// Hands what changed to the state writer (a failed write is logged, never fatal).
fn persist(core: &LockedCore, writer: &StateWriter) {
    let (params, mission) = core.with(|c| (c.take_dirty_params(), c.take_dirty_mission()));
    if let Some(params) = params {
        writer.save_params(params);
    }
    if let Some(mission) = mission {
        writer.save_mission(mission);
    }
}

/// Opaque ids for (endpoint, peer address), so mission replies find their way back even when
/// two clients share a MAVLink system/component. Bounded: past the limit the table restarts.
#[derive(Default)]
struct Links {
    by_peer: HashMap<(usize, SocketAddr), u32>,
    peers: Vec<(usize, SocketAddr)>,
}

/// Most distinct GCS peers remembered for mission replies.
const MAX_LINKS: usize = 256;

impl Links {
    fn id(&mut self, endpoint: usize, addr: SocketAddr) -> u32 {
        if let Some(id) = self.by_peer.get(&(endpoint, addr)) {
            return *id;
        }
        if self.peers.len() >= MAX_LINKS {
            self.by_peer.clear();
            self.peers.clear();
        }
        let id = self.peers.len() as u32;
        self.peers.push((endpoint, addr));
        self.by_peer.insert((endpoint, addr), id);
        id
    }

    fn peer(&self, id: u32) -> Option<(usize, SocketAddr)> {
        self.peers.get(id as usize).copied()
    }
}

/// A mission-protocol reply to the peer it names.
async fn send_mission(gcs: &mut [Gcs], links: &Links, m: &crate::mission::MissionOutput) {
    use crate::mission::MissionOutput as M;
    let to = match m {
        M::SendCount { to, .. }
        | M::SendRequest { to, .. }
        | M::SendItem { to, .. }
        | M::SendAck { to, .. } => *to,
        _ => return,
    };
    let Some((i, addr)) = links.peer(to.link) else {
        return;
    };
    if let (Some(g), Some(msg)) = (gcs.get_mut(i), convert::mission_to_gcs(m)) {
        let bytes = g.encoder.encode(&msg);
        let _ = g.endpoint.send_to(&bytes, addr).await;
    }
}

async fn broadcast(gcs: &mut [Gcs], outs: &[GcsOut]) {
    let now = Instant::now();
    for g in gcs.iter_mut() {
        let destinations = g.endpoint.destinations(now);
        for out in outs {
            for o in convert::to_gcs(out) {
                let id = o.message_id();
                let bytes = g.encoder.encode_outgoing(&o);
                for d in &destinations {
                    if g.due(*d, id, now) {
                        let _ = g.endpoint.send_to(&bytes, *d).await;
                    }
                }
            }
        }
    }
}

async fn send_to(g: &mut Gcs, to: SocketAddr, out: &GcsOut) {
    for o in convert::to_gcs(out) {
        let bytes = g.encoder.encode_outgoing(&o);
        let _ = g.endpoint.send_to(&bytes, to).await;
    }
}

async fn shutdown_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = term.recv() => {}
                }
            }
            Err(_) => {
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}
