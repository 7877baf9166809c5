//! The checks of the scenario's own tables, each beside its config's
//! fields; the whole scenario, with its graph, is checked by
//! `crate::flight` (`Scenario::validate`).

use crate::check::{Check, ScenarioError};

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
    /// `tick_ns`: the base tick, whose half bounds a spin window.
    pub fn validate(&self, c: &Check, tick_ns: u64) -> Result<(), ScenarioError> {
        c.at_most(
            "spin_us",
            self.spin_us,
            tick_ns / 2000,
            " µs (half the tick)",
        )?;
        if !(10..=600_000).contains(&self.give_up_ms) {
            return Err(c.bad(
                "give_up_ms",
                format!("must be in [10, 600000] ms, got {}", self.give_up_ms),
            ));
        }
        c.at_most("startup_ms", self.startup_ms, 60_000, " ms")?;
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
