//! The `external` vision source as a node: the lockstep executor refuses
//! it (it has an outside), and its snapshot, taken with poses held ahead,
//! restores into a fresh node that goes on bit for bit.

use hoverguard_runtime::TickCtx;
use hoverguard_schemas::{PlantTruth, VisionPose, TRACKING_LOST, TRACKING_OK};
use hoverguard_services::flight::graph_of;
use hoverguard_services::ftc_control::Law;
use hoverguard_services::node::{Node, RunArgs};
use hoverguard_services::nodes::ExternalSlamNode;
use hoverguard_services::rng::RngKind;
use hoverguard_services::scenario::Scenario;
use hoverguard_services::sim::Flight;

fn external() -> Scenario {
    Scenario::load("bebop-hover")
        .unwrap()
        .with_sets(&[
            "slam.source=external".into(),
            "slam.replay_height_m=1".into(),
        ])
        .unwrap()
}

fn args(s: &Scenario) -> RunArgs {
    RunArgs {
        law: Law::Ftc1,
        seed: 5,
        rng: RngKind::Pcg,
        schedule: graph_of(s).schedule(s),
        lanes: hoverguard_runtime::lanes::Lanes::Scalar,
    }
}

fn step(n: &mut ExternalSlamNode, k: u64) -> VisionPose {
    let truth = PlantTruth {
        z: 1.0,
        ..Default::default()
    };
    let mut p = VisionPose::default();
    n.step(&TickCtx::new(k, &[]), (&truth,), (&mut p,));
    p
}

#[test]
fn lockstep_refuses_a_node_with_an_outside_input() {
    let s = external();
    let e = Flight::new(&graph_of(&s), &s, &[(Law::Ftc1, 1)], RngKind::Pcg, false)
        .err()
        .expect("refused");
    assert!(e.to_string().contains("runtime launch"), "{e}");
}

#[test]
fn a_snapshot_with_poses_held_ahead_resumes_bit_for_bit() {
    let s = external();
    let a = args(&s);
    let mut node = ExternalSlamNode::new(&s, &a).unwrap();
    assert_eq!(
        node.ingress(),
        Some(hoverguard_services::node::Ingress::Udp(
            "127.0.0.1:14660".parse().unwrap()
        ))
    );
    // 40 poses 70 ms apart from 0.5 s, four lost; at the snapshot (1.5 s)
    // 25 of them are still ahead
    let mut lines = String::new();
    for i in 0..40 {
        let t = 0.5 + 0.07 * i as f64;
        let state = if (10..14).contains(&i) { "lost" } else { "ok" };
        lines.push_str(&format!(
            "{t:.2} 0 {:.3} 0 0 0 0 1 {state}\n",
            0.01 * i as f64
        ));
    }
    assert_eq!(node.offer(lines.as_bytes()), (40, None));
    let mut seen = Vec::new();
    for k in 0..150 {
        seen.push(step(&mut node, k));
    }
    let st = node.snapshot();
    let mut fresh = ExternalSlamNode::new(&s, &RunArgs { seed: 99, ..a }).unwrap();
    fresh.restore(&st);
    for k in 150..400 {
        let (p, q) = (step(&mut node, k), step(&mut fresh, k));
        assert_eq!(p, q, "tick {k}");
        seen.push(p);
    }
    let states: Vec<u8> = seen.iter().map(|p| p.tracking).collect();
    assert!(states.contains(&TRACKING_LOST) && states.contains(&TRACKING_OK));
    // ok, lost where the lines say, ok again, lost after the last pose's timeout
    assert_eq!(seen[399].tracking, TRACKING_LOST);
    assert!(seen.iter().map(|p| p.frame).max().unwrap() >= 39);
}
