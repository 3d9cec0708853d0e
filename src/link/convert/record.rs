//! A telemetry log's frames -> the [`Record`] identification fits: ODOMETRY in and
//! SET_ACTUATOR_CONTROL_TARGET out (holdfast's vehicle contract), in log order.

use mavlink::dialects::common::MavMessage;

use super::odometry_from;
use crate::identify::{Record, RecordItem};
use crate::link::codec::Decoder;
use crate::types::ThrusterCommand;

/// Decodes each frame of a log (bytes of one frame each) into the record. Frames that do not
/// decode, refused odometry and MANUAL_CONTROL are counted, everything else is ignored.
pub fn record_from_frames<'a>(frames: impl IntoIterator<Item = &'a [u8]>) -> Record {
    let mut decoder = Decoder::new();
    let mut record = Record::default();
    for bytes in frames {
        decoder.decode_each(bytes, |frame| {
            let Ok(frame) = frame else {
                record.undecodable += 1;
                return;
            };
            match &frame.msg {
                MavMessage::ODOMETRY(_) => match odometry_from(&frame) {
                    Ok(o) => record.items.push(RecordItem::Odometry(o)),
                    Err(_) => record.refused_odometry += 1,
                },
                MavMessage::SET_ACTUATOR_CONTROL_TARGET(d) if d.group_mlx == 0 => {
                    record.items.push(RecordItem::Command(ThrusterCommand {
                        time_usec: d.time_usec,
                        controls: d.controls,
                        count: d.controls.len(),
                    }));
                }
                MavMessage::MANUAL_CONTROL(_) => record.manual_control += 1,
                _ => {}
            }
        });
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
        let r = record_from_frames(frames);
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
}
