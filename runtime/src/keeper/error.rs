//! The keeper's errors, and where its socket and registry are.

use std::path::PathBuf;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum KeeperError {
    #[error("cannot start the keeper {path}")]
    Start {
        path: String,
        source: std::io::Error,
    },
    #[error("the keeper did not come up (it said {0:?}; see logs/keeper.log)")]
    NotReady(String),
    #[error("the keeper's socket {path}")]
    Socket {
        path: String,
        source: std::io::Error,
    },
    #[error("the keeper's run space")]
    Space(#[source] crate::space::SpaceError),
    #[error("the keeper's streams")]
    Transport(#[source] crate::transport::TransportError),
    #[error("the keeper's spool")]
    Spool(#[from] crate::spool::SpoolError),
    #[error("the keeper's process group")]
    Group(#[source] crate::group::GroupError),
    #[error("the keeper is gone")]
    Lost(#[source] std::io::Error),
    #[error("the keeper refused: {0}")]
    Refused(String),
    #[error("the keeper could not start a service: {0}")]
    Spawn(String),
    #[error("the keeper's reply: {0}")]
    Protocol(String),
}

/// The keeper's socket, in the run's folder of the user's root.
pub fn socket_path(run: &str) -> PathBuf {
    crate::space::user_root().0.join(run).join("keeper.sock")
}

/// The flight's registry, beside the socket: what `runtime ps` reads.
pub fn registry_path(run: &str) -> PathBuf {
    crate::space::user_root().0.join(run).join("flight.json")
}
