//! Hostile input, property-tested over the daemon's core (`Core`) and its receive path.
//!
//! * Arbitrary `GcsRequest`s of every variant with absurd numbers (NaN, +-Inf, +-1e30, any
//!   u16/u32/i64), interleaved with odometry that is sometimes NaN, jumps, or runs backwards
//!   in time, ticks and re-designs: the core never panics, every thruster command is finite and
//!   within [-1, 1], every request owing a COMMAND_ACK gets exactly one, outputs are bounded.
//! * Raw bytes (random, hand-made frames with arbitrary payloads for the ids the daemon acts
//!   on, bit-flipped and truncated valid frames) through decoder -> convert -> core on both
//!   links, with the same invariants.
//! * MISSION_COUNT 65535 is answered NO_SPACE; PARAM_SET ids without a NUL; a PARAM_SET storm
//!   on re-design parameters keeps the queue bounded.

#[path = "support/pipeline.rs"]
mod pipeline;

use std::sync::LazyLock;

use holdfast::daemon::core::{Core, Sender};
use holdfast::mission::{MissionInput, MissionOutput, MissionResult, MissionType, Peer};
use holdfast::types::{GcsRequest, GlobalOrigin, Mode, Odometry, ParamRef, Rejection, Setpoint};
use nalgebra::Vector3;
use pipeline::{Harness, INTERESTING_IDS, frame_v2};
use proptest::prelude::*;

static CONFIG: LazyLock<holdfast::config::Config> =
    LazyLock::new(|| holdfast::config::Config::load(None).expect("built-in config"));

static PARAM_NAMES: LazyLock<Vec<String>> = LazyLock::new(|| {
    let core = Core::new(CONFIG.clone(), &Default::default()).expect("core");
    core.params().entries().map(|e| e.name).collect()
});

fn new_core() -> Core {
    Core::new(CONFIG.clone(), &Default::default()).expect("core")
}

const GCS: Sender = Sender {
    system: 255,
    component: 190,
};

fn absurd_f32() -> impl Strategy<Value = f32> {
    prop_oneof![
        3 => -5.0f32..5.0,
        1 => Just(f32::NAN),
        1 => Just(f32::INFINITY),
        1 => Just(f32::NEG_INFINITY),
        1 => Just(1e30f32),
        1 => Just(-1e30f32),
        1 => Just(f32::MAX),
        1 => Just(f32::MIN_POSITIVE),
        1 => Just(-0.0f32),
        2 => any::<f32>(),
        1 => (0u16..600).prop_map(f32::from),
    ]
}

fn absurd_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        4 => -3.0f64..3.0,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(1e30),
        1 => Just(-1e30),
        1 => Just(f64::MAX),
        1 => any::<f64>(),
    ]
}

fn param_name() -> impl Strategy<Value = String> {
    prop_oneof![
        3 => proptest::sample::select(PARAM_NAMES.clone()),
        1 => "[A-Z_]{0,16}",
        1 => any::<String>(),
        1 => proptest::sample::select(PARAM_NAMES.clone()).prop_map(|n| format!("{n:\0<16}")),
    ]
}

fn command_id() -> impl Strategy<Value = u16> {
    prop_oneof![
        2 => proptest::sample::select(vec![176u16, 400, 410, 224, 511, 512, 520, 0, 65535]),
        1 => any::<u16>(),
    ]
}

fn opt<T: std::fmt::Debug + Clone>(
    s: impl Strategy<Value = T>,
) -> impl Strategy<Value = Option<T>> {
    proptest::option::of(s)
}

fn gcs_request() -> impl Strategy<Value = GcsRequest> {
    prop_oneof![
        any::<bool>().prop_map(|force| GcsRequest::Arm { force }),
        any::<bool>().prop_map(|force| GcsRequest::Disarm { force }),
        proptest::sample::select(Mode::ALL.to_vec()).prop_map(GcsRequest::SetMode),
        any::<u32>().prop_map(|custom_mode| GcsRequest::SetModeUnknown { custom_mode }),
        (
            [opt(absurd_f64()), opt(absurd_f64()), opt(absurd_f64())],
            opt(absurd_f64())
        )
            .prop_map(|(position_ned_m, yaw_rad)| GcsRequest::SetPositionTarget(
                Setpoint {
                    position_ned_m,
                    yaw_rad
                }
            )),
        (param_name(), absurd_f32()).prop_map(|(name, value)| GcsRequest::ParamSet { name, value }),
        prop_oneof![
            any::<u16>().prop_map(ParamRef::Index),
            param_name().prop_map(ParamRef::Name)
        ]
        .prop_map(GcsRequest::ParamRequestRead),
        Just(GcsRequest::ParamRequestList),
        (
            command_id(),
            proptest::array::uniform7(absurd_f32()),
            any::<u8>()
        )
            .prop_map(|(id, params, confirmation)| GcsRequest::Command {
                id,
                params,
                confirmation
            }),
        (any::<u8>(), any::<u8>(), any::<u8>()).prop_map(|(system, component, version)| {
            GcsRequest::Heartbeat {
                system,
                component,
                version,
            }
        }),
        (
            any::<i16>(),
            any::<i16>(),
            any::<i16>(),
            any::<i16>(),
            any::<u16>()
        )
            .prop_map(|(x, y, z, r, buttons)| GcsRequest::ManualControl {
                x,
                y,
                z,
                r,
                buttons
            }),
        (any::<i64>(), any::<i64>()).prop_map(|(tc1, ts1)| GcsRequest::Timesync { tc1, ts1 }),
        (absurd_f64(), absurd_f64(), absurd_f64()).prop_map(|(lat_deg, lon_deg, alt_m)| {
            GcsRequest::SetGlobalOrigin(GlobalOrigin {
                lat_deg: lat_deg * 30.0,
                lon_deg: lon_deg * 60.0,
                alt_m,
            })
        }),
        (any::<u8>(), any::<u16>(), any::<bool>()).prop_map(|(stream_id, rate_hz, start)| {
            GcsRequest::RequestDataStream {
                stream_id,
                rate_hz,
                start,
            }
        }),
        prop_oneof![
            any::<u32>().prop_map(|frame| Rejection::UnsupportedFrame { frame }),
            Just(Rejection::NonFinite { field: "x" }),
            any::<u32>().prop_map(|base_mode| Rejection::CustomModeFlagMissing { base_mode }),
            absurd_f32().prop_map(|param1| Rejection::InvalidArmParam { param1 }),
            any::<u16>().prop_map(|type_mask| Rejection::UnsupportedTypeMask { type_mask }),
        ]
        .prop_map(GcsRequest::Rejected),
    ]
}

/// Time step of the next sample: mostly 20 ms, sometimes repeated, backwards, or a big jump.
fn dt_usec() -> impl Strategy<Value = i64> {
    prop_oneof![
        8 => Just(20_000i64),
        1 => Just(0i64),
        1 => -2_000_000i64..0,
        1 => 20_001i64..100_000_000,
        1 => Just(i64::MAX / 4),
    ]
}

#[derive(Debug, Clone)]
enum Op {
    Odometry {
        dt_usec: i64,
        sane: bool,
        pos: [f64; 3],
        yaw: f64,
        vel: [f64; 3],
        var: Option<f64>,
    },
    Refused {
        dt_usec: Option<i64>,
    },
    Gcs(GcsRequest, Option<u16>),
    Tick,
    Advance(u64),
    FinishRedesign,
}

fn op() -> impl Strategy<Value = Op> {
    prop_oneof![
        6 => (
            dt_usec(),
            proptest::bool::weighted(0.7),
            [absurd_f64(), absurd_f64(), absurd_f64()],
            absurd_f64(),
            [absurd_f64(), absurd_f64(), absurd_f64()],
            opt(absurd_f64()),
        )
            .prop_map(|(dt_usec, sane, pos, yaw, vel, var)| Op::Odometry {
                dt_usec,
                sane,
                pos,
                yaw,
                vel,
                var
            }),
        1 => opt(dt_usec()).prop_map(|dt_usec| Op::Refused { dt_usec }),
        6 => (gcs_request(), opt(command_id())).prop_map(|(r, a)| {
            // Only COMMAND_LONG / COMMAND_INT (and SET_MODE) carry a command number to ACK.
            let from_command = matches!(
                r,
                GcsRequest::Arm { .. }
                    | GcsRequest::Disarm { .. }
                    | GcsRequest::SetMode(_)
                    | GcsRequest::SetModeUnknown { .. }
                    | GcsRequest::Command { .. }
                    | GcsRequest::Rejected(_)
            );
            Op::Gcs(r, a.filter(|_| from_command))
        }),
        2 => Just(Op::Tick),
        1 => prop_oneof![0u64..200, Just(6_000u64), Just(100_000u64)].prop_map(Op::Advance),
        1 => Just(Op::FinishRedesign),
    ]
}

fn odometry(time_usec: u64, pos: [f64; 3], yaw: f64, vel: [f64; 3], var: Option<f64>) -> Odometry {
    Odometry {
        time_usec,
        position_ned_m: Vector3::from(pos),
        roll_rad: 0.0,
        pitch_rad: 0.0,
        yaw_rad: yaw,
        velocity_body_mps: Vector3::from(vel),
        rates_body_radps: Vector3::zeros(),
        position_variance_m2: var.map(Vector3::repeat),
        yaw_variance_rad2: var,
        velocity_variance: None,
    }
}

fn armed_harness() -> Harness {
    Harness::armed(new_core())
}

fn apply(h: &mut Harness, time_usec: &mut u64, op: Op) {
    let step = |t: &mut u64, dt: i64| {
        *t = if dt >= 0 {
            t.saturating_add(dt as u64)
        } else {
            t.saturating_sub(dt.unsigned_abs())
        };
    };
    match op {
        Op::Odometry {
            dt_usec,
            sane,
            pos,
            yaw,
            vel,
            var,
        } => {
            step(time_usec, dt_usec);
            let o = if sane {
                // Near the hold point, small noise: the law is exercised, not only refusals.
                let c = |v: f64| {
                    if v.is_finite() {
                        v.clamp(-3.0, 3.0) * 0.01
                    } else {
                        0.0
                    }
                };
                odometry(
                    *time_usec,
                    [c(pos[0]), c(pos[1]), c(pos[2])],
                    c(yaw),
                    [0.0; 3],
                    None,
                )
            } else {
                odometry(*time_usec, pos, yaw, vel, var)
            };
            let s = h.core.on_odometry(h.now(), &o);
            pipeline::check_step(&s, true);
            h.advance(20);
        }
        Op::Refused { dt_usec } => {
            let t = dt_usec.map(|dt| {
                step(time_usec, dt);
                *time_usec
            });
            let s = h.core.on_refused(h.now(), t, "test: refused");
            pipeline::check_step(&s, t.is_some());
        }
        Op::Gcs(req, ack) => h.gcs(GCS, req, ack),
        Op::Tick => {
            h.tick();
        }
        Op::Advance(ms) => h.advance(ms),
        Op::FinishRedesign => {
            h.finish_redesigns();
        }
    }
}

/// Raw datagrams: random bytes, hand-made frames with arbitrary payloads, mutated frames.
fn datagram() -> impl Strategy<Value = Vec<u8>> {
    let made = (
        proptest::sample::select(INTERESTING_IDS.to_vec()),
        proptest::collection::vec(any::<u8>(), 0..80),
        any::<u8>(),
        prop_oneof![Just(1u8), Just(0u8), any::<u8>()],
    )
        .prop_map(|(id, mut payload, seq, target)| {
            // Many messages carry target_system/component early in the payload: make them
            // address us often so the handlers, not only the addressing check, are reached.
            if payload.len() > 2 && target != 0 {
                for b in payload.iter_mut().skip(1).take(1) {
                    *b = target;
                }
            }
            frame_v2(255, 190, seq, id, &payload)
        });
    let mutated = (
        made.clone(),
        proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..4),
        opt(any::<prop::sample::Index>()),
    )
        .prop_map(|(mut f, flips, cut)| {
            for (i, bit) in flips {
                let k = i.index(f.len());
                f[k] ^= 1 << (bit % 8);
            }
            if let Some(c) = cut {
                f.truncate(c.index(f.len()));
            }
            f
        });
    prop_oneof![
        2 => proptest::collection::vec(any::<u8>(), 0..300),
        4 => made.clone(),
        3 => mutated,
        1 => proptest::collection::vec(made, 2..5).prop_map(|v| v.concat()),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    /// Every handler is total and keeps the invariants over any interleaving.
    #[test]
    fn core_handlers_are_total(ops in proptest::collection::vec(op(), 1..120)) {
        let mut h = armed_harness();
        let mut t = 200_000u64;
        for o in ops {
            apply(&mut h, &mut t, o);
        }
        h.finish_redesigns();
        h.tick();
        // Still answers a plain sample with a sane command.
        t = t.saturating_add(20_000);
        let s = h.core.on_odometry(h.now(), &odometry(t, [0.0; 3], 0.0, [0.0; 3], None));
        pipeline::check_step(&s, true);
    }

    /// NaN / Inf / 1e30 odometry, armed, never gives a non-finite or out-of-range command.
    #[test]
    fn absurd_odometry_never_gives_absurd_thrust(
        samples in proptest::collection::vec(
            (dt_usec(), [absurd_f64(), absurd_f64(), absurd_f64()], absurd_f64(),
             [absurd_f64(), absurd_f64(), absurd_f64()], opt(absurd_f64())),
            1..150),
    ) {
        let mut h = armed_harness();
        let mut t = 200_000u64;
        for (dt, pos, yaw, vel, var) in samples {
            t = if dt >= 0 { t.saturating_add(dt as u64) } else { t.saturating_sub(dt.unsigned_abs()) };
            let s = h.core.on_odometry(h.now(), &odometry(t, pos, yaw, vel, var));
            pipeline::check_step(&s, true);
            h.advance(20);
        }
    }

    /// Bytes -> decoder -> convert -> core, on both links.
    #[test]
    fn decode_handle_is_total(
        datagrams in proptest::collection::vec((any::<bool>(), datagram()), 1..80),
    ) {
        let mut h = armed_harness();
        for (vehicle, d) in datagrams {
            if vehicle {
                h.vehicle_datagram(&d);
            } else {
                h.gcs_datagram(&d);
            }
            h.advance(7);
            h.finish_redesigns();
        }
        h.tick();
    }

    /// A MISSION_COUNT above the store (65535 in particular) is refused with NO_SPACE.
    #[test]
    fn oversized_mission_count_is_no_space(
        count in prop_oneof![Just(65535u16), 513u16..=65535],
        link in any::<u32>(),
    ) {
        let mut core = new_core();
        let from = Peer { system: 255, component: 190, link };
        let o = core.on_mission(std::time::Instant::now(), MissionInput::Count {
            from,
            count,
            mission_type: MissionType::Mission,
        });
        let acks: Vec<_> = o.mission.iter().filter_map(|m| match m {
            MissionOutput::SendAck { result, to, .. } => Some((*result, *to)),
            _ => None,
        }).collect();
        prop_assert_eq!(acks, vec![(MissionResult::NoSpace, from)]);
    }
}

/// The same through a real MISSION_COUNT frame (encoded with the mavlink crate).
#[test]
fn mission_count_65535_frame_is_no_space() {
    use mavlink::dialects::common::*;
    let mut buf = Vec::new();
    let header = mavlink::MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 0,
    };
    let msg = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
        count: 65535,
        target_system: 1,
        target_component: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        ..Default::default()
    });
    mavlink::write_versioned_msg(&mut buf, mavlink::MavlinkVersion::V2, header, &msg).unwrap();
    let mut d = holdfast::link::codec::Decoder::new();
    let frames = d.decode(&buf);
    let frame = frames[0].as_ref().expect("decodes");
    let input = holdfast::link::convert::mission_from_gcs(frame, 3).expect("mission input");
    let mut core = new_core();
    let o = core.on_mission(std::time::Instant::now(), input);
    assert!(
        o.mission.iter().any(|m| matches!(
            m,
            MissionOutput::SendAck {
                result: MissionResult::NoSpace,
                ..
            }
        )),
        "{:?}",
        o.mission
    );
}

/// PARAM_SET whose 16-byte id has no NUL: a known name that fills all 16 bytes is found or
/// refused by name, a longer garbage one is refused; both answered, neither panics.
#[test]
fn param_set_ids_without_nul() {
    let mut h = armed_harness();
    for id in [
        *b"Q_POS_XXXXXXXXXX",
        *b"\xff\xfe\xfd\xfc\xfb\xfa\xf9\xf8\xf7\xf6\xf5\xf4\xf3\xf2\xf1\xf0",
        *b"CTRL_MODE\x00\x00\x00\x00\x00\x00X",
    ] {
        // PARAM_SET payload: param_value f32, target_system, target_component, id[16], type.
        let mut p = Vec::new();
        p.extend_from_slice(&1.0f32.to_le_bytes());
        p.extend_from_slice(&[1, 1]);
        p.extend_from_slice(&id);
        p.push(9);
        h.gcs_datagram(&frame_v2(255, 190, 0, 23, &p));
    }
    assert!(h.handled >= 1, "no PARAM_SET reached the core");
}

/// A storm of weight changes while a re-design is in flight stays bounded: at most one
/// design runs at a time, the queue keeps the latest value per parameter (bounded by the
/// table), and draining it takes at most one design per distinct parameter.
#[test]
fn param_set_storm_on_redesign_parameters_is_bounded() {
    let mut h = armed_harness();
    let names = ["Q_POS_X", "Q_POS_Y", "R_X", "Q_POS_X", "NO_SUCH_PARAM"];
    let mut pending = None;
    for k in 0..20_000u32 {
        let o = h.core.on_gcs(
            h.now(),
            GCS,
            GcsRequest::ParamSet {
                name: names[k as usize % names.len()].into(),
                value: 1.0 + (k % 7) as f32,
            },
            None,
        );
        assert!(o.out.len() <= 4);
        if let Some(p) = o.redesign {
            assert!(pending.is_none(), "second design started while one runs");
            pending = Some(p);
        }
    }
    let mut designs = 0;
    while let Some(p) = pending.take() {
        designs += 1;
        // The one in flight, then one per distinct queued parameter (Q_POS_X, Q_POS_Y, R_X).
        assert!(
            designs <= 4,
            "the queue did not drain in one design per parameter"
        );
        let result = p.run();
        let o = h.core.finish_redesign(p, result);
        assert!(o.out.len() <= 16, "{} outputs after the storm", o.out.len());
        pending = o.redesign;
    }
    assert_eq!(designs, 4, "one design per distinct re-design parameter");
}
