//! MAVLink 2 signing in the daemon: the key and policy from `--signing-key` and `[signing]`,
//! the signing clock kept ahead on disk, SETUP_SIGNING's key rotation, and the periodic
//! notice of refused frames.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use mavlink::dialects::common::MavMessage;

use super::dispatch::Admission;
use crate::config::Config;
use crate::link::codec::Signature;
use crate::link::signing::{self, Signing};
use crate::link::{Frame, LinkStats};
use crate::state::{StateDir, StateError, StateWriter};
use crate::types::{GcsOut, Severity};

/// At most one "Signing: refused ..." STATUSTEXT per this period.
const REPORT_PERIOD: Duration = Duration::from_secs(5);

/// MAVLink 2 signing as configured by `--signing-key` and the `[signing]` section.
pub struct SigningSetup {
    pub signing: Arc<Signing>,
    /// Message ids a GCS endpoint may pass unsigned.
    pub allow_unsigned: Vec<u32>,
    /// Sign and verify the vehicle link too.
    pub vehicle_link: bool,
}

impl SigningSetup {
    /// Loads the key (the operator's file, or the one a SETUP_SIGNING rotated to if that is
    /// newer), starts the clock past the persisted timestamp and persists a fresh reservation
    /// before anything is signed.
    pub fn open(
        key_file: &std::path::Path,
        config: &Config,
        state: &StateDir,
    ) -> anyhow::Result<Self> {
        let mut key =
            signing::load_key_file(key_file).map_err(|e| anyhow::anyhow!("--signing-key {e}"))?;
        let rotated = state.signing_key_path();
        let modified = |p: &std::path::Path| std::fs::metadata(p).and_then(|m| m.modified()).ok();
        if let (Some(r), Some(k)) = (modified(&rotated), modified(key_file))
            && r > k
        {
            key = signing::load_key_file(&rotated).map_err(|e| anyhow::anyhow!("{e}"))?;
            tracing::info!(
                "signing: using the key rotated by SETUP_SIGNING ({}), newer than {}",
                rotated.display(),
                key_file.display()
            );
        }
        let mut allow_unsigned = Vec::new();
        for name in &config.signing.allow_unsigned {
            match <mavlink::dialects::common::MavMessage as mavlink::Message>::message_id_from_name(
                name,
            ) {
                Some(id) => allow_unsigned.push(id),
                None => anyhow::bail!(
                    "{}: signing.allow_unsigned: {name:?} is not a MAVLink message of the common dialect",
                    config.source
                ),
            }
        }
        let persisted = state.load_signing_timestamp()?.unwrap_or(0);
        let signing = Arc::new(Signing::new(key, persisted.saturating_add(1)));
        if let Some(ts) = signing.reservation() {
            state.save_signing_timestamp(ts)?;
            signing.reserved(ts);
        }
        Ok(SigningSetup {
            signing,
            allow_unsigned,
            vehicle_link: config.signing.vehicle_link,
        })
    }

    /// The admission policy for GCS frames.
    pub fn admission(&self) -> Admission<'_> {
        Admission::Signed {
            allow_unsigned: &self.allow_unsigned,
        }
    }
}

/// Refusal counts already reported by STATUSTEXT, and when.
#[derive(Default)]
pub struct SigningReport {
    reported: (u64, u64, u64),
    last: Option<Instant>,
}

impl SigningReport {
    /// A STATUSTEXT if refusals grew since the last report and the period has passed.
    pub fn due(&mut self, now: Instant, stats: &LinkStats) -> Option<GcsOut> {
        let totals = (stats.unsigned_refused, stats.bad_signature, stats.replayed);
        if totals == self.reported
            || self
                .last
                .is_some_and(|t| now.saturating_duration_since(t) < REPORT_PERIOD)
        {
            return None;
        }
        let (u, b, r) = (
            totals.0.saturating_sub(self.reported.0),
            totals.1.saturating_sub(self.reported.1),
            totals.2.saturating_sub(self.reported.2),
        );
        self.reported = totals;
        self.last = Some(now);
        Some(GcsOut::StatusText {
            severity: Severity::Warning,
            // STATUSTEXT holds 50 characters: "Signing: refused 12 unsig 3 bad 4 replay".
            text: format!("Signing: refused {u} unsig {b} bad {r} replay"),
        })
    }
}

/// Keeps the persisted signing timestamp ahead of the clock: the writer saves it and then
/// marks it reserved (a failed write is logged and asked again on the next tick).
pub fn persist_clock(signing: &Signing, writer: &StateWriter) {
    if let Some(ts) = signing.reservation() {
        writer.save_signing_timestamp(ts);
    }
}

/// SETUP_SIGNING (#256): rotates the key, only from a frame that itself verified (so only a
/// holder of the current key can change it) and addressed to this system. The new key is
/// used at once in memory and written to `--state-dir/signing.key` (mode 0600), which the
/// next start prefers over `--signing-key` while it is the newer file. An all-zero key
/// (ArduPilot: "disable signing") is refused: signing cannot be switched off over MAVLink.
pub async fn setup_signing(
    setup: Option<&SigningSetup>,
    state: &StateDir,
    frame: &Frame,
) -> Vec<GcsOut> {
    let MavMessage::SETUP_SIGNING(d) = &frame.msg else {
        return Vec::new();
    };
    let text = |severity, text: String| vec![GcsOut::StatusText { severity, text }];
    let Some(setup) = setup else {
        tracing::warn!("SETUP_SIGNING ignored: the daemon runs without --signing-key");
        return text(
            Severity::Warning,
            "Signing: SETUP_SIGNING ignored (no --signing-key)".to_string(),
        );
    };
    if d.target_system != crate::link::OUR_SYSTEM_ID
        || (d.target_component != 0 && d.target_component != crate::link::OUR_COMPONENT_ID)
    {
        return Vec::new();
    }
    if !matches!(frame.signature, Signature::Verified { .. }) {
        // An allow-list must never open this; refused and counted like any unsigned frame.
        return text(
            Severity::Warning,
            "Signing: SETUP_SIGNING refused (not signed with the current key)".to_string(),
        );
    }
    if d.secret_key.iter().all(|b| *b == 0) {
        return text(
            Severity::Warning,
            "Signing: SETUP_SIGNING with an all-zero key refused (signing stays on)".to_string(),
        );
    }
    setup.signing.rotate(d.secret_key, d.initial_timestamp);
    tracing::warn!(
        "signing: key rotated by SETUP_SIGNING from {}/{}",
        frame.system_id,
        frame.component_id
    );
    // On a blocking thread: the write ends in two fsyncs.
    let (state, hex) = (state.clone(), signing::key_to_hex(&d.secret_key));
    let saved = tokio::task::spawn_blocking(move || state.save_signing_key(&hex))
        .await
        .unwrap_or_else(|e| {
            Err(StateError::Io {
                path: PathBuf::from(crate::state::SIGNING_KEY_FILE),
                reason: format!("the writing thread failed: {e}"),
            })
        });
    match saved {
        Ok(()) => text(
            Severity::Notice,
            format!(
                "Signing: key rotated by {}/{} (saved for restarts)",
                frame.system_id, frame.component_id
            ),
        ),
        Err(e) => {
            tracing::error!("{e}");
            text(
                Severity::Warning,
                format!(
                    "Signing: key rotated by {}/{} in memory only (cannot save it)",
                    frame.system_id, frame.component_id
                ),
            )
        }
    }
}
