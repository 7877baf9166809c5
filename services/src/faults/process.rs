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
    /// Each job of the target service's nodes on the window waits a
    /// seeded share in [0, `max_share`) of its loop's period after its
    /// step, before its send: a slow job, done by the service itself.
    JobDelay {
        start: f64,
        end: f64,
        max_share: f64,
    },
}

/// The names a scenario may write for a process fault.
pub const KINDS: &[&str] = &["kill", "stall", "exit", "hang", "job_delay"];

impl ProcessFault {
    pub fn kind(&self) -> &'static str {
        match self {
            ProcessFault::Kill { .. } => "kill",
            ProcessFault::Stall { .. } => "stall",
            ProcessFault::Exit { .. } => "exit",
            ProcessFault::Hang { .. } => "hang",
            ProcessFault::JobDelay { .. } => "job_delay",
        }
    }

    /// When it acts, [start, end] in seconds; an instant gives [at, at].
    pub fn window(&self) -> [f64; 2] {
        match self {
            ProcessFault::Kill { at }
            | ProcessFault::Exit { at, .. }
            | ProcessFault::Hang { at } => [*at, *at],
            ProcessFault::Stall { start, end } | ProcessFault::JobDelay { start, end, .. } => {
                [*start, *end]
            }
        }
    }

    pub fn validate(&self, c: &Check) -> Result<(), ScenarioError> {
        match self {
            ProcessFault::Stall { start, end } => c.window(*start, *end),
            ProcessFault::JobDelay {
                start,
                end,
                max_share,
            } => {
                c.window(*start, *end)?;
                if !(*max_share > 0.0 && *max_share <= 2.0) {
                    return Err(c.bad(
                        "max_share",
                        format!("must be a share of the period in (0, 2], got {max_share}"),
                    ));
                }
                Ok(())
            }
            ProcessFault::Kill { at } | ProcessFault::Hang { at } => c.finite_nonneg("at", *at),
            ProcessFault::Exit { at, code } => {
                c.finite_nonneg("at", *at)?;
                if !(1..=255).contains(code) {
                    return Err(c.bad("code", format!("an error exit is 1..=255, got {code}")));
                }
                if *code == i32::from(hoverguard_runtime::group::EXIT_LET_STOP) {
                    return Err(c.bad(
                        "code",
                        format!("{code} is the exit of a LET overrun's stop; choose another"),
                    ));
                }
                Ok(())
            }
        }
    }
}

/// The seeded wait of job `tick` of node `node` under a `job_delay` of
/// `max_share` on a loop of `period_ns` [ns]: the same in every run of the
/// flight's seed.
pub fn job_delay_ns(seed: u64, node: &str, tick: u64, max_share: f64, period_ns: u64) -> u64 {
    use hoverguard_runtime::record::{fnv1a, FNV_START};
    let key = fnv1a(FNV_START, node.as_bytes());
    let u = crate::rng::draw(seed, key, tick, 0);
    (u * max_share * period_ns as f64) as u64
}
