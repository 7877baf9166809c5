//! Deterministic multi-rate lockstep executor.
//!
//! Runs a fixed, ordered list of tasks on the base tick of a [`Schedule`]. On
//! each tick every task whose loop is due runs, in the order given, so the
//! intra-tick order (sample, outer, inner, log, integrate) is data, not code.

use crate::schedule::{LoopId, Releases, Schedule};

/// A unit of work bound to one loop of the schedule. `Bus` is whatever the
/// application passes between its tasks; the executor never looks inside.
pub trait Task<Bus> {
    fn run(&mut self, ctx: &TickCtx<'_>, bus: &mut Bus);
}

/// What a task knows of the current tick: its number and which loops are due.
pub struct TickCtx<'a> {
    pub tick: u64,
    due: &'a [bool],
}

impl<'a> TickCtx<'a> {
    /// `due[l]`: whether loop `l` of the schedule is released on `tick`.
    pub fn new(tick: u64, due: &'a [bool]) -> Self {
        Self { tick, due }
    }

    /// Whether loop `id` is released on this tick.
    #[inline]
    pub fn due(&self, id: LoopId) -> bool {
        self.due[id.0]
    }
}

/// One entry of the run order.
pub struct Slot<'a, Bus> {
    pub loop_id: LoopId,
    pub task: &'a mut dyn Task<Bus>,
}

pub struct Lockstep<'s> {
    schedule: &'s Schedule,
}

impl<'s> Lockstep<'s> {
    pub fn new(schedule: &'s Schedule) -> Self {
        Self { schedule }
    }

    /// Runs ticks `0..=last_tick`. Allocates once, before the first tick.
    pub fn run<Bus>(&self, last_tick: u64, bus: &mut Bus, slots: &mut [Slot<'_, Bus>]) {
        self.run_range(0, last_tick, bus, slots)
    }

    /// Runs ticks `from..=to`, as the same ticks of a run from 0 (a flight
    /// resumed from snapshots).
    pub fn run_range<Bus>(&self, from: u64, to: u64, bus: &mut Bus, slots: &mut [Slot<'_, Bus>]) {
        self.run_inner(from, to, bus, slots, None)
    }

    /// As [`Lockstep::run_range`], timing each slot's runs: `cost[i]` gets
    /// (total ns, runs) of slot i. The clock read is counted in; a caller
    /// subtracts [`clock_pair_ns`] per run.
    pub fn run_range_timed<Bus>(
        &self,
        from: u64,
        to: u64,
        bus: &mut Bus,
        slots: &mut [Slot<'_, Bus>],
        cost: &mut [(u64, u64)],
    ) {
        self.run_inner(from, to, bus, slots, Some(cost))
    }

    fn run_inner<Bus>(
        &self,
        from: u64,
        to: u64,
        bus: &mut Bus,
        slots: &mut [Slot<'_, Bus>],
        mut cost: Option<&mut [(u64, u64)]>,
    ) {
        let n = self.schedule.loops().len();
        let mut cursors: Vec<Releases> =
            (0..n).map(|l| self.schedule.releases(LoopId(l))).collect();
        let mut due = vec![false; n];
        for tick in 0..from.min(to.saturating_add(1)) {
            for c in cursors.iter_mut() {
                c.take(tick);
            }
        }
        for tick in from..=to {
            for (l, c) in cursors.iter_mut().enumerate() {
                due[l] = c.take(tick);
            }
            let ctx = TickCtx { tick, due: &due };
            for (i, slot) in slots.iter_mut().enumerate() {
                if due[slot.loop_id.0] {
                    match cost.as_deref_mut() {
                        None => slot.task.run(&ctx, bus),
                        Some(c) => {
                            let t0 = crate::clock::monotonic_ns();
                            slot.task.run(&ctx, bus);
                            c[i].0 += crate::clock::monotonic_ns() - t0;
                            c[i].1 += 1;
                        }
                    }
                }
            }
        }
    }
}

/// What one pair of clock reads costs, the least of many: the part of a
/// timed run that is the clock's.
pub fn clock_pair_ns() -> u64 {
    (0..1000)
        .map(|_| {
            let t0 = crate::clock::monotonic_ns();
            crate::clock::monotonic_ns() - t0
        })
        .min()
        .unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::schedule::LoopSpec;

    struct Rec(&'static str);
    impl Task<Vec<(u64, &'static str)>> for Rec {
        fn run(&mut self, ctx: &TickCtx<'_>, bus: &mut Vec<(u64, &'static str)>) {
            bus.push((ctx.tick, self.0));
        }
    }

    #[test]
    fn order_and_rates() {
        let s = Schedule::new(
            10,
            vec![
                LoopSpec {
                    name: "fast".into(),
                    period_ns: 10,
                    phase_ns: 0,
                },
                LoopSpec {
                    name: "slow".into(),
                    period_ns: 25,
                    phase_ns: 0,
                },
            ],
        )
        .unwrap();
        let (mut a, mut b, mut c) = (Rec("sample"), Rec("outer"), Rec("inner"));
        let mut log = Vec::new();
        let fast = s.id("fast").unwrap();
        let slow = s.id("slow").unwrap();
        Lockstep::new(&s).run(
            5,
            &mut log,
            &mut [
                Slot {
                    loop_id: fast,
                    task: &mut a,
                },
                Slot {
                    loop_id: slow,
                    task: &mut b,
                },
                Slot {
                    loop_id: fast,
                    task: &mut c,
                },
            ],
        );
        // slow releases at 0, 25, 50 -> ticks 0, 3, 5
        let outer: Vec<u64> = log.iter().filter(|e| e.1 == "outer").map(|e| e.0).collect();
        assert_eq!(outer, vec![0, 3, 5]);
        assert_eq!(&log[..3], &[(0, "sample"), (0, "outer"), (0, "inner")]);
        assert_eq!(log.len(), 6 * 2 + 3);
    }
}
