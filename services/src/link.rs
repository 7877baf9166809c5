//! Transport faults of a scenario, as both executors apply them to a
//! stream: which sample each `[[faults]]` entry hits is a pure function of
//! (seed, fault index, measurement key), so the process and the lockstep
//! run lose the same measurements, and a restarted publisher draws what the
//! first one would have.

use crate::faults::{FaultSpec, Target, TransportFault};
use crate::rng::draw;
use crate::scenario::Scenario;

/// One transport fault on one stream: its window in ticks, its probability
/// and its kind.
#[derive(Clone, Debug)]
pub struct LinkFault {
    pub index: u64,
    pub first: u64,
    pub last: u64,
    pub probability: f64,
    pub kind: LinkKind,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LinkKind {
    Drop,
    Corrupt(u32),
    Stale,
    Duplicate,
    /// (delay, jitter) [ns]
    Delay(u64, u64),
    Reorder,
}

impl LinkKind {
    /// The fault's kind, as a scenario names it.
    pub fn name(self) -> &'static str {
        match self {
            LinkKind::Drop => "drop",
            LinkKind::Corrupt(_) => "corrupt",
            LinkKind::Stale => "stale",
            LinkKind::Duplicate => "duplicate",
            LinkKind::Delay(..) => "delay",
            LinkKind::Reorder => "reorder",
        }
    }

    /// A consumer never uses the sample: lost, or rejected on arrival
    /// (checksum, or a tick no newer than the one in use).
    pub fn loses(self) -> bool {
        matches!(
            self,
            LinkKind::Drop | LinkKind::Corrupt(_) | LinkKind::Stale | LinkKind::Reorder
        )
    }
}

impl LinkFault {
    /// Whether the fault hits the sample of `tick` whose measurement is `key`.
    pub fn hits(&self, seed: u64, tick: u64, key: u64) -> bool {
        (self.first..=self.last).contains(&tick)
            && (self.probability >= 1.0 || draw(seed, self.index, key, 0) < self.probability)
    }

    /// A `delay`'s lateness for the measurement `key` [ns]: uniform in
    /// [d − j, d + j].
    pub fn delay_ns(&self, seed: u64, key: u64) -> u64 {
        match self.kind {
            LinkKind::Delay(d, j) => {
                let u = draw(seed, self.index, key, 100);
                (d as f64 + j as f64 * (2.0 * u - 1.0)).max(0.0) as u64
            }
            _ => 0,
        }
    }

    /// The tick at which a delayed sample of `tick` is due: its delay in
    /// whole ticks, rounded up, after the sample's own tick, and never before
    /// `after`, the one delayed before it (in order). Both executors release
    /// it at their first send at or past it, so a busy host cannot move it.
    pub fn due_tick(delay_ns: u64, tick_ns: u64, tick: u64, after: u64) -> u64 {
        after.max(tick + delay_ns.div_ceil(tick_ns))
    }
}

/// The transport faults of `stream` in the scenario.
pub fn link_faults(s: &Scenario, stream: &str) -> Vec<LinkFault> {
    let tick_s = s.tick_s();
    let t = |x: f64| (x / tick_s).round().max(0.0) as u64;
    s.faults
        .iter()
        .enumerate()
        .filter(|(_, f)| f.target == Target::Stream(stream.to_string()))
        .filter_map(|(i, f)| {
            let FaultSpec::Transport(spec) = &f.spec else {
                return None;
            };
            let [start, end] = spec.window();
            let kind = match *spec {
                TransportFault::Drop { .. } => LinkKind::Drop,
                TransportFault::Corrupt { bits, .. } => LinkKind::Corrupt(bits),
                TransportFault::Stale { .. } => LinkKind::Stale,
                TransportFault::Duplicate { .. } => LinkKind::Duplicate,
                TransportFault::Delay {
                    delay_ms,
                    jitter_ms,
                    ..
                } => LinkKind::Delay((delay_ms * 1e6) as u64, (jitter_ms * 1e6) as u64),
                TransportFault::Reorder { .. } => LinkKind::Reorder,
            };
            Some(LinkFault {
                index: i as u64,
                first: t(start),
                last: t(end),
                probability: f.probability.unwrap_or(1.0),
                kind,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fault_hits_by_its_probability_and_only_in_its_window() {
        let f = LinkFault {
            index: 3,
            first: 100,
            last: 10_099,
            probability: 0.3,
            kind: LinkKind::Drop,
        };
        let hit = (100..10_100).filter(|&k| f.hits(7, k, k)).count();
        assert!((2700..3300).contains(&hit), "{hit} of 10000");
        assert!(!f.hits(7, 99, 99) && !f.hits(7, 10_100, 10_100));
        // the same key is hit or spared in every copy of it
        assert_eq!(f.hits(7, 500, 42), f.hits(7, 501, 42));
        let d = LinkFault {
            kind: LinkKind::Delay(30_000_000, 10_000_000),
            ..f
        };
        let ns: Vec<u64> = (0..1000).map(|k| d.delay_ns(1, k)).collect();
        assert!(ns.iter().all(|&x| (20_000_000..=40_000_000).contains(&x)));
        let mean = ns.iter().sum::<u64>() as f64 / 1000.0;
        assert!((mean - 30e6).abs() < 1e6, "{mean}");
    }

    #[test]
    fn a_delay_is_due_in_whole_ticks_after_its_sample_and_in_order() {
        let ms = 1_000_000;
        // 20 ms late at 10 ms ticks: due two ticks on; 20.5 ms: three
        assert_eq!(LinkFault::due_tick(20 * ms, 10 * ms, 100, 0), 102);
        assert_eq!(LinkFault::due_tick(20 * ms + ms / 2, 10 * ms, 100, 0), 103);
        assert_eq!(LinkFault::due_tick(0, 10 * ms, 100, 0), 100);
        // never before the sample delayed before it
        assert_eq!(LinkFault::due_tick(10 * ms, 10 * ms, 101, 104), 104);
    }
}
