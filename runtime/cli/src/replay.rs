//! `runtime replay DIR`: a launched flight flown again in lockstep from its
//! record (`records/`, written by the services as they flew), and every
//! sample the services published (the keeper's `spool/`) compared with the
//! lockstep run's of the same tick. Exit 0 when identical, 1 on a
//! divergence (the first, by tick), 2 when DIR cannot be replayed.

use crate::args::Usage;
use anyhow::{Context, Result};
use hoverguard_runtime::record::{Record, LAUNCHER};
use hoverguard_runtime::spool::SpoolReader;
use hoverguard_schemas::{
    AltimeterSample, FaultStatusSample, ImuSample, PlantTruth, Sample, ThrustCommand,
    VelocityReference, VisionPose,
};
use hoverguard_services::flight::graph_of;
use hoverguard_services::ftc_control::Law;
use hoverguard_services::rng::RngKind;
use hoverguard_services::scenario::Scenario;
use hoverguard_services::sim::replay::Replay;
use hoverguard_services::sim::Flight;
use serde_json::{json, Value};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(clap::Args, Debug)]
pub struct ReplayArgs {
    /// A launch's `--out` folder.
    pub dir: PathBuf,
    /// Fly the lockstep run alone, as `runtime sim` does, without the
    /// record: what the record changes.
    #[arg(long)]
    pub ignore_record: bool,
    /// A counterfactual: the recorded world (faults, noises, holds,
    /// restarts) flown closed loop with this law instead.
    #[arg(long, value_enum)]
    pub controller: Option<Law>,
    /// A counterfactual: a key of the laws or the detector changed
    /// (`outer.`, `inner.`, `detector.`), e.g. --set outer.kp1=0.8; repeatable.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// Open loop: the recorded world's samples (truth, altimeter, pose)
    /// fed to the flight computer's nodes in place of the lockstep's, and
    /// only its outputs (fault_status, v_ref, thrust) compared.
    #[arg(long, conflicts_with = "ignore_record")]
    pub open_loop: bool,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
}

/// The tables a counterfactual may change: the flight computer's, not the
/// world's (plant, sensors, faults, timing).
const COUNTERFACTUAL: [&str; 3] = ["outer.", "inner.", "detector."];

/// A counterfactual's scenario: `sets` on the laws' and detector's keys.
fn counterfactual(s: Scenario, sets: &[String]) -> Result<Scenario> {
    for kv in sets {
        let key = kv.split_once('=').map_or(kv.as_str(), |p| p.0).trim();
        if !COUNTERFACTUAL.iter().any(|p| key.starts_with(p)) {
            return Err(Usage(format!(
                "--set {kv}: `{key}` changes the recorded world; a replay may change only the laws' and the detector's keys (outer., inner., detector.)"
            ))
            .into());
        }
    }
    s.apply_sets(sets)
        .map_err(|e| Usage(format!("--set: {e}")).into())
}

/// The first sample unlike the lockstep's.
#[derive(Clone, Debug)]
struct Divergence {
    tick: u64,
    stream: &'static str,
    field: String,
    recorded: String,
    replayed: String,
}

/// What a launch's folder gives a replay.
struct Flown {
    summary: Value,
    scenario: Scenario,
    law: Law,
    seed: u64,
    rng: RngKind,
    version: u32,
    records: Vec<Record>,
    /// The records' files together [bytes].
    record_bytes: u64,
}

pub fn run(a: &ReplayArgs) -> Result<ExitCode> {
    let f = load(&a.dir)?;
    let what_if = a.controller.is_some() || !a.sets.is_empty();
    let scenario = counterfactual(f.scenario.clone(), &a.sets)?;
    let law = a.controller.unwrap_or(f.law);
    let graph = graph_of(&scenario);
    let mut replay = if a.ignore_record {
        Replay::default()
    } else {
        Replay::of(&f.records, &graph).map_err(|e| Usage(format!("{}: {e}", a.dir.display())))?
    };
    replay.own_state = what_if;
    if a.open_loop {
        feed::<PlantTruth>(&a.dir, f.version, &mut replay)?;
        feed::<AltimeterSample>(&a.dir, f.version, &mut replay)?;
        feed::<VisionPose>(&a.dir, f.version, &mut replay)?;
    }
    let (holds, restarts) = replay.counts();
    let datagrams = replay.datagrams();
    let (let_overruns, skipped) = (replay.overruns, replay.skips());
    let jobs = [(law, f.seed)];
    let counter = what_if && !a.open_loop;
    let mut flight = Flight::fed(
        &graph,
        &scenario,
        &jobs,
        f.rng,
        counter,
        (replay, a.ignore_record),
    )
    .context("cannot build the lockstep flight")?;
    flight.run(0, flight.last_tick());
    let (results, r) = flight.finish_replay();
    let r = r.expect("a replay");
    let (first, compared) = compare(&a.dir, f.version, &r, a.open_loop)?;
    let first = first_of(first, &r);
    let mut report = json!({
        "dir": a.dir.display().to_string(),
        "record": !a.ignore_record,
        "open_loop": a.open_loop,
        "holds": holds,
        "restarts": restarts,
        "datagrams": datagrams,
        "let_overruns": let_overruns,
        "skipped_releases": skipped,
        "samples_compared": compared,
        "record_bytes": f.record_bytes,
        "record_bytes_per_flight_s": f.record_bytes as f64 / scenario.duration_s,
        "identical": first.is_none(),
        "first_divergence": first.as_ref().map(|d| json!({
            "tick": d.tick, "stream": d.stream, "field": d.field,
            "recorded": d.recorded, "replayed": d.replayed,
        })),
    });
    // the open loop's world is no flight (its plant's inputs came from a
    // flight computer that saw the recorded world): no score to set beside
    if counter {
        report["counterfactual"] = side_by_side(&f.summary, f.law, law, &a.sets, &results[0]);
        let fig = both_traces(&a.dir, (f.law, law), &results[0], scenario.detector.j_th)?;
        report["counterfactual"]["figures"] = fig.display().to_string().into();
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_report(&report, &first);
    }
    // a counterfactual is meant to differ: its report is the answer
    Ok(ExitCode::from(if first.is_none() || what_if {
        0
    } else {
        1
    }))
}

/// Figures 7 and 8 of the recorded flight (its `trace.csv`) beside the
/// counterfactual's, and the counterfactual's `trace.csv`, in
/// `dir/counterfactual/` (the launch's own files stay as they are): the
/// folder.
fn both_traces(
    dir: &Path,
    (was, law): (Law, Law),
    r: &hoverguard_services::sim::FlightResult,
    j_th: f64,
) -> Result<PathBuf> {
    let t = dir.join("trace.csv");
    let file = std::fs::File::open(&t).map_err(|e| usage(dir, format!("trace.csv: {e}")))?;
    let recorded = hoverguard_services::sim::read_trace(file);
    let replayed = r.trace.as_deref().unwrap_or_default();
    let out = dir.join("counterfactual");
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let names = (
        format!("{} (recorded)", was.name()),
        format!("{} (replayed)", law.name()),
    );
    crate::plots::paper::write_figures(&out, &[(&names.0, &recorded), (&names.1, replayed)], j_th)?;
    let t = out.join("trace.csv");
    let bytes = hoverguard_services::sim::trace_bytes(replayed)?;
    hoverguard_runtime::files::write_atomic(&t, &bytes)
        .with_context(|| format!("cannot write {}", t.display()))?;
    Ok(out)
}

/// The recorded flight's RMSE, detections and alarms (its `summary.json`)
/// beside the counterfactual's.
fn side_by_side(
    summary: &Value,
    was: Law,
    law: Law,
    sets: &[String],
    r: &hoverguard_services::sim::FlightResult,
) -> Value {
    let name = |l: Law| {
        serde_json::to_value(l)
            .ok()
            .and_then(|v| v.as_str().map(String::from))
    };
    let rec = &summary["flight"]["controllers"][name(was).unwrap_or_default()];
    let d = &r.detection;
    json!({
        "law": name(law),
        "sets": sets,
        "recorded": {
            "law": name(was),
            "rmse": rec["rmse"]["mean"],
            "detected": rec["detection"]["detected"],
            "bursts": rec["detection"]["bursts"],
            "alarm_episodes": rec["detection"]["alarm_episodes_per_flight"],
        },
        "replayed": {
            "law": name(law),
            "rmse": r.rmse,
            "detected": d.latency_s.iter().filter(|x| x.is_some()).count(),
            "bursts": d.bursts,
            "alarm_episodes": d.alarm_episodes,
        },
    })
}

fn print_report(r: &Value, first: &Option<Divergence>) {
    if let Some(c) = r.get("counterfactual") {
        let (a, b) = (&c["recorded"], &c["replayed"]);
        println!(
            "{:<16}{:>14}{:>14}",
            "",
            a["law"].as_str().unwrap_or("?"),
            b["law"].as_str().unwrap_or("?")
        );
        println!(
            "{:<16}{:>14.5}{:>14.5}",
            "RMSE [m]",
            a["rmse"].as_f64().unwrap_or(f64::NAN),
            b["rmse"].as_f64().unwrap_or(f64::NAN)
        );
        for (k, label) in [
            ("detected", "bursts detected"),
            ("alarm_episodes", "alarm episodes"),
        ] {
            println!(
                "{:<16}{:>14}{:>14}",
                label,
                a[k].to_string(),
                b[k].to_string()
            );
        }
        if let Some(f) = c["figures"].as_str() {
            println!("both traces: {f}/fig7_detection.png, {f}/fig8_control.png");
        }
    }
    let what = if r["record"] == true {
        format!(
            "{} holds, {} restarts and {} outside datagrams replayed, {} LET overruns, {} releases skipped; records {} B, {:.0} B a flight-second",
            r["holds"],
            r["restarts"],
            r["datagrams"],
            r["let_overruns"],
            r["skipped_releases"],
            r["record_bytes"],
            r["record_bytes_per_flight_s"].as_f64().unwrap_or(f64::NAN)
        )
    } else {
        "without the record".to_string()
    };
    match first {
        None => println!(
            "identical: {} samples of {} streams, each the lockstep run's ({what})",
            r["samples_compared"],
            if r["open_loop"] == true {
                "the flight computer's 3"
            } else {
                "6"
            }
        ),
        Some(d) => println!(
            "diverged at tick {}: {} {}: recorded {}, replayed {} ({what})",
            d.tick, d.stream, d.field, d.recorded, d.replayed
        ),
    }
}

/// A restored snapshot unlike the lockstep's state is a divergence too, at
/// its resume tick.
fn first_of(first: Option<Divergence>, r: &Replay) -> Option<Divergence> {
    let m = r
        .mismatched
        .iter()
        .min_by_key(|m| m.resume)
        .map(|m| Divergence {
            tick: m.resume,
            stream: "state",
            field: m.node.to_string(),
            recorded: format!("the snapshot restored at release {}", m.first),
            replayed: "another state".into(),
        });
    match (first, m) {
        (Some(a), Some(b)) => Some(if b.tick < a.tick { b } else { a }),
        (a, b) => a.or(b),
    }
}

fn usage(dir: &Path, what: impl std::fmt::Display) -> anyhow::Error {
    Usage(format!("{}: {what}", dir.display())).into()
}

fn load(dir: &Path) -> Result<Flown> {
    let summary: Value = std::fs::read_to_string(dir.join("summary.json"))
        .map_err(|e| {
            usage(
                dir,
                format!("no summary.json ({e}): not a finished launch's --out"),
            )
        })
        .and_then(|t| {
            serde_json::from_str(&t).map_err(|e| usage(dir, format!("summary.json: {e}")))
        })?;
    let field = |k: &str| -> Result<Value> {
        summary
            .get(k)
            .cloned()
            .ok_or_else(|| usage(dir, format!("summary.json has no `{k}`")))
    };
    let law: Law = serde_json::from_value(field("controller")?)
        .map_err(|e| usage(dir, format!("summary.json `controller`: {e}")))?;
    let rng: RngKind = serde_json::from_value(field("rng")?)
        .map_err(|e| usage(dir, format!("summary.json `rng`: {e}")))?;
    let seed = field("seed")?
        .as_u64()
        .ok_or_else(|| usage(dir, "summary.json `seed`: not a whole number"))?;
    let version = field("schema_version")?
        .as_u64()
        .ok_or_else(|| usage(dir, "summary.json `schema_version`: not a whole number"))?
        as u32;
    let path = dir.join("scenario.toml");
    let scenario = Scenario::load(&path.display().to_string())
        .map_err(|e| usage(dir, format!("scenario.toml: {e}")))?;
    let records = records(dir)?;
    let record_bytes = std::fs::read_dir(dir.join("records"))
        .map(|d| {
            d.flatten()
                .filter_map(|e| e.metadata().ok())
                .map(|m| m.len())
                .sum()
        })
        .unwrap_or(0);
    Ok(Flown {
        summary,
        scenario,
        law,
        seed,
        rng,
        version,
        records,
        record_bytes,
    })
}

/// Every record of `dir`, each checked whole: an incarnation that did not
/// close its record must have died (a `failure` event names it).
pub(crate) fn records(dir: &Path) -> Result<Vec<Record>> {
    let rdir = dir.join("records");
    let entries = std::fs::read_dir(&rdir).map_err(|e| {
        usage(
            dir,
            format!("records/: {e} (a flight launched before hoverguard recorded its flights?)"),
        )
    })?;
    let (died, ran) = lives(dir)?;
    let mut out = Vec::new();
    for e in entries {
        let p = e
            .with_context(|| format!("cannot list {}", rdir.display()))?
            .path();
        let r = Record::read(&p).map_err(|e| usage(dir, e))?;
        match r.end {
            Some(0) => {}
            Some(n) => return Err(usage(dir, format!("{}: {n} entries were lost in flight", p.display()))),
            None if died.contains(&(r.service.clone(), r.incarnation)) => {}
            // a launcher that died or detached: the faults it injected till then
            None if r.service == LAUNCHER => {}
            None => {
                return Err(usage(
                    dir,
                    format!(
                        "{}: cut short (no end entry), and the flight's events name no death of {} incarnation {}",
                        p.display(),
                        r.service,
                        r.incarnation
                    ),
                ))
            }
        }
        out.push(r);
    }
    let have: BTreeSet<(String, u32)> = out
        .iter()
        .map(|r| (r.service.clone(), r.incarnation))
        .collect();
    if let Some((svc, inc)) = ran.difference(&have).next() {
        return Err(usage(
            dir,
            format!("records/{svc}.{inc}: missing (the events name its process)"),
        ));
    }
    if out.is_empty() {
        return Err(usage(dir, "records/: empty"));
    }
    out.sort_by(|a, b| (&a.service, a.incarnation).cmp(&(&b.service, b.incarnation)));
    Ok(out)
}

/// Processes of a flight, as (service, incarnation).
type Processes = BTreeSet<(String, u32)>;

/// From `events.jsonl`: every process that died, and every one that ran
/// (each service's first, and each restart's).
fn lives(dir: &Path) -> Result<(Processes, Processes)> {
    let text = std::fs::read_to_string(dir.join("events.jsonl"))
        .map_err(|e| usage(dir, format!("events.jsonl: {e}")))?;
    let events: Vec<Value> = text
        .lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .collect();
    let named = |kind: &str| -> Processes {
        events
            .iter()
            .filter(|e| e["event"] == kind)
            .filter_map(|e| {
                Some((
                    e["service"].as_str()?.to_string(),
                    e["incarnation"].as_u64()? as u32,
                ))
            })
            .collect()
    };
    let mut ran = named("restart");
    for e in events.iter().filter(|e| e["event"] == "launch") {
        if let Some(p) = e["pids"].as_object() {
            ran.extend(p.keys().map(|s| (s.clone(), 0)));
        }
    }
    Ok((named("failure"), ran))
}

/// Compares every spooled sample of the seven control streams with the
/// lockstep's: the first divergence, by tick, and how many were compared.
fn compare(
    dir: &Path,
    version: u32,
    r: &Replay,
    open_loop: bool,
) -> Result<(Option<Divergence>, u64)> {
    let mut first: Option<Divergence> = None;
    let mut n = 0;
    if !open_loop {
        stream::<PlantTruth>(dir, version, r, &mut first, &mut n)?;
        stream::<AltimeterSample>(dir, version, r, &mut first, &mut n)?;
        stream::<ImuSample>(dir, version, r, &mut first, &mut n)?;
        stream::<VisionPose>(dir, version, r, &mut first, &mut n)?;
    }
    stream::<FaultStatusSample>(dir, version, r, &mut first, &mut n)?;
    stream::<VelocityReference>(dir, version, r, &mut first, &mut n)?;
    stream::<ThrustCommand>(dir, version, r, &mut first, &mut n)?;
    Ok((first, n))
}

const HEADER: usize = std::mem::size_of::<hoverguard_schemas::Header>();

/// Stream `T`'s spooled samples in force (the stale ones skipped): what
/// its consumers could take.
fn in_force<T: Sample>(dir: &Path, version: u32) -> Result<Vec<T>> {
    let mut v: Vec<T> = Vec::new();
    SpoolReader::<T>::new(dir, version)
        .drain(&mut v)
        .map_err(|e| usage(dir, e))?;
    // a stale sample is refused by every consumer: no sample of the flight
    let mut current = None;
    v.retain(|s| {
        let h = s.header();
        let fresh = !hoverguard_runtime::transport::is_stale(current, h);
        if fresh {
            current = Some((h.tick, h.incarnation));
        }
        fresh
    });
    Ok(v)
}

/// The open loop's input: stream `T` as the flight recorded it.
fn feed<T: Sample>(dir: &Path, version: u32, r: &mut Replay) -> Result<()> {
    let v = in_force::<T>(dir, version)?;
    r.feed(
        T::NAME,
        v.iter()
            .map(|s| (s.header().tick, bytemuck::bytes_of(s).to_vec())),
    );
    Ok(())
}

fn stream<T: Sample + std::fmt::Debug>(
    dir: &Path,
    version: u32,
    r: &Replay,
    first: &mut Option<Divergence>,
    n: &mut u64,
) -> Result<()> {
    for s in &in_force::<T>(dir, version)? {
        let tick = s.header().tick;
        if first.as_ref().is_some_and(|d| d.tick <= tick) {
            continue;
        }
        *n += 1;
        let d = match r.sample(T::NAME, tick) {
            None => Some(Divergence {
                tick,
                stream: T::NAME,
                field: "sample".into(),
                recorded: "published".into(),
                replayed: "none".into(),
            }),
            Some(b) => {
                let w: T = bytemuck::pod_read_unaligned(b);
                let (x, y) = (bytemuck::bytes_of(s), bytemuck::bytes_of(&w));
                (x[HEADER..] != y[HEADER..]).then(|| field_diff(tick, s, &w))
            }
        };
        if d.is_some() {
            *first = d;
        }
    }
    Ok(())
}

/// The first field whose value differs, read off both samples' `Debug`
/// (headers aside).
fn field_diff<T: Sample + std::fmt::Debug>(tick: u64, a: &T, b: &T) -> Divergence {
    let (mut a, mut b) = (*a, *b);
    *a.header_mut() = Default::default();
    *b.header_mut() = Default::default();
    let (fa, fb) = (format!("{a:?}"), format!("{b:?}"));
    let split = |s: &str| -> Vec<String> {
        s.split([',', '{', '}'])
            .map(|x| x.trim().to_string())
            .filter(|x| x.contains(": "))
            .collect()
    };
    let (ta, tb) = (split(&fa), split(&fb));
    let (field, recorded, replayed) = ta
        .iter()
        .zip(&tb)
        .find(|(x, y)| x != y)
        .map(|(x, y)| {
            let (k, va) = x.split_once(": ").unwrap_or(("?", x));
            let vb = y.split_once(": ").map_or(y.as_str(), |p| p.1);
            (k.to_string(), va.to_string(), vb.to_string())
        })
        .unwrap_or(("bytes".into(), fa.clone(), fb.clone()));
    Divergence {
        tick,
        stream: T::NAME,
        field,
        recorded,
        replayed,
    }
}
