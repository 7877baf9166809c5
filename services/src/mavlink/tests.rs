//! The endpoint as a state machine: datagrams in, frames and commands out.

use super::telemetry::Telemetry;
use super::wire::{Key, Wire};
use super::*;
use hoverguard_schemas::*;
use mavlink::dialects::common::*;
use mavlink::Message;

fn endpoint(key: Option<&Key>) -> Endpoint {
    let cfg = MavlinkConfig::default();
    let params = Params {
        sys_failure_en: false,
        j_th: 0.2,
        law: 1,
    };
    Endpoint::new(&cfg, key, params, 5.0)
}

/// The ground station's side: system 255, component 190.
fn gcs(key: Option<&Key>) -> Wire {
    Wire::new(key, 255, 190)
}

/// What the endpoint sent, decoded (with its key, if any).
fn sent(e: &mut Endpoint, key: Option<&Key>) -> (Vec<MavMessage>, Vec<CommandSample>) {
    let (d, c) = e.take();
    let w = gcs(key);
    let msgs = d
        .iter()
        .flat_map(|b| w.decode(b).frames.into_iter().map(|f| f.msg))
        .collect();
    (msgs, c)
}

fn long(cmd: MavCmd, p: [f32; 3]) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: p[0],
        param2: p[1],
        param3: p[2],
        command: cmd,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    })
}

fn ack_of(msgs: &[MavMessage]) -> Option<MavResult> {
    msgs.iter().find_map(|m| match m {
        MavMessage::COMMAND_ACK(a) => Some(a.result),
        _ => None,
    })
}

fn texts(msgs: &[MavMessage]) -> Vec<String> {
    msgs.iter()
        .filter_map(|m| match m {
            MavMessage::STATUSTEXT(t) => Some(t.text.to_str().unwrap_or("").to_string()),
            _ => None,
        })
        .collect()
}

fn setpoint(z: f32, mask: u16) -> MavMessage {
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        z,
        type_mask: PositionTargetTypemask::from_bits_truncate(mask),
        target_system: 1,
        target_component: 1,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
        ..Default::default()
    })
}

#[test]
fn garbage_is_counted_and_answers_nothing() {
    let mut e = endpoint(None);
    let (n, why) = e.offer(&[0xfd, 9, 0, 0, 1, 2, 3, 4, 5, 6, 7]);
    assert_eq!(n, 0);
    assert!(why.is_some());
    e.offer(b"hello");
    assert_eq!(e.refused.garbage, 2);
    assert_eq!(e.take(), (Vec::new(), Vec::new()));
}

#[test]
fn a_setpoint_in_bounds_moves_z_ref_and_one_outside_is_refused_with_a_text() {
    let mut e = endpoint(None);
    let mut g = gcs(None);
    e.offer(&g.encode(&setpoint(-0.8, 0b1111_1111_1011)));
    let (_, c) = sent(&mut e, None);
    assert_eq!(c.len(), 1);
    assert_eq!((c[0].kind, c[0].value), (COMMAND_SET_Z_REF, 0.8f32 as f64));
    for z in [-9.0, f32::NAN, 0.5] {
        e.offer(&g.encode(&setpoint(z, 0)));
        let (m, c) = sent(&mut e, None);
        assert!(c.is_empty(), "z {z}");
        assert!(texts(&m)[0].contains("outside"), "{:?}", texts(&m));
    }
    // Z_IGNORE set: not a height setpoint
    e.offer(&g.encode(&setpoint(-0.8, 0b100)));
    assert!(sent(&mut e, None).1.is_empty());
    assert_eq!(e.refused.values, 3);
}

#[test]
fn injection_is_denied_until_sys_failure_en_and_maps_onto_the_harness() {
    let mut e = endpoint(None);
    let mut g = gcs(None);
    let inject = MavCmd::MAV_CMD_INJECT_FAILURE;
    e.offer(&g.encode(&long(inject, [7.0, 4.0, 0.0])));
    let (m, c) = sent(&mut e, None);
    assert_eq!(ack_of(&m), Some(MavResult::MAV_RESULT_DENIED));
    assert!(c.is_empty());
    let set = MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: 1.0,
        target_system: 1,
        target_component: 1,
        param_id: "SYS_FAILURE_EN".into(),
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    });
    e.offer(&g.encode(&set));
    let (m, _) = sent(&mut e, None);
    assert!(matches!(&m[0], MavMessage::PARAM_VALUE(v) if v.param_value == 1.0));
    // (unit, type) → (result, the command's target and fault)
    let cases = [
        (
            (7.0, 4.0),
            Some((COMMAND_TARGET_ALTIMETER, FAULT_WRONG, 0.3)),
        ),
        ((3.0, 1.0), Some((COMMAND_TARGET_ALTIMETER, FAULT_OFF, 0.0))),
        ((1.0, 3.0), Some((COMMAND_TARGET_IMU, FAULT_GARBAGE, 0.0))),
        (
            (7.0, 7.0),
            Some((COMMAND_TARGET_ALTIMETER, FAULT_INTERMITTENT, 0.5)),
        ),
        ((0.0, 1.0), None),
        ((7.0, 6.0), None),
        ((6.0, 1.0), None),
    ];
    for ((unit, kind), want) in cases {
        e.offer(&g.encode(&long(inject, [unit, kind, 0.0])));
        let (m, c) = sent(&mut e, None);
        match want {
            Some((t, f, v)) => {
                assert_eq!(ack_of(&m), Some(MavResult::MAV_RESULT_ACCEPTED));
                assert_eq!(
                    (c[0].kind, c[0].target, c[0].fault, c[0].value),
                    (COMMAND_FAULT, t, f, v)
                );
            }
            None => {
                assert_eq!(
                    ack_of(&m),
                    Some(MavResult::MAV_RESULT_UNSUPPORTED),
                    "{unit} {kind}"
                );
                assert!(c.is_empty());
            }
        }
    }
    // OK clears; an instance beyond the one sensor is denied
    e.offer(&g.encode(&long(inject, [7.0, 0.0, 0.0])));
    assert_eq!(sent(&mut e, None).1[0].kind, COMMAND_CLEAR_FAULT);
    e.offer(&g.encode(&long(inject, [7.0, 4.0, 2.0])));
    assert_eq!(
        ack_of(&sent(&mut e, None).0),
        Some(MavResult::MAV_RESULT_DENIED)
    );
}

#[test]
fn a_command_for_another_vehicle_gets_no_ack_and_an_unknown_one_is_unsupported() {
    let mut e = endpoint(None);
    let mut g = gcs(None);
    let mut m = long(MavCmd::MAV_CMD_DO_SET_MODE, [1.0, 2.0, 0.0]);
    if let MavMessage::COMMAND_LONG(c) = &mut m {
        c.target_system = 7;
    }
    e.offer(&g.encode(&m));
    assert_eq!(sent(&mut e, None), (Vec::new(), Vec::new()));
    e.offer(&g.encode(&long(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0, 0.0])));
    assert_eq!(
        ack_of(&sent(&mut e, None).0),
        Some(MavResult::MAV_RESULT_UNSUPPORTED)
    );
    e.offer(&g.encode(&long(MavCmd::MAV_CMD_DO_SET_MODE, [1.0, 2.0, 0.0])));
    let (m, c) = sent(&mut e, None);
    assert_eq!(ack_of(&m), Some(MavResult::MAV_RESULT_ACCEPTED));
    assert_eq!((c[0].kind, c[0].target), (COMMAND_SET_LAW, 2));
    assert_eq!(e.params.law, 2);
}

#[test]
fn with_a_key_unsigned_and_wrongly_signed_commands_are_refused() {
    let key = Key::parse(&"ab".repeat(32)).unwrap();
    let other = Key::parse(&"cd".repeat(32)).unwrap();
    let mut e = endpoint(Some(&key));
    let sp = setpoint(-0.8, 0);
    for mut w in [gcs(None), gcs(Some(&other))] {
        e.offer(&w.encode(&sp));
        assert!(e.take().1.is_empty());
    }
    assert_eq!(e.refused.unsigned, 2);
    e.offer(&gcs(Some(&key)).encode(&sp));
    assert_eq!(sent(&mut e, Some(&key)).1.len(), 1);
    // what it sends is signed: a reader without the key sees the flag
    e.step(&Telemetry::default());
    let (d, _) = e.take();
    assert!(
        d.iter().all(|f| f[2] & 1 == 1),
        "incompatibility flag SIGNED"
    );
    assert!(Key::parse("00").is_err());
}

#[test]
fn rates_follow_set_message_interval_on_a_15_hz_step() {
    let mut e = endpoint(None);
    let mut g = gcs(None);
    e.offer(&g.encode(&long(
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [141.0, 250_000.0, 0.0],
    )));
    e.offer(&g.encode(&long(
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [132.0, -1.0, 0.0],
    )));
    e.take();
    let mut count = std::collections::BTreeMap::new();
    // 10 s of outer releases (every 20/3 ticks of 10 ms)
    for r in 0..150u64 {
        let tick = (r * 20).div_ceil(3);
        e.step(&Telemetry {
            tick,
            t_s: tick as f64 * 0.01,
            ..Default::default()
        });
        for m in sent(&mut e, None).0 {
            *count.entry(m.message_name()).or_insert(0) += 1;
        }
    }
    assert_eq!(count["HEARTBEAT"], 10);
    assert_eq!(count["ALTITUDE"], 40);
    assert_eq!(count["NAMED_VALUE_FLOAT"], 60);
    assert!(!count.contains_key("DISTANCE_SENSOR"));
}

#[test]
fn changes_are_told_once_and_the_health_bit_drops_with_the_alarm() {
    let mut e = endpoint(None);
    let calm = Telemetry {
        vision_ok: true,
        imu_ok: true,
        ..Default::default()
    };
    e.step(&calm);
    e.take();
    let alarm = Telemetry {
        alarm: true,
        mode: 1,
        degraded: 8,
        t_s: 1.0,
        incarnations: [0, 0, 1, 0, 0],
        ..calm
    };
    e.step(&alarm);
    let (m, _) = sent(&mut e, None);
    let t = texts(&m);
    for want in [
        "alarm:",
        "mode FTC1",
        "degraded: setpoints",
        "restart: pose",
    ] {
        assert!(t.iter().any(|x| x.starts_with(want)), "{want} in {t:?}");
    }
    let health = m.iter().find_map(|m| match m {
        MavMessage::SYS_STATUS(s) => Some(s.onboard_control_sensors_health.bits()),
        _ => None,
    });
    assert_eq!(health, Some(0x80 | 0x02));
    e.step(&Telemetry { t_s: 1.1, ..alarm });
    assert!(texts(&sent(&mut e, None).0).is_empty());
}
