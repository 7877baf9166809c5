//! What a flight of a case measured, read back from the files its run
//! wrote: `summary.json`, `trace.csv`, `events.jsonl`, the timing in the
//! summary, the seq logs under `seqs/`, and what is left of the run in
//! /dev/shm and the iceoryx2 root.

use super::case::Executor;
use anyhow::Result;
use hoverguard_services::ftc_control::Law;
use hoverguard_services::scenario::Scenario;
use serde::Serialize;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;

/// A fault's interval in the flight, as the figure shades it.
#[derive(Clone, Debug, Serialize)]
pub struct Interval {
    pub label: String,
    pub start_s: f64,
    pub end_s: f64,
}

/// One trace row, as much of it as the figure and the checks need.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Point {
    pub t: f64,
    pub z: f64,
    pub z_ref: f64,
    pub y_r: f64,
    pub y_v: f64,
    pub alarm: bool,
}

#[derive(Clone, Debug, Serialize)]
pub struct Measured {
    pub law: String,
    pub exit_code: Option<i32>,
    pub completed: bool,
    /// Why the flight did not complete, when it did not.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub outcome: Option<String>,
    pub z_min: f64,
    pub z_max: f64,
    pub max_deviation: f64,
    pub rmse: f64,
    pub bursts: u64,
    pub detection_rate: Option<f64>,
    pub detection_latency_max_s: Option<f64>,
    pub false_alarms_per_flight: f64,
    pub rejected_readings: u64,
    pub restarts: u64,
    pub restart_ms: Vec<f64>,
    pub corrupted: Option<u64>,
    pub corrupt_used: Option<u64>,
    pub deadline_miss_share: Option<f64>,
    pub shm_left: Vec<String>,
    /// Faults without a `fault_injected` event, failures without a recovery.
    pub unlogged: Vec<String>,
    pub faults: Vec<Interval>,
    /// Flight time of the first corrupt sample a consumer used [s].
    pub first_corrupt_used_s: Option<f64>,
    /// (flight time, label): restarts and degraded modes entered.
    pub marks: Vec<(f64, String)>,
    #[serde(skip)]
    pub trace: Vec<Point>,
    /// `events.jsonl`, as read.
    #[serde(skip)]
    pub events: Vec<Value>,
}

fn read_json(p: &Path) -> Option<Value> {
    serde_json::from_str(&std::fs::read_to_string(p).ok()?).ok()
}

fn trace_of(p: &Path) -> Vec<Point> {
    let Ok(f) = std::fs::File::open(p) else {
        return Vec::new();
    };
    hoverguard_services::sim::read_trace(std::io::BufReader::new(f))
        .iter()
        .map(|r| Point {
            t: r.t,
            z: r.z,
            z_ref: r.z_ref,
            y_r: r.y_r,
            y_v: r.y_v,
            alarm: r.fault != 0,
        })
        .collect()
}

fn events_of(p: &Path) -> Vec<Value> {
    std::fs::read_to_string(p)
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

/// The samples a seq log names: (incarnation, seq) → tick.
type SeqSet = BTreeMap<(u32, u64), u64>;

/// The `incarnation seq tick` lines of the seq logs whose name ends in
/// `suffix`, by stream.
fn seqs(dir: &Path, suffix: &str) -> Vec<(String, SeqSet)> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        let Some(stem) = name.strip_suffix(suffix) else {
            continue;
        };
        // `<stream>.corrupted`, or `<service>.<node>.<stream>.used`
        let stream = stem.rsplit('.').next().unwrap_or(stem).to_string();
        let set = std::fs::read_to_string(e.path())
            .unwrap_or_default()
            .lines()
            .filter_map(|l| {
                let mut w = l.split_whitespace().map(|x| x.parse::<u64>().ok());
                let (i, q, t) = (w.next()??, w.next()??, w.next()??);
                Some(((i as u32, q), t))
            })
            .collect();
        out.push((stream, set));
    }
    out
}

/// What of run `run` is left in /dev/shm and the iceoryx2 root.
fn shm_left(summary: &Value) -> Vec<String> {
    let mut left = Vec::new();
    if let Some(run) = summary["run"].as_str() {
        let prefix = hoverguard_runtime::space::shm_prefix(run);
        for e in std::fs::read_dir("/dev/shm")
            .into_iter()
            .flatten()
            .flatten()
        {
            let n = e.file_name().to_string_lossy().to_string();
            if n.starts_with(&prefix) {
                left.push(e.path().display().to_string());
            }
        }
    }
    if let Some(root) = summary["iceoryx2_root"].as_str() {
        if Path::new(root).exists() {
            left.push(root.to_string());
        }
    }
    left
}

/// The restarts' times [ms] and the figure's marks (deaths, rejoins,
/// degraded modes), from the event log.
fn restarts_and_marks(events: &[Value]) -> (Vec<f64>, Vec<(f64, String)>) {
    let mut restart_ms = Vec::new();
    let mut marks = Vec::new();
    for e in events {
        let t = e["flight_s"].as_f64().unwrap_or(0.0);
        match e["event"].as_str().unwrap_or("") {
            "rejoined" => {
                if let Some(ms) = e["restart_ms"].as_f64() {
                    restart_ms.push(ms);
                }
                marks.push((
                    t,
                    format!("{} rejoined", e["service"].as_str().unwrap_or("?")),
                ));
            }
            "failure" => marks.push((t, format!("{} died", e["service"].as_str().unwrap_or("?")))),
            "degraded_mode" if e["state"] == "entered" => {
                marks.push((t, e["mode"].as_str().unwrap_or("degraded").to_string()))
            }
            _ => {}
        }
    }
    (restart_ms, marks)
}

/// A completed launch's faults without their `fault_injected` event, and
/// failures without their recovery.
fn unlogged(s: &Scenario, events: &[Value]) -> Vec<String> {
    let mut unlogged = Vec::new();
    for (i, f) in s.faults.iter().enumerate() {
        let named = events.iter().any(|e| {
            e["event"] == "fault_injected" && e["fault"] == i && e.get("not_done").is_none()
        });
        // a fault that opens after the flight's end is never injected
        let starts = f.spec.intervals().first().map_or(0.0, |w| w[0]);
        if !named && starts <= s.duration_s {
            unlogged.push(format!(
                "faults.{i} ({}) has no fault_injected event",
                f.spec.kind()
            ));
        }
    }
    for (k, e) in events.iter().enumerate() {
        if e["event"] == "failure" {
            let svc = &e["service"];
            let recovered = events[k..]
                .iter()
                .any(|x| x["event"] == "rejoined" && x["service"] == *svc);
            if !recovered {
                unlogged.push(format!("the failure of {svc} has no recovery"));
            }
        }
    }
    unlogged
}

/// The corrupted samples, those a consumer used, and the first used one's
/// tick, from the seq logs in `dir`.
fn corrupt_counts(dir: &Path) -> (u64, u64, Option<u64>) {
    let mut first_used_corrupt: Option<u64> = None;
    let bad = seqs(dir, ".corrupted");
    let used = seqs(dir, ".used");
    let n: u64 = bad.iter().map(|(_, s)| s.len() as u64).sum();
    let mut hit = 0u64;
    for (stream, b) in &bad {
        for (_, u) in used.iter().filter(|(u, _)| u == stream) {
            for (_, t) in b.iter().filter(|(k, _)| u.contains_key(k)) {
                hit += 1;
                first_used_corrupt = Some(first_used_corrupt.map_or(*t, |x: u64| x.min(*t)));
            }
        }
    }
    (n, hit, first_used_corrupt)
}

/// Every fault's windows, labelled for the figure.
fn fault_intervals(s: &Scenario) -> Vec<Interval> {
    let mut faults = Vec::new();
    for f in &s.faults {
        for [a, b] in f.spec.intervals() {
            faults.push(Interval {
                label: format!("{} ({})", f.spec.kind(), f.target.name()),
                start_s: a,
                end_s: b,
            });
        }
    }
    faults
}

pub fn measure(
    executor: Executor,
    s: &Scenario,
    law: Law,
    run: &Path,
    exit_code: Option<i32>,
) -> Result<Measured> {
    let summary = read_json(&run.join("summary.json")).unwrap_or(Value::Null);
    let trace = trace_of(&run.join("trace.csv"));
    let flight = match executor {
        Executor::Launch => &summary["flight"],
        Executor::Sim => &summary,
    };
    let c = &flight["controllers"][law.name()];
    let det = &c["detection"];
    let last_t = s.last_tick() as f64 * s.tick_s();
    let full = trace.last().is_some_and(|p| (p.t - last_t).abs() < 1e-6)
        && trace.iter().all(|p| p.z.is_finite());
    let outcome = summary["outcome"].as_str().map(str::to_string);
    let completed = exit_code == Some(0) && full && outcome.is_none();
    let z = |f: fn(f64, f64) -> f64, init: f64| trace.iter().map(|p| p.z).fold(init, f);
    // a NaN height (a diverged flight) fails every bound on it
    let nan_z = trace.is_empty() || trace.iter().any(|p| !p.z.is_finite());
    let (from, to) = (s.metric.rmse_from_s, s.metric.rmse_to_s);
    let scored: Vec<&Point> = trace.iter().filter(|p| p.t >= from && p.t <= to).collect();
    let max_deviation = if nan_z || scored.is_empty() {
        f64::NAN
    } else {
        scored
            .iter()
            .map(|p| (p.z - p.z_ref).abs())
            .fold(0.0, f64::max)
    };
    let events = events_of(&run.join("events.jsonl"));
    let (restart_ms, marks) = restarts_and_marks(&events);
    let unlogged = if executor == Executor::Launch && completed {
        unlogged(s, &events)
    } else {
        Vec::new()
    };
    let restarts = summary["supervision"]["restarts"].as_u64().unwrap_or(0);
    let (corrupted, corrupt_used, first_used_corrupt) = if executor == Executor::Launch {
        let (n, hit, first) = corrupt_counts(&run.join("seqs"));
        (Some(n), Some(hit), first)
    } else {
        (None, None, None)
    };
    let deadline_miss_share = summary["timing"].as_array().and_then(|ts| {
        let (mut jobs, mut misses) = (0u64, 0u64);
        for t in ts {
            for l in t["loops"].as_array().into_iter().flatten() {
                jobs += l["jobs"].as_u64().unwrap_or(0);
                misses += l["deadline_misses"].as_u64().unwrap_or(0);
            }
        }
        (jobs > 0).then(|| misses as f64 / jobs as f64)
    });
    let faults = fault_intervals(s);
    Ok(Measured {
        law: law.name().to_string(),
        exit_code,
        completed,
        outcome,
        z_min: if nan_z {
            f64::NAN
        } else {
            z(f64::min, f64::INFINITY)
        },
        z_max: if nan_z {
            f64::NAN
        } else {
            z(f64::max, f64::NEG_INFINITY)
        },
        max_deviation,
        rmse: c["rmse"]["mean"].as_f64().unwrap_or(f64::NAN),
        bursts: det["bursts"].as_u64().unwrap_or(0),
        detection_rate: det["detection_rate"].as_f64(),
        detection_latency_max_s: det["latency_s"]["max"].as_f64(),
        false_alarms_per_flight: det["false_alarm_episodes_per_flight"]
            .as_f64()
            .unwrap_or(f64::NAN),
        rejected_readings: det["rejected_readings_total"].as_u64().unwrap_or(0),
        restarts,
        restart_ms,
        corrupted,
        corrupt_used,
        deadline_miss_share,
        shm_left: if executor == Executor::Launch {
            shm_left(&summary)
        } else {
            Vec::new()
        },
        unlogged,
        first_corrupt_used_s: first_used_corrupt.map(|t| t as f64 * s.tick_s()),
        faults,
        marks,
        trace,
        events,
    })
}
