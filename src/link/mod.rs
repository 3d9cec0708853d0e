//! The MAVLink link layer: UDP endpoints with a peer table ([`endpoint`]), framing with full error
//! counts ([`codec`]), and [`convert`], the only place MAVLink types meet the domain types of
//! [`crate::types`].

pub mod codec;
pub mod convert;
pub mod crc;
pub mod endpoint;
pub mod signing;
pub mod tlog;

pub use codec::{Decoder, Encoder, Frame, FrameError, LinkStats, Outgoing, RawCommand, Version};
pub use endpoint::{BlockingEndpoint, Endpoint, EndpointUrl, PeerTable, UdpMode, UrlError};

/// The daemon's MAVLink system id.
pub const OUR_SYSTEM_ID: u8 = 1;
/// The daemon's MAVLink component id (MAV_COMP_ID_AUTOPILOT1).
pub const OUR_COMPONENT_ID: u8 = 1;
