//! What a supervisor and its keeper say to each other: one JSON object a
//! line each way over the keeper's Unix socket, a reply to every request.

use crate::group::{ChildSpec, Exit};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::os::unix::process::ExitStatusExt;
use std::path::PathBuf;
use std::process::ExitStatus;

/// What `runtime launch` tells the keeper it starts (one JSON argument).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct KeeperConfig {
    pub run: String,
    /// The flight's `--out`: the keeper appends its events to `events.jsonl`.
    pub out: PathBuf,
    /// The `--out` lock's descriptor, inherited from the launcher.
    pub lock_fd: Option<i32>,
    /// Hold `/dev/cpu_dma_latency` at 0 (the launcher could).
    pub hold_dma: bool,
    /// The services in the order a stop ends them (consumers first).
    pub stop_order: Vec<String>,
    pub grace_ms: u64,
    /// A service that fails while no supervisor is attached is held this
    /// long for the next one; then the keeper stops the flight.
    pub give_up_ms: u64,
    /// The streams drained raw to `<out>/spool/` (see [`crate::spool`]).
    pub spool: Vec<String>,
    /// Every node whose snapshots the keeper keeps: (name, bulk state).
    pub snapshots: Vec<(String, bool)>,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Request {
    /// Start a service (a first start or a replacement): `Pid` or `Failed`.
    Spawn(ChildSpec),
    /// Send a signal to a running service. `outside`: as a fault harness
    /// does, so its death is not the group's own doing. `Sent`.
    Signal {
        name: String,
        sig: i32,
        outside: bool,
    },
    /// The services that ended since the last `Poll`: `Exits`.
    Poll,
    /// `Pids`.
    Pids,
    /// The exits earlier supervisors took (an adopting one's record): `Exits`.
    Taken,
    /// The resume ticks of the snapshots kept of `nodes`: `Kept`.
    Kept { nodes: Vec<String> },
    /// Write the restore file `path` of the picked (node, resume tick)
    /// snapshots: `Restored`, or `Failed`.
    Restore {
        path: PathBuf,
        service: String,
        incarnation: u32,
        picks: Vec<(String, u64)>,
    },
    /// SIGTERM in `order`, `grace_ms` each, then SIGKILL: `Exits`.
    StopInOrder { order: Vec<String>, grace_ms: u64 },
    /// Wait up to `timeout_ms` for every service to end by itself: `Exits`.
    WaitAll { timeout_ms: u64 },
    /// What `runtime ps` shows of the flight, merged into the registry
    /// (an object; `epoch_ns` and `time_scale` set the keeper's flight clock).
    Status(serde_json::Value),
    /// The supervisor leaves on purpose (`launch --detach`); the flight flies on.
    Detach,
    /// The supervisor is done with the flight: the keeper ends once every
    /// service has.
    Done,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Reply {
    Ok,
    Pid(u32),
    Sent(bool),
    /// The exits not yet taken, and how many services run now.
    Exits {
        exits: Vec<ExitRecord>,
        running: usize,
    },
    /// (name, pid, running) of every service started.
    Pids(Vec<(String, u32, bool)>),
    /// The resume ticks kept of each node asked for, oldest first.
    Kept(BTreeMap<String, Vec<u64>>),
    /// (node, resume tick, bytes) of each snapshot written.
    Restored(Vec<(String, u64, usize)>),
    /// A spawn the keeper could not make, in the group's own words.
    Failed(String),
    /// The request is not taken: another supervisor is attached, or the
    /// line is not a request.
    Refused(String),
}

/// An [`Exit`] on the wire: the wait status as the kernel gave it.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq, Eq)]
pub struct ExitRecord {
    pub name: String,
    pub pid: u32,
    pub wait_status: i32,
    pub sent: Option<i32>,
    pub reaped_ns: u64,
}

impl From<&Exit> for ExitRecord {
    fn from(e: &Exit) -> Self {
        Self {
            name: e.name.clone(),
            pid: e.pid,
            wait_status: e.status.into_raw(),
            sent: e.sent,
            reaped_ns: e.reaped_ns,
        }
    }
}

impl From<ExitRecord> for Exit {
    fn from(r: ExitRecord) -> Self {
        Exit {
            name: r.name,
            pid: r.pid,
            status: ExitStatus::from_raw(r.wait_status),
            sent: r.sent,
            reaped_ns: r.reaped_ns,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_exit_crosses_the_wire_unchanged() {
        // exit 3; killed by SIGKILL that the group sent
        for (raw, sent) in [(3 << 8, None), (9, Some(9))] {
            let e = Exit {
                name: "plant".into(),
                pid: 42,
                status: ExitStatus::from_raw(raw),
                sent,
                reaped_ns: 7,
            };
            let r = Reply::Exits {
                exits: vec![(&e).into()],
                running: 4,
            };
            let line = serde_json::to_string(&r).unwrap();
            let Reply::Exits { exits: v, running } = serde_json::from_str(&line).unwrap() else {
                panic!("{line}")
            };
            assert_eq!(running, 4);
            let back: Exit = v[0].clone().into();
            assert_eq!(back.status, e.status);
            assert_eq!(
                (back.pid, back.sent, back.name.as_str()),
                (42, sent, "plant")
            );
            assert_eq!(back.code(), e.code());
            assert_eq!(back.signal(), e.signal());
        }
    }
}
