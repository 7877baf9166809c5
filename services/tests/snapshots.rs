//! Every node's snapshot is its whole state: taken inside a fault burst and
//! inside an alarm episode, turned into bytes and restored into a fresh node
//! built with another seed, the flight goes on bit for bit.

use hoverguard_services::flight::flight_graph;
use hoverguard_services::ftc_control::Law;
use hoverguard_services::rng::RngKind;
use hoverguard_services::scenario::Scenario;
use hoverguard_services::sim::{Flight, TraceRow};

fn trace(s: &Scenario, law: Law, seed: u64, rng: RngKind) -> Vec<TraceRow> {
    let g = flight_graph();
    let mut f = Flight::new(&g, s, &[(law, seed)], rng, true).unwrap();
    f.run(0, f.last_tick());
    f.finish().pop().unwrap().trace.unwrap()
}

/// A tick well inside a fault burst, and one well inside an alarm episode.
fn ticks_of_interest(t: &[TraceRow]) -> (u64, u64) {
    let inside = |p: &dyn Fn(&TraceRow) -> bool| -> u64 {
        // the middle of the first run of ticks where p holds
        let first = t.iter().position(p).expect("such a tick exists");
        let len = t[first..].iter().take_while(|r| p(r)).count();
        (first + len / 2) as u64
    };
    (inside(&|r| r.delta != 0.0), inside(&|r| r.fault != 0))
}

/// Flies to tick k, swaps `node` for a fresh one built with another seed and
/// restored from the snapshot's bytes, then flies on.
fn resumed(s: &Scenario, law: Law, seed: u64, rng: RngKind, node: usize, k: u64) -> Vec<TraceRow> {
    let g = flight_graph();
    let mut f = Flight::new(&g, s, &[(law, seed)], rng, true).unwrap();
    f.run(0, k);
    let bytes = f.snapshots(node).pop().unwrap();
    f.renew_node(&g, s, node, seed + 1000).unwrap();
    f.restore(node, 0, &bytes).unwrap();
    f.run(k + 1, f.last_tick());
    f.finish().pop().unwrap().trace.unwrap()
}

fn check(name: &str, law: Law, rng: RngKind) {
    let s = Scenario::load(name).unwrap();
    let seed = 3;
    let want = trace(&s, law, seed, rng);
    let (in_burst, in_alarm) = ticks_of_interest(&want);
    let g = flight_graph();
    for (i, n) in g.nodes.iter().enumerate() {
        for k in [in_burst, in_alarm] {
            let got = resumed(&s, law, seed, rng, i, k);
            assert!(
                got == want,
                "{name} {law:?}: node `{}` restored at tick {k} diverges from tick {}",
                n.name,
                got.iter().zip(&want).position(|(a, b)| a != b).unwrap_or(0)
            );
        }
    }
}

#[test]
fn every_node_resumes_bit_for_bit_in_a_burst_and_in_an_alarm() {
    // noise, SLAM jitter and ground-effect draws: every generator matters
    check("bebop-hover", Law::Ftc1, RngKind::Pcg);
    // the Simulink generator and the paper's bursts
    check("paper-sim", Law::Ftc2, RngKind::Simulink);
}

/// Without the restore, the fresh node's other seed shows: the test above
/// would catch a snapshot that missed the generators.
#[test]
fn a_fresh_node_with_another_seed_alone_diverges() {
    let s = Scenario::load("bebop-hover").unwrap();
    let want = trace(&s, Law::Ftc1, 3, RngKind::Pcg);
    let (k, _) = ticks_of_interest(&want);
    let g = flight_graph();
    for name in ["sensors", "slam"] {
        let i = g.nodes.iter().position(|n| n.name == name).unwrap();
        let mut f = Flight::new(&g, &s, &[(Law::Ftc1, 3)], RngKind::Pcg, true).unwrap();
        f.run(0, k);
        f.renew_node(&g, &s, i, 1003).unwrap();
        f.run(k + 1, f.last_tick());
        let got = f.finish().pop().unwrap().trace.unwrap();
        assert_ne!(got, want, "`{name}` without its state");
    }
}

#[test]
fn a_snapshot_of_the_wrong_size_is_refused() {
    let s = Scenario::load("bebop-hover").unwrap();
    let g = flight_graph();
    let mut f = Flight::new(&g, &s, &[(Law::Pd, 0)], RngKind::Pcg, false).unwrap();
    let bytes = f.snapshots(0).pop().unwrap();
    let e = f
        .restore(1, 0, &bytes[..bytes.len().min(8)])
        .unwrap_err()
        .to_string();
    assert!(e.contains("does not fit"), "{e}");
}
