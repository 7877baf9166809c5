//! The fault library's tests; `model` and `at` serve the sensor nodes' too.

use super::*;
use crate::rng::{RngKind, SimulinkUniform};
use serde::{Deserialize, Serialize};

pub(crate) fn model(specs: &[SensorFault], rng: RngKind, seed: u64, tick_s: f64) -> FaultModel {
    let f: Vec<Fault> = specs.iter().cloned().map(Fault::from).collect();
    FaultModel::new(
        &f,
        &[Target::Altimeter, Target::Imu, Target::Vision],
        rng,
        seed,
        tick_s,
    )
}

pub(crate) fn at(tick: u64, z: f64) -> FaultInput {
    FaultInput { tick, z, v: 0.0 }
}

fn paper_bursts(include_end: bool) -> SensorFault {
    SensorFault::UniformBursts {
        lo: 0.01,
        hi: 0.2,
        redraw_s: 0.2,
        windows: vec![[5.0, 6.0], [15.0, 17.0], [25.0, 28.0]],
        include_end,
    }
}

#[test]
fn bursts_draw_from_time_zero_and_respect_windows() {
    let mut m = model(&[paper_bursts(true)], RngKind::Simulink, 0, 0.01);
    let mut g = SimulinkUniform::new(0);
    let draws: Vec<f64> = (0..150).map(|_| g.next_f64()).collect();
    let d: Vec<f64> = (0..=3000)
        .map(|k| m.step(at(k, 0.5)).altimeter.delta)
        .collect();
    assert_eq!(d[499], 0.0);
    assert_eq!(d[500], 0.01 + 0.19 * draws[25]);
    assert_eq!(d[519], 0.01 + 0.19 * draws[25]);
    assert_eq!(d[520], 0.01 + 0.19 * draws[26]);
    assert_eq!(d[600], 0.01 + 0.19 * draws[30]);
    assert_eq!(d[601], 0.0);
    assert_eq!(d[2800], 0.01 + 0.19 * draws[140]);
    let mut open = model(&[paper_bursts(false)], RngKind::Simulink, 0, 0.01);
    let d2: Vec<f64> = (0..=3000)
        .map(|k| open.step(at(k, 0.5)).altimeter.delta)
        .collect();
    assert_eq!(d2[599], d[599]);
    assert_eq!(d2[600], 0.0);
    assert_eq!(d2[2800], 0.0);
}

#[test]
fn library_shapes() {
    let specs = vec![
        SensorFault::Ramp {
            start: 1.0,
            end: 2.0,
            rate: 0.5,
        },
        SensorFault::Step {
            start: 3.0,
            end: 3.5,
            magnitude: -0.1,
        },
    ];
    let mut m = model(&specs, RngKind::Pcg, 7, 0.01);
    let d: Vec<f64> = (0..400)
        .map(|k| m.step(at(k, 1.0)).altimeter.delta)
        .collect();
    assert_eq!(d[99], 0.0);
    assert!((d[150] - 0.25).abs() < 1e-12);
    assert_eq!(d[300], -0.1, "a downward step");
    assert_eq!(d[351], 0.0);
    let mut s = model(
        &[
            SensorFault::StuckAt {
                start: 0.0,
                end: 1.0,
                value: 0.7,
            },
            SensorFault::Dropout {
                start: 2.0,
                end: 2.0,
            },
        ],
        RngKind::Pcg,
        0,
        0.01,
    );
    assert_eq!(s.step(at(50, 1.0)).altimeter.stuck(), Some(0.7));
    assert!(!s.step(at(150, 1.0)).altimeter.active());
    assert!(s.step(at(200, 1.0)).altimeter.dropout);
}

#[test]
fn ground_effect_fault_grows_as_height_falls() {
    let spec = SensorFault::GroundEffect {
        start: 0.0,
        end: 100.0,
        below_z: 0.6,
        gain: 0.3,
        exponent: 1.0,
        redraw_s: 0.2,
        jitter_lo: 1.0,
    };
    let mut m = model(&[spec], RngKind::Pcg, 0, 0.01);
    assert_eq!(m.step(at(0, 0.7)).altimeter.delta, 0.0);
    let a = m.step(at(1, 0.45)).altimeter.delta;
    let b = m.step(at(2, 0.30)).altimeter.delta;
    assert!((a - 0.3 * 0.25).abs() < 1e-12);
    assert!((b - 0.3 * 0.5).abs() < 1e-12);
}

fn parse(text: &str) -> Result<Vec<Fault>, String> {
    #[derive(Deserialize)]
    struct F {
        faults: Vec<Fault>,
    }
    toml::from_str::<F>(text)
        .map(|f| f.faults)
        .map_err(|e| e.to_string())
}

#[test]
fn px4_aliases_targets_and_probability_parse_and_round_trip() {
    let f = parse(
        r#"
[[faults]]
kind = "off"
start = 1.0
end = 2.0
[[faults]]
kind = "stuck"
target = "distance_sensor"
start = 1.0
end = 2.0
value = 0.3
[[faults]]
kind = "tracking_loss"
start = 3.0
end = 4.0
[[faults]]
kind = "wrong"
target = "accel"
start = 0.0
end = 1.0
offset = 0.2
probability = 0.5
"#,
    )
    .unwrap();
    assert_eq!(
        f[0].spec,
        FaultSpec::from(SensorFault::Dropout {
            start: 1.0,
            end: 2.0
        })
    );
    assert!(
        matches!(f[1].spec, FaultSpec::Sensor(SensorFault::StuckAt { value, .. }) if value == 0.3)
    );
    assert_eq!(f[1].target, Target::Altimeter);
    assert_eq!(
        f[2].target,
        Target::Vision,
        "tracking_loss defaults to vision"
    );
    assert_eq!(
        (f[3].target.clone(), f[3].probability),
        (Target::Imu, Some(0.5))
    );
    assert!(
        matches!(f[3].spec, FaultSpec::Sensor(SensorFault::Wrong { scale, .. }) if scale == 1.0)
    );
    // written back with the canonical names, and read again the same
    #[derive(Serialize)]
    struct W<'a> {
        faults: &'a [Fault],
    }
    let text = toml::to_string(&W { faults: &f }).unwrap();
    assert!(text.contains("kind = \"dropout\"") && text.contains("target = \"imu\""));
    assert_eq!(parse(&text).unwrap(), f);
    // a wrong field is named
    let e = parse("[[faults]]\nkind = \"spikes\"\nstart = 0.0\nend = 1.0\nmax_rang = 5.0\n")
        .unwrap_err();
    assert!(e.contains("max_rang"), "{e}");
    // an unknown target reads as a service name; validation names it
    let f =
        parse("[[faults]]\nkind = \"off\"\nstart = 0.0\nend = 1.0\ntarget = \"lidar\"\n").unwrap();
    let c = crate::check::Check::new("s.toml").at("faults").at("0");
    let e = f[0]
        .validate_in(&c, &crate::flight::flight_service_names())
        .unwrap_err()
        .to_string();
    assert!(e.contains("faults.0.target") && e.contains("lidar"), "{e}");
}

#[test]
fn targets_and_kinds_that_do_not_fit_are_refused_by_name() {
    let c = crate::check::Check::new("s.toml").at("faults").at("0");
    let bad = |f: Fault, field: &str| {
        let e = f
            .validate_in(&c, &crate::flight::flight_service_names())
            .unwrap_err()
            .to_string();
        assert!(e.contains(&format!("faults.0.{field}")), "{e}");
    };
    let w = |spec: SensorFault, target: Target, probability: Option<f64>| Fault {
        target,
        probability,
        spec: spec.into(),
    };
    let step = SensorFault::Step {
        start: 0.0,
        end: 1.0,
        magnitude: 0.1,
    };
    bad(w(step.clone(), Target::Vision, None), "target");
    bad(
        w(
            SensorFault::TrackingLoss {
                start: 0.0,
                end: 1.0,
            },
            Target::Altimeter,
            None,
        ),
        "target",
    );
    bad(w(step.clone(), Target::Altimeter, Some(1.5)), "probability");
    bad(
        w(step.clone(), Target::Altimeter, Some(-0.1)),
        "probability",
    );
    // 0 never acts: the first point of a sweep
    assert!(w(step.clone(), Target::Altimeter, Some(0.0))
        .validate_in(&c, &crate::flight::flight_service_names())
        .is_ok());
    let spikes = SensorFault::Spikes {
        start: 0.0,
        end: 1.0,
        max_range: 5.0,
    };
    bad(w(spikes.clone(), Target::Altimeter, None), "probability");
    assert!(w(spikes, Target::Altimeter, Some(0.1))
        .validate_in(&c, &crate::flight::flight_service_names())
        .is_ok());
    bad(
        w(
            SensorFault::Garbage {
                start: 0.0,
                end: 1.0,
                values: GarbageValues::Random,
                range: None,
            },
            Target::Altimeter,
            None,
        ),
        "range",
    );
    assert!(w(step, Target::Imu, None)
        .validate_in(&c, &crate::flight::flight_service_names())
        .is_ok());
}

/// One fault of `spec` on the altimeter, always on.
fn on_altimeter(spec: impl Into<FaultSpec>, seed: u64) -> FaultModel {
    one(spec, Target::Altimeter, None, seed)
}

fn one(
    spec: impl Into<FaultSpec>,
    target: Target,
    probability: Option<f64>,
    seed: u64,
) -> FaultModel {
    FaultModel::new(
        &[Fault {
            target,
            probability,
            spec: spec.into(),
        }],
        &[Target::Altimeter, Target::Imu, Target::Vision],
        RngKind::Pcg,
        seed,
        0.01,
    )
}

#[test]
fn garbage_wrong_and_spikes_shape_the_reading() {
    let mut g = on_altimeter(
        SensorFault::Garbage {
            start: 1.0,
            end: 2.0,
            values: GarbageValues::NonFinite,
            range: None,
        },
        3,
    );
    let r: Vec<Option<f64>> = (0..300)
        .map(|k| g.step(at(k, 0.5)).altimeter.replace())
        .collect();
    assert!(r[..100].iter().all(Option::is_none) && r[201..].iter().all(Option::is_none));
    let w: Vec<f64> = r[100..=200].iter().map(|x| x.unwrap()).collect();
    assert!(w.iter().all(|x| !x.is_finite()));
    assert!(w.iter().any(|x| x.is_nan()));
    assert!(w.contains(&f64::INFINITY) && w.contains(&f64::NEG_INFINITY));
    let mut rnd = on_altimeter(
        SensorFault::Garbage {
            start: 0.0,
            end: 1.0,
            values: GarbageValues::Random,
            range: Some([-3.0, 7.0]),
        },
        3,
    );
    let v: Vec<f64> = (0..100)
        .map(|k| rnd.step(at(k, 0.5)).altimeter.replace().unwrap())
        .collect();
    assert!(v.iter().all(|x| (-3.0..7.0).contains(x)));
    assert!(v.windows(2).any(|p| p[0] != p[1]));
    // wrong: y = 1.1·x + 0.2 on the IMU's velocity, not on the altimeter
    let mut wr = one(
        SensorFault::Wrong {
            start: 0.0,
            end: 1.0,
            offset: 0.2,
            scale: 1.1,
        },
        Target::Imu,
        None,
        0,
    );
    let e = wr.step(FaultInput {
        tick: 5,
        z: 0.5,
        v: 2.0,
    });
    assert!((2.0 + e.imu.delta - (1.1 * 2.0 + 0.2)).abs() < 1e-12);
    assert!(!e.altimeter.active());
    // spikes: the share of spiking ticks is the probability
    let mut sp = one(
        SensorFault::Spikes {
            start: 0.0,
            end: 100.0,
            max_range: 5.0,
        },
        Target::Altimeter,
        Some(0.1),
        9,
    );
    let n = (0..10_000)
        .filter(|&k| sp.step(at(k, 0.5)).altimeter.replace() == Some(5.0))
        .count();
    // binomial(10 000, 0.1): σ = 30
    assert!(
        (900..=1100).contains(&n),
        "{n} spikes in 10 000 ticks at p = 0.1"
    );
}

#[test]
fn drift_walks_from_its_start_and_intermittent_alternates() {
    // δ of the first 400 ticks at z = 0.5 under a drift
    let drift = |(start, end): (f64, f64), rate: f64, sigma: f64, seed: u64| {
        let spec = SensorFault::Drift {
            start,
            end,
            rate,
            sigma,
        };
        let mut d = on_altimeter(spec, seed);
        (0..400)
            .map(|k| d.step(at(k, 0.5)).altimeter.delta)
            .collect::<Vec<f64>>()
    };
    let x = drift((1.0, 3.0), 0.1, 0.0, 0);
    assert_eq!(x[99], 0.0);
    assert!((x[200] - 0.1 * 1.01).abs() < 1e-9, "{}", x[200]);
    assert!((x[300] - 0.1 * 2.01).abs() < 1e-9);
    assert_eq!(x[301], 0.0, "gone at the window's end");
    // with σ the walk spreads as σ·√t around the trend
    let spread: Vec<f64> = (0..400)
        .map(|seed| drift((0.0, 10.0), 0.0, 0.5, seed)[399])
        .collect();
    let var = spread.iter().map(|x| x * x).sum::<f64>() / spread.len() as f64;
    // σ²·t = 0.25·4 = 1; the sample variance of 400 is within ±25 %
    assert!((0.75..1.25).contains(&var), "variance {var}");
    let mut i = on_altimeter(
        SensorFault::Intermittent {
            start: 0.0,
            end: 100.0,
            mean_on_s: 0.5,
            mean_off_s: 0.2,
        },
        1,
    );
    let off: Vec<bool> = (0..10_000)
        .map(|k| i.step(at(k, 0.5)).altimeter.dropout)
        .collect();
    assert!(off[0], "an outage first");
    let share = off.iter().filter(|x| **x).count() as f64 / off.len() as f64;
    // 0.2 / (0.2 + 0.5) ≈ 0.29 over about 140 cycles
    assert!((0.2..0.38).contains(&share), "share off {share}");
    let toggles = off.windows(2).filter(|p| p[0] != p[1]).count();
    assert!((200..=360).contains(&toggles), "{toggles} toggles");
}

#[test]
fn adding_a_fault_never_shifts_another_s_draws() {
    let bursts = paper_bursts(true);
    let alone = model(std::slice::from_ref(&bursts), RngKind::Pcg, 4, 0.01);
    let with = FaultModel::new(
        &[
            bursts.into(),
            Fault {
                target: Target::Imu,
                probability: Some(0.3),
                spec: SensorFault::Garbage {
                    start: 0.0,
                    end: 30.0,
                    values: GarbageValues::NonFinite,
                    range: None,
                }
                .into(),
            },
        ],
        &[Target::Altimeter, Target::Imu],
        RngKind::Pcg,
        4,
        0.01,
    );
    let (mut a, mut b) = (alone, with);
    for k in 0..3000 {
        assert_eq!(
            a.step(at(k, 0.5)).altimeter,
            b.step(at(k, 0.5)).altimeter,
            "tick {k}"
        );
    }
}

#[test]
fn a_restored_model_draws_on_as_the_original() {
    let faults: Vec<Fault> = vec![
        paper_bursts(true).into(),
        Fault {
            target: Target::Altimeter,
            probability: Some(0.4),
            spec: SensorFault::Drift {
                start: 0.5,
                end: 20.0,
                rate: 0.01,
                sigma: 0.1,
            }
            .into(),
        },
        SensorFault::Intermittent {
            start: 1.0,
            end: 20.0,
            mean_on_s: 0.3,
            mean_off_s: 0.1,
        }
        .into(),
        Fault {
            target: Target::Imu,
            probability: None,
            spec: SensorFault::Garbage {
                start: 0.0,
                end: 20.0,
                values: GarbageValues::Random,
                range: Some([0.0, 1.0]),
            }
            .into(),
        },
    ];
    let all = [Target::Altimeter, Target::Imu];
    let mut a = FaultModel::new(&faults, &all, RngKind::Pcg, 11, 0.01);
    for k in 0..777 {
        a.step(at(k, 0.5));
    }
    let mut b = FaultModel::new(&faults, &all, RngKind::Pcg, 11, 0.01);
    b.set_draws(&a.draws());
    for k in 777..2000 {
        let (x, y) = (a.step(at(k, 0.5)), b.step(at(k, 0.5)));
        assert_eq!(x.altimeter, y.altimeter, "tick {k}");
        assert_eq!(
            x.imu.replace().map(f64::to_bits),
            y.imu.replace().map(f64::to_bits)
        );
    }
}

#[test]
fn transport_and_process_faults_need_a_stream_a_service_or_the_cpu() {
    let c = crate::check::Check::new("s.toml").at("faults").at("0");
    let one = |text: &str| parse(&format!("[[faults]]\n{text}")).unwrap().remove(0);
    let ok = |text: &str| {
        one(text)
            .validate_in(&c, &crate::flight::flight_service_names())
            .map_err(|e| e.to_string())
    };
    // `altimeter` names the stream for a transport fault
    let f = one("kind = \"stale\"\ntarget = \"altimeter\"\nstart = 0.0\nend = 1.0");
    assert_eq!(f.target, Target::Stream("altimeter".into()));
    assert!(f
        .validate_in(&c, &crate::flight::flight_service_names())
        .is_ok());
    let e = ok("kind = \"drop\"\ntarget = \"pose\"\nstart = 0.0\nend = 1.0").unwrap_err();
    assert!(e.contains("faults.0.probability"), "{e}");
    let e = ok("kind = \"corrupt\"\ntarget = \"ftc_control\"\nstart = 0.0\nend = 1.0").unwrap_err();
    assert!(e.contains("faults.0.target") && e.contains("thrust"), "{e}");
    let e = ok("kind = \"kill\"\ntarget = \"thrust\"\nat = 1.0").unwrap_err();
    assert!(e.contains("faults.0.target"), "{e}");
    let e = ok("kind = \"exit\"\ntarget = \"sensors\"\nat = 1.0\ncode = 0").unwrap_err();
    assert!(e.contains("faults.0.code"), "{e}");
    // 3 is a LET overrun's stop: the launcher would restart nothing
    let e = ok("kind = \"exit\"\ntarget = \"sensors\"\nat = 1.0\ncode = 3").unwrap_err();
    assert!(e.contains("faults.0.code") && e.contains("LET"), "{e}");
    let e = ok("kind = \"step\"\ntarget = \"plant\"\nstart = 0.0\nend = 1.0\nmagnitude = 0.1")
        .unwrap_err();
    assert!(e.contains("acts on a sensor"), "{e}");
    let e = ok("kind = \"hang\"\ntarget = \"plant\"\nat = 1.0\nprobability = 0.5").unwrap_err();
    assert!(e.contains("faults.0.probability"), "{e}");
    assert!(ok("kind = \"cpu_hog\"\nstart = 1.0\nend = 2.0\npriority = 75").is_ok());
    let e = ok("kind = \"cpu_hog\"\nstart = 1.0\nend = 2.0\npriority = 120").unwrap_err();
    assert!(e.contains("faults.0.priority"), "{e}");
    // none of them enters a sensor model
    let mut m = FaultModel::new(
        &[one("kind = \"kill\"\ntarget = \"plant\"\nat = 0.0")],
        &[Target::Altimeter, Target::Imu, Target::Vision],
        RngKind::Pcg,
        0,
        0.01,
    );
    assert_eq!(m.step(at(0, 0.5)), FaultEffects::default());
}
