//! `runtime launch`: starts the five services as OS processes on one epoch,
//! supervises them, shows progress, and gathers trace, timing and results.

use crate::campaign::{self, Summary};
use crate::{plots, report};
use anyhow::{anyhow, bail, Context, Result};
use hoverguard_runtime::clock::monotonic_ns;
use hoverguard_runtime::group::{self, ChildSpec, Exit, ProcessGroup};
use hoverguard_runtime::hist::HistSummary;
use hoverguard_runtime::rt::{self, DmaLatencyGuard, Refusal, RtReport, Setting};
use hoverguard_runtime::signals;
use hoverguard_runtime::space::RunSpace;
use hoverguard_runtime::transport::{Subscriber, Transport};
use hoverguard_schemas::{
    AltimeterSample, FaultStatusSample, LoopStats, PlantTruth, Sample, ThrustCommand,
    VelocityReference, VisionPose, LIMITS, SCHEMA_VERSION,
};
use hoverguard_services::fault_detection::EpisodeTracker;
use hoverguard_services::faults::RngKind;
use hoverguard_services::ftc_control::{Law, Mode};
use hoverguard_services::process::{binary_dir, RtMode, ServiceTiming};
use hoverguard_services::scenario::Scenario;
use hoverguard_services::sim::{flight_schedule, FlightResult, Scorer, TraceRow, LOOP_OUTER};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The services, in the order they are stopped: the control chain's
/// consumers first, the plant last.
pub const SERVICES: [&str; 5] = [
    "ftc_control",
    "fault_detection",
    "slam_bridge",
    "sensors",
    "plant",
];

pub struct LaunchArgs {
    pub scenario: Scenario,
    pub law: Law,
    pub seed: u64,
    pub rng: RngKind,
    pub out: PathBuf,
    pub rt: RtMode,
    pub json: bool,
}

#[derive(Serialize)]
struct ServiceEntry {
    name: String,
    pid: u32,
    exit: String,
    /// Exit status, when it exited.
    code: Option<i32>,
    /// The signal that ended it, when one did.
    signal: Option<i32>,
    /// The launcher sent that signal itself (its shutdown), so it is no failure.
    signal_sent_by_launcher: bool,
    log: String,
}

/// What `summary.json` holds when the group did not fly to the end.
#[derive(Serialize)]
struct EndedSummary<'a> {
    scenario: &'a str,
    controller: &'a str,
    run: &'a str,
    outcome: String,
    iceoryx2_root: String,
    services: &'a [ServiceEntry],
    realtime: RealtimeSummary,
}

#[derive(Serialize)]
struct LaunchSummary<'a> {
    scenario: &'a str,
    controller: &'a str,
    seed: u64,
    rng: RngKind,
    duration_s: f64,
    run: &'a str,
    epoch_ns: u64,
    schema_version: u32,
    iceoryx2_root: String,
    services: Vec<ServiceEntry>,
    realtime: RealtimeSummary,
    timing: Vec<ServiceTiming>,
    verdict: Vec<Verdict>,
    flight: &'a Summary,
}

#[derive(Serialize, Clone)]
struct RealtimeSummary {
    mode: RtMode,
    cpu_dma_latency_zero: bool,
    warnings: Vec<String>,
}

#[derive(Serialize, Clone)]
struct Verdict {
    budget: String,
    period_ns: u64,
    loops: Vec<String>,
    jobs: u64,
    deadline_misses: u64,
    worst_lateness_ns: u64,
    worst_lateness_plus_exec_ns: u64,
    pass: bool,
}

/// Tick-indexed samples seen by the launcher's monitor.
struct Monitor {
    truth: Subscriber<PlantTruth>,
    alt: Subscriber<AltimeterSample>,
    pose: Subscriber<VisionPose>,
    status: Subscriber<FaultStatusSample>,
    vref: Subscriber<VelocityReference>,
    thrust: Subscriber<ThrustCommand>,
    stats: Subscriber<LoopStats>,
    t_truth: Vec<Option<PlantTruth>>,
    t_alt: Vec<Option<AltimeterSample>>,
    t_pose: Vec<Option<VisionPose>>,
    t_status: Vec<Option<FaultStatusSample>>,
    t_vref: Vec<Option<VelocityReference>>,
    t_thrust: Vec<Option<ThrustCommand>>,
    loops: BTreeMap<String, LoopStats>,
    done_ticks: u64,
    episodes: EpisodeTracker,
    mode: u8,
}

fn store<T: Sample>(
    sub: &mut Subscriber<T>,
    into: &mut [Option<T>],
    buf: &mut Vec<T>,
) -> Result<()> {
    buf.clear();
    sub.drain(buf)?;
    for v in buf.iter() {
        if let Some(slot) = into.get_mut(v.header().tick as usize) {
            *slot = Some(*v);
        }
    }
    Ok(())
}

impl Monitor {
    fn new(t: &Transport, ticks: usize) -> Result<Self> {
        let b = LIMITS.monitor_buffer;
        Ok(Self {
            truth: t.subscriber(b)?,
            alt: t.subscriber(b)?,
            pose: t.subscriber(b)?,
            status: t.subscriber(b)?,
            vref: t.subscriber(b)?,
            thrust: t.subscriber(b)?,
            stats: t.subscriber(b)?,
            t_truth: vec![None; ticks],
            t_alt: vec![None; ticks],
            t_pose: vec![None; ticks],
            t_status: vec![None; ticks],
            t_vref: vec![None; ticks],
            t_thrust: vec![None; ticks],
            loops: BTreeMap::new(),
            done_ticks: 0,
            episodes: EpisodeTracker::default(),
            mode: 0,
        })
    }

    fn poll(&mut self) -> Result<()> {
        store(&mut self.truth, &mut self.t_truth, &mut Vec::new())?;
        store(&mut self.alt, &mut self.t_alt, &mut Vec::new())?;
        store(&mut self.pose, &mut self.t_pose, &mut Vec::new())?;
        let mut st = Vec::new();
        store(&mut self.status, &mut self.t_status, &mut st)?;
        for s in &st {
            self.episodes.update(s.header.tick, s.fault != 0);
        }
        let mut vr = Vec::new();
        store(&mut self.vref, &mut self.t_vref, &mut vr)?;
        if let Some(v) = vr.last() {
            self.mode = v.mode;
        }
        let mut th = Vec::new();
        store(&mut self.thrust, &mut self.t_thrust, &mut th)?;
        if let Some(t) = th.last() {
            self.done_ticks = self.done_ticks.max(t.header.tick + 1);
        }
        let mut ls = Vec::new();
        self.stats.drain(&mut ls)?;
        for l in ls {
            self.loops.insert(l.name_str().to_string(), l);
        }
        Ok(())
    }

    fn misses(&self) -> u64 {
        self.loops.values().map(|l| l.deadline_misses).sum()
    }

    /// The trace, row for row as `runtime sim` logs it; errors name the first hole.
    fn trace(&self, s: &Scenario, last_tick: u64) -> Result<Vec<TraceRow>> {
        let sched = flight_schedule(s);
        let outer = sched.id(LOOP_OUTER).expect("outer loop");
        let mut rows = Vec::with_capacity(last_tick as usize + 1);
        let mut status = FaultStatusSample::default();
        let mut vref = VelocityReference::default();
        let tick_s = s.tick_s();
        for k in 0..=last_tick {
            let i = k as usize;
            let need = |what: &str| {
                anyhow!("the monitor has no `{what}` sample for tick {k}; the trace would be incomplete")
            };
            let x = self.t_truth[i].ok_or_else(|| need("truth"))?;
            let a = self.t_alt[i].ok_or_else(|| need("altimeter"))?;
            let p = self.t_pose[i].ok_or_else(|| need("pose"))?;
            if sched.is_due(outer, k) {
                status = self.t_status[i].ok_or_else(|| need("fault_status"))?;
                vref = self.t_vref[i].ok_or_else(|| need("v_ref"))?;
            }
            let th = self.t_thrust[i].ok_or_else(|| need("thrust"))?;
            rows.push(TraceRow {
                t: k as f64 * tick_s,
                z: x.z,
                v: x.v,
                y_r: a.shared[0],
                dy_r: a.shared[1],
                y_i: a.shared[2],
                y_v: p.y_v,
                z_ref: s.outer.z_ref,
                r1: status.r1,
                r2: status.r2,
                j_eval: status.j_eval,
                fault: status.fault,
                mode: vref.mode,
                v_ref: vref.v_ref,
                u_v: th.u_v,
                delta: a.delta,
            });
        }
        Ok(rows)
    }
}

/// A value as its service binary's flag takes it: the one clap name.
fn arg<T: clap::ValueEnum>(v: T) -> String {
    v.to_possible_value()
        .map(|p| p.get_name().to_string())
        .unwrap_or_default()
}

pub fn launch(a: LaunchArgs) -> Result<i32> {
    signals::install();
    let s = &a.scenario;
    let out = &a.out;
    std::fs::create_dir_all(out.join("logs"))
        .with_context(|| format!("cannot create --out {}", out.display()))?;
    std::fs::create_dir_all(out.join("timing"))
        .with_context(|| format!("cannot create {}/timing", out.display()))?;
    // stale files of an earlier run would be read as this run's
    for d in ["timing", "logs"] {
        for e in std::fs::read_dir(out.join(d))?.flatten() {
            let _ = std::fs::remove_file(e.path());
        }
    }
    let scenario_file = out.join("scenario.toml");
    std::fs::write(&scenario_file, s.to_toml())
        .with_context(|| format!("cannot write {}", scenario_file.display()))?;

    // real-time settings: warn once here; the services apply them
    let mut warnings = Vec::new();
    let mut dma = None;
    if a.rt != RtMode::Off {
        let probe = probe_group(s);
        warnings = probe.lines();
        match DmaLatencyGuard::hold_zero() {
            Ok(g) => dma = Some(g),
            // the probe already named it, unless it changed since
            Err(e) if probe.line(Setting::CpuDmaLatency).is_none() => warnings.push(e.to_string()),
            Err(_) => {}
        }
        if a.rt == RtMode::Require && !warnings.is_empty() {
            return Err(
                crate::Usage(format!("--rt: the system refuses: {}", warnings.join("; "))).into(),
            );
        }
        for w in &warnings {
            eprintln!("warning: real-time setting not in force: {w}");
        }
        if !warnings.is_empty() {
            eprintln!("launch: flying without them; `runtime doctor` gives the fix for each");
        }
    }
    let dma_held = dma.is_some();

    let run = format!("{}-{}", std::process::id(), monotonic_ns() % 1_000_000_000);
    let last_tick = s.last_tick();
    // the run's iceoryx2 files; removed when the last of its processes ends
    let space = RunSpace::open(&run).map_err(|e| {
        crate::Usage(format!(
            "cannot set up the run's shared memory: {e} (see `runtime doctor`)"
        ))
    })?;
    let monitor_t = Transport::new("hoverguard.launcher", &space, SCHEMA_VERSION)?;
    let mut mon = Monitor::new(&monitor_t, last_tick as usize + 1)?;

    let epoch_ns = monotonic_ns() + s.timing.startup_ms * 1_000_000;
    let dir = binary_dir();
    let common: Vec<String> = vec![
        "--scenario".into(),
        scenario_file.display().to_string(),
        "--controller".into(),
        a.law.name().into(),
        "--seed".into(),
        a.seed.to_string(),
        "--rng".into(),
        arg(a.rng),
        "--epoch-ns".into(),
        epoch_ns.to_string(),
        "--run".into(),
        run.clone(),
        "--out".into(),
        out.display().to_string(),
        "--rt".into(),
        arg(a.rt),
    ];
    // start in chain order: the plant first
    let specs: Vec<ChildSpec> = SERVICES
        .iter()
        .rev()
        .map(|n| ChildSpec {
            name: n.to_string(),
            program: dir.join(n),
            args: common.clone(),
            log: out.join("logs").join(format!("{n}.log")),
        })
        .collect();
    let mut group = ProcessGroup::spawn(specs, space.config())?;
    let pids = group.pids();
    if !a.json {
        eprintln!(
            "launch: {} · {} · seed {} · {:.1} s · run {run} · {}",
            s.name,
            a.law.name(),
            a.seed,
            s.duration_s,
            pids.iter()
                .map(|(n, p)| format!("{n}={p}"))
                .collect::<Vec<_>>()
                .join(" ")
        );
        eprintln!(
            "launch: iceoryx2 files in {} (`iox2` sees the run when started there)",
            space.dir().display()
        );
    }
    let bar = if a.json {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(last_tick + 1)
    };
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {msg}")
            .expect("template")
            .progress_chars("=> "),
    );
    bar.set_prefix("flying");

    let mut exits: Vec<Exit> = Vec::new();
    let mut failure: Option<String> = None;
    let mut stopped_by: Option<i32> = None;
    let tick_s = s.tick_s();
    let child_pids: Vec<(String, u32)> = pids.clone();
    let mut next_node_check = epoch_ns;
    let mut nodes_confirmed = false;
    let mut next_line_tick = (5.0 / tick_s) as u64;
    loop {
        std::thread::sleep(Duration::from_millis(5));
        // liveness through iceoryx2: every service must have a node by the
        // epoch, and none of ours may be listed dead
        if monotonic_ns() >= next_node_check {
            next_node_check = monotonic_ns() + 200_000_000;
            let (live, dead) = group::node_pids(space.config());
            if let Some((n, p)) = child_pids.iter().find(|(_, p)| dead.contains(p)) {
                if failure.is_none() {
                    failure = Some(format!("service `{n}` (pid {p}): its iceoryx2 node is dead at CLOCK_MONOTONIC {} ns", monotonic_ns()));
                }
            }
            if !nodes_confirmed {
                let missing: Vec<&str> = child_pids
                    .iter()
                    .filter(|(_, p)| !live.contains(p))
                    .map(|(n, _)| n.as_str())
                    .collect();
                if missing.is_empty() {
                    nodes_confirmed = true;
                } else if !a.json {
                    bar.println(format!(
                        "warning: no iceoryx2 node yet at the epoch for: {}",
                        missing.join(", ")
                    ));
                }
            }
        }
        for e in group.poll() {
            let ok = e.ok();
            if !ok && failure.is_none() {
                failure = Some(format!(
                    "service {} at CLOCK_MONOTONIC {} ns",
                    e.describe(),
                    monotonic_ns()
                ));
            }
            exits.push(e);
        }
        if failure.is_some() {
            break;
        }
        if signals::stop_requested() {
            stopped_by = signals::stop_signal();
            break;
        }
        if let Err(e) = mon.poll() {
            // a sample the monitor cannot accept (NaN, another schema version) ends the run cleanly
            failure = Some(format!("monitor: {e:#}"));
            break;
        }

        let line = format!(
            "t {:5.1}/{:.1} s · mode {} · alarms {} · deadline misses {}",
            mon.done_ticks as f64 * tick_s,
            s.duration_s,
            Mode::try_from(mon.mode).map_or("unknown", Mode::label),
            mon.episodes.episodes().len(),
            mon.misses()
        );
        bar.set_position(mon.done_ticks);
        if bar.is_hidden() {
            // not a terminal: a plain line every 5 s of flight
            if !a.json && mon.done_ticks >= next_line_tick {
                eprintln!("launch: {line}");
                next_line_tick += (5.0 / tick_s) as u64;
            }
        } else {
            bar.set_message(line);
        }
        if group.running() == 0 {
            break;
        }
        // a service that is alive but never reaches the epoch is caught by its peers' give-up
    }
    bar.finish_and_clear();
    if failure.is_some() || stopped_by.is_some() {
        let why = failure.clone().unwrap_or_else(|| {
            format!("stopped by {}", group::signal_name(stopped_by.unwrap_or(0)))
        });
        eprintln!("launch: {why}; stopping the group");
        exits.extend(group.stop_in_order(&SERVICES, Duration::from_millis(500)));
    } else {
        exits.extend(group.wait_all(Duration::from_secs(2)));
    }
    let cleaned = group::remove_dead_nodes(space.config());
    if cleaned > 0 {
        eprintln!("launch: removed what {cleaned} dead node(s) left in shared memory");
    }
    mon.poll().ok();
    drop(dma);

    // the first failure is the one to report; later exits are its consequence
    let entries: Vec<ServiceEntry> = pids
        .iter()
        .map(|(n, p)| ServiceEntry {
            name: n.clone(),
            pid: *p,
            exit: exits
                .iter()
                .find(|e| &e.name == n)
                .map_or("unknown".into(), |e| e.describe()),
            code: exits.iter().find(|e| &e.name == n).and_then(|e| e.code()),
            signal: exits.iter().find(|e| &e.name == n).and_then(|e| e.signal()),
            signal_sent_by_launcher: exits
                .iter()
                .find(|e| &e.name == n)
                .is_some_and(|e| e.signal().is_some() && e.signal() == e.sent),
            log: out
                .join("logs")
                .join(format!("{n}.log"))
                .display()
                .to_string(),
        })
        .collect();
    let realtime = RealtimeSummary {
        mode: a.rt,
        cpu_dma_latency_zero: dma_held,
        warnings,
    };
    let ended = |outcome: String| -> Result<()> {
        let e = EndedSummary {
            scenario: &s.name,
            controller: a.law.name(),
            run: &run,
            outcome,
            iceoryx2_root: space.dir().display().to_string(),
            services: &entries,
            realtime: realtime.clone(),
        };
        report::write_json(&out.join("summary.json"), &e)
    };
    if let Some(f) = failure {
        drop(mon);
        drop(monitor_t);
        ended(format!("failed: {f}"))?;
        eprintln!("error: {f}");
        for e in &entries {
            eprintln!("  {}  (log: {})", e.exit, e.log);
        }
        if let Some(first) = exits.iter().find(|e| !e.ok()) {
            if let Some(tail) = log_tail(&out.join("logs").join(format!("{}.log", first.name))) {
                eprintln!("  last lines of {}.log:\n{tail}", first.name);
            }
        }
        // a service that refused its input or a required setting is the user's to fix
        let first_code = exits.iter().find(|e| !e.ok()).and_then(|e| e.code());
        return Ok(if first_code == Some(2) { 2 } else { 1 });
    }
    if let Some(sig) = stopped_by {
        drop(mon);
        drop(monitor_t);
        ended(format!("stopped by {}", group::signal_name(sig)))?;
        eprintln!(
            "launch: stopped by {}; every service ended",
            group::signal_name(sig)
        );
        return Ok(128 + sig);
    }

    // results
    let timing = read_timing(out)?;
    let verdict = verdicts(&timing);
    let rows = mon.trace(s, last_tick)?;
    let mut scorer = Scorer::new(s);
    for (k, r) in rows.iter().enumerate() {
        let active = mon.t_alt[k].is_some_and(|x| x.fault_active != 0);
        scorer.push(k as u64, r.z, active, r.fault != 0);
    }
    let (rmse, detection) = scorer.finish(&mon.episodes.episodes());
    let flight = FlightResult {
        law: a.law,
        seed: a.seed,
        rmse,
        detection,
        trace: None,
    };
    let mut summary = campaign::summarise(s, &[a.law], &[a.seed], a.rng, vec![vec![flight]]);
    summary.elapsed_s = s.duration_s;
    report::write_trace(&out.join("trace.csv"), &rows)?;
    plots::write_figures(out, &[(a.law.name(), &rows)], s.detector.j_th)?;
    let launch_summary = LaunchSummary {
        scenario: &s.name,
        controller: a.law.name(),
        seed: a.seed,
        rng: a.rng,
        duration_s: s.duration_s,
        run: &run,
        epoch_ns,
        schema_version: SCHEMA_VERSION,
        iceoryx2_root: space.dir().display().to_string(),
        services: entries,
        realtime,
        timing,
        verdict: verdict.clone(),
        flight: &summary,
    };
    report::write_json(&out.join("summary.json"), &launch_summary)?;
    drop(mon);
    drop(monitor_t);
    if a.json {
        println!("{}", serde_json::to_string_pretty(&launch_summary)?);
    } else {
        print!(
            "{}",
            timing_table(&launch_summary.timing, &verdict, &launch_summary.realtime)
        );
        println!();
        print!("{}", report::single_seed_table(&summary));
        eprintln!("wrote {}", out.display());
    }
    Ok(0)
}

fn log_tail(p: &Path) -> Option<String> {
    let t = std::fs::read_to_string(p).ok()?;
    let lines: Vec<&str> = t.lines().collect();
    Some(
        lines[lines.len().saturating_sub(6)..]
            .iter()
            .map(|l| format!("    {l}"))
            .collect::<Vec<_>>()
            .join("\n"),
    )
}

fn read_timing(out: &Path) -> Result<Vec<ServiceTiming>> {
    let mut v = Vec::new();
    for n in SERVICES.iter().rev() {
        let f = out.join("timing").join(format!("{n}.json"));
        let text = std::fs::read_to_string(&f)
            .with_context(|| format!("service `{n}` left no timing report at {}", f.display()))?;
        v.push(
            serde_json::from_str(&text)
                .with_context(|| format!("{}: not a timing report", f.display()))?,
        );
    }
    Ok(v)
}

fn verdicts(timing: &[ServiceTiming]) -> Vec<Verdict> {
    let mut by_period: BTreeMap<u64, Verdict> = BTreeMap::new();
    for t in timing {
        for l in &t.loops {
            let v = by_period.entry(l.period_ns).or_insert_with(|| Verdict {
                budget: format!("{:.0} Hz", 1e9 / l.period_ns as f64),
                period_ns: l.period_ns,
                loops: Vec::new(),
                jobs: 0,
                deadline_misses: 0,
                worst_lateness_ns: 0,
                worst_lateness_plus_exec_ns: 0,
                pass: true,
            });
            v.loops.push(format!("{}.{}", t.service, l.name));
            v.jobs += l.jobs;
            v.deadline_misses += l.deadline_misses;
            v.worst_lateness_ns = v.worst_lateness_ns.max(l.lateness.max_ns);
            v.worst_lateness_plus_exec_ns = v
                .worst_lateness_plus_exec_ns
                .max(l.lateness.max_ns + l.exec.max_ns);
        }
    }
    let mut out: Vec<Verdict> = by_period.into_values().collect();
    for v in &mut out {
        // every job of the rate ended within its tick
        v.pass = v.deadline_misses == 0;
    }
    out
}

fn us(ns: u64) -> String {
    if ns >= 10_000_000 {
        format!("{:.1}ms", ns as f64 / 1e6)
    } else {
        format!("{:.1}", ns as f64 / 1e3)
    }
}

fn dur(ns: u64) -> String {
    if ns >= 1_000_000 {
        format!("{:.2} ms", ns as f64 / 1e6)
    } else {
        format!("{:.1} µs", ns as f64 / 1e3)
    }
}

fn row(o: &mut String, name: &str, what: &str, h: &HistSummary, extra: &str) {
    use std::fmt::Write;
    let _ = writeln!(
        o,
        "{:<34}{:<11}{:>9}{:>9}{:>9}{:>10}{:>9}  {}",
        name,
        what,
        us(h.p50_ns),
        us(h.p99_ns),
        us(h.p999_ns),
        us(h.max_ns),
        h.count,
        extra
    );
}

fn timing_table(timing: &[ServiceTiming], verdict: &[Verdict], rt: &RealtimeSummary) -> String {
    use std::fmt::Write;
    let mut o = String::new();
    let _ = writeln!(o, "timing (µs unless marked ms)");
    let _ = writeln!(
        o,
        "{:<34}{:<11}{:>9}{:>9}{:>9}{:>10}{:>9}",
        "loop / stream", "measure", "p50", "p99", "p99.9", "max", "count"
    );
    for t in timing {
        for l in &t.loops {
            let name = format!(
                "{}.{} ({:.0} Hz)",
                t.service,
                l.name,
                1e9 / l.period_ns as f64
            );
            row(&mut o, &name, "period", &l.period, "");
            row(&mut o, "", "lateness", &l.lateness, "");
            row(
                &mut o,
                "",
                "exec",
                &l.exec,
                &format!("deadline misses {}", l.deadline_misses),
            );
        }
    }
    for t in timing {
        for st in &t.streams {
            if st.age.count == 0 {
                continue;
            }
            let name = format!("{} → {}", st.stream, st.consumer);
            row(
                &mut o,
                &name,
                "age at use",
                &st.age,
                &format!("late {} held {}", st.late, st.held),
            );
            if st.transport.count > 0 {
                row(
                    &mut o,
                    "",
                    "transport",
                    &st.transport,
                    "(samples that woke a waiting consumer)",
                );
            }
        }
        if let Some(e) = &t.end_to_end {
            row(
                &mut o,
                "end to end: truth(k) → thrust(k)",
                "at plant",
                e,
                "",
            );
        }
    }
    let _ = writeln!(o);
    for v in verdict {
        let _ = writeln!(
            o,
            "{:>6} budget {:>6.2} ms: {} — {} jobs, {} deadline misses, worst wake-up lateness {}, worst lateness + worst exec {} ({})",
            v.budget,
            v.period_ns as f64 / 1e6,
            if v.pass { "PASS" } else { "FAIL" },
            v.jobs,
            v.deadline_misses,
            dur(v.worst_lateness_ns),
            dur(v.worst_lateness_plus_exec_ns),
            v.loops.join(", ")
        );
    }
    let fifo: Vec<String> = timing
        .iter()
        .flat_map(|t| {
            t.threads.iter().map(move |(n, r)| {
                format!(
                    "{}.{n}: {}",
                    t.service,
                    r.sched_fifo
                        .map_or("SCHED_OTHER".into(), |p| format!("FIFO {p}"))
                )
            })
        })
        .collect();
    let pinned = timing
        .iter()
        .flat_map(|t| t.threads.iter().filter_map(|(_, r)| r.cpu))
        .next();
    let mlock = timing.iter().all(|t| t.mlockall);
    let _ = writeln!(
        o,
        "real-time settings: {:?}; mlockall {}; pinned to CPU {}; cpu_dma_latency=0 {}; {}",
        rt.mode,
        if mlock { "on" } else { "off" },
        pinned.map_or("none".into(), |c| c.to_string()),
        if rt.cpu_dma_latency_zero {
            "held"
        } else {
            "not held"
        },
        fifo.join(", ")
    );
    o
}

/// What the group would get: the settings in force, and each refusal with
/// the services it applies to (none: the launcher's own).
pub struct GroupProbe {
    pub report: RtReport,
    pub refused: Vec<(Refusal, Vec<&'static str>)>,
}

impl GroupProbe {
    /// One line per refusal, naming whom it concerns.
    pub fn lines(&self) -> Vec<String> {
        self.refused
            .iter()
            .map(|(r, names)| match names.len() {
                0 => r.to_string(),
                n if n == SERVICES.len() => format!("{r} [every service]"),
                _ => format!("{r} [{}]", names.join(", ")),
            })
            .collect()
    }

    /// The line of the first refusal that denies `s`.
    pub fn line(&self, s: Setting) -> Option<String> {
        self.refused
            .iter()
            .position(|(r, _)| r.denies(s))
            .map(|i| self.lines()[i].clone())
    }
}

/// The real-time settings the group would get. The launcher holds
/// /dev/cpu_dma_latency itself; SCHED_FIFO, pinning and the memory lock are
/// the services', so each service binary is asked (`--probe-rt`): file
/// capabilities set by `setcap` belong to one binary, not to the launcher.
pub fn probe_group(s: &Scenario) -> GroupProbe {
    let cpu = s.timing.pin_cpu();
    let prio = s.timing.fifo_priority_fast.max(s.timing.fifo_priority_slow);
    let own = rt::probe(None, prio);
    let mut report = RtReport {
        sched_fifo: Some(prio),
        mlockall: true,
        cpu: Some(cpu),
        cpu_dma_latency_zero: own.cpu_dma_latency_zero,
        refused: Vec::new(),
    };
    let mut refused: Vec<(Refusal, Vec<&'static str>)> = own
        .refused
        .into_iter()
        .filter(|r| matches!(r, Refusal::CpuDmaLatency { .. }))
        .map(|r| (r, Vec::new()))
        .collect();
    let dir = binary_dir();
    for n in SERVICES.iter().rev() {
        let path = dir.join(n);
        let probe = |reason: String| Refusal::Probe {
            binary: path.display().to_string(),
            reason,
        };
        let got = std::process::Command::new(&path)
            .args(["--probe-rt", &prio.to_string(), &cpu.to_string()])
            .stdin(std::process::Stdio::null())
            .output()
            .map_err(|e| probe(e.to_string()))
            .and_then(|o| {
                serde_json::from_slice::<RtReport>(&o.stdout)
                    .map_err(|e| probe(format!("its answer is not a report: {e}")))
            });
        let theirs = match got {
            Ok(r) => {
                if r.sched_fifo.is_none() {
                    report.sched_fifo = None;
                }
                report.mlockall &= r.mlockall;
                if r.cpu.is_none() {
                    report.cpu = None;
                }
                r.refused
                    .into_iter()
                    .filter(|w| !matches!(w, Refusal::CpuDmaLatency { .. }))
                    .collect()
            }
            Err(e) => {
                report.sched_fifo = None;
                report.mlockall = false;
                report.cpu = None;
                vec![e]
            }
        };
        for w in theirs {
            match refused.iter_mut().find(|(x, _)| *x == w) {
                Some((_, v)) => v.push(n),
                None => refused.push((w, vec![n])),
            }
        }
    }
    report.refused = refused.iter().map(|(r, _)| r.clone()).collect();
    GroupProbe { report, refused }
}

/// Errors of a launch that are the user's input.
pub fn check_out_dir(p: &Path) -> Result<()> {
    if p.exists() && !p.is_dir() {
        bail!(crate::Usage(format!(
            "--out {}: exists and is not a folder",
            p.display()
        )));
    }
    Ok(())
}
