//! The checks that keep a scenario from describing a meaningless flight.
//! Each config checks its own fields (its `validate()` beside it); periods and
//! phases are checked by building the flight's schedule and graph.

use super::{Check, Scenario, ScenarioError};
use crate::graph::{flight_graph, Period};
use hoverguard_runtime::ScheduleError;

impl Scenario {
    /// Checks every field that would make a flight meaningless.
    pub fn validate(&self, origin: &str) -> Result<(), ScenarioError> {
        let c = Check::new(origin);
        c.pos("duration_s", self.duration_s)?;
        let g = flight_graph();
        g.try_schedule(self)
            .map_err(|e| schedule_error(&c, &g, e))?;
        self.metric.validate(&c.at("metric"))?;
        self.plant.validate(&c.at("plant"))?;
        self.sensors.validate(&c.at("sensors"))?;
        self.slam.validate(&c.at("slam"), self.tick_ns)?;
        self.detector.validate(&c.at("detector"))?;
        self.outer.validate(&c.at("outer"))?;
        self.inner.validate(&c.at("inner"))?;
        self.timing.validate(&c.at("timing"))?;
        self.degraded.validate(&c.at("degraded"))?;
        self.guard.validate(&c.at("guard"))?;
        self.supervision.validate(
            &c.at("supervision"),
            &g.stop_order(self),
            self.timing.give_up_ms,
        )?;
        crate::faults::validate_faults(&self.faults, &c.at("faults"))?;
        g.validate(self, origin)
    }
}

/// A schedule's refusal, as the scenario field that caused it.
fn schedule_error(c: &Check, g: &crate::graph::Graph, e: ScheduleError) -> ScenarioError {
    let period_field = |loop_name: &str| {
        let p = g
            .nodes
            .iter()
            .find(|n| n.name == loop_name)
            .map(|n| n.period)
            .or_else(|| {
                g.sub_loops
                    .iter()
                    .find(|l| l.name == loop_name)
                    .map(|l| l.period)
            });
        match p {
            Some(Period::Outer) => "outer_period_ns",
            Some(Period::Shared) => "shared_period_ns",
            _ => "tick_ns",
        }
    };
    match &e {
        ScheduleError::ZeroBase => c.bad("tick_ns", "must be positive"),
        ScheduleError::PeriodBelowBase { name, .. } => c.bad(period_field(name), e.to_string()),
        ScheduleError::PhaseOutsideTick { name, .. } => {
            c.bad(&format!("timing.phase_us.{name}"), e.to_string())
        }
        ScheduleError::Duplicate(_) | ScheduleError::Unknown(_) => c.bad("graph", e.to_string()),
    }
}

impl super::MetricConfig {
    pub fn validate(&self, c: &Check) -> Result<(), ScenarioError> {
        if self
            .rmse_from_s
            .partial_cmp(&self.rmse_to_s)
            .is_none_or(|o| o.is_gt())
        {
            return Err(c.bad("rmse_from_s", "must not exceed metric.rmse_to_s"));
        }
        c.nonneg("detection_grace_s", self.detection_grace_s)
    }
}

impl super::TimingConfig {
    pub fn validate(&self, c: &Check) -> Result<(), ScenarioError> {
        for (f, v) in [
            ("fifo_priority_fast", self.fifo_priority_fast),
            ("fifo_priority_slow", self.fifo_priority_slow),
        ] {
            if !(1..=99).contains(&v) {
                return Err(c.bad(
                    f,
                    format!("must be a SCHED_FIFO priority in 1..=99, got {v}"),
                ));
            }
        }
        Ok(())
    }
}
