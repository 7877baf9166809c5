//! The generic service process: it hosts the graph's nodes of one service,
//! each on a periodic thread, over the iceoryx2 transport. It knows no
//! control: the nodes are the same impls the lockstep flight runs.
//!
//! Every service binary takes the same arguments from the launcher (the
//! resolved scenario file, law, seed, epoch, run id, output folder) and
//! writes `timing/<service>.json` plus `.hgrm` histograms when it ends.

mod ports;
mod runner;

pub use ports::{InPort, OutPort, PortMaker};
pub use runner::run_node;

use crate::faults::RngKind;
use crate::ftc_control::Law;
use crate::graph::{flight_graph, Graph, NodeDecl};
use crate::scenario::{OnTimeout, Scenario, ScenarioError};
use anyhow::{Context, Result};
use clap::{Parser, ValueEnum};
use hoverguard_runtime::hist::{HistSummary, LatencyHist};
use hoverguard_runtime::periodic::{LoopReport, Periodic, Release};
use hoverguard_runtime::rt::{self, RtReport, RtRequest};
use hoverguard_runtime::space::{RunSpace, SpaceError};
use hoverguard_runtime::transport::{LatePolicy, Publisher, Transport, TransportError};
use hoverguard_runtime::{signals, Schedule};
use hoverguard_schemas::{LoopStats, Sample, SCHEMA_VERSION};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

/// `--rt require` and the system refused a setting (bad input: exit 2).
#[derive(Debug, thiserror::Error)]
#[error("--rt require: {}", .0.iter().map(|r| r.to_string()).collect::<Vec<_>>().join("; "))]
pub struct RtRefused(pub Vec<rt::Refusal>);

/// Real-time settings: on where permitted, required, or off.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RtMode {
    Auto,
    Require,
    Off,
}

#[derive(Parser, Debug)]
#[command(about = "A hoverguard service; started by `runtime launch`")]
pub struct ServiceArgs {
    /// Resolved scenario TOML written by the launcher.
    #[arg(long)]
    pub scenario: PathBuf,
    #[arg(long, value_enum)]
    pub controller: Law,
    #[arg(long)]
    pub seed: u64,
    #[arg(long, value_enum)]
    pub rng: RngKind,
    /// Tick 0 wakes at this CLOCK_MONOTONIC time [ns].
    #[arg(long)]
    pub epoch_ns: u64,
    /// Scopes every service name of the run.
    #[arg(long)]
    pub run: String,
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, value_enum, default_value = "auto")]
    pub rt: RtMode,
    /// Schema version this process claims (for compatibility tests).
    #[arg(long, hide = true, default_value_t = SCHEMA_VERSION)]
    pub schema_version: u32,
}

/// What every service knows of its run.
pub struct Host {
    pub service: &'static str,
    pub graph: Graph,
    pub scenario: Scenario,
    pub law: Law,
    pub seed: u64,
    pub rng: RngKind,
    pub epoch_ns: u64,
    pub run: String,
    pub out: PathBuf,
    pub rt: RtMode,
    pub schema_version: u32,
    pub schedule: Schedule,
    pub last_tick: u64,
    /// The run's iceoryx2 root and prefix; dropped last, by the last process out.
    pub space: RunSpace,
    /// Loops not yet set up; the memory lock waits for all of them.
    loops_pending: AtomicUsize,
    timing: Mutex<ServiceTiming>,
    /// In-process handoffs between this service's nodes, taken by their ports.
    cells: ports::Cells,
}

/// Timing of one consumer of one stream.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct StreamReport {
    pub stream: String,
    pub consumer: String,
    /// Publish → receive.
    pub transport: HistSummary,
    /// How long each wait for a tick lasted.
    pub wait: HistSummary,
    /// Publish → use.
    pub age: HistSummary,
    /// Samples that came after the consumer's deadline.
    pub late: u64,
    /// Ticks on which an older sample was used instead (policy `hold`).
    pub held: u64,
}

/// What a service writes to `timing/<service>.json`.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct ServiceTiming {
    pub service: String,
    pub pid: u32,
    pub mlockall: bool,
    /// What the process mapped once set up, when the lock was decided.
    pub footprint: rt::Footprint,
    /// Per thread: the real-time settings in force.
    pub threads: Vec<(String, RtReport)>,
    pub loops: Vec<LoopReport>,
    pub streams: Vec<StreamReport>,
    /// Plant truth of tick k published → thrust of tick k received at the plant.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub end_to_end: Option<HistSummary>,
    /// Last tick each loop completed.
    pub last_ticks: Vec<(String, u64)>,
}

impl Host {
    /// The late-sample policy for a release.
    pub fn policy(&self, r: &Release) -> LatePolicy {
        match self.scenario.timing.on_timeout {
            OnTimeout::Hold => LatePolicy::Hold,
            OnTimeout::Wait => LatePolicy::Wait {
                give_up_ns: r.deadline_ns + self.scenario.timing.give_up_ms * 1_000_000,
            },
        }
    }

    pub fn transport(&self, thread: &str) -> Result<Transport, TransportError> {
        Transport::new(
            &format!("hoverguard.{}.{thread}", self.service),
            &self.space,
            self.schema_version,
        )
    }

    pub fn periodic(&self, loop_name: &str) -> Periodic {
        let id = self.schedule.id(loop_name).expect("flight schedule loop");
        Periodic::new(&self.schedule, id, self.epoch_ns, self.last_tick)
    }

    /// Runs `job` on every release of `loop_name` until the last tick or a
    /// stop request, publishes its progress, and records its timing.
    pub fn run_loop(
        &self,
        mut progress: Progress,
        loop_name: &str,
        mut job: impl FnMut(&Release) -> Result<()>,
    ) -> Result<()> {
        let mut p = self.periodic(loop_name);
        self.loop_ready()?;
        let mut last = 0;
        let result = (|| -> Result<()> {
            while let Some(r) = p.next_release() {
                job(&r)?;
                p.done(&r);
                last = r.tick;
                progress.tick(&p, &r, r.tick == self.last_tick)?;
            }
            Ok(())
        })();
        self.record_loop(loop_name, &p, last)?;
        result
    }

    /// Marks one loop set up; the last one decides the memory lock, since only
    /// then is the process's whole footprint mapped.
    fn loop_ready(&self) -> Result<()> {
        if self.loops_pending.fetch_sub(1, Ordering::AcqRel) != 1 || self.rt == RtMode::Off {
            return Ok(());
        }
        let fp = rt::Footprint::now(&self.space.shm_prefix());
        self.timing.lock().expect("timing lock").footprint = fp;
        match rt::lock_memory_for_run(&fp) {
            Ok(()) => {
                eprintln!(
                    "{}: mlockall on ({:.1} MiB mapped)",
                    self.service,
                    fp.mapped_bytes as f64 / 1048576.0
                );
                self.timing.lock().expect("timing lock").mlockall = true;
                Ok(())
            }
            Err(e) if self.rt == RtMode::Require => Err(RtRefused(vec![e]).into()),
            Err(e) => {
                eprintln!("{}: warning: {e}", self.service);
                Ok(())
            }
        }
    }

    /// Applies the calling thread's real-time settings: the node's priority
    /// from the graph, on the scenario's CPU.
    pub fn apply_rt(&self, node: &NodeDecl) -> Result<()> {
        let thread = node.name;
        let req = RtRequest {
            enabled: self.rt != RtMode::Off,
            fifo_priority: self.graph.priority(&self.scenario, node),
            cpu: Some(self.graph.cpu(&self.scenario, node)),
        };
        let rep = rt::apply_thread(&req);
        if self.rt == RtMode::Require && !rep.refused.is_empty() {
            return Err(RtRefused(rep.refused.clone()).into());
        }
        eprintln!(
            "{}.{thread}: {}, CPU {}{}",
            self.service,
            rep.sched_fifo
                .map_or("SCHED_OTHER".to_string(), |p| format!("SCHED_FIFO {p}")),
            rep.cpu.map_or("any".to_string(), |c| c.to_string()),
            if rep.refused.is_empty() {
                String::new()
            } else {
                format!(
                    " (refused: {})",
                    rep.refused
                        .iter()
                        .map(|r| r.to_string())
                        .collect::<Vec<_>>()
                        .join("; ")
                )
            }
        );
        self.timing
            .lock()
            .expect("timing lock")
            .threads
            .push((thread.to_string(), rep));
        Ok(())
    }

    /// Records a finished loop (and leaves real-time scheduling first, so the
    /// teardown never delays loops still running).
    fn record_loop(&self, name: &str, p: &Periodic, last_tick: u64) -> Result<()> {
        rt::set_other();
        let rep = p.timing.report(name, p.period_ns());
        eprintln!(
            "{}.{name}: {} jobs to tick {last_tick}, {} deadline misses, lateness p50 {:.1} µs p99 {:.1} µs max {:.1} µs",
            self.service,
            rep.jobs,
            rep.deadline_misses,
            rep.lateness.p50_ns as f64 / 1e3,
            rep.lateness.p99_ns as f64 / 1e3,
            rep.lateness.max_ns as f64 / 1e3
        );
        let dir = self.timing_dir()?;
        for (what, h) in [
            ("lateness", &p.timing.lateness),
            ("period", &p.timing.period),
            ("exec", &p.timing.exec),
        ] {
            let f = dir.join(format!("{}.{name}.{what}.hgrm", self.service));
            h.write_hgrm(&f)
                .with_context(|| format!("cannot write {}", f.display()))?;
        }
        let mut t = self.timing.lock().expect("timing lock");
        t.loops.push(rep);
        t.last_ticks.push((name.to_string(), last_tick));
        Ok(())
    }

    pub fn record_stream<T: Sample>(&self, consumer: &str, input: &InPort<T>) -> Result<()> {
        let stream = T::NAME;
        let dir = self.timing_dir()?;
        let (transport, wait) = input.hists();
        for (what, h) in [
            ("transport", transport),
            ("wait", wait),
            ("age", &input.age),
        ] {
            let f = dir.join(format!("{}.{consumer}.{stream}.{what}.hgrm", self.service));
            h.write_hgrm(&f)
                .with_context(|| format!("cannot write {}", f.display()))?;
        }
        self.timing
            .lock()
            .expect("timing lock")
            .streams
            .push(StreamReport {
                stream: stream.to_string(),
                consumer: format!("{}.{consumer}", self.service),
                transport: transport.summary(),
                wait: wait.summary(),
                age: input.age.summary(),
                late: input.late,
                held: input.held,
            });
        Ok(())
    }

    pub fn record_end_to_end(&self, h: &LatencyHist) -> Result<()> {
        let f = self
            .timing_dir()?
            .join(format!("{}.end_to_end.hgrm", self.service));
        h.write_hgrm(&f)
            .with_context(|| format!("cannot write {}", f.display()))?;
        self.timing.lock().expect("timing lock").end_to_end = Some(h.summary());
        Ok(())
    }

    fn timing_dir(&self) -> Result<PathBuf> {
        let d = self.out.join("timing");
        std::fs::create_dir_all(&d).with_context(|| format!("cannot create {}", d.display()))?;
        Ok(d)
    }
}

/// Publishes a loop's progress to the launcher about once a second.
pub struct Progress {
    publisher: Publisher<LoopStats>,
    name: String,
    every: u64,
}

impl Progress {
    pub fn new(t: &Transport, name: &str, loop_period_ns: u64) -> Result<Self, TransportError> {
        Ok(Self {
            publisher: t.publisher::<LoopStats>()?,
            name: name.to_string(),
            every: (1_000_000_000 / loop_period_ns).max(1),
        })
    }

    pub fn tick(&mut self, p: &Periodic, r: &Release, force: bool) -> Result<(), TransportError> {
        if !force && !p.timing.jobs.is_multiple_of(self.every) {
            return Ok(());
        }
        let mut s = LoopStats {
            jobs: p.timing.jobs,
            deadline_misses: p.timing.deadline_misses,
            ..Default::default()
        };
        s.max_lateness_ns = p.timing.lateness.summary().max_ns;
        s.set_name(&self.name);
        self.publisher.publish(r.tick, s).map(|_| ())
    }
}

/// Why a service could not start.
#[derive(Debug, thiserror::Error)]
enum LoadError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error("--run: {0}")]
    Space(#[from] SpaceError),
    #[error("the flight graph has no node in service `{0}`")]
    NoNodes(&'static str),
}

fn load(service: &'static str, graph: Graph, a: &ServiceArgs) -> Result<Host, LoadError> {
    let scenario = Scenario::load(a.scenario.to_str().unwrap_or_default())?;
    graph.validate(&scenario, &a.scenario.display().to_string())?;
    let space = RunSpace::open(&a.run)?;
    let schedule = graph.schedule(&scenario);
    let last_tick = scenario.last_tick();
    let nodes: Vec<&NodeDecl> = graph
        .nodes
        .iter()
        .filter(|n| n.service == service)
        .collect();
    if nodes.is_empty() {
        return Err(LoadError::NoNodes(service));
    }
    let loops = nodes.len();
    let cells = ports::Cells::for_service(&graph, service);
    Ok(Host {
        service,
        cells,
        law: a.controller,
        seed: a.seed,
        rng: a.rng,
        epoch_ns: a.epoch_ns,
        run: a.run.clone(),
        out: a.out.clone(),
        rt: a.rt,
        schema_version: a.schema_version,
        schedule,
        last_tick,
        scenario,
        space,
        graph,
        loops_pending: AtomicUsize::new(loops),
        timing: Mutex::new(ServiceTiming {
            service: service.to_string(),
            pid: std::process::id(),
            ..Default::default()
        }),
    })
}

fn write_timing(ctx: &Host) -> Result<()> {
    let t = ctx.timing.lock().expect("timing lock").clone();
    let f = ctx.timing_dir()?.join(format!("{}.json", ctx.service));
    std::fs::write(&f, serde_json::to_string_pretty(&t)? + "\n")
        .with_context(|| format!("cannot write {}", f.display()))
}

/// Entry point of every service binary of the flight graph.
pub fn main(service: &'static str) -> ExitCode {
    main_with(service, flight_graph())
}

/// Hosts `service`'s nodes of `graph`, one periodic thread each.
/// Exit status: 0 when the run ended or was stopped, 2 for bad input
/// (scenario, run id, schema version, `--rt require`), 1 for any other failure.
pub fn main_with(service: &'static str, graph: Graph) -> ExitCode {
    rt::single_malloc_arena();
    if let Some(code) = probe_rt() {
        return code;
    }
    signals::install();
    signals::die_with_parent();
    let args = ServiceArgs::parse();
    let ctx = match load(service, graph, &args) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("{service}: error: {e}");
            let bad_input = matches!(
                e,
                LoadError::Scenario(_)
                    | LoadError::Space(SpaceError::RunId(_))
                    | LoadError::NoNodes(_)
            );
            return ExitCode::from(if bad_input { 2 } else { 1 });
        }
    };
    eprintln!(
        "{service}: pid {} run {} epoch {} ns, {:?} law, seed {}",
        std::process::id(),
        ctx.run,
        ctx.epoch_ns,
        ctx.law,
        ctx.seed
    );
    let r = runner::host(&ctx);
    let w = write_timing(&ctx);
    match r.and(w) {
        Ok(()) => {
            eprintln!(
                "{service}: done{}",
                if signals::stop_requested() {
                    " (stopped by request)"
                } else {
                    ""
                }
            );
            ExitCode::SUCCESS
        }
        Err(e)
            if matches!(
                e.downcast_ref::<TransportError>(),
                Some(TransportError::Stopped { .. })
            ) =>
        {
            eprintln!("{service}: stopped by request");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("{service}: error: {e:#}");
            let bad_input = matches!(
                e.downcast_ref::<TransportError>(),
                Some(TransportError::SchemaMismatch { .. } | TransportError::TypeMismatch { .. })
            ) || e.downcast_ref::<RtRefused>().is_some();
            ExitCode::from(if bad_input { 2 } else { 1 })
        }
    }
}

/// `<service> --probe-rt PRIORITY CPU`: prints, as JSON, the real-time
/// settings this binary would get (file capabilities set by `setcap` are per
/// binary, so the launcher and `runtime doctor` ask each one).
fn probe_rt() -> Option<ExitCode> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    if a.first().map(String::as_str) != Some("--probe-rt") {
        return None;
    }
    let (Some(Ok(prio)), Some(Ok(cpu))) = (
        a.get(1).map(|p| p.parse::<i32>()),
        a.get(2).map(|c| c.parse::<usize>()),
    ) else {
        eprintln!("--probe-rt: expected PRIORITY CPU, got {:?}", &a[1..]);
        return Some(ExitCode::from(2));
    };
    match serde_json::to_string(&rt::probe(Some(cpu), prio)) {
        Ok(j) => println!("{j}"),
        Err(e) => {
            eprintln!("--probe-rt: {e}");
            return Some(ExitCode::from(1));
        }
    }
    Some(ExitCode::SUCCESS)
}

/// Where the service binaries live: beside the running executable.
pub fn binary_dir() -> PathBuf {
    std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(Path::to_path_buf))
        .unwrap_or_else(|| PathBuf::from("."))
}
