//! The MAVLink link layer: UDP endpoints with a peer table and TCP / serial byte streams
//! ([`endpoint`]), framing with full error
//! counts ([`codec`]), signing ([`signing`]), the telemetry log ([`tlog`]), and [`convert`], the
//! only place MAVLink types meet the domain types of [`crate::types`].

pub mod codec;
pub mod convert;
pub mod endpoint;
pub mod signing;
pub mod tlog;

pub use codec::{Decoder, Encoder, Frame, FrameError, LinkStats, Outgoing, RawCommand, Version};
pub use endpoint::{
    BlockingEndpoint, Endpoint, EndpointUrl, LinkUrl, PeerTable, StreamEndpoint, UdpMode, UrlError,
};

/// The daemon's MAVLink system id (read-only parameter `SYSID_THISMAV`).
pub const OUR_SYSTEM_ID: u8 = 1;
/// The daemon's MAVLink component id (MAV_COMP_ID_AUTOPILOT1).
pub const OUR_COMPONENT_ID: u8 = 1;
/// Longest PARAM_* name, bytes (`param_id` is `char[16]`, no NUL needed at 16).
pub const PARAM_NAME_MAX_BYTES: usize = 16;
/// Longest STATUSTEXT text, bytes (`text` is `char[50]`).
pub const STATUSTEXT_MAX_BYTES: usize = 50;
/// Longest NAMED_VALUE_FLOAT name, bytes (`name` is `char[10]`).
pub const NAMED_VALUE_NAME_MAX_BYTES: usize = 10;

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{NAMED_VALUE_FLOAT_DATA, PARAM_VALUE_DATA, STATUSTEXT_DATA};

    #[test]
    fn name_lengths_are_the_dialects() {
        assert_eq!(
            PARAM_VALUE_DATA::default().param_id.len(),
            PARAM_NAME_MAX_BYTES
        );
        assert_eq!(STATUSTEXT_DATA::default().text.len(), STATUSTEXT_MAX_BYTES);
        assert_eq!(
            NAMED_VALUE_FLOAT_DATA::default().name.len(),
            NAMED_VALUE_NAME_MAX_BYTES
        );
    }

    #[test]
    fn the_simulated_vehicle_shares_our_system_id() {
        // One vehicle, two components: the odometry source and this autopilot.
        assert_eq!(holdfast_sitl::link::SYSTEM_ID, OUR_SYSTEM_ID);
        assert_ne!(holdfast_sitl::link::COMPONENT_ID, OUR_COMPONENT_ID);
    }
}
