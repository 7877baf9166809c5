//! `docs/foxglove/hoverguard.json` against what a flight's MCAP holds:
//! every message path of the layout names a topic the file has and a
//! field of that topic's schema, and each filter a loop of the graph.

use super::json::{foxglove_log_schema, schema_of};
use super::writer::{topic, EVENTS_TOPIC};
use hoverguard_schemas::*;
use serde_json::Value;
use std::collections::BTreeMap;

fn schemas() -> BTreeMap<String, Value> {
    fn of<T: Sample + serde::Serialize + Default>() -> (String, Value) {
        (
            topic(T::NAME),
            serde_json::from_str(&schema_of::<T>().1).unwrap(),
        )
    }
    let mut m: BTreeMap<String, Value> = [
        of::<PlantTruth>(),
        of::<AltimeterSample>(),
        of::<VisionPose>(),
        of::<FaultStatusSample>(),
        of::<VelocityReference>(),
        of::<ThrustCommand>(),
        of::<LoopStats>(),
    ]
    .into_iter()
    .collect();
    m.insert(
        EVENTS_TOPIC.into(),
        serde_json::from_str(&foxglove_log_schema()).unwrap(),
    );
    m
}

/// Every message path in the layout: each `value` and `topicToRender`.
fn paths(v: &Value, out: &mut Vec<String>) {
    match v {
        Value::Object(m) => {
            for (k, x) in m {
                match (k.as_str(), x) {
                    ("value" | "topicToRender", Value::String(s)) => out.push(s.clone()),
                    _ => paths(x, out),
                }
            }
        }
        Value::Array(a) => a.iter().for_each(|x| paths(x, out)),
        _ => {}
    }
}

/// The schema of `field` (`a`, `a[2]`) within object schema `s`.
fn step<'a>(s: &'a Value, field: &str, path: &str) -> &'a Value {
    let (name, index) = match field.split_once('[') {
        Some((n, i)) => (n, Some(i.trim_end_matches(']').parse::<u64>().unwrap())),
        None => (field, None),
    };
    let f = &s["properties"][name];
    assert!(!f.is_null(), "{path}: no field `{name}`");
    match index {
        Some(i) => {
            assert!(
                i < f["maxItems"].as_u64().unwrap_or(0),
                "{path}: [{i}] out of range"
            );
            &f["items"]
        }
        None => f,
    }
}

#[test]
fn the_foxglove_layout_names_only_what_a_flight_s_mcap_has() {
    let file = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../docs/foxglove/hoverguard.json"
    );
    let layout: Value = serde_json::from_str(&std::fs::read_to_string(file).unwrap()).unwrap();
    let loops: Vec<&str> = hoverguard_services::flight::flight_graph()
        .nodes
        .iter()
        .map(|n| n.name)
        .collect();
    let schemas = schemas();
    let mut all = Vec::new();
    paths(&layout, &mut all);
    assert!(all.len() > 20, "{all:?}");
    for path in &all {
        let end = path.find(['.', '{']).unwrap_or(path.len());
        let (t, mut rest) = path.split_at(end);
        let s = schemas
            .get(t)
            .unwrap_or_else(|| panic!("{path}: no topic {t}"));
        if let Some(f) = rest.strip_prefix('{') {
            let (filter, after) = f.split_once('}').unwrap();
            let (field, want) = filter.split_once("==").unwrap();
            assert_eq!(step(s, field, path)["type"], "string", "{path}");
            let want = want.trim_matches('"');
            assert!(
                loops.contains(&want),
                "{path}: no loop `{want}` in {loops:?}"
            );
            rest = after;
        }
        let mut at = s;
        for field in rest.split('.').filter(|f| !f.is_empty()) {
            at = step(at, field, path);
        }
        if !rest.is_empty() {
            assert!(at.get("type").is_some(), "{path}: names no value");
        }
    }
    // each panel of the tree is configured
    let mut ids = Vec::new();
    fn leaves(v: &Value, out: &mut Vec<String>) {
        match v {
            Value::String(s) => out.push(s.clone()),
            Value::Object(m) => ["first", "second"].iter().for_each(|k| leaves(&m[*k], out)),
            _ => panic!("a layout node is a panel id or a split: {v}"),
        }
    }
    leaves(&layout["layout"], &mut ids);
    let configured: Vec<&String> = layout["configById"].as_object().unwrap().keys().collect();
    assert_eq!(ids.len(), configured.len());
    assert!(ids.iter().all(|i| configured.contains(&i)), "{ids:?}");
}
