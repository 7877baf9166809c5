//! The generic service process: it hosts the graph's nodes of one service,
//! each on a periodic thread, over the iceoryx2 transport. It knows no
//! control: the nodes are the same impls the lockstep flight runs.
//!
//! Every service binary takes the same arguments from the launcher (the
//! resolved scenario file, law, seed, epoch, run id, output folder) and
//! writes `timing/<service>.json` plus `.hgrm` histograms when it ends.

pub mod error;
pub mod host;
mod outside;
pub mod ports;
pub mod runner;

use crate::check::ScenarioError;
use crate::flight::flight_graph;
use crate::graph::{Graph, NodeDecl};
use crate::scenario::Scenario;
use clap::Parser;
use error::ProcessError;
use host::Cells;
use host::{Host, RtMode, ServiceArgs, ServiceTiming};
use hoverguard_runtime::clock::monotonic_ns;
use hoverguard_runtime::errors::Chain;
use hoverguard_runtime::group::EXIT_LET_STOP;
use hoverguard_runtime::record::{record_path, RecordWriter};
use hoverguard_runtime::restore::{RestoreError, RestoreFile};
use hoverguard_runtime::rt::{self};
use hoverguard_runtime::signals;
use hoverguard_runtime::space::{RunSpace, SpaceError};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::AtomicUsize;
use std::sync::Mutex;

/// Why a service could not start.
#[derive(Debug, thiserror::Error)]
enum LoadError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error("--run")]
    Space(#[from] SpaceError),
    #[error("the flight graph has no node in service `{0}`")]
    NoNodes(&'static str),
    #[error("--restore")]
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
) -> Result<(Host, Graph), LoadError> {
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
    let cells = Cells::new(&graph.local_edges(service));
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
    let host = Host {
        service,
        loops: graph.loop_facts(&scenario),
        streams: graph.stream_facts(),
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
        time_scale: a.time_scale,
        started_ns,
        restore,
        schedule,
        last_tick,
        scenario,
        space,
        loops_pending: AtomicUsize::new(loops),
        heap_bytes: AtomicUsize::new(0),
        late_lock: Mutex::new(None),
        record: None,
        timing: Mutex::new(ServiceTiming {
            service: service.to_string(),
            pid: std::process::id(),
            ..Default::default()
        }),
    };
    Ok((host, graph))
}

fn write_timing(ctx: &Host) -> Result<(), ProcessError> {
    let t = ctx.timing.lock().expect("timing lock").clone();
    let f = ctx.timing_dir()?.join(format!("{}.json", ctx.service));
    let text = serde_json::to_string_pretty(&t).map_err(ProcessError::Timing)? + "\n";
    hoverguard_runtime::files::write_atomic(&f, text.as_bytes())
        .map_err(|source| ProcessError::Write { path: f, source })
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
    let (mut ctx, graph) = match load(service, graph, &args, started_ns) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("{service}: error: {}", Chain(&e));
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
    let path = record_path(&ctx.out, service, ctx.incarnation);
    let record = match RecordWriter::create(&path, service, ctx.incarnation) {
        Ok(w) => w,
        Err(e) => {
            eprintln!("{service}: error: {}", Chain(&e));
            return ExitCode::from(1);
        }
    };
    ctx.record = record.recorder();
    let r = runner::host(&ctx, &graph).and(ctx.join_late_lock());
    // the end entry once every loop's recorder is gone
    ctx.record = None;
    let rec = record.finish().map_err(ProcessError::Record);
    let w = write_timing(&ctx);
    match r.and(w).and(rec) {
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
        Err(e) if e.is_stop() => {
            eprintln!("{service}: stopped by request");
            ExitCode::SUCCESS
        }
        Err(e @ ProcessError::LetStop { .. }) => {
            eprintln!("{service}: stopped: {}", Chain(&e));
            ExitCode::from(EXIT_LET_STOP)
        }
        Err(e) => {
            eprintln!("{service}: error: {}", Chain(&e));
            ExitCode::from(if e.is_bad_input() { 2 } else { 1 })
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
