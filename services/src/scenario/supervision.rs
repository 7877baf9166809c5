//! How `runtime launch` supervises the services of a flight: restart
//! policies, their limits and back-off, and the stall threshold.

use crate::check::{Check, ScenarioError};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// What the launcher does when a service ends before the flight does.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    /// Any early end stops the group (the flight ends, with its files).
    Never,
    /// Restart after an error exit (but not 2, bad input, which would fail
    /// again), a death by a signal, or a stall; an early exit 0 stops the group.
    OnFailure,
    /// Restart after any early end, an exit 0 or 2 included.
    Always,
}

impl RestartPolicy {
    pub fn label(self) -> &'static str {
        match self {
            RestartPolicy::Never => "never",
            RestartPolicy::OnFailure => "on-failure",
            RestartPolicy::Always => "always",
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SupervisionConfig {
    /// Policy of every service, unless `restart_of` names it.
    pub restart: RestartPolicy,
    /// Policy of one service, by service name.
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub restart_of: BTreeMap<String, RestartPolicy>,
    /// Restarts of one service allowed within `restart_window_s`; one more
    /// stops the group.
    pub max_restarts: u32,
    pub restart_window_s: f64,
    /// Delay before the n-th restart of a service within the window:
    /// initial · 2^(n−1), at most `backoff_max_ms` [ms].
    pub backoff_initial_ms: u64,
    pub backoff_max_ms: u64,
    /// A node that sends no heartbeat this long is stalled: it is killed and
    /// restarted. Below `timing.give_up_ms`, so that a stall is handled before
    /// its consumers give up [ms].
    pub stall_ms: u64,
}

impl Default for SupervisionConfig {
    fn default() -> Self {
        // a vehicle restarts at once and keeps trying, but a service that
        // fails five times in a minute has a fault no restart will clear
        Self {
            restart: RestartPolicy::OnFailure,
            restart_of: BTreeMap::new(),
            max_restarts: 5,
            restart_window_s: 60.0,
            backoff_initial_ms: 10,
            backoff_max_ms: 500,
            stall_ms: 500,
        }
    }
}

/// Heartbeats come every 20 ms; a stall threshold must span several.
pub const MIN_STALL_MS: u64 = 100;

impl SupervisionConfig {
    pub fn policy(&self, service: &str) -> RestartPolicy {
        self.restart_of
            .get(service)
            .copied()
            .unwrap_or(self.restart)
    }

    /// The delay before restart number `n` (from 1) within the window [ms].
    pub fn backoff_ms(&self, n: u32) -> u64 {
        let shift = n.saturating_sub(1).min(32);
        self.backoff_initial_ms
            .saturating_mul(1u64 << shift)
            .min(self.backoff_max_ms)
    }

    pub fn validate(
        &self,
        c: &Check,
        services: &[&str],
        give_up_ms: u64,
    ) -> Result<(), ScenarioError> {
        for k in self.restart_of.keys() {
            if !services.contains(&k.as_str()) {
                return Err(c.bad(
                    &format!("restart_of.{k}"),
                    format!("no such service; the flight's are {}", services.join(", ")),
                ));
            }
        }
        if !(self.restart_window_s.is_finite()
            && self.restart_window_s > 0.0
            && self.restart_window_s <= 86_400.0)
        {
            return Err(c.bad(
                "restart_window_s",
                format!("must be in (0, 86400] s, got {}", self.restart_window_s),
            ));
        }
        c.at_most("max_restarts", self.max_restarts as u64, 1000, "")?;
        c.at_most("backoff_max_ms", self.backoff_max_ms, 60_000, " ms")?;
        if self.backoff_initial_ms > self.backoff_max_ms {
            return Err(c.bad(
                "backoff_initial_ms",
                format!(
                    "must not exceed backoff_max_ms ({}), got {}",
                    self.backoff_max_ms, self.backoff_initial_ms
                ),
            ));
        }
        if self.stall_ms < MIN_STALL_MS || self.stall_ms >= give_up_ms {
            return Err(c.bad(
                "stall_ms",
                format!(
                    "must be in [{MIN_STALL_MS}, timing.give_up_ms = {give_up_ms}) ms, got {}: a stall is handled before the consumers give up",
                    self.stall_ms
                ),
            ));
        }
        Ok(())
    }
}
