//! `runtime launch`: starts the five services as OS processes on one epoch,
//! supervises them, shows progress, and gathers trace, timing and results.

use crate::campaign;
use crate::report::{timing_table, verdicts, RealtimeSummary, Verdict};
use crate::summary::Summary;
use crate::{plots, report};

mod inject;
mod monitor;
mod probe;
mod supervise;

use anyhow::{bail, Context, Result};
use hoverguard_runtime::clock::monotonic_ns;
use hoverguard_runtime::group::{self, ChildSpec, Exit, ProcessGroup};
use hoverguard_runtime::restore::RestoreFile;
use hoverguard_runtime::rt::{DmaLatencyGuard, Setting};
use hoverguard_runtime::signals;
use hoverguard_runtime::space::RunSpace;
use hoverguard_runtime::transport::Transport;
use hoverguard_schemas::SCHEMA_VERSION;
use hoverguard_services::faults::RngKind;
use hoverguard_services::flight::graph_of;
use hoverguard_services::ftc_control::{Law, Mode};
use hoverguard_services::process::binary_dir;
use hoverguard_services::process::host::{RtMode, ServiceArgs, ServiceTiming};
use hoverguard_services::scenario::Scenario;
use hoverguard_services::sim::{FlightResult, Scorer};
use indicatif::{ProgressBar, ProgressStyle};
use monitor::Monitor;
pub use probe::probe_group;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Duration;
use supervise::{EventLog, FlightClock, GiveUp, Snapshots, Supervisor};

pub struct LaunchArgs {
    pub scenario: Scenario,
    pub law: Law,
    pub seed: u64,
    pub rng: RngKind,
    pub out: PathBuf,
    pub rt: RtMode,
    pub json: bool,
    /// The flight's clock against real time (1: real time).
    pub time_scale: u64,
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
    supervision: &'a SupervisionSummary,
}

fn is_real_time(scale: &u64) -> bool {
    *scale == 1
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
    /// The flight's clock against real time, when not 1 (`--time-scale`):
    /// its periods, deadlines and latencies are then not the vehicle's.
    #[serde(skip_serializing_if = "is_real_time")]
    time_scale: u64,
    iceoryx2_root: String,
    services: Vec<ServiceEntry>,
    realtime: RealtimeSummary,
    supervision: SupervisionSummary,
    timing: Vec<ServiceTiming>,
    verdict: Vec<Verdict>,
    flight: &'a Summary,
}

/// Files of a finished run that a new run into the same `--out` replaces.
const RESULT_FILES: &[&str] = &[
    "summary.json",
    "trace.csv",
    "events.jsonl",
    "scenario.toml",
    "fig7_detection.png",
    "fig7_detection.svg",
    "fig8_control.png",
    "fig8_control.svg",
];

/// An exclusive `flock` on `<out>/.launch.lock`, held for the whole launch:
/// a second launch into the same `--out` is refused and the first undisturbed.
struct OutLock(#[allow(dead_code)] std::fs::File);

impl OutLock {
    fn take(out: &Path) -> Result<Self> {
        let p = out.join(".launch.lock");
        let f = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .read(true)
            .write(true)
            .open(&p)
            .with_context(|| format!("cannot open {}", p.display()))?;
        // SAFETY: flock on a descriptor we own.
        let ok = unsafe {
            libc::flock(
                std::os::fd::AsRawFd::as_raw_fd(&f),
                libc::LOCK_EX | libc::LOCK_NB,
            ) == 0
        };
        if !ok {
            let holder = std::fs::read_to_string(&p).unwrap_or_default();
            return Err(crate::args::Usage(format!(
                "--out {}: another launch is writing there ({}); give another --out or wait for it",
                out.display(),
                holder.trim()
            ))
            .into());
        }
        use std::io::Write;
        let mut w = &f;
        let _ = f.set_len(0);
        let _ = writeln!(w, "pid {}", std::process::id());
        Ok(Self(f))
    }
}

/// Removes what an earlier run left in `out`, so that no stale result
/// survives a failed run: its result files, and the files of `timing/`,
/// `logs/` and `restore/` (nothing else in `out` is touched).
fn clear_results(out: &Path) -> Result<()> {
    for f in RESULT_FILES {
        let p = out.join(f);
        match std::fs::remove_file(&p) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(e).with_context(|| format!("cannot remove {}", p.display())),
        }
    }
    for d in ["timing", "logs", "restore"] {
        let dir = out.join(d);
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
        for e in std::fs::read_dir(&dir)?.flatten() {
            if e.file_type().is_ok_and(|t| t.is_file()) {
                std::fs::remove_file(e.path())
                    .with_context(|| format!("cannot remove {}", e.path().display()))?;
            }
        }
    }
    Ok(())
}

pub fn launch(a: LaunchArgs) -> Result<i32> {
    signals::install();
    let s = &a.scenario;
    if a.time_scale > 1 && s.timing.on_timeout != hoverguard_services::scenario::OnTimeout::Wait {
        return Err(crate::args::Usage(format!(
            "--time-scale {}: the scenario's timing.on_timeout is \"hold\", whose flight depends on real time; a faster clock flies only under \"wait\"",
            a.time_scale
        ))
        .into());
    }
    let graph = graph_of(s);
    let out = &a.out;
    std::fs::create_dir_all(out)
        .with_context(|| format!("cannot create --out {}", out.display()))?;
    let _lock = OutLock::take(out)?;
    clear_results(out)?;
    let scenario_file = out.join("scenario.toml");
    std::fs::write(&scenario_file, s.to_toml())
        .with_context(|| format!("cannot write {}", scenario_file.display()))?;

    // real-time settings: warn once here; the services apply them
    let mut warnings = Vec::new();
    let mut dma = None;
    if a.rt != RtMode::Off {
        let probe = probe_group(s, &graph);
        warnings = probe.lines();
        match DmaLatencyGuard::hold_zero() {
            Ok(g) => dma = Some(g),
            // the probe already named it, unless it changed since
            Err(e) if probe.line(Setting::CpuDmaLatency).is_none() => warnings.push(e.to_string()),
            Err(_) => {}
        }
        if a.rt == RtMode::Require && !warnings.is_empty() {
            return Err(crate::args::Usage(format!(
                "--rt: the system refuses: {}",
                warnings.join("; ")
            ))
            .into());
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
        crate::args::Usage(format!(
            "cannot set up the run's shared memory: {e} (see `runtime doctor`)"
        ))
    })?;
    let sched = graph.schedule(s);
    let monitor_t = Transport::new("hoverguard.launcher", &space, SCHEMA_VERSION)?;
    let mut mon = Monitor::new(
        &monitor_t,
        &graph,
        s,
        last_tick as usize + 1,
        &out.join("trace.csv"),
    )?;
    let mut snaps = Snapshots::new(&monitor_t, &graph)?;

    let epoch_ns = monotonic_ns() + s.timing.startup_ms * 1_000_000;
    let clock = FlightClock {
        epoch_ns,
        scale: a.time_scale,
    };
    let events = EventLog::create(&out.join("events.jsonl"), clock)?;
    let mut sup = Supervisor::new(&graph, s, epoch_ns, events);
    let dir = binary_dir();
    let service_args = ServiceArgs {
        scenario: scenario_file.clone(),
        controller: a.law,
        seed: a.seed,
        rng: a.rng,
        epoch_ns,
        run: run.clone(),
        out: out.clone(),
        rt: a.rt,
        schema_version: SCHEMA_VERSION,
        incarnation: 0,
        restore: None,
        time_scale: a.time_scale,
    };
    let spec = |n: &str, args: &ServiceArgs, append: bool| ChildSpec {
        name: n.to_string(),
        program: dir.join(n),
        args: args.to_args(),
        log: out.join("logs").join(format!("{n}.log")),
        append,
    };
    // start in chain order: the plant first
    let services = graph.stop_order(s);
    let specs: Vec<ChildSpec> = services
        .iter()
        .rev()
        .map(|n| spec(n, &service_args, false))
        .collect();
    let mut group = ProcessGroup::spawn(specs, space.config())?;
    let pids = group.pids();
    sup.events.emit(
        "launch",
        serde_json::json!({
            "run": run,
            "scenario": s.name,
            "controller": a.law.name(),
            "seed": a.seed,
            "on_timeout": s.timing.on_timeout,
            "supervision": s.supervision,
            "pids": pids.iter().map(|(n, p)| (n.clone(), *p)).collect::<std::collections::BTreeMap<_, _>>(),
        }),
    );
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

    let mut inj = inject::Injector::new(s, s.timing.pin_cpu());
    let mut exits: Vec<Exit> = Vec::new();
    let mut failure: Option<GiveUp> = None;
    let mut stopped_by: Option<i32> = None;
    let tick_s = s.tick_s();
    let mut nodes_checked = false;
    let mut next_line_tick = (5.0 / tick_s) as u64;
    loop {
        std::thread::sleep(Duration::from_millis(5));
        // the data first: what a dying service sent is read before it is judged
        let polled = mon.poll().and_then(|()| snaps.poll());
        if let Err(e) = polled {
            // a sample the monitor cannot accept (NaN, another schema version) ends the run cleanly
            failure = Some(GiveUp {
                why: format!("monitor: {e:#}"),
                code: 1,
            });
            break;
        }
        for (kind, v) in mon.notes.drain(..) {
            sup.events.emit(kind, v);
        }
        for e in group.poll() {
            mon.poll().ok();
            snaps.poll().ok();
            if let Err(g) = sup.on_exit(&e, &mon) {
                failure = failure.or(Some(g));
            }
            exits.push(e);
        }
        if failure.is_some() {
            break;
        }
        if !inj.is_empty() {
            let flight_s = clock.flight_s(monotonic_ns());
            inj.poll(flight_s, &mut group, &mut sup.events);
        }
        sup.check_stalls(&mon, &mut |name| group.signal(name, libc::SIGKILL));
        for r in sup.due() {
            // read what the dead node sent, then free its port slots
            let prep0 = monotonic_ns();
            mon.poll().ok();
            snaps.poll().ok();
            let restore = snaps.choose(&graph, &sched, s, r.service);
            let file = out
                .join("restore")
                .join(format!("{}.{}.json", r.service, r.incarnation));
            let rf = RestoreFile {
                service: r.service.to_string(),
                incarnation: r.incarnation,
                nodes: restore.clone(),
            };
            let started = rf.write(&file).map_err(|e| e.to_string()).and_then(|()| {
                let again = ServiceArgs {
                    incarnation: r.incarnation,
                    restore: Some(file.clone()),
                    ..service_args.clone()
                };
                group
                    .respawn(spec(r.service, &again, true))
                    .map_err(|e| e.to_string())
            });
            // the replacement sets up meanwhile, and waits for its publisher slots
            let spawned_ms = (monotonic_ns() - prep0) as f64 / 1e6;
            let cleaned = supervise::clean_dead(&space, r.service);
            let clean_ms = (monotonic_ns() - prep0) as f64 / 1e6 - spawned_ms;
            match started {
                Ok(pid) => {
                    let prep_ms = spawned_ms;
                    sup.restarted(&r, pid, &restore, cleaned, (clean_ms, prep_ms));
                    if !a.json {
                        bar.println(format!(
                            "launch: restarted `{}` (incarnation {}, pid {pid})",
                            r.service, r.incarnation
                        ));
                    }
                }
                Err(why) => {
                    failure = Some(sup.restart_failed(&r, why));
                }
            }
        }
        if failure.is_some() {
            break;
        }
        sup.check_rejoins(&mon);
        if !nodes_checked && monotonic_ns() >= epoch_ns {
            // liveness through iceoryx2: every service has a node by the epoch
            nodes_checked = true;
            let live = group::live_node_names(space.config());
            let missing: Vec<&str> = services
                .iter()
                .copied()
                .filter(|n| {
                    let prefix = format!("hoverguard.{n}.");
                    !live.iter().any(|l| l.starts_with(&prefix))
                })
                .collect();
            if !missing.is_empty() && !a.json {
                bar.println(format!(
                    "warning: no iceoryx2 node yet at the epoch for: {}",
                    missing.join(", ")
                ));
            }
        }
        if signals::stop_requested() {
            stopped_by = signals::stop_signal();
            break;
        }

        let line = format!(
            "t {:5.1}/{:.1} s · mode {} · alarms {} · deadline misses {} · restarts {}",
            mon.done_ticks as f64 * tick_s,
            s.duration_s,
            Mode::try_from(mon.mode).map_or("unknown", Mode::label),
            mon.episodes.episodes().len(),
            mon.misses(),
            sup.counts.restarts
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
        if sup.all_completed() || (group.running() == 0 && !sup.restarting()) {
            break;
        }
    }
    bar.finish_and_clear();
    inj.finish(&mut group);
    if failure.is_some() || stopped_by.is_some() {
        let why = failure.as_ref().map(|f| f.why.clone()).unwrap_or_else(|| {
            format!("stopped by {}", group::signal_name(stopped_by.unwrap_or(0)))
        });
        sup.close(&why);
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

    // the last incarnation of each service is the one its entry describes
    let last_exit = |n: &str| exits.iter().rev().find(|e| e.name == n);
    let entries: Vec<ServiceEntry> = services
        .iter()
        .rev()
        .map(|n| {
            let e = last_exit(n);
            ServiceEntry {
                name: n.to_string(),
                pid: e.map_or(0, |e| e.pid),
                exit: e.map_or("unknown".into(), |e| e.describe()),
                code: e.and_then(|e| e.code()),
                signal: e.and_then(|e| e.signal()),
                signal_sent_by_launcher: e
                    .is_some_and(|e| e.signal().is_some() && e.signal() == e.sent),
                log: out
                    .join("logs")
                    .join(format!("{n}.log"))
                    .display()
                    .to_string(),
            }
        })
        .collect();
    let realtime = RealtimeSummary {
        mode: a.rt,
        cpu_dma_latency_zero: dma_held,
        warnings,
    };
    let supervision = SupervisionSummary::of(&sup.counts, &[]);
    let ended = |outcome: String, supervision: &SupervisionSummary| -> Result<()> {
        let e = EndedSummary {
            scenario: &s.name,
            controller: a.law.name(),
            run: &run,
            outcome,
            iceoryx2_root: space.dir().display().to_string(),
            services: &entries,
            realtime: realtime.clone(),
            supervision,
        };
        report::write_json(&out.join("summary.json"), &e)
    };
    if let Some(f) = failure {
        // what is written of the trace stays; its end is where the flight stopped
        let _ = mon.finish();
        drop(mon);
        drop(snaps);
        drop(monitor_t);
        // an I/O error here is reported after the failure, never instead of it
        let written = ended(format!("failed: {}", f.why), &supervision);
        eprintln!("error: {}", f.why);
        for e in &entries {
            eprintln!("  {}  (log: {})", e.exit, e.log);
        }
        if let Some(first) = exits.iter().find(|e| !e.ok()) {
            if let Some(tail) = log_tail(&out.join("logs").join(format!("{}.log", first.name))) {
                eprintln!("  last lines of {}.log:\n{tail}", first.name);
            }
        }
        if let Err(e) = written {
            eprintln!("error: also: {e:#}");
        }
        return Ok(f.code);
    }
    if let Some(sig) = stopped_by {
        let _ = mon.finish();
        drop(mon);
        drop(snaps);
        drop(monitor_t);
        ended(
            format!("stopped by {}", group::signal_name(sig)),
            &supervision,
        )?;
        eprintln!(
            "launch: stopped by {}; every service ended",
            group::signal_name(sig)
        );
        return Ok(128 + sig);
    }

    // results
    let timing = read_timing(out, &services)?;
    let supervision = SupervisionSummary::of(&sup.counts, &timing);
    let verdict = verdicts(&timing);
    let rows = mon.finish()?.to_vec();
    let mut scorer = Scorer::new(s);
    for k in 0..rows.len() as u64 {
        let t = mon
            .score_inputs(k)
            .ok_or_else(|| anyhow::anyhow!("the monitor lost tick {k}"))?;
        scorer.push(k, t);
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
        time_scale: a.time_scale,
        iceoryx2_root: space.dir().display().to_string(),
        services: entries,
        realtime,
        supervision,
        timing,
        verdict: verdict.clone(),
        flight: &summary,
    };
    report::write_json(&out.join("summary.json"), &launch_summary)?;
    drop(mon);
    drop(snaps);
    drop(monitor_t);
    if a.json {
        println!("{}", serde_json::to_string_pretty(&launch_summary)?);
    } else {
        print!(
            "{}",
            timing_table(&launch_summary.timing, &verdict, &launch_summary.realtime)
        );
        if a.time_scale > 1 {
            println!(
                "time scale {}: the flight's clock ran {} times faster than real time; the periods and deadlines above are the schedule's over {}",
                a.time_scale, a.time_scale, a.time_scale
            );
        }
        println!();
        print!("{}", report::single_seed_table(&summary));
        let sv = &launch_summary.supervision;
        if sv.restarts > 0 || sv.failures > 0 {
            println!(
                "\nsupervision: {} failures, {} restarts ({} after a stall), {} rejoined; restart time {}",
                sv.failures,
                sv.restarts,
                sv.stalls_killed,
                sv.recoveries,
                sv.restart_ms
                    .iter()
                    .map(|m| format!("{m:.0} ms"))
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
        eprintln!("wrote {}", out.display());
    }
    Ok(0)
}

/// The supervision's counts in `summary.json`.
#[derive(Serialize, Clone, Debug, Default)]
pub struct SupervisionSummary {
    pub failures: u64,
    pub restarts: u64,
    pub stalls_killed: u64,
    pub recoveries: u64,
    pub given_up: u64,
    /// Ticks on which a consumer held an older sample (its input timed out).
    pub input_timeouts: u64,
    /// Death → the replacement's first release sent [ms], per restart.
    pub restart_ms: Vec<f64>,
}

impl SupervisionSummary {
    fn of(c: &supervise::Counts, timing: &[ServiceTiming]) -> Self {
        Self {
            failures: c.failures,
            restarts: c.restarts,
            stalls_killed: c.stalls_killed,
            recoveries: c.recoveries,
            given_up: c.given_up,
            input_timeouts: timing.iter().flat_map(|t| &t.streams).map(|s| s.held).sum(),
            restart_ms: c.restart_ms.clone(),
        }
    }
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
        bail!(crate::args::Usage(format!(
            "--out {}: exists and is not a folder",
            p.display()
        )));
    }
    Ok(())
}
