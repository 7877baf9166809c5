//! Transport faults in lockstep: what the process executor's publisher does
//! to a stream, as its consumers see it. A sample that is dropped, corrupted
//! (its checksum fails), stale or overtaken (reordered) is never used, so
//! the slot keeps what it held; a delayed one reaches the slot at the first
//! step of its producer at or after its due time, unless a newer sample got
//! there first; a duplicate changes nothing.

use crate::graph::Graph;
use crate::link::{link_faults, LinkFault, LinkKind};
use crate::node::{Bus, RawSlot};
use crate::scenario::Scenario;
use hoverguard_runtime::{Task, TickCtx};
use std::collections::VecDeque;

/// The transport faults of the streams one node produces, over a batch.
pub(super) struct Gate {
    streams: Vec<Gated>,
    tick_ns: u64,
}

struct Gated {
    faults: Vec<LinkFault>,
    flights: Vec<FlightSlot>,
}

struct FlightSlot {
    raw: RawSlot,
    seed: u64,
    /// The slot before the step: what the consumers held.
    saved: Vec<u8>,
    /// Delayed samples: (due tick, bytes), in order.
    delayed: VecDeque<(u64, Vec<u8>)>,
}

impl Gate {
    /// One gate per node of `graph` (None where no transport fault acts on
    /// what the node produces).
    pub(super) fn for_graph(
        graph: &Graph,
        s: &Scenario,
        buses: &[Bus],
        seeds: &[u64],
    ) -> Vec<Option<Gate>> {
        let mut gates: Vec<Option<Gate>> = graph.nodes.iter().map(|_| None).collect();
        for st in hoverguard_schemas::Stream::ALL {
            let faults = link_faults(s, st.name());
            let Some(p) = graph.producer(st.name()) else {
                continue;
            };
            if faults.is_empty() {
                continue;
            }
            let flights = buses
                .iter()
                .zip(seeds)
                .filter_map(|(b, &seed)| {
                    let raw = b.raw(st.name())?;
                    Some(FlightSlot {
                        raw,
                        seed,
                        saved: vec![0; raw.size],
                        delayed: VecDeque::new(),
                    })
                })
                .collect();
            gates[p]
                .get_or_insert_with(|| Gate {
                    streams: Vec::new(),
                    tick_ns: s.tick_ns,
                })
                .streams
                .push(Gated { faults, flights });
        }
        gates
    }

    pub(super) fn save(&mut self) {
        for g in &mut self.streams {
            for f in &mut g.flights {
                // SAFETY: between steps nothing borrows the slot; the bus
                // outlives the flight
                let b = unsafe { std::slice::from_raw_parts(f.raw.ptr.0, f.raw.size) };
                f.saved.copy_from_slice(b);
            }
        }
    }

    pub(super) fn apply(&mut self) {
        for g in &mut self.streams {
            for f in &mut g.flights {
                // SAFETY: as in `save`
                let slot = unsafe { std::slice::from_raw_parts_mut(f.raw.ptr.0, f.raw.size) };
                // nothing published this run (a staged node's commit that
                // was not due): no sample to act on
                if *slot == f.saved[..] {
                    continue;
                }
                let (tick, key) = unsafe { (f.raw.key)(f.raw.ptr.0) };
                let mut lost = false;
                let mut delay = None;
                for x in g.faults.iter().filter(|x| x.hits(f.seed, tick, key)) {
                    if x.kind.loses() {
                        lost = true;
                    } else if let LinkKind::Delay(..) = x.kind {
                        delay = Some(delay.unwrap_or(0).max(x.delay_ns(f.seed, key)));
                    }
                }
                if lost {
                    slot.copy_from_slice(&f.saved);
                } else if let Some(d) = delay {
                    let after = f.delayed.back().map_or(0, |x| x.0);
                    let due = LinkFault::due_tick(d, self.tick_ns, tick, after);
                    f.delayed.push_back((due, slot.to_vec()));
                    slot.copy_from_slice(&f.saved);
                } else {
                    // a fresh sample: whatever is still delayed is older, and
                    // stale when it comes
                    f.delayed.clear();
                }
                while f.delayed.front().is_some_and(|x| x.0 <= tick) {
                    if let Some((_, b)) = f.delayed.pop_front() {
                        slot.copy_from_slice(&b);
                    }
                }
            }
        }
    }
}

/// A node with the transport faults of its outputs: the node's run, or
/// for a staged node its commit, which is when its samples are published.
pub(super) struct WithGate<'a> {
    pub node: &'a mut dyn Task<()>,
    pub gate: &'a mut Gate,
}

impl Task<()> for WithGate<'_> {
    fn run(&mut self, ctx: &TickCtx<'_>, bus: &mut ()) {
        self.gate.save();
        self.node.run(ctx, bus);
        self.gate.apply();
    }
}

#[cfg(test)]
mod tests {
    use crate::ftc_control::Law;
    use crate::rng::RngKind;
    use crate::scenario::Scenario;
    use crate::sim::{fly, TraceRow};

    fn with(extra: &str) -> Vec<TraceRow> {
        let base = crate::scenario::builtin_text("bebop-hover").unwrap();
        let s = Scenario::from_toml(&format!("{base}\n{extra}"), "test").unwrap();
        fly(&s, Law::Ftc1, 3, RngKind::Pcg, true).trace.unwrap()
    }

    fn pose_fault(kind: &str, more: &str) -> String {
        format!("[[faults]]\nkind = \"{kind}\"\ntarget = \"pose\"\nstart = 5.0\nend = 6.0\n{more}")
    }

    fn y_v_in(tr: &[TraceRow], a: f64, b: f64) -> Vec<f64> {
        tr.iter()
            .filter(|r| r.t >= a && r.t <= b)
            .map(|r| r.y_v)
            .collect()
    }

    #[test]
    fn lost_samples_leave_the_last_pose_in_force() {
        let base = with("");
        let dropped = with(&pose_fault("drop", "probability = 1.0"));
        let held = y_v_in(&dropped, 5.0, 6.0);
        assert!(
            held.windows(2).all(|w| w[0] == w[1]),
            "no new pose in the window"
        );
        assert!(y_v_in(&base, 5.0, 6.0).windows(2).any(|w| w[0] != w[1]));
        assert_eq!(
            dropped[..495],
            base[..495],
            "nothing changes before the fault"
        );
        // corrupt, stale and overtaken samples are rejected on arrival: the same
        for k in ["corrupt", "stale", "reorder"] {
            assert_eq!(with(&pose_fault(k, "")), dropped, "{k}");
        }
        // a duplicate changes nothing
        assert_eq!(with(&pose_fault("duplicate", "")), base);
    }

    #[test]
    fn a_delay_brings_each_pose_later() {
        let base = with("");
        let late = with(&pose_fault("delay", "delay_ms = 100.0"));
        // the frame times do not depend on the flight: each pose of the
        // window comes 100 ms (10 ticks) after it came undelayed
        let changes = |tr: &[TraceRow], a: f64, b: f64| -> Vec<f64> {
            tr.windows(2)
                .filter(|w| w[1].t > a && w[1].t <= b && w[0].y_v != w[1].y_v)
                .map(|w| w[1].t)
                .collect()
        };
        let (b, l) = (changes(&base, 5.0, 5.9), changes(&late, 5.1, 6.0));
        assert!(b.len() >= 10, "{b:?}");
        assert_eq!(b.len(), l.len(), "{b:?} {l:?}");
        for (x, y) in b.iter().zip(&l) {
            assert!((y - x - 0.1).abs() < 1e-9, "{x} → {y}");
        }
    }

    #[test]
    fn a_probability_loses_that_share_of_frames_not_of_ticks() {
        let base = with("");
        let lossy = with(
            "[[faults]]\nkind = \"drop\"\ntarget = \"pose\"\nprobability = 0.5\nstart = 0.0\nend = 30.0\n",
        );
        let frames = |tr: &[TraceRow]| tr.windows(2).filter(|w| w[0].y_v != w[1].y_v).count();
        let (n0, n1) = (frames(&base), frames(&lossy));
        let share = n1 as f64 / n0 as f64;
        assert!((0.4..0.6).contains(&share), "{n1} of {n0} pose changes");
    }
}
