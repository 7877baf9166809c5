//! Faults of a service's process: the launcher signals the process, or its
//! runner stops stepping (`runtime launch` only).

use crate::check::{Check, ScenarioError};
use serde::{Deserialize, Serialize};

/// A fault of the target service's process, at `at` or on a window, in
/// seconds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ProcessFault {
    /// SIGKILL of the target service at `at`.
    Kill { at: f64 },
    /// SIGSTOP of the target service on the window, then SIGCONT.
    Stall { start: f64, end: f64 },
    /// The target service exits with `code` at `at`.
    Exit { at: f64, code: i32 },
    /// The target service's nodes stop stepping at `at`, alive.
    Hang { at: f64 },
}

/// The names a scenario may write for a process fault.
pub const KINDS: &[&str] = &["kill", "stall", "exit", "hang"];

impl ProcessFault {
    pub fn kind(&self) -> &'static str {
        match self {
            ProcessFault::Kill { .. } => "kill",
            ProcessFault::Stall { .. } => "stall",
            ProcessFault::Exit { .. } => "exit",
            ProcessFault::Hang { .. } => "hang",
        }
    }

    /// When it acts, [start, end] in seconds; an instant gives [at, at].
    pub fn window(&self) -> [f64; 2] {
        match self {
            ProcessFault::Kill { at }
            | ProcessFault::Exit { at, .. }
            | ProcessFault::Hang { at } => [*at, *at],
            ProcessFault::Stall { start, end } => [*start, *end],
        }
    }

    pub fn validate(&self, c: &Check) -> Result<(), ScenarioError> {
        match self {
            ProcessFault::Stall { start, end } => c.window(*start, *end),
            ProcessFault::Kill { at } | ProcessFault::Hang { at } => c.finite_nonneg("at", *at),
            ProcessFault::Exit { at, code } => {
                c.finite_nonneg("at", *at)?;
                if !(1..=255).contains(code) {
                    return Err(c.bad("code", format!("an error exit is 1..=255, got {code}")));
                }
                Ok(())
            }
        }
    }
}
