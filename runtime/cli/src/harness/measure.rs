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
    /// What consumers acted on that they must not, by kind (a launch's).
    pub acted_on: Option<ActedOn>,
    /// Flight time of the first such sample [s].
    pub first_acted_on_s: Option<f64>,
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

/// One line of a seq log: the sample's (incarnation, seq), its tick, and
/// for a take, whether the step used a flagged reading of it and the
/// consumer's incarnation.
#[derive(Clone, Copy)]
struct Line {
    sample: (u32, u64),
    tick: u64,
    flagged: bool,
    own: u32,
}

/// The lines of the seq logs whose name ends in `suffix`, by stream:
/// `<stream>.corrupted`, `<stream>.stale`, `<service>.<node>.<stream>.used`.
fn seqs(dir: &Path, suffix: &str) -> Vec<(String, Vec<Line>)> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        let Some(stem) = name.strip_suffix(suffix) else {
            continue;
        };
        let stream = stem.rsplit('.').next().unwrap_or(stem).to_string();
        let lines = std::fs::read_to_string(e.path())
            .unwrap_or_default()
            .lines()
            .filter_map(|l| {
                let w: Vec<u64> = l
                    .split_whitespace()
                    .filter_map(|x| x.parse().ok())
                    .collect();
                Some(Line {
                    sample: (*w.first()? as u32, *w.get(1)?),
                    tick: *w.get(2)?,
                    flagged: w.get(3).is_some_and(|&f| f != 0),
                    own: w.get(4).map_or(0, |&x| x as u32),
                })
            })
            .collect();
        out.push((stream, lines));
    }
    out
}

/// What consumers acted on that no policy lets them, by (stream, seq), from
/// the seq logs in `dir` (`docs/harness.md`, "Acted on").
#[derive(Clone, Debug, Default, Serialize)]
pub struct ActedOn {
    /// Samples corrupted by the injector.
    pub corrupted: u64,
    /// Per kind: corrupt, stale (sent as an older tick), duplicate (one
    /// sample taken twice by one consumer incarnation), flagged (a reading
    /// its producer flagged invalid, used).
    pub by_kind: BTreeMap<&'static str, u64>,
    /// The tick of the first such sample.
    pub first_tick: Option<u64>,
    /// Every take, by stream: tick → the samples taken at it.
    #[serde(skip)]
    pub takes: BTreeMap<String, BTreeMap<u64, Vec<(u32, u64)>>>,
}

impl ActedOn {
    pub fn total(&self) -> u64 {
        self.by_kind.values().sum()
    }

    fn hit(&mut self, kind: &'static str, tick: u64) {
        *self.by_kind.entry(kind).or_default() += 1;
        self.first_tick = Some(self.first_tick.map_or(tick, |x| x.min(tick)));
    }

    fn read(dir: &Path) -> Self {
        let mut a = ActedOn::default();
        for k in ["corrupt", "stale", "duplicate", "flagged"] {
            a.by_kind.insert(k, 0);
        }
        let used = seqs(dir, ".used");
        for (kind, suffix) in [("corrupt", ".corrupted"), ("stale", ".stale")] {
            for (stream, bad) in seqs(dir, suffix) {
                if kind == "corrupt" {
                    a.corrupted += bad.len() as u64;
                }
                let bad: std::collections::BTreeSet<(u32, u64)> =
                    bad.iter().map(|l| l.sample).collect();
                for (_, takes) in used.iter().filter(|(u, _)| *u == stream) {
                    for l in takes.iter().filter(|l| bad.contains(&l.sample)) {
                        a.hit(kind, l.tick);
                    }
                }
            }
        }
        for (stream, takes) in &used {
            let by_tick = a.takes.entry(stream.clone()).or_default();
            for l in takes {
                by_tick.entry(l.tick).or_default().push(l.sample);
            }
            let mut seen = std::collections::BTreeSet::new();
            for l in takes {
                if !seen.insert((l.own, l.sample)) {
                    a.hit("duplicate", l.tick);
                }
                if l.flagged {
                    a.hit("flagged", l.tick);
                }
            }
        }
        a
    }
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
    let acted_on = (executor == Executor::Launch).then(|| ActedOn::read(&run.join("seqs")));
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
        corrupted: acted_on.as_ref().map(|a| a.corrupted),
        corrupt_used: acted_on.as_ref().map(|a| a.by_kind["corrupt"]),
        deadline_miss_share,
        shm_left: if executor == Executor::Launch {
            shm_left(&summary)
        } else {
            Vec::new()
        },
        unlogged,
        first_acted_on_s: acted_on
            .as_ref()
            .and_then(|a| a.first_tick)
            .map(|t| t as f64 * s.tick_s()),
        acted_on,
        faults,
        marks,
        trace,
        events,
    })
}

#[cfg(test)]
mod tests {
    use super::ActedOn;

    /// Each kind of sample no policy lets a consumer act on is counted by
    /// (stream, seq), and a restarted consumer's second take is no duplicate.
    #[test]
    fn what_consumers_acted_on_is_counted_by_stream_and_seq() {
        let dir = std::env::temp_dir().join(format!("hg-acted-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let w = |f: &str, t: &str| std::fs::write(dir.join(f), t).unwrap();
        // producer logs: thrust seq 5 corrupted, v_ref seq 8 sent stale
        w("thrust.corrupted", "0 5 5\n0 6 6\n");
        w("v_ref.stale", "0 8 7\n");
        // plant took thrust 4, 5 (corrupt: acted on), 7
        w(
            "plant.plant.thrust.used",
            "0 4 4 0 0\n0 5 5 0 0\n0 7 7 0 0\n",
        );
        // inner took v_ref 7, the stale 8, then 9 twice in one incarnation
        w(
            "ftc_control.inner.v_ref.used",
            "0 7 7 0 0\n0 8 7 0 0\n0 9 9 0 0\n0 9 9 0 0\n",
        );
        // the detector used a flagged altimeter sample at tick 12; after its
        // restart (incarnation 1) it took sample 13 again: no duplicate
        w(
            "fault_detection.detector.altimeter.used",
            "0 12 12 1 0\n0 13 13 0 0\n0 13 13 0 1\n",
        );
        let a = ActedOn::read(&dir);
        assert_eq!(a.corrupted, 2);
        assert_eq!(a.by_kind["corrupt"], 1);
        assert_eq!(a.by_kind["stale"], 1);
        assert_eq!(a.by_kind["duplicate"], 1);
        assert_eq!(a.by_kind["flagged"], 1);
        assert_eq!(a.total(), 4);
        assert_eq!(a.first_tick, Some(5));
        // a clean flight's logs: nothing
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        w("thrust.corrupted", "");
        w("plant.plant.thrust.used", "0 1 1 0 0\n0 2 2 0 0\n");
        assert_eq!(ActedOn::read(&dir).total(), 0);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
