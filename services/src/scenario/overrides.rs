//! `--set key=value`: overrides of any scenario field by its dotted path.

use super::Scenario;
use crate::check::ScenarioError;
use serde::Deserialize;

/// Fields that may be unset (absent from the TOML), and so set by `--set`.
const OPTIONAL_FIELDS: &[&str] = &[
    "timing.cpu",
    "timing.trigger",
    "timing.semantics",
    "timing.spin_us",
    "sensors.max_range",
];

/// Tables keyed by loop name, whose entries `--set` may add.
const LOOP_MAPS: &[&str] = &[
    "timing.phase_us",
    "timing.priority",
    "timing.cpu_of",
    "timing.on_overrun",
];

impl Scenario {
    /// Applies `key=value` overrides, unchecked (`Scenario::with_sets`,
    /// in `crate::flight`, checks the result).
    pub fn apply_sets(self, sets: &[String]) -> Result<Self, ScenarioError> {
        let mut root = toml::Value::try_from(&self).expect("a scenario always serialises");
        // a default table is left out of the text, but is there to set
        if let toml::Value::Table(t) = &mut root {
            t.entry("mavlink").or_insert_with(|| {
                toml::Value::try_from(&self.mavlink).expect("a table always serialises")
            });
        }
        for kv in sets {
            let (key, raw) = kv.split_once('=').ok_or_else(|| ScenarioError::Set {
                key: kv.clone(),
                problem: "expected key=value".into(),
            })?;
            // the old phase paths keep working
            let moved = super::moved_phase(key.trim());
            let key = moved.as_deref().unwrap_or(key.trim());
            let set_err = |problem: String| ScenarioError::Set {
                key: key.to_string(),
                problem,
            };
            let mut slot = &mut root;
            let mut path = String::new();
            for part in key.split('.') {
                let here = if path.is_empty() {
                    "the scenario".to_string()
                } else {
                    format!("`{path}`")
                };
                // an optional field that is unset has no entry yet
                if let toml::Value::Table(t) = &mut *slot {
                    // a fault's `target` and `probability` may be absent
                    let fault_optional = path
                        .strip_prefix("faults.")
                        .is_some_and(|i| i.parse::<usize>().is_ok())
                        && ["target", "probability"].contains(&part);
                    let optional = OPTIONAL_FIELDS.contains(&key)
                        || fault_optional
                        || (LOOP_MAPS.contains(&path.as_str())
                            && key
                                .strip_prefix(path.as_str())
                                .is_some_and(|r| r.starts_with('.')));
                    if !t.contains_key(part) && optional {
                        t.insert(part.to_string(), parse_set_value(raw.trim()));
                    }
                    let here_path = if path.is_empty() {
                        part.to_string()
                    } else {
                        format!("{path}.{part}")
                    };
                    if !t.contains_key(part) && LOOP_MAPS.contains(&here_path.as_str()) {
                        t.insert(part.to_string(), toml::Value::Table(Default::default()));
                    }
                }
                slot = match slot {
                    toml::Value::Table(t) => {
                        let fields: Vec<String> = t.keys().cloned().collect();
                        t.get_mut(part).ok_or_else(|| {
                            set_err(format!(
                                "{here} has no field `{part}` (fields: {})",
                                fields.join(", ")
                            ))
                        })?
                    }
                    toml::Value::Array(a) => {
                        let n = a.len();
                        let i: usize = part.parse().map_err(|_| {
                            set_err(format!("{here} is a list; `{part}` is not an index"))
                        })?;
                        a.get_mut(i).ok_or_else(|| {
                            set_err(format!("{here} has {n} entries; index {i} is out of range"))
                        })?
                    }
                    _ => return Err(set_err(format!("{here} is a value, not a table"))),
                };
                if !path.is_empty() {
                    path.push('.');
                }
                path.push_str(part);
            }
            let new = parse_set_value(raw.trim());
            let fits = matches!(
                (&*slot, &new),
                (
                    toml::Value::Float(_),
                    toml::Value::Float(_) | toml::Value::Integer(_)
                ) | (toml::Value::Integer(_), toml::Value::Integer(_))
                    | (toml::Value::String(_), toml::Value::String(_))
                    | (toml::Value::Boolean(_), toml::Value::Boolean(_))
                    | (toml::Value::Array(_), toml::Value::Array(_))
            );
            if !fits {
                return Err(set_err(format!(
                    "expected {}, got {} `{}`",
                    type_name(slot),
                    type_name(&new),
                    raw.trim()
                )));
            }
            *slot = match (&*slot, new) {
                (toml::Value::Float(_), toml::Value::Integer(i)) => toml::Value::Float(i as f64),
                (_, v) => v,
            };
        }
        root.try_into()
            .map_err(|e: toml::de::Error| ScenarioError::Set {
                key: sets.join(" "),
                problem: e.to_string().trim_end().to_string(),
            })
    }
}

fn parse_set_value(raw: &str) -> toml::Value {
    #[derive(Deserialize)]
    struct W {
        v: toml::Value,
    }
    match toml::from_str::<W>(&format!("v = {raw}")) {
        Ok(w) => w.v,
        Err(_) => toml::Value::String(raw.to_string()),
    }
}

fn type_name(v: &toml::Value) -> &'static str {
    match v {
        toml::Value::String(_) => "a string",
        toml::Value::Integer(_) => "an integer",
        toml::Value::Float(_) => "a number",
        toml::Value::Boolean(_) => "a boolean",
        toml::Value::Datetime(_) => "a date",
        toml::Value::Array(_) => "a list",
        toml::Value::Table(_) => "a table",
    }
}
