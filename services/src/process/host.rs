//! What every service process knows of its run (`Host`): its arguments,
//! the scenario, the schedule, the facts of the flight graph's loops and
//! streams it needs, its real-time settings, and the timing it records.
//! Below the ports and the node trait; it knows no node type.

use super::error::{ProcessError, RtRefused};
use crate::ftc_control::Law;
use crate::rng::RngKind;
use crate::scenario::{OnTimeout, Scenario};
use clap::{Parser, ValueEnum};
use hoverguard_runtime::clock::{monotonic_ns, sleep_until};
use hoverguard_runtime::handoff::{tick_cell_of, CellReader, CellWriter};
use hoverguard_runtime::hist::{HistSummary, LatencyHist};
use hoverguard_runtime::periodic::{LoopReport, Periodic, Release};
use hoverguard_runtime::restore::NodeRestore;
use hoverguard_runtime::rt::{self, RtReport, RtRequest};
use hoverguard_runtime::space::RunSpace;
use hoverguard_runtime::transport::{LatePolicy, Publisher, Transport, TransportError};
use hoverguard_runtime::Schedule;
use hoverguard_schemas::{LoopStats, SCHEMA_VERSION};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

/// Real-time settings: on where permitted, required, or off.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RtMode {
    Auto,
    Require,
    Off,
}

/// A service's command line: [`ServiceArgs::to_args`] writes it (the
/// launcher, the tests), clap parses it (the service), one definition.
#[derive(Parser, Debug, Clone, PartialEq)]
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
    /// The flight's clock runs this many times faster than real time
    /// (`runtime launch --time-scale`; only under `on_timeout = "wait"`).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=64))]
    pub time_scale: u64,
}

impl ServiceArgs {
    /// The command line that parses back to `self` (the program name aside).
    pub fn to_args(&self) -> Vec<String> {
        fn name<T: ValueEnum>(v: T) -> String {
            v.to_possible_value()
                .map(|p| p.get_name().to_string())
                .unwrap_or_default()
        }
        let mut a: Vec<String> = [
            ("--scenario", self.scenario.display().to_string()),
            ("--controller", name(self.controller)),
            ("--seed", self.seed.to_string()),
            ("--rng", name(self.rng)),
            ("--epoch-ns", self.epoch_ns.to_string()),
            ("--run", self.run.clone()),
            ("--out", self.out.display().to_string()),
            ("--rt", name(self.rt)),
        ]
        .into_iter()
        .flat_map(|(k, v)| [k.to_string(), v])
        .collect();
        if self.schema_version != SCHEMA_VERSION {
            a.extend(["--schema-version".into(), self.schema_version.to_string()]);
        }
        if self.incarnation != 0 {
            a.extend(["--incarnation".into(), self.incarnation.to_string()]);
        }
        if let Some(r) = &self.restore {
            a.extend(["--restore".into(), r.display().to_string()]);
        }
        if self.time_scale != 1 {
            a.extend(["--time-scale".into(), self.time_scale.to_string()]);
        }
        a
    }
}

/// What every service knows of its run.
pub struct Host {
    pub service: &'static str,
    /// Every loop of the flight graph, this service's and the others'.
    pub loops: Vec<LoopFacts>,
    /// Every stream of the flight graph, with its producer.
    pub streams: Vec<StreamFacts>,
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
    /// The flight's clock against real time (`ServiceArgs::time_scale`).
    pub time_scale: u64,
    /// When the process started (CLOCK_MONOTONIC).
    pub started_ns: u64,
    /// What each node restores before it rejoins (a restart).
    pub restore: Vec<NodeRestore>,
    pub schedule: Schedule,
    pub last_tick: u64,
    /// The run's iceoryx2 root and prefix; dropped last, by the last process out.
    pub space: RunSpace,
    /// Loops not yet set up; the memory lock waits for all of them.
    pub(crate) loops_pending: AtomicUsize,
    /// The heap the nodes set up so far will hold ([`Node::heap_bytes`]).
    pub(crate) heap_bytes: AtomicUsize,
    pub(crate) timing: Mutex<ServiceTiming>,
    /// In-process handoffs between this service's nodes, taken by their ports.
    pub(crate) cells: Cells,
    /// A restart's memory lock, made after the rejoin.
    pub(crate) late_lock: Mutex<Option<LateLock>>,
    /// The flight's record of this incarnation (`hoverguard_runtime::record`).
    pub record: Option<hoverguard_runtime::record::Recorder>,
}

type LateLock = std::thread::JoinHandle<(Result<(), rt::Refusal>, u64)>;

/// How long before the epoch a loop connects its ports: after every
/// process of a launch has set up (their `ready` lines, 250 ms or more
/// before it), before any release.
const CONNECT_LEAD_NS: u64 = 50_000_000;

/// Heap grown for any process before its memory lock, beyond what its nodes
/// declare: the small blocks of first steps (formatting, a queue's growth).
const HEAP_FLOOR_BYTES: usize = 1 << 20;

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
    /// How its waits went when it spins (`timing.spin_us`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spin: Option<hoverguard_runtime::transport::SpinStats>,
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
    /// Under LET, the end of the LET in which a producer on loop `id` that
    /// leads by `lead` makes its sample of `tick` (at its release `tick` −
    /// `lead`): the instant of `tick` at its phase. Else never.
    pub fn let_end_ns(&self, id: hoverguard_runtime::LoopId, lead: u64, tick: u64) -> u64 {
        if lead == 0 || self.scenario.timing.semantics != crate::scenario::Semantics::Let {
            return u64::MAX;
        }
        let at = self.schedule.wake_ns(id, tick) / self.time_scale.max(1);
        self.epoch_ns.saturating_add(at)
    }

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
        let facts = self.loop_facts(loop_name);
        let on_inputs = self.scenario.timing.trigger == crate::scenario::Trigger::Event
            && !facts.is_some_and(|n| n.vehicle);
        // a leading node's job (and the camera's) is due at its next release
        let leads = facts.is_some_and(|n| n.due_at_next_release);
        Periodic::new(&self.schedule, id, self.epoch_ns, self.last_tick)
            .on_inputs(on_inputs)
            .deadline_at_next_release(leads)
            .time_scale(self.time_scale)
    }

    /// How long ago the process started [ms], for a restart's log.
    pub fn since_start_ms(&self) -> f64 {
        monotonic_ns().saturating_sub(self.started_ns) as f64 / 1e6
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
        mut job: impl FnMut(&Release, &mut Progress) -> Result<(), ProcessError>,
    ) -> Result<(), ProcessError> {
        let mut p = self.periodic(loop_name);
        if self.incarnation > 0 {
            let outside = self.loop_facts(loop_name).is_some_and(|f| f.outside);
            let first = match self.scenario.timing.on_timeout {
                OnTimeout::Wait if !outside => {
                    p.skip_before(resume);
                    resume
                }
                // a margin past now, so that the first release is not late
                _ => p.skip_past(monotonic_ns() + 2_000_000),
            };
            eprintln!(
                "{}.{loop_name}: incarnation {} rejoins at tick {first} (restored state of tick {resume}), {:.1} ms after the process started",
                self.service,
                self.incarnation,
                self.since_start_ms()
            );
        }
        let mut last = 0;
        if self.incarnation > 0 && p.finished() {
            // the flight ended while it was down: nothing is left to fly,
            // and its beat says so, so that its exit 0 is a completion
            progress.flight_passed(self.last_tick)?;
        }
        let faults_before = rt::thread_page_faults();
        let result = (|| -> Result<(), ProcessError> {
            while let Some(r) = p.next_release() {
                job(&r, &mut progress)?;
                p.done(&r);
                last = r.tick;
                progress.tick(&p, &r, p.finished())?;
            }
            Ok(())
        })();
        p.timing.page_faults = rt::thread_page_faults().saturating_sub(faults_before);
        self.record_loop(loop_name, &p, last)?;
        result
    }

    /// Marks loop `loop_name` set up, its node's steps to hold `heap_bytes`
    /// of heap ([`crate::node::Node::heap_bytes`]); the last loop of the
    /// process takes the memory lock. A launch's first incarnation then
    /// waits until just before the epoch, when every process has set up,
    /// runs `connect` (the loop's ports) and connects its progress beat,
    /// and locks the segments that mapped: iceoryx2 connects a port on its
    /// first use, which would map them in the first job.
    pub fn loop_ready(
        &self,
        loop_name: &str,
        heap_bytes: usize,
        connect: impl FnOnce(),
        progress: &Progress,
    ) -> Result<(), ProcessError> {
        self.heap_bytes.fetch_add(heap_bytes, Ordering::AcqRel);
        self.lock_when_all_ready()?;
        if self.incarnation > 0 {
            return Ok(());
        }
        // the start-up lead left: what `timing.startup_ms` could lose
        let spare_ms = |now: u64| (self.epoch_ns as i64 - now as i64) as f64 / 1e6;
        eprintln!(
            "{}.{loop_name}: ready {:.1} ms before the epoch",
            self.service,
            spare_ms(monotonic_ns())
        );
        sleep_until(self.epoch_ns.saturating_sub(CONNECT_LEAD_NS));
        let locked = self.timing.lock().expect("timing lock").mlockall;
        let before = locked.then(rt::mapped_ranges);
        connect();
        progress.update_connections();
        let bytes = before.map_or(0, |b| rt::lock_mapped_since(&b));
        eprintln!(
            "{}.{loop_name}: connected {:.1} ms before the epoch ({} KiB mapped and locked)",
            self.service,
            spare_ms(monotonic_ns()),
            bytes / 1024
        );
        Ok(())
    }

    /// Counts one loop set up; the last one decides the memory lock, since
    /// only then is the process's whole footprint mapped.
    fn lock_when_all_ready(&self) -> Result<(), ProcessError> {
        if self.loops_pending.fetch_sub(1, Ordering::AcqRel) != 1 || self.rt == RtMode::Off {
            return Ok(());
        }
        // the heap its steps will hold, mapped now: the lock faults it in
        rt::grow_heap(self.heap_bytes.load(Ordering::Acquire) + HEAP_FLOOR_BYTES);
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
                })
                .map_err(|source| ProcessError::Spawn {
                    thread: "memory-lock".into(),
                    source,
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
    fn record_lock(&self, r: Result<(), rt::Refusal>, how: String) -> Result<(), ProcessError> {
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
    pub(crate) fn rt_cpus(&self) -> Vec<usize> {
        self.loops.iter().map(|n| n.cpu).collect()
    }

    /// The facts of loop `name` of the flight graph.
    pub fn loop_facts(&self, name: &str) -> Option<&LoopFacts> {
        self.loops.iter().find(|n| n.name == name)
    }

    /// The producer of `stream` in the flight graph.
    pub fn stream_facts(&self, stream: &str) -> Option<&StreamFacts> {
        self.streams.iter().find(|s| s.stream == stream)
    }

    /// Waits for a restart's memory lock and records it.
    pub(crate) fn join_late_lock(&self) -> Result<(), ProcessError> {
        let Some(t) = self.late_lock.lock().expect("late lock").take() else {
            return Ok(());
        };
        let (r, ns) = t
            .join()
            .map_err(|_| ProcessError::Panicked("memory-lock".into()))?;
        self.record_lock(r, format!("after the rejoin, {:.1} ms", ns as f64 / 1e6))
    }

    /// Applies the calling thread's real-time settings: the node's priority
    /// from the graph, on the scenario's CPU.
    pub fn apply_rt(&self, thread: &str) -> Result<(), ProcessError> {
        let node = self
            .loop_facts(thread)
            .ok_or_else(|| ProcessError::NoLoop(thread.to_string()))?;
        let req = RtRequest {
            enabled: self.rt != RtMode::Off,
            fifo_priority: node.priority,
            cpu: Some(node.cpu),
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
    fn record_loop(&self, name: &str, p: &Periodic, last_tick: u64) -> Result<(), ProcessError> {
        rt::set_other();
        let rep = p.timing.report(name, p.period_ns());
        eprintln!(
            "{}.{name}: {} jobs to tick {last_tick}, {} deadline misses, lateness p50 {:.1} µs p99 {:.1} µs max {:.1} µs, {} page faults",
            self.service,
            rep.jobs,
            rep.deadline_misses,
            rep.lateness.p50_ns as f64 / 1e3,
            rep.lateness.p99_ns as f64 / 1e3,
            rep.lateness.max_ns as f64 / 1e3,
            rep.page_faults
        );
        let dir = self.timing_dir()?;
        for (what, h) in [
            ("lateness", &p.timing.lateness),
            ("period", &p.timing.period),
            ("exec", &p.timing.exec),
        ] {
            let f = dir.join(format!("{}.{name}.{what}.hgrm", self.service));
            h.write_hgrm(&f).map_err(|source| ProcessError::Write {
                path: f.clone(),
                source,
            })?;
        }
        let mut t = self.timing.lock().expect("timing lock");
        t.loops.push(rep);
        t.last_ticks.push((name.to_string(), last_tick));
        Ok(())
    }

    /// Records one input stream's timing: its histograms as `.hgrm`
    /// files, its summary in `timing/<service>.json`.
    pub fn record_stream(
        &self,
        consumer: &str,
        hists: [(&str, &LatencyHist); 3],
        report: StreamReport,
    ) -> Result<(), ProcessError> {
        let dir = self.timing_dir()?;
        for (what, h) in hists {
            let f = dir.join(format!(
                "{}.{consumer}.{}.{what}.hgrm",
                self.service,
                hoverguard_schemas::file_stem(&report.stream)
            ));
            h.write_hgrm(&f).map_err(|source| ProcessError::Write {
                path: f.clone(),
                source,
            })?;
        }
        self.timing
            .lock()
            .expect("timing lock")
            .streams
            .push(report);
        Ok(())
    }

    pub fn record_end_to_end(&self, h: &LatencyHist) -> Result<(), ProcessError> {
        let f = self
            .timing_dir()?
            .join(format!("{}.end_to_end.hgrm", self.service));
        h.write_hgrm(&f).map_err(|source| ProcessError::Write {
            path: f.clone(),
            source,
        })?;
        // its buckets too: the bench merges flights' end to end
        let f = f.with_extension("counts");
        h.write_counts(&f).map_err(|source| ProcessError::Write {
            path: f.clone(),
            source,
        })?;
        self.timing.lock().expect("timing lock").end_to_end = Some(h.summary());
        Ok(())
    }

    pub(crate) fn timing_dir(&self) -> Result<PathBuf, ProcessError> {
        let d = self.out.join("timing");
        std::fs::create_dir_all(&d).map_err(|source| ProcessError::Create {
            path: d.clone(),
            source,
        })?;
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
    /// Beats sent after a release: the quantiles are walked every tenth.
    ticks_sent: u64,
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
            ticks_sent: 0,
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
        // a quantile walks the histogram's buckets: every ~200 ms, not every beat
        if self.ticks_sent.is_multiple_of(10) {
            self.last.lateness_p50_ns = p.timing.lateness.quantile_ns(0.5);
            self.last.lateness_p99_ns = p.timing.lateness.quantile_ns(0.99);
            self.last.exec_p99_ns = p.timing.exec.quantile_ns(0.99);
        }
        self.ticks_sent += 1;
        self.send(0)
    }

    /// The beat of a replacement that rejoined after the flight's last tick.
    pub fn flight_passed(&mut self, last_tick: u64) -> Result<(), TransportError> {
        self.last.last_tick = last_tick;
        self.send(0)
    }

    /// A heartbeat while the loop waits (throttled; errors are left to the
    /// next release's publish). True when one was sent.
    pub fn beat(&mut self) -> bool {
        if monotonic_ns().saturating_sub(self.last_ns) < Self::EVERY_NS {
            return false;
        }
        let _ = self.send(1);
        self.update_connections();
        true
    }

    pub fn update_connections(&self) {
        self.publisher.update_connections();
    }
}

/// The handoffs between nodes of one service, made before their threads
/// start and taken by the ports that use them.
#[derive(Default)]
pub(crate) struct Cells {
    writers: Mutex<Vec<(&'static str, CellWriter)>>,
    readers: Mutex<Vec<(&'static str, &'static str, CellReader)>>,
}

impl Cells {
    /// One handoff per stream of `local`, (stream, consumer, sample
    /// bytes): those whose producer and consumer share this service (the
    /// first such consumer; others read shared memory).
    pub(crate) fn new(local: &[(&'static str, &'static str, usize)]) -> Self {
        let c = Cells::default();
        for &(stream, consumer, bytes) in local {
            // a bulk sample (the depth image to the tracker, once a frame)
            // gets a ring of eight, enough for a restarted depth node to
            // redo the six frames `bulk/frame` keeps ahead of a restarted
            // tracker; a subscriber of its own would map the whole segment
            // again and buffer two
            let slots = if stream.starts_with(hoverguard_schemas::BULK_PREFIX) {
                8
            } else {
                16
            };
            let mut w = c.writers.lock().expect("cells");
            if w.iter().any(|(s, _)| *s == stream) {
                continue;
            }
            let (tx, rx) = tick_cell_of(sample_words(bytes), slots);
            w.push((stream, tx));
            c.readers
                .lock()
                .expect("cells")
                .push((stream, consumer, rx));
        }
        c
    }

    pub(crate) fn writer(&self, stream: &str) -> Option<CellWriter> {
        let mut w = self.writers.lock().expect("cells");
        let i = w.iter().position(|(s, _)| *s == stream)?;
        Some(w.swap_remove(i).1)
    }

    pub(crate) fn reader(&self, stream: &str, consumer: &str) -> Option<CellReader> {
        let mut r = self.readers.lock().expect("cells");
        let i = r
            .iter()
            .position(|(s, c, _)| *s == stream && *c == consumer)?;
        Some(r.swap_remove(i).2)
    }
}

pub(crate) fn sample_words(bytes: usize) -> usize {
    bytes.div_ceil(8)
}

/// What a service knows of one loop of the flight graph: enough to time
/// it, give it its real-time settings and keep its releases.
#[derive(Clone, Debug)]
pub struct LoopFacts {
    pub name: &'static str,
    /// The vehicle's (the plant's): it keeps its timer under an event trigger.
    pub vehicle: bool,
    pub due_at_next_release: bool,
    pub priority: i32,
    pub cpu: usize,
    /// The longest spin window of its inputs [ns] (0: it sleeps on their
    /// events; see `Graph::spins`).
    pub spin_ns: u64,
    /// The CPU its polling of each input may take, in millionths.
    pub spin_share_ppm: u64,
    /// The vehicle's: the ticks from its output to the input that answers
    /// it (`Graph::answer_ticks`), for its end to end.
    pub answer_ticks: Option<u64>,
    /// It serves the outside (`NodeDecl::outside`): a restart joins the
    /// flight at its next release, never redoes one.
    pub outside: bool,
}

/// The producer of one stream of the flight graph.
#[derive(Clone, Debug)]
pub struct StreamFacts {
    pub stream: &'static str,
    pub producer: &'static str,
    /// The producer's `lead_ticks`.
    pub lead: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every field away from its default, and every field at it.
    #[test]
    fn service_args_written_parse_back_to_themselves() {
        let full = ServiceArgs {
            scenario: PathBuf::from("/tmp/a run/scenario.toml"),
            controller: Law::Ftc2,
            seed: 18_446_744_073_709_551_615,
            rng: RngKind::Simulink,
            epoch_ns: 123_456_789_012,
            run: "r1f2".into(),
            out: PathBuf::from("out/launch"),
            rt: RtMode::Require,
            schema_version: SCHEMA_VERSION + 1,
            incarnation: 3,
            restore: Some(PathBuf::from("out/launch/restore/plant.3.json")),
            time_scale: 4,
        };
        let plain = ServiceArgs {
            schema_version: SCHEMA_VERSION,
            incarnation: 0,
            restore: None,
            time_scale: 1,
            rt: RtMode::Auto,
            ..full.clone()
        };
        for a in [full, plain] {
            let argv = std::iter::once("plant".to_string()).chain(a.to_args());
            assert_eq!(ServiceArgs::try_parse_from(argv).unwrap(), a);
        }
    }
}
