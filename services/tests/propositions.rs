//! Propositions 1 and 2 (Section 3.2): the loops settle for gains that meet
//! the conditions and do not for gains that break them.

use hoverguard_services::fault_detection::FaultStatus;
use hoverguard_services::ftc_control::{
    InnerConfig, InnerInput, InnerPi, Law, OuterConfig, OuterInput, OuterLaw,
};
use hoverguard_services::plant::{Plant, PlantConfig, PlantInput};

/// Outer PD (eq. 5) on ż = u_p, the fast-inner-loop model of Proposition 1.
/// Returns |e| after 60 s of a 0.5 m step.
fn outer_error_after(kp1: f64, kd1: f64) -> f64 {
    let cfg = OuterConfig {
        kp1,
        kd1,
        z_ref: 0.5,
        ..Default::default()
    };
    let mut law = OuterLaw::new(cfg, Law::Pd, 10_000_000, 0.05);
    let mut z = 1.0;
    let mut e = 0.0;
    for n in 0..1200u64 {
        let out = law.step(OuterInput {
            tick: 5 * n,
            y_v: z,
            feedback_age_s: 0.0,
            status: FaultStatus::default(),
            dy_r: 0.0,
        });
        e = out.e;
        if !e.is_finite() || e.abs() > 1e6 {
            return f64::INFINITY;
        }
        z += 0.05 * out.v_ref;
    }
    e.abs()
}

#[test]
fn proposition_1() {
    // k_p1/(1 + k_d1) > 0
    assert!(outer_error_after(1.0, 0.1) < 1e-6, "paper-sim gains settle");
    assert!(outer_error_after(0.6, 0.2) < 1e-6, "flight gains settle");
    assert!(
        outer_error_after(0.3, -0.5) < 1e-6,
        "negative k_d1 above −1 still meets the condition"
    );
    // k_p1/(1 + k_d1) < 0
    assert!(outer_error_after(-0.5, 0.1) > 1.0, "negative k_p1 diverges");
    assert!(outer_error_after(1.0, -2.0) > 1.0, "k_d1 below −1 diverges");
}

/// Inner PI (eq. 19) on the double integrator of eq. 3 (no drag, lag or
/// ground effect). Returns |v_ref − v| after 20 s.
fn inner_error_after(kp2: f64, ki2: f64) -> f64 {
    let plant_cfg = PlantConfig {
        drag: 0.0,
        actuator_tau: 0.0,
        vref_filter_tau: 0.0,
        ground_effect: false,
        z0: 100.0,
        ..Default::default()
    };
    let mut plant = Plant::new(plant_cfg, 0.01);
    let inner_cfg = InnerConfig {
        kp2,
        ki2,
        u_v_limit: f64::INFINITY,
        v_cmd_limit: f64::INFINITY,
        ..Default::default()
    };
    let mut pi = InnerPi::new(inner_cfg, 0.01, 100.0);
    let v_ref = 0.3;
    for _ in 0..2000 {
        let u = pi.step(InnerInput {
            y_range: plant.state().z,
            v_cmd: v_ref,
        });
        let s = plant.step(PlantInput { u_z: u.u_z, v_ref });
        if !s.v.is_finite() || s.v.abs() > 1e6 {
            return f64::INFINITY;
        }
    }
    (v_ref - plant.state().v).abs()
}

#[test]
fn proposition_2() {
    // k_p2 > 0 and k_i2 > 0 (k_d2 = 0)
    assert!(inner_error_after(10.0, 10.0) < 1e-6);
    assert!(inner_error_after(2.0, 1.0) < 1e-6);
    // either condition broken
    assert!(
        inner_error_after(-1.0, 10.0) > 1.0,
        "negative k_p2 diverges"
    );
    assert!(
        inner_error_after(10.0, -5.0) > 1.0,
        "negative k_i2 diverges"
    );
}
