//! Why a service's process could not run its nodes. A stop by request is
//! one of these too ([`ProcessError::is_stop`]); the service exits 0 for it.

use crate::check::NodeError;
use crate::snapshot::SnapshotError;
use hoverguard_runtime::ingress::IngressError;
use hoverguard_runtime::rt;
use hoverguard_runtime::transport::TransportError;
use hoverguard_runtime::ScheduleError;
use std::path::PathBuf;

/// `--rt require` and the system refused a setting (bad input: exit 2).
#[derive(Debug, thiserror::Error)]
#[error("--rt require: {}", .0.iter().map(|r| r.to_string()).collect::<Vec<_>>().join("; "))]
pub struct RtRefused(pub Vec<rt::Refusal>);

#[derive(Debug, thiserror::Error)]
pub enum ProcessError {
    #[error(transparent)]
    Transport(#[from] TransportError),
    #[error(transparent)]
    Schedule(#[from] ScheduleError),
    #[error(transparent)]
    Node(#[from] NodeError),
    #[error(transparent)]
    Rt(#[from] RtRefused),
    #[error("stream `{0}` has no producer in the graph")]
    NoProducer(&'static str),
    #[error("no loop `{0}` in the flight graph")]
    NoLoop(String),
    #[error("`{stream}` of tick {tick} was overwritten in the in-process handoff (oldest held: tick {oldest})")]
    Overwritten {
        stream: &'static str,
        tick: u64,
        oldest: u64,
    },
    #[error("node `{node}`: the snapshot to restore")]
    Snapshot {
        node: &'static str,
        source: SnapshotError,
    },
    #[error("node `{node}`")]
    Ingress {
        node: &'static str,
        source: IngressError,
    },
    #[error("the `{0}` thread panicked")]
    Panicked(String),
    #[error("cannot start the `{thread}` thread")]
    Spawn {
        thread: String,
        source: std::io::Error,
    },
    #[error("cannot write {}", path.display())]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot create {}", path.display())]
    Create {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot write the service's timing as JSON")]
    Timing(#[source] serde_json::Error),
    #[error("node `{node}`: its job of release {tick} ended {by_ns} ns past its LET's end, and its timing.on_overrun is `stop`")]
    LetStop {
        node: &'static str,
        tick: u64,
        by_ns: u64,
    },
    #[error("stopped while hung by an injected fault")]
    HungStopped,
    #[error(transparent)]
    Record(#[from] hoverguard_runtime::record::RecordError),
}

impl ProcessError {
    /// A stop by request (SIGTERM, or the launcher's stop), not a failure.
    pub fn is_stop(&self) -> bool {
        matches!(
            self,
            ProcessError::Transport(TransportError::Stopped { .. })
        )
    }

    /// Bad input, not a failure of the run: exit 2.
    pub fn is_bad_input(&self) -> bool {
        matches!(
            self,
            ProcessError::Transport(
                TransportError::SchemaMismatch { .. } | TransportError::TypeMismatch { .. }
            ) | ProcessError::Rt(_)
        )
    }
}
