//! One GCS datagram through the daemon: decoded (signatures verified by the endpoint's
//! decoder), admitted by the signing policy, converted to a request and handed to the
//! [`Core`]. The server runs it for every datagram of every GCS endpoint; the property tests
//! and the fuzz target run the same function without sockets.

use std::time::Instant;

use mavlink::Message as _;
use mavlink::dialects::common::MavMessage;

use super::core::{Core, Outputs, Sender};
use crate::link::codec::{self, Decoder, FrameError, Signature};
use crate::link::{Frame, convert};
use crate::types::GcsRequest;

/// Which GCS frames may be acted on.
#[derive(Debug, Clone, Copy)]
pub enum Admission<'a> {
    /// No signing: every frame.
    Open,
    /// Signing on: verified frames, and unsigned ones with these message ids.
    Signed { allow_unsigned: &'a [u32] },
}

impl Admission<'_> {
    /// Whether a frame with this signature state and message id may be acted on.
    pub fn admits(self, signature: Signature, message_id: u32) -> bool {
        match (self, signature) {
            (Admission::Open, _) | (_, Signature::Verified { .. }) => true,
            // The decoder verifies every signed frame; an unchecked one never reaches here.
            (Admission::Signed { .. }, Signature::Unchecked { .. }) => false,
            (Admission::Signed { allow_unsigned }, Signature::Unsigned) => {
                allow_unsigned.contains(&message_id)
            }
        }
    }
}

/// What one frame of a GCS datagram did, in the order of the frames.
#[derive(Debug)]
pub enum Handled {
    /// A request the core answered; `ack` is the command number owed one COMMAND_ACK.
    Request {
        request: GcsRequest,
        ack: Option<u16>,
        outputs: Outputs,
    },
    /// A mission-protocol message the core answered.
    Mission(Outputs),
    /// SETUP_SIGNING, admitted: rotating the key is the server's (it holds the key and the
    /// state directory).
    SetupSigning(Box<Frame>),
}

impl Handled {
    /// The core's outputs, when the core was asked.
    pub fn outputs_mut(&mut self) -> Option<&mut Outputs> {
        match self {
            Handled::Request { outputs, .. } | Handled::Mission(outputs) => Some(outputs),
            Handled::SetupSigning(_) => None,
        }
    }
}

/// Every frame of one datagram from a ground station, through `decoder` (the endpoint's:
/// its counters and signing state are per link) into `core`. `link` gives the id that routes
/// mission replies back to the datagram's sender.
pub fn gcs_datagram(
    core: &mut Core,
    decoder: &mut Decoder,
    admission: Admission<'_>,
    now: Instant,
    bytes: &[u8],
    mut link: impl FnMut() -> u32,
) -> Vec<Handled> {
    let mut handled = Vec::new();
    for r in decoder.decode(bytes) {
        let (sender, request, ack) = match r {
            Ok(frame) => {
                let id = frame.msg.message_id();
                if !admission.admits(frame.signature, id) {
                    tracing::debug!("GCS: unsigned message {id} refused");
                    decoder.refuse_unsigned();
                    continue;
                }
                if let MavMessage::SETUP_SIGNING(_) = &frame.msg {
                    handled.push(Handled::SetupSigning(Box::new(frame)));
                    continue;
                }
                if let Some(input) = convert::mission_from_gcs(&frame, link()) {
                    handled.push(Handled::Mission(core.on_mission(now, input)));
                    continue;
                }
                let Some(request) = convert::from_gcs(&frame) else {
                    continue;
                };
                let ack = convert::ack_for(&frame, &request);
                (sender(frame.system_id, frame.component_id), request, ack)
            }
            Err(FrameError::InvalidEnum {
                header, signature, ..
            }) if !admission.admits(signature, header.message_id) => {
                decoder.refuse_unsigned();
                continue;
            }
            Err(FrameError::InvalidEnum {
                header,
                command: Some(raw),
                ..
            }) => match convert::from_raw_command(&raw) {
                Some(request) => (
                    sender(header.system_id, header.component_id),
                    request,
                    Some(raw.command),
                ),
                None => continue,
            },
            Err(FrameError::InvalidEnum {
                header,
                command: None,
                ..
            }) if header.message_id == codec::MISSION_ITEM_INT_ID => {
                // An item whose command or frame the dialect cannot name: still answered
                // (UNSUPPORTED) so the upload does not hang.
                let link = link();
                for (h, raw) in codec::raw_mission_items(bytes) {
                    if h == header
                        && let Some(input) =
                            convert::mission_from_raw_item(&raw, h.system_id, h.component_id, link)
                    {
                        handled.push(Handled::Mission(core.on_mission(now, input)));
                    }
                }
                continue;
            }
            Err(e) => {
                tracing::debug!("GCS: dropped: {e}");
                continue;
            }
        };
        let outputs = core.on_gcs(now, sender, request.clone(), ack);
        handled.push(Handled::Request {
            request,
            ack,
            outputs,
        });
    }
    handled
}

fn sender(system: u8, component: u8) -> Sender {
    Sender { system, component }
}
