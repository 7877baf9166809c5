//! A tick-tagged handoff between two threads of one process.
//!
//! The writer never blocks and the reader never spins: each slot is a
//! seqlock made of atomics, and a reader that finds nothing (or a slot being
//! written) parks until the writer unparks it. This matters under SCHED_FIFO
//! on one CPU: a higher-priority reader that spun on a half-written slot
//! would keep the lower-priority writer from ever finishing it (a lock-free
//! queue such as crossbeam's array channel can do exactly that).
//!
//! [`tick_cell`] gives one [`CellWriter`] and one [`CellReader`]; neither can
//! be cloned, and publishing takes `&mut`, so the seqlock's single writer is
//! a fact of the types. The protocol is model-checked with loom:
//! `RUSTFLAGS="--cfg loom" cargo test -p hoverguard-runtime --release --lib handoff`.

#[cfg(loom)]
use loom::sync::atomic::{fence, AtomicU64, Ordering};
#[cfg(loom)]
use loom::sync::Arc;
#[cfg(not(loom))]
use std::sync::atomic::{fence, AtomicU64, Ordering};
#[cfg(not(loom))]
use std::sync::Arc;
use std::thread::Thread;
use std::time::Duration;

/// Slots of the ring; loom explores a ring of two, so that a slot is rewritten.
#[cfg(not(loom))]
const SLOTS: usize = 16;
#[cfg(loom)]
const SLOTS: usize = 2;

struct Slot<const W: usize> {
    /// 0 empty; odd while being written; 2·(tick + 1) once it holds `tick`.
    seq: AtomicU64,
    words: [AtomicU64; W],
}

struct Inner<const W: usize> {
    slots: Vec<Slot<W>>,
    /// The thread that waits; the writer unparks it.
    reader: Option<Thread>,
}

/// The one writer of a tick cell.
pub struct CellWriter<const W: usize> {
    inner: Arc<Inner<W>>,
    next: usize,
}

/// The one reader of a tick cell.
pub struct CellReader<const W: usize> {
    inner: Arc<Inner<W>>,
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

/// A cell for values of `W` words tagged with their tick. `reader` is the
/// thread that will wait on the [`CellReader`] (`None`: it never parks).
pub fn tick_cell<const W: usize>(reader: Option<Thread>) -> (CellWriter<W>, CellReader<W>) {
    let slots = (0..SLOTS)
        .map(|_| Slot {
            seq: AtomicU64::new(0),
            words: std::array::from_fn(|_| AtomicU64::new(0)),
        })
        .collect();
    let inner = Arc::new(Inner { slots, reader });
    (
        CellWriter {
            inner: inner.clone(),
            next: 0,
        },
        CellReader { inner },
    )
}

impl<const W: usize> CellWriter<W> {
    /// Stores the value of `tick` and wakes the reader.
    pub fn publish(&mut self, tick: u64, value: [u64; W]) {
        let slot = &self.inner.slots[self.next % SLOTS];
        self.next = self.next.wrapping_add(1);
        let s = slot.seq.load(Ordering::Relaxed);
        slot.seq.store(s | 1, Ordering::Relaxed);
        // the odd sequence is visible before any word changes
        fence(Ordering::Release);
        for (w, v) in slot.words.iter().zip(value) {
            w.store(v, Ordering::Relaxed);
        }
        slot.seq.store(2 * (tick + 1), Ordering::Release);
        if let Some(r) = &self.inner.reader {
            r.unpark();
        }
    }
}

impl<const W: usize> CellReader<W> {
    fn read(slot: &Slot<W>) -> Option<(u64, [u64; W])> {
        let s1 = slot.seq.load(Ordering::Acquire);
        if s1 == 0 || s1 & 1 == 1 {
            return None;
        }
        let v = std::array::from_fn(|i| slot.words[i].load(Ordering::Relaxed));
        // the words are read before the sequence is checked again
        fence(Ordering::Acquire);
        (slot.seq.load(Ordering::Relaxed) == s1).then_some((s1 / 2 - 1, v))
    }

    /// The value of `tick` if it is there; never waits. `Err(oldest)` when it
    /// was overwritten: every slot holds a later tick.
    pub fn try_get(&self, tick: u64) -> Result<Option<[u64; W]>, u64> {
        let mut oldest = u64::MAX;
        let mut full = 0;
        for slot in &self.inner.slots {
            if let Some((t, v)) = Self::read(slot) {
                if t == tick {
                    return Ok(Some(v));
                }
                oldest = oldest.min(t);
                full += 1;
            }
        }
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

#[cfg(all(test, not(loom)))]
mod tests {
    use super::*;
    use crate::clock::monotonic_ns;

    #[test]
    fn values_arrive_by_tick_across_threads() {
        let (mut w, r) = tick_cell::<2>(Some(std::thread::current()));
        let t = std::thread::spawn(move || {
            for k in [0u64, 5, 10, 15] {
                std::thread::sleep(Duration::from_millis(2));
                w.publish(k, [k, k * 2]);
            }
        });
        for k in [0u64, 5, 10, 15] {
            assert_eq!(
                r.wait_for(k, monotonic_ns() + 2_000_000_000, &|| false),
                Handoff::Ready([k, 2 * k])
            );
        }
        t.join().unwrap();
        assert_eq!(
            r.wait_for(20, monotonic_ns() + 1_000_000, &|| false),
            Handoff::TimedOut
        );
        assert_eq!(r.wait_for(20, u64::MAX, &|| true), Handoff::Stopped);
    }

    #[test]
    fn an_overwritten_tick_is_reported() {
        let (mut w, r) = tick_cell::<1>(None);
        for k in 0..40u64 {
            w.publish(k, [k]);
        }
        assert_eq!(r.try_get(39), Ok(Some([39])));
        assert_eq!(r.try_get(30), Ok(Some([30])));
        assert_eq!(r.try_get(3), Err(24));
    }
}

#[cfg(all(test, loom))]
mod loom_model {
    use super::*;

    /// Every interleaving of a writer that rewrites a slot with a reader that
    /// looks meanwhile: a value read is always whole, and of the tick asked.
    #[test]
    fn a_reader_never_sees_a_torn_or_wrong_value() {
        loom::model(|| {
            let (mut w, r) = tick_cell::<2>(None);
            let t = loom::thread::spawn(move || {
                for k in 0..3u64 {
                    // slot 0 holds tick 0, then tick 2
                    w.publish(k, [k, 100 + k]);
                }
            });
            for k in [0u64, 2] {
                match r.try_get(k) {
                    Ok(Some(v)) => assert_eq!(v, [k, 100 + k], "tick {k}"),
                    Ok(None) => {}
                    Err(oldest) => assert!(oldest > k, "lost {k}, oldest {oldest}"),
                }
            }
            t.join().unwrap();
            assert_eq!(r.try_get(2), Ok(Some([2, 102])));
            assert_eq!(r.try_get(0), Err(1), "tick 0 was overwritten by tick 2");
        });
    }
}
