//! A consumer's spin window: where, after its release, its input has been
//! arriving, learnt from the samples' own publish times. A consumer on
//! another CPU than its producer polls the queue inside the window instead
//! of sleeping on the event, so that the sample's arrival needs no wake-up
//! of a halted vCPU (the idle exit that the event chain pays on every
//! cross-CPU hop); past the window it falls back to the event.

/// Arrivals remembered: the window follows the last `RING`.
const RING: usize = 64;
/// Arrivals before the first window (the event serves until then).
const WARM: usize = 16;
/// Margin on each side of the arrivals [ns]: the publish stamp precedes
/// the sample's visibility by the send (a few µs).
const GUARD_NS: i64 = 10_000;
/// Sleeps to the window remembered: how late they end (a halted vCPU's
/// exit from idle, tens of µs here) is taken off the window's start.
const WAKES: usize = 32;

/// The window learnt from a stream's arrivals, as offsets [ns] from the
/// consumer's release (its planned wake-up).
#[derive(Clone, Debug)]
pub struct SpinLearner {
    ring: [i64; RING],
    len: usize,
    next: usize,
    /// How late the last sleeps to a window's start ended [ns].
    wakes: [i64; WAKES],
    wakes_len: usize,
    /// The longest window, its lead included: what one wait may spin, its
    /// CPU bound.
    max_ns: i64,
}

impl SpinLearner {
    /// A learner whose windows are at most `max_ns` long.
    pub fn new(max_ns: u64) -> Self {
        Self {
            ring: [0; RING],
            len: 0,
            next: 0,
            wakes: [0; WAKES],
            wakes_len: 0,
            max_ns: i64::try_from(max_ns).unwrap_or(i64::MAX),
        }
    }

    /// The longest window [ns].
    pub fn max_ns(&self) -> u64 {
        self.max_ns as u64
    }

    /// One sample arrived `offset_ns` after its consumer's release (before
    /// it, when negative).
    pub fn observe(&mut self, offset_ns: i64) {
        self.ring[self.next] = offset_ns;
        self.next = (self.next + 1) % RING;
        self.len = (self.len + 1).min(RING);
    }

    /// A sleep to the window's start ended `late_ns` after it.
    pub fn observe_wake(&mut self, late_ns: u64) {
        self.wakes[self.wakes_len % WAKES] = i64::try_from(late_ns).unwrap_or(i64::MAX);
        self.wakes_len += 1;
    }

    /// How much earlier than the arrivals a sleep should end: the second
    /// latest of the sleeps remembered (one outlier left out), at most half
    /// the bound.
    fn lead_ns(&self) -> i64 {
        let n = self.wakes_len.min(WAKES);
        if n < 2 {
            return 0;
        }
        let mut w = self.wakes;
        let w = &mut w[..n];
        w.sort_unstable();
        w[n - 2].clamp(0, self.max_ns / 2)
    }

    /// The window `(start, end)` as offsets from the release, or `None`
    /// while too few arrivals are known. It spans every arrival remembered,
    /// with a guard on each side, and starts earlier by the sleeps'
    /// lateness; when that is longer than the bound, the window of the
    /// bound's length that holds the most arrivals (the earliest such). An
    /// outlier widens it for `RING` arrivals: the budget bounds what that costs.
    pub fn window(&self) -> Option<(i64, i64)> {
        let lead = self.lead_ns();
        self.arrivals(self.max_ns - lead)
            .map(|(s, e)| (s - lead, e))
    }

    /// The window of the arrivals alone, at most `max_ns` long.
    fn arrivals(&self, max_ns: i64) -> Option<(i64, i64)> {
        if self.len < WARM || self.max_ns <= 0 {
            return None;
        }
        let mut a = self.ring;
        let a = &mut a[..self.len];
        a.sort_unstable();
        let a = &*a;
        let (lo, hi) = (a[0] - GUARD_NS, a[a.len() - 1] + GUARD_NS);
        if hi - lo <= max_ns {
            return Some((lo, hi));
        }
        // the most arrivals within `max_ns - 2 guards`, by two pointers
        let span = (max_ns - 2 * GUARD_NS).max(0);
        let (mut best, mut best_i, mut j) = (0, 0, 0);
        for i in 0..a.len() {
            while j < a.len() && a[j] - a[i] <= span {
                j += 1;
            }
            if j - i > best {
                (best, best_i) = (j - i, i);
            }
        }
        let start = a[best_i] - GUARD_NS;
        Some((start, start + max_ns))
    }
}

/// The CPU a consumer may spend polling: a token bucket that fills at
/// `share_ppm` millionths of the time passed, up to `cap_ns`, and starts
/// full. Whatever the arrivals do, polling over any span T costs at most
/// `cap_ns + share·T`.
#[derive(Clone, Debug)]
pub struct SpinBudget {
    share_ppm: u64,
    cap_ns: u64,
    tokens_ns: u64,
    last_ns: Option<u64>,
}

impl SpinBudget {
    pub fn new(share_ppm: u64, cap_ns: u64) -> Self {
        Self {
            share_ppm,
            cap_ns,
            tokens_ns: cap_ns,
            last_ns: None,
        }
    }

    /// How long a spin that starts at `now_ns` may last, at most `want_ns`.
    pub fn grant(&mut self, now_ns: u64, want_ns: u64) -> u64 {
        if let Some(last) = self.last_ns {
            let add =
                (now_ns.saturating_sub(last) as u128 * self.share_ppm as u128 / 1_000_000) as u64;
            self.tokens_ns = self.tokens_ns.saturating_add(add).min(self.cap_ns);
        }
        self.last_ns = Some(now_ns.max(self.last_ns.unwrap_or(0)));
        want_ns.min(self.tokens_ns)
    }

    /// A spin lasted `ns`.
    pub fn spent(&mut self, ns: u64) {
        self.tokens_ns = self.tokens_ns.saturating_sub(ns);
    }
}

/// What a spinning consumer's waits did, each counted once. A wait that
/// found its sample already there is none of them.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct SpinStats {
    /// Waits that had to wait for their sample.
    pub waits: u64,
    /// The sample came while the queue was polled inside the window: no
    /// wake-up on its path.
    pub hits: u64,
    /// The sample was there at the window's first poll: it came during the
    /// sleep to the window, whose wake-up was on its path.
    pub at_start: u64,
    /// The event woke the sleep before the window: it came early.
    pub early: u64,
    /// The window passed without it: the event woke the consumer.
    pub fallback: u64,
    /// Waits before the first window (learning; the event woke them).
    pub learning: u64,
    /// The CPU budget ran out inside the window: the event woke them.
    #[serde(default)]
    pub over_budget: u64,
    /// Time spent polling [ns]: the CPU the spinning cost.
    pub spun_ns: u64,
    /// The longest window [ns] (`timing.spin_us`).
    pub max_window_ns: u64,
}

impl SpinStats {
    /// The waits with a wake-up on the sample's path (a halted vCPU's idle
    /// exit is possible in each): all but the hits.
    pub fn woken(&self) -> u64 {
        self.at_start + self.early + self.fallback + self.learning + self.over_budget
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn learnt(max_ns: u64, offsets: impl IntoIterator<Item = i64>) -> SpinLearner {
        let mut l = SpinLearner::new(max_ns);
        offsets.into_iter().for_each(|x| l.observe(x));
        l
    }

    #[test]
    fn no_window_until_warm_nor_when_the_bound_is_zero() {
        let l = learnt(100_000, (0..WARM as i64 - 1).map(|i| 40_000 + i));
        assert_eq!(l.window(), None);
        let l = learnt(100_000, (0..WARM as i64).map(|i| 40_000 + i));
        assert!(l.window().is_some());
        assert_eq!(learnt(0, (0..64).map(|i| i * 10)).window(), None);
    }

    #[test]
    fn the_window_spans_the_arrivals_with_guards() {
        // arrivals 50..=79 µs after the release, one at 5 µs
        let mut xs: Vec<i64> = (0..30).map(|i| 50_000 + i * 1000).collect();
        xs.push(5_000);
        let l = learnt(200_000, xs.clone());
        assert_eq!(l.window(), Some((5_000 - GUARD_NS, 79_000 + GUARD_NS)));
        // one at 900 µs makes it longer than the bound: the densest 200 µs
        xs.push(900_000);
        let l = learnt(200_000, xs);
        assert_eq!(
            l.window(),
            Some((5_000 - GUARD_NS, 5_000 - GUARD_NS + 200_000))
        );
    }

    #[test]
    fn a_window_longer_than_the_bound_holds_the_most_arrivals() {
        // two clusters: 20 arrivals near 100 µs, 40 near 600 µs; bound 100 µs
        let mut xs: Vec<i64> = (0..20).map(|i| 100_000 + i * 100).collect();
        xs.extend((0..40).map(|i| 600_000 + i * 500));
        let l = learnt(100_000, xs);
        let (s, e) = l.window().unwrap();
        assert_eq!(e - s, 100_000);
        assert!(s <= 600_000 - GUARD_NS && e >= 619_500, "{s}..{e}");
    }

    #[test]
    fn the_window_follows_the_last_arrivals_only() {
        let mut l = learnt(300_000, (0..RING as i64).map(|_| 50_000));
        for _ in 0..RING {
            l.observe(250_000);
        }
        assert_eq!(l.window(), Some((250_000 - GUARD_NS, 250_000 + GUARD_NS)));
    }

    #[test]
    fn late_sleeps_move_the_start_earlier_within_the_bound() {
        let mut l = learnt(200_000, (0..32).map(|_| 100_000));
        assert_eq!(l.window(), Some((90_000, 110_000)));
        // sleeps end 40 µs late, one 500 µs (an outlier)
        for late in [40_000; 9].into_iter().chain([500_000]) {
            l.observe_wake(late);
        }
        assert_eq!(l.window(), Some((50_000, 110_000)));
        // 300 µs late every time: the lead is at most half the bound
        for _ in 0..WAKES {
            l.observe_wake(300_000);
        }
        assert_eq!(l.window(), Some((-10_000, 110_000)));
    }

    #[test]
    fn the_budget_bounds_polling_to_its_share_whatever_is_asked() {
        // 2 % of the time, at most 200 µs saved up
        let mut b = SpinBudget::new(20_000, 200_000);
        assert_eq!(b.grant(0, 500_000), 200_000);
        b.spent(200_000);
        // 1 ms later: 20 µs came back
        assert_eq!(b.grant(1_000_000, 500_000), 20_000);
        b.spent(20_000);
        // asking for everything every 10 ms for 10 s spends 2 % and the cap
        let mut total = 220_000;
        for k in 1..=1000u64 {
            let g = b.grant(1_000_000 + k * 10_000_000, 1_000_000);
            b.spent(g);
            total += g;
        }
        let span = 1_000_000 + 1000 * 10_000_000;
        assert!(total <= 200_000 + span / 50, "{total}");
        assert!(total >= span / 50 - 200_000, "{total}");
        // a spin shorter than granted leaves the rest
        let g = b.grant(span + 10_000_000, 100_000);
        assert_eq!(g, 100_000);
        b.spent(10_000);
        assert_eq!(b.grant(span + 10_000_000, 1_000_000), 190_000);
    }

    #[test]
    fn arrivals_before_the_release_give_a_window_before_it() {
        let l = learnt(100_000, (0..32).map(|i| -80_000 + i * 100));
        let (s, e) = l.window().unwrap();
        assert!(s < -80_000 && e < 0, "{s}..{e}");
    }

    #[test]
    fn every_wait_but_a_hit_had_a_wake_up_on_its_path() {
        let s = SpinStats {
            waits: 10,
            hits: 4,
            at_start: 1,
            early: 2,
            fallback: 2,
            learning: 1,
            over_budget: 0,
            spun_ns: 0,
            max_window_ns: 0,
        };
        assert_eq!(s.woken(), 6);
        assert_eq!(s.hits + s.woken(), s.waits);
    }
}
