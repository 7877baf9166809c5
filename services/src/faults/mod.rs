//! The fault library, by the mechanism that injects each kind:
//! - `sensor`: the sensor models' faults (eq. 13: y_r = z + δ), flown by
//!   both executors through [`FaultModel`];
//! - `transport`: a stream publisher's (see `link.rs`);
//! - `process`: the launcher's, on a service's process;
//! - `cpu`: the launcher's, on a CPU.
//!
//! `spec` reads and checks one `[[faults]]` entry of any mechanism.

mod active;
mod cpu;
mod effect;
mod model;
mod process;
mod sensor;
mod spec;
mod target;
mod transport;

pub use active::DrawState;
pub use cpu::CpuFault;
pub use effect::{FaultEffect, FaultEffects};
pub use model::{FaultInput, FaultModel, Injected, MAX_INJECTED};
pub use process::{job_delay_ns, ProcessFault};
pub use sensor::{GarbageValues, SensorFault};
pub use spec::{validate_faults, Fault, FaultSpec, MAX_FAULTS, MAX_LIST};
pub use target::Target;
pub use transport::TransportFault;

/// Each mechanism's kinds, as [`FaultSpec::kind`] names them, and the
/// sensor kinds' PX4 aliases.
pub mod kinds {
    pub use super::cpu::KINDS as CPU;
    pub use super::process::KINDS as PROCESS;
    pub use super::sensor::ALIASES as SENSOR_ALIASES;
    pub use super::sensor::KINDS as SENSOR;
    pub use super::transport::KINDS as TRANSPORT;
}

#[cfg(test)]
pub(crate) mod tests;
