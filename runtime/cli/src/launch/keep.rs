//! The launcher's keeper: started first, in a session of its own, so that
//! the flight outlives the launcher (see `hoverguard_runtime::keeper`).

use super::supervise::GiveUp;
use anyhow::{Context, Result};
use hoverguard_runtime::errors::chain;
use hoverguard_runtime::keeper::{KeeperClient, KeeperConfig, KeeperError};
use hoverguard_services::scenario::Scenario;
use std::path::Path;

/// How long a stop waits for each service before SIGKILL.
pub const GRACE_MS: u64 = 500;

/// Starts the keeper of `run` and connects to it.
pub fn start(
    s: &Scenario,
    run: &str,
    out: &Path,
    stop_order: &[&'static str],
    lock_fd: i32,
    hold_dma: bool,
) -> Result<KeeperClient> {
    let exe = std::env::current_exe().context("cannot find the runtime binary")?;
    let cfg = KeeperConfig {
        run: run.to_string(),
        // absolute, for `runtime ps` from anywhere
        out: std::fs::canonicalize(out).unwrap_or_else(|_| out.to_path_buf()),
        lock_fd: Some(lock_fd),
        hold_dma,
        stop_order: stop_order.iter().map(|s| s.to_string()).collect(),
        grace_ms: GRACE_MS,
        give_up_ms: s.timing.give_up_ms,
    };
    let log = out.join("logs").join("keeper.log");
    Ok(KeeperClient::start(&exe, &cfg, &log, Some(lock_fd))?)
}

/// A keeper that stopped answering ends the flight as a failure.
pub fn lost(e: KeeperError) -> GiveUp {
    GiveUp {
        why: format!("keeper: {}", chain(&e)),
        code: 1,
    }
}
