//! `runtime attach RUN`: a supervisor adopts a flight whose launcher left
//! (a closed terminal, SIGKILL, `--detach`). It reads the flight from its
//! keeper's spool from the start, so the trace, the notes and the report
//! are those of an unbroken run, and then supervises and reports as
//! `launch` does.

use super::flight::{Io, Launch, LaunchArgs, SetUp};
use super::inject::Injector;
use super::keep::{self, registry_of};
use super::monitor::Monitor;
use super::supervise::{EventLog, FlightClock, Supervisor};
use crate::args::Usage;
use anyhow::{anyhow, Context, Result};
use hoverguard_runtime::clock::monotonic_ns;
use hoverguard_runtime::group;
use hoverguard_runtime::keeper::{KeeperClient, KeeperError};
use hoverguard_runtime::signals;
use hoverguard_runtime::space::RunSpace;
use hoverguard_runtime::transport::Transport;
use hoverguard_schemas::SCHEMA_VERSION;
use hoverguard_services::flight::graph_of;
use hoverguard_services::graph::Graph;
use hoverguard_services::scenario::Scenario;
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Adopts flight `run` in the foreground; its exit code, as `launch`'s.
pub fn attach(run: &str, json: bool) -> Result<i32> {
    signals::install();
    signals::install_hangup();
    let reg = registry_of(run)?;
    if reg["attached"] == true {
        return Err(Usage(format!(
            "RUN {run}: attached to supervisor pid {}; a flight takes one supervisor at a time",
            reg["supervisor_pid"]
        ))
        .into());
    }
    let out = PathBuf::from(
        reg["out"]
            .as_str()
            .ok_or_else(|| anyhow!("the registry of {run} names no `out`"))?,
    );
    let a = args_of(&reg, &out, json)?;
    let logged = read_events(&out.join("events.jsonl"))?;
    let graph = graph_of(&a.scenario);
    let mut l = Launch::adopt(&a, graph, &reg, &logged)?;
    let mut inj = Injector::new(&a.scenario, a.scenario.timing.pin_cpu())
        .recording(&out, a.scenario.tick_s());
    let now_s = l.clock.flight_s(monotonic_ns());
    inj.skip_past(now_s, &logged, &mut l.sup.events);
    l.fly_to_end(inj)
}

/// The launch a registry's flight was started with, its scenario as
/// written to its `--out`.
fn args_of(reg: &Value, out: &Path, json: bool) -> Result<LaunchArgs> {
    let file = out.join("scenario.toml");
    let scenario = Scenario::load(&file.display().to_string())?;
    let l = &reg["launch"];
    let field = |k: &str| -> Result<Value> {
        l.get(k)
            .cloned()
            .ok_or_else(|| anyhow!("the flight's registry has no `launch.{k}`"))
    };
    Ok(LaunchArgs {
        scenario,
        law: serde_json::from_value(field("controller")?).context("launch.controller")?,
        seed: serde_json::from_value(field("seed")?).context("launch.seed")?,
        rng: serde_json::from_value(field("rng")?).context("launch.rng")?,
        rt: serde_json::from_value(field("rt")?).context("launch.rt")?,
        time_scale: serde_json::from_value(field("time_scale")?).context("launch.time_scale")?,
        out: out.to_path_buf(),
        json,
        detach: false,
        trace: false,
        // a registry from before the MCAP: written, as by a launch of today
        mcap: l.get("mcap").and_then(Value::as_bool).unwrap_or(true),
    })
}

/// Every event logged so far, one object a line; a cut last line is left out.
fn read_events(path: &Path) -> Result<Vec<Value>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    Ok(text
        .lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .filter(Value::is_object)
        .collect())
}

impl<'a> Launch<'a> {
    /// The supervisor of a flight an earlier one left: connected to its
    /// keeper (refused, exit 2, while another is attached), its monitor
    /// rebuilt from the spool, its counts from the events.
    fn adopt(a: &'a LaunchArgs, graph: Graph, reg: &Value, logged: &[Value]) -> Result<Self> {
        let (s, out) = (&a.scenario, &a.out);
        let run = reg["run"].as_str().unwrap_or_default().to_string();
        let keeper_pid = reg["keeper_pid"].as_u64().unwrap_or(0) as u32;
        let mut keeper = KeeperClient::connect(&run, keeper_pid)?;
        let taken = match keeper.taken() {
            Err(KeeperError::Refused(why)) => return Err(Usage(format!("RUN {run}: {why}")).into()),
            r => r?,
        };
        let pids: Vec<(String, u32)> = (keeper.pids()?.into_iter())
            .filter(|(_, _, running)| *running)
            .map(|(n, p, _)| (n, p))
            .collect();
        let space = RunSpace::open(&run)?;
        check_services(&pids, keeper_pid, &run, &space)?;
        let running: Vec<String> = pids.iter().map(|(n, _)| n.clone()).collect();
        // a dead launcher's ports hold their slots until removed
        let cleaned = group::remove_dead_nodes_named(space.config(), "hoverguard.launcher");
        let transport = Transport::new("hoverguard.launcher", &space, SCHEMA_VERSION)?;
        let mcap = super::flight::open_mcap(a, &run)?;
        let mon = Monitor::new(&transport, &graph, s, out, Some(logged), mcap)?;
        let clock = FlightClock {
            epoch_ns: reg["epoch_ns"].as_u64().unwrap_or(0),
            scale: a.time_scale,
        };
        let events_file = out.join("events.jsonl");
        let events = EventLog::append(&events_file, clock)
            .with_context(|| format!("cannot append to {}", events_file.display()))?;
        let mut sup = Supervisor::new(&graph, s, (clock.epoch_ns, out), events);
        sup.adopt(logged, &taken, &running);
        let rt = &reg["realtime"];
        let setup = SetUp {
            lock: None,
            scenario_file: out.join("scenario.toml"),
            warnings: serde_json::from_value(rt["warnings"].clone()).unwrap_or_default(),
            dma: None,
            dma_held: rt["dma_held"] == true,
            run: run.clone(),
            space,
        };
        let io = Io {
            mon,
            _transport: transport,
        };
        let mut l = Self::assemble(a, graph, setup, io, sup, keeper, clock);
        l.exits = taken;
        l.send_status(true);
        let written = l.io().mon.written;
        let at_s = clock.flight_s(monotonic_ns());
        l.sup.events.emit(
            "attached",
            json!({"supervisor_pid": std::process::id(), "trace_rows_before": written,
                   "exits_before": l.exits.len(), "dead_nodes_cleaned": cleaned,
                   "services_checked": pids.iter().cloned().collect::<BTreeMap<_, _>>()}),
        );
        if !a.json {
            eprintln!(
                "attach: {} · {} · seed {} · run {run} adopted at t {at_s:.1} s ({written} trace rows written before)",
                s.name,
                a.law.name(),
                a.seed
            );
        }
        Ok(l)
    }
}

/// Each running service the keeper names is that service: its keeper's
/// child, running its binary for this run (through a pidfd), with a live
/// iceoryx2 node. A flight whose processes are not what its keeper says is
/// not adopted.
fn check_services(pids: &[(String, u32)], keeper: u32, run: &str, space: &RunSpace) -> Result<()> {
    let t0 = std::time::Instant::now();
    for (name, pid) in pids {
        let check = || -> Result<(), String> {
            group::identify(*pid, keeper, &[name, "--run", run]).map_err(|e| e.to_string())?;
            match keep::without_node(space, &[name.as_str()]).is_empty() {
                true => Ok(()),
                false => Err(format!("pid {pid} has no live iceoryx2 node")),
            }
        };
        // a replacement spawned just before the launcher left may not have
        // exec'd or set up yet: up to 2 s for all
        let mut r = check();
        while r.is_err() && t0.elapsed() < std::time::Duration::from_secs(2) {
            std::thread::sleep(std::time::Duration::from_millis(20));
            r = check();
        }
        r.map_err(|why| anyhow!("service `{name}` of run {run}: {why}; not adopted"))?;
    }
    Ok(())
}
