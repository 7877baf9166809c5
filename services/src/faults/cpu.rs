//! Faults of the machine's CPUs: a competing thread that the launcher
//! starts (`runtime launch` only).

use crate::check::{Check, ScenarioError};
use serde::{Deserialize, Serialize};

/// A fault of a CPU on its window, `[start, end]` in seconds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum CpuFault {
    /// A competing busy thread on `cpu` (the control CPU unless given) on the
    /// window, under SCHED_FIFO `priority` or, without one, SCHED_OTHER.
    CpuHog {
        start: f64,
        end: f64,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        cpu: Option<usize>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        priority: Option<i32>,
    },
}

/// The names a scenario may write for a CPU fault.
pub const KINDS: &[&str] = &["cpu_hog"];

impl CpuFault {
    pub fn kind(&self) -> &'static str {
        match self {
            CpuFault::CpuHog { .. } => "cpu_hog",
        }
    }

    pub fn window(&self) -> [f64; 2] {
        match self {
            CpuFault::CpuHog { start, end, .. } => [*start, *end],
        }
    }

    pub fn validate(&self, c: &Check) -> Result<(), ScenarioError> {
        match self {
            CpuFault::CpuHog {
                start,
                end,
                priority,
                ..
            } => {
                c.window(*start, *end)?;
                match priority {
                    Some(p) if !(1..=99).contains(p) => Err(c.bad(
                        "priority",
                        format!("must be a SCHED_FIFO priority in 1..=99, got {p}"),
                    )),
                    _ => Ok(()),
                }
            }
        }
    }
}
