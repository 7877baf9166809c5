//! Table 1 of the paper from the authors' model, seed 0, Simulink generator.

use hoverguard_services::faults::{FaultSpec, RngKind};
use hoverguard_services::ftc_control::Law;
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
    let mut open = s.clone();
    if let FaultSpec::UniformBursts { include_end, .. } = &mut open.faults[0] {
        *include_end = false;
    }
    eprintln!("ftc2 open windows: {}", rmse(&open, Law::Ftc2));
}

#[test]
fn paper_literal_makes_ftc1_worse_than_pd() {
    let s = Scenario::load("paper-literal").unwrap();
    let (pd, ftc1) = (rmse(&s, Law::Pd), rmse(&s, Law::Ftc1));
    eprintln!("literal: pd {pd} ftc1 {ftc1} ftc2 {}", rmse(&s, Law::Ftc2));
    assert!(ftc1 > pd, "pd {pd} ftc1 {ftc1}");
}
