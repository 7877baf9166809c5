//! One launch in its phases: set-up (the `--out` folder, real time, the
//! run's shared memory, the services started on one epoch), the flight
//! (data, exits, faults, stalls and restarts, progress), teardown (the group
//! stopped or waited for, what dead nodes left removed) and the report.

use super::attribution::Watch;
use super::inject::Injector;
use super::keep;
use super::monitor::Monitor;
use super::probe::probe_group;
use super::results::{clear_results, progress_bar, OutLock, ServiceEntry};
use super::supervise::{self, EventLog, FlightClock, GiveUp, Restart, Supervisor};
use crate::args::Usage;
use crate::flight_mcap::{self, FlightMcap};
use crate::report::RealtimeSummary;
use anyhow::{Context, Result};
use hoverguard_runtime::clock::monotonic_ns;
use hoverguard_runtime::errors::chain;
use hoverguard_runtime::group::{self, ChildSpec, Exit, Signal};
use hoverguard_runtime::keeper::KeeperClient;
use hoverguard_runtime::rt::{DmaLatencyGuard, Setting};
use hoverguard_runtime::signals;
use hoverguard_runtime::space::RunSpace;
use hoverguard_runtime::transport::Transport;
use hoverguard_runtime::Schedule;
use hoverguard_schemas::SCHEMA_VERSION;
use hoverguard_services::flight::graph_of;
use hoverguard_services::ftc_control::{Law, Mode};
use hoverguard_services::graph::Graph;
use hoverguard_services::process::host::{RtMode, ServiceArgs};
use hoverguard_services::rng::RngKind;
use hoverguard_services::scenario::{OnTimeout, Scenario};
use indicatif::ProgressBar;
use std::path::PathBuf;
use std::time::Duration;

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
    /// Return once the flight is up, leaving it to its keeper.
    pub detach: bool,
    /// Trace the flight and attribute each miss (`--trace`).
    pub trace: bool,
    /// Write `flight.mcap` beside `trace.csv` (no `--no-mcap`).
    pub mcap: bool,
}

/// What the set-up holds for the whole launch.
pub(super) struct SetUp {
    /// The `--out` lock, until the keeper holds it (an adopted flight's is).
    pub lock: Option<OutLock>,
    pub scenario_file: PathBuf,
    /// Real-time settings the system refuses, one line each.
    pub warnings: Vec<String>,
    pub dma: Option<DmaLatencyGuard>,
    pub dma_held: bool,
    pub run: String,
    /// The run's iceoryx2 files; removed when the last of its processes ends.
    pub space: RunSpace,
}

/// The supervisor's own view of the streams, dropped in this order.
pub(super) struct Io {
    pub mon: Monitor,
    pub _transport: Transport,
}

/// How the flight ended: a failure, a stop request, or neither.
#[derive(Default)]
pub(super) struct Ended {
    pub(super) failure: Option<GiveUp>,
    pub(super) stopped_by: Option<i32>,
    /// The launcher left (SIGHUP, `--detach`): the flight flies on.
    detached: Option<&'static str>,
}

/// A launch: the graph built once, and what each phase hands the next.
pub struct Launch<'a> {
    pub(super) a: &'a LaunchArgs,
    pub(super) graph: Graph,
    pub(super) sched: Schedule,
    /// What attributes the misses, from the start.
    pub(super) watch: Option<Watch>,
    /// The services, in the graph's stop order (consumers first).
    pub(super) services: Vec<&'static str>,
    pub(super) setup: SetUp,
    pub(super) io: Option<Io>,
    pub(super) sup: Supervisor,
    /// The keeper that holds the services; taken by the report.
    pub(super) keeper: Option<KeeperClient>,
    pub(super) service_args: ServiceArgs,
    pub(super) clock: FlightClock,
    pub(super) exits: Vec<Exit>,
}

/// Flies `a` and returns the launcher's exit code.
pub fn launch(a: &LaunchArgs) -> Result<i32> {
    signals::install();
    signals::install_hangup();
    if a.time_scale > 1 && a.scenario.timing.on_timeout != OnTimeout::Wait {
        return Err(Usage(format!(
            "--time-scale {}: the scenario's timing.on_timeout is \"hold\", whose flight depends on real time; a faster clock flies only under \"wait\"",
            a.time_scale
        ))
        .into());
    }
    let graph = graph_of(&a.scenario);
    let setup = set_up(a, &graph)?;
    let watch = Watch::start(a.trace, a.scenario.duration_s)?;
    let mut l = Launch::start(a, graph, setup)?;
    l.watch = Some(watch);
    let inj = Injector::new(&a.scenario, a.scenario.timing.pin_cpu())
        .recording(&a.out, a.scenario.tick_s());
    l.fly_to_end(inj)
}

/// What a service is started with (a replacement changes its incarnation
/// and restore file).
pub(super) fn service_args(a: &LaunchArgs, setup: &SetUp, epoch_ns: u64) -> ServiceArgs {
    ServiceArgs {
        scenario: setup.scenario_file.clone(),
        controller: a.law,
        seed: a.seed,
        rng: a.rng,
        epoch_ns,
        run: setup.run.clone(),
        out: a.out.clone(),
        rt: a.rt,
        schema_version: SCHEMA_VERSION,
        incarnation: 0,
        restore: None,
        time_scale: a.time_scale,
    }
}

/// The `--out` folder, the real-time settings and the run's shared memory.
fn set_up(a: &LaunchArgs, graph: &Graph) -> Result<SetUp> {
    let (s, out) = (&a.scenario, &a.out);
    std::fs::create_dir_all(out)
        .with_context(|| format!("cannot create --out {}", out.display()))?;
    let lock = OutLock::take(out)?;
    clear_results(out)?;
    let scenario_file = out.join("scenario.toml");
    hoverguard_runtime::files::write_atomic(&scenario_file, s.to_toml().as_bytes())
        .with_context(|| format!("cannot write {}", scenario_file.display()))?;
    // real-time settings: warn once here; the services apply them
    let mut warnings = Vec::new();
    let mut dma = None;
    if a.rt != RtMode::Off {
        let probe = probe_group(s, graph);
        warnings = probe.lines();
        match DmaLatencyGuard::hold_zero() {
            Ok(g) => dma = Some(g),
            // the probe already named it, unless it changed since
            Err(e) if probe.line(Setting::CpuDmaLatency).is_none() => warnings.push(e.to_string()),
            Err(_) => {}
        }
        if a.rt == RtMode::Require && !warnings.is_empty() {
            return Err(Usage(format!("--rt: the system refuses: {}", warnings.join("; "))).into());
        }
        for w in &warnings {
            eprintln!("warning: real-time setting not in force: {w}");
        }
        if !warnings.is_empty() {
            eprintln!("launch: flying without them; `runtime doctor` gives the fix for each");
        }
    }
    let run = hoverguard_runtime::space::new_run_id(std::process::id(), monotonic_ns());
    let space = RunSpace::open(&run).map_err(|e| {
        Usage(format!(
            "cannot set up the run's shared memory: {e} (see `runtime doctor`)"
        ))
    })?;
    Ok(SetUp {
        lock: Some(lock),
        scenario_file,
        warnings,
        dma_held: dma.is_some(),
        dma,
        run,
        space,
    })
}

impl<'a> Launch<'a> {
    /// The monitor, the supervisor and the services, started on one epoch.
    fn start(a: &'a LaunchArgs, graph: Graph, setup: SetUp) -> Result<Self> {
        let (s, out) = (&a.scenario, &a.out);
        let transport = Transport::new("hoverguard.launcher", &setup.space, SCHEMA_VERSION)?;
        let mon = Monitor::new(&transport, &graph, s, out, None, open_mcap(a, &setup.run)?)?;
        let epoch_ns = monotonic_ns() + s.timing.startup_ms * 1_000_000;
        let clock = FlightClock {
            epoch_ns,
            scale: a.time_scale,
        };
        let events_file = out.join("events.jsonl");
        let events = EventLog::create(&events_file, clock)
            .with_context(|| format!("cannot create {}", events_file.display()))?;
        let sup = Supervisor::new(&graph, s, (epoch_ns, out), events);
        let service_args = service_args(a, &setup, epoch_ns);
        let services = graph.stop_order(s);
        let specs: Vec<ChildSpec> = services
            .iter()
            .rev()
            .map(|n| keep::spec(out, n, &service_args, false))
            .collect();
        let lock_fd = setup.lock.as_ref().expect("a launch's own").raw_fd();
        let keeper = keep::start(
            s,
            &graph,
            &setup.run,
            out,
            &services,
            lock_fd,
            setup.dma_held,
        )?;
        let io = Io {
            mon,
            _transport: transport,
        };
        let mut l = Self::assemble(a, graph, setup, io, sup, keeper, clock);
        l.send_status(true);
        // start in chain order: the plant first
        for spec in specs {
            if let Err(e) = l.k().spawn(spec) {
                let order = l.services.clone();
                let _ = l
                    .k()
                    .stop_in_order(&order, Duration::from_millis(keep::GRACE_MS));
                l.keeper.take().map(KeeperClient::done);
                return Err(e.into());
            }
        }
        l.announce();
        Ok(l)
    }

    /// A launch of its parts; the services of `graph`, in its stop order.
    pub(super) fn assemble(
        a: &'a LaunchArgs,
        graph: Graph,
        setup: SetUp,
        io: Io,
        sup: Supervisor,
        keeper: KeeperClient,
        clock: FlightClock,
    ) -> Self {
        let s = &a.scenario;
        Self {
            a,
            sched: graph.schedule(s),
            services: graph.stop_order(s),
            graph,
            service_args: service_args(a, &setup, clock.epoch_ns),
            setup,
            io: Some(io),
            sup,
            keeper: Some(keeper),
            clock,
            exits: Vec::new(),
            watch: None,
        }
    }

    /// Flies to the end: detached, or torn down and reported.
    pub(super) fn fly_to_end(mut self, mut inj: Injector) -> Result<i32> {
        let ended = self.fly(&mut inj);
        if let Some(how) = ended.detached {
            return Ok(self.detach(how, &mut inj));
        }
        self.tear_down(&ended, &mut inj);
        self.report(ended)
    }

    fn k(&mut self) -> &mut KeeperClient {
        self.keeper
            .as_mut()
            .expect("the keeper is held until the report")
    }

    /// What `runtime ps` shows, through the keeper; `first`: who flies
    /// what, and what `runtime attach` rebuilds the supervisor from.
    pub(super) fn send_status(&mut self, first: bool) {
        let (a, s) = (self.a, &self.a.scenario);
        let mut v = match &self.io {
            Some(io) => serde_json::json!({
                "t_s": io.mon.done_ticks as f64 * s.tick_s(),
                "mode": Mode::try_from(io.mon.mode).map_or("unknown", Mode::label),
                "alarms": io.mon.episodes.episodes().len(),
                "misses": io.mon.misses(),
                "restarts": self.sup.counts.restarts,
            }),
            None => serde_json::json!({}),
        };
        if first {
            v["supervisor_pid"] = std::process::id().into();
            v["scenario"] = s.name.clone().into();
            v["controller"] = a.law.name().into();
            v["seed"] = a.seed.into();
            v["duration_s"] = s.duration_s.into();
            v["epoch_ns"] = self.clock.epoch_ns.into();
            // what a node in another language opens the flight with
            v["iceoryx2_config"] = self.setup.space.config_file().display().to_string().into();
            v["time_scale"] = a.time_scale.into();
            v["launch"] = serde_json::json!({
                "controller": a.law, "seed": a.seed, "rng": a.rng, "rt": a.rt,
                "time_scale": a.time_scale, "mcap": a.mcap,
            });
            v["realtime"] = serde_json::json!({
                "warnings": self.setup.warnings, "dma_held": self.setup.dma_held,
            });
        }
        let _ = self.k().status(v);
    }

    /// The launcher leaves; the keeper flies the flight on.
    fn detach(mut self, how: &'static str, inj: &mut Injector) -> i32 {
        inj.finish(self.k());
        self.sup
            .events
            .emit("supervisor_leaves", serde_json::json!({"how": how}));
        let keeper_pid = self.k().keeper_pid();
        if let Some(k) = self.keeper.take() {
            let _ = k.detach();
        }
        // after SIGHUP the terminal may be gone: a failed write is no panic
        use std::io::Write;
        let _ = writeln!(
            std::io::stderr(),
            "launch: detached ({how}); run {} flies on under its keeper (pid {keeper_pid}): `runtime ps`, `runtime stop {}`",
            self.setup.run,
            self.setup.run
        );
        0
    }

    pub(super) fn io(&mut self) -> &mut Io {
        self.io
            .as_mut()
            .expect("the streams are open until the report")
    }

    /// The `launch` event, and the header lines.
    fn announce(&mut self) {
        let (a, s) = (self.a, &self.a.scenario);
        let pids: Vec<(String, u32)> = (self.k().pids().unwrap_or_default().into_iter())
            .map(|(n, p, _)| (n, p))
            .collect();
        let run = self.setup.run.clone();
        self.sup.events.emit(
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
                self.setup.space.dir().display()
            );
        }
    }

    /// The flight: every 5 ms the data, the exits, the faults due, the
    /// stalls, the restarts due, the rejoins and the progress.
    fn fly(&mut self, inj: &mut Injector) -> Ended {
        let (a, s) = (self.a, &self.a.scenario);
        let bar = progress_bar(a.json, s.last_tick() + 1);
        let tick_s = s.tick_s();
        let mut nodes_checked = false;
        let mut next_line_tick = (5.0 / tick_s) as u64;
        let mut ended = Ended::default();
        let mut round = 0u64;
        loop {
            std::thread::sleep(Duration::from_millis(5));
            round += 1;
            // the data first: what a dying service sent is read before it is judged
            if let Err(g) = self.poll_data() {
                ended.failure = Some(g);
                break;
            }
            ended.failure = self.reap();
            if ended.failure.is_some() {
                break;
            }
            if !inj.is_empty() {
                let flight_s = self.clock.flight_s(monotonic_ns());
                let k = self.keeper.as_mut().expect("held");
                inj.poll(flight_s, k, &mut self.sup.events);
            }
            let (sup, group, io) = (
                &mut self.sup,
                self.keeper.as_mut().expect("held"),
                self.io.as_ref().expect("open"),
            );
            sup.check_stalls(&io.mon, &mut |name| group.signal(name, Signal::KILL));
            for r in self.sup.due() {
                if let Err(g) = self.restart(&r, &bar) {
                    ended.failure = Some(g);
                }
            }
            if ended.failure.is_some() {
                break;
            }
            let io = self.io.as_ref().expect("open");
            self.sup.check_rejoins(&io.mon);
            if !nodes_checked && monotonic_ns() >= self.clock.epoch_ns {
                nodes_checked = true;
                self.check_nodes(&bar);
                if a.detach {
                    ended.detached = Some("launch --detach");
                    break;
                }
            }
            if signals::hangup() {
                ended.detached = Some("SIGHUP");
                break;
            }
            if round.is_multiple_of(100) {
                self.send_status(false);
            }
            if signals::stop_requested() {
                ended.stopped_by = signals::stop_signal();
                break;
            }
            self.show_progress(&bar, &mut next_line_tick);
            let idle = self.k().running() == 0;
            if self.sup.all_completed() || (idle && !self.sup.restarting()) {
                break;
            }
        }
        bar.finish_and_clear();
        ended
    }

    /// Reads what the streams brought; a sample the monitor cannot accept
    /// (NaN, another schema version) ends the run cleanly.
    fn poll_data(&mut self) -> Result<(), GiveUp> {
        if let Err(e) = self.io().mon.poll() {
            return Err(GiveUp {
                why: format!("monitor: {e:#}"),
                code: 1,
            });
        }
        let notes: Vec<_> = self.io().mon.notes.drain(..).collect();
        for (kind, v) in notes {
            self.sup.events.emit(kind, v);
        }
        Ok(())
    }

    /// Judges each service that ended; the first failure past the policy.
    fn reap(&mut self) -> Option<GiveUp> {
        let mut failure = None;
        let exits = match self.k().poll() {
            Ok(v) => v,
            Err(e) => return Some(keep::lost(e)),
        };
        for e in exits {
            let io = self.io.as_mut().expect("open");
            io.mon.poll().ok();
            if let Err(g) = self.sup.on_exit(&e, &io.mon) {
                failure = failure.or(Some(g));
            }
            self.exits.push(e);
        }
        failure
    }

    /// Restarts one service with its nodes' last snapshots.
    fn restart(&mut self, r: &Restart, bar: &ProgressBar) -> Result<(), GiveUp> {
        let out = &self.a.out;
        // read what the dead node sent, then free its port slots
        let prep0 = monotonic_ns();
        self.io().mon.poll().ok();
        let file = out
            .join("restore")
            .join(format!("{}.{}.json", r.service, r.incarnation));
        let nodes: Vec<&str> = (self.graph.nodes.iter())
            .filter(|n| n.service == r.service)
            .map(|n| n.name)
            .collect();
        let (g, sched, s) = (&self.graph, &self.sched, &self.a.scenario);
        let k = self.keeper.as_mut().expect("held");
        // the keeper holds the snapshots; the supervisor picks, the keeper writes
        let restored = (k.kept(&nodes))
            .map(|kept| supervise::choose(&kept, g, sched, s, r.service))
            .and_then(|picks| k.restore(&file, r.service, r.incarnation, picks));
        let mut restore = Vec::new();
        let started = restored.map_err(|e| chain(&e)).and_then(|made| {
            restore = made;
            let again = ServiceArgs {
                incarnation: r.incarnation,
                restore: Some(file.clone()),
                ..self.service_args.clone()
            };
            k.spawn(keep::spec(out, r.service, &again, true))
                .map_err(|e| chain(&e))
        });
        // the replacement sets up meanwhile, and waits for its publisher slots
        let spawned_ms = (monotonic_ns() - prep0) as f64 / 1e6;
        let cleaned = supervise::clean_dead(&self.setup.space, r.service);
        let clean_ms = (monotonic_ns() - prep0) as f64 / 1e6 - spawned_ms;
        match started {
            Ok(pid) => {
                self.sup
                    .restarted(r, pid, &restore, cleaned, (clean_ms, spawned_ms));
                if !self.a.json {
                    bar.println(format!(
                        "launch: restarted `{}` (incarnation {}, pid {pid})",
                        r.service, r.incarnation
                    ));
                }
                Ok(())
            }
            Err(why) => Err(self.sup.restart_failed(r, why)),
        }
    }

    /// Liveness through iceoryx2: every service has a node by the epoch.
    fn check_nodes(&self, bar: &ProgressBar) {
        let missing = keep::without_node(&self.setup.space, &self.services);
        if !missing.is_empty() && !self.a.json {
            bar.println(format!(
                "warning: no iceoryx2 node yet at the epoch for: {}",
                missing.join(", ")
            ));
        }
    }

    /// The progress bar, or a plain line every 5 s of flight without a terminal.
    fn show_progress(&self, bar: &ProgressBar, next_line_tick: &mut u64) {
        let s = &self.a.scenario;
        let tick_s = s.tick_s();
        let mon = &self.io.as_ref().expect("open").mon;
        let line = format!(
            "t {:5.1}/{:.1} s · mode {} · alarms {} · deadline misses {} · restarts {}",
            mon.done_ticks as f64 * tick_s,
            s.duration_s,
            Mode::try_from(mon.mode).map_or("unknown", Mode::label),
            mon.episodes.episodes().len(),
            mon.misses(),
            self.sup.counts.restarts
        );
        bar.set_position(mon.done_ticks);
        if bar.is_hidden() {
            if !self.a.json && mon.done_ticks >= *next_line_tick {
                eprintln!("launch: {line}");
                *next_line_tick += (5.0 / tick_s) as u64;
            }
        } else {
            bar.set_message(line);
        }
    }

    /// Ends the faults, stops (or waits for) the group, removes what dead
    /// nodes left, reads the last data, and lets go of `/dev/cpu_dma_latency`.
    fn tear_down(&mut self, ended: &Ended, inj: &mut Injector) {
        inj.finish(self.keeper.as_mut().expect("held"));
        if ended.failure.is_some() || ended.stopped_by.is_some() {
            let why = ended
                .failure
                .as_ref()
                .map(|f| f.why.clone())
                .unwrap_or_else(|| {
                    format!(
                        "stopped by {}",
                        group::signal_name(ended.stopped_by.unwrap_or(0))
                    )
                });
            self.sup.close(&why);
            eprintln!("launch: {why}; stopping the group");
            let grace = Duration::from_millis(keep::GRACE_MS);
            let stopped = self
                .keeper
                .as_mut()
                .expect("held")
                .stop_in_order(&self.services, grace);
            self.keep_exits(stopped);
        } else {
            let waited = self.k().wait_all(Duration::from_secs(2));
            self.keep_exits(waited);
        }
        let cleaned = group::remove_dead_nodes(self.setup.space.config());
        if cleaned > 0 {
            eprintln!("launch: removed what {cleaned} dead node(s) left in shared memory");
        }
        self.io().mon.poll().ok();
        self.setup.dma = None;
    }

    fn keep_exits(&mut self, r: Result<Vec<Exit>, hoverguard_runtime::keeper::KeeperError>) {
        match r {
            Ok(v) => self.exits.extend(v),
            Err(e) => eprintln!("launch: {}", keep::lost(e).why),
        }
    }

    /// Each service's entry in `summary.json`: its last incarnation's end.
    pub(super) fn entries(&self) -> Vec<ServiceEntry> {
        let last_exit = |n: &str| self.exits.iter().rev().find(|e| e.name == n);
        self.services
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
                    log: self
                        .a
                        .out
                        .join("logs")
                        .join(format!("{n}.log"))
                        .display()
                        .to_string(),
                }
            })
            .collect()
    }

    pub(super) fn realtime(&self) -> RealtimeSummary {
        RealtimeSummary {
            mode: self.a.rt,
            cpu_dma_latency_zero: self.setup.dma_held,
            warnings: self.setup.warnings.clone(),
        }
    }
}

/// `flight.mcap` of a launch (or of an adopted flight, written anew from
/// the spool's start), its scenario and flight as metadata; `None` under
/// `--no-mcap`.
pub(super) fn open_mcap(a: &LaunchArgs, run: &str) -> Result<Option<FlightMcap>> {
    if !a.mcap {
        return Ok(None);
    }
    let s = &a.scenario;
    let flight = [
        ("source", "launch".to_string()),
        ("controller", a.law.name().to_string()),
        ("seed", a.seed.to_string()),
        ("rng", format!("{:?}", a.rng).to_lowercase()),
        ("run", run.to_string()),
        ("time_scale", a.time_scale.to_string()),
        (
            "log_time",
            "publish_ns: CLOCK_MONOTONIC of the publisher".to_string(),
        ),
    ];
    let m = FlightMcap::create(
        &a.out.join("flight.mcap"),
        &flight_mcap::metadata(s, &flight),
    )?;
    Ok(Some(m))
}
