//! A tick-tagged handoff between two threads of one process.
//!
//! The writer never blocks and the reader never spins: each slot is a
//! seqlock made of atomics, and a reader that finds nothing (or a slot being
//! written) parks until the writer unparks it. This matters under SCHED_FIFO
//! on one CPU: a higher-priority reader that spun on a half-written slot
//! would keep the lower-priority writer from ever finishing it (a lock-free
//! queue such as crossbeam's array channel can do exactly that).

use std::sync::atomic::{fence, AtomicU64, Ordering};
use std::thread::Thread;
use std::time::Duration;

const SLOTS: usize = 16;

struct Slot<const W: usize> {
    /// 0 empty; odd while being written; 2·(tick + 1) once it holds `tick`.
    seq: AtomicU64,
    words: [AtomicU64; W],
}

/// Values of `W` words, each tagged with its tick; one writer, one reader.
pub struct TickCell<const W: usize> {
    slots: Vec<Slot<W>>,
    next: AtomicU64,
    reader: Thread,
}

/// What a wait for one tick found.
#[derive(Debug, PartialEq, Eq)]
pub enum Handoff<const W: usize> {
    Ready([u64; W]),
    /// The value of the wanted tick is gone; the oldest held is of this tick.
    Lost {
        oldest: u64,
    },
    TimedOut,
    Stopped,
}

impl<const W: usize> TickCell<W> {
    /// `reader` is the thread that waits; the writer unparks it.
    pub fn new(reader: Thread) -> Self {
        let slots = (0..SLOTS)
            .map(|_| Slot {
                seq: AtomicU64::new(0),
                words: std::array::from_fn(|_| AtomicU64::new(0)),
            })
            .collect();
        Self {
            slots,
            next: AtomicU64::new(0),
            reader,
        }
    }

    /// Stores the value of `tick` (single writer) and wakes the reader.
    pub fn publish(&self, tick: u64, value: [u64; W]) {
        let n = self.next.fetch_add(1, Ordering::Relaxed) as usize % SLOTS;
        let slot = &self.slots[n];
        let s = slot.seq.load(Ordering::Relaxed);
        slot.seq.store(s | 1, Ordering::Relaxed);
        fence(Ordering::Release);
        for (w, v) in slot.words.iter().zip(value) {
            w.store(v, Ordering::Relaxed);
        }
        slot.seq.store(2 * (tick + 1), Ordering::Release);
        self.reader.unpark();
    }

    fn read(slot: &Slot<W>) -> Option<(u64, [u64; W])> {
        let s1 = slot.seq.load(Ordering::Acquire);
        if s1 == 0 || s1 & 1 == 1 {
            return None;
        }
        let v = std::array::from_fn(|i| slot.words[i].load(Ordering::Relaxed));
        fence(Ordering::Acquire);
        (slot.seq.load(Ordering::Relaxed) == s1).then_some((s1 / 2 - 1, v))
    }

    /// The value of `tick` if it is there; never waits.
    pub fn try_get(&self, tick: u64) -> Result<Option<[u64; W]>, u64> {
        let mut oldest = u64::MAX;
        let mut full = 0;
        for slot in &self.slots {
            if let Some((t, v)) = Self::read(slot) {
                if t == tick {
                    return Ok(Some(v));
                }
                oldest = oldest.min(t);
                full += 1;
            }
        }
        // every slot holds a later tick: the wanted one was overwritten
        if full == SLOTS && oldest > tick {
            return Err(oldest);
        }
        Ok(None)
    }

    /// Waits, parked, for the value of `tick` until `limit_ns` (CLOCK_MONOTONIC),
    /// polling `stop` at least every 10 ms.
    pub fn wait_for(&self, tick: u64, limit_ns: u64, stop: &dyn Fn() -> bool) -> Handoff<W> {
        loop {
            match self.try_get(tick) {
                Ok(Some(v)) => return Handoff::Ready(v),
                Err(oldest) => return Handoff::Lost { oldest },
                Ok(None) => {}
            }
            if stop() {
                return Handoff::Stopped;
            }
            let now = crate::clock::monotonic_ns();
            if now >= limit_ns {
                return Handoff::TimedOut;
            }
            std::thread::park_timeout(Duration::from_nanos((limit_ns - now).min(10_000_000)));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::monotonic_ns;
    use std::sync::Arc;

    #[test]
    fn values_arrive_by_tick_across_threads() {
        let cell = Arc::new(TickCell::<2>::new(std::thread::current()));
        let w = cell.clone();
        let t = std::thread::spawn(move || {
            for k in [0u64, 5, 10, 15] {
                std::thread::sleep(Duration::from_millis(2));
                w.publish(k, [k, k * 2]);
            }
        });
        for k in [0u64, 5, 10, 15] {
            assert_eq!(
                cell.wait_for(k, monotonic_ns() + 2_000_000_000, &|| false),
                Handoff::Ready([k, 2 * k])
            );
        }
        t.join().unwrap();
        assert_eq!(
            cell.wait_for(20, monotonic_ns() + 1_000_000, &|| false),
            Handoff::TimedOut
        );
        assert_eq!(cell.wait_for(20, u64::MAX, &|| true), Handoff::Stopped);
    }

    #[test]
    fn an_overwritten_tick_is_reported() {
        let cell = TickCell::<1>::new(std::thread::current());
        for k in 0..40u64 {
            cell.publish(k, [k]);
        }
        assert_eq!(cell.try_get(39), Ok(Some([39])));
        assert_eq!(cell.try_get(30), Ok(Some([30])));
        assert_eq!(cell.try_get(3), Err(24));
    }
}
