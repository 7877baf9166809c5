//! Release schedules of periodic loops on an integer-nanosecond base tick.
//!
//! One data structure serves both the lockstep simulation and the real-time
//! executor: a loop of period `P` has releases at `n·P`; each release is mapped
//! to the first base tick at or after it, `ceil(n·P / B)`. The real-time
//! executor wakes at `epoch + tick·B + phase`.

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Index of a loop inside its [`Schedule`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct LoopId(pub usize);

/// One periodic loop: its name, its period and its phase inside a base tick.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoopSpec {
    pub name: String,
    /// Period in integer nanoseconds; must be at least the base tick.
    pub period_ns: u64,
    /// Offset of the wake-up after the tick's start, for the real-time executor.
    #[serde(default)]
    pub phase_ns: u64,
}

#[derive(Debug, Error, PartialEq, Eq)]
pub enum ScheduleError {
    #[error("base tick must be positive")]
    ZeroBase,
    #[error("loop `{name}`: period {period_ns} ns is shorter than the base tick {base_ns} ns")]
    PeriodBelowBase {
        name: String,
        period_ns: u64,
        base_ns: u64,
    },
    #[error("loop `{name}`: phase {phase_ns} ns is not inside the base tick of {base_ns} ns")]
    PhaseOutsideTick {
        name: String,
        phase_ns: u64,
        base_ns: u64,
    },
    #[error("loop `{0}` is declared twice")]
    Duplicate(String),
    #[error("no loop named `{0}`")]
    Unknown(String),
}

/// A base tick and the loops released on it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Schedule {
    base_ns: u64,
    loops: Vec<LoopSpec>,
}

impl Schedule {
    pub fn new(base_ns: u64, loops: Vec<LoopSpec>) -> Result<Self, ScheduleError> {
        if base_ns == 0 {
            return Err(ScheduleError::ZeroBase);
        }
        for (i, l) in loops.iter().enumerate() {
            if l.period_ns < base_ns {
                return Err(ScheduleError::PeriodBelowBase {
                    name: l.name.clone(),
                    period_ns: l.period_ns,
                    base_ns,
                });
            }
            if l.phase_ns >= base_ns {
                return Err(ScheduleError::PhaseOutsideTick {
                    name: l.name.clone(),
                    phase_ns: l.phase_ns,
                    base_ns,
                });
            }
            if loops[..i].iter().any(|o| o.name == l.name) {
                return Err(ScheduleError::Duplicate(l.name.clone()));
            }
        }
        Ok(Self { base_ns, loops })
    }

    pub fn base_ns(&self) -> u64 {
        self.base_ns
    }

    pub fn loops(&self) -> &[LoopSpec] {
        &self.loops
    }

    pub fn spec(&self, id: LoopId) -> &LoopSpec {
        &self.loops[id.0]
    }

    pub fn id(&self, name: &str) -> Result<LoopId, ScheduleError> {
        self.loops
            .iter()
            .position(|l| l.name == name)
            .map(LoopId)
            .ok_or_else(|| ScheduleError::Unknown(name.to_string()))
    }

    /// Whether loop `id` is released on base tick `tick`: some release `n·P`
    /// lies in `((tick−1)·B, tick·B]`.
    pub fn is_due(&self, id: LoopId, tick: u64) -> bool {
        if tick == 0 {
            return true;
        }
        let p = self.loops[id.0].period_ns as u128;
        let b = self.base_ns as u128;
        let k = tick as u128;
        (k * b) / p != ((k - 1) * b) / p
    }

    /// The slower loops released on `tick`, as bits by loop index (the
    /// first 64 loops; a loop of the base period is due on every tick and
    /// sets none): ticks of one mask see the same jobs, so the same
    /// arrivals (a spin window is learnt per mask).
    pub fn due_mask(&self, tick: u64) -> u64 {
        (self.loops.iter().enumerate().take(64))
            .filter(|(i, l)| l.period_ns > self.base_ns && self.is_due(LoopId(*i), tick))
            .fold(0, |m, (i, _)| m | 1 << i)
    }

    /// The base tick that serves release `n` of loop `id`.
    pub fn release_tick(&self, id: LoopId, n: u64) -> u64 {
        let p = self.loops[id.0].period_ns as u128;
        let b = self.base_ns as u128;
        ((n as u128 * p).div_ceil(b)) as u64
    }

    /// The latest release tick of loop `id` at or before `tick`: release
    /// n = ⌊tick·B / P⌋ runs on ⌈n·P / B⌉.
    pub fn last_release_at_or_before(&self, id: LoopId, tick: u64) -> u64 {
        let p = self.loops[id.0].period_ns as u128;
        let b = self.base_ns as u128;
        let n = tick as u128 * b / p;
        (n * p).div_ceil(b) as u64
    }

    /// Wake-up time of loop `id` on `tick`, relative to the epoch.
    pub fn wake_ns(&self, id: LoopId, tick: u64) -> u64 {
        tick * self.base_ns + self.loops[id.0].phase_ns
    }

    /// Time of `tick` in seconds from the epoch (`tick·B / 1e9`).
    pub fn tick_s(&self, tick: u64) -> f64 {
        (tick as u128 * self.base_ns as u128) as f64 / 1e9
    }

    /// A cursor over the release ticks of `id`, from tick 0.
    pub fn releases(&self, id: LoopId) -> Releases {
        Releases {
            period_ns: self.loops[id.0].period_ns,
            base_ns: self.base_ns,
            n: 0,
            next_tick: 0,
        }
    }
}

/// Walks the release ticks of one loop in order; one division per release,
/// none per tick, so it is cheap on the hot path.
#[derive(Clone, Debug)]
pub struct Releases {
    period_ns: u64,
    base_ns: u64,
    n: u64,
    next_tick: u64,
}

impl Releases {
    /// The next tick at which this loop runs.
    pub fn next_tick(&self) -> u64 {
        self.next_tick
    }

    /// True when `tick` is a release tick; consumes it. Ticks must be given in
    /// increasing order.
    #[inline]
    pub fn take(&mut self, tick: u64) -> bool {
        if tick < self.next_tick {
            return false;
        }
        // Skip releases merged into this tick (only possible if P < B, which
        // Schedule::new forbids) or passed over by a caller that jumped ahead.
        while self.next_tick <= tick {
            self.n += 1;
            self.next_tick = if self.period_ns == self.base_ns {
                self.n
            } else {
                match self.n.checked_mul(self.period_ns) {
                    Some(t) => t.div_ceil(self.base_ns),
                    None => {
                        ((self.n as u128 * self.period_ns as u128).div_ceil(self.base_ns as u128))
                            as u64
                    }
                }
            };
        }
        true
    }

    /// Release number that `take` just accepted (0 for the first release).
    pub fn count(&self) -> u64 {
        self.n
    }
}

/// The tick of the newest sample of a stream that exists at tick `k`: its
/// producer's latest release at or before k − lead, plus lead (`lead_ticks`;
/// before the first such release, tick 0, the leading node's `initial`). A
/// consumer waits for it; between a slow producer's samples it is the one
/// in force.
pub fn tick_in_force(schedule: &Schedule, producer: LoopId, lead: u64, k: u64) -> u64 {
    if k < lead {
        return 0;
    }
    schedule.last_release_at_or_before(producer, k - lead) + lead
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_last_release_is_the_latest_due_tick() {
        let s = Schedule::new(
            10_000_000,
            vec![LoopSpec {
                name: "outer".into(),
                period_ns: 66_666_667,
                phase_ns: 0,
            }],
        )
        .unwrap();
        let id = LoopId(0);
        let mut last = 0;
        for t in 0..2000 {
            if s.is_due(id, t) {
                last = t;
            }
            assert_eq!(s.last_release_at_or_before(id, t), last, "tick {t}");
        }
    }

    fn sched() -> Schedule {
        Schedule::new(
            10_000_000,
            vec![
                LoopSpec {
                    name: "inner".into(),
                    period_ns: 10_000_000,
                    phase_ns: 0,
                },
                LoopSpec {
                    name: "outer15".into(),
                    period_ns: 66_666_667,
                    phase_ns: 3_000_000,
                },
                LoopSpec {
                    name: "alt".into(),
                    period_ns: 200_000_000,
                    phase_ns: 0,
                },
                LoopSpec {
                    name: "outer20".into(),
                    period_ns: 50_000_000,
                    phase_ns: 0,
                },
            ],
        )
        .unwrap()
    }

    #[test]
    fn fifteen_hertz_on_a_ten_ms_grid() {
        let s = sched();
        let id = s.id("outer15").unwrap();
        let ticks: Vec<u64> = (0..40).filter(|&k| s.is_due(id, k)).collect();
        // releases at 0, 66.67, 133.33, 200.0, 266.67, 333.33 ms -> ticks 0,7,14,21,27,34
        assert_eq!(ticks, vec![0, 7, 14, 21, 27, 34]);
        let alt = s.id("alt").unwrap();
        let ticks: Vec<u64> = (0..61).filter(|&k| s.is_due(alt, k)).collect();
        assert_eq!(ticks, vec![0, 20, 40, 60]);
    }

    #[test]
    fn a_due_mask_names_the_slower_loops_of_its_tick() {
        let s = sched();
        // bits: outer15 = 2, alt = 4, outer20 = 8; inner (the base) never
        assert_eq!(s.due_mask(0), 2 | 4 | 8);
        assert_eq!(s.due_mask(1), 0);
        assert_eq!(s.due_mask(5), 8);
        assert_eq!(s.due_mask(7), 2);
        assert_eq!(s.due_mask(20), 4 | 8);
        assert_eq!(s.due_mask(21), 2);
    }

    #[test]
    fn cursor_agrees_with_is_due() {
        let s = sched();
        for l in 0..s.loops().len() {
            let id = LoopId(l);
            let mut c = s.releases(id);
            for k in 0..20_000u64 {
                assert_eq!(c.take(k), s.is_due(id, k), "loop {l} tick {k}");
            }
            assert_eq!(
                s.release_tick(id, 3),
                (0..).filter(|&k| s.is_due(id, k)).nth(3).unwrap()
            );
        }
    }

    #[test]
    fn bad_specs_are_refused() {
        let e = Schedule::new(
            10,
            vec![LoopSpec {
                name: "x".into(),
                period_ns: 5,
                phase_ns: 0,
            }],
        );
        assert!(matches!(e, Err(ScheduleError::PeriodBelowBase { .. })));
        let e = Schedule::new(
            10,
            vec![LoopSpec {
                name: "x".into(),
                period_ns: 20,
                phase_ns: 10,
            }],
        );
        assert!(matches!(e, Err(ScheduleError::PhaseOutsideTick { .. })));
        let l = LoopSpec {
            name: "x".into(),
            period_ns: 20,
            phase_ns: 0,
        };
        assert_eq!(
            Schedule::new(10, vec![l.clone(), l]),
            Err(ScheduleError::Duplicate("x".into()))
        );
    }

    #[test]
    fn wake_times_are_absolute() {
        let s = sched();
        let id = s.id("outer15").unwrap();
        assert_eq!(s.wake_ns(id, 7), 73_000_000);
        assert_eq!(s.tick_s(3000), 30.0);
    }
}
