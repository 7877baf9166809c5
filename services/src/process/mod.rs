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
use hoverguard_runtime::clock::monotonic_ns;
use hoverguard_runtime::hist::{HistSummary, LatencyHist};
use hoverguard_runtime::periodic::{LoopReport, Periodic, Release};
use hoverguard_runtime::restore::{NodeRestore, RestoreError, RestoreFile};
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
    /// How many times the launcher restarted this service in this run.
    #[arg(long, default_value_t = 0)]
    pub incarnation: u32,
    /// Snapshots of this service's nodes to restore before rejoining.
    #[arg(long)]
    pub restore: Option<PathBuf>,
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
    /// Restarts of this service so far: stamped into every sample header.
    pub incarnation: u32,
    /// When the process started (CLOCK_MONOTONIC).
    pub started_ns: u64,
    /// What each node restores before it rejoins (a restart).
    pub restore: Vec<NodeRestore>,
    pub schedule: Schedule,
    pub last_tick: u64,
    /// The run's iceoryx2 root and prefix; dropped last, by the last process out.
    pub space: RunSpace,
    /// Loops not yet set up; the memory lock waits for all of them.
    loops_pending: AtomicUsize,
    timing: Mutex<ServiceTiming>,
    /// In-process handoffs between this service's nodes, taken by their ports.
    cells: ports::Cells,
    /// A restart's memory lock, made after the rejoin.
    late_lock: Mutex<Option<LateLock>>,
}

type LateLock = std::thread::JoinHandle<(Result<(), rt::Refusal>, u64)>;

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
    /// Samples from a new incarnation of a restarted producer.
    #[serde(default)]
    pub producer_restarts: u64,
    /// Samples whose sequence number skipped within one incarnation.
    #[serde(default)]
    pub seq_gaps: u64,
    /// Samples whose checksum failed, dropped unused.
    #[serde(default)]
    pub corrupt_rejected: u64,
    /// Samples of a tick no newer than the one in use, dropped unused.
    #[serde(default)]
    pub stale_rejected: u64,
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
        Ok(Transport::new(
            &format!("hoverguard.{}.{thread}", self.service),
            &self.space,
            self.schema_version,
        )?
        .with_incarnation(self.incarnation))
    }

    /// The snapshot node `name` restores, if this is a restart that has one.
    pub fn restore_of(&self, name: &str) -> Option<&NodeRestore> {
        self.restore.iter().find(|r| r.node == name)
    }

    pub fn periodic(&self, loop_name: &str) -> Periodic {
        let id = self.schedule.id(loop_name).expect("flight schedule loop");
        // under an event trigger only the vehicle keeps its timer
        let on_inputs = self.scenario.timing.trigger == crate::scenario::Trigger::Event
            && !self
                .graph
                .nodes
                .iter()
                .any(|n| n.name == loop_name && n.vehicle);
        // a leading node's job (and the camera's) is due at its next release
        let leads = self
            .graph
            .node(loop_name)
            .is_some_and(|n| n.due_at_next_release);
        Periodic::new(&self.schedule, id, self.epoch_ns, self.last_tick)
            .on_inputs(on_inputs)
            .deadline_at_next_release(leads)
    }

    /// Runs `job` on every release of `loop_name` until the last tick or a
    /// stop request, publishes its progress, and records its timing. A
    /// restarted loop rejoins at `resume` under `wait` (the first release it
    /// has not run, so nothing is skipped), and at the schedule's next
    /// release under `hold`.
    pub fn run_loop(
        &self,
        mut progress: Progress,
        loop_name: &str,
        resume: u64,
        mut job: impl FnMut(&Release, &mut Progress) -> Result<()>,
    ) -> Result<()> {
        let mut p = self.periodic(loop_name);
        self.loop_ready()?;
        if self.incarnation > 0 {
            let first = match self.scenario.timing.on_timeout {
                OnTimeout::Wait => {
                    p.skip_before(resume);
                    resume
                }
                // a margin past now, so that the first release is not late
                OnTimeout::Hold => p.skip_past(monotonic_ns() + 2_000_000),
            };
            eprintln!(
                "{}.{loop_name}: incarnation {} rejoins at tick {first} (restored state of tick {resume}), {:.1} ms after the process started",
                self.service,
                self.incarnation,
                monotonic_ns().saturating_sub(self.started_ns) as f64 / 1e6
            );
        }
        let mut last = 0;
        let result = (|| -> Result<()> {
            while let Some(r) = p.next_release() {
                job(&r, &mut progress)?;
                p.done(&r);
                last = r.tick;
                progress.tick(&p, &r, p.finished())?;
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
        if self.incarnation > 0 {
            // a restart rejoins first and faults its pages in afterwards, off
            // the real-time CPU and priority: the flight is waiting for it
            let busy = self.rt_cpus();
            let t = std::thread::Builder::new()
                .name("memory-lock".into())
                .spawn(move || {
                    rt::set_other();
                    rt::avoid_cpus(&busy);
                    let t0 = monotonic_ns();
                    let r = rt::lock_memory_for_run(&fp);
                    (r, monotonic_ns().saturating_sub(t0))
                })?;
            *self.late_lock.lock().expect("late lock") = Some(t);
            return Ok(());
        }
        self.record_lock(
            rt::lock_memory_for_run(&fp),
            format!("{:.1} MiB mapped", fp.mapped_bytes as f64 / 1048576.0),
        )
    }

    /// Records the outcome of the memory lock: on, refused under `--rt
    /// require` (an error), or a warning.
    fn record_lock(&self, r: Result<(), rt::Refusal>, how: String) -> Result<()> {
        match r {
            Ok(()) => {
                eprintln!("{}: mlockall on ({how})", self.service);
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

    /// The CPUs of the graph's real-time threads.
    fn rt_cpus(&self) -> Vec<usize> {
        self.graph
            .nodes
            .iter()
            .map(|n| self.graph.cpu(&self.scenario, n))
            .collect()
    }

    /// Waits for a restart's memory lock and records it.
    fn join_late_lock(&self) -> Result<()> {
        let Some(t) = self.late_lock.lock().expect("late lock").take() else {
            return Ok(());
        };
        let (r, ns) = t
            .join()
            .map_err(|_| anyhow::anyhow!("the memory-lock thread panicked"))?;
        self.record_lock(r, format!("after the rejoin, {:.1} ms", ns as f64 / 1e6))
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
            let f = dir.join(format!(
                "{}.{consumer}.{}.{what}.hgrm",
                self.service,
                hoverguard_schemas::file_stem(stream)
            ));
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
                producer_restarts: input.restarts_and_gaps().0,
                seq_gaps: input.restarts_and_gaps().1,
                corrupt_rejected: input.rejected().0,
                stale_rejected: input.rejected().1,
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

/// A loop's heartbeat and progress for the launcher: at most every
/// [`Progress::EVERY_NS`], after a release and while it waits on an input,
/// so that only a stopped, livelocked or hung loop falls silent.
pub struct Progress {
    publisher: Publisher<LoopStats>,
    last: LoopStats,
    last_ns: u64,
}

impl Progress {
    pub const EVERY_NS: u64 = 20_000_000;

    pub fn new(t: &Transport, name: &str) -> Result<Self, TransportError> {
        let mut last = LoopStats::default();
        last.set_name(name);
        let mut p = Self {
            publisher: t.publisher::<LoopStats>()?,
            last,
            last_ns: 0,
        };
        // the first heartbeat says the loop is set up
        p.send(1)?;
        Ok(p)
    }

    fn send(&mut self, waiting: u64) -> Result<(), TransportError> {
        self.last.waiting = waiting;
        self.last_ns = monotonic_ns();
        self.publisher
            .publish(self.last.last_tick, self.last)
            .map(|_| ())
    }

    pub fn tick(&mut self, p: &Periodic, r: &Release, force: bool) -> Result<(), TransportError> {
        self.last.jobs = p.timing.jobs;
        self.last.deadline_misses = p.timing.deadline_misses;
        self.last.last_tick = r.tick;
        // the first release's beat is never held back: it says the loop rejoined
        let first = p.timing.jobs == 1;
        if !force && !first && monotonic_ns().saturating_sub(self.last_ns) < Self::EVERY_NS {
            return Ok(());
        }
        self.last.max_lateness_ns = p.timing.lateness.max_ns();
        self.send(0)
    }

    /// A heartbeat while the loop waits (throttled; errors are left to the
    /// next release's publish). True when one was sent.
    pub fn beat(&mut self) -> bool {
        if monotonic_ns().saturating_sub(self.last_ns) < Self::EVERY_NS {
            return false;
        }
        let _ = self.send(1);
        self.publisher.update_connections();
        true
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
    #[error("--restore: {0}")]
    Restore(#[from] RestoreError),
    #[error("--restore {path}: it is for service `{theirs}`, incarnation {inc}; this is `{ours}`")]
    RestoreFor {
        path: String,
        theirs: String,
        inc: u32,
        ours: &'static str,
    },
}

fn load(
    service: &'static str,
    graph: Graph,
    a: &ServiceArgs,
    started_ns: u64,
) -> Result<Host, LoadError> {
    let scenario = Scenario::load(a.scenario.to_str().unwrap_or_default())?;
    let graph = graph.for_scenario(&scenario);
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
    let restore = match &a.restore {
        None => Vec::new(),
        Some(p) => {
            let f = RestoreFile::read(p)?;
            if f.service != service || f.incarnation != a.incarnation {
                return Err(LoadError::RestoreFor {
                    path: p.display().to_string(),
                    theirs: f.service,
                    inc: f.incarnation,
                    ours: service,
                });
            }
            f.nodes
        }
    };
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
        incarnation: a.incarnation,
        started_ns,
        restore,
        schedule,
        last_tick,
        scenario,
        space,
        graph,
        loops_pending: AtomicUsize::new(loops),
        late_lock: Mutex::new(None),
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
    let text = serde_json::to_string_pretty(&t)? + "\n";
    hoverguard_runtime::files::write_atomic(&f, text.as_bytes())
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
    let started_ns = monotonic_ns();
    rt::single_malloc_arena();
    if let Some(code) = probe_rt() {
        return code;
    }
    signals::install();
    signals::install_injection();
    signals::die_with_parent();
    let args = ServiceArgs::parse();
    let ctx = match load(service, graph, &args, started_ns) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("{service}: error: {e}");
            let bad_input = matches!(
                e,
                LoadError::Scenario(_)
                    | LoadError::Space(SpaceError::RunId(_))
                    | LoadError::NoNodes(_)
                    | LoadError::Restore(_)
                    | LoadError::RestoreFor { .. }
            );
            return ExitCode::from(if bad_input { 2 } else { 1 });
        }
    };
    eprintln!(
        "{service}: pid {} run {} epoch {} ns, {:?} law, seed {}, incarnation {}",
        std::process::id(),
        ctx.run,
        ctx.epoch_ns,
        ctx.law,
        ctx.seed,
        ctx.incarnation
    );
    if ctx.incarnation > 0 {
        eprintln!(
            "{service}: loaded {:.1} ms after the process started",
            monotonic_ns().saturating_sub(started_ns) as f64 / 1e6
        );
    }
    if ctx.incarnation > 0 && ctx.rt != RtMode::Off {
        // set up away from the real-time chain; each thread takes its CPU when ready
        if let Some(c) = rt::avoid_cpus(&ctx.rt_cpus()) {
            eprintln!("{service}: restart sets up on CPU {c}, off the real-time chain");
        }
    }
    let r = runner::host(&ctx).and(ctx.join_late_lock());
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
