//! Periodic loops on absolute deadlines.
//!
//! Release n of a loop wakes at `epoch + tick(n)·B + phase`, where tick(n) is
//! given by the same [`Schedule`] as the lockstep run. Each wake is a
//! `clock_nanosleep(TIMER_ABSTIME)` on that absolute time, so the loop never
//! drifts. Every release runs, in order, even when late.

use crate::clock::{monotonic_ns, sleep_until};
use crate::hist::{HistSummary, LatencyHist};
use crate::schedule::{LoopId, Releases, Schedule};
use serde::{Deserialize, Serialize};

/// One release of a loop.
#[derive(Clone, Copy, Debug)]
pub struct Release {
    pub tick: u64,
    /// Planned wake time (CLOCK_MONOTONIC ns).
    pub wake_ns: u64,
    /// The job must finish by the end of its base tick.
    pub deadline_ns: u64,
    /// When it actually woke.
    pub woke_ns: u64,
}

/// Timing of one loop.
#[derive(Clone, Debug, Default)]
pub struct LoopTiming {
    /// Woke − planned wake.
    pub lateness: LatencyHist,
    /// Between consecutive wakes.
    pub period: LatencyHist,
    /// Woke → job done.
    pub exec: LatencyHist,
    pub jobs: u64,
    pub deadline_misses: u64,
    /// Ticks of the first misses (at most 32), to find them in the trace.
    pub miss_ticks: Vec<u64>,
    /// The wake-up lateness of each of `miss_ticks` [ns].
    pub miss_lateness_ns: Vec<u64>,
    /// Tick of the largest wake-up lateness.
    pub worst_lateness_tick: u64,
    worst_lateness_ns: u64,
    /// Page faults the loop's thread took from its first release on.
    pub page_faults: u64,
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LoopReport {
    pub name: String,
    pub period_ns: u64,
    pub jobs: u64,
    pub deadline_misses: u64,
    pub miss_ticks: Vec<u64>,
    /// The wake-up lateness of each of `miss_ticks` [ns].
    #[serde(default)]
    pub miss_lateness_ns: Vec<u64>,
    pub worst_lateness_tick: u64,
    /// Page faults of the loop's thread from its first release on.
    #[serde(default)]
    pub page_faults: u64,
    pub lateness: HistSummary,
    pub period: HistSummary,
    pub exec: HistSummary,
}

impl LoopTiming {
    pub fn report(&self, name: &str, period_ns: u64) -> LoopReport {
        LoopReport {
            name: name.to_string(),
            period_ns,
            jobs: self.jobs,
            deadline_misses: self.deadline_misses,
            miss_ticks: self.miss_ticks.clone(),
            miss_lateness_ns: self.miss_lateness_ns.clone(),
            worst_lateness_tick: self.worst_lateness_tick,
            page_faults: self.page_faults,
            lateness: self.lateness.summary(),
            period: self.period.summary(),
            exec: self.exec.summary(),
        }
    }
}

pub struct Periodic {
    schedule: Schedule,
    id: LoopId,
    epoch_ns: u64,
    releases: Releases,
    last_tick: u64,
    prev_woke: Option<u64>,
    /// Released by its inputs, not its timer (see [`Periodic::on_inputs`]).
    on_inputs: bool,
    /// A job's deadline is the loop's next release, not the end of its tick
    /// (see [`Periodic::deadline_at_next_release`]).
    to_next_release: bool,
    /// Wall-clock time runs this many times faster than the schedule's
    /// (see [`Periodic::time_scale`]).
    scale: u64,
    pub timing: LoopTiming,
}

impl Periodic {
    /// Runs releases of `id` from tick 0 to `last_tick` inclusive.
    pub fn new(schedule: &Schedule, id: LoopId, epoch_ns: u64, last_tick: u64) -> Self {
        Self {
            releases: schedule.releases(id),
            schedule: schedule.clone(),
            id,
            epoch_ns,
            last_tick,
            prev_woke: None,
            on_inputs: false,
            to_next_release: false,
            scale: 1,
            timing: LoopTiming::default(),
        }
    }

    /// Takes each release as soon as the previous job is done, without
    /// sleeping to its wake time: the job's own wait on its inputs of the
    /// tick is what wakes it (an event-triggered chain). Lateness is then
    /// how far past its planned wake a job started, mostly 0.
    pub fn on_inputs(mut self, yes: bool) -> Self {
        self.on_inputs = yes;
        self
    }

    /// The job of a release is due at the loop's next release (its wake
    /// time), not at the end of its tick: a node whose outputs are the
    /// samples of its next release may take its period.
    pub fn deadline_at_next_release(mut self, yes: bool) -> Self {
        self.to_next_release = yes;
        self
    }

    /// Runs the schedule `n` times faster than real time (n ≥ 1): release
    /// and deadline times are the schedule's offsets from the epoch over
    /// `n`. Which ticks release is the schedule's alone, so a flight whose
    /// result is data (consumers that wait for their inputs) computes the
    /// same at any scale; its timing is then not the vehicle's.
    pub fn time_scale(mut self, n: u64) -> Self {
        self.scale = n.max(1);
        self
    }

    /// The wall-clock time of an offset `ns` from the epoch.
    fn at(&self, ns: u64) -> u64 {
        self.epoch_ns.saturating_add(ns / self.scale)
    }

    /// Drops the releases before `tick`: a restarted node rejoins there.
    pub fn skip_before(&mut self, tick: u64) {
        while self.releases.next_tick() < tick.min(self.last_tick + 1) {
            let t = self.releases.next_tick();
            self.releases.take(t);
        }
    }

    /// Drops the releases that wake before `now_ns`; returns the first kept
    /// tick (a node that rejoins under `hold` joins the schedule as it stands).
    pub fn skip_past(&mut self, now_ns: u64) -> u64 {
        loop {
            let t = self.releases.next_tick();
            if t > self.last_tick || self.at(self.schedule.wake_ns(self.id, t)) >= now_ns {
                return t;
            }
            self.releases.take(t);
        }
    }

    /// Every release up to the last tick has been taken.
    pub fn finished(&self) -> bool {
        self.releases.next_tick() > self.last_tick
    }

    pub fn period_ns(&self) -> u64 {
        self.schedule.spec(self.id).period_ns
    }

    /// Sleeps until the next release and returns it; `None` after the last,
    /// or once the process was asked to stop.
    pub fn next_release(&mut self) -> Option<Release> {
        let tick = self.releases.next_tick();
        if tick > self.last_tick || crate::signals::stop_requested() {
            return None;
        }
        self.releases.take(tick);
        let wake_ns = self.at(self.schedule.wake_ns(self.id, tick));
        if !self.on_inputs {
            sleep_until(wake_ns);
        }
        if crate::signals::stop_requested() {
            return None;
        }
        let woke_ns = monotonic_ns();
        let late = woke_ns.saturating_sub(wake_ns);
        self.timing.lateness.record(late);
        if late > self.timing.worst_lateness_ns {
            self.timing.worst_lateness_ns = late;
            self.timing.worst_lateness_tick = tick;
        }
        if let Some(p) = self.prev_woke {
            self.timing.period.record(woke_ns - p);
        }
        self.prev_woke = Some(woke_ns);
        let deadline_ns = if self.to_next_release {
            self.at(self.schedule.wake_ns(self.id, self.releases.next_tick()))
        } else {
            self.at((tick + 1) * self.schedule.base_ns())
        };
        Some(Release {
            tick,
            wake_ns,
            deadline_ns,
            woke_ns,
        })
    }

    /// Marks the job of `r` done; returns whether it missed its deadline.
    pub fn done(&mut self, r: &Release) -> bool {
        let now = monotonic_ns();
        self.timing.exec.record(now.saturating_sub(r.woke_ns));
        self.timing.jobs += 1;
        let miss = now > r.deadline_ns;
        self.timing.deadline_misses += miss as u64;
        if miss && self.timing.miss_ticks.len() < 32 {
            self.timing.miss_ticks.push(r.tick);
            (self.timing.miss_lateness_ns).push(r.woke_ns.saturating_sub(r.wake_ns));
        }
        miss
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::schedule::LoopSpec;

    #[test]
    fn releases_follow_the_schedule_on_absolute_times() {
        let s = Schedule::new(
            2_000_000,
            vec![
                LoopSpec {
                    name: "a".into(),
                    period_ns: 2_000_000,
                    phase_ns: 0,
                },
                LoopSpec {
                    name: "b".into(),
                    period_ns: 5_000_000,
                    phase_ns: 500_000,
                },
            ],
        )
        .unwrap();
        let epoch = monotonic_ns() + 1_000_000;
        let mut p = Periodic::new(&s, s.id("b").unwrap(), epoch, 10);
        let mut ticks = Vec::new();
        while let Some(r) = p.next_release() {
            assert!(r.woke_ns >= r.wake_ns, "never wakes early");
            assert_eq!(r.wake_ns, epoch + r.tick * 2_000_000 + 500_000);
            ticks.push(r.tick);
            p.done(&r);
        }
        // releases at 0, 5, 10, 15, 20 ms -> ticks 0, 3, 5, 8, 10
        assert_eq!(ticks, vec![0, 3, 5, 8, 10]);
        assert_eq!(p.timing.jobs, 5);
        assert_eq!(p.timing.lateness.len(), 5);
        assert_eq!(p.timing.period.len(), 4);
    }

    #[test]
    fn a_time_scale_keeps_the_releases_and_divides_their_times() {
        let s = Schedule::new(
            2_000_000,
            vec![LoopSpec {
                name: "b".into(),
                period_ns: 5_000_000,
                phase_ns: 500_000,
            }],
        )
        .unwrap();
        let epoch = monotonic_ns() + 1_000_000;
        let mut p = Periodic::new(&s, s.id("b").unwrap(), epoch, 10).time_scale(4);
        let mut ticks = Vec::new();
        while let Some(r) = p.next_release() {
            assert_eq!(r.wake_ns, epoch + (r.tick * 2_000_000 + 500_000) / 4);
            assert_eq!(r.deadline_ns, epoch + (r.tick + 1) * 2_000_000 / 4);
            ticks.push(r.tick);
            p.done(&r);
        }
        assert_eq!(
            ticks,
            vec![0, 3, 5, 8, 10],
            "the same releases as at scale 1"
        );
    }
}
