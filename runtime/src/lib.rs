//! hoverguard runtime: periods, schedules, periodic threads, transports,
//! latency histograms and process groups.
//!
//! This crate knows time, tasks, shared memory and processes; it knows
//! nothing of control.

pub mod clock;
pub mod errors;
pub mod events;
pub mod files;
pub mod group;
pub mod handoff;
pub mod hist;
pub mod ingress;
pub mod keeper;
pub mod lanes;
pub mod lockstep;
pub mod periodic;
pub mod record;
pub mod restore;
pub mod rt;
pub mod schedule;
pub mod signals;
pub mod space;
pub mod spool;
pub mod sys;
pub mod transport;

pub use lockstep::{Lockstep, Slot, Task, TickCtx};
pub use schedule::{tick_in_force, LoopId, LoopSpec, Releases, Schedule, ScheduleError};
