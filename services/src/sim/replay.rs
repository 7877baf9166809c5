//! A launched flight flown again in lockstep from its record
//! (`hoverguard_runtime::record`): each input a release took from another
//! tick than the one in force (a hold), and each restart from its snapshot,
//! as the services recorded them. Every sample the services published is
//! then the lockstep run's of the same tick; [`Replay::samples`] gives the
//! lockstep's, by stream and tick, for the comparison.
//!
//! How each part maps:
//! - a hold: the consumer's step sees the sample of the tick it used (none:
//!   a zeroed sample, as a subscriber's before any came), then its slot
//!   again;
//! - a restart: the node's state before its first release is the snapshot
//!   it restored (checked against the lockstep's own state at the
//!   snapshot's resume tick); a leading node (the plant) writes its outputs
//!   of the first release from that state, as the process sends them;
//! - transport faults: every loss, delay and reorder reached the consumers
//!   as holds, so the lockstep's own model of them is off;
//! - an outside datagram (the `external` source's): handed to the node
//!   before its step of the release the process took it at, in the order
//!   taken ([`Replay::inputs_of`] keeps only these: `runtime sim --inputs`).

use crate::graph::{Graph, LockstepNode};
use crate::node::{Bus, RawSlot};
use hoverguard_runtime::record::{Entry, Record, NO_SAMPLE};
use hoverguard_runtime::{Task, TickCtx};
use std::cell::RefCell;
use std::collections::{BTreeMap, HashMap};

/// Why a record cannot be replayed on this graph.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("{service}.{incarnation}: node `{node}` is not in the flight graph")]
    NoNode {
        service: String,
        incarnation: u32,
        node: String,
    },
    #[error("{service}.{incarnation}: node `{node}` takes no stream `{stream}`")]
    NoInput {
        service: String,
        incarnation: u32,
        node: String,
        stream: String,
    },
    #[error("node `{0}` was restarted, and a restart of a leading node on a loop slower than the tick (the tracker) is not replayed yet")]
    StagedRestart(String),
}

/// A record's holds and restarts, laid out for the lockstep run, and the
/// lockstep's samples as they are made.
#[derive(Default)]
pub struct Replay {
    /// (node, stream, release) → the tick whose sample it used.
    held: HashMap<(usize, &'static str, u64), u64>,
    /// node → (first release, resume tick, the snapshot it restored).
    restarts: HashMap<usize, Vec<(u64, u64, Vec<u8>)>>,
    /// node → release → the outside datagrams taken before it, in order.
    ingress: HashMap<usize, BTreeMap<u64, Vec<Vec<u8>>>>,
    /// The lockstep's samples by stream and tick, as their producers made them.
    samples: HashMap<&'static str, BTreeMap<u64, Vec<u8>>>,
    /// LET overruns the record names (their outputs were never sent).
    pub overruns: usize,
    /// (node, release) it skipped after an overrun: no step.
    skipped: std::collections::HashSet<(usize, u64)>,
    /// Restarts whose snapshot is not the lockstep's state at its resume tick.
    pub mismatched: Vec<Mismatch>,
    /// A counterfactual (another law or gains): a restart restores the
    /// replayed node's own state at its snapshot's resume tick, not the
    /// recorded bytes, and no state is compared.
    pub own_state: bool,
    /// The replayed nodes' states at the resume ticks restarts name.
    own: HashMap<(usize, u64), Vec<u8>>,
    /// Open loop: the world's samples (these streams') as recorded, by
    /// tick, fed to every node that consumes them in place of the
    /// lockstep's; the flight computer's own streams flow between its nodes.
    pub recorded: HashMap<&'static str, BTreeMap<u64, Vec<u8>>>,
}

/// A restored snapshot unlike the lockstep's state it should be.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Mismatch {
    pub node: &'static str,
    pub resume: u64,
    pub first: u64,
}

impl Replay {
    /// The holds and restarts of `records` on `graph`.
    pub fn of(records: &[Record], graph: &Graph) -> Result<Self, ReplayError> {
        let mut r = Replay::default();
        for rec in records {
            // the outside's nodes (the `mavlink` endpoint) are no lockstep node
            let outside = |node: &str| graph.nodes.iter().any(|n| n.name == node && n.outside);
            for e in &rec.entries {
                let named = match e {
                    Entry::Held { node, .. }
                    | Entry::Ingress { node, .. }
                    | Entry::Skipped { node, .. } => Some(node.as_str()),
                    Entry::Restart(x) => Some(x.node.as_str()),
                    _ => None,
                };
                if named.is_some_and(outside) {
                    continue;
                }
                let node_of = |node: &str| {
                    graph
                        .nodes
                        .iter()
                        .position(|n| n.name == node)
                        .ok_or_else(|| ReplayError::NoNode {
                            service: rec.service.clone(),
                            incarnation: rec.incarnation,
                            node: node.to_string(),
                        })
                };
                match e {
                    Entry::Held {
                        node,
                        stream,
                        release,
                        used,
                        ..
                    } => {
                        let i = node_of(node)?;
                        let s = graph.nodes[i]
                            .inputs()
                            .into_iter()
                            .find(|s| s == stream)
                            .ok_or_else(|| ReplayError::NoInput {
                                service: rec.service.clone(),
                                incarnation: rec.incarnation,
                                node: node.clone(),
                                stream: stream.clone(),
                            })?;
                        r.held.insert((i, s, *release), *used);
                    }
                    Entry::Restart(x) => {
                        let i = node_of(&x.node)?;
                        let d = &graph.nodes[i];
                        if d.lead_ticks > 1 && !d.under_let {
                            return Err(ReplayError::StagedRestart(x.node.clone()));
                        }
                        r.restarts
                            .entry(i)
                            .or_default()
                            .push((x.first, x.resume, x.state.clone()));
                    }
                    Entry::Ingress { node, tick, bytes } => {
                        let i = node_of(node)?;
                        let at = r.ingress.entry(i).or_default().entry(*tick);
                        at.or_default().push(bytes.clone());
                    }
                    // its consumers' holds, recorded apart, carry its effect
                    Entry::LetOverrun { .. } => r.overruns += 1,
                    Entry::Skipped { node, release } => {
                        let i = node_of(node)?;
                        r.skipped.insert((i, *release));
                    }
                    Entry::Fault { .. } | Entry::End { .. } => {}
                }
            }
        }
        Ok(r)
    }

    /// Only the outside inputs of `records`: the lockstep run as `runtime
    /// sim` flies it, with the datagrams a launch took.
    pub fn inputs_of(records: &[Record], graph: &Graph) -> Result<Self, ReplayError> {
        let all = Self::of(records, graph)?;
        Ok(Replay {
            ingress: all.ingress,
            ..Replay::default()
        })
    }

    /// Feeds `stream`'s recorded samples (`(tick, bytes)`) to its consumers
    /// in place of the lockstep's: the open loop.
    pub fn feed(
        &mut self,
        stream: &'static str,
        samples: impl IntoIterator<Item = (u64, Vec<u8>)>,
    ) {
        self.recorded.entry(stream).or_default().extend(samples);
    }

    /// The lockstep's sample of `stream` at `tick`, as its producer made it.
    pub fn sample(&self, stream: &str, tick: u64) -> Option<&[u8]> {
        self.samples.get(stream)?.get(&tick).map(Vec::as_slice)
    }

    /// Keeps the samples of `streams` as they stand in `bus` (a leading
    /// node's tick-0 outputs, written before any step).
    pub(super) fn keep(&mut self, bus: &Bus, streams: &[&'static str]) {
        let slots: Vec<RawSlot> = streams.iter().filter_map(|n| bus.raw(n)).collect();
        self.keep_slots(&slots);
    }

    /// Keeps the samples that `slots` hold, by stream and tick.
    fn keep_slots(&mut self, slots: &[RawSlot]) {
        for s in slots {
            // SAFETY: between steps nothing borrows a slot; the bus
            // outlives the flight
            let (tick, _) = unsafe { (s.key)(s.ptr.0) };
            let b = unsafe { std::slice::from_raw_parts(s.ptr.0, s.size) };
            self.samples
                .entry(s.name)
                .or_default()
                .insert(tick, b.to_vec());
        }
    }

    /// How many holds and restarts the record gave.
    pub fn counts(&self) -> (usize, usize) {
        (self.held.len(), self.restarts.values().map(Vec::len).sum())
    }

    /// How many releases the record says a node skipped after an overrun.
    pub fn skips(&self) -> usize {
        self.skipped.len()
    }

    /// How many outside datagrams the record gave.
    pub fn datagrams(&self) -> usize {
        self.ingress
            .values()
            .flat_map(|m| m.values())
            .map(Vec::len)
            .sum()
    }
}

/// What a replay needs of a node's declaration.
pub(super) struct NodePorts {
    pub name: &'static str,
    pub inputs: Vec<&'static str>,
    pub outputs: Vec<&'static str>,
    pub lead_ticks: u64,
    /// Under LET: a restart writes no first outputs ([`WithReplay::restart`]).
    pub under_let: bool,
}

impl NodePorts {
    pub fn of(graph: &Graph) -> Vec<Self> {
        graph
            .nodes
            .iter()
            .map(|d| NodePorts {
                name: d.name,
                inputs: d.inputs(),
                outputs: d.outputs(),
                lead_ticks: d.lead_ticks,
                under_let: d.under_let,
            })
            .collect()
    }
}

/// One node's lockstep step under a replay: its restarts, its inputs' holds,
/// its outputs kept.
pub(super) struct WithReplay<'a> {
    pub node: &'a mut dyn LockstepNode,
    pub index: usize,
    pub name: &'static str,
    pub lead_ticks: u64,
    pub under_let: bool,
    pub ins: Vec<RawSlot>,
    pub outs: Vec<RawSlot>,
    pub replay: &'a RefCell<Replay>,
    /// An input's bytes while a hold stands in for them.
    pub saved: Vec<Vec<u8>>,
    /// The lockstep's transport faults on its outputs, when kept.
    pub gate: Option<&'a mut super::link::Gate>,
}

impl<'a> WithReplay<'a> {
    /// Node `index` (`p`: its name, streams and lead) over flight bus `bus`.
    pub fn new(
        node: &'a mut dyn LockstepNode,
        index: usize,
        p: &NodePorts,
        bus: &Bus,
        replay: &'a RefCell<Replay>,
        gate: Option<&'a mut super::link::Gate>,
    ) -> Self {
        let slots = |names: &[&'static str]| -> Vec<RawSlot> {
            names.iter().filter_map(|n| bus.raw(n)).collect()
        };
        let ins = slots(&p.inputs);
        Self {
            node,
            index,
            name: p.name,
            lead_ticks: p.lead_ticks,
            under_let: p.under_let,
            saved: ins.iter().map(|s| vec![0; s.size]).collect(),
            ins,
            outs: slots(&p.outputs),
            replay,
            gate,
        }
    }

    /// Before the step of tick `k`: true when a restart of a leading node
    /// takes the step's place (its outputs of `k + lead` from its snapshot).
    /// Under LET a restarted node writes no first outputs (its dead self
    /// sent them): its snapshot is restored before its first release's step.
    fn restart(&mut self, r: &mut Replay, k: u64) -> bool {
        let Some(list) = r.restarts.get(&self.index) else {
            return false;
        };
        // a leading node's first release's samples are written by its step
        // before it (the plant's step of k makes the samples of k + 1)
        let writes_first = self.lead_ticks > 0 && !self.under_let;
        let at = if writes_first { k + self.lead_ticks } else { k };
        let Some((first, resume, mut state)) = list.iter().find(|x| x.0 == at).cloned() else {
            return false;
        };
        if r.own_state {
            state = r.own.get(&(self.index, resume)).cloned().unwrap_or(state);
        }
        if self.node.restore(0, &state).is_err() {
            r.mismatched.push(Mismatch {
                node: self.name,
                resume,
                first,
            });
        }
        if writes_first {
            self.node.initial_at(at);
            return true;
        }
        false
    }

    /// Checks each restart's snapshot against the lockstep's state at its
    /// resume tick, before that tick's step.
    fn check_resume(&self, r: &mut Replay, k: u64) {
        let Some(list) = r.restarts.get(&self.index) else {
            return;
        };
        if r.own_state {
            if list.iter().any(|x| x.1 == k) {
                let own = self.node.snapshots().swap_remove(0);
                r.own.insert((self.index, k), own);
            }
            return;
        }
        let due: Vec<(u64, u64)> = list
            .iter()
            .filter(|x| x.1 == k && self.node.snapshots()[0] != x.2)
            .map(|x| (x.0, x.1))
            .collect();
        for (first, resume) in due {
            r.mismatched.push(Mismatch {
                node: self.name,
                resume,
                first,
            });
        }
    }

    /// Puts the samples the record says the step of `k` used in its input
    /// slots, the slots' own kept aside.
    fn hold_inputs(&mut self, r: &Replay, k: u64) -> Vec<usize> {
        let mut held = Vec::new();
        for (j, s) in self.ins.iter().enumerate() {
            let hold = r.held.get(&(self.index, s.name, k)).copied();
            let open = r.recorded.get(s.name);
            if hold.is_none() && open.is_none() {
                continue;
            }
            // SAFETY: between steps nothing borrows a slot; the bus
            // outlives the flight
            let slot = unsafe { std::slice::from_raw_parts_mut(s.ptr.0, s.size) };
            self.saved[j].copy_from_slice(slot);
            // the tick the step takes: the record's, else the one in force
            let (want, _) = unsafe { (s.key)(s.ptr.0) };
            let used = hold.unwrap_or(want);
            let sample = match open {
                Some(rec) => rec.get(&used).map(Vec::as_slice),
                None => r.sample(s.name, used),
            };
            match sample.filter(|_| used != NO_SAMPLE) {
                Some(b) => slot.copy_from_slice(b),
                None => slot.fill(0),
            }
            held.push(j);
        }
        held
    }
}

impl Task<()> for WithReplay<'_> {
    fn run(&mut self, ctx: &TickCtx<'_>, bus: &mut ()) {
        let k = ctx.tick;
        let replay = self.replay;
        let mut r = replay.borrow_mut();
        self.check_resume(&mut r, k);
        if self.restart(&mut r, k) {
            r.keep_slots(&self.outs);
            return;
        }
        if r.skipped.contains(&(self.index, k)) {
            // as the process: its state stays, it makes no sample
            return;
        }
        let held = self.hold_inputs(&r, k);
        if let Some(ds) = r.ingress.get(&self.index).and_then(|m| m.get(&k)) {
            for d in ds {
                self.node.offer(d);
            }
        }
        drop(r);
        if let Some(g) = self.gate.as_mut() {
            g.save();
        }
        self.node.run(ctx, bus);
        if let Some(g) = self.gate.as_mut() {
            g.apply();
        }
        let mut r = replay.borrow_mut();
        for j in held {
            let s = &self.ins[j];
            // SAFETY: as in `hold_inputs`
            let slot = unsafe { std::slice::from_raw_parts_mut(s.ptr.0, s.size) };
            slot.copy_from_slice(&self.saved[j]);
        }
        r.keep_slots(&self.outs);
    }
}
