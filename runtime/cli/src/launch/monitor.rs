//! The launcher's monitor: every stream's samples by tick, the progress of
//! every loop, and the trace rebuilt from them.

use anyhow::{anyhow, Result};
use hoverguard_runtime::transport::{Subscriber, Transport};
use hoverguard_schemas::{
    AltimeterSample, FaultStatusSample, LoopStats, PlantTruth, Sample, ThrustCommand,
    VelocityReference, VisionPose, LIMITS,
};
use hoverguard_services::fault_detection::EpisodeTracker;
use hoverguard_services::scenario::Scenario;
use hoverguard_services::sim::{flight_schedule, TraceRow, LOOP_OUTER};
use std::collections::BTreeMap;

/// Tick-indexed samples seen by the launcher's monitor.
pub struct Monitor {
    pub(super) truth: Subscriber<PlantTruth>,
    pub(super) alt: Subscriber<AltimeterSample>,
    pub(super) pose: Subscriber<VisionPose>,
    pub(super) status: Subscriber<FaultStatusSample>,
    pub(super) vref: Subscriber<VelocityReference>,
    pub(super) thrust: Subscriber<ThrustCommand>,
    pub(super) stats: Subscriber<LoopStats>,
    pub(super) t_truth: Vec<Option<PlantTruth>>,
    pub(super) t_alt: Vec<Option<AltimeterSample>>,
    pub(super) t_pose: Vec<Option<VisionPose>>,
    pub(super) t_status: Vec<Option<FaultStatusSample>>,
    pub(super) t_vref: Vec<Option<VelocityReference>>,
    pub(super) t_thrust: Vec<Option<ThrustCommand>>,
    pub(super) loops: BTreeMap<String, LoopStats>,
    pub(super) done_ticks: u64,
    pub(super) episodes: EpisodeTracker,
    pub(super) mode: u8,
}

fn store<T: Sample>(
    sub: &mut Subscriber<T>,
    into: &mut [Option<T>],
    buf: &mut Vec<T>,
) -> Result<()> {
    buf.clear();
    sub.drain(buf)?;
    for v in buf.iter() {
        if let Some(slot) = into.get_mut(v.header().tick as usize) {
            *slot = Some(*v);
        }
    }
    Ok(())
}

impl Monitor {
    pub fn new(t: &Transport, ticks: usize) -> Result<Self> {
        let b = LIMITS.monitor_buffer;
        Ok(Self {
            truth: t.subscriber(b)?,
            alt: t.subscriber(b)?,
            pose: t.subscriber(b)?,
            status: t.subscriber(b)?,
            vref: t.subscriber(b)?,
            thrust: t.subscriber(b)?,
            stats: t.subscriber(b)?,
            t_truth: vec![None; ticks],
            t_alt: vec![None; ticks],
            t_pose: vec![None; ticks],
            t_status: vec![None; ticks],
            t_vref: vec![None; ticks],
            t_thrust: vec![None; ticks],
            loops: BTreeMap::new(),
            done_ticks: 0,
            episodes: EpisodeTracker::default(),
            mode: 0,
        })
    }

    pub fn poll(&mut self) -> Result<()> {
        store(&mut self.truth, &mut self.t_truth, &mut Vec::new())?;
        store(&mut self.alt, &mut self.t_alt, &mut Vec::new())?;
        store(&mut self.pose, &mut self.t_pose, &mut Vec::new())?;
        let mut st = Vec::new();
        store(&mut self.status, &mut self.t_status, &mut st)?;
        for s in &st {
            self.episodes.update(s.header.tick, s.fault != 0);
        }
        let mut vr = Vec::new();
        store(&mut self.vref, &mut self.t_vref, &mut vr)?;
        if let Some(v) = vr.last() {
            self.mode = v.mode;
        }
        let mut th = Vec::new();
        store(&mut self.thrust, &mut self.t_thrust, &mut th)?;
        if let Some(t) = th.last() {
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
        let sched = flight_schedule(s);
        let outer = sched.id(LOOP_OUTER).expect("outer loop");
        let mut rows = Vec::with_capacity(last_tick as usize + 1);
        let mut status = FaultStatusSample::default();
        let mut vref = VelocityReference::default();
        let tick_s = s.tick_s();
        for k in 0..=last_tick {
            let i = k as usize;
            let need = |what: &str| {
                anyhow!("the monitor has no `{what}` sample for tick {k}; the trace would be incomplete")
            };
            let x = self.t_truth[i].ok_or_else(|| need("truth"))?;
            let a = self.t_alt[i].ok_or_else(|| need("altimeter"))?;
            let p = self.t_pose[i].ok_or_else(|| need("pose"))?;
            if sched.is_due(outer, k) {
                status = self.t_status[i].ok_or_else(|| need("fault_status"))?;
                vref = self.t_vref[i].ok_or_else(|| need("v_ref"))?;
            }
            let th = self.t_thrust[i].ok_or_else(|| need("thrust"))?;
            rows.push(TraceRow {
                t: k as f64 * tick_s,
                z: x.z,
                v: x.v,
                y_r: a.shared[0],
                dy_r: a.shared[1],
                y_i: a.shared[2],
                y_v: p.y_v,
                z_ref: s.outer.z_ref,
                r1: status.r1,
                r2: status.r2,
                j_eval: status.j_eval,
                fault: status.fault,
                mode: vref.mode,
                v_ref: vref.v_ref,
                u_v: th.u_v,
                delta: a.delta,
            });
        }
        Ok(rows)
    }
}
