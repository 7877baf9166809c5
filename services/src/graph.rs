//! The flight graph as data: which nodes exist, which service (process)

//! hosts each, its loop's period and phase, its FIFO priority class, and the

//! streams that connect them (from each node's typed inputs and outputs).

//!

//! Both executors, the launcher and the tests take everything from here:

//! the schedule, the lockstep order, the phase-chain check, the services,

//! their stop order, and the streams a monitor records.

use crate::node::{Bus, NodeError, RunArgs};

use crate::check::ScenarioError;

use crate::process::host::{Host, LoopFacts, StreamFacts};

use crate::scenario::Scenario;

use hoverguard_runtime::{LoopId, LoopSpec, Schedule, Task};

use std::collections::BTreeMap;

use std::sync::Arc;

/// Which of the scenario's periods a loop runs at.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Period {
    /// The base tick (`tick_ns`, 100 Hz).
    Tick,
    /// The outer loop (`outer_period_ns`).
    Outer,
    /// The shared altimeter sample (`shared_period_ns`).
    Shared,
    /// The camera's frames (`slam.rate_hz`).
    Frame,
}

impl Period {
    pub fn ns(self, s: &Scenario) -> u64 {
        match self {
            Period::Tick => s.tick_ns,
            Period::Outer => s.outer_period_ns,
            Period::Shared => s.shared_period_ns,
            Period::Frame => s.slam.frame_period_ns(),
        }
    }
}

/// SCHED_FIFO class of a node's thread: `timing.fifo_priority_fast` (the
/// 100 Hz chain) or `timing.fifo_priority_slow`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Class {
    Fast,
    Slow,
    /// Not the flight's control: SCHED_OTHER, off the control CPU where
    /// there is another (the `mavlink` endpoint).
    Background,
}

/// The CPU a spinning loop may spend polling, in millionths: 2 %.
pub const SPIN_SHARE_PPM: u64 = 20_000;

/// One entry of the graph: a node, its loop and its host.
#[derive(Clone)]
pub struct NodeDecl {
    /// Node name, also the name of its loop.
    pub name: &'static str,
    /// The service (process) that hosts it.
    pub service: &'static str,
    pub period: Period,
    /// Default wake-up offset inside the tick [µs]; `timing.phase_us.<name>` overrides it.
    pub phase_us: u64,
    pub class: Class,
    /// It simulates the vehicle (the plant), which is not code of the flight
    /// computer: its thread runs on another CPU than the control threads,
    /// where there is one, so that a fault on the control CPU (a `cpu_hog`)
    /// does not also stop the vehicle's physics.
    pub vehicle: bool,
    /// Its job is due at its loop's next release, not at the end of its
    /// tick: a leading node's, or one whose only consumers lead (the camera).
    pub due_at_next_release: bool,
    /// 0, or for a leading node: the outputs of its step at release r are
    /// the samples of tick r + `lead_ticks` (1 for the plant; the tracked
    /// vision node's `slam.latency_s`, set by [`Graph::for_scenario`]). At
    /// most the spacing of its loop's releases.
    pub lead_ticks: u64,
    /// Its Logical Execution Time in whole ticks under `timing.semantics =
    /// "let"`; None: the spacing of its loop's releases (one period,
    /// rounded down to whole ticks). A node that leads of itself (the plant,
    /// the tracker) keeps its own lead as its LET.
    pub let_ticks: Option<u64>,
    /// Under LET (set by `Graph::for_scenario`): its outputs wait in a
    /// stage for their tick in lockstep, and a process sends them as soon
    /// as they are made, stamped with their tick.
    pub under_let: bool,
    /// Under LET, what it does on an overrun (`timing.on_overrun.<name>`).
    pub on_overrun: crate::scenario::Overrun,
    /// It serves the outside (a ground station) and makes no sample of
    /// the flight: only the processes run it, never the lockstep.
    pub outside: bool,
    pub kind: Arc<dyn NodeKind>,
}

impl NodeDecl {
    /// Marks the node as the vehicle's (see [`NodeDecl::vehicle`]).
    pub fn on_vehicle(mut self) -> Self {
        self.vehicle = true;
        self
    }

    /// Marks the node as the outside's (see [`NodeDecl::outside`]).
    pub fn for_outside(mut self) -> Self {
        self.outside = true;
        self
    }

    /// Declares its LET in whole ticks (see [`NodeDecl::let_ticks`]).
    pub fn with_let_ticks(mut self, ticks: u64) -> Self {
        self.let_ticks = Some(ticks);
        self
    }

    /// Makes its job due at its next release (see [`NodeDecl::due_at_next_release`]).
    pub fn due_at_next_release(mut self) -> Self {
        self.due_at_next_release = true;
        self
    }

    pub fn inputs(&self) -> Vec<&'static str> {
        self.kind.inputs()
    }

    pub fn outputs(&self) -> Vec<&'static str> {
        self.kind.outputs()
    }
}

/// A loop without a node of its own: a sub-rate a node checks with `ctx.due`.
#[derive(Clone, Debug)]
pub struct SubLoop {
    pub name: &'static str,
    pub period: Period,
    /// Its phase is its owner's.
    pub owner: &'static str,
}

/// One node's place in a lockstep batch: the flights, each with its bus,
/// and how its outputs reach them.
pub struct BatchOf<'a> {
    pub s: &'a Scenario,
    pub flights: &'a [RunArgs],
    pub buses: &'a [Bus],
    /// Outputs staged until their tick's release (a leading node slower than the tick).
    pub staged: bool,
    /// Ticks from a step to its outputs' tick.
    pub lead_ticks: u64,
}

/// How a check of the graph names what is wrong: at a field, why.
type Bad<'a> = &'a dyn Fn(&str, String) -> ScenarioError;

/// The nodes and sub-rates of a flight.
#[derive(Clone)]
pub struct Graph {
    pub nodes: Vec<NodeDecl>,
    pub sub_loops: Vec<SubLoop>,
}

impl Graph {
    /// Its services, in the order of its nodes.
    pub fn service_names(&self) -> Vec<&'static str> {
        let mut v: Vec<&'static str> = Vec::new();
        for n in &self.nodes {
            if !v.contains(&n.service) {
                v.push(n.service);
            }
        }
        v
    }

    /// (producer loop, lead) of `stream` in `schedule`.
    pub fn source(&self, schedule: &Schedule, stream: &str) -> Option<(LoopId, u64)> {
        let p = &self.nodes[self.producer(stream)?];
        Some((schedule.id(p.name).ok()?, p.lead_ticks))
    }
}

/// A node's place in a resolved graph.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Edge {
    pub stream: &'static str,
    pub producer: usize,
    pub consumer: usize,
}

impl Graph {
    /// Adds a node (a test's, or an extension's).
    pub fn with(mut self, n: NodeDecl) -> Self {
        self.nodes.push(n);
        self
    }

    pub fn node(&self, name: &str) -> Option<&NodeDecl> {
        self.nodes.iter().find(|n| n.name == name)
    }

    /// The ticks between node `from`'s output of tick k and its input of
    /// tick k + d that has seen it on every path through the nodes of its
    /// own period: the longest sum of leads along such a path back (0 under
    /// synchronous semantics; for the plant under LET 2, the sensors' and the
    /// inner loop's, where the inner loop's own read of truth takes 1). None
    /// when no path returns.
    pub fn answer_ticks(&self, from: &str) -> Option<u64> {
        let start = self.nodes.iter().position(|n| n.name == from)?;
        // depth first over simple paths: the graph has a few nodes
        fn walk(g: &Graph, start: usize, at: usize, d: u64, seen: &mut Vec<usize>) -> Option<u64> {
            let mut back = None::<u64>;
            for o in g.nodes[at].outputs() {
                for (c, n) in g.nodes.iter().enumerate() {
                    if !n.inputs().contains(&o) || seen.contains(&c) {
                        continue;
                    }
                    let found = if c == start {
                        Some(d)
                    } else if n.period == g.nodes[start].period {
                        seen.push(c);
                        let f = walk(g, start, c, d + n.lead_ticks, seen);
                        seen.pop();
                        f
                    } else {
                        None
                    };
                    back = back.max(found);
                }
            }
            back
        }
        walk(self, start, start, 0, &mut vec![])
    }

    /// The node that publishes `stream`.
    pub fn producer(&self, stream: &str) -> Option<usize> {
        self.nodes
            .iter()
            .position(|n| n.outputs().contains(&stream))
    }

    /// Every stream between two nodes.
    pub fn edges(&self) -> Vec<Edge> {
        let mut e = Vec::new();
        for (c, n) in self.nodes.iter().enumerate() {
            for s in n.inputs() {
                if let Some(p) = self.producer(s) {
                    e.push(Edge {
                        stream: s,
                        producer: p,
                        consumer: c,
                    });
                }
            }
        }
        e
    }

    /// The facts a service keeps of every loop (see [`LoopFacts`]).
    pub fn loop_facts(&self, s: &Scenario) -> Vec<LoopFacts> {
        self.nodes
            .iter()
            .map(|n| LoopFacts {
                name: n.name,
                vehicle: n.vehicle,
                outside: n.outside,
                due_at_next_release: n.due_at_next_release,
                priority: self.priority(s, n),
                cpu: self.cpu(s, n),
                spin_ns: if self.spins(s, n) {
                    s.timing.spin_us * 1000
                } else {
                    0
                },
                // the loop's 2 % shared by its inputs
                spin_share_ppm: SPIN_SHARE_PPM / n.inputs().len().max(1) as u64,
                answer_ticks: n.vehicle.then(|| self.answer_ticks(n.name)).flatten(),
            })
            .collect()
    }

    /// Whether node `n` polls for its inputs in a learnt window
    /// (`timing.spin_us` > 0): a loop of the 100 Hz chain whose every input
    /// comes from another CPU. A SCHED_FIFO thread that polls holds its CPU
    /// from every thread of its priority and lower, so a loop with a producer
    /// on its own CPU (the inner loop: the sensors' altimeter) would delay
    /// that producer by its window; and a hop on one CPU has no halted vCPU
    /// to wake.
    pub fn spins(&self, s: &Scenario, n: &NodeDecl) -> bool {
        let cpu = self.cpu(s, n);
        let inputs = n.inputs();
        s.timing.spin_us > 0
            && n.class == Class::Fast
            && !n.outside
            && !inputs.is_empty()
            && inputs.iter().all(|i| {
                self.producer(i)
                    .is_some_and(|p| self.cpu(s, &self.nodes[p]) != cpu)
            })
    }

    /// Every stream with its producer (see [`StreamFacts`]).
    pub fn stream_facts(&self) -> Vec<StreamFacts> {
        self.nodes
            .iter()
            .flat_map(|n| {
                n.outputs().into_iter().map(|stream| StreamFacts {
                    stream,
                    producer: n.name,
                    lead: n.lead_ticks,
                })
            })
            .collect()
    }

    /// (stream, consumer, sample bytes) of each edge inside `service`.
    pub fn local_edges(&self, service: &str) -> Vec<(&'static str, &'static str, usize)> {
        self.edges()
            .into_iter()
            .filter(|e| {
                self.nodes[e.producer].service == service
                    && self.nodes[e.consumer].service == service
            })
            .map(|e| {
                let size = self.nodes[e.producer]
                    .kind
                    .output_size(e.stream)
                    .unwrap_or(0);
                (e.stream, self.nodes[e.consumer].name, size)
            })
            .collect()
    }

    /// The phase of node `n` under scenario `s` [ns].
    pub fn phase_ns(&self, s: &Scenario, n: &NodeDecl) -> u64 {
        s.timing.phase_us.get(n.name).copied().unwrap_or(n.phase_us) * 1000
    }

    /// The FIFO priority of node `n` under scenario `s`: `timing.priority.<loop>`,
    /// else its class's.
    pub fn priority(&self, s: &Scenario, n: &NodeDecl) -> i32 {
        s.timing
            .priority
            .get(n.name)
            .copied()
            .unwrap_or(match n.class {
                Class::Fast => s.timing.fifo_priority_fast,
                Class::Slow => s.timing.fifo_priority_slow,
                Class::Background => 0,
            })
    }

    /// The CPU of node `n`'s thread: `timing.cpu_of.<loop>`, else for the
    /// vehicle's node the CPU before the control CPU (on two CPUs, the other
    /// one), else `timing.cpu`, else the last CPU.
    pub fn cpu(&self, s: &Scenario, n: &NodeDecl) -> usize {
        s.timing.cpu_of.get(n.name).copied().unwrap_or_else(|| {
            let control = s.timing.pin_cpu();
            let cpus = hoverguard_runtime::rt::cpu_count();
            if (n.vehicle || n.class == Class::Background) && cpus >= 2 {
                (control + cpus - 1) % cpus
            } else {
                control
            }
        })
    }

    /// The resolved table, one row per node, for people to read.
    pub fn table(&self, s: &Scenario) -> String {
        use std::fmt::Write;
        let mut o = String::new();
        let _ = writeln!(
            o,
            "{:<10}{:<17}{:>12}{:>10}{:>6}{:>5}  {:<36}writes",
            "node", "service", "period", "phase", "FIFO", "CPU", "reads"
        );
        for n in &self.nodes {
            let lead = if n.lead_ticks > 0 {
                format!(
                    " (leads {} tick{})",
                    n.lead_ticks,
                    if n.lead_ticks == 1 { "" } else { "s" }
                )
            } else {
                String::new()
            };
            let on = n.on_overrun;
            let lead = if on != crate::scenario::Overrun::Hold {
                format!("{lead}, on overrun: {}", on.label())
            } else {
                lead
            };
            let _ = writeln!(
                o,
                "{:<10}{:<17}{:>9.3} ms{:>7} µs{:>6}{:>5}  {:<36}{}{lead}",
                n.name,
                n.service,
                n.period.ns(s) as f64 / 1e6,
                self.phase_ns(s, n) / 1000,
                self.priority(s, n),
                self.cpu(s, n),
                n.inputs().join(", "),
                n.outputs().join(", ")
            );
        }
        for l in &self.sub_loops {
            let _ = writeln!(
                o,
                "sub-rate `{}` of {}: every {:.3} ms",
                l.name,
                l.owner,
                l.period.ns(s) as f64 / 1e6
            );
        }
        if s.timing.spin_us > 0 {
            let spin: Vec<&str> = self
                .nodes
                .iter()
                .filter(|n| self.spins(s, n))
                .map(|n| n.name)
                .collect();
            let _ = writeln!(
                o,
                "spin windows of up to {} µs, polling at most 2 % of a CPU, on the inputs of: {} (100 Hz loops whose every input comes from another CPU)",
                s.timing.spin_us,
                if spin.is_empty() { "none".to_string() } else { spin.join(", ") }
            );
        }
        o
    }

    /// The schedule both executors take their release ticks from: one loop
    /// per node, then the sub-rates.
    pub fn schedule(&self, s: &Scenario) -> Schedule {
        self.try_schedule(s)
            .expect("periods validated by Scenario::validate")
    }

    /// The schedule, or why its periods or phases cannot make one.
    pub fn try_schedule(
        &self,
        s: &Scenario,
    ) -> Result<Schedule, hoverguard_runtime::ScheduleError> {
        let mut loops: Vec<LoopSpec> = self
            .nodes
            .iter()
            .map(|n| LoopSpec {
                name: n.name.into(),
                period_ns: n.period.ns(s),
                phase_ns: self.phase_ns(s, n),
            })
            .collect();
        for l in &self.sub_loops {
            let phase_ns = self.node(l.owner).map_or(0, |o| self.phase_ns(s, o));
            loops.push(LoopSpec {
                name: l.name.into(),
                period_ns: l.period.ns(s),
                phase_ns,
            });
        }
        Schedule::new(s.tick_ns, loops)
    }

    /// The services in the order of the chain (by their first node's phase),
    /// each with its nodes.
    pub fn services(&self, s: &Scenario) -> Vec<(&'static str, Vec<&NodeDecl>)> {
        let mut out: Vec<(&'static str, Vec<&NodeDecl>)> = Vec::new();
        for n in &self.nodes {
            match out.iter_mut().find(|(name, _)| *name == n.service) {
                Some((_, v)) => v.push(n),
                None => out.push((n.service, vec![n])),
            }
        }
        let first = |v: &Vec<&NodeDecl>| v.iter().map(|n| self.phase_ns(s, n)).min();
        out.sort_by_key(|(_, v)| first(v));
        out
    }

    /// Services in the order they are stopped: the chain's consumers first,
    /// its source (the plant) last.
    pub fn stop_order(&self, s: &Scenario) -> Vec<&'static str> {
        self.services(s).into_iter().rev().map(|(n, _)| n).collect()
    }

    /// The order of one lockstep tick: a producer before its consumers,
    /// except that a node whose outputs lead (the plant) runs after the
    /// consumers of its outputs, which read this tick's value first.
    /// `observer_inputs` places an observer (the recorder) the same way;
    /// its slot in the result is `nodes.len()`.
    pub fn lockstep_order(&self, observer_inputs: &[&'static str]) -> Vec<usize> {
        let n = self.nodes.len();
        let ins = |i: usize| -> Vec<&'static str> {
            if i == n {
                observer_inputs.to_vec()
            } else {
                self.nodes[i].inputs()
            }
        };
        // before[a] holds every b that must run before a
        let mut before: Vec<Vec<usize>> = vec![Vec::new(); n + 1];
        for c in 0..=n {
            for s in ins(c) {
                if let Some(p) = self.producer(s) {
                    if p == c {
                        continue;
                    }
                    // a staged output (LET) is of a later tick: no order
                    let pn = &self.nodes[p];
                    if pn.lead_ticks == 0 {
                        before[c].push(p);
                    } else if !pn.under_let {
                        before[p].push(c);
                    }
                }
            }
        }
        let mut done = vec![false; n + 1];
        let mut order = Vec::with_capacity(n + 1);
        while order.len() < n + 1 {
            let next = (0..=n).find(|&i| !done[i] && before[i].iter().all(|&b| done[b]));
            // a cycle was refused by `validate`; never loop on one
            let i = next.unwrap_or_else(|| (0..=n).find(|&i| !done[i]).expect("a node left"));
            done[i] = true;
            order.push(i);
        }
        order
    }

    /// Checks the graph against a scenario: every input has one producer,
    /// no stream has two, phases lie inside the tick and follow every edge.
    pub fn validate(&self, s: &Scenario, origin: &str) -> Result<(), ScenarioError> {
        let bad = |field: &str, problem: String| ScenarioError::Invalid {
            origin: origin.to_string(),
            field: field.to_string(),
            problem,
        };
        self.check_names(s, &bad)?;
        self.check_streams(s, &bad)?;
        self.check_phases(s, &bad)?;
        self.check_leads(s, &bad)?;
        self.check_order(&bad)?;
        Ok(())
    }

    /// Every loop a `timing` table names exists, and priorities are FIFO's.
    fn check_names(&self, s: &Scenario, bad: Bad<'_>) -> Result<(), ScenarioError> {
        let named = s
            .timing
            .phase_us
            .keys()
            .map(|k| ("phase_us", k))
            .chain(s.timing.priority.keys().map(|k| ("priority", k)))
            .chain(s.timing.cpu_of.keys().map(|k| ("cpu_of", k)))
            .chain(s.timing.on_overrun.keys().map(|k| ("on_overrun", k)));
        for (table, name) in named {
            if self.node(name).is_none() {
                return Err(bad(
                    &format!("timing.{table}.{name}"),
                    format!(
                        "no loop `{name}`; the loops are {}",
                        self.nodes
                            .iter()
                            .map(|n| n.name)
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                ));
            }
        }
        let under_let = s.timing.semantics == crate::scenario::Semantics::Let;
        if let Some(name) = s.timing.on_overrun.keys().next().filter(|_| !under_let) {
            return Err(bad(
                &format!("timing.on_overrun.{name}"),
                "an overrun exists only under LET: set timing.semantics = \"let\"".into(),
            ));
        }
        // a node of the outside keeps no LET, so it has no overrun to act on
        let outside = s
            .timing
            .on_overrun
            .keys()
            .find(|k| self.node(k).is_some_and(|n| n.outside));
        if let Some(name) = outside {
            return Err(bad(
                &format!("timing.on_overrun.{name}"),
                format!("`{name}` serves the outside and keeps no LET, so it has no overrun"),
            ));
        }
        for (name, p) in &s.timing.priority {
            if !(1..=99).contains(p) {
                return Err(bad(
                    &format!("timing.priority.{name}"),
                    format!("must be a SCHED_FIFO priority in 1..=99, got {p}"),
                ));
            }
        }
        Ok(())
    }

    /// One producer a stream, none reading its own output, every input
    /// published, every phase inside the tick.
    fn check_streams(&self, s: &Scenario, bad: Bad<'_>) -> Result<(), ScenarioError> {
        let mut seen: BTreeMap<&str, &str> = BTreeMap::new();
        for n in &self.nodes {
            let (ins, outs) = (n.inputs(), n.outputs());
            for o in &outs {
                if let Some(other) = seen.insert(o, n.name) {
                    return Err(bad(
                        "graph",
                        format!(
                            "stream `{o}` is published by both `{other}` and `{}`",
                            n.name
                        ),
                    ));
                }
                if ins.contains(o) {
                    return Err(bad(
                        "graph",
                        format!("node `{}` both reads and writes `{o}`", n.name),
                    ));
                }
            }
            let phase = self.phase_ns(s, n);
            if phase >= s.tick_ns {
                return Err(bad(
                    &format!("timing.phase_us.{}", n.name),
                    format!(
                        "{} µs is not inside the {} µs tick",
                        phase / 1000,
                        s.tick_ns / 1000
                    ),
                ));
            }
        }
        for n in &self.nodes {
            for i in n.inputs() {
                if self.producer(i).is_none() {
                    return Err(bad(
                        "graph",
                        format!("node `{}` reads `{i}`, which no node publishes", n.name),
                    ));
                }
            }
        }
        Ok(())
    }

    /// Phases follow every edge: a producer wakes before its consumer.
    fn check_phases(&self, s: &Scenario, bad: Bad<'_>) -> Result<(), ScenarioError> {
        for e in self.edges() {
            let (p, c) = (&self.nodes[e.producer], &self.nodes[e.consumer]);
            // a leading consumer publishes first and then waits for its input
            if c.lead_ticks > 0 {
                continue;
            }
            let (pp, cp) = (self.phase_ns(s, p), self.phase_ns(s, c));
            if pp >= cp {
                return Err(bad(
                &format!("timing.phase_us.{}", c.name),
                format!(
                    "phases must follow the chain: `{}` ({} µs) feeds `{}` ({} µs) through `{}`, so it must wake first",
                    p.name,
                    pp / 1000,
                    c.name,
                    cp / 1000,
                    e.stream
                ),
            ));
            }
        }
        Ok(())
    }

    /// A leading node publishes 1 to its releases' spacing in ticks later.
    fn check_leads(&self, s: &Scenario, bad: Bad<'_>) -> Result<(), ScenarioError> {
        if let Ok(sched) = self.try_schedule(s) {
            for n in self.nodes.iter().filter(|n| n.lead_ticks > 0) {
                let Ok(id) = sched.id(n.name) else { continue };
                // the closest two releases: at most one output may be pending
                let p = sched.spec(id).period_ns;
                let spacing = (p / s.tick_ns).max(1);
                if n.lead_ticks == 0 || n.lead_ticks > spacing {
                    return Err(if n.name == "slam" {
                        bad(
                        "slam.latency_s",
                        format!(
                            "{} ticks: the tracked source publishes each frame's pose `latency_s` after its capture, which must be 1 to {spacing} ticks (its frames are {spacing} or more ticks apart)",
                            n.lead_ticks
                        ),
                    )
                    } else {
                        bad(
                        "graph",
                        format!(
                            "node `{}` publishes {} ticks after each release; it must be 1 to {spacing} (its loop's releases are {spacing} or more ticks apart)",
                            n.name, n.lead_ticks
                        ),
                    )
                    });
                }
            }
        }
        Ok(())
    }

    /// No two nodes feed each other within a tick.
    fn check_order(&self, bad: Bad<'_>) -> Result<(), ScenarioError> {
        let order = self.lockstep_order(&[]);
        let pos = |i: usize| order.iter().position(|&o| o == i).unwrap_or(0);
        for e in self.edges() {
            let lead = self.nodes[e.producer].lead_ticks > 0;
            if !lead && pos(e.producer) > pos(e.consumer) {
                return Err(bad(
                "graph",
                format!(
                    "`{}` and `{}` feed each other within a tick (through `{}`); one of them must lead by a tick",
                    self.nodes[e.producer].name, self.nodes[e.consumer].name, e.stream
                ),
            ));
            }
        }
        Ok(())
    }
}

/// The type-erased face of one `Node` type, for both executors.
pub trait NodeKind: Send + Sync {
    fn inputs(&self) -> Vec<&'static str>;
    fn outputs(&self) -> Vec<&'static str>;
    fn lead(&self) -> u64;
    /// Size of the sample of output `stream`.
    fn output_size(&self, stream: &str) -> Option<usize>;
    /// The largest sample it writes (a port's send may move one over its
    /// thread's stack; inputs are read in place or into the heap).
    fn largest_output(&self) -> usize;
    /// Its snapshots are `BulkSnapshot`s on `bulk/state/<node>` (its state
    /// outgrows the 4 KiB of a `NodeSnapshot`).
    fn bulk_state(&self) -> bool;
    /// Adds the node's slots to a lockstep bus.
    fn add_slots(&self, bus: &mut Bus);
    /// The node of every flight of a batch, wired to each flight's bus.
    fn lockstep(&self, b: BatchOf<'_>) -> Result<Box<dyn LockstepNode>, NodeError>;
    /// Runs the node as one periodic thread of a service process.
    fn run_process(
        &self,
        host: &Host,
        node: &NodeDecl,
    ) -> Result<(), crate::process::error::ProcessError>;
}

/// A node of a batch of lockstep flights.
pub trait LockstepNode: Task<()> {
    /// The task that turns a staged node's outputs into its flights'
    /// samples at its releases (see `sim::NodeBatch`), if it is staged.
    fn commit(&self) -> Option<Box<dyn Task<()>>>;
    /// Writes the outputs of tick 0 of a leading node.
    fn initial(&mut self) {
        self.initial_at(0)
    }
    /// Writes a leading node's outputs from its state as the samples of
    /// `tick` (a restarted process's first release, in a replay).
    fn initial_at(&mut self, tick: u64);
    /// Each flight's snapshot, as bytes.
    fn snapshots(&self) -> Vec<Vec<u8>>;
    /// Restores flight `i` from bytes of [`LockstepNode::snapshots`].
    fn restore(&mut self, i: usize, bytes: &[u8]) -> Result<(), crate::snapshot::SnapshotError>;
    /// Takes over the staged outputs that `old` (the same node, replaced by
    /// this one) made and that are not yet due: once made, a sample is the
    /// transport's, and outlives its maker, as it does between processes.
    fn take_staged(&mut self, old: &mut dyn LockstepNode);
    /// The outside input the node listens to in a process (see
    /// [`crate::node::Node::ingress`]), if any.
    fn ingress(&self) -> Option<crate::node::Ingress>;
    /// Hands a recorded outside datagram to every flight's node, before
    /// the step of the release the process took it at.
    fn offer(&mut self, datagram: &[u8]);
    fn as_any_mut(&mut self) -> &mut dyn std::any::Any;
}
