//! hoverguard runtime: periods, schedules and executors.
//!
//! This crate knows time and tasks; it knows nothing of control.

pub mod lockstep;
pub mod schedule;

pub use lockstep::{Lockstep, Slot, Task, TickCtx};
pub use schedule::{LoopId, LoopSpec, Releases, Schedule, ScheduleError};
