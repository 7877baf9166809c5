//! The recipe for a fault kind (ARCHITECTURE.md), held against every kind
//! the library has. A kind is complete when:
//! 1. its variant is in its mechanism's enum and its name in that
//!    mechanism's `KINDS` (it parses to that mechanism and names itself);
//! 2. it has an entry in `fault_kinds.toml`, which scenarios accept;
//! 3. its check refuses a non-finite value in each of its number fields,
//!    by the field's name;
//! 4. `scenario show` writes it back as it was read;
//! 5. its mechanism acts on it: the sensor model within its window and not
//!    before; a stream's publisher (`link`) on its window's ticks; the
//!    launcher for process and CPU faults (`launch/inject.rs`'s test);
//! 6. docs/harness.md has its row.

use hoverguard_services::faults::{kinds, Fault, FaultInput, FaultModel, FaultSpec, Target};
use hoverguard_services::link::link_faults;
use hoverguard_services::rng::RngKind;
use hoverguard_services::scenario::Scenario;

const EXAMPLES: &str = include_str!("fault_kinds.toml");
const HARNESS_DOC: &str = include_str!("../../docs/harness.md");

#[derive(serde::Deserialize, serde::Serialize)]
struct List {
    faults: Vec<Fault>,
}

fn examples() -> Vec<(toml::Table, Fault)> {
    let tables: toml::Table = toml::from_str(EXAMPLES).unwrap();
    let parsed: List = toml::from_str(EXAMPLES).unwrap();
    let raw = tables["faults"].as_array().unwrap().clone();
    raw.into_iter()
        .map(|v| v.as_table().unwrap().clone())
        .zip(parsed.faults)
        .collect()
}

fn mechanism(spec: &FaultSpec) -> &'static [&'static str] {
    match spec {
        FaultSpec::Sensor(_) => kinds::SENSOR,
        FaultSpec::Transport(_) => kinds::TRANSPORT,
        FaultSpec::Process(_) => kinds::PROCESS,
        FaultSpec::Cpu(_) => kinds::CPU,
    }
}

fn flying(faults: Vec<Fault>) -> Scenario {
    let mut s = Scenario::load("paper-sim").unwrap();
    s.faults = faults;
    s
}

#[test]
fn every_kind_has_one_example_and_parses_to_its_mechanism() {
    let ex = examples();
    let all = [kinds::SENSOR, kinds::TRANSPORT, kinds::PROCESS, kinds::CPU].concat();
    for k in &all {
        let n = ex.iter().filter(|(_, f)| f.spec.kind() == *k).count();
        assert_eq!(n, 1, "kind `{k}`: {n} entries in fault_kinds.toml, not one");
    }
    assert_eq!(ex.len(), all.len(), "an entry of no kind in KINDS");
    for (t, f) in &ex {
        let k = f.spec.kind();
        assert_eq!(t["kind"].as_str(), Some(k), "an entry names itself");
        assert!(
            mechanism(&f.spec).contains(&k),
            "`{k}` is not in its mechanism's KINDS"
        );
    }
    // an alias reads as its kind
    for (alias, kind) in kinds::SENSOR_ALIASES {
        let (mut t, f) = ex
            .iter()
            .find(|(_, f)| f.spec.kind() == *kind)
            .cloned()
            .unwrap();
        t.insert("kind".into(), (*alias).into());
        let l: List =
            toml::from_str(&toml::to_string(&toml::toml! { faults = [t] }).unwrap()).unwrap();
        assert_eq!(l.faults[0], f, "`{alias}` reads as `{kind}`");
    }
}

#[test]
fn every_example_flies_in_a_checked_scenario_and_writes_back_as_read() {
    for (_, f) in examples() {
        let k = f.spec.kind();
        let s = flying(vec![f.clone()]);
        s.validate("fault_kinds.toml")
            .unwrap_or_else(|e| panic!("`{k}`: {e}"));
        let text = toml::to_string(&List {
            faults: vec![f.clone()],
        })
        .unwrap();
        let back: List = toml::from_str(&text).unwrap();
        assert_eq!(back.faults, vec![f], "`{k}` written back:\n{text}");
    }
}

/// Every float in a table, by key: a number, or an array (of arrays) of them.
fn number_fields(t: &toml::Table) -> Vec<String> {
    fn has_float(v: &toml::Value) -> bool {
        match v {
            toml::Value::Float(_) => true,
            toml::Value::Array(a) => a.iter().any(has_float),
            _ => false,
        }
    }
    t.iter()
        .filter(|(_, v)| has_float(v))
        .map(|(k, _)| k.clone())
        .collect()
}

fn with_nan(v: &toml::Value) -> toml::Value {
    match v {
        toml::Value::Float(_) => toml::Value::Float(f64::NAN),
        toml::Value::Array(a) => {
            // the first element only: one bad number in a list
            let mut a = a.clone();
            a[0] = with_nan(&a[0]);
            toml::Value::Array(a)
        }
        other => other.clone(),
    }
}

#[test]
fn every_number_field_refuses_a_non_finite_value_by_its_name() {
    let mut checked = 0;
    for (t, f) in examples() {
        let k = f.spec.kind();
        for key in number_fields(&t) {
            let mut bad = t.clone();
            bad.insert(key.clone(), with_nan(&t[&key]));
            let text = toml::to_string(&toml::toml! { faults = [bad] }).unwrap();
            let l: List = toml::from_str(&text).unwrap();
            let e = flying(l.faults)
                .validate("s.toml")
                .expect_err(&format!("`{k}` with `{key}` = NaN passed"))
                .to_string();
            assert!(e.contains(&format!("faults.0.{key}")), "`{k}`.{key}: {e}");
            checked += 1;
        }
    }
    assert!(checked >= 40, "{checked} fields");
}

#[test]
fn each_mechanism_acts_on_its_kinds_and_no_other() {
    let tick_s = 0.01;
    for (_, f) in examples() {
        let k = f.spec.kind();
        let mut m = FaultModel::new(
            std::slice::from_ref(&f),
            &[Target::Altimeter, Target::Imu, Target::Vision],
            RngKind::Pcg,
            1,
            tick_s,
        );
        let act: Vec<bool> = (0..300)
            .map(|tick| {
                let e = m.step(FaultInput {
                    tick,
                    z: 0.3,
                    v: 0.5,
                });
                e.altimeter.active() || e.imu.active() || e.vision.active()
            })
            .collect();
        let s = flying(vec![f.clone()]);
        let links: usize = hoverguard_schemas::Stream::ALL
            .iter()
            .map(|x| link_faults(&s, x.name()).len())
            .sum();
        match &f.spec {
            FaultSpec::Sensor(_) => {
                assert!(
                    !act[..100].iter().any(|a| *a),
                    "`{k}` acts before its window"
                );
                assert!(
                    act[100..=200].iter().any(|a| *a),
                    "`{k}` never acts in its window"
                );
                assert!(
                    !act[201..].iter().any(|a| *a),
                    "`{k}` acts after its window"
                );
                assert_eq!(links, 0, "`{k}` on a stream");
            }
            FaultSpec::Transport(_) => {
                assert!(!act.iter().any(|a| *a), "`{k}` in a sensor model");
                let l = link_faults(&s, f.target.name());
                assert_eq!(l.len(), 1, "`{k}` on its stream `{}`", f.target.name());
                assert_eq!((l[0].first, l[0].last), (100, 200), "`{k}`'s ticks");
                assert_eq!(links, 1, "`{k}` on one stream only");
            }
            FaultSpec::Process(_) | FaultSpec::Cpu(_) => {
                assert!(!act.iter().any(|a| *a), "`{k}` in a sensor model");
                assert_eq!(links, 0, "`{k}` on a stream");
            }
        }
    }
}

#[test]
fn every_kind_has_its_row_in_the_harness_guide() {
    for (_, f) in examples() {
        let k = f.spec.kind();
        let row = HARNESS_DOC.lines().any(|l| {
            l.starts_with("| ")
                && l.split('|')
                    .nth(1)
                    .is_some_and(|c| c.contains(&format!("`{k}`")))
        });
        assert!(row, "docs/harness.md has no row for `{k}`");
    }
}
