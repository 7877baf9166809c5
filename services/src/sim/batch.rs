//! One node type across the flights of a lockstep batch: its nodes, their
//! wiring to each flight's bus, and the staging of a leading node's
//! outputs. Below the graph's kinds; knows no particular node.

use crate::graph::{BatchOf, LockstepNode};
use crate::node::{BatchIo, Bus, Node, NodeError, Ports, Wiring};
use crate::snapshot::SnapshotError;
use hoverguard_runtime::{Task, TickCtx};

/// One node type across the flights of a batch.
/// A staged output slot and the flight's slot it is copied into.
type OutPair<N> = (
    <<N as Node>::Out as Ports>::Ptrs,
    <<N as Node>::Out as Ports>::Ptrs,
);

pub struct NodeBatch<N: Node> {
    nodes: Vec<N>,
    wiring: Vec<Wiring<N>>,
    /// A leading node on a loop slower than the tick writes its outputs
    /// here: they become the flight's samples at its next release
    /// ([`Commit`]), not at the ticks in between.
    _staging: Vec<Bus>,
    /// (staged, flight's) outputs of each flight, when staged.
    pairs: Vec<OutPair<N>>,
    /// Ticks from a step to its outputs' tick.
    lead_ticks: u64,
    /// The tick the staged outputs are of (u64::MAX: none pending).
    due: std::sync::Arc<std::sync::atomic::AtomicU64>,
}

impl<N: Node> NodeBatch<N> {
    pub(crate) fn new(b: BatchOf<'_>) -> Result<Self, NodeError> {
        let BatchOf {
            s,
            flights,
            buses,
            staged,
            lead_ticks,
        } = b;
        let staging: Vec<Bus> = if staged {
            buses
                .iter()
                .map(|_| {
                    let mut b = Bus::new();
                    N::Out::add_to(&mut b);
                    b
                })
                .collect()
        } else {
            Vec::new()
        };
        let pairs = staging
            .iter()
            .zip(buses)
            .map(|(st, b)| (N::Out::resolve(st), N::Out::resolve(b)))
            .collect();
        let nodes: Vec<N> = flights
            .iter()
            .map(|a| N::new(s, a))
            .collect::<Result<_, _>>()?;
        Ok(Self {
            nodes,
            wiring: buses
                .iter()
                .enumerate()
                .map(|(i, b)| Wiring {
                    ins: N::In::resolve(b),
                    outs: staging
                        .get(i)
                        .map_or_else(|| N::Out::resolve(b), N::Out::resolve),
                })
                .collect(),
            _staging: staging,
            pairs,
            lead_ticks,
            due: std::sync::Arc::new(std::sync::atomic::AtomicU64::new(u64::MAX)),
        })
    }
}

/// Hands a staged node's outputs to its flights at the tick they are of,
/// before any node of that tick runs. It runs every tick.
pub(crate) struct Commit<N: Node> {
    pairs: Vec<OutPair<N>>,
    due: std::sync::Arc<std::sync::atomic::AtomicU64>,
}

impl<N: Node> Task<()> for Commit<N> {
    fn run(&mut self, ctx: &TickCtx<'_>, _: &mut ()) {
        use std::sync::atomic::Ordering::Relaxed;
        if self.due.load(Relaxed) != ctx.tick {
            return;
        }
        self.due.store(u64::MAX, Relaxed);
        for &(from, to) in &self.pairs {
            // SAFETY: both are cells of live buses (the batch's staging and
            // the flight's), distinct; no step runs during a commit.
            unsafe { N::Out::copy(from, to) };
            N::Out::stamp(to, ctx.tick);
        }
    }
}

impl<N: Node> Task<()> for NodeBatch<N> {
    fn run(&mut self, ctx: &TickCtx<'_>, _: &mut ()) {
        N::step_batch(
            &mut self.nodes,
            ctx,
            &mut BatchIo {
                wiring: &self.wiring,
                tick: ctx.tick + self.lead_ticks,
            },
        );
        if !self.pairs.is_empty() {
            self.due.store(
                ctx.tick + self.lead_ticks,
                std::sync::atomic::Ordering::Relaxed,
            );
        }
    }
}

impl<N: Node> LockstepNode for NodeBatch<N> {
    fn commit(&self) -> Option<Box<dyn Task<()>>> {
        (!self.pairs.is_empty()).then(|| {
            Box::new(Commit::<N> {
                pairs: self.pairs.clone(),
                due: self.due.clone(),
            }) as Box<dyn Task<()>>
        })
    }

    fn initial_at(&mut self, tick: u64) {
        let mut io = BatchIo {
            wiring: &self.wiring,
            tick,
        };
        for (i, n) in self.nodes.iter().enumerate() {
            let (_, out) = io.get(i);
            n.initial(out);
        }
        if !self.pairs.is_empty() {
            self.due.store(tick, std::sync::atomic::Ordering::Relaxed);
        }
    }

    fn snapshots(&self) -> Vec<Vec<u8>> {
        self.nodes.iter().map(crate::node::snapshot_bytes).collect()
    }

    fn restore(&mut self, i: usize, bytes: &[u8]) -> Result<(), SnapshotError> {
        let n = self.nodes.get_mut(i).ok_or(SnapshotError::NoFlight(i))?;
        crate::node::restore_bytes(n, bytes)
    }

    fn take_staged(&mut self, old: &mut dyn LockstepNode) {
        use std::sync::atomic::Ordering::Relaxed;
        let Some(old) = old.as_any_mut().downcast_mut::<NodeBatch<N>>() else {
            return;
        };
        if old.pairs.len() != self.pairs.len() || old.due.load(Relaxed) == u64::MAX {
            return;
        }
        for (o, n) in old.pairs.iter().zip(&self.pairs) {
            // SAFETY: two staging buses' cells of the same ports, distinct;
            // no step runs during a renewal.
            unsafe { N::Out::copy(o.0, n.0) };
        }
        self.due.store(old.due.load(Relaxed), Relaxed);
    }

    fn ingress(&self) -> Option<crate::node::Ingress> {
        self.nodes.first().and_then(|n| n.ingress())
    }

    fn offer(&mut self, datagram: &[u8]) {
        for n in &mut self.nodes {
            n.offer(datagram);
        }
    }

    fn as_any_mut(&mut self) -> &mut dyn std::any::Any {
        self
    }
}
