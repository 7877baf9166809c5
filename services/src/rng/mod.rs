//! Every generator and small hash of the crate, in one place: the fault
//! models' uniforms (Simulink's and PCG-64), and the stateless draws and
//! test generators beside them.

mod hash;
mod pcg;
mod uniform;

pub use hash::{draw, mix64, splitmix64, unit_f64, XorShift64};
pub use pcg::Pcg64;
pub use uniform::{pcg, RngKind, SimulinkUniform, Uniform};
