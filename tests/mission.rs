//! The mission service end to end: upload (MISSION_COUNT -> MISSION_REQUEST_INT ->
//! MISSION_ITEM_INT -> MISSION_ACK), download, execution in AUTO against the SITL with
//! MISSION_ITEM_REACHED per item and POSHOLD at the end, persistence across a restart, and
//! fence/rally answered as unsupported.

mod common;

use std::process::Command;
use std::time::Duration;

use common::*;
use mavlink::dialects::common::*;

const T: Duration = Duration::from_secs(5);

fn item(seq: u16, north_m: f64, east_m: f64, hold_s: f32) -> MavMessage {
    MavMessage::MISSION_ITEM_INT(MISSION_ITEM_INT_DATA {
        param1: hold_s,
        param2: 0.3, // acceptance radius, m
        param3: 0.0,
        param4: f32::NAN,
        // MAV_FRAME_LOCAL_NED in MISSION_ITEM_INT: x, y in metres x 1e4.
        x: (north_m * 1e4) as i32,
        y: (east_m * 1e4) as i32,
        z: 0.0,
        seq,
        command: MavCmd::MAV_CMD_NAV_WAYPOINT,
        target_system: 1,
        target_component: 1,
        frame: MavFrame::MAV_FRAME_LOCAL_NED,
        current: 0,
        autocontinue: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    })
}

fn upload(gcs: &mut Gcs, items: &[MavMessage]) -> MavMissionResult {
    gcs.send(&MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
        count: items.len() as u16,
        target_system: 1,
        target_component: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        opaque_id: 0,
    }));
    loop {
        let next = gcs.wait_for(T, "MISSION_REQUEST_INT or MISSION_ACK", |_, m| match m {
            MavMessage::MISSION_REQUEST_INT(r) => Some(Ok(r.seq)),
            MavMessage::MISSION_ACK(a) => Some(Err(a.mavtype)),
            _ => None,
        });
        match next {
            Ok(seq) => gcs.send(&items[usize::from(seq)]),
            Err(result) => return result,
        }
    }
}

fn download(gcs: &mut Gcs) -> Vec<MISSION_ITEM_INT_DATA> {
    gcs.send(&MavMessage::MISSION_REQUEST_LIST(
        MISSION_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        },
    ));
    let count = gcs.wait_for(T, "MISSION_COUNT", |_, m| match m {
        MavMessage::MISSION_COUNT(c) => Some(c.count),
        _ => None,
    });
    let mut out = Vec::new();
    for seq in 0..count {
        gcs.send(&MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq,
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        }));
        out.push(gcs.wait_for(T, "MISSION_ITEM_INT", |_, m| match m {
            MavMessage::MISSION_ITEM_INT(d) if d.seq == seq => Some(d.clone()),
            _ => None,
        }));
    }
    gcs.send(&MavMessage::MISSION_ACK(MISSION_ACK_DATA {
        target_system: 1,
        target_component: 1,
        mavtype: MavMissionResult::MAV_MISSION_ACCEPTED,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        opaque_id: 0,
    }));
    out
}

#[test]
fn mission_upload_download_run_and_persist() {
    let dir = temp_dir("mission");
    let vport = free_udp_port();
    let mut gcs = Gcs::new();
    let mut daemon = start_daemon(&mut gcs, vport, &dir, &[]);
    let items = [
        item(0, 1.5, 0.0, 2.0),
        item(1, 1.5, 1.5, 2.0),
        item(2, 0.0, 1.0, 0.0),
    ];
    assert_eq!(
        upload(&mut gcs, &items),
        MavMissionResult::MAV_MISSION_ACCEPTED
    );
    let back = download(&mut gcs);
    assert_eq!(back.len(), 3);
    assert_eq!(
        (back[1].x, back[1].y),
        (15000, 15000),
        "local x/y in metres x 1e4"
    );
    assert_eq!(back[0].param1, 2.0);
    assert_eq!(back[0].frame, MavFrame::MAV_FRAME_LOCAL_NED);
    // Fence and rally are answered as unsupported, not mistaken for missions.
    gcs.send(&MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
        count: 1,
        target_system: 1,
        target_component: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_FENCE,
        opaque_id: 0,
    }));
    let r = gcs.wait_for(T, "MISSION_ACK for the fence", |_, m| match m {
        MavMessage::MISSION_ACK(a) if a.mission_type == MavMissionType::MAV_MISSION_TYPE_FENCE => {
            Some(a.mavtype)
        }
        _ => None,
    });
    assert_eq!(r, MavMissionResult::MAV_MISSION_UNSUPPORTED);

    let mut sitl_cmd = Command::new(sitl_bin());
    sitl_cmd
        .arg("--autopilot")
        .arg(format!("udpout:127.0.0.1:{vport}"))
        .args(["--speed", "25", "--duration", "400", "--calm"])
        .env("RUST_LOG", "warn");
    let _sitl = ChildGuard::spawn("holdfast-sitl", sitl_cmd);
    gcs.wait_estimate(T * 4);
    assert_eq!(gcs.arm(), MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(gcs.set_mode(3), MavResult::MAV_RESULT_ACCEPTED, "AUTO");
    let mut reached = Vec::new();
    while reached.len() < 3 {
        let seq = gcs.wait_for(
            Duration::from_secs(30),
            "MISSION_ITEM_REACHED",
            |_, m| match m {
                MavMessage::MISSION_ITEM_REACHED(r) => Some(r.seq),
                _ => None,
            },
        );
        reached.push(seq);
    }
    assert_eq!(reached, vec![0, 1, 2]);
    let hb = gcs.wait_for(
        Duration::from_secs(20),
        "POSHOLD after the mission",
        |h, m| match m {
            MavMessage::HEARTBEAT(d) if h.system_id == 1 && d.custom_mode == 16 => Some(d.clone()),
            _ => None,
        },
    );
    assert!(
        hb.base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
    );
    let pos = gcs.wait_estimate(T);
    assert!(
        (pos.x - 0.0).abs() < 0.3 && (pos.y - 1.0).abs() < 0.3,
        "ends at the last item: {pos:?}"
    );

    // The mission survives a restart of the daemon.
    daemon.terminate();
    assert!(daemon.wait(Duration::from_secs(10)).success());
    let mut gcs2 = Gcs::new();
    let _daemon2 = start_daemon(&mut gcs2, free_udp_port(), &dir, &[]);
    let back = download(&mut gcs2);
    assert_eq!(back.len(), 3, "mission persisted in --state-dir");
    assert_eq!((back[2].x, back[2].y), (0, 10000));
}
