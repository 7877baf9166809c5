//! `runtime chaos`: one long flight in which faults of every kind and level
//! arrive at random from the seed, as Jepsen's nemeses do. A failing flight
//! is shrunk to a small subset of its faults that still fails, and written
//! out as an `inject` case that replays it.

use super::case::Executor;
use super::measure::{self, Measured};
use super::nemesis::count;
pub use super::nemesis::schedule;
use crate::args::Usage;
use anyhow::{Context, Result};
use hoverguard_services::faults::{Fault, FaultSpec, GarbageValues, SensorFault, Target};
use hoverguard_services::ftc_control::Law;
use hoverguard_services::scenario::Scenario;
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

pub struct ChaosArgs {
    pub seed: u64,
    pub duration_s: f64,
    /// Mean faults per second.
    pub rate: f64,
    pub out: PathBuf,
    /// Test only: fly with the checks that reject bad data switched off, so
    /// that a chaos flight fails and shrinking has something to shrink.
    pub break_mitigation: bool,
    pub json: bool,
}

/// The settings of every chaos flight on top of bebop-hover: a hover from
/// the start, `hold`, and a range sensor with a maximum range. (The plant,
/// the vehicle's physics, runs on the other CPU, as the graph places it.)
const BASE_SETS: &[&str] = &[
    "plant.z0=0.5",
    "plant.thrust0=4.905",
    "timing.on_timeout=hold",
    "sensors.max_range=3.0",
    "metric.rmse_from_s=2.0",
];

/// What `--break-mitigation` switches off.
const BROKEN: &[&str] = &[
    "mitigation.verify_checksum=false",
    "mitigation.reject_invalid=false",
];

#[derive(Clone, Debug, Serialize)]
pub struct ChaosReport {
    pub seed: u64,
    pub duration_s: f64,
    pub rate: f64,
    pub broken_mitigation: bool,
    pub faults_scheduled: usize,
    pub faults_injected: BTreeMap<String, u64>,
    pub faults_injected_total: u64,
    pub failures: u64,
    pub recoveries: u64,
    pub alarms_raised: u64,
    pub ground_contacts: u64,
    pub worst_z: f64,
    pub unrecovered_services: Vec<String>,
    /// Corrupt, stale, duplicated and flagged samples a consumer acted on.
    pub bad_samples_acted_on: u64,
    /// The same, by kind.
    pub bad_samples_by_kind: BTreeMap<String, u64>,
    /// Wrong but valid altimeter samples (bursts, step, ramp, drift, stuck,
    /// wrong, random garbage) taken past their fault's detection plus the
    /// grace with no alarm in force, by fault kind: measured, not judged
    /// (the paper's detector lowers its alarm inside a sustained fault).
    pub wrong_readings_after_detection: BTreeMap<String, u64>,
    pub leaked_files: Vec<String>,
    pub completed: bool,
    pub passed: bool,
    /// When it failed: the shrunk case (its fields in the report's object).
    #[serde(flatten, skip_serializing_if = "Option::is_none")]
    pub shrunk: Option<Shrunk>,
}

/// A failed flight's faults shrunk to a case that still fails.
#[derive(Clone, Debug, Serialize)]
pub struct Shrunk {
    /// The case file, as `runtime inject --campaign` replays it.
    pub shrunk_case: String,
    pub shrunk_faults: usize,
}

fn scenario_with(base: &Scenario, faults: Vec<Fault>, duration_s: f64) -> Result<Scenario> {
    let mut s = base.clone();
    s.faults = faults;
    let s = s
        .with_sets(&[
            format!("duration_s={duration_s}"),
            format!("metric.rmse_to_s={duration_s}"),
        ])
        .map_err(|e| anyhow::anyhow!("chaos scenario: {e}"))?;
    s.validate("chaos scenario")
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(s)
}

/// Flies `s` as a launch into `dir` and measures it.
fn fly(exe: &Path, s: &Scenario, dir: &Path, bar: &ProgressBar) -> Result<Measured> {
    if dir.exists() {
        std::fs::remove_dir_all(dir).with_context(|| format!("cannot clear {}", dir.display()))?;
    }
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let file = dir.join("scenario.in.toml");
    hoverguard_runtime::files::write_atomic(&file, s.to_toml().as_bytes())
        .with_context(|| format!("cannot write {}", file.display()))?;
    let log = std::fs::File::create(dir.join("runtime.log"))?;
    let mut child = Command::new(exe)
        .arg("launch")
        .arg("--scenario")
        .arg(&file)
        .arg("--out")
        .arg(dir.join("run"))
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        .spawn()
        .with_context(|| format!("cannot start {}", exe.display()))?;
    let t0 = Instant::now();
    let status = loop {
        if let Some(st) = child.try_wait()? {
            break st;
        }
        bar.set_position((t0.elapsed().as_secs_f64() * 10.0).min(s.duration_s * 10.0) as u64);
        std::thread::sleep(Duration::from_millis(100));
    };
    measure::measure(
        Executor::Launch,
        s,
        s.controller,
        &dir.join("run"),
        status.code(),
    )
}

/// Whether `f` makes the altimeter read a wrong but valid value, which its
/// consumers take by design until the detector flags it. (Spikes read
/// `max_range` and come flagged; non-finite garbage comes flagged; a
/// dropout or an intermittent sensor reads nothing new.)
fn wrong_reading(f: &Fault) -> bool {
    match &f.spec {
        FaultSpec::Sensor(sf) => {
            f.target == Target::Altimeter
                && !matches!(
                    sf,
                    SensorFault::Spikes { .. }
                        | SensorFault::Dropout { .. }
                        | SensorFault::Intermittent { .. }
                        | SensorFault::TrackingLoss { .. }
                        | SensorFault::Garbage {
                            values: GarbageValues::Nan
                                | GarbageValues::Inf
                                | GarbageValues::NegInf
                                | GarbageValues::NonFinite,
                            ..
                        }
                )
        }
        _ => false,
    }
}

/// Altimeter samples of a wrong-reading fault's window that a consumer
/// took more than the detection grace after the window's first alarm while
/// no alarm was in force: acted on as if true although the detector had
/// flagged the fault. A window never detected is the detection rate's to
/// count, not this. By fault kind; a sample in two windows counts once.
fn wrong_after_detection(m: &Measured, s: &Scenario) -> BTreeMap<String, u64> {
    let mut out = BTreeMap::new();
    let Some(takes) = m.acted_on.as_ref().and_then(|a| a.takes.get("altimeter")) else {
        return out;
    };
    let grace = s.metric.detection_grace_s;
    let mut hit = std::collections::BTreeSet::new();
    for f in s.faults.iter().filter(|f| wrong_reading(f)) {
        for [a, b] in f.spec.intervals() {
            let inside = || m.trace.iter().filter(move |p| p.t >= a && p.t <= b);
            let Some(t_d) = inside().find(|p| p.alarm).map(|p| p.t) else {
                continue;
            };
            for p in inside().filter(|p| p.t > t_d + grace && !p.alarm) {
                let tick = (p.t / s.tick_s()).round() as u64;
                for q in takes.get(&tick).into_iter().flatten() {
                    if hit.insert(*q) {
                        *out.entry(f.spec.kind().to_string()).or_default() += 1;
                    }
                }
            }
        }
    }
    out
}

/// What a chaos flight shows, and the time of its first violation (if any).
fn judge(m: &Measured, s: &Scenario) -> (ChaosReport, Option<f64>) {
    let events = &m.events;
    let mut by_kind: BTreeMap<String, u64> = BTreeMap::new();
    let (mut failures, mut recoveries, mut alarms) = (0, 0, 0);
    let mut first_bad: Option<f64> = None;
    let mut bad_at = |t: f64| first_bad = Some(first_bad.map_or(t, |x: f64| x.min(t)));
    let mut unrecovered = Vec::new();
    for (k, e) in events.iter().enumerate() {
        match e["event"].as_str().unwrap_or("") {
            "fault_injected" if e.get("not_done").is_none() => {
                *by_kind
                    .entry(e["kind"].as_str().unwrap_or("?").to_string())
                    .or_default() += 1
            }
            "failure" => {
                failures += 1;
                let svc = &e["service"];
                if !events[k..]
                    .iter()
                    .any(|x| x["event"] == "rejoined" && x["service"] == *svc)
                {
                    unrecovered.push(svc.as_str().unwrap_or("?").to_string());
                    bad_at(e["flight_s"].as_f64().unwrap_or(0.0));
                }
            }
            "rejoined" => recoveries += 1,
            "alarm" if e["state"] == "raised" => alarms += 1,
            _ => {}
        }
    }
    // ground contacts: episodes below 0.1 m
    let mut contacts = 0;
    let mut below = false;
    for p in &m.trace {
        // a NaN height is no flight either
        let b = p.z.is_nan() || p.z < 0.1;
        if b && !below {
            contacts += 1;
            bad_at(p.t);
        }
        below = b;
    }
    // corrupt, stale, duplicated and flagged samples a consumer acted on,
    // by (stream, seq): never, whatever the policy
    let acted = m.acted_on.as_ref().map_or(0, |a| a.total());
    if let Some(t) = m.first_acted_on_s {
        bad_at(t);
    }
    if !m.completed {
        let t = m.trace.last().map_or(0.0, |p| p.t);
        bad_at(t);
    }
    let total: u64 = by_kind.values().sum();
    let passed = m.completed
        && contacts == 0
        && unrecovered.is_empty()
        && acted == 0
        && m.shm_left.is_empty();
    (
        ChaosReport {
            seed: 0,
            duration_s: s.duration_s,
            rate: 0.0,
            broken_mitigation: false,
            faults_scheduled: count(&s.faults),
            faults_injected: by_kind,
            faults_injected_total: total,
            failures,
            recoveries,
            alarms_raised: alarms,
            ground_contacts: contacts,
            worst_z: m.z_min,
            unrecovered_services: unrecovered,
            bad_samples_acted_on: acted,
            wrong_readings_after_detection: wrong_after_detection(m, s),
            bad_samples_by_kind: m.acted_on.as_ref().map_or_else(BTreeMap::new, |a| {
                a.by_kind.iter().map(|(k, n)| (k.to_string(), *n)).collect()
            }),
            leaked_files: m.shm_left.clone(),
            completed: m.completed,
            passed,
            shrunk: None,
        },
        first_bad,
    )
}

pub fn run(a: &ChaosArgs) -> Result<ChaosReport> {
    if !(a.duration_s.is_finite() && (5.0..=3600.0).contains(&a.duration_s)) {
        return Err(Usage(format!(
            "--duration: must be in [5, 3600] s, got {}",
            a.duration_s
        ))
        .into());
    }
    if !(a.rate.is_finite() && a.rate > 0.0 && a.rate <= 10.0) {
        return Err(Usage(format!(
            "--rate: must be in (0, 10] faults/s, got {}",
            a.rate
        ))
        .into());
    }
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create --out {}", a.out.display()))?;
    let exe = std::env::current_exe().context("cannot find the `runtime` binary")?;
    let mut sets: Vec<String> = BASE_SETS.iter().map(|x| x.to_string()).collect();
    if a.break_mitigation {
        sets.extend(BROKEN.iter().map(|x| x.to_string()));
    }
    let base = Scenario::load("bebop-hover")?.with_sets(&sets)?;
    let faults = schedule(a.seed, a.duration_s, a.rate, super::case::fifo_permitted());
    let s = scenario_with(&base, faults.clone(), a.duration_s)?;
    let bar = if a.json {
        ProgressBar::hidden()
    } else {
        ProgressBar::new((a.duration_s * 10.0) as u64)
    };
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {msg}")
            .expect("template")
            .progress_chars("=> "),
    );
    bar.set_prefix(format!("chaos seed {}", a.seed));
    bar.set_message(format!("{} faults over {} s", count(&faults), a.duration_s));
    let dir = a.out.join("flight");
    let m = fly(&exe, &s, &dir, &bar)?;
    let (mut r, first_bad) = judge(&m, &s);
    (r.seed, r.rate, r.broken_mitigation) = (a.seed, a.rate, a.break_mitigation);
    if let Err(e) = super::figure::write_flight_figure(
        &dir,
        &format!("chaos seed {} ({} faults)", a.seed, r.faults_injected_total),
        &m,
    ) {
        eprintln!("warning: chaos figure: {e:#}");
    }
    if !r.passed {
        let t_fail = first_bad.unwrap_or(a.duration_s);
        bar.set_prefix("shrinking");
        let (kept, dur) = shrink(&exe, &base, &faults, t_fail, a, &bar)?;
        let file = write_case(&a.out, &base, &kept, dur, a)?;
        r.shrunk = Some(Shrunk {
            shrunk_case: file.display().to_string(),
            shrunk_faults: kept.len(),
        });
    }
    bar.finish_and_clear();
    crate::report::write_json(&a.out.join("chaos.json"), &r)?;
    Ok(r)
}

/// The smallest subset of `faults` (one-at-a-time minimal, after dropping
/// whatever starts after the failure) that still fails, and the flight
/// length that shows it.
fn shrink(
    exe: &Path,
    base: &Scenario,
    faults: &[Fault],
    t_fail: f64,
    a: &ChaosArgs,
    bar: &ProgressBar,
) -> Result<(Vec<Fault>, f64)> {
    let dur = (t_fail + 2.0).clamp(5.0, a.duration_s);
    let mut kept: Vec<Fault> = faults
        .iter()
        .filter(|f| f.spec.intervals().iter().any(|w| w[0] <= t_fail))
        .cloned()
        .map(|mut f| {
            // windows after the failure go too
            if let FaultSpec::Sensor(SensorFault::UniformBursts { windows, .. }) = &mut f.spec {
                windows.retain(|w| w[0] <= t_fail);
            }
            f
        })
        .collect();
    let mut trial = 0;
    let fails = |set: &[Fault], trial: &mut usize| -> Result<bool> {
        *trial += 1;
        bar.set_message(format!("trial {trial}: {} faults", set.len()));
        let s = scenario_with(base, set.to_vec(), dur)?;
        let dir = a.out.join("shrink").join(format!("trial-{trial}"));
        let m = fly(exe, &s, &dir, bar)?;
        Ok(!judge(&m, &s).0.passed)
    };
    if !fails(&kept, &mut trial)? {
        // it needed what came later: keep everything
        return Ok((faults.to_vec(), a.duration_s));
    }
    // ddmin: remove chunks, halving their size, while it still fails
    let mut chunk = kept.len().div_ceil(2).max(1);
    while chunk >= 1 && trial < 24 {
        let mut i = 0;
        let mut removed = false;
        while i < kept.len() && trial < 24 {
            let mut without = kept.clone();
            without.drain(i..(i + chunk).min(kept.len()));
            if !without.is_empty() && fails(&without, &mut trial)? {
                kept = without;
                removed = true;
            } else {
                i += chunk;
            }
        }
        if chunk == 1 && !removed {
            break;
        }
        chunk = if chunk == 1 { 1 } else { chunk.div_ceil(2) };
    }
    Ok((kept, dur))
}

/// Writes the shrunk flight as a campaign of one case, `shrunk.toml`, with
/// the chaos flight's expectations; its base scenario goes beside it.
fn write_case(
    out: &Path,
    base: &Scenario,
    kept: &[Fault],
    dur: f64,
    a: &ChaosArgs,
) -> Result<PathBuf> {
    let mut b = base.clone();
    b.faults.clear();
    let scen = out.join("shrunk-scenario.toml");
    hoverguard_runtime::files::write_atomic(&scen, b.to_toml().as_bytes())
        .with_context(|| format!("cannot write {}", scen.display()))?;
    let mut case = toml::Table::new();
    case.insert(
        "name".into(),
        format!("chaos-seed-{}-shrunk", a.seed).into(),
    );
    case.insert(
        "description".into(),
        format!(
            "chaos seed {} ({} s, rate {}), shrunk to {} faults",
            a.seed,
            a.duration_s,
            a.rate,
            kept.len()
        )
        .into(),
    );
    case.insert("scenario".into(), "shrunk-scenario.toml".into());
    case.insert("controller".into(), Law::Ftc1.name().into());
    case.insert("duration_s".into(), dur.into());
    case.insert(
        "set".into(),
        toml::Value::Array(vec![format!("metric.rmse_to_s={dur}").into()]),
    );
    let faults: Vec<toml::Value> = kept
        .iter()
        .map(|f| toml::Value::try_from(f).map_err(|e| anyhow::anyhow!("fault: {e}")))
        .collect::<Result<_>>()?;
    case.insert("faults".into(), toml::Value::Array(faults));
    let mut expect = toml::Table::new();
    expect.insert("acted_on_max".into(), 0.into());
    case.insert("expect".into(), expect.into());
    let mut twin = toml::Table::new();
    twin.insert("mitigation".into(), "checksum".into());
    case.insert("twin".into(), twin.into());
    let mut meta = toml::Table::new();
    meta.insert(
        "description".into(),
        format!(
            "A failing chaos flight (seed {}), shrunk: `runtime inject` replays it",
            a.seed
        )
        .into(),
    );
    let mut root = toml::Table::new();
    root.insert("campaign".into(), meta.into());
    root.insert("case".into(), toml::Value::Array(vec![case.into()]));
    let text = format!(
        "# Written by `runtime chaos --seed {} --duration {}{}`.\n{}",
        a.seed,
        a.duration_s,
        if a.break_mitigation {
            " --break-mitigation"
        } else {
            ""
        },
        toml::to_string(&root).map_err(|e| anyhow::anyhow!("shrunk case: {e}"))?
    );
    let file = out.join("shrunk.toml");
    hoverguard_runtime::files::write_atomic(&file, text.as_bytes())
        .with_context(|| format!("cannot write {}", file.display()))?;
    Ok(file)
}

/// `kind n, …` of counts by kind.
fn counts(by: &BTreeMap<String, u64>) -> String {
    let v: Vec<String> = by.iter().map(|(k, n)| format!("{k} {n}")).collect();
    v.join(", ")
}

/// The chaos report as a table.
pub fn table(r: &ChaosReport) -> String {
    let mut s = format!(
        "chaos seed {} · {} s · {} faults/s{}\n",
        r.seed,
        r.duration_s,
        r.rate,
        if r.broken_mitigation {
            " · MITIGATION BROKEN (test flag)"
        } else {
            ""
        }
    );
    let unrecovered = match r.unrecovered_services.is_empty() {
        true => "0".to_string(),
        false => r.unrecovered_services.join(", "),
    };
    let wrong = &r.wrong_readings_after_detection;
    let rows = [
        (
            "faults injected",
            format!(
                "{} ({})",
                r.faults_injected_total,
                counts(&r.faults_injected)
            ),
        ),
        (
            "failures detected",
            format!("{} (alarms raised {})", r.failures, r.alarms_raised),
        ),
        ("recoveries", r.recoveries.to_string()),
        ("ground contacts", r.ground_contacts.to_string()),
        ("worst z", format!("{:.3} m", r.worst_z)),
        ("unrecovered services", unrecovered),
        (
            "bad samples acted on",
            format!(
                "{} ({})",
                r.bad_samples_acted_on,
                counts(&r.bad_samples_by_kind)
            ),
        ),
        (
            "wrong readings taken past detection, no alarm",
            format!(
                "{} ({}; measured, not judged)",
                wrong.values().sum::<u64>(),
                counts(wrong)
            ),
        ),
        ("leaked files", r.leaked_files.len().to_string()),
        ("completed", r.completed.to_string()),
        (
            "verdict",
            if r.passed { "PASS" } else { "FAIL" }.to_string(),
        ),
    ];
    for (label, value) in rows {
        s.push_str(&format!("{label:<20} {value}\n"));
    }
    if let Some(k) = &r.shrunk {
        s.push_str(&format!(
            "shrunk to {} faults: runtime inject --campaign {}\n",
            k.shrunk_faults, k.shrunk_case
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::super::nemesis::SERVICES;
    use super::*;
    use hoverguard_services::faults::ProcessFault;

    #[test]
    fn a_seed_gives_one_schedule_within_the_limits() {
        let a = schedule(7, 120.0, 1.0, true);
        assert_eq!(
            a,
            schedule(7, 120.0, 1.0, true),
            "the same seed, the same faults"
        );
        assert_ne!(a, schedule(8, 120.0, 1.0, true));
        // a new fault every 0.4–1.6 s over 117 s: about 117
        let n = count(&a);

        assert!((90..=150).contains(&n), "{n} faults");
        // it validates: at most eight sensor entries, sensor faults first
        let base = Scenario::load("bebop-hover")
            .unwrap()
            .with_sets(&BASE_SETS.iter().map(|x| x.to_string()).collect::<Vec<_>>())
            .unwrap();
        scenario_with(&base, a.clone(), 120.0).unwrap();
        // kills, exits and hangs: at most three per service in any minute
        for svc in SERVICES {
            let times: Vec<f64> = a
                .iter()
                .filter(|f| f.target == Target::Service(svc.into()))
                .filter_map(|f| match f.spec {
                    FaultSpec::Process(
                        ProcessFault::Kill { at }
                        | ProcessFault::Exit { at, .. }
                        | ProcessFault::Hang { at },
                    ) => Some(at),
                    _ => None,
                })
                .collect();
            for t in &times {
                let within = times
                    .iter()
                    .filter(|x| (*x - t).abs() < 60.0 && *x >= t)
                    .count();
                assert!(within <= 3, "{svc}: {times:?}");
            }
            // a stall stays under the stall threshold
            for f in a.iter().filter(|f| f.target == Target::Service(svc.into())) {
                if let FaultSpec::Process(ProcessFault::Stall { start, end }) = f.spec {
                    assert!(end - start <= 0.3 + 1e-9);
                }
            }
        }
        // every level is there
        for k in ["uniform_bursts", "drop", "corrupt", "kill", "cpu_hog"] {
            assert!(a.iter().any(|f| f.spec.kind() == k), "no {k}");
        }
    }
}
