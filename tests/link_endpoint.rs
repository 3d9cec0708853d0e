//! A udpin endpoint answers every GCS that has sent to it, not only the last one.

use std::time::Duration;

use holdfast::link::codec::{Decoder, Encoder};
use holdfast::link::convert;
use holdfast::link::convert::ardusub::gcs_heartbeat;
use holdfast::link::{Endpoint, EndpointUrl};
use holdfast::types::{GcsRequest, Mode, SystemStatus, VehicleStatus};
use mavlink::dialects::common::{MavMessage, MavModeFlag, MavType};
use tokio::net::UdpSocket;
use tokio::time::timeout;

const WAIT: Duration = Duration::from_secs(5);

#[tokio::test]
async fn two_gcs_both_receive_send_all() {
    let url = EndpointUrl::parse("udpin:127.0.0.1:0").expect("url");
    let ep = Endpoint::bind(&url).await.expect("bind");
    let ep_addr = ep.local_addr().expect("local addr");

    let a = UdpSocket::bind("127.0.0.1:0").await.expect("bind a");
    let b = UdpSocket::bind("127.0.0.1:0").await.expect("bind b");
    let mut decoder = Decoder::new();
    let mut buf = [0u8; 2048];
    for (i, gcs) in [&a, &b].into_iter().enumerate() {
        let bytes = Encoder::new(255, 190 + i as u8).encode(&gcs_heartbeat());
        gcs.send_to(&bytes, ep_addr).await.expect("gcs send");
        let (n, from) = timeout(WAIT, ep.recv(&mut buf))
            .await
            .expect("endpoint recv in time")
            .expect("endpoint recv");
        assert_eq!(from, gcs.local_addr().expect("gcs addr"));
        let frames = decoder.decode(&buf[..n]);
        let frame = frames[0].as_ref().expect("valid heartbeat");
        assert_eq!(
            convert::from_gcs(frame),
            Some(GcsRequest::Heartbeat {
                system: 255,
                component: 190 + i as u8,
                version: 2
            })
        );
    }
    assert_eq!(ep.peers().len(), 2);

    let status = VehicleStatus {
        armed: true,
        mode: Mode::PosHold,
        system_status: SystemStatus::Active,
        errors_comm: 0,
        drop_rate_comm_centipercent: 0,
    };
    let out = Encoder::autopilot().encode(&convert::heartbeat(&status));
    assert_eq!(ep.send_all(&out).await, 2);

    for gcs in [&a, &b] {
        let mut rx = [0u8; 512];
        let (n, from) = timeout(WAIT, gcs.recv_from(&mut rx))
            .await
            .expect("gcs recv in time")
            .expect("gcs recv");
        assert_eq!(from, ep_addr);
        let frames = Decoder::new().decode(&rx[..n]);
        let Ok(frame) = &frames[0] else {
            panic!("bad frame {frames:?}")
        };
        let MavMessage::HEARTBEAT(hb) = &frame.msg else {
            panic!("want HEARTBEAT, got {:?}", frame.msg)
        };
        assert_eq!(hb.custom_mode, 16);
        assert_eq!(hb.mavtype, MavType::MAV_TYPE_SUBMARINE);
        assert!(
            hb.base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
        );
        assert_eq!((frame.system_id, frame.component_id), (1, 1));
    }
    assert_eq!(ep.send_errors(), 0);
}
