//! MISSION_* messages to and from the domain types of [`crate::mission`].
//!
//! Units: MISSION_ITEM_INT x/y are "PARAM5 / local: x position in meters * 1e4, global:
//! latitude in degrees * 10^7" and "PARAM6 / y position: local: … meters * 1e4, global:
//! longitude in degrees * 10^7" (common.xml MISSION_ITEM_INT, as generated in the crate's
//! `MISSION_ITEM_INT_DATA` docs; https://mavlink.io/en/messages/common.html#MISSION_ITEM_INT).
//! z is metres: down in MAV_FRAME_LOCAL_NED, altitude (up) in global frames. Yaw params are
//! degrees on the wire and radians in the domain. `mission_type` is a MAVLink 2 extension
//! (crate feature `mav2-message-extensions`); a MAVLink 1 or truncated frame reads 0 = MISSION.

#![allow(deprecated)] // MAV_FRAME_GLOBAL_INT / _RELATIVE_ALT_INT are superseded but still sent

use mavlink::dialects::common::{
    MISSION_ACK_DATA, MISSION_COUNT_DATA, MISSION_CURRENT_DATA, MISSION_ITEM_INT_DATA,
    MISSION_ITEM_REACHED_DATA, MISSION_REQUEST_INT_DATA, MavCmd, MavFrame, MavMessage,
    MavMissionResult, MavMissionType, MissionState,
};

use super::addressed_to_us;
use crate::link::codec::{Frame, RawMissionItem};
use crate::mission::{
    AltitudeRef, CMD_NAV_LOITER_TIME, CMD_NAV_LOITER_UNLIM, CMD_NAV_WAYPOINT, ItemFrame,
    ItemRejection, MissionCommand, MissionInput, MissionItem, MissionOutput, MissionResult,
    MissionRunState, MissionType, Peer,
};

/// MAV_CMD_DO_SET_MISSION_CURRENT (param1 = seq).
pub const CMD_DO_SET_MISSION_CURRENT: u16 = 224;
/// MISSION_ITEM_INT x/y scale in local frames (m × 1e4).
const LOCAL_XY_SCALE: f64 = 1e4;
/// MISSION_ITEM_INT x/y scale in global frames (deg × 1e7).
const GLOBAL_XY_SCALE: f64 = 1e7;

pub fn mission_type_from(t: MavMissionType) -> MissionType {
    match t {
        MavMissionType::MAV_MISSION_TYPE_MISSION => MissionType::Mission,
        MavMissionType::MAV_MISSION_TYPE_FENCE => MissionType::Fence,
        MavMissionType::MAV_MISSION_TYPE_RALLY => MissionType::Rally,
        MavMissionType::MAV_MISSION_TYPE_ALL => MissionType::All,
    }
}

pub fn mav_mission_type(t: MissionType) -> MavMissionType {
    match t {
        MissionType::Mission => MavMissionType::MAV_MISSION_TYPE_MISSION,
        MissionType::Fence => MavMissionType::MAV_MISSION_TYPE_FENCE,
        MissionType::Rally => MavMissionType::MAV_MISSION_TYPE_RALLY,
        MissionType::All => MavMissionType::MAV_MISSION_TYPE_ALL,
    }
}

pub fn mission_result_from(r: MavMissionResult) -> MissionResult {
    use MavMissionResult as W;
    use MissionResult as D;
    match r {
        W::MAV_MISSION_ACCEPTED => D::Accepted,
        W::MAV_MISSION_ERROR => D::Error,
        W::MAV_MISSION_UNSUPPORTED_FRAME => D::UnsupportedFrame,
        W::MAV_MISSION_UNSUPPORTED => D::Unsupported,
        W::MAV_MISSION_NO_SPACE => D::NoSpace,
        W::MAV_MISSION_INVALID => D::Invalid,
        W::MAV_MISSION_INVALID_PARAM1 => D::InvalidParam1,
        W::MAV_MISSION_INVALID_PARAM2 => D::InvalidParam2,
        W::MAV_MISSION_INVALID_PARAM3 => D::InvalidParam3,
        W::MAV_MISSION_INVALID_PARAM4 => D::InvalidParam4,
        W::MAV_MISSION_INVALID_PARAM5_X => D::InvalidParam5X,
        W::MAV_MISSION_INVALID_PARAM6_Y => D::InvalidParam6Y,
        W::MAV_MISSION_INVALID_PARAM7 => D::InvalidParam7,
        W::MAV_MISSION_INVALID_SEQUENCE => D::InvalidSequence,
        W::MAV_MISSION_DENIED => D::Denied,
        W::MAV_MISSION_OPERATION_CANCELLED => D::OperationCancelled,
    }
}

pub fn mav_mission_result(r: MissionResult) -> MavMissionResult {
    use MavMissionResult as W;
    use MissionResult as D;
    match r {
        D::Accepted => W::MAV_MISSION_ACCEPTED,
        D::Error => W::MAV_MISSION_ERROR,
        D::UnsupportedFrame => W::MAV_MISSION_UNSUPPORTED_FRAME,
        D::Unsupported => W::MAV_MISSION_UNSUPPORTED,
        D::NoSpace => W::MAV_MISSION_NO_SPACE,
        D::Invalid => W::MAV_MISSION_INVALID,
        D::InvalidParam1 => W::MAV_MISSION_INVALID_PARAM1,
        D::InvalidParam2 => W::MAV_MISSION_INVALID_PARAM2,
        D::InvalidParam3 => W::MAV_MISSION_INVALID_PARAM3,
        D::InvalidParam4 => W::MAV_MISSION_INVALID_PARAM4,
        D::InvalidParam5X => W::MAV_MISSION_INVALID_PARAM5_X,
        D::InvalidParam6Y => W::MAV_MISSION_INVALID_PARAM6_Y,
        D::InvalidParam7 => W::MAV_MISSION_INVALID_PARAM7,
        D::InvalidSequence => W::MAV_MISSION_INVALID_SEQUENCE,
        D::Denied => W::MAV_MISSION_DENIED,
        D::OperationCancelled => W::MAV_MISSION_OPERATION_CANCELLED,
    }
}

fn peer(frame: &Frame, link: u32) -> Peer {
    Peer {
        system: frame.system_id,
        component: frame.component_id,
        link,
    }
}

/// Yaw param (degrees, NaN = keep heading) → radians.
fn yaw_from_deg(p: f32) -> Option<f64> {
    (!p.is_nan()).then(|| f64::from(p).to_radians())
}

fn yaw_to_deg(y: Option<f64>) -> f32 {
    y.map_or(f32::NAN, |r| r.to_degrees() as f32)
}

/// The item a MISSION_ITEM_INT describes, from its wire numbers (shared by the typed and
/// the raw path: `codec::raw_mission_item`). Param values are not judged here (NaN, ranges): `crate::mission` does.
pub fn mission_item_from_raw(r: &RawMissionItem) -> Result<MissionItem, ItemRejection> {
    let RawMissionItem {
        seq,
        command,
        frame,
        params,
        x,
        y,
        z,
        autocontinue,
        ..
    } = *r;
    let command = match command {
        CMD_NAV_WAYPOINT => MissionCommand::Waypoint {
            hold_s: f64::from(params[0]),              // param1: hold time, s
            acceptance_radius_m: f64::from(params[1]), // param2: acceptance radius, m
            yaw_rad: yaw_from_deg(params[3]),          // param4: yaw, deg (NaN = keep)
        },
        CMD_NAV_LOITER_TIME => MissionCommand::LoiterTime {
            time_s: f64::from(params[0]), // param1: loiter time, s
        },
        CMD_NAV_LOITER_UNLIM => MissionCommand::LoiterUnlimited {
            yaw_rad: yaw_from_deg(params[3]), // param4: yaw, deg (NaN = keep)
        },
        _ => return Err(ItemRejection::UnsupportedCommand { command }),
    };
    let global = |alt_ref| ItemFrame::Global {
        lat_deg: f64::from(x) / GLOBAL_XY_SCALE, // degE7 -> deg
        lon_deg: f64::from(y) / GLOBAL_XY_SCALE, // degE7 -> deg
        alt_m: f64::from(z),                     // m, up
        alt_ref,
    };
    // Frame numbers compared as numbers: the raw path may carry values the enum lacks.
    let is = |f: MavFrame| frame == f as u8;
    let frame = match () {
        _ if is(MavFrame::MAV_FRAME_LOCAL_NED) => ItemFrame::LocalNed {
            position_ned_m: [
                f64::from(x) / LOCAL_XY_SCALE, // m * 1e4 -> m north
                f64::from(y) / LOCAL_XY_SCALE, // m * 1e4 -> m east
                f64::from(z),                  // m down
            ],
        },
        _ if is(MavFrame::MAV_FRAME_GLOBAL) || is(MavFrame::MAV_FRAME_GLOBAL_INT) => {
            global(AltitudeRef::Amsl)
        }
        _ if is(MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT)
            || is(MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT) =>
        {
            global(AltitudeRef::RelativeToHome)
        }
        _ => return Err(ItemRejection::UnsupportedFrame { frame }),
    };
    Ok(MissionItem {
        seq,
        command,
        frame,
        autocontinue: autocontinue != 0,
    })
}

/// MISSION_ITEM_INT → item.
pub fn mission_item_from(d: &MISSION_ITEM_INT_DATA) -> Result<MissionItem, ItemRejection> {
    mission_item_from_raw(&RawMissionItem {
        params: [d.param1, d.param2, d.param3, d.param4],
        x: d.x,
        y: d.y,
        z: d.z,
        seq: d.seq,
        command: d.command as u16,
        target_system: d.target_system,
        target_component: d.target_component,
        frame: d.frame as u8,
        current: d.current,
        autocontinue: d.autocontinue,
        mission_type: d.mission_type as u8,
    })
}

/// Item → MISSION_ITEM_INT addressed to `to` (download). Global items go out as
/// MAV_FRAME_GLOBAL / MAV_FRAME_GLOBAL_RELATIVE_ALT (the _INT names are deprecated
/// synonyms since 2024-03).
pub fn mission_item_int(item: &MissionItem, current: bool, to: Peer) -> MissionItemMsg {
    let (command, params) = match item.command {
        MissionCommand::Waypoint {
            hold_s,
            acceptance_radius_m,
            yaw_rad,
        } => (
            MavCmd::MAV_CMD_NAV_WAYPOINT,
            [
                hold_s as f32,
                acceptance_radius_m as f32,
                0.0,
                yaw_to_deg(yaw_rad),
            ],
        ),
        MissionCommand::LoiterTime { time_s } => (
            MavCmd::MAV_CMD_NAV_LOITER_TIME,
            [time_s as f32, 0.0, 0.0, 0.0],
        ),
        MissionCommand::LoiterUnlimited { yaw_rad } => (
            MavCmd::MAV_CMD_NAV_LOITER_UNLIM,
            [0.0, 0.0, 0.0, yaw_to_deg(yaw_rad)],
        ),
    };
    // `as i32` saturates; validated items are far inside the range.
    let (frame, x, y, z) = match item.frame {
        ItemFrame::LocalNed { position_ned_m: p } => (
            MavFrame::MAV_FRAME_LOCAL_NED,
            (p[0] * LOCAL_XY_SCALE).round() as i32,
            (p[1] * LOCAL_XY_SCALE).round() as i32,
            p[2] as f32,
        ),
        ItemFrame::Global {
            lat_deg,
            lon_deg,
            alt_m,
            alt_ref,
        } => (
            match alt_ref {
                AltitudeRef::Amsl => MavFrame::MAV_FRAME_GLOBAL,
                AltitudeRef::RelativeToHome => MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
            },
            (lat_deg * GLOBAL_XY_SCALE).round() as i32,
            (lon_deg * GLOBAL_XY_SCALE).round() as i32,
            alt_m as f32,
        ),
    };
    MissionItemMsg(MavMessage::MISSION_ITEM_INT(MISSION_ITEM_INT_DATA {
        param1: params[0],
        param2: params[1],
        param3: params[2],
        param4: params[3],
        x,
        y,
        z,
        seq: item.seq,
        command,
        target_system: to.system,
        target_component: to.component,
        frame,
        current: u8::from(current),
        autocontinue: u8::from(item.autocontinue),
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    }))
}

/// A MISSION_ITEM_INT message (newtype so callers cannot mistake it for another).
#[derive(Debug, Clone, PartialEq)]
pub struct MissionItemMsg(pub MavMessage);

/// The mission-protocol input a GCS frame carries; `None` if it is not a mission message
/// addressed to us (system 1 or 0, component 1 or 0). `link` is the daemon's opaque peer
/// id, echoed in the outputs' [`Peer`].
pub fn mission_from_gcs(frame: &Frame, link: u32) -> Option<MissionInput> {
    let from = peer(frame, link);
    #[allow(deprecated)] // MISSION_REQUEST is deprecated, but old clients still send it
    match &frame.msg {
        MavMessage::MISSION_COUNT(d) => {
            addressed_to_us(d.target_system, d.target_component).then(|| MissionInput::Count {
                from,
                count: d.count,
                mission_type: mission_type_from(d.mission_type),
            })
        }
        MavMessage::MISSION_ITEM_INT(d) => addressed_to_us(d.target_system, d.target_component)
            .then(|| MissionInput::Item {
                from,
                seq: d.seq,
                mission_type: mission_type_from(d.mission_type),
                item: mission_item_from(d),
            }),
        MavMessage::MISSION_REQUEST_LIST(d) => addressed_to_us(d.target_system, d.target_component)
            .then(|| MissionInput::RequestList {
                from,
                mission_type: mission_type_from(d.mission_type),
            }),
        MavMessage::MISSION_REQUEST_INT(d) => addressed_to_us(d.target_system, d.target_component)
            .then(|| MissionInput::Request {
                from,
                seq: d.seq,
                mission_type: mission_type_from(d.mission_type),
                legacy: false,
            }),
        MavMessage::MISSION_REQUEST(d) => addressed_to_us(d.target_system, d.target_component)
            .then(|| MissionInput::Request {
                from,
                seq: d.seq,
                mission_type: mission_type_from(d.mission_type),
                legacy: true,
            }),
        MavMessage::MISSION_ACK(d) => {
            addressed_to_us(d.target_system, d.target_component).then(|| MissionInput::Ack {
                from,
                result: mission_result_from(d.mavtype),
                mission_type: mission_type_from(d.mission_type),
            })
        }
        MavMessage::MISSION_CLEAR_ALL(d) => addressed_to_us(d.target_system, d.target_component)
            .then(|| MissionInput::ClearAll {
                from,
                mission_type: mission_type_from(d.mission_type),
            }),
        MavMessage::MISSION_SET_CURRENT(d) => addressed_to_us(d.target_system, d.target_component)
            .then_some(MissionInput::SetCurrent { seq: d.seq }),
        _ => None,
    }
}

/// The input for a MISSION_ITEM_INT the dialect could not decode (see
/// `codec::raw_mission_items`): the item is `Err(UnsupportedCommand | UnsupportedFrame)`,
/// so the upload ends with MISSION_ACK UNSUPPORTED / UNSUPPORTED_FRAME for its seq. `None`
/// if not addressed to us or its mission_type is not a known one (nothing to answer then).
pub fn mission_from_raw_item(
    raw: &RawMissionItem,
    system: u8,
    component: u8,
    link: u32,
) -> Option<MissionInput> {
    if !addressed_to_us(raw.target_system, raw.target_component) {
        return None;
    }
    let mission_type = [
        MavMissionType::MAV_MISSION_TYPE_MISSION,
        MavMissionType::MAV_MISSION_TYPE_FENCE,
        MavMissionType::MAV_MISSION_TYPE_RALLY,
        MavMissionType::MAV_MISSION_TYPE_ALL,
    ]
    .into_iter()
    .find(|t| *t as u8 == raw.mission_type)
    .map(mission_type_from)?;
    Some(MissionInput::Item {
        from: Peer {
            system,
            component,
            link,
        },
        seq: raw.seq,
        mission_type,
        item: mission_item_from_raw(raw),
    })
}

/// The mission seq MAV_CMD_DO_SET_MISSION_CURRENT asks for (param1, a non-negative whole
/// number below 65536); `None` for other commands or a bad param1 (answer DENIED /
/// INVALID). Then call `Mission::set_current` and ACK ACCEPTED or DENIED.
pub fn set_mission_current_seq(command: u16, params: &[f32; 7]) -> Option<u16> {
    let p = params[0];
    (command == CMD_DO_SET_MISSION_CURRENT
        && p.is_finite()
        && p >= 0.0
        && p <= f32::from(u16::MAX)
        && p.fract() == 0.0)
        .then_some(p as u16)
}

pub fn mission_state(s: MissionRunState) -> MissionState {
    match s {
        MissionRunState::NoMission => MissionState::MISSION_STATE_NO_MISSION,
        MissionRunState::NotStarted => MissionState::MISSION_STATE_NOT_STARTED,
        MissionRunState::Active => MissionState::MISSION_STATE_ACTIVE,
        MissionRunState::Paused => MissionState::MISSION_STATE_PAUSED,
        MissionRunState::Complete => MissionState::MISSION_STATE_COMPLETE,
    }
}

/// MISSION_CURRENT (broadcast; mission_mode 0 = unknown, plan ids 0 = not supported).
pub fn mission_current(seq: u16, total: u16, state: MissionRunState) -> MavMessage {
    MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA {
        seq,
        total,
        mission_state: mission_state(state),
        ..Default::default()
    })
}

/// MISSION_ITEM_REACHED (broadcast).
pub fn mission_item_reached(seq: u16) -> MavMessage {
    MavMessage::MISSION_ITEM_REACHED(MISSION_ITEM_REACHED_DATA { seq })
}

/// The MAVLink message for one protocol output; `None` for `Stored` (persist it) and
/// `Notice` (send it as a STATUSTEXT with `statustext`).
pub fn mission_to_gcs(out: &MissionOutput) -> Option<MavMessage> {
    Some(match out {
        MissionOutput::SendCount {
            to,
            count,
            mission_type,
        } => MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: *count,
            target_system: to.system,
            target_component: to.component,
            mission_type: mav_mission_type(*mission_type),
            opaque_id: 0, // plan ids not supported
        }),
        MissionOutput::SendRequest {
            to,
            seq,
            mission_type,
        } => MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq: *seq,
            target_system: to.system,
            target_component: to.component,
            mission_type: mav_mission_type(*mission_type),
        }),
        MissionOutput::SendItem { to, item, current } => mission_item_int(item, *current, *to).0,
        MissionOutput::SendAck {
            to,
            result,
            mission_type,
        } => MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: to.system,
            target_component: to.component,
            mavtype: mav_mission_result(*result),
            mission_type: mav_mission_type(*mission_type),
            opaque_id: 0,
        }),
        MissionOutput::SendCurrent { seq, total, state } => mission_current(*seq, *total, *state),
        MissionOutput::Stored(_) | MissionOutput::Notice(_) => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::codec::{Decoder, Encoder};
    use crate::mission::{LocalOrigin, MissionConfig};
    use mavlink::dialects::common::{
        MISSION_CLEAR_ALL_DATA, MISSION_REQUEST_DATA, MISSION_REQUEST_LIST_DATA,
        MISSION_SET_CURRENT_DATA,
    };

    const GCS: Peer = Peer {
        system: 255,
        component: 190,
        link: 4,
    };

    /// Through the bytes: GCS encoder -> our decoder.
    fn wire(msg: MavMessage, from: (u8, u8)) -> Frame {
        let bytes = Encoder::new(from.0, from.1).encode(&msg);
        let mut out = Decoder::new().decode(&bytes);
        assert_eq!(out.len(), 1);
        out.remove(0).expect("decodes")
    }

    fn from_gcs(msg: MavMessage) -> Option<MissionInput> {
        mission_from_gcs(&wire(msg, (255, 190)), 4)
    }

    /// Our output through the bytes, decoded as the GCS would see it.
    fn out_wire(out: &MissionOutput) -> MavMessage {
        wire(mission_to_gcs(out).expect("a message"), (1, 1)).msg
    }

    #[test]
    fn gcs_mission_messages_decode_and_honour_targets_and_type() {
        let fence = MavMissionType::MAV_MISSION_TYPE_FENCE;
        assert_eq!(
            from_gcs(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                count: 7,
                target_system: 1,
                target_component: 0,
                mission_type: fence,
                opaque_id: 0,
            })),
            Some(MissionInput::Count {
                from: GCS,
                count: 7,
                mission_type: MissionType::Fence
            })
        );
        for (ts, tc) in [(2, 1), (1, 2), (1, 190)] {
            let m = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                count: 1,
                target_system: ts,
                target_component: tc,
                ..Default::default()
            });
            assert_eq!(from_gcs(m), None, "not for us: {ts}/{tc}");
        }
        assert_eq!(
            from_gcs(MavMessage::MISSION_REQUEST_LIST(
                MISSION_REQUEST_LIST_DATA {
                    target_system: 0,
                    target_component: 0,
                    mission_type: MavMissionType::MAV_MISSION_TYPE_RALLY,
                }
            )),
            Some(MissionInput::RequestList {
                from: GCS,
                mission_type: MissionType::Rally
            })
        );
        assert_eq!(
            from_gcs(MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                seq: 3,
                target_system: 1,
                target_component: 1,
                mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            })),
            Some(MissionInput::Request {
                from: GCS,
                seq: 3,
                mission_type: MissionType::Mission,
                legacy: false
            })
        );
        #[allow(deprecated)]
        let legacy = MavMessage::MISSION_REQUEST(MISSION_REQUEST_DATA {
            seq: 2,
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        });
        assert_eq!(
            from_gcs(legacy),
            Some(MissionInput::Request {
                from: GCS,
                seq: 2,
                mission_type: MissionType::Mission,
                legacy: true
            })
        );
        assert_eq!(
            from_gcs(MavMessage::MISSION_ACK(MISSION_ACK_DATA {
                target_system: 1,
                target_component: 1,
                mavtype: MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
                mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
                opaque_id: 0,
            })),
            Some(MissionInput::Ack {
                from: GCS,
                result: MissionResult::OperationCancelled,
                mission_type: MissionType::Mission
            })
        );
        assert_eq!(
            from_gcs(MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA {
                target_system: 1,
                target_component: 1,
                mission_type: MavMissionType::MAV_MISSION_TYPE_ALL,
            })),
            Some(MissionInput::ClearAll {
                from: GCS,
                mission_type: MissionType::All
            })
        );
        assert_eq!(
            from_gcs(MavMessage::MISSION_SET_CURRENT(MISSION_SET_CURRENT_DATA {
                seq: 5,
                target_system: 1,
                target_component: 0,
            })),
            Some(MissionInput::SetCurrent { seq: 5 })
        );
        // Items: local NED in m*1e4, NaN yaw = keep heading.
        let item = MISSION_ITEM_INT_DATA {
            param1: 5.0,
            param2: 0.25,
            param4: f32::NAN,
            x: 12_345,
            y: -20_000,
            z: 3.5,
            seq: 0,
            command: MavCmd::MAV_CMD_NAV_WAYPOINT,
            target_system: 1,
            target_component: 1,
            frame: MavFrame::MAV_FRAME_LOCAL_NED,
            autocontinue: 1,
            ..Default::default()
        };
        let Some(MissionInput::Item { item: Ok(it), .. }) =
            from_gcs(MavMessage::MISSION_ITEM_INT(item.clone()))
        else {
            panic!()
        };
        assert_eq!(
            it.command,
            MissionCommand::Waypoint {
                hold_s: 5.0,
                acceptance_radius_m: 0.25,
                yaw_rad: None
            }
        );
        assert_eq!(
            it.frame,
            ItemFrame::LocalNed {
                position_ned_m: [1.2345, -2.0, 3.5]
            }
        );
        // A known command we do not execute, and an unsupported frame.
        let mut other = item.clone();
        other.command = MavCmd::MAV_CMD_DO_CHANGE_SPEED;
        assert!(matches!(
            from_gcs(MavMessage::MISSION_ITEM_INT(other)),
            Some(MissionInput::Item {
                item: Err(ItemRejection::UnsupportedCommand { command: 178 }),
                ..
            })
        ));
        let mut body = item;
        body.frame = MavFrame::MAV_FRAME_BODY_FRD;
        assert!(matches!(
            from_gcs(MavMessage::MISSION_ITEM_INT(body)),
            Some(MissionInput::Item {
                item: Err(ItemRejection::UnsupportedFrame { frame: 12 }),
                ..
            })
        ));
        // DO_SET_MISSION_CURRENT via a command.
        let mut p = [0.0f32; 7];
        p[0] = 4.0;
        assert_eq!(set_mission_current_seq(224, &p), Some(4));
        p[0] = -1.0;
        assert_eq!(set_mission_current_seq(224, &p), None);
        assert_eq!(set_mission_current_seq(176, &[4.0; 7]), None);
    }

    fn items() -> Vec<MissionItem> {
        vec![
            MissionItem {
                seq: 0,
                command: MissionCommand::Waypoint {
                    hold_s: 10.0,
                    acceptance_radius_m: 0.5,
                    yaw_rad: Some(1.25),
                },
                frame: ItemFrame::LocalNed {
                    position_ned_m: [12.3456, -0.0001, 2.0],
                },
                autocontinue: true,
            },
            MissionItem {
                seq: 1,
                command: MissionCommand::LoiterTime { time_s: 30.0 },
                frame: ItemFrame::Global {
                    lat_deg: 47.397_742_1,
                    lon_deg: 8.545_594_3,
                    alt_m: -5.0,
                    alt_ref: AltitudeRef::RelativeToHome,
                },
                autocontinue: false,
            },
            MissionItem {
                seq: 2,
                command: MissionCommand::LoiterUnlimited { yaw_rad: None },
                frame: ItemFrame::Global {
                    lat_deg: -33.856_784_4,
                    lon_deg: 151.215_296_7,
                    alt_m: 402.5,
                    alt_ref: AltitudeRef::Amsl,
                },
                autocontinue: true,
            },
        ]
    }

    #[test]
    fn items_round_trip_through_the_wire() {
        for it in items() {
            let out = MissionOutput::SendItem {
                to: GCS,
                item: it,
                current: it.seq == 1,
            };
            let MavMessage::MISSION_ITEM_INT(d) = out_wire(&out) else {
                panic!()
            };
            assert_eq!((d.target_system, d.target_component), (255, 190));
            assert_eq!(d.current, u8::from(it.seq == 1));
            assert_eq!(d.mission_type, MavMissionType::MAV_MISSION_TYPE_MISSION);
            let back = mission_item_from(&d).expect("supported");
            assert_eq!(back.seq, it.seq);
            assert_eq!(back.autocontinue, it.autocontinue);
            match (back.command, it.command) {
                (
                    MissionCommand::Waypoint {
                        yaw_rad: Some(a), ..
                    },
                    MissionCommand::Waypoint {
                        yaw_rad: Some(b), ..
                    },
                ) => assert!((a - b).abs() < 1e-6),
                (a, b) => assert_eq!(a, b),
            }
            match (back.frame, it.frame) {
                (
                    ItemFrame::LocalNed { position_ned_m: a },
                    ItemFrame::LocalNed { position_ned_m: b },
                ) => (0..3).for_each(|k| assert!((a[k] - b[k]).abs() <= 0.5e-4)),
                (
                    ItemFrame::Global {
                        lat_deg,
                        lon_deg,
                        alt_m,
                        alt_ref,
                    },
                    ItemFrame::Global {
                        lat_deg: la,
                        lon_deg: lo,
                        alt_m: al,
                        alt_ref: ar,
                    },
                ) => {
                    assert!((lat_deg - la).abs() <= 0.5e-7 && (lon_deg - lo).abs() <= 0.5e-7);
                    assert_eq!((alt_m, alt_ref), (al, ar));
                }
                (a, b) => panic!("{a:?} vs {b:?}"),
            }
        }
    }

    #[test]
    fn protocol_outputs_round_trip_through_the_wire() {
        let count = MissionOutput::SendCount {
            to: GCS,
            count: 3,
            mission_type: MissionType::Mission,
        };
        let MavMessage::MISSION_COUNT(d) = out_wire(&count) else {
            panic!()
        };
        assert_eq!(
            (d.count, d.target_system, d.target_component),
            (3, 255, 190)
        );
        let req = MissionOutput::SendRequest {
            to: GCS,
            seq: 2,
            mission_type: MissionType::Mission,
        };
        let MavMessage::MISSION_REQUEST_INT(d) = out_wire(&req) else {
            panic!("never the deprecated MISSION_REQUEST")
        };
        assert_eq!((d.seq, d.target_system, d.target_component), (2, 255, 190));
        for (r, t) in [
            (MissionResult::Accepted, MissionType::Mission),
            (MissionResult::Unsupported, MissionType::Fence),
            (MissionResult::InvalidParam7, MissionType::Rally),
            (MissionResult::Denied, MissionType::All),
        ] {
            let ack = MissionOutput::SendAck {
                to: GCS,
                result: r,
                mission_type: t,
            };
            let MavMessage::MISSION_ACK(d) = out_wire(&ack) else {
                panic!()
            };
            assert_eq!(mission_result_from(d.mavtype), r);
            assert_eq!(mission_type_from(d.mission_type), t, "mission_type echoed");
            assert_eq!((d.target_system, d.target_component), (255, 190));
        }
        let cur = MissionOutput::SendCurrent {
            seq: 1,
            total: 3,
            state: MissionRunState::Active,
        };
        let MavMessage::MISSION_CURRENT(d) = out_wire(&cur) else {
            panic!()
        };
        assert_eq!(
            (d.seq, d.total, d.mission_state),
            (1, 3, MissionState::MISSION_STATE_ACTIVE)
        );
        let MavMessage::MISSION_ITEM_REACHED(d) = wire(mission_item_reached(2), (1, 1)).msg else {
            panic!()
        };
        assert_eq!(d.seq, 2);
        assert_eq!(mission_to_gcs(&MissionOutput::Notice("x".into())), None);
        assert_eq!(mission_to_gcs(&MissionOutput::Stored(vec![])), None);
        // Every result code maps back to itself.
        for v in 0u8..16 {
            let r = [
                MissionResult::Accepted,
                MissionResult::Error,
                MissionResult::UnsupportedFrame,
                MissionResult::Unsupported,
                MissionResult::NoSpace,
                MissionResult::Invalid,
                MissionResult::InvalidParam1,
                MissionResult::InvalidParam2,
                MissionResult::InvalidParam3,
                MissionResult::InvalidParam4,
                MissionResult::InvalidParam5X,
                MissionResult::InvalidParam6Y,
                MissionResult::InvalidParam7,
                MissionResult::InvalidSequence,
                MissionResult::Denied,
                MissionResult::OperationCancelled,
            ][usize::from(v)];
            assert_eq!(mav_mission_result(r) as u8, v);
            assert_eq!(mission_result_from(mav_mission_result(r)), r);
        }
    }

    /// A whole upload and download through the wire and the state machine.
    #[test]
    fn upload_then_download_end_to_end() {
        let mut m = crate::mission::Mission::new(MissionConfig::default());
        m.set_origin(Some(LocalOrigin {
            lat_deg: 47.397_742,
            lon_deg: 8.545_594,
            alt_m: 488.0,
        }));
        let now = std::time::Duration::ZERO;
        let mut items = items();
        // Within 10 km of the origin (Sydney is refused as INVALID_PARAM5_X).
        items[2].frame = ItemFrame::Global {
            lat_deg: 47.40,
            lon_deg: 8.55,
            alt_m: 480.0,
            alt_ref: AltitudeRef::Amsl,
        };
        let mut out = m.handle(
            now,
            from_gcs(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                count: items.len() as u16,
                target_system: 1,
                target_component: 1,
                ..Default::default()
            }))
            .unwrap(),
        );
        for it in &items {
            let MavMessage::MISSION_REQUEST_INT(r) = out_wire(&out[0]) else {
                panic!("{out:?}")
            };
            assert_eq!(r.seq, it.seq);
            let MavMessage::MISSION_ITEM_INT(mut d) = mission_item_int(
                it,
                false,
                Peer {
                    system: 1,
                    component: 1,
                    link: 0,
                },
            )
            .0
            else {
                panic!()
            };
            d.target_component = 0;
            out = m.handle(now, from_gcs(MavMessage::MISSION_ITEM_INT(d)).unwrap());
        }
        let ack = out
            .iter()
            .find(|o| matches!(o, MissionOutput::SendAck { .. }))
            .unwrap();
        let MavMessage::MISSION_ACK(d) = out_wire(ack) else {
            panic!()
        };
        assert_eq!(d.mavtype, MavMissionResult::MAV_MISSION_ACCEPTED);
        assert_eq!(m.items().len(), 3);
        let out = m.handle(
            now,
            from_gcs(MavMessage::MISSION_REQUEST_LIST(Default::default())).unwrap(),
        );
        let MavMessage::MISSION_COUNT(c) = out_wire(&out[0]) else {
            panic!()
        };
        assert_eq!(c.count, 3);
    }
}
