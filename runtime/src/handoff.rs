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
use std::sync::OnceLock;
use std::thread::Thread;
use std::time::Duration;

/// Slots of the ring; loom explores a ring of two, so that a slot is rewritten.
#[cfg(not(loom))]
const SLOTS: usize = 16;
#[cfg(loom)]
const SLOTS: usize = 2;

struct Slot {
    /// 0 empty; odd while being written; 2·(tick + 1) once it holds `tick`.
    seq: AtomicU64,
    words: Box<[AtomicU64]>,
}

struct Inner {
    slots: Vec<Slot>,
    /// The thread that waits, once it registered; the writer unparks it.
    reader: OnceLock<Thread>,
}

/// The one writer of a tick cell.
pub struct CellWriter {
    inner: Arc<Inner>,
    next: usize,
}

/// The one reader of a tick cell.
pub struct CellReader {
    inner: Arc<Inner>,
}

/// What a wait for one tick found.
#[derive(Debug, PartialEq, Eq)]
pub enum Handoff {
    /// The value was copied into the caller's words.
    Ready,
    /// The value of the wanted tick is gone; the oldest held is of this tick.
    Lost {
        oldest: u64,
    },
    TimedOut,
    Stopped,
}

/// A cell for values of `words` words tagged with their tick. The thread
/// that will wait on the [`CellReader`] calls [`CellReader::register`] first.
pub fn tick_cell(words: usize) -> (CellWriter, CellReader) {
    tick_cell_of(words, SLOTS)
}

/// As [`tick_cell`] with a ring of `slots` (at least 2): a megabyte sample
/// takes few, since a reader looks through every slot it holds.
pub fn tick_cell_of(words: usize, slots: usize) -> (CellWriter, CellReader) {
    let slots = (0..slots.max(2))
        .map(|_| Slot {
            seq: AtomicU64::new(0),
            words: (0..words).map(|_| AtomicU64::new(0)).collect(),
        })
        .collect();
    let inner = Arc::new(Inner {
        slots,
        reader: OnceLock::new(),
    });
    (
        CellWriter {
            inner: inner.clone(),
            next: 0,
        },
        CellReader { inner },
    )
}

impl CellWriter {
    /// Stores the value of `tick` and wakes the reader.
    pub fn publish(&mut self, tick: u64, value: &[u64]) {
        let slot = &self.inner.slots[self.next % self.inner.slots.len()];
        self.next = self.next.wrapping_add(1);
        let s = slot.seq.load(Ordering::Relaxed);
        slot.seq.store(s | 1, Ordering::Relaxed);
        // the odd sequence is visible before any word changes
        fence(Ordering::Release);
        for (w, v) in slot.words.iter().zip(value) {
            w.store(*v, Ordering::Relaxed);
        }
        slot.seq.store(2 * (tick + 1), Ordering::Release);
        if let Some(r) = self.inner.reader.get() {
            r.unpark();
        }
    }
}

impl CellReader {
    /// Makes the calling thread the one the writer wakes (once, before its
    /// first wait; a wait that misses a wake-up still polls every 10 ms).
    pub fn register(&self) {
        let _ = self.inner.reader.set(std::thread::current());
    }

    /// Copies the slot into `out`; its tick if the copy is whole.
    fn read(slot: &Slot, out: &mut [u64]) -> Option<u64> {
        let s1 = slot.seq.load(Ordering::Acquire);
        if s1 == 0 || s1 & 1 == 1 {
            return None;
        }
        for (o, w) in out.iter_mut().zip(slot.words.iter()) {
            *o = w.load(Ordering::Relaxed);
        }
        // the words are read before the sequence is checked again
        fence(Ordering::Acquire);
        (slot.seq.load(Ordering::Relaxed) == s1).then_some(s1 / 2 - 1)
    }

    /// Copies the value of `tick` into `out` if it is there; never waits.
    /// `Err(oldest)` when it was overwritten: every slot holds a later tick.
    pub fn try_get(&self, tick: u64, out: &mut [u64]) -> Result<bool, u64> {
        let mut oldest = u64::MAX;
        let mut full = 0;
        for slot in &self.inner.slots {
            // only the slot that says it holds `tick` is copied: a ring of
            // megabyte samples is not read through
            let s = slot.seq.load(Ordering::Relaxed);
            if s == 0 || s & 1 == 1 {
                continue;
            }
            if s / 2 - 1 != tick {
                oldest = oldest.min(s / 2 - 1);
                full += 1;
                continue;
            }
            if let Some(t) = Self::read(slot, out) {
                if t == tick {
                    return Ok(true);
                }
                oldest = oldest.min(t);
                full += 1;
            }
        }
        if full == self.inner.slots.len() && oldest > tick {
            return Err(oldest);
        }
        Ok(false)
    }

    /// Waits, parked, for the value of `tick` until `limit_ns` (CLOCK_MONOTONIC),
    /// polling `stop` at least every 10 ms.
    pub fn wait_for(
        &self,
        tick: u64,
        limit_ns: u64,
        stop: &mut dyn FnMut() -> bool,
        out: &mut [u64],
    ) -> Handoff {
        loop {
            match self.try_get(tick, out) {
                Ok(true) => return Handoff::Ready,
                Err(oldest) => return Handoff::Lost { oldest },
                Ok(false) => {}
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
        let (mut w, r) = tick_cell(2);
        r.register();
        let t = std::thread::spawn(move || {
            for k in [0u64, 5, 10, 15] {
                std::thread::sleep(Duration::from_millis(2));
                w.publish(k, &[k, k * 2]);
            }
        });
        let mut v = [0u64; 2];
        for k in [0u64, 5, 10, 15] {
            assert_eq!(
                r.wait_for(k, monotonic_ns() + 2_000_000_000, &mut || false, &mut v),
                Handoff::Ready
            );
            assert_eq!(v, [k, 2 * k]);
        }
        t.join().unwrap();
        assert_eq!(
            r.wait_for(20, monotonic_ns() + 1_000_000, &mut || false, &mut v),
            Handoff::TimedOut
        );
        assert_eq!(
            r.wait_for(20, u64::MAX, &mut || true, &mut v),
            Handoff::Stopped
        );
    }

    #[test]
    fn an_overwritten_tick_is_reported() {
        let (mut w, r) = tick_cell(1);
        for k in 0..40u64 {
            w.publish(k, &[k]);
        }
        let mut v = [0u64];
        assert_eq!((r.try_get(39, &mut v), v), (Ok(true), [39]));
        assert_eq!((r.try_get(30, &mut v), v), (Ok(true), [30]));
        assert_eq!(r.try_get(3, &mut v), Err(24));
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
            let (mut w, r) = tick_cell(2);
            let t = loom::thread::spawn(move || {
                for k in 0..3u64 {
                    // slot 0 holds tick 0, then tick 2
                    w.publish(k, &[k, 100 + k]);
                }
            });
            let mut v = [0u64; 2];
            for k in [0u64, 2] {
                match r.try_get(k, &mut v) {
                    Ok(true) => assert_eq!(v, [k, 100 + k], "tick {k}"),
                    Ok(false) => {}
                    Err(oldest) => assert!(oldest > k, "lost {k}, oldest {oldest}"),
                }
            }
            t.join().unwrap();
            assert_eq!((r.try_get(2, &mut v), v), (Ok(true), [2, 102]));
            assert_eq!(
                r.try_get(0, &mut v),
                Err(1),
                "tick 0 was overwritten by tick 2"
            );
        });
    }
}
