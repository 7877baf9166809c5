//! Adding a node takes its file and one graph entry. This test adds two: a
//! node that publishes a new stream, the altitude error z − y_v, and one in
//! the same service that consumes it (through the in-process handoff) and
//! publishes its running statistics. Both fly in lockstep and as a sixth
//! process beside the five services, and agree bit for bit.
//!
//! `harness = false`: the test binary is also that sixth service, when
//! started with `HOVERGUARD_AS_SERVICE=probe`.

use hoverguard_runtime::clock::monotonic_ns;
use hoverguard_runtime::space::{new_run_id, RunSpace};
use hoverguard_runtime::transport::{Subscriber, Transport};
use hoverguard_runtime::TickCtx;
use hoverguard_schemas::{sample, Header, PlantTruth, Sample, VisionPose, LIMITS, SCHEMA_VERSION};
use hoverguard_services::flight::flight_graph;
use hoverguard_services::ftc_control::Law;
use hoverguard_services::graph::{Class, Graph, NodeDecl, Period};
use hoverguard_services::node::{Node, NodeError, NodeState, RunArgs};
use hoverguard_services::rng::RngKind;
use hoverguard_services::scenario::Scenario;
use hoverguard_services::sim::Flight;
use iceoryx2::prelude::ZeroCopySend;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::{Child, Command, ExitCode, Stdio};
use std::time::Duration;

/// The new stream: the altitude error of tick k.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable,
)]
#[repr(C)]
#[type_name("hoverguard_test::AltitudeError")]
struct AltitudeError {
    header: Header,
    error: f64,
}
sample!(AltitudeError, "altitude_error", [error]);

/// Its consumer's output: the largest |error| so far and the ticks counted.
#[derive(
    Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable,
)]
#[repr(C)]
#[type_name("hoverguard_test::ErrorStats")]
struct ErrorStats {
    header: Header,
    max_abs: f64,
    ticks: u64,
}
sample!(ErrorStats, "error_stats", [max_abs]);

struct ErrorNode;

impl Node for ErrorNode {
    type In = (PlantTruth, VisionPose);
    type Out = (AltitudeError,);
    type State = ();

    fn new(_s: &Scenario, _a: &RunArgs) -> Result<Self, NodeError> {
        Ok(Self)
    }

    fn step(
        &mut self,
        _ctx: &TickCtx<'_>,
        (x, p): (&PlantTruth, &VisionPose),
        (e,): (&mut AltitudeError,),
    ) {
        e.error = x.z - p.y_v;
    }
}

#[derive(Default)]
struct StatsNode {
    max_abs: f64,
    ticks: u64,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
#[repr(C)]
struct StatsState {
    max_abs: f64,
    ticks: u64,
}

impl Node for StatsNode {
    type In = (AltitudeError,);
    type Out = (ErrorStats,);
    type State = StatsState;

    fn new(_s: &Scenario, _a: &RunArgs) -> Result<Self, NodeError> {
        Ok(Self::default())
    }

    fn step(&mut self, _ctx: &TickCtx<'_>, (e,): (&AltitudeError,), (o,): (&mut ErrorStats,)) {
        self.max_abs = self.max_abs.max(e.error.abs());
        self.ticks += 1;
        o.max_abs = self.max_abs;
        o.ticks = self.ticks;
    }
}

impl NodeState<StatsNode> for StatsState {
    fn of(n: &StatsNode) -> Self {
        StatsState {
            max_abs: n.max_abs,
            ticks: n.ticks,
        }
    }

    fn restore_into(&self, n: &mut StatsNode) {
        n.max_abs = self.max_abs;
        n.ticks = self.ticks;
    }
}

/// The flight graph plus the two entries.
fn graph() -> Graph {
    flight_graph()
        .with(NodeDecl::of::<ErrorNode>(
            "error",
            "probe",
            Period::Tick,
            60,
            Class::Slow,
        ))
        .with(NodeDecl::of::<StatsNode>(
            "stats",
            "probe",
            Period::Tick,
            70,
            Class::Slow,
        ))
}

fn scenario() -> Scenario {
    Scenario::load("bebop-hover")
        .unwrap()
        .with_sets(&[
            "duration_s=3".into(),
            "metric.rmse_from_s=0".into(),
            "metric.rmse_to_s=3".into(),
        ])
        .unwrap()
}

const LAW: Law = Law::Ftc1;
const SEED: u64 = 4;

/// The lockstep flight of the extended graph: the trace of the five
/// services is untouched, and the new streams follow from it.
fn lockstep() -> (Vec<f64>, ErrorStats) {
    let s = scenario();
    let g = graph();
    g.validate(&s, "test").unwrap();
    let base = {
        let mut f = Flight::new(&flight_graph(), &s, &[(LAW, SEED)], RngKind::Pcg, true).unwrap();
        f.run(0, f.last_tick());
        f.finish().pop().unwrap().trace.unwrap()
    };
    let mut f = Flight::new(&g, &s, &[(LAW, SEED)], RngKind::Pcg, true).unwrap();
    let mut errors = Vec::new();
    for k in 0..=f.last_tick() {
        f.run(k, k);
        errors.push(f.sample::<AltitudeError>(0).error);
    }
    let stats = f.sample::<ErrorStats>(0);
    let trace = f.finish().pop().unwrap().trace.unwrap();
    assert_eq!(
        trace, base,
        "the extra nodes change nothing they do not own"
    );
    for (k, r) in trace.iter().enumerate() {
        assert_eq!(errors[k].to_bits(), (r.z - r.y_v).to_bits(), "tick {k}");
    }
    let max = errors.iter().fold(0.0f64, |m, e| m.max(e.abs()));
    assert_eq!((stats.max_abs, stats.ticks), (max, trace.len() as u64));
    assert!(max > 0.0, "the error stream carries something");
    (errors, stats)
}

fn service_args(scenario: &str, epoch_ns: u64, run: &str, out: &str) -> Vec<String> {
    use hoverguard_services::ftc_control::Law;
    use hoverguard_services::process::host::{RtMode, ServiceArgs};
    use hoverguard_services::rng::RngKind;
    ServiceArgs {
        scenario: scenario.into(),
        controller: Law::Ftc1,
        seed: 4,
        rng: RngKind::Pcg,
        epoch_ns,
        run: run.into(),
        out: out.into(),
        rt: RtMode::Off,
        schema_version: hoverguard_schemas::SCHEMA_VERSION,
        incarnation: 0,
        restore: None,
        time_scale: 1,
    }
    .to_args()
}

/// The five service binaries plus this one as `probe`, on one epoch; the
/// test reads the new streams over iceoryx2 as any outside client would.
fn processes(want_errors: &[f64], want_stats: ErrorStats) {
    let s = scenario();
    let dir = std::env::temp_dir().join(format!("hoverguard-extra-node-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("scenario.toml");
    std::fs::write(&file, s.to_toml()).unwrap();
    let run = new_run_id(std::process::id(), monotonic_ns());
    let space = RunSpace::open(&run).unwrap();
    let t = Transport::new("hoverguard.test", &space, SCHEMA_VERSION).unwrap();
    let mut errors: Subscriber<AltitudeError> = t.subscriber(LIMITS.monitor_buffer).unwrap();
    let mut stats: Subscriber<ErrorStats> = t.subscriber(LIMITS.monitor_buffer).unwrap();
    let epoch = monotonic_ns() + 1_500_000_000;
    let args = service_args(file.to_str().unwrap(), epoch, &run, dir.to_str().unwrap());
    let bins: [(&str, PathBuf); 6] = [
        ("plant", env!("CARGO_BIN_EXE_plant").into()),
        ("sensors", env!("CARGO_BIN_EXE_sensors").into()),
        ("slam_bridge", env!("CARGO_BIN_EXE_slam_bridge").into()),
        (
            "fault_detection",
            env!("CARGO_BIN_EXE_fault_detection").into(),
        ),
        ("ftc_control", env!("CARGO_BIN_EXE_ftc_control").into()),
        ("probe", std::env::current_exe().unwrap()),
    ];
    let mut kids: Vec<(&str, Child)> = bins
        .iter()
        .map(|(n, b)| {
            let log = std::fs::File::create(dir.join(format!("{n}.log"))).unwrap();
            let child = Command::new(b)
                .args(&args)
                .env("HOVERGUARD_AS_SERVICE", n)
                .stdin(Stdio::null())
                .stdout(log.try_clone().unwrap())
                .stderr(log)
                .spawn()
                .unwrap();
            (*n, child)
        })
        .collect();
    let mut got_errors: BTreeMap<u64, f64> = BTreeMap::new();
    let mut last_stats = None;
    let give_up = monotonic_ns() + 60_000_000_000;
    let mut buf = Vec::new();
    let mut buf2 = Vec::new();
    loop {
        buf.clear();
        errors.drain(&mut buf).unwrap();
        for e in &buf {
            got_errors.insert(e.header().tick, e.error);
        }
        buf2.clear();
        stats.drain(&mut buf2).unwrap();
        if let Some(s) = buf2.last() {
            last_stats = Some(*s);
        }
        let all_done = kids
            .iter_mut()
            .all(|(_, c)| c.try_wait().unwrap().is_some());
        if all_done || monotonic_ns() > give_up {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let mut failed = Vec::new();
    for (n, c) in &mut kids {
        let _ = c.kill();
        let st = c.wait().unwrap();
        if !st.success() {
            let log = std::fs::read_to_string(dir.join(format!("{n}.log"))).unwrap_or_default();
            failed.push(format!("{n}: {st}\n{log}"));
        }
    }
    assert!(failed.is_empty(), "services failed:\n{}", failed.join("\n"));
    assert_eq!(
        got_errors.len(),
        want_errors.len(),
        "one error sample per tick"
    );
    for (k, e) in &got_errors {
        assert_eq!(
            e.to_bits(),
            want_errors[*k as usize].to_bits(),
            "altitude_error of tick {k}"
        );
    }
    let st = last_stats.expect("error_stats samples arrived");
    assert_eq!(
        (st.max_abs, st.ticks),
        (want_stats.max_abs, want_stats.ticks)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

fn main() -> ExitCode {
    if let Ok(service) = std::env::var("HOVERGUARD_AS_SERVICE") {
        if service == "probe" {
            return hoverguard_services::process::main_with("probe", graph());
        }
        eprintln!("HOVERGUARD_AS_SERVICE={service}: this binary hosts only `probe`");
        return ExitCode::from(2);
    }
    let (errors, stats) = lockstep();
    println!("test a_new_node_flies_in_lockstep ... ok");
    processes(&errors, stats);
    println!("test a_new_node_flies_as_a_process ... ok");
    ExitCode::SUCCESS
}
