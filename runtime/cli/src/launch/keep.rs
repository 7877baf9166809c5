//! The launcher's keeper: started first, in a session of its own, so that
//! the flight outlives the launcher (see `hoverguard_runtime::keeper`);
//! and the registries of this user's flights that keepers hold.

use super::monitor::SPOOLED;
use super::supervise::GiveUp;
use crate::args::Usage;
use anyhow::{Context, Result};
use hoverguard_runtime::errors::chain;
use hoverguard_runtime::group::{self, ChildSpec};
use hoverguard_runtime::keeper::{
    read_registry, registry_path, KeeperClient, KeeperConfig, KeeperError,
};
use hoverguard_runtime::space::RunSpace;
use hoverguard_services::graph::Graph;
use hoverguard_services::process::binary_dir;
use hoverguard_services::process::host::ServiceArgs;
use hoverguard_services::scenario::Scenario;
use serde_json::Value;
use std::path::Path;

/// How long a stop waits for each service before SIGKILL.
pub const GRACE_MS: u64 = 500;

/// Starts the keeper of `run` and connects to it: it spools the monitor's
/// streams and keeps every node's snapshots.
pub fn start(
    s: &Scenario,
    g: &Graph,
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
        spool: SPOOLED.iter().map(|s| s.to_string()).collect(),
        snapshots: (g.nodes.iter())
            .map(|n| (n.name.to_string(), n.kind.bulk_state()))
            .collect(),
    };
    let log = out.join("logs").join("keeper.log");
    Ok(KeeperClient::start(&exe, &cfg, &log, Some(lock_fd))?)
}

/// A service's child: its binary beside `runtime`, its log under `out`.
pub fn spec(out: &Path, n: &str, args: &ServiceArgs, append: bool) -> ChildSpec {
    ChildSpec {
        name: n.to_string(),
        program: binary_dir().join(n),
        args: args.to_args(),
        log: out.join("logs").join(format!("{n}.log")),
        append,
    }
}

/// Those of `services` without a live iceoryx2 node in `space` (a service
/// `n` names its nodes `hoverguard.n.…`).
pub fn without_node<'s>(space: &RunSpace, services: &[&'s str]) -> Vec<&'s str> {
    let live = group::live_node_names(space.config());
    (services.iter().copied())
        .filter(|n| {
            let prefix = format!("hoverguard.{n}.");
            !live.iter().any(|l| l.starts_with(&prefix))
        })
        .collect()
}

/// A keeper that stopped answering ends the flight as a failure.
pub fn lost(e: KeeperError) -> GiveUp {
    GiveUp {
        why: format!("keeper: {}", chain(&e)),
        code: 1,
    }
}

/// The registries of this user's live flights, by run id.
pub fn flights() -> Vec<Value> {
    hoverguard_runtime::space::runs()
        .into_iter()
        .filter(|(_, held)| *held)
        .filter_map(|(run, _)| read_registry(&registry_path(&run)))
        .collect()
}

/// The registry of this user's running flight `run`, or a usage error
/// that names the running ones.
pub fn registry_of(run: &str) -> Result<Value> {
    if let Some(f) = read_registry(&registry_path(run)) {
        return Ok(f);
    }
    let live: Vec<String> = flights()
        .iter()
        .filter_map(|f| f["run"].as_str().map(str::to_string))
        .collect();
    Err(Usage(format!(
        "RUN {run}: no such flight of this user is running (running: {})",
        if live.is_empty() {
            "none".into()
        } else {
            live.join(", ")
        }
    ))
    .into())
}
