//! A ground station's commands at the nodes that consume them: taken once
//! each, kept by a snapshot, and the lockstep flight of a scenario with the
//! `mavlink` endpoint on flies without it.

use hoverguard_runtime::TickCtx;
use hoverguard_schemas::*;
use hoverguard_services::flight::graph_of;
use hoverguard_services::ftc_control::Law;
use hoverguard_services::node::{Ingress, Node, NodeState, RunArgs};
use hoverguard_services::nodes::{OuterNode, OuterState, SensorsNode};
use hoverguard_services::rng::RngKind;
use hoverguard_services::scenario::Scenario;
use hoverguard_services::sim::fly;

fn commanded() -> Scenario {
    Scenario::load("bebop-hover")
        .unwrap()
        .with_sets(&["mavlink.enabled=true".into(), "faults=[]".into()])
        .unwrap()
}

fn args(s: &Scenario) -> RunArgs {
    RunArgs {
        law: Law::Ftc1,
        seed: 0,
        rng: RngKind::Pcg,
        schedule: graph_of(s).schedule(s),
        lanes: hoverguard_runtime::lanes::Lanes::Scalar,
    }
}

fn command(kind: u32, value: f64, seq: u64, incarnation: u32) -> Vec<u8> {
    let c = CommandSample {
        header: Header {
            seq,
            incarnation,
            ..Default::default()
        },
        kind,
        value,
        ..Default::default()
    };
    bytemuck::bytes_of(&c).to_vec()
}

fn outer_step(n: &mut OuterNode, k: u64) -> VelocityReference {
    let pose = VisionPose {
        y_v: 0.5,
        tracking: TRACKING_OK,
        ..Default::default()
    };
    let mut v = VelocityReference::default();
    n.step(
        &TickCtx::new(k, &[]),
        (
            &pose,
            &FaultStatusSample::default(),
            &AltimeterSample::default(),
        ),
        (&mut v,),
    );
    v
}

#[test]
fn each_command_is_taken_once_and_a_snapshot_keeps_what_was_taken() {
    let s = commanded();
    let mut n = OuterNode::new(&s, &args(&s)).unwrap();
    assert_eq!(n.ingress(), Some(Ingress::Commands));
    assert_eq!(outer_step(&mut n, 0).z_ref, s.outer.z_ref);
    let a = command(COMMAND_SET_Z_REF, 0.9, 0, 0);
    assert_eq!(n.offer(&a), (1, None));
    assert_eq!(outer_step(&mut n, 1).z_ref, 0.9);
    // the stream's history, given again to a restarted consumer
    assert_eq!(n.offer(&a), (0, None));
    let snap: OuterState = n.snapshot();
    let mut again = OuterNode::new(&s, &args(&s)).unwrap();
    snap.restore_into(&mut again);
    assert_eq!(again.offer(&a), (0, None));
    assert_eq!(outer_step(&mut again, 2).z_ref, 0.9);
    // a restarted endpoint's seq starts again at 0, in a new incarnation
    assert_eq!(
        again.offer(&command(COMMAND_SET_Z_REF, 1.1, 0, 1)),
        (1, None)
    );
    // 0.5 s of ticks without a setpoint: z_ref held, and said so
    let v = outer_step(&mut again, 60);
    assert_eq!((v.z_ref, v.degraded & 8), (1.1, 8));
    let bad = command(COMMAND_SET_Z_REF, f64::NAN, 1, 1);
    assert!(again.offer(&bad).1.unwrap().contains("not finite"));
    assert!(again.offer(&[1, 2, 3]).1.is_some());
}

#[test]
fn an_injected_fault_acts_from_the_next_step_until_cleared() {
    let s = commanded();
    let mut n = SensorsNode::new(&s, &args(&s)).unwrap();
    let truth = PlantTruth {
        z: 1.0,
        ..Default::default()
    };
    let step = |n: &mut SensorsNode, k: u64| {
        let (mut a, mut i) = (AltimeterSample::default(), ImuSample::default());
        n.step(&TickCtx::new(k, &[false; 8]), (&truth,), (&mut a, &mut i));
        a
    };
    let clean = step(&mut n, 0).y_range;
    let wrong = CommandSample {
        header: Header::default(),
        kind: COMMAND_FAULT,
        target: COMMAND_TARGET_ALTIMETER,
        fault: FAULT_WRONG,
        value: 0.3,
        ..Default::default()
    };
    assert_eq!(n.offer(bytemuck::bytes_of(&wrong)), (1, None));
    let a = step(&mut n, 1);
    assert!(
        (a.y_range - clean - 0.3).abs() < 0.05,
        "{} vs {clean}",
        a.y_range
    );
    assert_eq!(a.fault_active, 1);
    // kept by a snapshot
    let mut again = SensorsNode::new(&s, &args(&s)).unwrap();
    n.snapshot().restore_into(&mut again);
    assert_eq!(step(&mut again, 2).fault_active, 1);
    let clear = CommandSample {
        header: Header {
            seq: 1,
            ..Default::default()
        },
        kind: COMMAND_CLEAR_FAULT,
        target: COMMAND_TARGET_ALTIMETER,
        ..Default::default()
    };
    assert_eq!(again.offer(bytemuck::bytes_of(&clear)), (1, None));
    assert_eq!(step(&mut again, 3).fault_active, 0);
}

#[test]
fn the_lockstep_flight_leaves_the_endpoint_out() {
    let s = commanded();
    let g = graph_of(&s);
    assert_eq!(g.nodes.last().unwrap().name, "mavlink");
    assert!(g.lockstep().nodes.iter().all(|n| n.name != "mavlink"));
    let plain = Scenario::load("bebop-hover")
        .unwrap()
        .with_sets(&["faults=[]".into()])
        .unwrap();
    let (a, b) = (
        fly(&s, Law::Ftc1, 0, RngKind::Pcg, true),
        fly(&plain, Law::Ftc1, 0, RngKind::Pcg, true),
    );
    assert!(a.trace.is_some() && a.trace == b.trace);
    assert_eq!(a.rmse.to_bits(), b.rmse.to_bits());
}
