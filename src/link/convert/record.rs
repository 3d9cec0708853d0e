//! A telemetry log's frames -> the [`Record`] identification fits, in log order: ODOMETRY in and
//! SET_ACTUATOR_CONTROL_TARGET out (holdfast's vehicle contract), or ArduSub's
//! LOCAL_POSITION_NED + ATTITUDE in and MANUAL_CONTROL out (the ArduSub backend, or any pilot
//! of an ArduSub vehicle in MANUAL), the sticks turned into thrust through ArduSub's mixer.

use mavlink::dialects::common::{MavAutopilot, MavMessage, MavModeFlag};

use super::ardusub::StickMap;
use super::{OdometryAssembler, odometry_from};
use crate::identify::{Record, RecordItem};
use crate::link::codec::Decoder;
use crate::link::{OUR_COMPONENT_ID, OUR_SYSTEM_ID};
use crate::types::{Odometry, ThrusterCommand};

/// One decoded entry before the log's odometry source is known.
enum Entry {
    Item(RecordItem),
    /// A LOCAL_POSITION_NED + ATTITUDE pair: used only when the log has no ODOMETRY.
    Split(Odometry),
    /// A MANUAL_CONTROL's thrust: used only when the log has no SET_ACTUATOR_CONTROL_TARGET.
    Sticks(ThrusterCommand),
}

/// Decodes each frame of a log (bytes of one frame each) into the record. With `sticks` (the
/// configuration's `[ardusub]` map) each MANUAL_CONTROL becomes the thrust it asks of ArduSub;
/// without, MANUAL_CONTROL is counted. ArduSub's odometry is kept only while its HEARTBEAT says
/// armed in MANUAL (or before its first HEARTBEAT): in its other modes its own controllers
/// thrust, not the sticks. Frames that do not decode and refused odometry are counted,
/// everything else is ignored.
pub fn record_from_frames<'a>(
    frames: impl IntoIterator<Item = &'a [u8]>,
    sticks: Option<&StickMap>,
) -> Record {
    let mut decoder = Decoder::new();
    let mut record = Record::default();
    let mut assembler = OdometryAssembler::new(50);
    let mut entries = Vec::new();
    let mut refused_split = 0;
    // ArduSub armed in MANUAL, by its last HEARTBEAT (None: none seen).
    let mut manual: Option<bool> = None;
    for bytes in frames {
        decoder.decode_each(bytes, |frame| {
            let Ok(frame) = frame else {
                record.undecodable += 1;
                return;
            };
            match &frame.msg {
                MavMessage::ODOMETRY(_) => match odometry_from(&frame) {
                    Ok(o) => entries.push(Entry::Item(RecordItem::Odometry(o))),
                    Err(_) => record.refused_odometry += 1,
                },
                MavMessage::LOCAL_POSITION_NED(_) | MavMessage::ATTITUDE(_) => {
                    match assembler.push(&frame) {
                        Some(Ok(o)) if manual != Some(false) => entries.push(Entry::Split(o)),
                        Some(Ok(_)) | None => {}
                        Some(Err(_)) => refused_split += 1,
                    }
                }
                MavMessage::SET_ACTUATOR_CONTROL_TARGET(d) if d.group_mlx == 0 => {
                    entries.push(Entry::Item(RecordItem::Command(ThrusterCommand {
                        time_usec: d.time_usec,
                        controls: d.controls,
                        count: d.controls.len(),
                    })));
                }
                MavMessage::MANUAL_CONTROL(d) => match sticks {
                    Some(map) => entries.push(Entry::Sticks(map.thrust_shares(&map.inputs(d), 0))),
                    None => record.manual_control += 1,
                },
                MavMessage::HEARTBEAT(h)
                    if h.autopilot == MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA =>
                {
                    let armed = h
                        .base_mode
                        .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                    manual = Some(armed && h.custom_mode == super::ardusub::mode::MANUAL);
                }
                // holdfast's own HEARTBEAT: its telemetry (LOCAL_POSITION_NED, ATTITUDE of its
                // estimate) is in the log under the id ArduSub uses too.
                MavMessage::HEARTBEAT(h)
                    if h.autopilot == MavAutopilot::MAV_AUTOPILOT_GENERIC
                        && frame.system_id == OUR_SYSTEM_ID
                        && frame.component_id == OUR_COMPONENT_ID =>
                {
                    record.holdfast_telemetry = true;
                }
                _ => {}
            }
        });
    }
    let contract_odometry = entries
        .iter()
        .any(|e| matches!(e, Entry::Item(RecordItem::Odometry(_))));
    let contract_commands = entries
        .iter()
        .any(|e| matches!(e, Entry::Item(RecordItem::Command(_))));
    if !contract_odometry {
        record.refused_odometry += refused_split;
    }
    for e in entries {
        match e {
            Entry::Item(i) => record.items.push(i),
            Entry::Split(o) if !contract_odometry => {
                record.split_odometry += 1;
                record.items.push(RecordItem::Odometry(o));
            }
            Entry::Sticks(c) if !contract_commands => record.items.push(RecordItem::Command(c)),
            Entry::Split(_) | Entry::Sticks(_) => {}
        }
    }
    record
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::codec::Encoder;
    use crate::link::convert::set_actuator_control_target;
    use mavlink::dialects::common::{HEARTBEAT_DATA, MANUAL_CONTROL_DATA};

    #[test]
    fn odometry_and_commands_in_order_the_rest_counted() {
        let mut vehicle = Encoder::new(1, 197);
        let mut daemon = Encoder::autopilot();
        let odo = vehicle.encode(&crate::link::codec::test_support::odometry());
        let cmd = ThrusterCommand {
            time_usec: 7,
            controls: [0.5; 8],
            count: 3,
        };
        let out = set_actuator_control_target(&cmd, 1, 197).expect("finite");
        let cmd_bytes = daemon.encode(&out);
        let hb = daemon.encode(&MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()));
        let sticks = daemon.encode(&MavMessage::MANUAL_CONTROL(MANUAL_CONTROL_DATA::default()));
        let mut bad = odo.clone();
        let last = bad.len() - 1;
        bad[last] ^= 0xff; // CRC
        let frames: Vec<&[u8]> = vec![&odo, &cmd_bytes, &hb, &sticks, &bad, &odo];
        let r = record_from_frames(frames, None);
        assert_eq!((r.odometry_count(), r.command_count()), (2, 1));
        assert!(matches!(r.items[0], RecordItem::Odometry(_)));
        let RecordItem::Command(c) = &r.items[1] else {
            panic!("a command second: {:?}", r.items[1])
        };
        assert_eq!(
            (c.controls[0], c.controls[2], c.controls[3]),
            (0.5, 0.5, 0.0)
        );
        assert_eq!(
            (r.manual_control, r.undecodable, r.refused_odometry),
            (1, 1, 0)
        );
    }

    fn split_odometry_frames(enc: &mut Encoder, time_boot_ms: u32, vx: f32) -> Vec<Vec<u8>> {
        use mavlink::dialects::common::{ATTITUDE_DATA, LOCAL_POSITION_NED_DATA};
        vec![
            enc.encode(&MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms,
                z: 5.0,
                vx,
                ..Default::default()
            })),
            enc.encode(&MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms,
                ..Default::default()
            })),
        ]
    }

    #[test]
    fn an_ardusub_log_pairs_its_odometry_and_turns_sticks_into_thrust() {
        let config = crate::config::Config::from_toml_str(
            include_str!("../../../config/ardusub-sitl.toml"),
            "ardusub-sitl.toml",
        )
        .expect("config/ardusub-sitl.toml loads");
        let map = StickMap::new(config.ardusub.as_ref().expect("[ardusub]")).expect("rank 4");
        let mut ardusub = Encoder::new(1, 1);
        let mut pilot = Encoder::new(255, 190);
        let sticks = pilot.encode(&MavMessage::MANUAL_CONTROL(MANUAL_CONTROL_DATA {
            target: 1,
            x: 500,
            z: 500,
            ..Default::default()
        }));
        let mut frames = split_odometry_frames(&mut ardusub, 1000, 0.0);
        frames.push(sticks.clone());
        frames.extend(split_odometry_frames(&mut ardusub, 1040, 0.1));
        let r = record_from_frames(frames.iter().map(Vec::as_slice), Some(&map));
        assert_eq!((r.odometry_count(), r.command_count()), (2, 1));
        assert_eq!((r.split_odometry, r.holdfast_telemetry), (2, false));
        let RecordItem::Odometry(o) = &r.items[2] else {
            panic!("odometry third: {:?}", r.items[2])
        };
        assert_eq!(o.time_usec, 1_040_000);
        assert!((o.velocity_body_mps.x - 0.1).abs() < 1e-6);
        // x = 500 at js_gain 0.5 is a forward input of 0.25: M1 = -0.25 -> share -0.0625.
        let RecordItem::Command(c) = &r.items[1] else {
            panic!("the sticks second: {:?}", r.items[1])
        };
        assert!((f64::from(c.controls[0]) + 0.0625).abs() < 1e-6, "{c:?}");
        assert_eq!(c.controls[4], 0.0);
        // ArduSub in ALT_HOLD (its own depth loop thrusts): its odometry is left out until it
        // is armed in MANUAL again.
        let ardusub_heartbeat = |enc: &mut Encoder, custom_mode: u32| {
            enc.encode(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                base_mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
                custom_mode,
                ..Default::default()
            }))
        };
        let mut held = vec![ardusub_heartbeat(
            &mut ardusub,
            super::super::ardusub::mode::ALT_HOLD,
        )];
        held.extend(split_odometry_frames(&mut ardusub, 2000, 0.0));
        held.push(ardusub_heartbeat(
            &mut ardusub,
            super::super::ardusub::mode::MANUAL,
        ));
        held.extend(split_odometry_frames(&mut ardusub, 2040, 0.0));
        let r = record_from_frames(held.iter().map(Vec::as_slice), Some(&map));
        assert_eq!(r.odometry_count(), 1, "only the sample in MANUAL");
        // Without the map the sticks are only counted.
        let bare = record_from_frames(frames.iter().map(Vec::as_slice), None);
        assert_eq!((bare.command_count(), bare.manual_control), (0, 1));
        // holdfast's own HEARTBEAT (so maybe its telemetry) is flagged; ODOMETRY takes precedence.
        let mut daemon = Encoder::autopilot();
        frames.push(daemon.encode(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            autopilot: MavAutopilot::MAV_AUTOPILOT_GENERIC,
            ..Default::default()
        })));
        assert!(
            record_from_frames(frames.iter().map(Vec::as_slice), Some(&map)).holdfast_telemetry
        );
        let mut vehicle = Encoder::new(1, 197);
        frames.push(vehicle.encode(&crate::link::codec::test_support::odometry()));
        let with_odometry = record_from_frames(frames.iter().map(Vec::as_slice), Some(&map));
        assert_eq!(
            (with_odometry.odometry_count(), with_odometry.split_odometry),
            (1, 0)
        );
    }
}
