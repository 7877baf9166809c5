//! hoverguard services: the paper's system as pure step functions
//! (plant, sensors and faults, SLAM, fault detection, control laws), the
//! scenarios that parameterise them, and the lockstep flight that wires them.
//!
//! No step here does I/O, reads a clock or keeps global state.

pub mod check;
pub mod degraded;
pub mod fault_detection;
pub mod faults;
pub mod flight;
pub mod ftc_control;
pub mod graph;
pub mod kind;
pub mod lanes;
pub mod link;
pub mod mavlink;
pub mod node;
pub mod nodes;
pub mod plant;
pub mod process;
pub mod rng;
pub mod scenario;
pub mod sensors;
pub mod sim;
pub mod slam;
pub mod snapshot;
pub mod vision;
