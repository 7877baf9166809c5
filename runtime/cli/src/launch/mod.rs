//! `runtime launch`: starts the five services as OS processes on one epoch,
//! supervises them, shows progress, and gathers trace, timing and results.
//! The phases are `flight::Launch`'s; what it writes and reads back is
//! `results`'.

mod attach;
mod attribution;
mod ending;
mod flight;
pub mod flights;
mod inject;
mod keep;
mod monitor;
mod probe;
mod results;
mod supervise;

use anyhow::{bail, Result};
use std::path::Path;

pub use flight::{launch, LaunchArgs};
pub use keep::flights;
pub use probe::{probe_group, GroupProbe};

/// Errors of a launch that are the user's input.
pub fn check_out_dir(p: &Path) -> Result<()> {
    if p.exists() && !p.is_dir() {
        bail!(crate::args::Usage(format!(
            "--out {}: exists and is not a folder",
            p.display()
        )));
    }
    Ok(())
}
