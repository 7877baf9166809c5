//! The checks that keep a scenario from describing a meaningless flight.
//! Each config checks its own fields (its `validate()` beside it); periods and
//! phases are checked by building the flight's schedule and graph.

use super::{Check, Scenario, ScenarioError};
use crate::graph::Period;
use hoverguard_runtime::ScheduleError;

impl Scenario {
    /// Checks every field that would make a flight meaningless.
    pub fn validate(&self, origin: &str) -> Result<(), ScenarioError> {
        let c = Check::new(origin);
        c.pos("duration_s", self.duration_s)?;
        if self.duration_s > MAX_DURATION_S {
            return Err(c.bad(
                "duration_s",
                format!(
                    "must be at most {MAX_DURATION_S} s (a day), got {}",
                    self.duration_s
                ),
            ));
        }
        if !(MIN_TICK_NS..=MAX_PERIOD_NS).contains(&self.tick_ns) {
            return Err(c.bad(
                "tick_ns",
                format!(
                    "must be in [{MIN_TICK_NS}, {MAX_PERIOD_NS}] ns, got {}",
                    self.tick_ns
                ),
            ));
        }
        for (f, v) in [
            ("outer_period_ns", self.outer_period_ns),
            ("shared_period_ns", self.shared_period_ns),
        ] {
            if v > MAX_PERIOD_NS {
                return Err(c.bad(f, format!("must be at most {MAX_PERIOD_NS} ns, got {v}")));
            }
        }
        // a trace row per tick is kept: bound the ticks, not just the seconds
        let ticks = self.duration_s * 1e9 / self.tick_ns as f64;
        if ticks > MAX_TICKS as f64 {
            return Err(c.bad(
                "duration_s",
                format!(
                    "{} s at tick_ns = {} is {ticks:.0} ticks; at most {MAX_TICKS}",
                    self.duration_s, self.tick_ns
                ),
            ));
        }
        let g = crate::graph::graph_of(self);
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
        crate::faults::validate_faults(&self.faults, &g.service_names(), &c.at("faults"))?;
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
        c.nonneg("detection_grace_s", self.detection_grace_s)?;
        c.nonneg("startup_s", self.startup_s)
    }
}

/// A flight lasts at most a day, in at most ten million ticks.
pub const MAX_DURATION_S: f64 = 86_400.0;
pub const MAX_TICKS: u64 = 10_000_000;
/// Periods from 0.1 ms to a minute.
pub const MIN_TICK_NS: u64 = 100_000;
pub const MAX_PERIOD_NS: u64 = 60_000_000_000;

impl super::TimingConfig {
    pub fn validate(&self, c: &Check) -> Result<(), ScenarioError> {
        if !(10..=600_000).contains(&self.give_up_ms) {
            return Err(c.bad(
                "give_up_ms",
                format!("must be in [10, 600000] ms, got {}", self.give_up_ms),
            ));
        }
        if self.startup_ms > 60_000 {
            return Err(c.bad(
                "startup_ms",
                format!("must be at most 60000 ms, got {}", self.startup_ms),
            ));
        }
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
