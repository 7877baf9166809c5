//! The snapshots the keeper keeps of every node, so that they outlive the
//! node and any supervisor: the last 32 of each (8 of a bulk one). A
//! supervisor chooses by resume tick; the keeper writes the restore file.

use crate::restore::{NodeRestore, RestoreError, RestoreFile};
use crate::transport::{Subscriber, Transport, TransportError};
use hoverguard_schemas::{bulk_state_stream, state_stream, BulkSnapshot, NodeSnapshot};
use std::collections::{BTreeMap, VecDeque};
use std::path::Path;

/// Snapshots kept per node: enough to go back past a slow loop's release.
const KEPT: usize = 32;
/// Bulk snapshots kept (the tracker's, 0.8 MiB each, at 15 Hz): 0.5 s of them.
const KEPT_BULK: usize = 8;

/// A node's snapshot stream, by the size of its state.
enum StateSub {
    Fixed(Subscriber<NodeSnapshot>),
    Bulk(Subscriber<BulkSnapshot>),
}

pub struct Kept {
    subs: Vec<(String, StateSub)>,
    kept: BTreeMap<String, VecDeque<(u64, Vec<u8>)>>,
}

/// Appends one snapshot to a node's queue of kept ones.
fn keep(q: &mut VecDeque<(u64, Vec<u8>)>, resume_tick: u64, state: &[u8], cap: usize) {
    // a redo after a restart publishes older ticks again: keep them in order
    while q.back().is_some_and(|(r, _)| *r >= resume_tick) {
        q.pop_back();
    }
    q.push_back((resume_tick, state.to_vec()));
    if q.len() > cap {
        q.pop_front();
    }
}

impl Kept {
    /// Subscribes to the snapshots of `nodes`: (name, whether its state is bulk).
    pub fn new(t: &Transport, nodes: &[(String, bool)]) -> Result<Self, TransportError> {
        let mut subs = Vec::new();
        for (node, bulk) in nodes {
            // a stream's name lives as long as its port: once per node and keeper
            let sub = if *bulk {
                let stream: &'static str = Box::leak(bulk_state_stream(node).into_boxed_str());
                let buffer = hoverguard_schemas::limits_of(stream).subscriber_max_buffer;
                StateSub::Bulk(t.subscriber_at::<BulkSnapshot>(stream, buffer)?)
            } else {
                let stream: &'static str = Box::leak(state_stream(node).into_boxed_str());
                StateSub::Fixed(
                    t.subscriber_at::<NodeSnapshot>(stream, hoverguard_schemas::STATE_BUFFER)?,
                )
            };
            subs.push((node.clone(), sub));
        }
        Ok(Self {
            subs,
            kept: BTreeMap::new(),
        })
    }

    /// Takes what arrived, read in place: a bulk snapshot is copied once.
    pub fn poll(&mut self) -> Result<(), TransportError> {
        for (node, sub) in &mut self.subs {
            let q = self.kept.entry(node.clone()).or_default();
            match sub {
                StateSub::Fixed(sub) => sub.drain_with(|s| {
                    let len = (s.len as usize).min(s.state.len());
                    keep(q, s.resume_tick, &s.state[..len], KEPT)
                })?,
                StateSub::Bulk(sub) => sub.drain_with(|s| {
                    let len = (s.len as usize).min(s.state.len());
                    keep(q, s.resume_tick, &s.state[..len], KEPT_BULK)
                })?,
            };
        }
        Ok(())
    }

    /// The resume ticks kept of each of `nodes`, oldest first.
    pub fn ticks(&self, nodes: &[String]) -> BTreeMap<String, Vec<u64>> {
        nodes
            .iter()
            .map(|n| {
                let q = self
                    .kept
                    .get(n)
                    .map(|q| q.iter().map(|(r, _)| *r).collect());
                (n.clone(), q.unwrap_or_default())
            })
            .collect()
    }

    /// Writes `path`: each picked (node, resume tick) with its state. A
    /// pick the keeper no longer has is left out (the node starts afresh).
    pub fn write_restore(
        &self,
        path: &Path,
        service: &str,
        incarnation: u32,
        picks: &[(String, u64)],
    ) -> Result<Vec<(String, u64, usize)>, RestoreError> {
        let nodes: Vec<NodeRestore> = picks
            .iter()
            .filter_map(|(node, tick)| {
                let (r, state) = self.kept.get(node)?.iter().find(|(r, _)| r == tick)?;
                Some(NodeRestore {
                    node: node.clone(),
                    resume_tick: *r,
                    state: state.clone(),
                })
            })
            .collect();
        let made = nodes
            .iter()
            .map(|n| (n.node.clone(), n.resume_tick, n.state.len()))
            .collect();
        RestoreFile {
            service: service.to_string(),
            incarnation,
            nodes,
        }
        .write(path)?;
        Ok(made)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_redo_replaces_what_it_makes_again_and_the_queue_is_capped() {
        let mut q = VecDeque::new();
        for r in [1, 2, 3, 4] {
            keep(&mut q, r, &[r as u8], 3);
        }
        assert_eq!(q.iter().map(|x| x.0).collect::<Vec<_>>(), [2, 3, 4]);
        // a replacement redoes from tick 3: 3 and 4 are made again
        keep(&mut q, 3, &[30], 3);
        assert_eq!(q.iter().map(|x| x.0).collect::<Vec<_>>(), [2, 3]);
        assert_eq!(q.back().unwrap().1, [30]);
    }
}
