//! A sample as a JSON message, its JSON schema derived from the same
//! serialisation (no second list of fields to drift), and an event as a
//! `foxglove.Log`.

use hoverguard_schemas::Sample;
use serde_json::{json, Map, Value};

/// A sample's JSON, shortest round-trip floats (the trace's digits). JSON
/// has no NaN or infinity: a non-finite value is `null`.
pub fn write_sample<T: serde::Serialize>(buf: &mut Vec<u8>, v: &T) {
    // serialising plain numbers and arrays into a Vec cannot fail
    serde_json::to_writer(buf, v).expect("a sample serialises");
}

/// (schema name, JSON schema) of `T`'s messages: the shape of its default
/// sample's JSON, a float as a number or null, an integer as an integer.
pub fn schema_of<T: Sample + serde::Serialize + Default>() -> (String, String) {
    let name = std::any::type_name::<T>()
        .rsplit("::")
        .next()
        .unwrap_or("Sample");
    let name = format!("hoverguard.{name}");
    let v = serde_json::to_value(T::default()).expect("a sample serialises");
    let mut s = shape(&v);
    if let Value::Object(m) = &mut s {
        m.insert("title".into(), name.clone().into());
        m.insert(
            "description".into(),
            format!("stream `{}`; header.tick is its tick k", T::NAME).into(),
        );
    }
    (name, s.to_string())
}

fn shape(v: &Value) -> Value {
    match v {
        Value::Object(m) => {
            let props: Map<String, Value> = m.iter().map(|(k, x)| (k.clone(), shape(x))).collect();
            json!({"type": "object", "properties": props})
        }
        Value::Array(a) => {
            let items = a.first().map_or(json!({}), shape);
            json!({"type": "array", "items": items, "minItems": a.len(), "maxItems": a.len()})
        }
        Value::Number(n) if n.is_f64() => json!({"type": ["number", "null"]}),
        Value::Number(_) => json!({"type": "integer"}),
        Value::String(_) => json!({"type": "string"}),
        Value::Bool(_) => json!({"type": "boolean"}),
        Value::Null => json!({}),
    }
}

/// `foxglove.Log`'s JSON schema, as Foxglove's schemas define it.
pub fn foxglove_log_schema() -> String {
    json!({
        "title": "foxglove.Log",
        "description": "A log message",
        "type": "object",
        "properties": {
            "timestamp": {
                "type": "object",
                "title": "time",
                "properties": {
                    "sec": {"type": "integer", "minimum": 0},
                    "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}
                }
            },
            "level": {
                "title": "foxglove.LogLevel",
                "description": "Log level",
                "oneOf": [
                    {"title": "UNKNOWN", "const": 0},
                    {"title": "DEBUG", "const": 1},
                    {"title": "INFO", "const": 2},
                    {"title": "WARNING", "const": 3},
                    {"title": "ERROR", "const": 4},
                    {"title": "FATAL", "const": 5}
                ]
            },
            "message": {"type": "string"},
            "name": {"type": "string"},
            "file": {"type": "string"},
            "line": {"type": "integer", "minimum": 0}
        }
    })
    .to_string()
}

/// The level of an event kind: what ended a flight or gave up is an
/// error; what the flight survived (a restart, a fault, an alarm), a
/// warning; the rest, information.
fn level(kind: &str) -> u8 {
    match kind {
        "failure" | "gave_up" => 4,
        "restart" | "restart_scheduled" | "stall" | "stream_missing" | "fault_injected"
        | "fault_skipped" | "alarm" | "degraded_mode" | "guard" | "rejoined" => 3,
        _ => 2,
    }
}

/// An `events.jsonl` line (number `no`) as (log time, `foxglove.Log`
/// JSON): its kind as the name, the whole line as the message, so that
/// nothing of it is lost. `None`: not an event (no kind or no time).
pub fn log_message(line: &str, no: u32) -> Option<(u64, String)> {
    let v: Value = serde_json::from_str(line).ok()?;
    let kind = v.get("event")?.as_str()?;
    let t_ns = v.get("t_ns")?.as_u64()?;
    let m = json!({
        "timestamp": {"sec": t_ns / 1_000_000_000, "nsec": t_ns % 1_000_000_000},
        "level": level(kind),
        "message": line.trim_end(),
        "name": kind,
        "file": "events.jsonl",
        "line": no,
    });
    Some((t_ns, m.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use hoverguard_schemas::{AltimeterSample, LoopStats, PlantTruth};

    #[test]
    fn a_schema_has_every_field_and_its_kind() {
        let (name, s) = schema_of::<AltimeterSample>();
        assert_eq!(name, "hoverguard.AltimeterSample");
        let s: Value = serde_json::from_str(&s).unwrap();
        let p = &s["properties"];
        assert_eq!(p["y_range"]["type"], json!(["number", "null"]));
        assert_eq!(p["shared"]["type"], "array");
        assert_eq!(p["shared"]["maxItems"], 3);
        assert_eq!(p["flags"]["type"], "integer");
        assert_eq!(p["header"]["properties"]["tick"]["type"], "integer");
        assert!(p.get("_pad").is_none(), "padding is no field");
    }

    #[test]
    fn a_sample_reads_back_bit_for_bit_and_nan_as_null() {
        let mut t = PlantTruth {
            z: 0.1 + 0.2,
            v: f64::NAN,
            thrust: 5e-5,
            ..Default::default()
        };
        t.header.tick = 42;
        let mut b = Vec::new();
        write_sample(&mut b, &t);
        let v: Value = serde_json::from_slice(&b).unwrap();
        assert_eq!(v["z"].as_f64().unwrap().to_bits(), (0.1f64 + 0.2).to_bits());
        assert_eq!(v["thrust"].as_f64().unwrap(), 5e-5);
        assert!(v["v"].is_null());
        assert_eq!(v["header"]["tick"], 42);
        let mut l = LoopStats::default();
        l.set_name("inner");
        let mut b = Vec::new();
        write_sample(&mut b, &l);
        let v: Value = serde_json::from_slice(&b).unwrap();
        assert_eq!(v["name"], "inner", "a loop's name is its text");
    }

    #[test]
    fn an_event_is_a_log_with_its_kind_time_and_whole_line() {
        let line = r#"{"event":"restart","t_ns":12000000001,"flight_s":2.0,"node":"outer"}"#;
        let (t, m) = log_message(line, 7).unwrap();
        assert_eq!(t, 12_000_000_001);
        let m: Value = serde_json::from_str(&m).unwrap();
        assert_eq!(m["timestamp"], json!({"sec": 12, "nsec": 1}));
        assert_eq!(
            (m["level"].as_u64(), m["name"].as_str()),
            (Some(3), Some("restart"))
        );
        assert_eq!(m["message"], line);
        assert_eq!(m["line"], 7);
        assert!(log_message("{\"no\": 1}", 1).is_none());
        assert!(log_message("cut {", 1).is_none());
    }
}
