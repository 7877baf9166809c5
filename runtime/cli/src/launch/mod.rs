//! `runtime launch`: starts the five services as OS processes on one epoch,
//! supervises them, shows progress, and gathers trace, timing and results.

use crate::campaign::{self, Summary};
use crate::report::{timing_table, verdicts, RealtimeSummary, Verdict};
use crate::{plots, report};

mod monitor;
mod probe;

use anyhow::{bail, Context, Result};
use hoverguard_runtime::clock::monotonic_ns;
use hoverguard_runtime::group::{self, ChildSpec, Exit, ProcessGroup};
use hoverguard_runtime::rt::{DmaLatencyGuard, Setting};
use hoverguard_runtime::signals;
use hoverguard_runtime::space::RunSpace;
use hoverguard_runtime::transport::Transport;
use hoverguard_schemas::SCHEMA_VERSION;
use hoverguard_services::faults::RngKind;
use hoverguard_services::ftc_control::{Law, Mode};
use hoverguard_services::graph::flight_graph;
use hoverguard_services::process::{binary_dir, RtMode, ServiceTiming};
use hoverguard_services::scenario::Scenario;
use hoverguard_services::sim::{FlightResult, Scorer};
use indicatif::{ProgressBar, ProgressStyle};
use monitor::Monitor;
pub use probe::probe_group;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The flight graph's services, in the order they are stopped: the
/// chain's consumers first, its source (the plant) last.
pub fn stop_order(s: &Scenario) -> Vec<&'static str> {
    flight_graph().stop_order(s)
}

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

/// Collects the members that ended; the first that failed is the failure.
fn record_exits(group: &mut ProcessGroup, exits: &mut Vec<Exit>, failure: &mut Option<String>) {
    for e in group.poll() {
        if !e.ok() && failure.is_none() {
            *failure = Some(format!(
                "service {} at CLOCK_MONOTONIC {} ns",
                e.describe(),
                monotonic_ns()
            ));
        }
        exits.push(e);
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

    let run = hoverguard_runtime::space::new_run_id(std::process::id(), monotonic_ns());
    let last_tick = s.last_tick();
    // the run's iceoryx2 files; removed when the last of its processes ends
    let space = RunSpace::open(&run).map_err(|e| {
        crate::Usage(format!(
            "cannot set up the run's shared memory: {e} (see `runtime doctor`)"
        ))
    })?;
    let monitor_t = Transport::new("hoverguard.launcher", &space, SCHEMA_VERSION)?;
    let mut mon = Monitor::new(&monitor_t, &flight_graph(), s, last_tick as usize + 1)?;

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
    let services = stop_order(s);
    let specs: Vec<ChildSpec> = services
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
        record_exits(&mut group, &mut exits, &mut failure);
        // liveness through iceoryx2: every service must have a node by the
        // epoch, and none of ours may be listed dead while its process runs
        // (a process that ended is judged by its exit status: its node is
        // listed dead for a moment while it tears down)
        if monotonic_ns() >= next_node_check {
            next_node_check = monotonic_ns() + 200_000_000;
            let (live, dead) = group::node_pids(space.config());
            if child_pids.iter().any(|(_, p)| dead.contains(p)) {
                record_exits(&mut group, &mut exits, &mut failure);
            }
            let ended = |p: &u32| exits.iter().any(|e| e.pid == *p);
            if let Some((n, p)) = child_pids
                .iter()
                .find(|(_, p)| dead.contains(p) && !ended(p))
            {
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
        exits.extend(group.stop_in_order(&services, Duration::from_millis(500)));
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
    let timing = read_timing(out, &services)?;
    let verdict = verdicts(&timing);
    let rows = mon.trace(s, last_tick)?;
    let mut scorer = Scorer::new(s);
    for k in 0..rows.len() as u64 {
        let (z, active, alarm) = mon
            .score_inputs(k)
            .ok_or_else(|| anyhow::anyhow!("the monitor lost tick {k}"))?;
        scorer.push(k, z, active, alarm);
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

fn read_timing(out: &Path, services: &[&str]) -> Result<Vec<ServiceTiming>> {
    let mut v = Vec::new();
    for n in services.iter().rev() {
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
