//! The launcher's monitor: every stream of the trace by tick, the progress
//! of every loop, and the trace rebuilt from them with the same row function
//! as the lockstep recorder.

use anyhow::{anyhow, Result};
use hoverguard_runtime::transport::{Subscriber, Transport};
use hoverguard_runtime::Schedule;
use hoverguard_schemas::{
    AltimeterSample, FaultStatusSample, LoopStats, Sample, ThrustCommand, VelocityReference, LIMITS,
};
use hoverguard_services::fault_detection::EpisodeTracker;
use hoverguard_services::graph::{tick_in_force, Graph};
use hoverguard_services::scenario::Scenario;
use hoverguard_services::sim::{row, TraceRow};
use std::collections::BTreeMap;

/// One stream's samples, by tick, and when each tick's sample is in force.
pub(super) struct TickLog<T: Sample> {
    sub: Subscriber<T>,
    by_tick: Vec<Option<T>>,
    /// (producer loop, lead) in the flight's schedule.
    source: (hoverguard_runtime::LoopId, u64),
    buf: Vec<T>,
}

impl<T: Sample> TickLog<T> {
    fn new(t: &Transport, g: &Graph, sched: &Schedule, ticks: usize) -> Result<Self> {
        Ok(Self {
            sub: t.subscriber(LIMITS.monitor_buffer)?,
            by_tick: vec![None; ticks],
            source: g
                .source(sched, T::NAME)
                .ok_or_else(|| anyhow!("the flight graph publishes no `{}`", T::NAME))?,
            buf: Vec::new(),
        })
    }

    /// Takes what arrived; returns it for the caller to look at.
    fn poll(&mut self) -> Result<&[T]> {
        self.buf.clear();
        self.sub.drain(&mut self.buf)?;
        for v in &self.buf {
            if let Some(slot) = self.by_tick.get_mut(v.header().tick as usize) {
                *slot = Some(*v);
            }
        }
        Ok(&self.buf)
    }

    /// The sample in force at tick k; an error names the hole.
    fn at(&self, sched: &Schedule, k: u64) -> Result<&T> {
        let t = tick_in_force(sched, self.source.0, self.source.1, k);
        self.by_tick[t as usize].as_ref().ok_or_else(|| {
            anyhow!(
                "the monitor has no `{}` sample for tick {t}; the trace would be incomplete",
                T::NAME
            )
        })
    }
}

/// Tick-indexed samples seen by the launcher's monitor.
pub struct Monitor {
    schedule: Schedule,
    truth: TickLog<hoverguard_schemas::PlantTruth>,
    alt: TickLog<AltimeterSample>,
    pose: TickLog<hoverguard_schemas::VisionPose>,
    status: TickLog<FaultStatusSample>,
    vref: TickLog<VelocityReference>,
    thrust: TickLog<ThrustCommand>,
    stats: Subscriber<LoopStats>,
    pub(super) loops: BTreeMap<String, LoopStats>,
    pub(super) done_ticks: u64,
    pub(super) episodes: EpisodeTracker,
    pub(super) mode: u8,
}

impl Monitor {
    pub fn new(t: &Transport, g: &Graph, s: &Scenario, ticks: usize) -> Result<Self> {
        let sched = g.schedule(s);
        Ok(Self {
            truth: TickLog::new(t, g, &sched, ticks)?,
            alt: TickLog::new(t, g, &sched, ticks)?,
            pose: TickLog::new(t, g, &sched, ticks)?,
            status: TickLog::new(t, g, &sched, ticks)?,
            vref: TickLog::new(t, g, &sched, ticks)?,
            thrust: TickLog::new(t, g, &sched, ticks)?,
            stats: t.subscriber(LIMITS.monitor_buffer)?,
            schedule: sched,
            loops: BTreeMap::new(),
            done_ticks: 0,
            episodes: EpisodeTracker::default(),
            mode: 0,
        })
    }

    pub fn poll(&mut self) -> Result<()> {
        self.truth.poll()?;
        self.alt.poll()?;
        self.pose.poll()?;
        for s in self.status.poll()? {
            self.episodes.update(s.header.tick, s.fault != 0);
        }
        if let Some(v) = self.vref.poll()?.last() {
            self.mode = v.mode;
        }
        if let Some(t) = self.thrust.poll()?.last() {
            self.done_ticks = self.done_ticks.max(t.header.tick + 1);
        }
        let mut ls = Vec::new();
        self.stats.drain(&mut ls)?;
        for l in ls {
            self.loops.insert(l.name_str().to_string(), l);
        }
        Ok(())
    }

    pub fn misses(&self) -> u64 {
        self.loops.values().map(|l| l.deadline_misses).sum()
    }

    /// The trace, row for row as `runtime sim` logs it; errors name the first hole.
    pub fn trace(&self, s: &Scenario, last_tick: u64) -> Result<Vec<TraceRow>> {
        let sc = &self.schedule;
        (0..=last_tick)
            .map(|k| {
                Ok(row(
                    k,
                    s.tick_s(),
                    s.outer.z_ref,
                    (
                        self.truth.at(sc, k)?,
                        self.alt.at(sc, k)?,
                        self.pose.at(sc, k)?,
                        self.status.at(sc, k)?,
                        self.vref.at(sc, k)?,
                        self.thrust.at(sc, k)?,
                    ),
                ))
            })
            .collect()
    }

    /// What the scorer takes at tick k: (true height, fault injected, alarm on).
    pub fn score_inputs(&self, k: u64) -> Option<(f64, bool, bool)> {
        let sc = &self.schedule;
        let x = self.truth.at(sc, k).ok()?;
        let a = self.alt.at(sc, k).ok()?;
        let st = self.status.at(sc, k).ok()?;
        Some((x.z, a.fault_active != 0, st.fault != 0))
    }
}
