//! The lockstep flight: the graph's nodes on the runtime's deterministic
//! executor, over an in-memory bus of the same samples the processes send.
//! Each tick runs the due nodes in the graph's order (sample, outer if due,
//! inner, log, integrate: REFERENCE-MODEL.md's order, derived from the edges).
use crate::fault_detection::EpisodeTracker;
use crate::flight::graph_of;
use crate::ftc_control::Law;
use crate::graph::{BatchOf, Graph, LockstepNode};
use crate::node::{Bus, NodeError, Ports, RunArgs};
use crate::rng::RngKind;
use crate::scenario::Scenario;
use hoverguard_runtime::lanes::Lanes;
use hoverguard_runtime::{Lockstep, LoopId, Schedule, Slot, Task, TickCtx};
use hoverguard_schemas::{FaultStatusSample, Sample};
pub mod batch;
mod link;
pub mod replay;
mod scoring;
mod trace;
pub use scoring::{Detection, Scorer, TickScore};
pub use trace::{
    read_trace, row, trace_bytes, Published, TraceRow, TraceStreams, TraceWriter, TRACE_HEADER,
};
/// The schedule of the built-in flight graph.
pub fn flight_schedule(s: &Scenario) -> Schedule {
    graph_of(s).schedule(s)
}
#[derive(Clone, Debug)]
pub struct FlightResult {
    pub law: Law,
    pub seed: u64,
    pub rmse: f64,
    pub detection: Detection,
    pub trace: Option<Vec<TraceRow>>,
    /// With the trace: every sample of its streams as published.
    pub published: Option<Box<Published>>,
}
/// Logs and scores every flight of a batch from its bus, each tick, with the
/// same row function as the launcher's monitor.
struct Recorder {
    tick_s: f64,
    detector: Option<LoopId>,
    flights: Vec<Record>,
}
struct Record {
    ptrs: <TraceStreams as Ports>::Ptrs,
    /// The IMU's slot, where the graph has one and the flight is recorded.
    imu: Option<crate::node::SlotPtr<hoverguard_schemas::ImuSample>>,
    score: Scorer,
    episodes: EpisodeTracker,
    trace: Option<Vec<TraceRow>>,
    published: Option<Box<Published>>,
}
impl Task<()> for Recorder {
    fn run(&mut self, ctx: &TickCtx<'_>, _: &mut ()) {
        let k = ctx.tick;
        let evaluated = self.detector.is_some_and(|d| ctx.due(d));
        for f in &mut self.flights {
            // SAFETY: the recorder runs between nodes' steps, so nothing
            // else borrows the slots; the buses outlive the run.
            let samples = unsafe { TraceStreams::refs(f.ptrs) };
            let (x, a, _, st, _, _) = samples;
            f.score.push(k, TickScore::of(x, a, st));
            if evaluated {
                f.episodes.update(k, st.fault != 0);
            }
            if let Some(tr) = &mut f.trace {
                tr.push(row(k, self.tick_s, samples));
            }
            if let Some(p) = &mut f.published {
                // SAFETY: as the trace's slots above
                p.look(samples, f.imu.map(|i| unsafe { &*i.0 }));
            }
        }
    }
}
enum Gated<'a> {
    Plain(&'a mut dyn LockstepNode),
    Gate(link::WithGate<'a>),
    Replay(replay::WithReplay<'a>),
}
/// A lockstep run of a graph over a batch of flights, built and ready.
pub struct Flight {
    schedule: Schedule,
    last_tick: u64,
    /// Node batches by graph index, and the recorder's place among them.
    nodes: Vec<Box<dyn LockstepNode>>,
    order: Vec<usize>,
    loop_of: Vec<LoopId>,
    recorder: Recorder,
    jobs: Vec<(Law, u64)>,
    rng: RngKind,
    lanes: Lanes,
    /// The transport faults on each node's outputs, if any.
    gates: Vec<Option<link::Gate>>,
    buses: Vec<Bus>,
    names: Vec<&'static str>,
    /// The commit of each staged node (by graph index).
    commits: Vec<Option<Box<dyn Task<()>>>>,
    /// A launched flight's record, flown again (one flight only).
    replay: Option<(std::cell::RefCell<replay::Replay>, Vec<replay::NodePorts>)>,
}
impl Flight {
    fn node_name(&self, i: usize) -> String {
        self.names.get(i).copied().unwrap_or("recorder").to_string()
    }

    /// Builds every node of `graph` for each (law, seed) flight, the
    /// batch stepped at the widest SIMD level of this CPU.
    pub fn new(
        graph: &Graph,
        s: &Scenario,
        jobs: &[(Law, u64)],
        rng: RngKind,
        record: bool,
    ) -> Result<Self, NodeError> {
        Self::new_at(graph, s, jobs, rng, record, Lanes::detect())
    }

    /// As [`Flight::new`], stepping the batch at SIMD level `lanes`. A node
    /// with an outside input (the `external` source) is refused: only a
    /// record gives its inputs ([`Flight::fed`]).
    pub fn new_at(
        graph: &Graph,
        s: &Scenario,
        jobs: &[(Law, u64)],
        rng: RngKind,
        record: bool,
        lanes: Lanes,
    ) -> Result<Self, NodeError> {
        let graph = &graph.lockstep();
        let f = Self::build(graph, s, jobs, (rng, record, lanes))?;
        if let Some((i, addr)) = f
            .nodes
            .iter()
            .enumerate()
            .find_map(|(i, n)| match n.ingress() {
                Some(crate::node::Ingress::Udp(a)) => Some((i, a)),
                _ => None,
            })
        {
            return Err(NodeError::OutsideInput {
                node: f.names[i],
                addr,
            });
        }
        Ok(f)
    }

    /// A flight fed from a launch's record ([`replay`]): its outside
    /// inputs, and its holds and restarts if `r` holds them; the lockstep's
    /// own transport faults stay when `links` (see [`Flight::with_replay`]).
    pub fn fed(
        graph: &Graph,
        s: &Scenario,
        jobs: &[(Law, u64)],
        rng: RngKind,
        record: bool,
        (r, links): (replay::Replay, bool),
    ) -> Result<Self, NodeError> {
        let how = (rng, record, Lanes::detect());
        let graph = &graph.lockstep();
        Ok(Self::build(graph, s, jobs, how)?.with_replay(r, graph, links))
    }

    /// `how`: the faults' generator, whether the traces are kept, the
    /// batch's SIMD level.
    fn build(
        graph: &Graph,
        s: &Scenario,
        jobs: &[(Law, u64)],
        (rng, record, lanes): (RngKind, bool, Lanes),
    ) -> Result<Self, NodeError> {
        let schedule = graph.schedule(s);
        let mut buses: Vec<Bus> = jobs
            .iter()
            .map(|_| {
                let mut b = Bus::new();
                for n in &graph.nodes {
                    n.kind.add_slots(&mut b);
                }
                TraceStreams::add_to(&mut b);
                b
            })
            .collect();
        let flights: Vec<RunArgs> = jobs
            .iter()
            .map(|&(law, seed)| RunArgs {
                law,
                seed,
                rng,
                schedule: schedule.clone(),
                lanes,
            })
            .collect();
        let nodes = graph
            .nodes
            .iter()
            .map(|n| {
                let id = schedule.id(n.name).expect("a loop per node");
                // a leading node whose outputs are of its next tick (the
                // plant) writes the bus directly: the same as staging them
                // (under LET none: no order within a tick is kept for it)
                let direct = schedule.spec(id).period_ns == schedule.base_ns()
                    && n.lead_ticks == 1
                    && !n.under_let;
                n.kind.lockstep(BatchOf {
                    s,
                    flights: &flights,
                    buses: &buses,
                    staged: n.lead_ticks > 0 && !direct,
                    lead_ticks: n.lead_ticks,
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        let commits = nodes.iter().map(|n| n.commit()).collect();
        let last_tick = s.last_tick();
        let recorder = Recorder {
            tick_s: s.tick_s(),
            detector: graph
                .producer(FaultStatusSample::NAME)
                .and_then(|d| schedule.id(graph.nodes[d].name).ok()),
            flights: buses
                .iter_mut()
                .map(|b| Record {
                    ptrs: TraceStreams::resolve(b),
                    imu: (record
                        && graph
                            .producer(hoverguard_schemas::ImuSample::NAME)
                            .is_some())
                    .then(|| crate::node::SlotPtr(b.ptr())),
                    score: Scorer::new(s),
                    episodes: EpisodeTracker::default(),
                    trace: record.then(|| Vec::with_capacity(last_tick as usize + 1)),
                    published: record.then(Box::default),
                })
                .collect(),
        };
        let loop_of = graph
            .nodes
            .iter()
            .map(|n| schedule.id(n.name).expect("a loop per node"))
            .collect();
        let seeds: Vec<u64> = jobs.iter().map(|j| j.1).collect();
        Ok(Self {
            gates: link::Gate::for_graph(graph, s, &buses, &seeds),
            order: graph.lockstep_order(&TraceStreams::names()),
            loop_of,
            schedule,
            last_tick,
            nodes,
            recorder,
            jobs: jobs.to_vec(),
            rng,
            lanes,
            buses,
            names: graph.nodes.iter().map(|n| n.name).collect(),
            commits,
            replay: None,
        })
    }

    /// Flies a record's holds and restarts ([`replay`]) on the first
    /// flight, and keeps every sample made. The lockstep's own model of
    /// transport faults gives way to the record, unless `links` (a replay
    /// with no record: the lockstep run as `runtime sim` flies it).
    pub fn with_replay(mut self, r: replay::Replay, graph: &Graph, links: bool) -> Self {
        if !links {
            self.gates.iter_mut().for_each(|g| *g = None);
        }
        self.replay = Some((std::cell::RefCell::new(r), replay::NodePorts::of(graph)));
        self
    }

    /// The flights' results and the replay, once flown.
    pub fn finish_replay(mut self) -> (Vec<FlightResult>, Option<replay::Replay>) {
        let r = self.replay.take().map(|(r, _)| r.into_inner());
        (self.finish(), r)
    }

    /// Runs ticks `from..=to` (0 writes the leading nodes' tick-0 outputs first).
    pub fn run(&mut self, from: u64, to: u64) {
        self.run_inner(from, to, None)
    }

    /// Runs as [`Flight::run`] and returns each step's cost: (node or
    /// `recorder`, total ns, runs), the clock's own cost not taken off.
    pub fn run_timed(&mut self, from: u64, to: u64) -> Vec<(String, u64, u64)> {
        // the slots: each staged node's commit, then the nodes in order
        let mut names: Vec<String> = (0..self.nodes.len())
            .filter(|&i| self.commits[i].is_some())
            .map(|i| format!("{}.commit", self.node_name(i)))
            .collect();
        names.extend(self.order.iter().map(|&i| self.node_name(i)));
        let mut cost = vec![(0, 0); names.len()];
        self.run_inner(from, to, Some(&mut cost));
        names
            .into_iter()
            .zip(cost)
            .map(|(n, (ns, runs))| (n, ns, runs))
            .collect()
    }

    fn run_inner(&mut self, from: u64, to: u64, cost: Option<&mut [(u64, u64)]>) {
        if from == 0 {
            for n in &mut self.nodes {
                n.initial();
            }
            if let Some((r, ports)) = &self.replay {
                for p in ports.iter().filter(|p| p.lead_ticks > 0) {
                    r.borrow_mut().keep(&self.buses[0], &p.outputs);
                }
            }
        }
        let n = self.nodes.len();
        let (nodes, recorder, commits) = (&mut self.nodes, &mut self.recorder, &mut self.commits);
        // a node whose outputs suffer transport faults publishes inside its
        // gate: its run, or a staged node's commit
        let mut gates: Vec<Option<&mut link::Gate>> =
            self.gates.iter_mut().map(Option::as_mut).collect();
        let mut slots: Vec<Slot<'_, ()>> = Vec::with_capacity(2 * n + 1);
        let mut gated_commits: Vec<link::WithGate<'_>> = Vec::new();
        // a staged node's outputs become samples first thing at their tick
        for (i, c) in commits.iter_mut().enumerate() {
            let Some(c) = c else { continue };
            match gates[i].take() {
                Some(gate) => gated_commits.push(link::WithGate {
                    node: c.as_mut(),
                    gate,
                }),
                None => slots.push(Slot {
                    loop_id: self.loop_of[0],
                    task: c.as_mut(),
                }),
            }
        }
        for w in gated_commits.iter_mut() {
            slots.push(Slot {
                loop_id: self.loop_of[0],
                task: w,
            });
        }
        let (replay, bus0) = (&self.replay, &self.buses[0]);
        let mut tasks: Vec<Gated<'_>> = nodes
            .iter_mut()
            .zip(gates)
            .enumerate()
            .map(|(i, (node, g))| match (g, replay) {
                (g, Some((r, ports))) => Gated::Replay(replay::WithReplay::new(
                    node.as_mut(),
                    i,
                    &ports[i],
                    bus0,
                    r,
                    g,
                )),
                (Some(gate), None) => Gated::Gate(link::WithGate {
                    node: node.as_mut(),
                    gate,
                }),
                (None, None) => Gated::Plain(node.as_mut()),
            })
            .collect();
        // the recorder runs every tick, on the first node's loop rate
        let every = self.loop_of[0];
        let mut by_index: Vec<Option<&mut Gated<'_>>> = tasks.iter_mut().map(Some).collect();
        let mut rec = Some(recorder);
        for &i in &self.order {
            if i == n {
                slots.push(Slot {
                    loop_id: every,
                    task: rec.take().expect("one recorder"),
                });
            } else {
                let task: &mut dyn Task<()> = match by_index[i].take().expect("each node once") {
                    Gated::Gate(w) => w,
                    Gated::Replay(w) => w,
                    Gated::Plain(t) => *t,
                };
                slots.push(Slot {
                    loop_id: self.loop_of[i],
                    task,
                });
            }
        }
        let ls = Lockstep::new(&self.schedule);
        match cost {
            None => ls.run_range(from, to.min(self.last_tick), &mut (), &mut slots),
            Some(c) => ls.run_range_timed(from, to.min(self.last_tick), &mut (), &mut slots, c),
        }
        drop(slots);
        if let Some((r, ports)) = replay {
            // a staged node's sample is kept at its next step; the last one
            // committed has none within the flight when its node's next
            // release is past the end (a LET shorter than the spacing)
            for p in ports.iter().filter(|p| p.lead_ticks > 0) {
                r.borrow_mut().keep(bus0, &p.outputs);
            }
        }
    }

    pub fn last_tick(&self) -> u64 {
        self.last_tick
    }

    /// Node `i`'s snapshot of every flight, as bytes.
    pub fn snapshots(&self, node: usize) -> Vec<Vec<u8>> {
        self.nodes[node].snapshots()
    }

    /// Restores node `i` of flight `f` from bytes.
    pub fn restore(
        &mut self,
        node: usize,
        flight: usize,
        bytes: &[u8],
    ) -> Result<(), crate::snapshot::SnapshotError> {
        self.nodes[node].restore(flight, bytes)
    }

    /// Replaces node `node` of every flight with a fresh one built with
    /// `seed` (a restarted process), wired to the same buses.
    pub fn renew_node(
        &mut self,
        graph: &Graph,
        s: &Scenario,
        node: usize,
        seed: u64,
    ) -> Result<(), NodeError> {
        let flights: Vec<RunArgs> = self
            .jobs
            .iter()
            .map(|&(law, _)| RunArgs {
                law,
                seed,
                rng: self.rng,
                schedule: self.schedule.clone(),
                lanes: self.lanes,
            })
            .collect();
        let mut fresh = graph.nodes[node].kind.lockstep(BatchOf {
            s,
            flights: &flights,
            buses: &self.buses,
            staged: self.commits[node].is_some(),
            lead_ticks: graph.nodes[node].lead_ticks,
        })?;
        fresh.take_staged(self.nodes[node].as_mut());
        self.nodes[node] = fresh;
        self.commits[node] = self.nodes[node].commit();
        Ok(())
    }

    /// Stream `T`'s sample of flight `flight` as it stands, borrowed for `f`
    /// (no copy of a megabyte image).
    pub fn with_sample<T: Sample, R>(&self, flight: usize, f: impl FnOnce(&T) -> R) -> R {
        self.buses[flight].with::<T, R>(f)
    }

    /// A copy of stream `T`'s sample of flight `f`, as it stands.
    pub fn sample<T: Sample>(&self, flight: usize) -> T {
        self.buses[flight].get::<T>()
    }

    pub fn finish(self) -> Vec<FlightResult> {
        self.jobs
            .iter()
            .zip(self.recorder.flights)
            .map(|(&(law, seed), mut r)| {
                let (rmse, detection) = r.score.finish(&r.episodes.episodes());
                FlightResult {
                    law,
                    seed,
                    rmse,
                    detection,
                    trace: r.trace,
                    published: r.published,
                }
            })
            .collect()
    }
}
/// Flies one scenario with one law and seed.
pub fn fly(s: &Scenario, law: Law, seed: u64, rng: RngKind, record: bool) -> FlightResult {
    fly_batch(s, &[(law, seed)], rng, record)
        .pop()
        .expect("one flight")
}
/// Flies several laws on the same seed side by side (see [`fly_batch`]).
pub fn fly_laws(
    s: &Scenario,
    laws: &[Law],
    seed: u64,
    rng: RngKind,
    record: bool,
) -> Vec<FlightResult> {
    let jobs: Vec<(Law, u64)> = laws.iter().map(|&l| (l, seed)).collect();
    fly_batch(s, &jobs, rng, record)
}
/// Flies several (law, seed) flights of one scenario side by side in one
/// lockstep run. Each flight is independent and identical to flying it alone;
/// batching only lets the plants' integrations overlap on the CPU.
pub fn fly_batch(
    s: &Scenario,
    jobs: &[(Law, u64)],
    rng: RngKind,
    record: bool,
) -> Vec<FlightResult> {
    fly_batch_at(s, jobs, rng, record, Lanes::detect())
}
/// As [`fly_batch`], the batch stepped at SIMD level `lanes`.
pub fn fly_batch_at(
    s: &Scenario,
    jobs: &[(Law, u64)],
    rng: RngKind,
    record: bool,
    lanes: Lanes,
) -> Vec<FlightResult> {
    let mut f = Flight::new_at(&graph_of(s), s, jobs, rng, record, lanes)
        .expect("a validated scenario builds its nodes");
    f.run(0, f.last_tick());
    f.finish()
}
/// Flies `graph` (the flight graph, or one extended with nodes of its own).
pub fn fly_graph(
    graph: &Graph,
    s: &Scenario,
    jobs: &[(Law, u64)],
    rng: RngKind,
    record: bool,
) -> Result<Vec<FlightResult>, NodeError> {
    let mut f = Flight::new(graph, s, jobs, rng, record)?;
    f.run(0, f.last_tick());
    Ok(f.finish())
}
#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flights_are_deterministic() {
        let s = Scenario::load("bebop-hover").unwrap();
        let a = fly(&s, Law::Ftc1, 3, RngKind::Pcg, true);
        let b = fly(&s, Law::Ftc1, 3, RngKind::Pcg, true);
        assert_eq!(a.trace, b.trace);
        let c = fly(&s, Law::Ftc1, 4, RngKind::Pcg, true);
        assert_ne!(a.trace, c.trace);
        assert_eq!(a.trace.as_ref().unwrap().len() as u64, s.last_tick() + 1);
    }

    #[test]
    fn a_batch_of_seeds_and_laws_equals_each_alone() {
        let s = Scenario::load("bebop-hover").unwrap();
        let jobs: Vec<(Law, u64)> = (0..7u64)
            .map(|i| (Law::ALL[(i % 3) as usize], 10 + i / 2))
            .collect();
        for (f, &(law, seed)) in fly_batch(&s, &jobs, RngKind::Pcg, true).iter().zip(&jobs) {
            let alone = fly(&s, law, seed, RngKind::Pcg, true);
            assert_eq!((f.law, f.seed), (law, seed));
            assert_eq!(f.trace, alone.trace, "{law:?} seed {seed}");
        }
    }

    #[test]
    fn every_flight_of_a_batch_equals_it_alone_at_every_simd_level() {
        let levels: Vec<Lanes> = Lanes::ALL.into_iter().filter(|l| l.supported()).collect();
        assert!(levels.contains(&Lanes::Sse2) || !cfg!(target_arch = "x86_64"));
        for name in crate::scenario::BUILTIN_NAMES {
            let s = Scenario::load(name).unwrap();
            // 19 flights: whole groups of every level and a tail
            let jobs: Vec<(Law, u64)> = (0..19u64)
                .map(|i| (Law::ALL[(i % 3) as usize], 40 + i / 3))
                .collect();
            let alone: Vec<FlightResult> = jobs
                .iter()
                .map(|&(l, seed)| {
                    fly_batch_at(&s, &[(l, seed)], RngKind::Pcg, true, Lanes::Scalar).remove(0)
                })
                .collect();
            for &lanes in &levels {
                let together = fly_batch_at(&s, &jobs, RngKind::Pcg, true, lanes);
                for (f, a) in together.iter().zip(&alone) {
                    assert_eq!(
                        f.trace, a.trace,
                        "{name} {:?} seed {} at {lanes}",
                        f.law, f.seed
                    );
                    assert_eq!(f.rmse.to_bits(), a.rmse.to_bits());
                }
            }
        }
    }

    #[test]
    fn side_by_side_equals_alone() {
        for name in ["paper-sim", "bebop-hover", "paper-literal"] {
            let s = Scenario::load(name).unwrap();
            let together = fly_laws(&s, &Law::ALL, 2, RngKind::Pcg, true);
            for f in together {
                let alone = fly(&s, f.law, 2, RngKind::Pcg, true);
                assert_eq!(f.trace, alone.trace, "{name} {:?}", f.law);
                assert_eq!(f.rmse, alone.rmse);
            }
        }
    }
}
