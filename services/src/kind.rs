//! Where a node type meets both executors: [`NodeDecl::of`] makes a graph
//! entry of node type `N`, whose kind steps `N` in lockstep batches
//! ([`crate::sim::batch::NodeBatch`]) and runs it on a process's thread
//! ([`crate::process::runner::run_node`]). Above the graph and both
//! executors, below the flight's table.

use crate::graph::{BatchOf, Class, LockstepNode, NodeDecl, NodeKind, Period};
use crate::node::{Bus, Node, NodeError, Ports};
use crate::process::host::Host;
use std::marker::PhantomData;
use std::sync::Arc;

impl NodeDecl {
    /// The entry of node type `N`: its streams from `N::In` and `N::Out`, its lead from `N::LEAD`.
    pub fn of<N: Node>(
        name: &'static str,
        service: &'static str,
        period: Period,
        phase_us: u64,
        class: Class,
    ) -> Self {
        Self {
            name,
            service,
            period,
            phase_us,
            class,
            vehicle: false,
            due_at_next_release: N::LEAD > 0,
            lead_ticks: N::LEAD,
            let_ticks: None,
            under_let: false,
            on_overrun: Default::default(),
            outside: false,
            kind: Arc::new(KindOf::<N>(PhantomData)),
        }
    }
}

pub(crate) struct KindOf<N>(pub(crate) PhantomData<fn() -> N>);

impl<N: Node> NodeKind for KindOf<N> {
    fn inputs(&self) -> Vec<&'static str> {
        N::In::names()
    }

    fn outputs(&self) -> Vec<&'static str> {
        N::Out::names()
    }

    fn lead(&self) -> u64 {
        N::LEAD
    }

    fn output_size(&self, stream: &str) -> Option<usize> {
        let i = N::Out::names().iter().position(|n| *n == stream)?;
        N::Out::sizes().get(i).copied()
    }

    fn largest_output(&self) -> usize {
        N::Out::sizes().into_iter().max().unwrap_or(0)
    }

    fn bulk_state(&self) -> bool {
        N::BULK_STATE_BYTES > 0
    }

    fn add_slots(&self, bus: &mut Bus) {
        N::In::add_to(bus);
        N::Out::add_to(bus);
    }

    fn lockstep(&self, b: BatchOf<'_>) -> Result<Box<dyn LockstepNode>, NodeError> {
        Ok(Box::new(crate::sim::batch::NodeBatch::<N>::new(b)?))
    }

    fn run_process(
        &self,
        host: &Host,
        node: &NodeDecl,
    ) -> Result<(), crate::process::error::ProcessError> {
        crate::process::runner::run_node::<N>(host, node)
    }
}
