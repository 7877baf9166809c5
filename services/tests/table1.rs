//! Table 1 of the paper from the authors' model, seed 0, Simulink generator.

use hoverguard_services::faults::{FaultSpec, SensorFault};
use hoverguard_services::ftc_control::Law;
use hoverguard_services::rng::RngKind;
use hoverguard_services::scenario::Scenario;
use hoverguard_services::sim::fly;

fn rmse(s: &Scenario, law: Law) -> f64 {
    fly(s, law, 0, RngKind::Simulink, false).rmse
}

#[test]
fn paper_sim_reproduces_table_1() {
    let s = Scenario::load("paper-sim").unwrap();
    let paper = s.paper_rmse.clone().unwrap();
    for (law, tol) in [(Law::Pd, 0.02), (Law::Ftc1, 0.02), (Law::Ftc2, 0.08)] {
        let got = rmse(&s, law);
        let want = paper.get(law);
        eprintln!("{law:?}: {got:.5} vs paper {want}");
        assert!((got / want - 1.0).abs() < tol, "{law:?}: {got} vs {want}");
    }
}

#[test]
fn independent_implementation_figures() {
    // REFERENCE-MODEL.md: PD 0.02149, FTC1 0.01727, FTC2 0.01473 with closed
    // windows; FTC2 0.01569 if the sample at 28 s is fault-free.
    let s = Scenario::load("paper-sim").unwrap();
    let close = |a: f64, b: f64| (a / b - 1.0).abs() < 0.005;
    assert!(close(rmse(&s, Law::Pd), 0.02149), "{}", rmse(&s, Law::Pd));
    assert!(
        close(rmse(&s, Law::Ftc1), 0.01727),
        "{}",
        rmse(&s, Law::Ftc1)
    );
    assert!(
        close(rmse(&s, Law::Ftc2), 0.01473),
        "{}",
        rmse(&s, Law::Ftc2)
    );
}

#[test]
fn ftc2_with_open_windows_and_with_a_fault_free_28_s_sample() {
    let s = Scenario::load("paper-sim").unwrap();
    let close = |a: f64, b: f64| (a / b - 1.0).abs() < 0.005;
    // README: "with open windows FTC2 is 0.01585" (include_end = false)
    let mut open = s.clone();
    match &mut open.faults[0].spec {
        FaultSpec::Sensor(SensorFault::UniformBursts { include_end, .. }) => *include_end = false,
        other => panic!("paper-sim's first fault is the bursts, not {other:?}"),
    }
    let got = rmse(&open, Law::Ftc2);
    assert!(close(got, 0.01585), "FTC2, every window open: {got}");
    // REFERENCE-MODEL.md: "If the sample at 28 s is fault-free, FTC2 becomes
    // 0.01569": the last window ends one tick earlier, the others stay closed
    let only_28 = s
        .with_sets(&["faults.0.windows=[[5.0, 6.0], [15.0, 17.0], [25.0, 27.99]]".to_string()])
        .unwrap();
    let got = rmse(&only_28, Law::Ftc2);
    assert!(
        close(got, 0.01569),
        "FTC2, only the 28 s sample fault-free: {got}"
    );
}

#[test]
fn paper_literal_makes_ftc1_worse_than_pd() {
    let s = Scenario::load("paper-literal").unwrap();
    let (pd, ftc1) = (rmse(&s, Law::Pd), rmse(&s, Law::Ftc1));
    eprintln!("literal: pd {pd} ftc1 {ftc1} ftc2 {}", rmse(&s, Law::Ftc2));
    assert!(ftc1 > pd, "pd {pd} ftc1 {ftc1}");
}
